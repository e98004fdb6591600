//! Loading the fixture checkpoints: official `.pth.tar`, the DeiT release `.pth`,
//! converted safetensors, and files that must be refused with a clear error.

use std::io::Write;
use std::path::PathBuf;

use ortrack::checkpoint::{Weights, WeightsError};
use ortrack::network::ModelConfig;

fn ckpt(name: &str) -> PathBuf {
    ortrack_testing::fixtures().join("checkpoints").join(name)
}

#[test]
fn official_checkpoints_load_with_their_keys_and_config() {
    let Some(_) = ortrack_testing::full_fixtures(
        "model_weights::official_checkpoints_load_with_their_keys_and_config",
    ) else {
        return;
    };
    let w = Weights::load(ckpt("ortrack_deit.pth.tar")).unwrap();
    // 242 state-dict entries minus 12 int64 `num_batches_tracked` (fixtures README section 5).
    assert_eq!(w.len(), 242 - 12);
    assert!(w.get("box_head.conv1_ctr.1.num_batches_tracked").is_none());
    let total: usize = w.iter().map(|(_, t)| t.data.len()).sum();
    assert_eq!(total, 8_081_541);
    let qkv = w
        .require("backbone.blocks.11.attn.qkv.weight", &[576, 192])
        .unwrap();
    assert_eq!(qkv.data.len(), 576 * 192);
    assert_eq!(w.config().unwrap(), ModelConfig::ortrack_deit());

    let d = Weights::load(ckpt("ortrack_d_deit.pth.tar")).unwrap();
    assert_eq!(d.len(), 170 - 12);
    assert_eq!(d.config().unwrap(), ModelConfig::ortrack_d_deit());
    // The ORTrack checkpoints were built from the DeiT file: backbone.<k> == DeiT <k> bit for bit.
    let deit = Weights::load(ckpt("deit_tiny_patch16_224_random.pth")).unwrap();
    assert_eq!(deit.len(), 152);
    for (k, t) in deit.iter().filter(|(k, _)| !k.starts_with("head.")) {
        assert_eq!(w.get(&format!("backbone.{k}")), Some(t), "{k}");
    }
    let c = deit.config().unwrap();
    assert_eq!(
        (c.embed_dim, c.depth, c.num_heads, c.patch_size),
        (192, 12, 3, 16)
    );
}

#[test]
fn pos_embed_matches_the_reference_safetensors() {
    let Some(_) = ortrack_testing::full_fixtures(
        "model_weights::pos_embed_matches_the_reference_safetensors",
    ) else {
        return;
    };
    let w = Weights::load(ckpt("ortrack_deit.pth.tar")).unwrap();
    let p = Weights::load(ckpt("deit_pos_embed.safetensors")).unwrap();
    assert_eq!(
        w.get("backbone.pos_embed_z"),
        p.get("pos_embed_z"),
        "pos_embed_z differs"
    );
    assert_eq!(w.get("backbone.pos_embed"), p.get("pos_embed"));
}

#[test]
fn converted_safetensors_round_trip_with_config() {
    let Some(_) = ortrack_testing::full_fixtures(
        "model_weights::converted_safetensors_round_trip_with_config",
    ) else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let w = Weights::load(ckpt("ortrack_d_deit.pth.tar")).unwrap();
    // A reduced-heads config that inference could not guess: it must come back from metadata.
    let cfg = ModelConfig {
        num_heads: 6,
        ..ModelConfig::ortrack_d_deit()
    };
    let out = dir.path().join("d.safetensors");
    w.save_safetensors(&out, Some(&cfg)).unwrap();
    let r = Weights::load(&out).unwrap();
    assert_eq!(r.config().unwrap(), cfg);
    assert_eq!(r.len(), w.len());
    for (k, t) in w.iter() {
        assert_eq!(r.get(k), Some(t), "{k}");
    }
    // Without metadata the config is inferred.
    w.save_safetensors(&out, None).unwrap();
    assert_eq!(
        Weights::load(&out).unwrap().config().unwrap(),
        ModelConfig::ortrack_d_deit()
    );
    // No temporary file left behind.
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
}

