//! ORTrack-Eva and ORTrack-D-Eva against the reference's own EVA-02 code
//! (`fixtures/eva/`, its README sections 5-8): checkpoint reading and architecture
//! inference, the forward pass of the fast engine (every instruction set this CPU
//! has, one and two threads) and of the candle model (batch 1 and 3), and the
//! tracker on the fixture sequence.
//!
//! Tolerances (README section 9): the reference in float32 and float64 differ by up to
//! 1.2e-5 on `backbone_feat` and 1.2e-5 on the offset map, and its fused and unfused
//! attention paths by 1.3e-5, so another summation order is allowed 1e-4 on the
//! maps and intermediates and 1e-3 on `backbone_feat` (magnitudes up to ~5), 1e-5 on
//! the normalised `pred_boxes`. Tracking: 1e-2 px per frame (the reference moves by
//! under 1e-3 px under float64 or 1e-6 input noise; one flipped argmax moves a box by
//! more than 1 px).

use std::path::{Path, PathBuf};

use candle_core::{Device, Tensor};
use ortrack::checkpoint::Weights;
use ortrack::data::{FrameBuf, FrameDir};
use ortrack::engine::FastNetwork;
use ortrack::model::OrTrack;
use ortrack::network::{argmax_first, BackboneFamily, HeadMaps, ModelConfig, TrackingNetwork};
use ortrack::tracker::{Tracker, TrackerParams};
use ortrack::Isa;
use ortrack_testing::fixture_f32s as f32s;
use ortrack_testing::max_box_diff as max_diff;
use safetensors::SafeTensors;

/// Per-frame tracking tolerance in pixels (module comment).
const TOL_PX: f64 = 1e-2;
/// A reference crop corner or side this close to a rounding boundary may round the
/// other way in float32 (the allowance for a continuous run).
const ROUNDING_PX: f64 = 5e-3;

fn eva_dir(test: &str) -> Option<PathBuf> {
    ortrack_testing::full_fixtures(test).map(|d| d.join("eva"))
}

fn checkpoint(dir: &Path, model: &str) -> PathBuf {
    dir.join(match model {
        "eva12" => "checkpoints/ortrack_eva.pth.tar",
        _ => "checkpoints/ortrack_d_eva.pth.tar",
    })
}

fn close(tag: &str, name: &str, ours: &[f32], want: &[f32], tol: f32) {
    let d = ortrack_testing::max_abs_diff(ours, want);
    assert!(d <= tol, "{tag} {name}: max |diff| {d} > {tol}");
}

#[test]
fn eva_checkpoints_read_as_eva_with_the_paper_architecture() {
    let Some(dir) = eva_dir("eva_parity::eva_checkpoints_read_as_eva_with_the_paper_architecture")
    else {
        return;
    };
    for (model, want) in [
        ("eva12", ModelConfig::ortrack_eva()),
        ("eva6", ModelConfig::ortrack_d_eva()),
    ] {
        let w = Weights::load(checkpoint(&dir, model)).unwrap();
        assert_eq!(w.config().unwrap(), want, "{model}");
        assert_eq!(want.family, BackboneFamily::Eva);
    }
}

#[test]
fn mixed_or_misshaped_eva_checkpoints_are_refused_naming_the_key() {
    let Some(dir) =
        eva_dir("eva_parity::mixed_or_misshaped_eva_checkpoints_are_refused_naming_the_key")
    else {
        return;
    };
    let w = Weights::load(checkpoint(&dir, "eva6")).unwrap();
    // A DeiT final norm in an Eva checkpoint.
    let mut mixed = w.clone();
    let norm = mixed.get("backbone.fc_norm.weight").unwrap().clone();
    mixed.insert("backbone.norm.weight", norm);
    let e = mixed.config().unwrap_err().to_string();
    assert!(
        e.contains("backbone.norm.weight") && e.contains("q_bias") && e.contains("mixes"),
        "{e}"
    );
    // A v_bias of the wrong length: the error names the key and both shapes.
    let mut bad = w.clone();
    let mut t = bad.get("backbone.blocks.3.attn.v_bias").unwrap().clone();
    t.data.truncate(96);
    t.shape = vec![96];
    bad.insert("backbone.blocks.3.attn.v_bias", t);
    let cfg = ModelConfig::ortrack_d_eva();
    for e in [
        FastNetwork::with_isa(&cfg, &bad, 1, Isa::detect())
            .err()
            .map(|e| e.to_string()),
        OrTrack::from_weights(&bad, &Device::Cpu)
            .err()
            .map(|e| e.to_string()),
    ] {
        let e = e.expect("a misshaped key is refused");
        assert!(
            e.contains("backbone.blocks.3.attn.v_bias") && e.contains("192") && e.contains("96"),
            "{e}"
        );
    }
}

