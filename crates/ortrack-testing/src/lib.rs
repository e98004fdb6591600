//! Test support shared by ortrack's test suites: where the reference fixtures are,
//! the reference tracker's recorded run, and float comparisons. A dev-dependency of
//! the `ortrack` and `ortrack-cli` crates; nothing here is shipped.
//!
//! Two fixture sets:
//! - the **small set** (metrics, masking statistics, losses, configurations) is
//!   committed in the repository's `fixtures/`, so its tests always run;
//! - the **full set** (checkpoints, forward passes, crops, the tracking sequence) is
//!   found at `$ORTRACK_FIXTURES` or `<repository>/../shared/fixtures`. A test that
//!   needs it calls [`full_fixtures`], which without it prints a skip line that names
//!   the test (straight to the standard error, past the test harness's capture) and
//!   returns `None`; with `CI` set in the environment it panics instead, so CI
//!   cannot pass by skipping.

use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};

/// Environment variable that points at the full fixture set.
pub const FIXTURES_ENV: &str = "ORTRACK_FIXTURES";

/// The repository root (this crate sits at `crates/ortrack-testing`).
pub fn repo_root() -> PathBuf {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    p.canonicalize().unwrap_or(p)
}

/// The full fixture set, if present: `$ORTRACK_FIXTURES` (if set, it must be a
/// folder), else `<repository>/../shared/fixtures`.
pub fn full_fixtures_dir() -> Option<PathBuf> {
    if let Some(p) = std::env::var_os(FIXTURES_ENV) {
        let p = PathBuf::from(p);
        return p.is_dir().then_some(p);
    }
    let p = repo_root().join("../shared/fixtures");
    p.is_dir().then(|| p.canonicalize().unwrap_or(p))
}

/// A folder holding at least the small fixture set: the full set when present (it
/// is the source of truth, and may be another seed's), else the committed copy.
pub fn fixtures() -> PathBuf {
    full_fixtures_dir().unwrap_or_else(|| repo_root().join("fixtures"))
}

/// Tests skipped so far in this test binary for want of the full set.
static SKIPPED: AtomicUsize = AtomicUsize::new(0);

/// The full fixture set for `test`, or `None` after a loud skip line; a panic
/// instead when `CI` is set (CI has the fixtures and must not skip).
pub fn full_fixtures(test: &str) -> Option<PathBuf> {
    if let Some(p) = full_fixtures_dir() {
        return Some(p);
    }
    if std::env::var_os("CI").is_some() {
        panic!(
            "{test}: the full reference fixtures were not found (${FIXTURES_ENV} or \
             <repo>/../shared/fixtures), and CI must not skip parity tests"
        );
    }
    let n = SKIPPED.fetch_add(1, Ordering::Relaxed) + 1;
    // Straight to the file descriptor: the harness captures `eprintln!`.
    let _ = writeln!(
        std::io::stderr(),
        "ortrack-testing: SKIPPED {test} (skip #{n} in this test binary): it needs the full \
         reference fixtures; set {FIXTURES_ENV} to their folder or put them at \
         <repo>/../shared/fixtures"
    );
    None
}

/// The names of the entries of `dir`, sorted (a panic naming `dir` if it
/// cannot be read).
pub fn dir_names(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

/// `max |a_i - b_i|` of two equally long slices (NaN if either side has a NaN
/// where the other does not, so a comparison against a bound fails).
pub fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len(), "compared slices differ in length");
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, |m, d| if d.is_nan() || d > m { d } else { m })
}

/// Little-endian float32 values (a safetensors tensor's data).
pub fn le_f32s(bytes: &[u8]) -> Vec<f32> {
    bytes
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect()
}

/// The float32 tensor `name` of a fixture safetensors file (a panic naming it if it
/// is missing or of another dtype).
pub fn fixture_f32s(st: &safetensors::SafeTensors<'_>, name: &str) -> Vec<f32> {
    let t = st
        .tensor(name)
        .unwrap_or_else(|e| panic!("fixture tensor {name}: {e}"));
    assert_eq!(t.dtype(), safetensors::Dtype::F32, "fixture tensor {name}");
    le_f32s(t.data())
}

