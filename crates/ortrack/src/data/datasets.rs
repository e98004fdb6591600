//! The on-disk formats of the datasets that both evaluation
//! ([`crate::eval::datasets`]) and training ([`crate::train::data`]) read:
//! one parser per format, so that a sequence means the same frames and boxes
//! to both. What each side makes of the annotations (the benchmark's
//! visibility for scoring, pytracking's visibility for sampling) and which
//! sequences it takes (test or train split) stays with that side.
//!
//! - [LaSOT](lasot): `ROOT/<class>/<class>-<n>/groundtruth.txt` (`x,y,w,h`),
//!   `full_occlusion.txt` and `out_of_view.txt` (0/1 per frame, on one
//!   comma-separated line), frames `img/%08d.jpg` from 1.
//! - [GOT-10k](got10k): `ROOT/list.txt` (sequence folder names) and per
//!   sequence `groundtruth.txt`, optional `absence.label` (1 = target absent)
//!   and `cover.label` (visible fraction in eighths, 0..8), frames `%08d.jpg`
//!   from 1.
//!
//! Boxes and flags are read by the one box-file reader, [`super::boxfile`].

use std::path::{Path, PathBuf};

use super::boxfile::{read_ground_truth, read_labels, BoxFileError};

/// Why a dataset's annotations cannot be read.
#[derive(Debug, thiserror::Error)]
pub enum AnnotationError {
    /// A box, flag or list file is unreadable or malformed (`file:line`).
    #[error(transparent)]
    File(#[from] BoxFileError),
    /// A file the format requires is absent.
    #[error("{what} not found: {path}")]
    Missing {
        /// What was looked for ("annotation", "occlusion flags", ...).
        what: &'static str,
        /// Where.
        path: PathBuf,
    },
    /// A per-frame file does not have one value per annotated frame.
    #[error("{path}: {got} values for {frames} annotated frames")]
    Length {
        /// The file.
        path: PathBuf,
        /// Values it holds.
        got: usize,
        /// Frames of the ground truth.
        frames: usize,
    },
}

fn require(path: PathBuf, what: &'static str) -> Result<PathBuf, AnnotationError> {
    if path.is_file() {
        Ok(path)
    } else {
        Err(AnnotationError::Missing { what, path })
    }
}

/// Reads labels in `0..=max` (`max` 1: 0/1 flags) that must hold one value
/// per frame.
fn flags_for(path: &Path, frames: usize, max: u32) -> Result<Vec<u32>, AnnotationError> {
    let v = read_labels(path, max)?;
    if v.len() != frames {
        return Err(AnnotationError::Length {
            path: path.to_path_buf(),
            got: v.len(),
            frames,
        });
    }
    Ok(v)
}

/// Reads a list of names, one per line (GOT-10k `list.txt`, LaSOT
/// `testing_set.txt`): lines trimmed, blank lines skipped.
pub fn read_list(path: &Path) -> Result<Vec<String>, AnnotationError> {
    let text = std::fs::read_to_string(path).map_err(|source| BoxFileError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    Ok(text
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty())
        .map(String::from)
        .collect())
}

/// The path of frame `frame` (0-based) named `%08d.jpg` from 1 in `dir`.
fn numbered_jpg(dir: &Path, frame: usize) -> PathBuf {
    dir.join(format!("{:08}.jpg", frame + 1))
}

pub mod lasot {
    //! LaSOT: `ROOT/<class>/<class>-<n>/` with `groundtruth.txt`,
    //! `full_occlusion.txt`, `out_of_view.txt` and `img/%08d.jpg`.

    use std::path::{Path, PathBuf};

    use super::{flags_for, numbered_jpg, read_ground_truth, require, AnnotationError};

    /// The annotations of one LaSOT sequence, as the files hold them.
    #[derive(Debug, Clone, PartialEq)]
    pub struct Annotations {
        /// Box per frame `[x, y, w, h]`.
        pub boxes: Vec<[f64; 4]>,
        /// `full_occlusion.txt`: the target is fully occluded.
        pub full_occlusion: Vec<bool>,
        /// `out_of_view.txt`: the target is out of view.
        pub out_of_view: Vec<bool>,
    }

    impl Annotations {
        /// Whether the target is seen in each frame: neither fully occluded
        /// nor out of view.
        pub fn seen(&self) -> Vec<bool> {
            self.full_occlusion
                .iter()
                .zip(&self.out_of_view)
                .map(|(o, v)| !o && !v)
                .collect()
        }
    }

    /// The object class of sequence `name` (`<class>-<n>`): the name before
    /// the last `-`.
    pub fn class_name(name: &str) -> &str {
        name.rsplit_once('-').map_or(name, |(c, _)| c)
    }

    /// The folder of sequence `name` under `root`: `root/<class>/<name>`.
    pub fn sequence_dir(root: &Path, name: &str) -> PathBuf {
        root.join(class_name(name)).join(name)
    }

    /// Frame `frame` (0-based) of the sequence in `dir`: `img/%08d.jpg` from 1.
    pub fn frame_path(dir: &Path, frame: usize) -> PathBuf {
        numbered_jpg(&dir.join("img"), frame)
    }

    /// Reads the sequence in `dir`: its ground truth (at least one box) and
    /// both flag files, each with one value, 0 or 1, per box.
    pub fn read(dir: &Path) -> Result<Annotations, AnnotationError> {
        let boxes = read_ground_truth(&require(dir.join("groundtruth.txt"), "annotation")?)?;
        let flags = |name, what| -> Result<Vec<bool>, AnnotationError> {
            let p = require(dir.join(name), what)?;
            Ok(flags_for(&p, boxes.len(), 1)?
                .into_iter()
                .map(|v| v == 1)
                .collect())
        };
        Ok(Annotations {
            full_occlusion: flags("full_occlusion.txt", "occlusion flags")?,
            out_of_view: flags("out_of_view.txt", "out-of-view flags")?,
            boxes,
        })
    }
}

pub mod got10k {
    //! GOT-10k: `ROOT/list.txt` and per sequence `groundtruth.txt`, optional
    //! `absence.label` and `cover.label`, frames `%08d.jpg`.

