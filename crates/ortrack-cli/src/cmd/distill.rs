//! `ortrack distill`: a student distilled from a teacher with AFKD.

use std::path::PathBuf;

use anyhow::Result;
use ortrack::train::session::{self, StudentInit};

use super::train::RunArgs;

/// Arguments of `ortrack distill`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// The frozen teacher: a checkpoint of `ortrack train` (or an official `.pth.tar`).
    #[arg(long)]
    pub teacher: PathBuf,
    /// Student initialisation: `imagenet` (first blocks of MODEL.PRETRAIN_FILE) or
    /// `teacher` (the teacher's first blocks and head); default TRAIN.AFKD.STUDENT_INIT.
    #[arg(long, value_parser = ["imagenet", "teacher"])]
    pub student_init: Option<String>,
    #[command(flatten)]
    pub run: RunArgs,
}

/// Runs `ortrack distill`.
pub fn run(args: Args) -> Result<()> {
    let (cfg, opts) = args.run.resolve()?;
    let init = match args
        .student_init
        .as_deref()
        .unwrap_or(cfg.train.afkd.student_init.as_str())
    {
        "teacher" => StudentInit::Teacher,
        _ => StudentInit::ImageNet,
    };
    let summary = session::distill(&cfg, &opts, &args.teacher, init)?;
    super::train::print_summary("distilled", &summary);
    Ok(())
}
