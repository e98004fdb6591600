//! The bundled demo model ([`ortrack::bundled`]) as the CLI's commands load it:
//! `demo`, `track` and `eval` work without a download or a path.

use std::path::Path;

use anyhow::{Context, Result};
use ortrack::backend::EngineKind;
use ortrack::checkpoint::Weights;
use ortrack::network::TrackingNetwork;
use ortrack::tracker::TrackerParams;
use ortrack::Precision;

/// Where the bundled model lives in the repository.
pub use ortrack::bundled::MODEL_PATH;

/// The tracker parameters the bundled model runs with
/// ([`ortrack::bundled::tracker_params`]).
pub fn tracker_params() -> TrackerParams {
    ortrack::bundled::tracker_params()
}

/// The bundled model's weights.
pub fn weights() -> Result<Weights> {
    ortrack::bundled::weights().context("the bundled demo model is not a valid checkpoint")
}

/// The weights of `checkpoint`, or the bundled model's when it is `None` (and
/// then says so in the log).
pub fn weights_or_bundled(checkpoint: Option<&Path>) -> Result<Weights> {
    match checkpoint {
        Some(p) => Weights::load(p).with_context(|| format!("loading checkpoint {}", p.display())),
        None => {
            tracing::info!(
                "no --checkpoint given: using the bundled demo model ({MODEL_PATH}; trained on \
                 synthetic scenes only, see models/demo/MODEL_CARD.md)"
            );
            weights()
        }
    }
}

/// The network on `weights`, run by engine `kind` in `precision` with `threads` threads.
pub fn network(
    weights: &Weights,
    kind: EngineKind,
    precision: Precision,
    threads: usize,
) -> Result<Box<dyn TrackingNetwork>> {
    ortrack::backend::network_from_weights(weights, kind, precision, threads).with_context(|| {
        format!(
            "building the {kind} {precision} network from {}",
            weights.source()
        )
    })
}
