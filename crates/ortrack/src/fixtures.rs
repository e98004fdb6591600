//! Locating the golden fixtures produced by the PyTorch reference code.
//!
//! Tests and parity tools find them at `../shared/fixtures` relative to the
//! repository root, or wherever `ORTRACK_FIXTURES` points.

use std::path::PathBuf;

/// Environment variable that overrides the fixture directory.
pub const FIXTURES_ENV: &str = "ORTRACK_FIXTURES";

/// The fixture directory, if it exists: `$ORTRACK_FIXTURES`, else
/// `<repository root>/../shared/fixtures`.
pub fn fixtures_dir() -> Option<PathBuf> {
    if let Some(p) = std::env::var_os(FIXTURES_ENV) {
        let p = PathBuf::from(p);
        return p.is_dir().then_some(p);
    }
    // crates/ortrack -> repository root -> ../shared/fixtures
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..");
    let p = root.join("../shared/fixtures");
    p.is_dir().then(|| p.canonicalize().unwrap_or(p))
}

/// The fixture directory, or a panic that says loudly where it was looked for.
///
/// For tests only: a parity test that cannot find its fixtures must fail, never
/// pass silently.
pub fn require_fixtures() -> PathBuf {
    match fixtures_dir() {
        Some(p) => p,
        None => panic!(
            "\n\n*** ortrack: the reference fixtures were not found. ***\n\
             Looked at ${FIXTURES_ENV} and at <repo>/../shared/fixtures.\n\
             Parity tests cannot run without them; set {FIXTURES_ENV} to the fixture folder.\n\n"
        ),
    }
}

/// The reference tracker's run on the fixture sequence, as recorded in
/// `tracking/tracking.json` for one model.
#[derive(Debug, Clone)]
pub struct ReferenceTrack {
    /// `boxes_xywh`: the box of every frame (frame 0: the initial box).
    pub boxes: Vec<[f64; 4]>,
    /// `hann_response_rel_margin`: per frame, how far the windowed score maximum
    /// stands above the runner-up, relative (`NaN` where the file has `null`).
    pub hann_response_rel_margin: Vec<f64>,
}

/// [`ReferenceTrack`] of `model` (`deit12` or `deit6`). For tests only: a
/// missing file or key is a panic naming it.
pub fn reference_track(model: &str) -> ReferenceTrack {
    let path = require_fixtures().join("tracking/tracking.json");
    let bytes = std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let j: serde_json::Value =
        serde_json::from_slice(&bytes).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let array = |key: &str| {
        j[model][key]
            .as_array()
            .unwrap_or_else(|| panic!("{}: no array {model}.{key}", path.display()))
            .clone()
    };
    let boxes = array("boxes_xywh")
        .iter()
        .map(|b| {
            let v: Vec<f64> = b
                .as_array()
                .into_iter()
                .flatten()
                .filter_map(|x| x.as_f64())
                .collect();
            v.try_into()
                .unwrap_or_else(|v| panic!("{}: box {v:?} is not 4 numbers", path.display()))
        })
        .collect();
    let hann_response_rel_margin = array("hann_response_rel_margin")
        .iter()
        .map(|m| m.as_f64().unwrap_or(f64::NAN))
        .collect();
    ReferenceTrack {
        boxes,
        hann_response_rel_margin,
    }
}
