//! `ortrack train`: teacher training with occlusion-robust representations.

use std::path::PathBuf;

use anyhow::{bail, Result};
use ortrack::train::config::RunConfig;
use ortrack::train::session::{self, SessionOptions};
use ortrack::train::trainer::RunOptions;

/// Options shared by `ortrack train` and `ortrack distill`.
#[derive(clap::Args, Debug, Clone)]
pub struct RunArgs {
    /// Run configuration (reference `experiments/ortrack/*.yaml` schema).
    #[arg(long)]
    pub config: PathBuf,
    /// A training set folder, `NAME=DIR` (NAME as in DATA.TRAIN.DATASETS_NAME, e.g.
    /// `GOT10K_vottrain=/data/got10k`); `val.NAME=DIR` gives a validation-only folder.
    #[arg(long = "data", value_name = "NAME=DIR", required = true)]
    pub data: Vec<String>,
    /// Run directory: checkpoints/, metrics.jsonl, tensorboard/.
    #[arg(long)]
    pub output: PathBuf,
    /// Stop after this many optimiser steps in total (a checkpoint is written there).
    #[arg(long)]
    pub max_steps: Option<u64>,
    /// Continue from the latest checkpoint in RUN_DIR/checkpoints/.
    #[arg(long)]
    pub resume: bool,
    /// Config override `KEY.PATH=VALUE` (repeatable), e.g. `--set TRAIN.LR=1e-4`.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Device: `cpu`, or `cuda` / `cuda:N` (needs the `cuda` feature).
    #[arg(long, default_value = "cpu")]
    pub device: String,
    /// No progress bar (log lines instead).
    #[arg(long)]
    pub no_progress: bool,
}

/// Arguments of `ortrack train`.
#[derive(clap::Args, Debug)]
pub struct Args {
    #[command(flatten)]
    pub run: RunArgs,
}

impl RunArgs {
    /// The config with overrides, and the session options.
    pub fn resolve(&self) -> Result<(RunConfig, SessionOptions)> {
        let cfg = RunConfig::load(&self.config, &self.set)?;
        let mut data = Vec::new();
        for d in &self.data {
            let Some((name, dir)) = d.split_once('=') else {
                bail!("--data `{d}`: expected NAME=DIR");
            };
            data.push((name.trim().to_string(), PathBuf::from(dir)));
        }
        let device = session::parse_device(&self.device)?;
        Ok((
            cfg,
            SessionOptions {
                data,
                run: RunOptions {
                    output: self.output.clone(),
                    max_steps: self.max_steps,
                    resume: self.resume,
                    progress: !self.no_progress,
                },
                device,
            },
        ))
    }
}

/// Runs `ortrack train`.
pub fn run(args: Args) -> Result<()> {
    let (cfg, opts) = args.run.resolve()?;
    let summary = session::train(&cfg, &opts)?;
    print_summary("trained", &summary);
    Ok(())
}

/// The closing line of `train` and `distill`: steps, epoch, last checkpoint.
pub fn print_summary(verb: &str, summary: &ortrack::train::trainer::RunSummary) {
    println!(
        "{verb} {} steps (epoch {}); last checkpoint: {}",
        summary.global_step,
        summary.epoch,
        summary
            .last_checkpoint
            .as_ref()
            .map_or_else(|| "none".into(), |p| p.display().to_string())
    );
}
