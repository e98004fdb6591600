//! `ortrack bench`: forward latency, peak memory and a per-stage profile of a network,
//! and the fraction of the host's fp32 multiply-add peak the forward pass reaches
//! (`--peak`: that peak alone).

use std::path::PathBuf;

use anyhow::{Context, Result};
use ortrack::backend::{network_from_weights, EngineKind};
use ortrack::engine::bench::{fma_peak, peak_fraction, peak_rss_mb, time_forward, Latency};
use ortrack::engine::FastNetwork;
use ortrack::network::profile::profile;
use ortrack::network::TrackingNetwork;
use ortrack::tracker::TrackerParams;
use ortrack::Isa;

/// Arguments of `ortrack bench`.
#[derive(clap::Args)]
pub struct Args {
    /// Checkpoint (.pth.tar / .pth / .safetensors) [default: the bundled demo model].
    #[arg(long)]
    pub checkpoint: Option<PathBuf>,
    /// Inference engine.
    #[arg(long, default_value = "fast")]
    pub engine: EngineKind,
    /// Arithmetic of the fast engine's linear layers: `fp32`, or `int8` (weights
    /// per output channel, activations per token, int32 accumulation).
    #[arg(long, default_value = "fp32")]
    pub precision: ortrack::Precision,
    /// Worker threads (default: all cores).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Timed forward passes (after the warm-up).
    #[arg(long, default_value_t = 50)]
    pub iters: usize,
    /// Untimed warm-up passes.
    #[arg(long, default_value_t = 5)]
    pub warmup: usize,
    /// Print one JSON object instead of text.
    #[arg(long)]
    pub json: bool,
    /// Also print the mean time of every stage (fast engine only).
    #[arg(long)]
    pub profile: bool,
    /// Frames of the synthetic demo sequence tracked for the end-to-end FPS
    /// (0: skip that measurement).
    #[arg(long, default_value_t = 150)]
    pub track_frames: usize,
    /// Only measure the host's fp32 multiply-add peak (GFLOP/s at 1 and --threads
    /// threads, at the instruction set the engine uses) and print it.
    #[arg(long)]
    pub peak: bool,
}

/// End-to-end tracking speed: the first `frames` frames of the demo's synthetic
/// sequence (each rendered in memory before its step; rendering is not timed), tracked
/// from the ground truth of frame 0; frames / seconds spent in the tracker
/// (cropping, normalisation, network, decoding), initialisation excluded.
fn track_fps(net: Box<dyn TrackingNetwork>, frames: usize) -> Result<f64> {
    let cfg = ortrack::demo::demo_synth_config();
    let assets = ortrack::data::synth::SynthAssets::load(&cfg)?;
    let r = ortrack::data::synth::SequenceRenderer::new(&cfg, &assets, 0)?;
    let name = r.name().to_string();
    let s = ortrack::demo::track_frames(
        &name,
        net,
        TrackerParams::default(),
        r.take(frames.clamp(2, cfg.frames)),
        |_, _| {},
    )?;
    let t: f64 = s.times[1..].iter().sum();
    Ok((s.times.len() - 1) as f64 / t.max(1e-12))
}

