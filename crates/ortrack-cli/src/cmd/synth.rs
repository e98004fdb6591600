//! `ortrack synth`: the synthetic occlusion benchmark.

use std::path::PathBuf;

use anyhow::{Context, Result};
use ortrack::data::synth::{self, Layout, OcclusionLevel, Preset, SynthConfig};

/// Arguments of `ortrack synth`.
#[derive(clap::Args)]
pub struct Args {
    /// Output directory.
    #[arg(long)]
    pub out: PathBuf,
    /// Start from a preset (`tiny`: 3 short sequences for tests; `bench`: the
    /// 24-sequence occlusion benchmark); other options override its values.
    #[arg(long)]
    pub preset: Option<Preset>,
    /// Number of sequences [default: 10].
    #[arg(long)]
    pub sequences: Option<usize>,
    /// Frames per sequence [default: 300].
    #[arg(long)]
    pub frames: Option<usize>,
    /// Seed [default: 0].
    #[arg(long)]
    pub seed: Option<u64>,
    /// Output layout: uav123 or got10k [default: uav123].
    #[arg(long)]
    pub layout: Option<Layout>,
    /// Frame size WIDTHxHEIGHT [default: 640x360].
    #[arg(long)]
    pub size: Option<String>,
    /// Occlusion level: none, light, moderate, heavy or mixed [default: moderate].
    #[arg(long)]
    pub occlusion: Option<OcclusionLevel>,
    /// Directory of ground images (instead of procedural ground).
    #[arg(long)]
    pub backgrounds: Option<PathBuf>,
    /// Directory of target images (instead of procedural targets).
    #[arg(long)]
    pub targets: Option<PathBuf>,
    /// Camera motion blur.
    #[arg(long)]
    pub motion_blur: bool,
    /// No out-of-view events.
    #[arg(long)]
    pub no_out_of_view: bool,
    /// JPEG quality 1-100 [default: 90].
    #[arg(long)]
    pub quality: Option<u8>,
    /// Print the summary as JSON on stdout.
    #[arg(long)]
    pub json: bool,
    /// Clear a non-empty output directory first (without it, a non-empty
    /// directory is refused).
    #[arg(long)]
    pub force: bool,
}

/// Runs `ortrack synth`.
pub fn run(a: Args) -> Result<()> {
    let mut cfg = a.preset.map(SynthConfig::preset).unwrap_or_default();
    if let Some(v) = a.sequences {
        cfg.sequences = v;
    }
    if let Some(v) = a.frames {
        cfg.frames = v;
    }
    if let Some(v) = a.seed {
        cfg.seed = v;
    }
    if let Some(v) = a.layout {
        cfg.layout = v;
    }
    if let Some(s) = &a.size {
        (cfg.width, cfg.height) = synth::parse_size(s)?;
    }
    if let Some(v) = a.occlusion {
        cfg.occlusion = v;
    }
    if a.backgrounds.is_some() {
        cfg.backgrounds = a.backgrounds;
    }
    if a.targets.is_some() {
        cfg.targets = a.targets;
    }
    cfg.motion_blur |= a.motion_blur;
    if a.no_out_of_view {
        cfg.out_of_view = false;
    }
    if let Some(q) = a.quality {
        cfg.jpeg_quality = q;
    }
    cfg.validate()?;
    if a.force {
        synth::clear_output_dir(&cfg, &a.out)?;
    }
    let total = (cfg.sequences * cfg.frames) as u64;
    let bar = indicatif::ProgressBar::new(total).with_style(
        indicatif::ProgressStyle::with_template(
            "{spinner} synth [{bar:40}] {pos}/{len} frames ({per_sec}, eta {eta})",
        )
        .expect("valid template")
        .progress_chars("=> "),
    );
    let start = std::time::Instant::now();
    // The process-wide flag the signal handlers set is all that stops the CLI.
    let stop = ortrack::cancel::StopFlag::new();
    let summary = synth::generate_with_progress(&cfg, &a.out, &|n| bar.inc(n), &stop)
        .with_context(|| format!("generating into {}", a.out.display()))?;
    bar.finish_and_clear();
    let secs = start.elapsed().as_secs_f64();
    if a.json {
        println!("{}", serde_json::to_string_pretty(&summary)?);
    }
    let absent: usize = summary.sequences.iter().map(|s| s.absent_frames).sum();
    let partial: usize = summary
        .sequences
        .iter()
        .map(|s| s.partially_occluded_frames)
        .sum();
    tracing::info!(
        "wrote {} sequences, {} frames ({} absent, {} partially occluded) to {} in {:.1} s ({:.0} frames/s)",
        summary.sequences.len(),
        summary.total_frames(),
        absent,
        partial,
        a.out.display(),
        secs,
        summary.total_frames() as f64 / secs
    );
    Ok(())
}
