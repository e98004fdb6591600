//! One module per subcommand.

pub mod bench;
pub mod profile;
pub mod synth;
