//! End-to-end tracking parity (fixtures README section 8): the official-format
//! checkpoints, the fixture sequence's 30 PNG frames, our crops, network and
//! tracker; every box within 1e-2 px of the reference's stored state.
//!
//! Tolerance: the reference itself moves by at most 0.0013 px under float64 or
//! 1e-6 input noise (README section 8), while a single flipped argmax moves a
//! box by > 1 px; 1e-2 px separates "float rounding" from "a real difference".

use std::path::PathBuf;

use ortrack::data::{FrameBuf, FrameDir};
use ortrack::engine::FastNetwork;
use ortrack::network::TrackingNetwork;
use ortrack::tracker::{Tracker, TrackerParams};
use ortrack_testing::max_box_diff as max_diff;

/// Per-frame tolerance in pixels (see the module comment).
const TOL_PX: f64 = 1e-2;

fn fixtures() -> PathBuf {
    ortrack_testing::fixtures()
}

fn frames() -> Vec<FrameBuf> {
    let dir = FrameDir::open(fixtures().join("tracking/data_seq/UAV123/synth_public")).unwrap();
    assert_eq!(dir.len(), 30);
    dir.iter().map(|f| f.unwrap()).collect()
}

fn reference(model: &str) -> (Vec<[f64; 4]>, Vec<f64>) {
    let r = ortrack_testing::reference_track(&ortrack_testing::fixtures(), model);
    (r.boxes, r.hann_response_rel_margin)
}

fn checkpoint(model: &str) -> PathBuf {
    fixtures().join(match model {
        "deit12" => "checkpoints/ortrack_deit.pth.tar",
        _ => "checkpoints/ortrack_d_deit.pth.tar",
    })
}

/// The networks under test for one checkpoint.
fn networks(model: &str) -> Vec<(&'static str, Box<dyn TrackingNetwork>)> {
    vec![(
        "engine",
        Box::new(FastNetwork::load(checkpoint(model), 1).unwrap()) as Box<dyn TrackingNetwork>,
    )]
}

/// Tracks all 30 frames from the initial box, propagating our own state.
fn full_run(model: &str) {
    let frames = frames();
    let (want, _) = reference(model);
    for (name, net) in networks(model) {
        let mut t = Tracker::new(net, TrackerParams::default()).unwrap();
        t.initialize(&frames[0].view(), want[0]).unwrap();
        let mut worst = 0.0f64;
        for i in 1..30 {
            let got = t.track(&frames[i].view()).unwrap().bbox;
            let d = max_diff(got, want[i]);
            worst = worst.max(d);
            assert!(
                d <= TOL_PX,
                "{model}/{name}: frame index {i} off by {d} px: {got:?} vs {:?}",
                want[i]
            );
        }
        eprintln!("{model}/{name}: 29 tracked frames, max |box - reference| = {worst:e} px");
    }
}

/// Tracks each frame from the reference's previous state, so a difference is
/// pinned to the first frame that shows it instead of propagating.
fn stepwise(model: &str) {
    let frames = frames();
    let (want, margins) = reference(model);
    for (name, net) in networks(model) {
        let mut t = Tracker::new(net, TrackerParams::default()).unwrap();
        t.initialize(&frames[0].view(), want[0]).unwrap();
        let mut bad = Vec::new();
        for i in 1..30 {
            t.set_state(want[i - 1]).unwrap();
            let got = t.track(&frames[i].view()).unwrap().bbox;
            let d = max_diff(got, want[i]);
            if d > TOL_PX {
                bad.push(format!(
                    "frame index {i}: off by {d:.4} px (reference top-1/top-2 margin {:.4})",
                    margins[i]
                ));
            }
        }
        assert!(
            bad.is_empty(),
            "{model}/{name}: first divergence at {}; all: {bad:?}",
            bad[0]
        );
    }
}

#[test]
fn end_to_end_12_blocks() {
    let Some(_) = ortrack_testing::full_fixtures("tracking_end_to_end::end_to_end_12_blocks")
    else {
        return;
    };
    full_run("deit12");
}

#[test]
fn end_to_end_6_blocks() {
    let Some(_) = ortrack_testing::full_fixtures("tracking_end_to_end::end_to_end_6_blocks") else {
        return;
    };
    full_run("deit6");
}

#[test]
fn each_frame_from_the_reference_state_12_blocks() {
    let Some(_) = ortrack_testing::full_fixtures(
        "tracking_end_to_end::each_frame_from_the_reference_state_12_blocks",
    ) else {
        return;
    };
    stepwise("deit12");
}

#[test]
fn each_frame_from_the_reference_state_6_blocks() {
    let Some(_) = ortrack_testing::full_fixtures(
        "tracking_end_to_end::each_frame_from_the_reference_state_6_blocks",
    ) else {
        return;
    };
    stepwise("deit6");
}
