//! Box files, the one reader: ground-truth annotations of every benchmark and
//! training set, raw tracking results (pytracking layout: `<seq>.txt`, one
//! `x,y,w,h` per frame), time files and per-frame flag files.
//!
//! Input accepts the separators in use (tab, comma, space or semicolon,
//! integer or float, `NaN` for absent targets) but nothing that would shift
//! or corrupt rows silently: a blank line before the last row, a row with the
//! wrong number of columns, or a value that is infinite or huge is an error
//! naming `file:line`. Writing them is [`crate::eval::results`]'s job.

use std::path::{Path, PathBuf};

/// A box `[x, y, w, h]` in pixels.
type BBox = [f64; 4];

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
    /// A line does not hold the expected number of numbers (control
    /// characters such as a NUL byte shown escaped).
    #[error("{path}:{line}: expected {expected} numbers, found '{}'", text.escape_debug())]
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

pub(crate) fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> BoxFileError + '_ {
    move |source| BoxFileError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// The fields of one row: separated by commas, semicolons, tabs or spaces,
/// each run of blanks counting as one separator. An empty field between two
/// commas or semicolons (`10,,10,20,20`) is an error naming `path:line`:
/// dropping it would shift every later column by one. One comma or semicolon
/// at the end of the row is allowed.
fn split_numbers<'a>(row: &'a str, path: &Path, line: usize) -> Result<Vec<&'a str>, BoxFileError> {
    let row = row.trim();
    let row = row.strip_suffix([',', ';']).unwrap_or(row);
    let mut fields = Vec::new();
    for piece in row.split([',', ';']) {
        let before = fields.len();
        fields.extend(piece.split_whitespace());
        if fields.len() == before && !row.is_empty() {
            return Err(BoxFileError::Invalid {
                path: path.to_path_buf(),
                line,
                why: "an empty field (two separators in a row)".to_string(),
            });
        }
    }
    Ok(fields)
}

/// The lines of `text`, each of `\n`, `\r\n` and a lone `\r` (the old Mac
/// convention, which some annotation tools still write) ending one: a file
/// of CR-only line endings is as many rows as it has lines, not one.
fn lines(text: &str) -> impl Iterator<Item = &str> {
    let mut rest = Some(text);
    std::iter::from_fn(move || {
        let t = rest?;
        match t.find(['\n', '\r']) {
            Some(i) => {
                let skip = if t[i..].starts_with("\r\n") { 2 } else { 1 };
                rest = Some(&t[i + skip..]);
                Some(&t[..i])
            }
            None => {
                rest = None;
                (!t.is_empty()).then_some(t)
            }
        }
    })
}

