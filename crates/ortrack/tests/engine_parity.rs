//! Parity of the fast engine with the PyTorch reference (fixtures README section 6),
//! for both fixture checkpoints at batch 1, on one and two threads.

use std::path::Path;

use ortrack::checkpoint::Weights;
use ortrack::engine::FastNetwork;
use ortrack::network::{argmax_first, HeadMaps, TrackingNetwork};
use ortrack::{Isa, IsaLevel};
use ortrack_testing::fixture_f32s as f32s;
use safetensors::SafeTensors;

fn check(model: &str, ckpt: &Path, full_trace: bool) {
    let dir = ortrack_testing::fixtures();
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
        let feat = ortrack_testing::max_abs_diff(&tr.backbone_feat, &g("backbone_feat"));
        assert!(feat < 1e-3, "{tag} backbone_feat {feat}");
        if full_trace {
            for (name, ours) in [
                ("tokens_in", &tr.tokens_in),
                ("block0_out", &tr.block0_out),
                ("block_last_out", &tr.block_last_out),
            ] {
                let d = ortrack_testing::max_abs_diff(ours, &g(name));
                // Same 1e-4 as backbone_feat/block outputs in README section 12.
                assert!(d < 1e-4, "{tag} {name} {d}");
            }
        }
        for (name, ours) in [
            ("score_map", &out.score),
            ("size_map", &out.size),
            ("offset_map", &out.offset),
        ] {
            let d = ortrack_testing::max_abs_diff(ours, &g(name));
            assert!(d < 1e-4, "{tag} {name} {d}");
        }
        let boxes = out.box_at(argmax_first(&out.score));
        let d = ortrack_testing::max_abs_diff(&boxes, &g("pred_boxes"));
        assert!(d < 1e-5, "{tag} pred_boxes {d}: {boxes:?}");
        let windowed: Vec<f32> = out.score.iter().zip(&hann).map(|(a, b)| a * b).collect();
        let boxes = out.box_at(argmax_first(&windowed));
        let d = ortrack_testing::max_abs_diff(&boxes, &g("pred_boxes_hann"));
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
    let Some(_) =
        ortrack_testing::full_fixtures("engine_parity::ortrack_deit_matches_reference_forward")
    else {
        return;
    };
    let dir = ortrack_testing::fixtures();
    check(
        "deit12",
        &dir.join("checkpoints/ortrack_deit.pth.tar"),
        true,
    );
}

#[test]
fn ortrack_d_deit_matches_reference_forward() {
    let Some(_) =
        ortrack_testing::full_fixtures("engine_parity::ortrack_d_deit_matches_reference_forward")
    else {
        return;
    };
    let dir = ortrack_testing::fixtures();
    check(
        "deit6",
        &dir.join("checkpoints/ortrack_d_deit.pth.tar"),
        false,
    );
}
