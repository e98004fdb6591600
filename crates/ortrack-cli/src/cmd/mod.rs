//! One module per subcommand.

pub mod analyze;
pub mod distill;
pub mod mask;
pub mod convert;
pub mod forward;
pub mod bench;
pub mod profile;
pub mod synth;
pub mod train;
pub mod track;
