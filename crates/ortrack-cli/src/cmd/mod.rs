//! One module per subcommand.

pub mod analyze;
pub mod mask;
pub mod profile;
pub mod synth;
