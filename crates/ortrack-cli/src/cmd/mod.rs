//! One module per subcommand.

pub mod analyze;
pub mod profile;
pub mod synth;
pub mod track;
