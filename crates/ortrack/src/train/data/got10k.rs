//! GOT-10k training set (and anything written in its layout, such as
//! `ortrack synth --layout got10k`).
//!
//! Layout: `ROOT/list.txt` (sequence folder names, one per line) and per sequence
//! `ROOT/<seq>/groundtruth.txt` (`x,y,w,h`), `absence.label` (1 = target absent),
//! `cover.label` (visible fraction in eighths, 0..8) and frames `%08d.jpg` from 1.
//! `ROOT` may also be the dataset folder that holds `train/`.
//!
//! A frame is visible when the target is not absent, its cover is above 0 (when
//! `cover.label` exists) and its box is valid, as pytracking's reader decides.
//! Splits (`VotTrain`, ...) are pytracking's: line indices into `list.txt`, shipped in
//! `assets/data_specs/`. The files are read by the one GOT-10k parser,
//! [`crate::data::datasets::got10k`], which evaluation shares.

use std::path::{Path, PathBuf};

use super::{box_valid, boxes_f32, DataError, SequenceAnno, TrackingDataset};
use crate::data::datasets::{got10k, read_list};

/// Which sequences of the training set.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Got10kSplit {
    /// Every sequence of `list.txt`.
    All,
    /// The VOT-permitted training split (`got10k_vot_train_split.txt`).
    VotTrain,
    /// The VOT-permitted validation split (`got10k_vot_val_split.txt`).
    VotVal,
    /// pytracking's `train` split (`got10k_train_split.txt`).
    Train,
    /// pytracking's `val` split (`got10k_val_split.txt`).
    Val,
    /// pytracking's `train_full` split (`got10k_train_full_split.txt`).
    TrainFull,
}

impl Got10kSplit {
    /// The split's index list (indices into `list.txt`), or `None` for `All`.
    pub fn indices(self) -> Option<&'static str> {
        Some(match self {
            Got10kSplit::All => return None,
            Got10kSplit::VotTrain => {
                include_str!("../../../assets/data_specs/got10k_vot_train_split.txt")
            }
            Got10kSplit::VotVal => {
                include_str!("../../../assets/data_specs/got10k_vot_val_split.txt")
            }
            Got10kSplit::Train => include_str!("../../../assets/data_specs/got10k_train_split.txt"),
            Got10kSplit::Val => include_str!("../../../assets/data_specs/got10k_val_split.txt"),
            Got10kSplit::TrainFull => {
                include_str!("../../../assets/data_specs/got10k_train_full_split.txt")
            }
        })
    }
}

/// A GOT-10k-layout training set.
#[derive(Debug, Clone)]
pub struct Got10k {
    root: PathBuf,
    sequences: Vec<String>,
}

impl Got10k {
    /// Opens the training set at `root` (the `train` folder or its parent).
    pub fn open(root: &Path, split: Got10kSplit) -> Result<Self, DataError> {
        let root = if !root.join("list.txt").is_file() && root.join("train/list.txt").is_file() {
            root.join("train")
        } else {
            root.to_path_buf()
        };
        let list_path = root.join("list.txt");
        let all: Vec<String> = read_list(&list_path)?;
        let sequences = match split.indices() {
            None => all,
            Some(text) => {
                let mut v = Vec::new();
                for (i, l) in text.lines().enumerate() {
                    let l = l.trim();
                    if l.is_empty() {
                        continue;
                    }
                    let idx: usize = l.parse().map_err(|_| DataError::Parse {
                        path: PathBuf::from(format!("assets/data_specs/{split:?}")),
                        line: i + 1,
                        message: format!("expected a sequence index, found {l:?}"),
                    })?;
                    let name = all.get(idx).ok_or_else(|| DataError::Layout {
                        path: list_path.clone(),
                        message: format!(
                            "split {split:?} refers to sequence index {idx}, but list.txt has {} \
                             sequences (is this the full GOT-10k train set?)",
                            all.len()
                        ),
                    })?;
                    v.push(name.clone());
                }
                v
            }
        };
        if sequences.is_empty() {
            return Err(DataError::Layout {
                path: list_path,
                message: "no sequences listed".into(),
            });
        }
        Ok(Self { root, sequences })
    }

