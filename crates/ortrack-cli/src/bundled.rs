//! The bundled demo model (`models/demo/ortrack_demo.safetensors`, see its
//! `MODEL_CARD.md`), embedded in the binary so that `demo`, `track` and `eval`
//! work without a download or a path.

use std::path::Path;

use anyhow::{Context, Result};
use ortrack::backend::EngineKind;
use ortrack::checkpoint::Weights;
use ortrack::network::TrackingNetwork;
use ortrack::tracker::TrackerParams;

/// Where the bundled model lives in the repository.
pub const MODEL_PATH: &str = "models/demo/ortrack_demo.safetensors";

/// The bundled model's safetensors bytes (config in the metadata).
const MODEL_BYTES: &[u8] = include_bytes!(concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../models/demo/ortrack_demo.safetensors"
));

/// The tracker parameters the bundled model runs with: the reference's crop
/// factors, plus the three state-update guards at the values chosen for it on
/// validation scenes (bench preset, seeds 101 and 202; see the model card).
/// Its confidence drops below 0.3 when the target is hidden, and its size
/// output is unreliable below 0.5.
pub fn tracker_params() -> TrackerParams {
    TrackerParams {
        hold_below: 0.3,
        keep_size_below: 0.5,
        max_size_step: 1.03,
        ..TrackerParams::default()
    }
}

/// The bundled model's weights.
pub fn weights() -> Result<Weights> {
    Weights::from_bytes(MODEL_PATH, MODEL_BYTES)
        .context("the bundled demo model is not a valid checkpoint")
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

/// The network on `weights`, run by engine `kind` with `threads` threads.
pub fn network(
    weights: &Weights,
    kind: EngineKind,
    threads: usize,
) -> Result<Box<dyn TrackingNetwork>> {
    ortrack::backend::network_from_weights(weights, kind, threads)
        .with_context(|| format!("building the {kind} network from {}", weights.source()))
}
