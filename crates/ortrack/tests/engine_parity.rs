//! Parity of the fast engine with the PyTorch reference (fixtures README section 6),
//! for both fixture checkpoints at batch 1, on one and two threads.

use std::path::Path;

use ortrack::engine::FastNetwork;
use ortrack::fixtures::require_fixtures;
use ortrack::model::Weights;
use ortrack::tracker::{HeadMaps, TrackingNetwork};
use ortrack::{Isa, IsaLevel};
use safetensors::{Dtype, SafeTensors};

fn f32s(st: &SafeTensors<'_>, name: &str) -> Vec<f32> {
    let t = st
        .tensor(name)
        .unwrap_or_else(|e| panic!("fixture tensor {name}: {e}"));
    assert_eq!(t.dtype(), Dtype::F32, "{name}");
    t.data()
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect()
}

fn max_abs(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

/// `CenterPredictor.cal_bbox`: first argmax of `score`, then (cx, cy, w, h).
fn decode(maps: &HeadMaps, score: &[f32]) -> [f32; 4] {
    let n = maps.feat_size * maps.feat_size;
    let mut k = 0;
    for i in 1..n {
        if score[i] > score[k] {
            k = i;
        }
    }
    let fs = maps.feat_size as f32;
    let (row, col) = ((k / maps.feat_size) as f32, (k % maps.feat_size) as f32);
    [
        (col + maps.offset[k]) / fs,
        (row + maps.offset[n + k]) / fs,
        maps.size[k],
        maps.size[n + k],
    ]
}

fn check(model: &str, ckpt: &Path, full_trace: bool) {
    let dir = require_fixtures();
    let bytes = std::fs::read(dir.join("forward/forward.safetensors")).unwrap();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let z = f32s(&st, "input.template");
    let x = f32s(&st, "input.search");
    let hann = f32s(&st, "hann");
    let w = Weights::load(ckpt).unwrap();
    let cfg = w.config().unwrap();
    for (threads, isa) in [
        (1, Isa::detect()),
        (2, Isa::detect()),
        (1, Isa::detect_hardware().capped(IsaLevel::Avx2)),
    ] {
        let mut net = FastNetwork::with_isa(&cfg, &w, threads, isa).unwrap();
        let tag = format!("{model} {} t{threads}", net.isa());
        let mut out = HeadMaps::default();
        let tr = net.forward_traced(&z, &x, &mut out).unwrap();
        let g = |n: &str| f32s(&st, &format!("{model}.b1.{n}"));
        // Tolerances: fixtures README section 12 (f32 vs f64 of the reference differ by
        // ~1e-5, so 1e-4 on maps and 1e-3 on backbone_feat leave room for another
        // summation order; pred_boxes are normalised coordinates, 1e-5).
        let feat = max_abs(&tr.backbone_feat, &g("backbone_feat"));
        assert!(feat < 1e-3, "{tag} backbone_feat {feat}");
        if full_trace {
            for (name, ours) in [
                ("tokens_in", &tr.tokens_in),
                ("block0_out", &tr.block0_out),
                ("block_last_out", &tr.block_last_out),
            ] {
                let d = max_abs(ours, &g(name));
                // Same 1e-4 as backbone_feat/block outputs in README section 12.
                assert!(d < 1e-4, "{tag} {name} {d}");
            }
        }
        for (name, ours) in [
            ("score_map", &out.score),
            ("size_map", &out.size),
            ("offset_map", &out.offset),
        ] {
            let d = max_abs(ours, &g(name));
            assert!(d < 1e-4, "{tag} {name} {d}");
        }
        let boxes = decode(&out, &out.score);
        let d = max_abs(&boxes, &g("pred_boxes"));
        assert!(d < 1e-5, "{tag} pred_boxes {d}: {boxes:?}");
        let windowed: Vec<f32> = out.score.iter().zip(&hann).map(|(a, b)| a * b).collect();
        let boxes = decode(&out, &windowed);
        let d = max_abs(&boxes, &g("pred_boxes_hann"));
        assert!(d < 1e-5, "{tag} pred_boxes_hann {d}: {boxes:?}");
        // The tracking pass skips the last block's template rows (the head never
        // reads them); every search row is computed exactly as in the traced pass.
        let mut fast = HeadMaps::default();
        net.forward(&z, &x, &mut fast).unwrap();
        assert_eq!(fast.score, out.score, "{tag} untraced score map");
        assert_eq!(fast.size, out.size, "{tag} untraced size map");
        assert_eq!(fast.offset, out.offset, "{tag} untraced offset map");
    }
}

#[test]
fn ortrack_deit_matches_reference_forward() {
    let dir = require_fixtures();
    check(
        "deit12",
        &dir.join("checkpoints/ortrack_deit.pth.tar"),
        true,
    );
}

#[test]
fn ortrack_d_deit_matches_reference_forward() {
    let dir = require_fixtures();
    check(
        "deit6",
        &dir.join("checkpoints/ortrack_d_deit.pth.tar"),
        false,
    );
}
