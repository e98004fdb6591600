//! Box files: ground-truth annotations and raw tracking results (pytracking
//! layout: `<seq>.txt`, one `x,y,w,h` per frame, plus `<seq>_time.txt`).
//!
//! Reading them is the one box-file reader of the crate,
//! [`crate::data::boxfile`] (re-exported here); this module adds the checks
//! of a time file against its results and the writing: what pytracking
//! writes, tab separated, to a temporary file then renamed.

use std::path::{Path, PathBuf};

use super::metrics::BBox;
use crate::data::boxfile::io_err;
pub use crate::data::boxfile::{
    parse_boxes, parse_boxes_with, parse_numbers, read_boxes, read_flags, read_ground_truth,
    read_numbers, BoxColumns, BoxFileError, MAX_COORDINATE,
};

/// The shortest frame time a time file may hold, in seconds, other than 0:
/// no tracker runs a frame in under a nanosecond, and anything shorter (down
/// to subnormal numbers such as `1e-320`, whose inverse is infinite) would
/// make the FPS figure meaningless or infinite. With every time either 0 or
/// at least this, a sequence's FPS is at most 10^9 and always finite.
pub const MIN_FRAME_TIME: f64 = 1e-9;

/// Reads a time file (seconds per frame) and checks it against the
/// `frames` rows of its result file: as many lines, each a time of 0 or at
/// least [`MIN_FRAME_TIME`] (and at most [`MAX_COORDINATE`], as every value
/// of these files). A time of 0 is accepted (ortrack writes 8 decimals, so a
/// frame faster than 5 ns reads back as 0) and is left out of the FPS, as
/// [`super::metrics::sequence_fps`] says.
pub fn read_times(path: &Path, frames: usize) -> Result<Vec<f64>, BoxFileError> {
    let times = read_numbers(path)?;
    for (i, &t) in times.iter().enumerate() {
        let why = if t < 0.0 {
            format!("negative frame time {t}")
        } else if t > 0.0 && t < MIN_FRAME_TIME {
            format!(
                "frame time {t:e} s is below {MIN_FRAME_TIME:e} s (one nanosecond; \
                 no tracker is that fast): expected seconds per frame, or 0 for a \
                 frame without a time"
            )
        } else {
            continue;
        };
        return Err(BoxFileError::Invalid {
            path: path.to_path_buf(),
            line: i + 1,
            why,
        });
    }
    if times.len() != frames {
        return Err(BoxFileError::Invalid {
            path: path.to_path_buf(),
            line: times.len() + 1,
            why: format!(
                "{} frame times for {frames} result rows (expected one time per row)",
                times.len()
            ),
        });
    }
    Ok(times)
}

/// Writes `contents` to `path` atomically: a temporary file in the same
/// folder, flushed, then renamed over the target.
pub fn write_atomic(path: &Path, contents: &[u8]) -> Result<(), BoxFileError> {
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    crate::files::create_dir_all(dir).map_err(io_err(dir))?;
    crate::files::write_atomic(path, contents).map_err(io_err(path))
}

/// Formats boxes as pytracking writes them: tab-separated, one box per line.
///
/// Values are printed with Rust's shortest round-trip formatting, so reading
/// the file back gives the same f64 boxes (pytracking truncates to int when it
/// saves; ortrack keeps the full value).
pub fn format_boxes(boxes: &[BBox]) -> String {
    let mut s = String::with_capacity(boxes.len() * 40);
    for b in boxes {
        s.push_str(&format!("{}\t{}\t{}\t{}\n", b[0], b[1], b[2], b[3]));
    }
    s
}

/// Formats per-frame times (seconds), one per line.
pub fn format_times(times: &[f64]) -> String {
    times.iter().map(|t| format!("{t:.8}\n")).collect()
}

