//! `ortrack profile`: parameters and MACs of a network.

use anyhow::Result;

/// Arguments of `ortrack profile`.
#[derive(clap::Args)]
pub struct Args {
    /// Use the 6-block student preset instead of the 12-block teacher.
    #[arg(long)]
    pub student: bool,
}

/// Runs `ortrack profile`.
pub fn run(args: Args) -> Result<()> {
    let cfg = if args.student {
        ortrack::model::ModelConfig::ortrack_d_deit()
    } else {
        ortrack::model::ModelConfig::ortrack_deit()
    };
    println!("{}", serde_json::to_string_pretty(&cfg)?);
    Ok(())
}
