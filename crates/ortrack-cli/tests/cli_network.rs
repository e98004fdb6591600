//! End-to-end: `ortrack forward`, `convert` and `profile` on the fixture checkpoints.

use std::process::Command;

use ortrack::checkpoint::Weights;

fn ortrack() -> Command {
    Command::new(env!("CARGO_BIN_EXE_ortrack"))
}

#[test]
fn forward_on_the_fixture_inputs_matches_the_reference() {
    let Some(_) = ortrack_testing::full_fixtures(
        "cli_network::forward_on_the_fixture_inputs_matches_the_reference",
    ) else {
        return;
    };
    let fx = ortrack_testing::fixtures();
    let dir = tempfile::tempdir().unwrap();
    // Convert first, and run forward on the converted file: checks both commands.
    let st = dir.path().join("d.safetensors");
    let s = ortrack()
        .args(["convert"])
        .arg(fx.join("checkpoints/ortrack_d_deit.pth.tar"))
        .arg(&st)
        .status()
        .unwrap();
    assert!(s.success());
    // Both engines answer to the same tolerances.
    for engine in ["fast", "candle"] {
        let out = dir.path().join(format!("out-{engine}.safetensors"));
        let s = ortrack()
            .args(["forward", "--engine", engine, "--checkpoint"])
            .arg(&st)
            .arg("--inputs")
            .arg(fx.join("forward/forward.safetensors"))
            .arg("--output")
            .arg(&out)
            .status()
            .unwrap();
        assert!(s.success());
        let o = Weights::load(&out).unwrap();
        let r = Weights::load(fx.join("forward/forward.safetensors")).unwrap();
        for (name, tol) in [
            // Same tolerances and reasons as crates/ortrack/tests/model_parity.rs.
            ("backbone_feat", 5e-5f32),
            ("score_map", 2.5e-5),
            ("size_map", 2.5e-5),
            ("offset_map", 1e-4),
            ("pred_boxes", 1e-5),
        ] {
            let ours = o.get(name).unwrap();
            let reference = r.get(&format!("deit6.b1.{name}")).unwrap();
            assert_eq!(ours.data.len(), reference.data.len(), "{engine} {name}");
            let d = ours
                .data
                .iter()
                .zip(&reference.data)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0f32, f32::max);
            assert!(d <= tol, "{engine} engine, {name}: {d}");
        }
        assert_eq!(o.get("pred_boxes").unwrap().shape, vec![1, 4]);
        assert_eq!(o.get("backbone_feat").unwrap().shape, vec![1, 320, 192]);
    }
}

#[test]
fn profile_json_counts_the_inference_network() {
    let Some(_) =
        ortrack_testing::full_fixtures("cli_network::profile_json_counts_the_inference_network")
    else {
        return;
    };
    let fx = ortrack_testing::fixtures();
    let out = ortrack()
        .args(["profile", "--json", "--checkpoint"])
        .arg(fx.join("checkpoints/ortrack_deit.pth.tar"))
        .output()
        .unwrap();
    assert!(out.status.success());
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    // Checkpoint floats minus cls_token, ImageNet pos_embed and BatchNorm running stats.
    assert_eq!(v["params"], 8_081_541 - 192 - 197 * 192 - 2880);
    let comps = v["components"].as_array().unwrap();
    let sum: u64 = comps.iter().map(|c| c["params"].as_u64().unwrap()).sum();
    assert_eq!(v["params"].as_u64().unwrap(), sum);
    let macs: u64 = comps.iter().map(|c| c["macs"].as_u64().unwrap()).sum();
    assert_eq!(v["macs"].as_u64().unwrap(), macs);
    assert_eq!(comps.len(), 18);
}

#[test]
fn a_broken_checkpoint_is_a_clear_error() {
    let Some(_) =
        ortrack_testing::full_fixtures("cli_network::a_broken_checkpoint_is_a_clear_error")
    else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("junk.pth.tar");
    std::fs::write(&p, b"PK\x03\x04 definitely not a zip").unwrap();
    let out = ortrack()
        .args(["profile", "--checkpoint"])
        .arg(&p)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("junk.pth.tar") && err.contains("not a checkpoint"),
        "{err}"
    );
    assert!(!err.contains("panicked"), "{err}");
}

#[test]
fn convert_and_forward_refuse_to_write_over_their_input() {
    let Some(fx) = ortrack_testing::full_fixtures(
        "cli_network::convert_and_forward_refuse_to_write_over_their_input",
    ) else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let pth = dir.path().join("d.pth.tar");
    std::fs::copy(fx.join("checkpoints/ortrack_d_deit.pth.tar"), &pth).unwrap();
    let st = dir.path().join("d.safetensors");
    let o = ortrack()
        .arg("convert")
        .arg(&pth)
        .arg(&st)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    // The same path, another spelling of it, a symlink and a hard link to it.
    std::os::unix::fs::symlink("d.safetensors", dir.path().join("link.safetensors")).unwrap();
    std::fs::hard_link(&st, dir.path().join("hard.safetensors")).unwrap();
    let before = |p: &std::path::Path| std::fs::read(p).unwrap();
    let (pth_bytes, st_bytes) = (before(&pth), before(&st));
    for (input, output) in [
        (pth.clone(), pth.clone()),
        (st.clone(), st.clone()),
        (st.clone(), dir.path().join("./d.safetensors")),
        (st.clone(), dir.path().join("link.safetensors")),
        (st.clone(), dir.path().join("hard.safetensors")),
    ] {
        let o = ortrack()
            .arg("convert")
            .arg(&input)
            .arg(&output)
            .output()
            .unwrap();
        let e = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(1), "{output:?}: {e}");
        assert!(
            e.contains("is the INPUT") && e.contains("give the output another path"),
            "{e}"
        );
    }
    assert_eq!(before(&pth), pth_bytes, "the .pth.tar is untouched");
    assert_eq!(before(&st), st_bytes, "the safetensors keep their metadata");
    // forward: --output equal to --inputs (or to --checkpoint).
    let inputs = dir.path().join("in.safetensors");
    std::fs::copy(fx.join("forward/forward.safetensors"), &inputs).unwrap();
    let in_bytes = before(&inputs);
    for (output, name) in [(&inputs, "--inputs"), (&st, "--checkpoint")] {
        let o = ortrack()
            .args(["forward", "--checkpoint"])
            .arg(&st)
            .arg("--inputs")
            .arg(&inputs)
            .arg("--output")
            .arg(output)
            .output()
            .unwrap();
        let e = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(1), "{e}");
        assert!(e.contains(&format!("is the {name}")), "{e}");
    }
    assert_eq!(before(&inputs), in_bytes);
    assert_eq!(before(&st), st_bytes);
    // Nothing left behind.
    assert_eq!(
        ortrack_testing::dir_names(dir.path()),
        [
            "d.pth.tar",
            "d.safetensors",
            "hard.safetensors",
            "in.safetensors",
            "link.safetensors"
        ]
    );
}
