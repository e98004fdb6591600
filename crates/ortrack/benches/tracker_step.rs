//! The non-network work of one tracking step on a 1280x720 frame: search crop
//! (`sample_target` with the OpenCV-exact resize), normalisation, Hann window,
//! decode, map back and clip. The network is replaced by one that copies fixed
//! maps, so what is timed is everything the tracker adds around the forward pass.
//!
//! Run: `cargo bench -p ortrack --bench tracker_step`.

use criterion::{criterion_group, criterion_main, Criterion};
use ortrack::data::FrameBuf;
use ortrack::network::ModelConfig;
use ortrack::network::{HeadMaps, NetworkError, TrackingNetwork};
use ortrack::preprocess::{CropSampler, Normalizer};
use ortrack::tracker::{Tracker, TrackerParams};
use std::hint::black_box;
use std::time::Duration;

/// Returns the same maps every call: a peak at the map centre with the
/// target's own size, so the box stays put from step to step.
struct FixedMaps {
    cfg: ModelConfig,
    maps: HeadMaps,
}

impl TrackingNetwork for FixedMaps {
    fn config(&self) -> &ModelConfig {
        &self.cfg
    }
    fn forward(&mut self, _: &[f32], _: &[f32], out: &mut HeadMaps) -> Result<(), NetworkError> {
        out.clone_from(&self.maps);
        Ok(())
    }
}

fn frame() -> FrameBuf {
    let (w, h) = (1280, 720);
    let data = (0..w * h * 3)
        .map(|i| ((i * 2654435761usize) >> 13) as u8)
        .collect();
    FrameBuf::from_raw(data, w, h).unwrap()
}

fn bench(c: &mut Criterion) {
    let f = frame();
    let v = f.view();
    // Target sizes: small (search crop 70 px, upscaled), typical UAV123
    // (278 px, about 1:1) and large (980 px, downscaled 3.8x).
    let targets = [
        ("small_20x15", 20.0, 15.0),
        ("typical_80x60", 80.0, 60.0),
        ("large_300x200", 300.0, 200.0),
    ];
    let mut g = c.benchmark_group("tracker_step");
    g.sample_size(30)
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(2));
    for (name, w, h) in targets {
        let bbox = [640.0 - w / 2.0, 360.0 - h / 2.0, w, h];
        let mut maps = HeadMaps::zeros(16);
        maps.score.iter_mut().for_each(|s| *s = 0.1);
        maps.score[8 * 16 + 8] = 0.9;
        let crop = f64::sqrt(w * h) * 4.0;
        maps.size[8 * 16 + 8] = (w / crop) as f32;
        maps.size[256 + 8 * 16 + 8] = (h / crop) as f32;
        let net = FixedMaps {
            cfg: ModelConfig::ortrack_deit(),
            maps,
        };
        let mut t = Tracker::new(net, TrackerParams::default()).unwrap();
        t.initialize(&v, bbox).unwrap();
        g.bench_function(format!("full_step_without_network/{name}"), |b| {
            b.iter(|| {
                t.set_state(bbox).unwrap();
                black_box(t.track(black_box(&v)).unwrap())
            })
        });
        let mut sampler = CropSampler::new();
        let mut out = vec![0u8; 3 * 256 * 256];
        g.bench_function(format!("search_crop/{name}"), |b| {
            b.iter(|| black_box(sampler.sample_into(&v, bbox, 4.0, 256, &mut out).unwrap()))
        });
    }
    let norm = Normalizer::imagenet();
    let crop = vec![77u8; 3 * 256 * 256];
    let mut out = vec![0f32; 3 * 256 * 256];
    g.bench_function("normalise_256", |b| {
        b.iter(|| norm.normalize_into(black_box(&crop), &mut out))
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