/// The fast engine on every instruction set at one and two threads: batch 1 with
/// every intermediate, and each sample of the batch-3 inputs.
fn engine_check(model: &str) {
    let dir = ortrack_testing::full_fixtures_dir().unwrap().join("eva");
    let bytes = std::fs::read(dir.join("forward/forward.safetensors")).unwrap();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let (z, x, hann) = (
        f32s(&st, "input.template"),
        f32s(&st, "input.search"),
        f32s(&st, "hann"),
    );
    let w = Weights::load(checkpoint(&dir, model)).unwrap();
    let cfg = w.config().unwrap();
    let (zn, xn) = (3 * 112 * 112, 3 * 224 * 224);
    let (nz, d) = (cfg.num_template_tokens(), cfg.embed_dim);
    for isa in Isa::all_supported() {
        for threads in [1, 2] {
            let mut net = FastNetwork::with_isa(&cfg, &w, threads, isa).unwrap();
            let tag = format!("{model} {isa} t{threads}");
            let g = |n: &str| f32s(&st, &format!("{model}.b1.{n}"));
            let mut out = HeadMaps::default();
            let tr = net.forward_traced(&z[..zn], &x[..xn], &mut out).unwrap();
            // The fixture's patch embeddings are after the position embedding, i.e.
            // block 0's input split into template and search tokens.
            close(
                &tag,
                "patch_embed_z",
                &tr.tokens_in[..nz * d],
                &g("patch_embed_z"),
                1e-4,
            );
            close(
                &tag,
                "patch_embed_x",
                &tr.tokens_in[nz * d..],
                &g("patch_embed_x"),
                1e-4,
            );
            close(&tag, "block0_out", &tr.block0_out, &g("block0_out"), 1e-4);
            close(
                &tag,
                "block_last_out",
                &tr.block_last_out,
                &g("block_last_out"),
                1e-4,
            );
            close(
                &tag,
                "backbone_feat",
                &tr.backbone_feat,
                &g("backbone_feat"),
                1e-3,
            );
            close(&tag, "score_map", &out.score, &g("score_map"), 1e-4);
            close(&tag, "size_map", &out.size, &g("size_map"), 1e-4);
            close(&tag, "offset_map", &out.offset, &g("offset_map"), 1e-4);
            let b = out.box_at(argmax_first(&out.score));
            close(&tag, "pred_boxes", &b, &g("pred_boxes"), 1e-5);
            let windowed: Vec<f32> = out.score.iter().zip(&hann).map(|(a, b)| a * b).collect();
            let b = out.box_at(argmax_first(&windowed));
            close(&tag, "pred_boxes_hann", &b, &g("pred_boxes_hann"), 1e-5);
            // Batch 3, one sample at a time through the untraced (tracking) pass.
            let g3 = |n: &str| f32s(&st, &format!("{model}.b3.{n}"));
            let (s3, sz3, o3, pb3) = (
                g3("score_map"),
                g3("size_map"),
                g3("offset_map"),
                g3("pred_boxes"),
            );
            for i in 0..3 {
                let mut o = HeadMaps::default();
                net.forward(&z[i * zn..(i + 1) * zn], &x[i * xn..(i + 1) * xn], &mut o)
                    .unwrap();
                let s = o.score.len();
                let tag = format!("{tag} b3[{i}]");
                close(&tag, "score_map", &o.score, &s3[i * s..(i + 1) * s], 1e-4);
                close(
                    &tag,
                    "size_map",
                    &o.size,
                    &sz3[2 * i * s..2 * (i + 1) * s],
                    1e-4,
                );
                close(
                    &tag,
                    "offset_map",
                    &o.offset,
                    &o3[2 * i * s..2 * (i + 1) * s],
                    1e-4,
                );
                let b = o.box_at(argmax_first(&o.score));
                close(&tag, "pred_boxes", &b, &pb3[4 * i..4 * (i + 1)], 1e-5);
            }
        }
    }
}

#[test]
fn engine_matches_the_reference_forward_12_blocks() {
    if eva_dir("eva_parity::engine_matches_the_reference_forward_12_blocks").is_some() {
        engine_check("eva12");
    }
}

#[test]
fn engine_matches_the_reference_forward_6_blocks() {
    if eva_dir("eva_parity::engine_matches_the_reference_forward_6_blocks").is_some() {
        engine_check("eva6");
    }
}

