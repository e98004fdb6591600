//! The tracker's own arithmetic against the reference run (`fixtures/tracking`,
//! fixtures README section 8), independent of any network: a replay network
//! returns the reference's raw head maps frame by frame, so every state, resize
//! factor, decoded box and confidence must equal the stored ones bit for bit.
//! Also: the Hann window and the windowed decode against `fixtures/forward`.

use std::path::PathBuf;

use ortrack::data::{FrameBuf, FrameDir};
use ortrack::network::ModelConfig;
use ortrack::network::{HeadMaps, NetworkError, TrackingNetwork};
use ortrack::tracker::decode::decode_windowed;
use ortrack::tracker::{Tracker, TrackerParams};
use ortrack_testing::le_f32s as f32s;
use safetensors::SafeTensors;

/// Returns the stored maps of frame `t` at call `t`.
struct Replay {
    cfg: ModelConfig,
    /// `[frames][5][16][16]`: score, size w, size h, offset x, offset y.
    maps: Vec<f32>,
    next: usize,
}

impl TrackingNetwork for Replay {
    fn config(&self) -> &ModelConfig {
        &self.cfg
    }

    fn forward(
        &mut self,
        template: &[f32],
        search: &[f32],
        out: &mut HeadMaps,
    ) -> Result<(), NetworkError> {
        assert_eq!(template.len(), 3 * 128 * 128);
        assert_eq!(search.len(), 3 * 256 * 256);
        let m = &self.maps[self.next * 5 * 256..(self.next + 1) * 5 * 256];
        self.next += 1;
        out.feat_size = 16;
        out.score = m[..256].to_vec();
        out.size = m[256..768].to_vec();
        out.offset = m[768..1280].to_vec();
        Ok(())
    }
}

fn tracking_dir() -> PathBuf {
    ortrack_testing::fixtures().join("tracking")
}

fn frames() -> Vec<FrameBuf> {
    let dir = FrameDir::open(tracking_dir().join("data_seq/UAV123/synth_public")).unwrap();
    assert_eq!(dir.len(), 30);
    dir.iter().map(|f| f.unwrap()).collect()
}

fn record(model: &str) -> serde_json::Value {
    let j: serde_json::Value =
        serde_json::from_slice(&std::fs::read(tracking_dir().join("tracking.json")).unwrap())
            .unwrap();
    j[model].clone()
}

fn vec4(v: &serde_json::Value) -> [f64; 4] {
    let a: Vec<f64> = v
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    [a[0], a[1], a[2], a[3]]
}

fn replay(model: &str) -> Replay {
    let bytes = std::fs::read(tracking_dir().join(format!("{model}_maps.safetensors"))).unwrap();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let t = st.tensor("maps").unwrap();
    assert_eq!(t.shape(), [29, 5, 16, 16]);
    Replay {
        cfg: ModelConfig::ortrack_deit(),
        maps: f32s(t.data()),
        next: 0,
    }
}

fn check_trajectory(model: &str) {
    let frames = frames();
    let rec = record(model);
    let boxes: Vec<[f64; 4]> = rec["boxes_xywh"]
        .as_array()
        .unwrap()
        .iter()
        .map(vec4)
        .collect();
    assert_eq!(boxes.len(), 30);
    assert_eq!(vec4(&rec["init_box_xywh"]), boxes[0]);
    let mut tracker = Tracker::new(replay(model), TrackerParams::default()).unwrap();
    tracker.initialize(&frames[0].view(), boxes[0]).unwrap();
    for t in 1..30 {
        let p = tracker.track(&frames[t].view()).unwrap();
        let d = *tracker.last_step().unwrap();
        let at = format!("{model} frame index {t}");
        assert_eq!(
            d.search_geometry.crop_size as u64,
            rec["search_crop_sz"][t].as_u64().unwrap(),
            "{at}"
        );
        assert_eq!(
            d.search_resize_factor,
            rec["search_resize_factor"][t].as_f64().unwrap(),
            "{at}"
        );
        let top = rec["hann_response_top1_top2_idx1_idx2"][t]
            .as_array()
            .unwrap();
        assert_eq!(d.cell as u64, top[2].as_u64().unwrap(), "{at}: argmax cell");
        assert_eq!(p.score, top[0].as_f64().unwrap() as f32, "{at}: score");
        let pred = vec4(&rec["pred_box_crop_px_cxcywh"][t]);
        assert_eq!(d.pred_box_crop_px_cxcywh.map(f64::from), pred, "{at}");
        assert_eq!(
            d.box_before_clip_xywh,
            vec4(&rec["box_before_clip_xywh"][t]),
            "{at}"
        );
        // Bit-exact: the same float32/float64 operations in the same order.
        assert_eq!(p.bbox, boxes[t], "{at}: box");
    }
}

#[test]
fn replayed_maps_give_the_reference_trajectory_12_blocks() {
    let Some(_) = ortrack_testing::full_fixtures(
        "tracking_replay::replayed_maps_give_the_reference_trajectory_12_blocks",
    ) else {
        return;
    };
    check_trajectory("deit12");
}

#[test]
fn replayed_maps_give_the_reference_trajectory_6_blocks() {
    let Some(_) = ortrack_testing::full_fixtures(
        "tracking_replay::replayed_maps_give_the_reference_trajectory_6_blocks",
    ) else {
        return;
    };
    check_trajectory("deit6");
}

#[test]
fn hann_window_and_windowed_decode_match_the_reference() {
    let Some(_) = ortrack_testing::full_fixtures(
        "tracking_replay::hann_window_and_windowed_decode_match_the_reference",
    ) else {
        return;
    };
    let bytes =
        std::fs::read(ortrack_testing::fixtures().join("forward/forward.safetensors")).unwrap();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let get = |n: &str| f32s(st.tensor(n).unwrap().data());
    let want = get("hann");
    let window = ortrack::tracker::hann::hann2d(16);
    assert_eq!(window.len(), want.len());
    for (i, (g, w)) in window.iter().zip(&want).enumerate() {
        assert_eq!(g.to_bits(), w.to_bits(), "hann[{i}]");
    }
    let mut response = Vec::new();
    for model in ["deit12", "deit6"] {
        for (batch, n) in [("b1", 1), ("b3", 3)] {
            let score = get(&format!("{model}.{batch}.score_map"));
            let size = get(&format!("{model}.{batch}.size_map"));
            let offset = get(&format!("{model}.{batch}.offset_map"));
            let boxes = get(&format!("{model}.{batch}.pred_boxes_hann"));
            for b in 0..n {
                let maps = HeadMaps {
                    feat_size: 16,
                    score: score[b * 256..(b + 1) * 256].to_vec(),
                    size: size[b * 512..(b + 1) * 512].to_vec(),
                    offset: offset[b * 512..(b + 1) * 512].to_vec(),
                };
                let d = decode_windowed(&maps, &window, &mut response);
                assert_eq!(
                    &d.box_cxcywh[..],
                    &boxes[b * 4..(b + 1) * 4],
                    "{model}.{batch}[{b}]"
                );
            }
        }
    }
}