/// The non-blank lines of a row file with their 1-based line numbers.
///
/// A row file has one row per frame, so a blank line would shift every later
/// row by one frame: blank lines are refused except at the end of the file.
fn rows<'a>(text: &'a str, path: &Path, hint: &str) -> Result<Vec<(usize, &'a str)>, BoxFileError> {
    let lines: Vec<&str> = lines(text).map(str::trim).collect();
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
                why: format!("blank line (every later row would shift one frame; {hint})"),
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
        why: format!("'{}' is not a number", s.escape_debug()),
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
/// than 4, with a multiple of 4 above 4 (boxes run together on one line), or
/// with a different count from the first row, and a box partly NaN (a
/// ground-truth row is a box or NaN,NaN,NaN,NaN; results are checked by the
/// scorer). `\n`, `\r\n` and a lone `\r` each end a line.
pub fn parse_boxes_with(
    text: &str,
    path: &Path,
    columns: BoxColumns,
) -> Result<Vec<BBox>, BoxFileError> {
    let hint = match columns {
        BoxColumns::AtLeast => "write NaN,NaN,NaN,NaN for a frame without the target",
        BoxColumns::Exact => "a result needs an x,y,w,h box on every frame",
    };
    let rows = rows(text, path, hint)?;
    let mut out = Vec::with_capacity(rows.len());
    let mut first_count = None;
    for (line, row) in rows {
        let fields = split_numbers(row, path, line)?;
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
        if first_count.is_none() && expected > 4 && expected % 4 == 0 {
            // 8, 12, ... numbers a row are boxes run together (all on one
            // line, or two per line), or polygons: not x,y,w,h plus flags.
            return Err(BoxFileError::Invalid {
                path: path.to_path_buf(),
                line,
                why: format!(
                    "{expected} numbers on one row look like {} boxes on one line; \
                     expected one x,y,w,h row per frame (extra flag columns, if any, \
                     must not make the count a multiple of 4)",
                    expected / 4
                ),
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
        if columns == BoxColumns::AtLeast
            && b.iter().any(|v| v.is_nan())
            && !b.iter().all(|v| v.is_nan())
        {
            return Err(BoxFileError::Invalid {
                path: path.to_path_buf(),
                line,
                why: format!(
                    "box '{}' is partly NaN; write NaN,NaN,NaN,NaN for a frame without \
                     the target, or four numbers",
                    fields[..4].join(",")
                ),
            });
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
    let rows = rows(text, path, "every frame needs its number")?;
    let mut out = Vec::with_capacity(rows.len());
    for (line, row) in rows {
        let fields = split_numbers(row, path, line)?;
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

/// Reads a file of integer labels, each in `0..=max`, laid out either way the
/// datasets use: one per line (GOT-10k `absence.label`, `cover.label`) or all
/// on one comma-separated line (LaSOT `full_occlusion.txt`,
/// `out_of_view.txt`, UAV123 `att/<seq>.txt`); commas, tabs, spaces or
/// semicolons separate them. A value that is not an integer (`0.5`, `nan`,
/// `inf`), or one outside `0..=max` (`-1`), is an error naming `file:line`
/// and the values expected. An integral float (`1.0`) is that integer.
pub fn read_labels(path: &Path, max: u32) -> Result<Vec<u32>, BoxFileError> {
    let text = std::fs::read_to_string(path).map_err(io_err(path))?;
    let expected = if max == 1 {
        "a flag, 0 or 1".to_string()
    } else {
        format!("an integer from 0 to {max}")
    };
    let mut out = Vec::new();
    for (i, line) in lines(&text).enumerate() {
        for v in split_numbers(line, path, i + 1)? {
            let n = v
                .parse::<f64>()
                .ok()
                .filter(|x| x.fract() == 0.0 && (0.0..=f64::from(max)).contains(x))
                .ok_or_else(|| BoxFileError::Invalid {
                    path: path.to_path_buf(),
                    line: i + 1,
                    why: format!("expected {expected}, found {v:?}"),
                })?;
            out.push(n as u32);
        }
    }
    Ok(out)
}

/// Reads a file of 0/1 flags (`true` for 1), one per frame or attribute, laid
/// out as [`read_labels`] says; anything but 0 or 1 (`2`, `-1`, `0.5`, `nan`)
/// is an error naming `file:line`.
pub fn read_flags(path: &Path) -> Result<Vec<bool>, BoxFileError> {
    Ok(read_labels(path, 1)?.into_iter().map(|v| v == 1).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flags_one_per_line_or_on_one_line() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("absence.label");
        std::fs::write(&p, "0\n1\n0\n").unwrap();
        assert_eq!(read_flags(&p).unwrap(), vec![false, true, false]);
        std::fs::write(&p, "0,1,0,1.0\n").unwrap();
        assert_eq!(read_flags(&p).unwrap(), vec![false, true, false, true]);
        std::fs::write(&p, "8\t3; 0 1").unwrap();
        assert_eq!(read_labels(&p, 8).unwrap(), vec![8, 3, 0, 1]);
        for bad in ["0\n1\nx\n", "0\n1\n0.5\n", "0\n1\nnan\n", "0\n1\ninf\n"] {
            std::fs::write(&p, bad).unwrap();
            let e = read_flags(&p).unwrap_err().to_string();
            assert!(
                e.contains("absence.label:3: expected a flag, 0 or 1, found"),
                "{bad:?}: {e}"
            );
        }
        let e = read_flags(&d.path().join("none.txt"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("none.txt"), "{e}");
    }

    #[test]
    fn flags_are_0_or_1_and_labels_within_their_range() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("f.txt");
        // Integers that are no flags: 2 and -1 (GOT-10k absence.label), and
        // NaN / inf / -1 / 0.5 in a UAV123 attribute line.
        for (bad, line, found) in [
            ("0\n2\n", 2, "\"2\""),
            ("0\n0\n-1\n", 3, "\"-1\""),
            ("0,0,1\n1,0,-1,0.5\n", 2, "\"-1\""),
            ("nan,inf,-1,0.5,0\n", 1, "\"nan\""),
            ("0,1,2\n", 1, "\"2\""),
        ] {
            std::fs::write(&p, bad).unwrap();
            let e = read_flags(&p).unwrap_err().to_string();
            assert!(
                e.contains(&format!(
                    "f.txt:{line}: expected a flag, 0 or 1, found {found}"
                )),
                "{bad:?}: {e}"
            );
        }
        std::fs::write(&p, "8\n9\n").unwrap();
        let e = read_labels(&p, 8).unwrap_err().to_string();
        assert!(
            e.contains("f.txt:2: expected an integer from 0 to 8, found \"9\""),
            "{e}"
        );
        std::fs::write(&p, "0\n-1\n").unwrap();
        assert!(read_labels(&p, 8).is_err());
    }

    #[test]
    fn control_bytes_in_a_row_are_shown_escaped() {
        let p = Path::new("r.txt");
        let e = parse_boxes("1,2,3,4\n10,20\0,30,40\n", p).unwrap_err();
        assert_eq!(e.to_string(), "r.txt:2: '20\\0' is not a number");
        let e = parse_boxes("1,2,3,4\n1,2,3,4,\0\u{1b}[2J\n", p).unwrap_err();
        assert_eq!(
            e.to_string(),
            "r.txt:2: expected 4 numbers, found '1,2,3,4,\\0\\u{1b}[2J'"
        );
    }

    #[test]
    fn a_lone_cr_ends_a_line() {
        let p = Path::new("g.txt");
        let want = vec![
            [10.0, 10.0, 20.0, 20.0],
            [12.0, 12.0, 20.0, 20.0],
            [14.0, 14.0, 20.0, 20.0],
        ];
        for text in [
            "10,10,20,20\r12,12,20,20\r14,14,20,20\r",
            "10,10,20,20\r\n12,12,20,20\n14,14,20,20",
            "10,10,20,20\r12,12,20,20\r\n14,14,20,20\n\n",
        ] {
            assert_eq!(
                parse_boxes_with(text, p, BoxColumns::AtLeast).unwrap(),
                want,
                "{text:?}"
            );
            assert_eq!(parse_boxes(text, p).unwrap(), want, "{text:?}");
        }
        // Line numbers count CR breaks too.
        let e = parse_boxes("1,2,3,4\r1,2,x,4\r", p).unwrap_err();
        assert!(e.to_string().starts_with("g.txt:2:"), "{e}");
        assert_eq!(parse_numbers("0.1\r0.2\r", p).unwrap(), vec![0.1, 0.2]);
    }

    #[test]
    fn boxes_run_together_on_one_line_are_refused() {
        let p = Path::new("g.txt");
        let at = BoxColumns::AtLeast;
        for text in [
            "10,10,20,20,12,12,20,20,14,14,20,20\n",
            "1,2,3,4,5,6,7,8\n1,2,3,4,5,6,7,8\n",
        ] {
            let e = parse_boxes_with(text, p, at).unwrap_err().to_string();
            assert!(
                e.starts_with("g.txt:1: ") && e.contains("boxes on one line"),
                "{e}"
            );
        }
        // Flag columns that are no multiple of 4 are still read.
        assert_eq!(
            parse_boxes_with("1,2,3,4,0,1\n5,6,7,8,1,1\n", p, at)
                .unwrap()
                .len(),
            2
        );
    }

    #[test]
    fn partly_nan_ground_truth_is_refused() {
        let p = Path::new("g.txt");
        let at = BoxColumns::AtLeast;
        let e = parse_boxes_with("10,10,20,20\nNaN,12,20,20\n", p, at).unwrap_err();
        assert!(
            e.to_string()
                .starts_with("g.txt:2: box 'NaN,12,20,20' is partly NaN"),
            "{e}"
        );
        let b = parse_boxes_with("10,10,20,20\nNaN,NaN,NaN,NaN\nnan nan nan nan\n", p, at).unwrap();
        assert!(b[1].iter().chain(&b[2]).all(|v| v.is_nan()));
    }

    #[test]
    fn the_blank_line_advice_suits_the_file() {
        let p = Path::new("f.txt");
        let gt = parse_boxes_with("1,2,3,4\n\n1,2,3,4\n", p, BoxColumns::AtLeast).unwrap_err();
        assert!(gt.to_string().contains("NaN,NaN,NaN,NaN"), "{gt}");
        // Results: analyze refuses NaN predictions, so NaN is not the advice.
        let res = parse_boxes("1,2,3,4\n\n1,2,3,4\n", p).unwrap_err();
        assert!(!res.to_string().contains("NaN"), "{res}");
        assert!(
            res.to_string()
                .contains("needs an x,y,w,h box on every frame"),
            "{res}"
        );
    }

    #[test]
    fn an_empty_field_is_refused_not_collapsed() {
        let p = Path::new("gt.txt");
        let e = parse_boxes("1,2,3,4\n10,,10,20,20\n", p)
            .unwrap_err()
            .to_string();
        assert!(e.contains("gt.txt:2") && e.contains("empty field"), "{e}");
        let e = parse_numbers("0.5\n;\n", p).unwrap_err().to_string();
        assert!(e.contains("gt.txt:2"), "{e}");
        // Spaces around commas, one trailing separator, tabs and spaces alone: fine.
        for text in [
            "1, 2, 3, 4\n",
            "1,2,3,4,\n",
            "1\t2\t3\t4\n",
            " 1  2 3\t4\n",
            "1;2;3;4\n",
        ] {
            let b = parse_boxes(text, p).unwrap();
            assert_eq!(b.len(), 1, "{text:?}");
            assert_eq!(b[0], [1.0, 2.0, 3.0, 4.0], "{text:?}");
        }
    }
}
