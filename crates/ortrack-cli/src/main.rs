//! `ortrack`: the command-line interface.

mod bundled;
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
    /// Score raw tracking results on a benchmark (tables, JSON, CSV, plots).
    Analyze(cmd::analyze::Args),
    /// Track a held-out synthetic sequence with the bundled demo model: GIF, boxes, AUC vs a baseline.
    Demo(cmd::demo::Args),
    /// Statistics and example renderings of the ORR masking operators (m_C, m_U).
    Mask(cmd::mask::Args),
    /// Print the network's parameter count and multiply-accumulates.
    Profile(cmd::profile::Args),
    /// Generate the synthetic UAV-like occlusion benchmark (UAV123 or GOT-10k layout).
    Synth(cmd::synth::Args),
    /// Train a teacher with occlusion-robust representations (ORR).
    Train(cmd::train::Args),
    /// Distil a student from a trained teacher with AFKD.
    Distill(cmd::distill::Args),
    /// Run the tracker over a benchmark; write pytracking-layout results (resumable).
    Eval(cmd::eval::Args),
    /// Follow one target through a directory of frames; write its boxes.
    Track(cmd::track::Args),
    /// Run one batched forward pass of the network on saved inputs (parity/debugging).
    Forward(cmd::forward::Args),
    /// Convert a checkpoint to self-describing safetensors (config in the metadata).
    Convert(cmd::convert::Args),
    /// Time the network: forward latency, peak memory, per-stage profile.
    Bench(cmd::bench::Args),
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::new(&cli.log))
        .with_writer(std::io::stderr)
        .init();
    if let Err(e) = ortrack::cancel::install_signal_handlers() {
        tracing::warn!("cannot install the SIGINT / SIGTERM handlers: {e}");
    }
    let result = run(cli.command);
    // Interrupted by a signal: 128 + signal (130 for SIGINT, 143 for SIGTERM),
    // whether the command noticed it as an error or finished its last step.
    let interrupted = ortrack::cancel::requested();
    if let Err(e) = &result {
        eprintln!("Error: {e:?}");
    }
    match (interrupted, result) {
        (Some(i), _) => std::process::ExitCode::from(i.exit_code() as u8),
        (None, Ok(())) => std::process::ExitCode::SUCCESS,
        (None, Err(_)) => std::process::ExitCode::FAILURE,
    }
}

fn run(command: Command) -> anyhow::Result<()> {
    match command {
        Command::Analyze(a) => cmd::analyze::run(a),
        Command::Demo(a) => cmd::demo::run(a),
        Command::Mask(a) => cmd::mask::run(a),
        Command::Profile(a) => cmd::profile::run(a),
        Command::Synth(a) => cmd::synth::run(a),
        Command::Train(a) => cmd::train::run(a),
        Command::Distill(a) => cmd::distill::run(a),
        Command::Track(a) => cmd::track::run(a),
        Command::Eval(a) => cmd::eval::run(a),
        Command::Forward(a) => cmd::forward::run(a),
        Command::Convert(a) => cmd::convert::run(a),
        Command::Bench(a) => cmd::bench::run(a),
    }
}