    use std::path::{Path, PathBuf};

    use super::{flags_for, numbered_jpg, read_ground_truth, require, AnnotationError};

    /// The annotations of one GOT-10k sequence, as the files hold them.
    #[derive(Debug, Clone, PartialEq)]
    pub struct Annotations {
        /// Box per frame `[x, y, w, h]`.
        pub boxes: Vec<[f64; 4]>,
        /// `absence.label` (true = the target is absent), when the sequence
        /// has one.
        pub absent: Option<Vec<bool>>,
        /// `cover.label` (the visible fraction in eighths, 0..8), when the
        /// sequence has one.
        pub cover: Option<Vec<i64>>,
    }

    /// Frame `frame` (0-based) of the sequence in `dir`: `%08d.jpg` from 1.
    pub fn frame_path(dir: &Path, frame: usize) -> PathBuf {
        numbered_jpg(dir, frame)
    }

    /// Reads the sequence in `dir`: its ground truth (at least one box) and,
    /// where present, `absence.label` (0 or 1) and `cover.label` (0 to 8),
    /// each with one value per box.
    pub fn read(dir: &Path) -> Result<Annotations, AnnotationError> {
        let boxes = read_ground_truth(&require(dir.join("groundtruth.txt"), "annotation")?)?;
        let optional = |name: &str, max| -> Result<Option<Vec<u32>>, AnnotationError> {
            let p = dir.join(name);
            p.is_file()
                .then(|| flags_for(&p, boxes.len(), max))
                .transpose()
        };
        let absent = optional("absence.label", 1)?.map(|a| a.iter().map(|&v| v == 1).collect());
        let cover = optional("cover.label", 8)?.map(|c| c.into_iter().map(i64::from).collect());
        Ok(Annotations {
            boxes,
            absent,
            cover,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write(path: &Path, text: &str) {
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        std::fs::write(path, text).unwrap();
    }

    #[test]
    fn lasot_reads_boxes_and_both_flag_files() {
        let d = tempfile::tempdir().unwrap();
        let dir = lasot::sequence_dir(d.path(), "bear-12");
        assert!(dir.ends_with("bear/bear-12"));
        write(
            &dir.join("groundtruth.txt"),
            "1,2,30,40\n2,3,30,40\n3,4,30,40\n",
        );
        write(&dir.join("full_occlusion.txt"), "0,1,0");
        write(&dir.join("out_of_view.txt"), "0,0,1\n");
        let a = lasot::read(&dir).unwrap();
        assert_eq!(a.boxes[2], [3.0, 4.0, 30.0, 40.0]);
        assert_eq!(a.seen(), vec![true, false, false]);
        assert!(lasot::frame_path(&dir, 0).ends_with("bear-12/img/00000001.jpg"));
        write(&dir.join("out_of_view.txt"), "0,0\n");
        let e = lasot::read(&dir).unwrap_err().to_string();
        assert!(e.contains("out_of_view.txt: 2 values for 3"), "{e}");
        std::fs::remove_file(dir.join("full_occlusion.txt")).unwrap();
        let e = lasot::read(&dir).unwrap_err().to_string();
        assert!(e.starts_with("occlusion flags not found"), "{e}");
    }

    #[test]
    fn got10k_labels_are_optional_but_must_match_the_boxes() {
        let d = tempfile::tempdir().unwrap();
        let dir = d.path().join("GOT-10k_Train_000001");
        write(&dir.join("groundtruth.txt"), "10,10,20,20\n12,11,20,20\n");
        let a = got10k::read(&dir).unwrap();
        assert_eq!((a.absent, a.cover), (None, None));
        write(&dir.join("absence.label"), "0\n1\n");
        write(&dir.join("cover.label"), "8\n0\n");
        let a = got10k::read(&dir).unwrap();
        assert_eq!(a.absent, Some(vec![false, true]));
        assert_eq!(a.cover, Some(vec![8, 0]));
        write(&dir.join("cover.label"), "8\n");
        let e = got10k::read(&dir).unwrap_err().to_string();
        assert!(e.contains("cover.label: 1 values for 2"), "{e}");
        // absence.label holds flags, cover.label eighths.
        write(&dir.join("cover.label"), "8\n9\n");
        let e = got10k::read(&dir).unwrap_err().to_string();
        assert!(
            e.contains("cover.label:2: expected an integer from 0 to 8"),
            "{e}"
        );
        write(&dir.join("cover.label"), "8\n0\n");
        for bad in ["0\n2\n", "0\n-1\n"] {
            write(&dir.join("absence.label"), bad);
            let e = got10k::read(&dir).unwrap_err().to_string();
            assert!(
                e.contains("absence.label:2: expected a flag, 0 or 1"),
                "{bad:?}: {e}"
            );
        }
        write(&dir.join("absence.label"), "0\n1\n");
        write(&dir.join("groundtruth.txt"), "10,10,20,20\n\n12,11,20,20\n");
        let e = got10k::read(&dir).unwrap_err().to_string();
        assert!(e.contains("groundtruth.txt:2: blank line"), "{e}");
        write(&d.path().join("list.txt"), " a \n\nb\n");
        assert_eq!(read_list(&d.path().join("list.txt")).unwrap(), ["a", "b"]);
    }
}
