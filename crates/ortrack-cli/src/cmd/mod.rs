//! One module per subcommand.

pub mod analyze;
pub mod bench;
pub mod convert;
pub mod demo;
pub mod distill;
pub mod eval;
pub mod forward;
pub mod mask;
pub mod profile;
pub mod synth;
pub mod track;
pub mod train;

/// `n` (threads, jobs), or every core the machine offers when it is 0.
pub fn resolve_threads(n: usize) -> usize {
    if n == 0 {
        std::thread::available_parallelism().map_or(1, |c| c.get())
    } else {
        n
    }
}