#[test]
fn truncated_and_foreign_files_are_clear_errors() {
    let Some(_) = ortrack_testing::full_fixtures(
        "model_weights::truncated_and_foreign_files_are_clear_errors",
    ) else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let bytes = std::fs::read(ckpt("ortrack_d_deit.pth.tar")).unwrap();
    for cut in [bytes.len() / 2, bytes.len() - 100, 10] {
        let p = dir.path().join("cut.pth.tar");
        std::fs::write(&p, &bytes[..cut]).unwrap();
        let e = Weights::load(&p).unwrap_err();
        assert!(
            matches!(e, WeightsError::NotACheckpoint { .. }),
            "{cut}: {e}"
        );
        assert!(e.to_string().contains("cut.pth.tar"), "{e}");
    }
    let st = std::fs::read(ckpt("deit_pos_embed.safetensors")).unwrap();
    let p = dir.path().join("cut.safetensors");
    std::fs::write(&p, &st[..st.len() - 7]).unwrap();
    assert!(matches!(
        Weights::load(&p),
        Err(WeightsError::NotACheckpoint { .. })
    ));
    let p = dir.path().join("notes.txt");
    std::fs::write(&p, "hello, not a checkpoint\n").unwrap();
    let e = Weights::load(&p).unwrap_err().to_string();
    assert!(e.contains("not a checkpoint"), "{e}");
    let e = Weights::load(dir.path().join("absent.pth")).unwrap_err();
    assert!(matches!(e, WeightsError::Io { .. }));
}

#[test]
fn missing_key_is_named() {
    let Some(_) = ortrack_testing::full_fixtures("model_weights::missing_key_is_named") else {
        return;
    };
    let mut w = Weights::load(ckpt("ortrack_d_deit.pth.tar")).unwrap();
    w.remove("backbone.blocks.3.mlp.fc2.weight");
    let e = w
        .require("backbone.blocks.3.mlp.fc2.weight", &[192, 768])
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("backbone.blocks.3.mlp.fc2.weight") && e.contains("[192, 768]"),
        "{e}"
    );
}

/// Writes a minimal PyTorch-style zip (`<stem>/data.pkl`) holding `pkl`.
fn write_torch_zip(path: &std::path::Path, pkl: &[u8]) {
    let f = std::fs::File::create(path).unwrap();
    let mut z = zip::ZipWriter::new(f);
    let opt =
        zip::write::SimpleFileOptions::default().compression_method(zip::CompressionMethod::Stored);
    z.start_file("evil/data.pkl", opt).unwrap();
    z.write_all(pkl).unwrap();
    z.start_file("evil/byteorder", opt).unwrap();
    z.write_all(b"little").unwrap();
    z.finish().unwrap();
}

#[test]
fn pickle_calling_an_arbitrary_global_is_refused() {
    let Some(_) = ortrack_testing::full_fixtures(
        "model_weights::pickle_calling_an_arbitrary_global_is_refused",
    ) else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let marker = dir.path().join("pwned");
    // {'net': os.system('touch <marker>')}: GLOBAL 'os system', a string argument, REDUCE.
    let cmd = format!("touch {}", marker.display());
    let mut pkl = b"\x80\x02}q\x00X\x03\x00\x00\x00netq\x01cos\nsystem\nq\x02".to_vec();
    pkl.push(b'X');
    pkl.extend((cmd.len() as u32).to_le_bytes());
    pkl.extend(cmd.as_bytes());
    pkl.extend(b"\x85Rs.");
    let p = dir.path().join("evil.pth.tar");
    write_torch_zip(&p, &pkl);
    let e = Weights::load(&p).unwrap_err();
    let msg = e.to_string();
    assert!(matches!(e, WeightsError::Pickle { .. }), "{msg}");
    assert!(msg.contains("os.system"), "{msg}");
    assert!(!marker.exists(), "the global was executed");

    // builtins.eval through STACK_GLOBAL (protocol 4) is refused as well.
    let pkl = b"\x80\x04\x8c\x08builtins\x8c\x04eval\x93X\x01\x00\x00\x001\x85R.".to_vec();
    write_torch_zip(&p, &pkl);
    let msg = Weights::load(&p).unwrap_err().to_string();
    assert!(msg.contains("builtins.eval"), "{msg}");
}