    /// The folder that holds the sequences.
    pub fn root(&self) -> &Path {
        &self.root
    }
}

impl TrackingDataset for Got10k {
    fn name(&self) -> &str {
        "got10k"
    }

    fn num_sequences(&self) -> usize {
        self.sequences.len()
    }

    fn sequence_name(&self, seq: usize) -> String {
        self.sequences[seq].clone()
    }

    fn sequence_anno(&self, seq: usize) -> Result<SequenceAnno, DataError> {
        let anno = got10k::read(&self.root.join(&self.sequences[seq]))?;
        let boxes = boxes_f32(&anno.boxes);
        let (absent, cover) = (anno.absent.as_deref(), anno.cover.as_deref());
        let visible = (0..boxes.len())
            .map(|i| {
                !absent.is_some_and(|a| a[i])
                    && cover.is_none_or(|c| c[i] > 0)
                    && box_valid(&boxes[i])
            })
            .collect();
        Ok(SequenceAnno { boxes, visible })
    }

    fn frame_path(&self, seq: usize, frame: usize) -> PathBuf {
        got10k::frame_path(&self.root.join(&self.sequences[seq]), frame)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::train::data::testutil::{write, write_frame};

    /// Writes a 3-sequence GOT-10k layout under `root/train`.
    pub(crate) fn mini_got10k(root: &Path) {
        let train = root.join("train");
        write(
            &train.join("list.txt"),
            "GOT-10k_Train_000001\nGOT-10k_Train_000002\nGOT-10k_Train_000003\n",
        );
        for s in 1..=3 {
            let d = train.join(format!("GOT-10k_Train_{s:06}"));
            write(
                &d.join("groundtruth.txt"),
                "10,10,20,20\n12,11,20,20\n14,12,20,20\n0,0,0,0\n",
            );
            write(&d.join("absence.label"), "0\n1\n0\n0\n");
            write(&d.join("cover.label"), "8\n0\n3\n8\n");
            for f in 1..=4 {
                write_frame(&d.join(format!("{f:08}.jpg")), 64, 48, [10, 10, 20, 20]);
            }
        }
    }

    #[test]
    fn reads_layout_and_visibility() {
        let dir = tempfile::tempdir().unwrap();
        mini_got10k(dir.path());
        let ds = Got10k::open(dir.path(), Got10kSplit::All).unwrap();
        assert_eq!(ds.num_sequences(), 3);
        assert_eq!(ds.sequence_name(1), "GOT-10k_Train_000002");
        let a = ds.sequence_anno(0).unwrap();
        assert_eq!(a.boxes[1], [12.0, 11.0, 20.0, 20.0]);
        // Frame 1 absent, frame 3 has a zero box: visible = not absent & cover > 0 & valid.
        assert_eq!(a.visible, vec![true, false, true, false]);
        let p = ds.frame_path(2, 0);
        assert!(p.ends_with("GOT-10k_Train_000003/00000001.jpg"));
        let img = crate::train::data::load_frame(&p).unwrap();
        assert_eq!(img.dimensions(), (64, 48));
    }

    #[test]
    fn split_indices_beyond_the_list_are_an_error() {
        let dir = tempfile::tempdir().unwrap();
        mini_got10k(dir.path());
        let e = Got10k::open(dir.path(), Got10kSplit::VotTrain)
            .unwrap_err()
            .to_string();
        assert!(e.contains("list.txt has 3 sequences"), "{e}");
        // The shipped list: 7086 indices, first 3784.
        let v = Got10kSplit::VotTrain.indices().unwrap();
        assert_eq!(v.lines().filter(|l| !l.trim().is_empty()).count(), 7086);
        assert_eq!(v.lines().next(), Some("3784"));
    }

    #[test]
    fn mismatched_label_length_is_reported() {
        let dir = tempfile::tempdir().unwrap();
        mini_got10k(dir.path());
        write(
            &dir.path().join("train/GOT-10k_Train_000001/absence.label"),
            "0\n0\n",
        );
        let ds = Got10k::open(dir.path(), Got10kSplit::All).unwrap();
        let e = ds.sequence_anno(0).unwrap_err().to_string();
        assert!(
            e.contains("absence.label") && e.contains("2 values for 4"),
            "{e}"
        );
    }
}
