//! Box files: ground-truth annotations and raw tracking results (pytracking
//! layout: `<seq>.txt`, one `x,y,w,h` per frame, plus `<seq>_time.txt`).
//!
//! Input is liberal (tab, comma, space or semicolon separated, integer or
//! float, `NaN` for absent targets, blank lines skipped); output is what
//! pytracking writes: tab separated, written to a temporary file then renamed.

use std::path::{Path, PathBuf};

use super::metrics::BBox;

/// Failure to read or write a box or time file.
#[derive(Debug, thiserror::Error)]
pub enum BoxFileError {
    /// The file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// A line does not hold the expected number of numbers.
    #[error("{path}:{line}: expected {expected} numbers, found '{text}'")]
    Parse {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// How many values a line must have.
        expected: usize,
        /// The offending line.
        text: String,
    },
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> BoxFileError + '_ {
    move |source| BoxFileError::Io {
        path: path.to_path_buf(),
        source,
    }
}

fn split_numbers(line: &str) -> impl Iterator<Item = &str> {
    line.split(|c: char| c == ',' || c == '\t' || c == ';' || c.is_whitespace())
        .filter(|s| !s.is_empty())
}

/// Parses box lines from text; `path` names the source in errors.
///
/// Each non-blank line must hold at least 4 numbers (`x, y, w, h`); extra
/// columns (e.g. VisDrone's or UAVDT's flags) are ignored. `NaN`/`nan` parse as NaN.
pub fn parse_boxes(text: &str, path: &Path) -> Result<Vec<BBox>, BoxFileError> {
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() {
            continue;
        }
        let parse_err = || BoxFileError::Parse {
            path: path.to_path_buf(),
            line: i + 1,
            expected: 4,
            text: line.to_string(),
        };
        let mut b = [0.0f64; 4];
        let mut it = split_numbers(line);
        for v in &mut b {
            *v = it
                .next()
                .ok_or_else(parse_err)?
                .parse::<f64>()
                .map_err(|_| parse_err())?;
        }
        out.push(b);
    }
    Ok(out)
}

/// Reads a box file (annotation or result).
pub fn read_boxes(path: &Path) -> Result<Vec<BBox>, BoxFileError> {
    let text = std::fs::read_to_string(path).map_err(io_err(path))?;
    parse_boxes(&text, path)
}

/// Reads a file of one number per line (frame times in seconds, or flags).
pub fn read_numbers(path: &Path) -> Result<Vec<f64>, BoxFileError> {
    let text = std::fs::read_to_string(path).map_err(io_err(path))?;
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() {
            continue;
        }
        let v = split_numbers(line)
            .next()
            .and_then(|s| s.parse::<f64>().ok())
            .ok_or_else(|| BoxFileError::Parse {
                path: path.to_path_buf(),
                line: i + 1,
                expected: 1,
                text: line.to_string(),
            })?;
        out.push(v);
    }
    Ok(out)
}

/// Writes `contents` to `path` atomically: a temporary file in the same
/// folder, flushed, then renamed over the target.
pub fn write_atomic(path: &Path, contents: &[u8]) -> Result<(), BoxFileError> {
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir).map_err(io_err(dir))?;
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
        let b = parse_boxes("1,2,3,4\n\n5\t6\t7\t8\nNaN,NaN,NaN,NaN\n1 2 3 4 9 9\n", p).unwrap();
        assert_eq!(b.len(), 4);
        assert_eq!(b[1], [5.0, 6.0, 7.0, 8.0]);
        assert!(b[2][0].is_nan());
        assert_eq!(b[3], [1.0, 2.0, 3.0, 4.0]);
        let e = parse_boxes("1,2,3,4\n1,2,x,4\n", p).unwrap_err();
        assert!(e.to_string().contains("x.txt:2"), "{e}");
        assert!(parse_boxes("1,2,3\n", p).is_err());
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