/// Runs `ortrack bench`.
pub fn run(args: Args) -> Result<()> {
    anyhow::ensure!(args.iters > 0, "--iters must be at least 1");
    let threads = args
        .threads
        .unwrap_or_else(|| crate::cmd::resolve_threads(0));
    anyhow::ensure!(threads > 0, "--threads must be at least 1");
    if args.peak {
        return print_peak(threads, args.json);
    }
    let weights = crate::bundled::weights_or_bundled(args.checkpoint.as_deref())?;
    let load = || format!("building the network from {}", weights.source());
    let mut stages: Vec<(String, f64)> = Vec::new();
    let ms = if args.profile {
        anyhow::ensure!(
            args.engine == EngineKind::Fast,
            "--profile needs --engine fast"
        );
        let cfg = weights.config().with_context(load)?;
        let isa = ortrack::Isa::detect();
        let mut net = FastNetwork::with_precision(&cfg, &weights, threads, isa, args.precision)
            .with_context(load)?;
        time_forward(&mut net, args.warmup, args.iters, |net| {
            let prof = net.last_profile();
            if stages.is_empty() {
                stages = prof.iter().map(|(n, _)| (n.clone(), 0.0)).collect();
            }
            for (acc, (_, s)) in stages.iter_mut().zip(&prof) {
                acc.1 += s * 1e3 / args.iters as f64;
            }
        })?
    } else {
        let mut net: Box<dyn TrackingNetwork> =
            network_from_weights(&weights, args.engine, args.precision, threads)
                .with_context(load)?;
        time_forward(&mut net, args.warmup, args.iters, |_| {})?
    };
    let lat = Latency::from_samples(&ms).context("no timed passes")?;
    let macs = profile(&weights.config().with_context(load)?).macs;
    let peak = fma_peak(Isa::detect(), threads);
    let fraction = peak_fraction(macs, lat.median, peak.gflops);
    let rss = peak_rss_mb();
    let fps = if args.track_frames > 0 {
        let net = network_from_weights(&weights, args.engine, args.precision, threads)
            .with_context(load)?;
        Some(track_fps(net, args.track_frames).context("end-to-end tracking")?)
    } else {
        None
    };
    // The int8 kernels `network_from_weights` picks (the same detection).
    let int8_kernels = (args.engine == EngineKind::Fast
        && args.precision == ortrack::Precision::Int8)
        .then(|| ortrack::engine::Int8Kernels::best(Isa::detect()).to_string());
    if args.json {
        let j = serde_json::json!({
            "engine": args.engine.to_string(),
            "precision": args.precision.to_string(),
            "int8_kernels": int8_kernels,
            "threads": threads,
            "forward_ms": lat,
            "track_fps": fps,
            "peak_rss_mb": rss,
            "macs": macs,
            "peak_gflops": peak.gflops,
            "peak_isa": peak.isa,
            "peak_fraction": fraction,
        });
        println!("{j}");
    } else {
        println!(
            "{} engine ({}), {threads} thread(s), {} timed passes: forward median {:.2} ms (p10 {:.2}, p90 {:.2}), {:.1} FPS forward-only",
            args.engine,
            args.precision,
            ms.len(),
            lat.median,
            lat.p10,
            lat.p90,
            1e3 / lat.median
        );
        match fps {
            Some(f) => println!(
                "end-to-end tracking: {f:.1} FPS over {} frames of the synthetic demo sequence (crop, normalise, forward, decode)",
                args.track_frames.clamp(2, 300) - 1
            ),
            None => println!("end-to-end tracking: not measured (--track-frames 0)"),
        }
        if let Some(k) = &int8_kernels {
            println!("int8 kernels: {k}");
        }
        if let Some(r) = rss {
            println!("peak RSS {r:.1} MiB");
        }
        println!(
            "peak fraction {}: {:.1} GFLOP/s achieved (2 x {:.3} GMAC per forward at the median) of the host's {threads}-thread fp32 FMA peak {:.1} GFLOP/s ({})",
            fraction.map_or("n/a".to_string(), |f| format!("{:.1}%", 100.0 * f)),
            2.0 * macs as f64 / (lat.median * 1e-3) / 1e9,
            macs as f64 / 1e9,
            peak.gflops,
            peak.isa
        );
    }
    if args.profile {
        print_profile(&stages);
    }
    Ok(())
}

/// `--peak`: the multiply-add peak at 1 and `threads` threads.
fn print_peak(threads: usize, json: bool) -> Result<()> {
    let p = fma_peak(Isa::detect(), threads);
    if json {
        let j = serde_json::json!({
            "isa": p.isa,
            "kernel": p.kernel,
            "threads": p.threads,
            "peak_gflops_1_thread": p.gflops_1_thread,
            "peak_gflops": p.gflops,
        });
        println!("{j}");
    } else {
        println!(
            "fp32 FMA peak ({}: {}): {:.1} GFLOP/s on 1 thread, {:.1} GFLOP/s on {} threads",
            p.isa, p.kernel, p.gflops_1_thread, p.gflops, p.threads
        );
    }
    Ok(())
}

/// Per-stage means, then the per-block parts summed over blocks.
fn print_profile(stages: &[(String, f64)]) {
    let total: f64 = stages.iter().map(|s| s.1).sum();
    println!("\nper-stage profile (mean ms over the timed passes; sum {total:.2} ms):");
    for (name, ms) in stages {
        println!("  {name:<48} {ms:8.3}  {:5.1}%", 100.0 * ms / total);
    }
    let mut parts: Vec<(String, f64)> = Vec::new();
    for (name, ms) in stages.iter().filter(|s| s.0.starts_with("block")) {
        let rest = name.trim_start_matches("block").trim_start();
        let part = rest.split_once(' ').map_or(rest, |(_, p)| p).to_string();
        match parts.iter_mut().find(|p| p.0 == part) {
            Some(p) => p.1 += ms,
            None => parts.push((part, *ms)),
        }
    }
    println!("\nsummed over all blocks:");
    for (part, ms) in &parts {
        println!("  {part:<48} {ms:8.3}  {:5.1}%", 100.0 * ms / total);
    }
}
