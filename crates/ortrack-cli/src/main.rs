//! `ortrack`: the command-line interface.

mod cmd;

use clap::{Parser, Subcommand};

/// ORTrack: occlusion-robust real-time UAV tracking.
#[derive(Parser)]
#[command(name = "ortrack", version, about, long_about = None)]
struct Cli {
    /// Log filter (tracing `EnvFilter` syntax), e.g. `debug` or `ortrack=trace`.
    #[arg(long, global = true, default_value = "info", env = "ORTRACK_LOG")]
    log: String,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Print the network's parameter count and multiply-accumulates.
    Profile(cmd::profile::Args),
    /// Generate the synthetic UAV-like occlusion benchmark (UAV123 or GOT-10k layout).
    Synth(cmd::synth::Args),
    /// Time the network: forward latency, peak memory, per-stage profile.
    Bench(cmd::bench::Args),
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::new(&cli.log))
        .with_writer(std::io::stderr)
        .init();
    match cli.command {
        Command::Profile(a) => cmd::profile::run(a),
        Command::Synth(a) => cmd::synth::run(a),
        Command::Bench(a) => cmd::bench::run(a),
    }
}
