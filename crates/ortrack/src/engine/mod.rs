//! The fast CPU inference engine: the same network as [`crate::model`], built for
//! batch-1 latency.
//!
//! - [`FastNetwork`] implements [`crate::tracker::TrackingNetwork`]; build it from
//!   any [`ParamSource`] (official key names) for any [`crate::model::ModelConfig`].
//! - Weights are packed once, at construction, into the GEMM microkernel's panel
//!   layout ([`gemm`]); BatchNorm is folded into the head's convolutions; every
//!   buffer is allocated at construction, so a forward pass does not allocate.
//! - Kernels are chosen at run time for AVX-512, AVX2 + FMA or plain Rust through an
//!   [`Isa`](crate::Isa) token; a fork-join pool of `threads` threads (`pool`) runs
//!   the GEMMs and attention. The kernel modules (`gemm`, `kernels`, `pool`,
//!   `winograd`) are private to the crate: their unsafe entry points are reachable
//!   only from this module's code, which upholds their contracts.
//!
//! What safe code outside the crate cannot do (each block fails to compile):
//!
//! ```compile_fail,E0603
//! // The row kernels take an `Isa` and run its instructions: not reachable.
//! let mut row = [0f32; 16];
//! ortrack::engine::kernels::softmax(ortrack::Isa::scalar(), &mut row);
//! ```
//!
//! ```compile_fail,E0603
//! // The fork-join pool publishes jobs through one unsynchronised slot: private.
//! let pool = ortrack::engine::pool::Workers::new(2);
//! ```
//!
//! ```compile_fail,E0277
//! // A network owns its pool, which is not `Sync`: it cannot be shared between
//! // threads (it can be moved to one).
//! fn shared<T: Sync>() {}
//! shared::<ortrack::engine::FastNetwork>();
//! ```
//!
//! ```
//! // Moving one to another thread is fine.
//! fn sent<T: Send>() {}
//! sent::<ortrack::engine::FastNetwork>();
//! ```

pub mod bench;
mod gemm;
mod kernel_bench;
mod kernels;
mod network;
pub mod params;
mod pool;
#[cfg(test)]
mod reference;
mod winograd;

use std::path::Path;

use crate::model::{ModelError, OrTrack, Weights, WeightsError};
use crate::tracker::TrackingNetwork;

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
    /// The checkpoint could not be read.
    #[error(transparent)]
    Weights(#[from] WeightsError),
    /// The candle network could not be built.
    #[error(transparent)]
    Model(#[from] ModelError),
}

impl ParamSource for Weights {
    fn param(&self, name: &str, shape: &[usize]) -> Result<&[f32], EngineError> {
        Ok(&self.require(name, shape)?.data)
    }
}

/// Which implementation of the ORTrack network runs the forward passes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum EngineKind {
    /// [`FastNetwork`], this module's engine (the default).
    #[default]
    Fast,
    /// The candle network of [`crate::model`] on the CPU (the reference
    /// implementation; its thread count is candle's own, not `threads`).
    Candle,
}

impl std::fmt::Display for EngineKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            EngineKind::Fast => "fast",
            EngineKind::Candle => "candle",
        })
    }
}

impl std::str::FromStr for EngineKind {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "fast" => Ok(EngineKind::Fast),
            "candle" => Ok(EngineKind::Candle),
            other => Err(format!(
                "unknown engine {other:?} (available: fast, candle)"
            )),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn engine_kind_round_trips_through_its_name() {
        for k in [EngineKind::Fast, EngineKind::Candle] {
            assert_eq!(k.to_string().parse::<EngineKind>(), Ok(k));
        }
        assert!("onnx"
            .parse::<EngineKind>()
            .unwrap_err()
            .contains("fast, candle"));
    }
}

impl FastNetwork {
    /// Loads a checkpoint (any format [`Weights::load`] reads) and builds the
    /// engine for the configuration stored in or inferred from it.
    pub fn load(path: impl AsRef<Path>, threads: usize) -> Result<Self, EngineError> {
        let w = Weights::load(path)?;
        let cfg = w.config()?;
        Self::new(&cfg, &w, threads)
    }
}

/// The network the tracker, `track`, `eval`, `forward` and `bench` run: the
/// checkpoint at `path` on engine `kind` with `threads` threads (the fast engine's
/// pool size; candle sizes its own pool from the machine or `RAYON_NUM_THREADS`).
pub fn load_network(
    path: impl AsRef<Path>,
    kind: EngineKind,
    threads: usize,
) -> Result<Box<dyn TrackingNetwork>, EngineError> {
    network_from_weights(&Weights::load(path)?, kind, threads)
}

/// [`load_network`] for weights already in memory (a bundled model, a checkpoint
/// read once and shared by several trackers).
pub fn network_from_weights(
    weights: &Weights,
    kind: EngineKind,
    threads: usize,
) -> Result<Box<dyn TrackingNetwork>, EngineError> {
    match kind {
        EngineKind::Fast => {
            let cfg = weights.config()?;
            Ok(Box::new(FastNetwork::new(&cfg, weights, threads)?))
        }
        EngineKind::Candle => Ok(Box::new(OrTrack::from_weights(
            weights,
            &candle_core::Device::Cpu,
        )?)),
    }
}
