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
