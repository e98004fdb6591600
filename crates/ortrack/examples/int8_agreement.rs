//! Per-frame agreement of the int8 engine with fp32 on the same crops.
//!
//! The fp32 tracker runs the bench-preset sequences (bundled demo model and its
//! guards); at every frame the int8 network also runs on the very same template
//! and search crops, and the two decoded outputs are compared. Unlike two separate
//! tracking runs, this does not depend on where the trajectories part: it measures
//! the int8 error that could make them part.
//!
//! Per seed it prints: the share of frames whose windowed peak cell differs; over
//! the others, the decoded box's largest coordinate difference in search-crop
//! pixels (mean, median, p99, max); the mean |confidence difference|; and the two
//! events that can send the trajectories apart: a guard decision that differs (the
//! bundled model holds its state below confidence 0.3 and its size below 0.5), and a
//! different peak cell while neither run holds.
//!
//! `cargo run --release --example int8_agreement -- [seeds (default 5,6,7,4242)] [sequences per seed]`

use ortrack::data::synth::{Preset, SequenceRenderer, SynthAssets, SynthConfig};
use ortrack::data::Frame;
use ortrack::engine::{FastNetwork, Precision};
use ortrack::network::{HeadMaps, ModelConfig, NetworkError, TrackingNetwork};
use ortrack::tracker::decode::decode_windowed;
use ortrack::tracker::Tracker;
use ortrack::Isa;

/// One frame's comparison.
#[derive(Clone, Copy)]
struct FrameDiff {
    /// The windowed peak is in another cell.
    cell_differs: bool,
    /// Largest box coordinate difference, search-crop pixels.
    box_px: f32,
    /// |confidence difference|.
    score: f32,
    /// A guard decision (hold, keep size) differs.
    guard_flip: bool,
    /// The peak is in another cell while neither run holds.
    moved: bool,
}

/// Prints one summary line over `fr`.
fn summary(label: &str, fr: &[FrameDiff]) {
    let n = fr.len().max(1) as f64;
    let pct = |k: usize| 100.0 * k as f64 / n;
    let cells = fr.iter().filter(|f| f.cell_differs).count();
    let mut d: Vec<f32> = fr
        .iter()
        .filter(|f| !f.cell_differs)
        .map(|f| f.box_px)
        .collect();
    d.sort_by(f32::total_cmp);
    let q = |p: f64| {
        d.get(((d.len().max(1) - 1) as f64 * p) as usize)
            .copied()
            .unwrap_or(0.0)
    };
    let mean = d.iter().sum::<f32>() / d.len().max(1) as f32;
    let score = fr.iter().map(|f| f.score).sum::<f32>() / n as f32;
    let flips = fr.iter().filter(|f| f.guard_flip).count();
    let moved = fr.iter().filter(|f| f.moved).count();
    let either = fr.iter().filter(|f| f.guard_flip || f.moved).count();
    println!(
        "{label}: {} frames; peak cell differs {:.2}%; box diff (same cell, crop px) mean {mean:.3} p50 {:.3} p99 {:.3} max {:.3}; |confidence diff| mean {score:.2e}; guard decision differs {flips}, peak moved while tracking {moved} ({:.2}% of frames)",
        fr.len(),
        pct(cells),
        q(0.5),
        q(0.99),
        q(1.0),
        pct(either),
    );
}

/// fp32 drives the tracker; int8 runs beside it on the same crops.
struct Shadow {
    fp32: FastNetwork,
    int8: FastNetwork,
    maps: HeadMaps,
    /// The tracker's Hann window (copied in once the tracker exists).
    window: Vec<f32>,
    response: Vec<f32>,
    frames: Vec<FrameDiff>,
    /// The guards' thresholds (`hold_below`, `keep_size_below`).
    guards: (f32, f32),
}

impl TrackingNetwork for Shadow {
    fn config(&self) -> &ModelConfig {
        self.fp32.config()
    }
    fn forward(&mut self, z: &[f32], x: &[f32], out: &mut HeadMaps) -> Result<(), NetworkError> {
        self.fp32.forward(z, x, out)?;
        self.int8.forward(z, x, &mut self.maps)?;
        let a = decode_windowed(out, &self.window, &mut self.response);
        let b = decode_windowed(&self.maps, &self.window, &mut self.response);
        let size = self.fp32.config().search_size as f32;
        let dbox = a
            .box_cxcywh
            .iter()
            .zip(&b.box_cxcywh)
            .map(|(p, q)| (p - q).abs() * size)
            .fold(0.0, f32::max);
        let (hold, keep) = self.guards;
        self.frames.push(FrameDiff {
            cell_differs: a.cell != b.cell,
            box_px: dbox,
            score: (a.score - b.score).abs(),
            guard_flip: (a.score < hold) != (b.score < hold)
                || (a.score < keep) != (b.score < keep),
            moved: a.cell != b.cell && a.score >= hold && b.score >= hold,
        });
        Ok(())
    }
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let seeds: Vec<u64> = args
        .next()
        .unwrap_or_else(|| "5,6,7,4242".into())
        .split(',')
        .map(|s| s.parse())
        .collect::<Result<_, _>>()?;
    let limit: Option<usize> = args.next().map(|s| s.parse()).transpose()?;
    let w = ortrack::bundled::weights()?;
    let cfg = w.config()?;
    let isa = Isa::detect();
    println!("bundled demo model, {isa}, one thread");
    let fp32 = FastNetwork::with_precision(&cfg, &w, 1, isa, Precision::Fp32)?;
    let int8 = FastNetwork::with_precision(&cfg, &w, 1, isa, Precision::Int8)?;
    let fs = cfg.search_feat_size();
    let params = ortrack::bundled::tracker_params();
    let shadow = Shadow {
        fp32,
        int8,
        maps: HeadMaps::zeros(fs),
        window: Vec::new(),
        response: Vec::new(),
        frames: Vec::new(),
        guards: (params.hold_below, params.keep_size_below),
    };
    let mut tracker = Tracker::new(shadow, params)?;
    let window = tracker.window().to_vec();
    tracker.network_mut().window = window;
    let mut start = 0;
    for seed in seeds {
        let mut sc = SynthConfig::preset(Preset::Bench);
        sc.seed = seed;
        let assets = SynthAssets::load(&sc)?;
        let n = limit.unwrap_or(sc.sequences).min(sc.sequences);
        for i in 0..n {
            let seq = SequenceRenderer::new(&sc, &assets, i)?;
            for f in seq {
                let (w, h) = f.image.dimensions();
                let frame = Frame::packed(f.image.as_raw(), w as usize, h as usize)?;
                if f.index == 0 {
                    let g = f.gt.ok_or("the first frame does not show the target")?;
                    tracker.initialize(&frame, [g.x as f64, g.y as f64, g.w as f64, g.h as f64])?;
                } else {
                    tracker.track(&frame)?;
                }
            }
        }
        let fr = &tracker.network().frames;
        summary(&format!("seed {seed}"), &fr[start..]);
        start = fr.len();
    }
    summary("all", &tracker.network().frames);
    Ok(())
}
