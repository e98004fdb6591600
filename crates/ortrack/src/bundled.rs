//! The bundled demo model (`models/demo/ortrack_demo.safetensors`, see its
//! `MODEL_CARD.md`), embedded in the library so that every front end (the CLI's
//! `demo`, `track` and `eval`, the Python package) runs it without a download or
//! a path, and with the same tracker parameters.

use crate::checkpoint::{Weights, WeightsError};
use crate::tracker::TrackerParams;

/// Where the bundled model lives in the repository (and the name its errors
/// carry).
pub const MODEL_PATH: &str = "models/demo/ortrack_demo.safetensors";

/// The bundled model's safetensors bytes (config in the metadata).
pub const MODEL_BYTES: &[u8] = include_bytes!(concat!(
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
pub fn weights() -> Result<Weights, WeightsError> {
    Weights::from_bytes(MODEL_PATH, MODEL_BYTES)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_bundled_model_loads_and_its_guards_are_on() {
        let w = weights().unwrap();
        assert_eq!(w.source(), MODEL_PATH);
        w.config().unwrap();
        assert!(!tracker_params().is_reference());
    }
}
