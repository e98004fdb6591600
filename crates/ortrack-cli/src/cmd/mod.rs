//! One module per subcommand.

pub mod analyze;
pub mod convert;
pub mod forward;
pub mod profile;
pub mod synth;
