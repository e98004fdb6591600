//! LaSOT, train split.
//!
//! Layout: `ROOT/<class>/<class>-<n>/groundtruth.txt` (`x,y,w,h`),
//! `full_occlusion.txt` and `out_of_view.txt` (one comma-separated line of 0/1 per
//! frame) and frames `img/%08d.jpg` from 1. The train split is the 1,120 sequence
//! names of `assets/data_specs/lasot_train_split.txt` (pytracking's list); sequences
//! of the split that are not on disk are an error, so a partial copy is noticed.
//! A frame is visible when it is neither fully occluded nor out of view and its box
//! is valid. The files are read by the one LaSOT parser, [`crate::data::datasets::lasot`],
//! which evaluation shares.

use std::path::{Path, PathBuf};

use super::{box_valid, boxes_f32, DataError, SequenceAnno, TrackingDataset};
use crate::data::datasets::lasot;

/// The shipped train split (sequence names).
pub const TRAIN_SPLIT: &str = include_str!("../../../assets/data_specs/lasot_train_split.txt");

/// The LaSOT training set.
#[derive(Debug, Clone)]
pub struct Lasot {
    root: PathBuf,
    sequences: Vec<String>,
}

impl Lasot {
    /// Opens the train split at `root`.
    pub fn open(root: &Path) -> Result<Self, DataError> {
        let names: Vec<String> = TRAIN_SPLIT
            .lines()
            .map(|l| l.trim().to_string())
            .filter(|l| !l.is_empty())
            .collect();
        Self::open_sequences(root, names)
    }

    /// Opens the named sequences (`<class>-<n>`) at `root`.
    pub fn open_sequences(root: &Path, sequences: Vec<String>) -> Result<Self, DataError> {
        let ds = Self {
            root: root.to_path_buf(),
            sequences,
        };
        if ds.sequences.is_empty() {
            return Err(DataError::Config("LaSOT: no sequences".into()));
        }
        let missing: Vec<&String> = (0..ds.sequences.len())
            .filter(|&i| !ds.seq_dir(i).join("groundtruth.txt").is_file())
            .map(|i| &ds.sequences[i])
            .collect();
        if !missing.is_empty() {
            return Err(DataError::Layout {
                path: root.to_path_buf(),
                message: format!(
                    "{} of {} LaSOT sequences missing (first: {}/groundtruth.txt)",
                    missing.len(),
                    ds.sequences.len(),
                    ds.seq_dir_of(missing[0]).display()
                ),
            });
        }
        Ok(ds)
    }

    fn seq_dir_of(&self, name: &str) -> PathBuf {
        lasot::sequence_dir(&self.root, name)
    }

    fn seq_dir(&self, seq: usize) -> PathBuf {
        self.seq_dir_of(&self.sequences[seq])
    }

    /// The object class of sequence `seq` (the name before the last `-`).
    pub fn class_name(&self, seq: usize) -> &str {
        lasot::class_name(&self.sequences[seq])
    }
}

impl TrackingDataset for Lasot {
    fn name(&self) -> &str {
        "lasot"
    }

    fn num_sequences(&self) -> usize {
        self.sequences.len()
    }

    fn sequence_name(&self, seq: usize) -> String {
        self.sequences[seq].clone()
    }

    fn sequence_anno(&self, seq: usize) -> Result<SequenceAnno, DataError> {
        let anno = lasot::read(&self.seq_dir(seq))?;
        let boxes = boxes_f32(&anno.boxes);
        let visible = boxes
            .iter()
            .zip(anno.seen())
            .map(|(b, seen)| seen && box_valid(b))
            .collect();
        Ok(SequenceAnno { boxes, visible })
    }

    fn frame_path(&self, seq: usize, frame: usize) -> PathBuf {
        lasot::frame_path(&self.seq_dir(seq), frame)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::train::data::testutil::{write, write_frame};

    #[test]
    fn reads_layout_and_visibility() {
        let dir = tempfile::tempdir().unwrap();
        for name in ["airplane-1", "bear-12"] {
            let class = name.split('-').next().unwrap();
            let d = dir.path().join(class).join(name);
            write(
                &d.join("groundtruth.txt"),
                "1,2,30,40\n2,3,30,40\n3,4,30,40\n",
            );
            write(&d.join("full_occlusion.txt"), "0,1,0");
            write(&d.join("out_of_view.txt"), "0,0,1\n");
            write_frame(&d.join("img/00000001.jpg"), 32, 32, [1, 1, 8, 8]);
        }
        let ds =
            Lasot::open_sequences(dir.path(), vec!["airplane-1".into(), "bear-12".into()]).unwrap();
        assert_eq!(ds.num_sequences(), 2);
        assert_eq!(ds.class_name(1), "bear");
        let a = ds.sequence_anno(1).unwrap();
        assert_eq!(a.visible, vec![true, false, false]);
        assert!(ds
            .frame_path(0, 0)
            .ends_with("airplane/airplane-1/img/00000001.jpg"));
        // The full train split is not on disk here: a clear error.
        let e = Lasot::open(dir.path()).unwrap_err().to_string();
        assert!(e.contains("LaSOT sequences missing"), "{e}");
        assert_eq!(TRAIN_SPLIT.lines().count(), 1120);
    }
}
