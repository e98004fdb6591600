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
