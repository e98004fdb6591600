//! One module per subcommand.

pub mod analyze;
pub mod distill;
pub mod mask;
pub mod profile;
pub mod synth;
pub mod train;
pub mod track;