/// `max |a_i - b_i|` of two `[x, y, w, h]` boxes, in pixels.
pub fn max_box_diff(a: [f64; 4], b: [f64; 4]) -> f64 {
    a.iter()
        .zip(&b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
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

/// [`ReferenceTrack`] of `model` (`deit12` or `deit6`) from the fixture folder
/// `dir`; a missing file or key is a panic naming it.
pub fn reference_track(dir: &Path, model: &str) -> ReferenceTrack {
    let path = dir.join("tracking/tracking.json");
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

/// A global allocator that counts allocations (and reallocations) while
/// counting is on, forwarding everything to the system allocator. A test
/// binary installs it with
/// `#[global_allocator] static A: ortrack_testing::CountingAllocator = ortrack_testing::CountingAllocator::new();`
/// and measures a span with [`CountingAllocator::count`]; keep one test in such
/// a binary, so no other test allocates meanwhile.
#[derive(Debug)]
pub struct CountingAllocator {
    on: std::sync::atomic::AtomicBool,
    allocs: AtomicUsize,
}

impl CountingAllocator {
    /// An allocator that is not counting yet.
    pub const fn new() -> Self {
        Self {
            on: std::sync::atomic::AtomicBool::new(false),
            allocs: AtomicUsize::new(0),
        }
    }

    /// Allocations made while `f` runs (on any thread).
    pub fn count(&self, f: impl FnOnce()) -> usize {
        self.allocs.store(0, Ordering::SeqCst);
        self.on.store(true, Ordering::SeqCst);
        f();
        self.on.store(false, Ordering::SeqCst);
        self.allocs.load(Ordering::SeqCst)
    }

    fn note(&self) {
        if self.on.load(Ordering::Relaxed) {
            self.allocs.fetch_add(1, Ordering::Relaxed);
        }
    }
}

impl Default for CountingAllocator {
    fn default() -> Self {
        Self::new()
    }
}

// SAFETY: every call forwards to the system allocator with the caller's
// arguments unchanged; the counter is an atomic and never allocates.
unsafe impl std::alloc::GlobalAlloc for CountingAllocator {
    unsafe fn alloc(&self, layout: std::alloc::Layout) -> *mut u8 {
        self.note();
        // SAFETY: the caller's contract, passed on.
        unsafe { std::alloc::System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: std::alloc::Layout) {
        // SAFETY: the caller's contract, passed on.
        unsafe { std::alloc::System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: std::alloc::Layout, new_size: usize) -> *mut u8 {
        self.note();
        // SAFETY: the caller's contract, passed on.
        unsafe { std::alloc::System.realloc(ptr, layout, new_size) }
    }
}

/// Sends `signal` (`-INT`, `-TERM`, as `kill` spells them) to `child`.
pub fn send_signal(child: &std::process::Child, signal: &str) {
    let ok = std::process::Command::new("kill")
        .args([signal, &child.id().to_string()])
        .status()
        .is_ok_and(|s| s.success());
    assert!(ok, "kill {signal} {} failed", child.id());
}

/// The child's output once it exits, at most `secs` seconds from now; past that
/// it is killed and the test fails (it ignored a signal).
pub fn output_within(mut child: std::process::Child, secs: u64) -> std::process::Output {
    let start = std::time::Instant::now();
    while child.try_wait().unwrap().is_none() {
        if start.elapsed().as_secs() >= secs {
            child.kill().unwrap();
            child.wait().unwrap();
            panic!("still running {secs} s after the signal");
        }
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    child.wait_with_output().unwrap()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_committed_small_set_is_there() {
        let d = repo_root().join("fixtures");
        for f in [
            "metrics/expected_pytracking.json",
            "masking/masking_stats.json",
            "losses/losses.json",
            "config/ortrack_deit.yaml",
        ] {
            assert!(d.join(f).is_file(), "{} missing", d.join(f).display());
        }
    }

    #[test]
    fn max_abs_diff_sees_nan() {
        assert_eq!(max_abs_diff(&[1.0, 2.0], &[1.5, 2.0]), 0.5);
        assert!(max_abs_diff(&[1.0, f32::NAN], &[1.0, 2.0]).is_nan());
    }
}
