//! The fast CPU inference engine: the same network as [`crate::model`], built for
//! batch-1 latency.
//!
//! - [`FastNetwork`] implements [`crate::tracker::TrackingNetwork`]; build it from
//!   any [`ParamSource`] (official key names) for any [`crate::model::ModelConfig`].
//! - Weights are packed once, at construction, into the GEMM microkernel's panel
//!   layout ([`gemm`]); BatchNorm is folded into the head's convolutions; every
//!   buffer is allocated at construction, so a forward pass does not allocate.
//! - Kernels are chosen at run time for AVX-512, AVX2 + FMA or plain Rust
//!   ([`cpu::Isa`]); a rayon pool of `threads` threads runs the GEMMs and attention.

pub mod cpu;
pub mod gemm;
pub mod kernels;
mod network;
pub mod params;
#[cfg(test)]
mod reference;

pub use cpu::Isa;
pub use network::{FastNetwork, Trace};
pub use params::{inference_param_shapes, ParamSource, SyntheticWeights};

/// Failure to build the engine.
#[derive(Debug, thiserror::Error)]
pub enum EngineError {
    /// A parameter the network needs is not in the source.
    #[error("parameter {name:?} is missing")]
    MissingParam {
        /// Official key name.
        name: String,
    },
    /// A parameter has the wrong shape.
    #[error("parameter {name:?} has shape {got:?}, expected {expected:?}")]
    ParamShape {
        /// Official key name.
        name: String,
        /// Shape the configuration implies.
        expected: Vec<usize>,
        /// Shape found.
        got: Vec<usize>,
    },
    /// The configuration cannot be built.
    #[error("model configuration: {0}")]
    Config(String),
    /// The thread pool could not be created.
    #[error("thread pool: {0}")]
    ThreadPool(String),
}
