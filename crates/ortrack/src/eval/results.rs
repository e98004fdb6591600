//! Box files: ground-truth annotations and raw tracking results (pytracking
//! layout: `<seq>.txt`, one `x,y,w,h` per frame, plus `<seq>_time.txt`).
//!
//! Input accepts the separators in use (tab, comma, space or semicolon,
//! integer or float, `NaN` for absent targets) but nothing that would shift
//! or corrupt rows silently: a blank line before the last row, a row with the
//! wrong number of columns, or a value that is infinite or huge is an error
//! naming `file:line`. Output is what pytracking writes: tab separated,
//! written to a temporary file then renamed.

use std::path::{Path, PathBuf};

use super::metrics::BBox;

/// Largest coordinate magnitude a box file may hold (pixels). Anything
/// larger is a corrupt file, and products such as `w * h` stay finite.
pub const MAX_COORDINATE: f64 = 1e7;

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
    /// A line is well formed but its content is refused.
    #[error("{path}:{line}: {why}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// What is wrong.
        why: String,
    },
    /// A ground-truth file holds no box.
    #[error("{0}: the ground-truth file holds no box (expected one x,y,w,h line per frame)")]
    EmptyGroundTruth(PathBuf),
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

/// The non-blank lines of a row file with their 1-based line numbers.
///
/// A row file has one row per frame, so a blank line would shift every later
/// row by one frame: blank lines are refused except at the end of the file.
fn rows<'a>(text: &'a str, path: &Path) -> Result<Vec<(usize, &'a str)>, BoxFileError> {
    let lines: Vec<&str> = text.lines().map(str::trim).collect();
    let end = lines
        .iter()
        .rposition(|l| !l.is_empty())
        .map_or(0, |i| i + 1);
    let mut out = Vec::with_capacity(end);
    for (i, line) in lines[..end].iter().enumerate() {
        if line.is_empty() {
            return Err(BoxFileError::Invalid {
                path: path.to_path_buf(),
                line: i + 1,
                why: "blank line (every later row would shift one frame; \
                      write NaN,NaN,NaN,NaN for a frame without a box)"
                    .into(),
            });
        }
        out.push((i + 1, *line));
    }
    Ok(out)
}

/// Parses one number: finite with magnitude at most [`MAX_COORDINATE`], or NaN.
fn parse_value(s: &str, path: &Path, line: usize, what: &str) -> Result<f64, BoxFileError> {
    let v: f64 = s.parse().map_err(|_| BoxFileError::Invalid {
        path: path.to_path_buf(),
        line,
        why: format!("'{s}' is not a number"),
    })?;
    if v.is_infinite() || v.abs() > MAX_COORDINATE {
        return Err(BoxFileError::Invalid {
            path: path.to_path_buf(),
            line,
            why: format!(
                "{what} '{s}' is out of range (at most {MAX_COORDINATE:e} in magnitude, or NaN)"
            ),
        });
    }
    Ok(v)
}

/// How many columns a box file's rows may hold.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BoxColumns {
    /// Exactly `x, y, w, h` (tracking results).
    Exact,
    /// `x, y, w, h` then extra columns (some benchmarks' flags), the same
    /// number on every row; the extra columns are ignored.
    AtLeast,
}

/// Parses box lines from text; `path` names the source in errors.
///
/// Each line holds `x, y, w, h` (tab, comma, space or semicolon separated);
/// `NaN`/`nan` marks a frame without a box. Refused, with `file:line`: a blank
/// line before the last row, a value that is infinite or above
/// [`MAX_COORDINATE`], and (under [`BoxColumns::Exact`]) any row that does not
/// hold exactly 4 numbers, or (under [`BoxColumns::AtLeast`]) a row with fewer
/// than 4 or with a different count from the first row.
pub fn parse_boxes_with(
    text: &str,
    path: &Path,
    columns: BoxColumns,
) -> Result<Vec<BBox>, BoxFileError> {
    let rows = rows(text, path)?;
    let mut out = Vec::with_capacity(rows.len());
    let mut first_count = None;
    for (line, row) in rows {
        let fields: Vec<&str> = split_numbers(row).collect();
        let expected = match (columns, first_count) {
            (BoxColumns::Exact, _) => 4,
            (BoxColumns::AtLeast, Some(n)) => n,
            (BoxColumns::AtLeast, None) => fields.len().max(4),
        };
        if fields.len() != expected {
            return Err(BoxFileError::Parse {
                path: path.to_path_buf(),
                line,
                expected,
                text: row.chars().take(200).collect(),
            });
        }
        first_count.get_or_insert(expected);
        let mut b = [0.0f64; 4];
        for (v, s) in b.iter_mut().zip(&fields) {
            *v = parse_value(s, path, line, "value")?;
        }
        for s in &fields[4..] {
            parse_value(s, path, line, "value")?;
        }
        out.push(b);
    }
    Ok(out)
}

/// Parses a tracking result: exactly 4 numbers per line (see [`parse_boxes_with`]).
pub fn parse_boxes(text: &str, path: &Path) -> Result<Vec<BBox>, BoxFileError> {
    parse_boxes_with(text, path, BoxColumns::Exact)
}

/// Reads a tracking result file (exactly `x, y, w, h` per line).
pub fn read_boxes(path: &Path) -> Result<Vec<BBox>, BoxFileError> {
    let text = std::fs::read_to_string(path).map_err(io_err(path))?;
    parse_boxes(&text, path)
}

/// Reads a ground-truth annotation file: 4 or more columns, the same count
/// on every row, at least one row.
pub fn read_ground_truth(path: &Path) -> Result<Vec<BBox>, BoxFileError> {
    let text = std::fs::read_to_string(path).map_err(io_err(path))?;
    let boxes = parse_boxes_with(&text, path, BoxColumns::AtLeast)?;
    if boxes.is_empty() {
        return Err(BoxFileError::EmptyGroundTruth(path.to_path_buf()));
    }
    Ok(boxes)
}

/// Parses a file of one number per line (frame times in seconds, or flags):
/// exactly one finite number per line, no blank line before the last.
pub fn parse_numbers(text: &str, path: &Path) -> Result<Vec<f64>, BoxFileError> {
    let rows = rows(text, path)?;
    let mut out = Vec::with_capacity(rows.len());
    for (line, row) in rows {
        let fields: Vec<&str> = split_numbers(row).collect();
        if fields.len() != 1 {
            return Err(BoxFileError::Parse {
                path: path.to_path_buf(),
                line,
                expected: 1,
                text: row.chars().take(200).collect(),
            });
        }
        let v = parse_value(fields[0], path, line, "number")?;
        if v.is_nan() {
            return Err(BoxFileError::Invalid {
                path: path.to_path_buf(),
                line,
                why: "NaN where a number is expected".into(),
            });
        }
        out.push(v);
    }
    Ok(out)
}

/// Reads a file of one number per line (see [`parse_numbers`]).
pub fn read_numbers(path: &Path) -> Result<Vec<f64>, BoxFileError> {
    let text = std::fs::read_to_string(path).map_err(io_err(path))?;
    parse_numbers(&text, path)
}

/// Reads a time file (seconds per frame) and checks it against the
/// `frames` rows of its result file: as many lines, each a time `>= 0`.
pub fn read_times(path: &Path, frames: usize) -> Result<Vec<f64>, BoxFileError> {
    let times = read_numbers(path)?;
    if let Some(i) = times.iter().position(|&t| t < 0.0) {
        return Err(BoxFileError::Invalid {
            path: path.to_path_buf(),
            line: i + 1,
            why: format!("negative frame time {}", times[i]),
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
