//! Choosing the implementation of the ORTrack network: the fast CPU engine
//! ([`crate::engine`]) or the candle model ([`crate::model`]). The two implement
//! the contract of [`crate::network`] and know nothing of each other; this module
//! sits above both and is the one place that picks.

use std::path::Path;

use crate::checkpoint::{Weights, WeightsError};
use crate::engine::{EngineError, FastNetwork, Precision};
use crate::model::{ModelError, OrTrack};
use crate::network::TrackingNetwork;

/// Failure to load a network.
#[derive(Debug, thiserror::Error)]
pub enum LoadError {
    /// The checkpoint could not be read.
    #[error(transparent)]
    Weights(#[from] WeightsError),
    /// The fast engine could not be built.
    #[error(transparent)]
    Engine(#[from] EngineError),
    /// The candle network could not be built.
    #[error(transparent)]
    Model(#[from] ModelError),
    /// The combination of engine and options is not available.
    #[error("{0}")]
    Unsupported(String),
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

/// The network the tracker, `track`, `eval`, `forward` and `bench` run: the
/// checkpoint at `path` on engine `kind` with `threads` threads (the fast engine's
/// pool size; candle sizes its own pool from the machine or `RAYON_NUM_THREADS`).
///
/// `precision` is the fast engine's ([`Precision::Int8`]: int8 linear layers);
/// candle runs fp32 only.
pub fn load_network(
    path: impl AsRef<Path>,
    kind: EngineKind,
    precision: Precision,
    threads: usize,
) -> Result<Box<dyn TrackingNetwork>, LoadError> {
    network_from_weights(&Weights::load(path)?, kind, precision, threads)
}

/// [`load_network`] for weights already in memory (a bundled model, a checkpoint
/// read once and shared by several trackers).
pub fn network_from_weights(
    weights: &Weights,
    kind: EngineKind,
    precision: Precision,
    threads: usize,
) -> Result<Box<dyn TrackingNetwork>, LoadError> {
    match kind {
        EngineKind::Fast => {
            let cfg = weights.config()?;
            let isa = crate::Isa::detect();
            Ok(Box::new(FastNetwork::with_precision(
                &cfg, weights, threads, isa, precision,
            )?))
        }
        EngineKind::Candle if precision != Precision::Fp32 => Err(LoadError::Unsupported(format!(
            "the candle engine runs fp32 only; --precision {precision} needs --engine fast"
        ))),
        EngineKind::Candle => Ok(Box::new(OrTrack::from_weights(
            weights,
            &candle_core::Device::Cpu,
        )?)),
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