/// The candle model (the training network) at batch 1 and batch 3.
fn candle_check(model: &str) {
    let dir = ortrack_testing::full_fixtures_dir().unwrap().join("eva");
    let bytes = std::fs::read(dir.join("forward/forward.safetensors")).unwrap();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let dev = Device::Cpu;
    let net = OrTrack::load(checkpoint(&dir, model), &dev).unwrap();
    let z = Tensor::from_vec(f32s(&st, "input.template"), (3, 3, 112, 112), &dev).unwrap();
    let x = Tensor::from_vec(f32s(&st, "input.search"), (3, 3, 224, 224), &dev).unwrap();
    let flat = |t: &Tensor| -> Vec<f32> { t.flatten_all().unwrap().to_vec1().unwrap() };
    for b in [1usize, 3] {
        let tag = format!("{model} candle b{b}");
        let o = net
            .forward(&z.narrow(0, 0, b).unwrap(), &x.narrow(0, 0, b).unwrap())
            .unwrap();
        let g = |n: &str| f32s(&st, &format!("{model}.b{b}.{n}"));
        close(
            &tag,
            "backbone_feat",
            &flat(o.backbone_feat()),
            &g("backbone_feat"),
            1e-3,
        );
        close(
            &tag,
            "score_map",
            &flat(&o.score_map),
            &g("score_map"),
            1e-4,
        );
        close(&tag, "size_map", &flat(&o.size_map), &g("size_map"), 1e-4);
        close(
            &tag,
            "offset_map",
            &flat(&o.offset_map),
            &g("offset_map"),
            1e-4,
        );
        close(
            &tag,
            "pred_boxes",
            &flat(&o.pred_boxes),
            &g("pred_boxes"),
            1e-5,
        );
        if b == 1 {
            let nz = 64;
            let tin_z = flat(&o.backbone.patch_embed_z);
            let tin_x = flat(&o.backbone.patch_embed_x);
            // Ours are before the position embedding: add it to compare.
            let w = Weights::load(checkpoint(&dir, model)).unwrap();
            let add = |t: &[f32], key: &str| -> Vec<f32> {
                t.iter()
                    .zip(&w.get(key).unwrap().data)
                    .map(|(a, b)| a + b)
                    .collect()
            };
            close(
                &tag,
                "patch_embed_z",
                &add(&tin_z, "backbone.pos_embed_z"),
                &g("patch_embed_z"),
                1e-4,
            );
            close(
                &tag,
                "patch_embed_x",
                &add(&tin_x, "backbone.pos_embed_x"),
                &g("patch_embed_x"),
                1e-4,
            );
            assert_eq!(tin_z.len(), nz * 192);
            let blocks = &o.backbone.block_outputs;
            close(
                &tag,
                "block0_out",
                &flat(&blocks[0]),
                &g("block0_out"),
                1e-4,
            );
            close(
                &tag,
                "block_last_out",
                &flat(blocks.last().unwrap()),
                &g("block_last_out"),
                1e-4,
            );
        }
    }
}

#[test]
fn candle_matches_the_reference_forward_12_blocks() {
    if eva_dir("eva_parity::candle_matches_the_reference_forward_12_blocks").is_some() {
        candle_check("eva12");
    }
}

#[test]
fn candle_matches_the_reference_forward_6_blocks() {
    if eva_dir("eva_parity::candle_matches_the_reference_forward_6_blocks").is_some() {
        candle_check("eva6");
    }
}

fn frames(full: &Path) -> Vec<FrameBuf> {
    let dir = FrameDir::open(full.join("tracking/data_seq/UAV123/synth_public")).unwrap();
    assert_eq!(dir.len(), 30);
    dir.iter().map(|f| f.unwrap()).collect()
}

/// How close the search crop that `prev` (the state before a frame) gives is to a
/// rounding boundary: its side `ceil(sqrt(w h) 4)` and its corner
/// `round(centre - side / 2)` in each axis, in pixels.
fn rounding_distance(prev: [f64; 4]) -> f64 {
    let raw = (prev[2] * prev[3]).sqrt() * 4.0;
    let side = raw.ceil();
    let to_int = (raw - raw.round()).abs();
    let corner = |c: f64| {
        let v = c - side * 0.5;
        ((v - v.floor()) - 0.5).abs()
    };
    to_int
        .min(corner(prev[0] + 0.5 * prev[2]))
        .min(corner(prev[1] + 0.5 * prev[3]))
}

