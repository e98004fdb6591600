//! Video decoding speed on one core: H.264 decoding (OpenH264) plus YUV->RGB
//! conversion, per frame, for 640x360 and 1280x720; and the conversion alone, at
//! every instruction set the CPU has (`scalar`, `avx2`, ...).
//!
//! The clips are 48 frames of a synthetic UAV sequence (camera panning over
//! textured ground), encoded by ortrack's own writer (OpenH264, constrained
//! baseline, QP 20..26, an IDR frame every 50 frames) into a temporary file
//! before timing. Each iteration opens the file and decodes every frame, so
//! a frame's time includes its share of reading the file.
//!
//! Times are the benchmark thread's own CPU time (Linux `schedstat`; wall time
//! elsewhere), so a busy shared machine does not inflate them.
//!
//! Then a real encoder's output: `tests/data/video/bench_high_640x360.mp4` (x264
//! High profile, CRF 23, 3 B-frames, 48 frames of a synthetic UAV sequence; see
//! that folder's README), CABAC and B-frames being heavier to decode than the
//! writer's baseline clips. `ORTRACK_BENCH_VIDEOS=a.mp4,b.mov` adds one group per listed file (any
//! video `ortrack track --video` reads: an x264 High-profile file, a drone's
//! recording), timed the same way, so the speed on a user's own content can
//! be measured beside the synthetic clips.
//!
//! `cargo bench -p ortrack --bench video_decode`

use std::io::BufWriter;
use std::path::Path;
use std::time::{Duration, Instant};

use criterion::measurement::{Measurement, ValueFormatter, WallTime};
use criterion::{criterion_group, criterion_main, BenchmarkGroup, Criterion, Throughput};
use ortrack::data::synth::{SequenceRenderer, SynthAssets, SynthConfig};
use ortrack::data::video::colour::{yuv420_to_rgb_with, ColourSpec, Yuv420};
use ortrack::data::video::{FrameSource, Mp4VideoWriter, VideoError};
use ortrack::data::FrameBuf;
use ortrack::Isa;

/// CPU time of the calling thread, in nanoseconds (`/proc/thread-self/schedstat`).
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

const FRAMES: usize = 48;

/// Writes a synthetic clip of `width x height` to a temporary file.
fn clip(width: u32, height: u32) -> tempfile::NamedTempFile {
    let cfg = SynthConfig {
        sequences: 1,
        frames: FRAMES,
        seed: 5,
        width,
        height,
        ..SynthConfig::default()
    };
    let seq = SequenceRenderer::new(&cfg, &SynthAssets::default(), 0).expect("valid config");
    let tmp = tempfile::Builder::new()
        .suffix(".mp4")
        .tempfile()
        .expect("temp file");
    let mut w = Mp4VideoWriter::new(BufWriter::new(tmp.reopen().expect("reopen")), 25.0);
    for t in 0..FRAMES {
        w.write(&FrameBuf::from(seq.render(t).image))
            .expect("encodes");
    }
    w.finish().expect("finishes");
    tmp
}

fn bench(c: &mut Criterion<CpuTime>) {
    eprintln!(
        "OpenH264 SIMD kernels (nasm found at build time): {}",
        env!("ORTRACK_BUILD_NASM")
    );
    for (w, h) in [(640u32, 360u32), (1280, 720)] {
        let file = clip(w, h);
        let mut g = clip_group(c, format!("video_{w}x{h}"), FRAMES);
        g.bench_function("h264_decode+yuv_to_rgb (per clip)", |b| {
            b.iter(|| assert_eq!(decode_all(file.path()), FRAMES))
        });
        let (w, h) = (w as usize, h as usize);
        let planes: Vec<u8> = (0..w * h * 3 / 2).map(|i| (i * 7 % 251) as u8).collect();
        let yuv = Yuv420 {
            y: &planes[..w * h],
            u: &planes[w * h..w * h * 5 / 4],
            v: &planes[w * h * 5 / 4..],
            y_stride: w,
            uv_stride: w / 2,
            width: w,
            height: h,
        };
        let mut rgb = vec![0u8; 3 * w * h];
        g.throughput(Throughput::Elements(1));
        // The conversion at each instruction set this CPU has (scalar first: the
        // baseline of the same run).
        for isa in Isa::all_supported() {
            g.bench_function(
                format!("yuv_to_rgb only, {} (per frame)", isa.level()),
                |b| b.iter(|| yuv420_to_rgb_with(isa, &yuv, ColourSpec::default(), &mut rgb)),
            );
        }
        g.finish();
    }
    let committed = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/data/video/bench_high_640x360.mp4"
    );
    let listed = std::env::var("ORTRACK_BENCH_VIDEOS").unwrap_or_default();
    let files = std::iter::once(committed).chain(listed.split(',').filter(|p| !p.is_empty()));
    for path in files.map(Path::new) {
        let frames = decode_all(path);
        let name = path.file_name().unwrap_or_default().to_string_lossy();
        let mut g = clip_group(c, format!("video_file/{name}"), frames);
        g.bench_function("h264_decode+yuv_to_rgb (per clip)", |b| {
            b.iter(|| assert_eq!(decode_all(path), frames))
        });
        g.finish();
    }
}

/// A benchmark group timing whole clips of `frames` frames (throughput per frame).
fn clip_group(
    c: &mut Criterion<CpuTime>,
    name: String,
    frames: usize,
) -> BenchmarkGroup<'_, CpuTime> {
    let mut g = c.benchmark_group(name);
    g.sample_size(10)
        .measurement_time(Duration::from_secs(5))
        .warm_up_time(Duration::from_secs(1))
        .throughput(Throughput::Elements(frames as u64));
    g
}

/// Opens `path` and decodes every frame to RGB; the number of frames.
fn decode_all(path: &Path) -> usize {
    let fail = |e: VideoError| -> ! { panic!("{}: {e}", path.display()) };
    let mut src = FrameSource::open(path).unwrap_or_else(|e| fail(e));
    let mut n = 0;
    while src.next_frame().unwrap_or_else(|e| fail(e)).is_some() {
        n += 1;
    }
    n
}

criterion_group! {
    name = benches;
    config = Criterion::default().with_measurement(CpuTime { wall: WallTime, origin: Instant::now() });
    targets = bench
}
criterion_main!(benches);
