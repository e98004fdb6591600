//! `ortrack eval`: run the tracker over every sequence of a benchmark and write
//! pytracking-layout results (resumable; sequences in parallel).

use std::path::PathBuf;

use anyhow::{anyhow, Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use ortrack::backend::EngineKind;
use ortrack::eval::datasets::{self, BenchmarkKind, LoadOptions};
use ortrack::eval::runner::{run_benchmark, TrackError};
use ortrack::network::{Perturbed, TrackingNetwork};
use ortrack::tracker::Tracker;

/// Arguments of `ortrack eval`.
#[derive(clap::Args)]
pub struct Args {
    /// Benchmark layout: uav123, uav123_10fps, uav123-layout (alias synth), dtb70,
    /// uavdt, visdrone2018, otb, lasot, got10k-val.
    #[arg(long)]
    pub benchmark: String,
    /// The benchmark's root folder, as distributed.
    #[arg(long)]
    pub root: PathBuf,
    /// Tracker checkpoint: official `.pth.tar` / `.pth`, or ortrack `.safetensors`
    /// [default: the bundled demo model, trained on synthetic scenes only].
    #[arg(long)]
    pub checkpoint: Option<PathBuf>,
    /// Inference engine: `fast` (this crate's CPU engine) or `candle` (the
    /// reference implementation).
    #[arg(long, default_value = "fast")]
    pub engine: EngineKind,
    /// Arithmetic of the fast engine's linear layers: `fp32`, or `int8` (weights
    /// per output channel, activations per token, int32 accumulation).
    #[arg(long, default_value = "fp32")]
    pub precision: ortrack::Precision,
    /// Results folder (`<seq>.txt`, `<seq>_time.txt`); complete sequences are skipped.
    #[arg(long)]
    pub output: PathBuf,
    /// Sequences tracked at the same time (default: all cores).
    #[arg(long, default_value_t = 0)]
    pub jobs: usize,
    /// Inference threads per sequence.
    #[arg(long, default_value_t = 1)]
    pub threads: usize,
    /// Only these sequences (comma-separated; `uav_bike1` and `bike1` both match).
    #[arg(long, value_delimiter = ',')]
    pub sequences: Vec<String>,
    /// Sensitivity study: multiply every head-map value by `1 + EPS u`, `u` a
    /// reproducible hash in [-1, 1) (how far the benchmark moves from map changes
    /// of this relative size alone; `bench/int8_accuracy.py`).
    #[arg(long, value_name = "EPS", allow_negative_numbers = true)]
    pub perturb_maps: Option<f32>,
    /// The tracker's state-update guards.
    #[command(flatten)]
    pub tracker: crate::cmd::TrackerArgs,
}

/// Runs `ortrack eval`.
pub fn run(args: Args) -> Result<()> {
    if let Some(eps) = args.perturb_maps {
        ortrack::network::perturb::check_eps(eps).map_err(|e| anyhow!("--perturb-maps: {e}"))?;
    }
    let kind: BenchmarkKind = args
        .benchmark
        .parse()
        .map_err(|e| anyhow!("--benchmark {}: {e}", args.benchmark))?;
    // Only the selected sequences are read and checked: a broken sequence
    // elsewhere in the benchmark does not stop the run.
    let opts = LoadOptions {
        sequences: args.sequences.clone(),
        ..LoadOptions::with_frames()
    };
    let bench = datasets::load(kind, &args.root, &opts).with_context(|| {
        format!(
            "reading benchmark {} at {}",
            args.benchmark,
            args.root.display()
        )
    })?;
    let sequences = bench.sequences;
    if let Some(c) = &args.checkpoint {
        if !c.is_file() {
            return Err(anyhow!("--checkpoint {}: no such file", c.display()));
        }
    }
    // Read the weights once; build one network up front so that a bad checkpoint
    // fails before any work starts.
    let weights = crate::bundled::weights_or_bundled(args.checkpoint.as_deref())?;
    crate::bundled::network(&weights, args.engine, args.precision, args.threads)?;
    let jobs = crate::cmd::resolve_threads(args.jobs);
    let bar = ProgressBar::new(0);
    bar.set_style(
        ProgressStyle::with_template("{bar:40} {pos}/{len} frames  {per_sec}  ETA {eta}  {msg}")
            .expect("static progress template"),
    );
    let (engine, precision, threads) = (args.engine, args.precision, args.threads);
    let perturb = args.perturb_maps;
    let params = args.tracker.params(args.checkpoint.is_none());
    let summary = run_benchmark(
        &sequences,
        &args.output,
        jobs,
        || -> Result<Tracker<Box<dyn TrackingNetwork>>, TrackError> {
            let net = ortrack::backend::network_from_weights(&weights, engine, precision, threads)?;
            let net: Box<dyn TrackingNetwork> = match perturb {
                Some(eps) => Box::new(Perturbed::new(net, eps)?),
                None => net,
            };
            Ok(Tracker::new(net, params)?)
        },
        Some(&bar),
    )?;
    bar.finish_and_clear();
    println!(
        "{}: {} sequences tracked, {} already complete, {} frames, {} FPS per tracker; results in {}",
        kind.display_name(),
        summary.ran.len(),
        summary.skipped.len(),
        summary.frames,
        summary.fps().map_or("-".to_string(), |f| format!("{f:.1}")),
        args.output.display()
    );
    Ok(())
}
