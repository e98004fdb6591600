//! Throughput of the synthetic benchmark generator at 640x360 on one core:
//! planning + ground texture per sequence, rendering per frame, JPEG encoding per
//! frame, and the whole pipeline (frames/s = 1 / time per frame of `frame+jpeg`
//! plus the per-sequence setup divided by the frames of a sequence).
//!
//! Times are the benchmark thread's own CPU time (Linux `schedstat`; wall time
//! elsewhere), so that a busy shared machine does not inflate them.
//!
//! `cargo bench -p ortrack --bench synth`

use criterion::measurement::{Measurement, ValueFormatter, WallTime};
use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use ortrack::data::synth::{SequenceRenderer, SynthAssets, SynthConfig};
use std::time::{Duration, Instant};

/// CPU time of the calling thread, in nanoseconds, from the first field of
/// `/proc/thread-self/schedstat`; `None` where that file does not exist.
fn thread_cpu_ns() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    s.split_whitespace().next()?.parse().ok()
}

/// Criterion measurement: thread CPU time, falling back to wall time.
struct CpuTime {
    wall: WallTime,
    origin: Instant,
}

impl Measurement for CpuTime {
    type Intermediate = u64;
    type Value = u64;
    fn start(&self) -> u64 {
        thread_cpu_ns().unwrap_or_else(|| self.origin.elapsed().as_nanos() as u64)
    }
    fn end(&self, i: u64) -> u64 {
        self.start() - i
    }
    fn add(&self, a: &u64, b: &u64) -> u64 {
        a + b
    }
    fn zero(&self) -> u64 {
        0
    }
    fn to_f64(&self, v: &u64) -> f64 {
        *v as f64
    }
    fn formatter(&self) -> &dyn ValueFormatter {
        self.wall.formatter()
    }
}

fn config() -> SynthConfig {
    SynthConfig {
        sequences: 1,
        frames: 300,
        seed: 11,
        ..SynthConfig::default()
    }
}

fn bench(c: &mut Criterion<CpuTime>) {
    let cfg = config();
    let assets = SynthAssets::default();
    let mut g = c.benchmark_group("synth_640x360");
    g.sample_size(10)
        .measurement_time(Duration::from_secs(4))
        .warm_up_time(Duration::from_secs(1));
    g.bench_function("sequence_setup (plan + ground texture)", |b| {
        b.iter(|| SequenceRenderer::new(&cfg, &assets, 0).expect("valid config"))
    });
    let seq = SequenceRenderer::new(&cfg, &assets, 0).expect("valid config");
    g.throughput(Throughput::Elements(1));
    let mut t = 0;
    g.bench_function("render_frame", |b| {
        b.iter(|| {
            t = (t + 1) % cfg.frames;
            seq.render(t)
        })
    });
    let mut blurred = cfg.clone();
    blurred.motion_blur = true;
    let seq_blur = SequenceRenderer::new(&blurred, &assets, 0).expect("valid config");
    g.bench_function("render_frame_motion_blur", |b| {
        b.iter(|| {
            t = (t + 1) % cfg.frames;
            seq_blur.render(t)
        })
    });
    let frame = seq.render(100);
    g.bench_function("jpeg_encode_q90 (jpeg-encoder, scalar)", |b| {
        b.iter(|| ortrack::data::synth::encode_jpeg(&frame.image, 90).expect("encodes"))
    });
    g.bench_function("jpeg_encode_q90 (image crate, for comparison)", |b| {
        b.iter(|| {
            let mut out = Vec::new();
            let enc = image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, 90);
            frame.image.write_with_encoder(enc).expect("encodes");
            out
        })
    });
    g.finish();
}

criterion_group! {
    name = benches;
    config = Criterion::default().with_measurement(CpuTime { wall: WallTime, origin: Instant::now() });
    targets = bench
}
criterion_main!(benches);