/// Both engines track the 30 frames from the initial box on their own state; and each
/// frame again from the reference's previous state, so a difference shows where it
/// starts.
fn tracking_check(model: &str) {
    let full = ortrack_testing::full_fixtures_dir().unwrap();
    let dir = full.join("eva");
    let frames = frames(&full);
    let r = ortrack_testing::reference_track(&dir, model);
    let want = r.boxes;
    let nets: Vec<(&str, Box<dyn TrackingNetwork>)> = vec![
        (
            "engine",
            Box::new(FastNetwork::load(checkpoint(&dir, model), 1).unwrap()),
        ),
        (
            "candle",
            Box::new(OrTrack::load(checkpoint(&dir, model), &Device::Cpu).unwrap()),
        ),
    ];
    for (name, net) in nets {
        let mut t = Tracker::new(net, TrackerParams::default()).unwrap();
        t.initialize(&frames[0].view(), want[0]).unwrap();
        let mut worst = 0.0f64;
        for i in 1..30 {
            let got = t.track(&frames[i].view()).unwrap().bbox;
            let d = max_diff(got, want[i]);
            if d > TOL_PX {
                let near = rounding_distance(want[i - 1]);
                assert!(
                    near < ROUNDING_PX,
                    "{model}/{name}: frame index {i} off by {d} px: {got:?} vs {:?} \
                     (its crop is {near:.4} px from a rounding boundary)",
                    want[i]
                );
                eprintln!(
                    "{model}/{name}: the continuous run parts at frame index {i}, whose \
                     reference crop is {near:.2e} px from a rounding boundary; frames 1..{i} \
                     matched within {TOL_PX} px"
                );
                break;
            }
            worst = worst.max(d);
        }
        eprintln!("{model}/{name}: max |box - reference| = {worst:e} px");
        // Frame by frame from the reference's state.
        for i in 1..30 {
            t.set_state(want[i - 1]).unwrap();
            let got = t.track(&frames[i].view()).unwrap().bbox;
            let d = max_diff(got, want[i]);
            assert!(
                d <= TOL_PX,
                "{model}/{name} from the reference state: frame index {i} off by {d} px \
                 (reference top-1/top-2 margin {:.4})",
                r.hann_response_rel_margin[i]
            );
        }
    }
}

#[test]
fn tracker_matches_the_reference_run_12_blocks() {
    if eva_dir("eva_parity::tracker_matches_the_reference_run_12_blocks").is_some() {
        tracking_check("eva12");
    }
}

#[test]
fn tracker_matches_the_reference_run_6_blocks() {
    if eva_dir("eva_parity::tracker_matches_the_reference_run_6_blocks").is_some() {
        tracking_check("eva6");
    }
}

/// ImageNet initialisation from the half-precision timm EVA-02-tiny file: the ORTrack
/// checkpoints' backbones were built from it by the reference's own loading, so after
/// our load every backbone tensor equals theirs bit for bit, except `pos_embed_z/x`
/// (not in the file: they stay zero, as in the reference before its training).
#[test]
fn imagenet_init_from_the_timm_eva_file_reproduces_the_reference_load() {
    let Some(dir) =
        eva_dir("eva_parity::imagenet_init_from_the_timm_eva_file_reproduces_the_reference_load")
    else {
        return;
    };
    let file = Weights::load(dir.join("checkpoints/eva02_tiny_random.pth")).unwrap();
    assert_eq!(file.len(), 162);
    for model in ["eva12", "eva6"] {
        let ckpt = Weights::load(checkpoint(&dir, model)).unwrap();
        let cfg = ckpt.config().unwrap();
        let varmap = candle_nn::VarMap::new();
        let vb = candle_nn::VarBuilder::from_varmap(&varmap, candle_core::DType::F32, &Device::Cpu);
        OrTrack::new(vb, &cfg).unwrap();
        let vars = ortrack::train::trainer::named_vars(&varmap);
        ortrack::train::init::init_fresh(&vars, 0).unwrap();
        let n = ortrack::train::init::load_imagenet(
            &vars,
            &file,
            ortrack::train::init::PosEmbedInit::Zero,
        )
        .unwrap();
        // Patch embedding (2) + 13 tensors per block: two LayerNorms, q/v biases,
        // qkv, proj, fc1, fc2 (weights and biases).
        assert_eq!(n, 2 + 13 * cfg.depth, "{model}");
        for (name, var) in &vars {
            if !name.starts_with("backbone.") {
                continue;
            }
            let got: Vec<f32> = var.flatten_all().unwrap().to_vec1().unwrap();
            if name.contains("pos_embed") {
                assert!(got.iter().all(|&v| v == 0.0), "{model} {name}");
            } else {
                assert_eq!(got, ckpt.get(name).unwrap().data, "{model} {name}");
            }
        }
    }
}
