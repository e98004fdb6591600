//! The int8 engine (`Precision::Int8`) against the fp32 engine on the reference
//! fixtures: ORTrack-DeiT, ORTrack-D-DeiT, ORTrack-Eva and ORTrack-D-Eva at batch 1,
//! on every instruction set this CPU has, one and two threads.
//!
//! Tolerances. The fixture checkpoints are random, untrained networks (fixtures
//! README section 1), which amplify small perturbations far more than trained ones:
//! int8 moves their maps by up to ~0.14 where it moves the bundled (trained) demo
//! model's score map by 9e-3. Each int8 product quantises its input per token to 8
//! bits and its weights per output channel to 7 bits (`engine::qgemm`), about 1%
//! relative error per layer on these random weights, which the residual stream
//! carries through the blocks; attention's `P V` (probabilities as unsigned bytes, V
//! per channel in 7 bits) and the head's Winograd GEMMs add their own. The limits
//! are the measured maxima over the four fixture models, every ISA and both thread
//! counts, with 1.5x room:
//! - score map `SCORE_TOL` (measured 0.135), size map `SIZE_TOL` (0.048), offset
//!   map `OFFSET_TOL` (0.565 cells);
//! - the score peak: the same cell, or one whose fp32 score is within `SCORE_TOL` of
//!   the fp32 peak's (a near-tie can flip);
//! - the box decoded at the peak, when the cell is the same: `BOX_TOL` (normalised
//!   coordinates; measured 0.033, 8.5 px of a 256 px crop, ORTrack-Eva);
//! - the trained demo model's score map: `DEMO_TOL` (measured 8.8e-3).

use std::path::{Path, PathBuf};

use ortrack::checkpoint::Weights;
use ortrack::engine::{FastNetwork, Precision};
use ortrack::network::{argmax_first, HeadMaps, TrackingNetwork};
use ortrack::Isa;
use ortrack_testing::fixture_f32s as f32s;
use safetensors::SafeTensors;

const SCORE_TOL: f32 = 0.2;
const SIZE_TOL: f32 = 0.075;
const OFFSET_TOL: f32 = 0.85;
const BOX_TOL: f32 = 0.05;
const DEMO_TOL: f32 = 0.013;

fn max_abs(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

fn check(model: &str, ckpt: &Path, forward: &Path) {
    let bytes = std::fs::read(forward).unwrap();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let z = f32s(&st, "input.template");
    let x = f32s(&st, "input.search");
    let w = Weights::load(ckpt).unwrap();
    let cfg = w.config().unwrap();
    // The first sample of the fixture's inputs.
    let z = &z[..3 * cfg.template_size * cfg.template_size];
    let x = &x[..3 * cfg.search_size * cfg.search_size];
    let mut fp32 =
        FastNetwork::with_precision(&cfg, &w, 1, Isa::detect(), Precision::Fp32).unwrap();
    let mut want = HeadMaps::default();
    fp32.forward(z, x, &mut want).unwrap();
    let peak = argmax_first(&want.score);
    let mut first: Option<HeadMaps> = None;
    for isa in Isa::all_supported() {
        for threads in [1, 2] {
            let mut net =
                FastNetwork::with_precision(&cfg, &w, threads, isa, Precision::Int8).unwrap();
            assert_eq!(net.precision(), Precision::Int8);
            let tag = format!("{model} int8 {isa} t{threads}");
            let mut out = HeadMaps::default();
            net.forward(z, x, &mut out).unwrap();
            let ds = max_abs(&out.score, &want.score);
            let dz = max_abs(&out.size, &want.size);
            let dof = max_abs(&out.offset, &want.offset);
            let p = argmax_first(&out.score);
            let db = max_abs(&out.box_at(p), &want.box_at(peak));
            println!(
                "{tag}: score {ds:.2e} size {dz:.2e} offset {dof:.2e} box {db:.2e} (peak {p} / {peak})"
            );
            assert!(ds < SCORE_TOL, "{tag}: score map {ds}");
            assert!(dz < SIZE_TOL, "{tag}: size map {dz}");
            assert!(dof < OFFSET_TOL, "{tag}: offset map {dof}");
            if p == peak {
                assert!(db < BOX_TOL, "{tag}: box {db}");
            } else {
                let gap = want.score[peak] - want.score[p];
                assert!(
                    gap < SCORE_TOL,
                    "{tag}: peak {p} instead of {peak}, {gap} below it in fp32"
                );
            }
            // The int8 products are exact integers and the split of rows over threads
            // changes no row's arithmetic: one and two threads agree bit for bit.
            match &first {
                Some(f) if threads == 2 => {
                    assert_eq!(f.score, out.score, "{tag}: threads changed the result");
                    assert_eq!(f.size, out.size, "{tag}");
                    assert_eq!(f.offset, out.offset, "{tag}");
                }
                _ => first = Some(out.clone()),
            }
        }
        first = None;
    }
}

fn full(test: &str) -> Option<PathBuf> {
    ortrack_testing::full_fixtures(test)
}

#[test]
fn int8_deit_and_d_deit_stay_close_to_fp32() {
    let Some(dir) = full("int8_parity::int8_deit_and_d_deit_stay_close_to_fp32") else {
        return;
    };
    let fwd = dir.join("forward/forward.safetensors");
    check(
        "deit12",
        &dir.join("checkpoints/ortrack_deit.pth.tar"),
        &fwd,
    );
    check(
        "deit6",
        &dir.join("checkpoints/ortrack_d_deit.pth.tar"),
        &fwd,
    );
}

#[test]
fn int8_eva_and_d_eva_stay_close_to_fp32() {
    let Some(dir) = full("int8_parity::int8_eva_and_d_eva_stay_close_to_fp32") else {
        return;
    };
    let dir = dir.join("eva");
    let fwd = dir.join("forward/forward.safetensors");
    check("eva12", &dir.join("checkpoints/ortrack_eva.pth.tar"), &fwd);
    check("eva6", &dir.join("checkpoints/ortrack_d_eva.pth.tar"), &fwd);
}

#[test]
fn int8_demo_model_stays_close_to_fp32() {
    // The bundled model runs without the full fixtures: its own synthetic inputs.
    let w = ortrack::bundled::weights().unwrap();
    let cfg = w.config().unwrap();
    let mut fp32 =
        FastNetwork::with_precision(&cfg, &w, 1, Isa::detect(), Precision::Fp32).unwrap();
    let (z, x) = ortrack::engine::bench::synthetic_inputs(&fp32);
    let mut want = HeadMaps::default();
    fp32.forward(&z, &x, &mut want).unwrap();
    for isa in Isa::all_supported() {
        let mut net = FastNetwork::with_precision(&cfg, &w, 2, isa, Precision::Int8).unwrap();
        let mut out = HeadMaps::default();
        net.forward(&z, &x, &mut out).unwrap();
        let ds = max_abs(&out.score, &want.score);
        println!("demo int8 {isa}: score {ds:.2e}");
        assert!(ds < DEMO_TOL, "demo {isa}: score map {ds}");
        assert!(
            ds > 0.0,
            "int8 cannot equal fp32 exactly: is the int8 path running?"
        );
    }
}