/// The time file of a result file: `<dir>/<seq>_time.txt` (pytracking) or,
/// failing that, `<dir>/times/<seq>_time.txt` (GOT-10k toolkit).
pub fn find_time_file(results_dir: &Path, seq: &str) -> Option<PathBuf> {
    let name = format!("{seq}_time.txt");
    [
        results_dir.join(&name),
        results_dir.join("times").join(&name),
    ]
    .into_iter()
    .find(|p| p.is_file())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_separators_nan_and_reports_bad_lines() {
        let p = Path::new("x.txt");
        let b = parse_boxes("1,2,3,4\n5\t6\t7\t8\nNaN,NaN,NaN,NaN\n1 2 3 4\n\n\n", p).unwrap();
        assert_eq!(b.len(), 4);
        assert_eq!(b[1], [5.0, 6.0, 7.0, 8.0]);
        assert!(b[2][0].is_nan());
        assert_eq!(b[3], [1.0, 2.0, 3.0, 4.0]);
        let e = parse_boxes("1,2,3,4\n1,2,x,4\n", p).unwrap_err();
        assert!(e.to_string().contains("x.txt:2"), "{e}");
        assert!(parse_boxes("1,2,3\n", p).is_err());
    }

    #[test]
    fn a_blank_line_inside_is_refused_with_its_line() {
        let p = Path::new("r.txt");
        let e = parse_boxes("1,2,3,4\n\n5,6,7,8\n", p).unwrap_err();
        assert!(e.to_string().starts_with("r.txt:2: blank line"), "{e}");
        let e = parse_boxes("\n1,2,3,4\n", p).unwrap_err();
        assert!(e.to_string().starts_with("r.txt:1:"), "{e}");
        let e = parse_numbers("0.1\n \n0.2\n", p).unwrap_err();
        assert!(e.to_string().starts_with("r.txt:2:"), "{e}");
    }

    #[test]
    fn wrong_column_counts_are_refused() {
        let p = Path::new("r.txt");
        let e = parse_boxes("1,2,3,4\n1,2,3,4,5\n", p).unwrap_err();
        assert!(e.to_string().starts_with("r.txt:2: expected 4"), "{e}");
        assert!(parse_boxes("1,2,3,4,5\n", p).is_err());
        // Annotations may carry extra columns, the same number on each row.
        let at = BoxColumns::AtLeast;
        assert_eq!(
            parse_boxes_with("1,2,3,4,0\n5,6,7,8,1\n", p, at)
                .unwrap()
                .len(),
            2
        );
        let e = parse_boxes_with("1,2,3,4,0\n5,6,7,8\n", p, at).unwrap_err();
        assert!(e.to_string().starts_with("r.txt:2: expected 5"), "{e}");
        let e = parse_numbers("0.1 0.2\n", p).unwrap_err();
        assert!(e.to_string().starts_with("r.txt:1: expected 1"), "{e}");
    }

    #[test]
    fn infinite_and_huge_values_are_refused() {
        let p = Path::new("r.txt");
        for bad in ["inf", "-inf", "1e308", "Infinity", "2e7"] {
            let e = parse_boxes(&format!("1,2,3,4\n1,{bad},3,4\n"), p).unwrap_err();
            assert!(e.to_string().starts_with("r.txt:2:"), "{bad}: {e}");
            assert!(e.to_string().contains("out of range"), "{bad}: {e}");
        }
        assert!(parse_numbers("inf\n", p).is_err());
        assert!(parse_numbers("nan\n", p).is_err());
    }

    #[test]
    fn time_files_must_match_the_results() {
        let d = tempfile::tempdir().unwrap();
        let t = d.path().join("a_time.txt");
        std::fs::write(&t, "0.1\n0.2\n").unwrap();
        assert_eq!(read_times(&t, 2).unwrap(), vec![0.1, 0.2]);
        let e = read_times(&t, 3).unwrap_err().to_string();
        assert!(
            e.contains("a_time.txt:3: 2 frame times for 3 result rows"),
            "{e}"
        );
        assert!(read_times(&t, 1).is_err());
        std::fs::write(&t, "0.1\n-0.2\n").unwrap();
        assert!(read_times(&t, 2)
            .unwrap_err()
            .to_string()
            .contains(":2: negative"));
    }

    #[test]
    fn frame_times_under_a_nanosecond_are_refused() {
        let d = tempfile::tempdir().unwrap();
        let t = d.path().join("a_time.txt");
        // 1e-300 made a 300-digit FPS; 1e-320 (subnormal) an infinite one.
        for tiny in ["1e-300", "1e-320", "5e-324", "9.99e-10"] {
            std::fs::write(&t, format!("0.1\n{tiny}\n0.2\n")).unwrap();
            let e = read_times(&t, 3).unwrap_err().to_string();
            assert!(
                e.contains("a_time.txt:2: frame time") && e.contains("below 1e-9 s"),
                "{tiny}: {e}"
            );
        }
        // 0 (left out of the FPS) and one nanosecond are times.
        std::fs::write(&t, "0\n1e-9\n0.00000001\n").unwrap();
        let times = read_times(&t, 3).unwrap();
        let fps = super::super::metrics::sequence_fps(&times).unwrap();
        assert!(fps.is_finite() && fps <= 1e9, "{fps}");
    }

    #[test]
    fn empty_ground_truth_names_its_file() {
        let d = tempfile::tempdir().unwrap();
        let g = d.path().join("bike1.txt");
        std::fs::write(&g, "\n\n").unwrap();
        let e = read_ground_truth(&g).unwrap_err().to_string();
        assert!(e.contains("bike1.txt") && e.contains("holds no box"), "{e}");
    }

    #[test]
    fn atomic_write_round_trips() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("sub/seq.txt");
        let boxes = vec![[1.5, 2.25, 3.0, 4.125], [0.1, 0.2, 0.3, 0.4]];
        write_atomic(&p, format_boxes(&boxes).as_bytes()).unwrap();
        assert_eq!(read_boxes(&p).unwrap(), boxes);
        assert_eq!(std::fs::read_dir(p.parent().unwrap()).unwrap().count(), 1);
    }
}
