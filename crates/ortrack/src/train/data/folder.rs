//! A generic layout for users' own training videos.
//!
//! `ROOT/<sequence>/groundtruth.txt` holds one `x,y,w,h` per frame (commas, tabs or
//! spaces; `NaN,NaN,NaN,NaN` or a zero size where the target is not visible), and the
//! frames are the JPEG/PNG images of `ROOT/<sequence>/img/` (or of the sequence
//! folder itself), ordered by the number in their file names (`1.jpg`, `0002.png`,
//! `frame_10.jpg`, ...). An optional `absence.label` (one 0/1 per frame) marks frames
//! where the target is absent. Sequences are the sub-folders with a
//! `groundtruth.txt`, sorted by name; the number of frames must equal the number of
//! boxes.

use std::path::{Path, PathBuf};

use super::{
    box_valid, check_len, read_boxes_f32, sorted_entries, DataError, SequenceAnno, TrackingDataset,
};

/// Sequences in the generic folder layout.
#[derive(Debug, Clone)]
pub struct FolderDataset {
    sequences: Vec<(String, PathBuf, Vec<PathBuf>)>,
}

fn frame_number(p: &Path) -> Option<u64> {
    let stem = p.file_stem()?.to_str()?;
    let digits: String = stem
        .chars()
        .rev()
        .skip_while(|c| !c.is_ascii_digit())
        .take_while(|c| c.is_ascii_digit())
        .collect::<Vec<_>>()
        .into_iter()
        .rev()
        .collect();
    digits.parse().ok()
}

fn list_frames(dir: &Path) -> Result<Vec<PathBuf>, DataError> {
    let mut frames: Vec<(u64, PathBuf)> = sorted_entries(dir)?
        .into_iter()
        .filter(|p| {
            p.extension()
                .and_then(|e| e.to_str())
                .is_some_and(|e| matches!(e.to_ascii_lowercase().as_str(), "jpg" | "jpeg" | "png"))
        })
        .filter_map(|p| frame_number(&p).map(|n| (n, p)))
        .collect();
    frames.sort();
    Ok(frames.into_iter().map(|(_, p)| p).collect())
}

impl FolderDataset {
    /// Opens every sequence under `root`.
    pub fn open(root: &Path) -> Result<Self, DataError> {
        let mut sequences = Vec::new();
        for dir in sorted_entries(root)? {
            if !dir.join("groundtruth.txt").is_file() {
                continue;
            }
            let img = dir.join("img");
            let frames = list_frames(if img.is_dir() { &img } else { &dir })?;
            let name = dir
                .file_name()
                .and_then(|n| n.to_str())
                .unwrap_or("?")
                .to_string();
            sequences.push((name, dir, frames));
        }
        if sequences.is_empty() {
            return Err(DataError::Layout {
                path: root.to_path_buf(),
                message: "no <sequence>/groundtruth.txt found".into(),
            });
        }
        Ok(Self { sequences })
    }
}

impl TrackingDataset for FolderDataset {
    fn name(&self) -> &str {
        "folder"
    }

    fn num_sequences(&self) -> usize {
        self.sequences.len()
    }

    fn sequence_name(&self, seq: usize) -> String {
        self.sequences[seq].0.clone()
    }

    fn sequence_anno(&self, seq: usize) -> Result<SequenceAnno, DataError> {
        let (_, dir, frames) = &self.sequences[seq];
        let gt = dir.join("groundtruth.txt");
        let boxes = read_boxes_f32(&gt)?;
        if frames.len() != boxes.len() {
            return Err(DataError::Layout {
                path: dir.clone(),
                message: format!(
                    "{} frames but {} boxes in groundtruth.txt",
                    frames.len(),
                    boxes.len()
                ),
            });
        }
        let absence = dir.join("absence.label");
        let absent = if absence.is_file() {
            let a = crate::data::boxfile::read_flags(&absence)?;
            check_len(&absence, a.len(), boxes.len())?;
            a
        } else {
            vec![false; boxes.len()]
        };
        let visible = boxes
            .iter()
            .zip(&absent)
            .map(|(b, &a)| !a && box_valid(b))
            .collect();
        Ok(SequenceAnno { boxes, visible })
    }

    fn frame_path(&self, seq: usize, frame: usize) -> PathBuf {
        self.sequences[seq].2[frame].clone()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::train::data::testutil::{write, write_frame};

    #[test]
    fn orders_frames_by_number() {
        let dir = tempfile::tempdir().unwrap();
        let s = dir.path().join("walk");
        write(
            &s.join("groundtruth.txt"),
            "1 1 5 5\n2 2 5 5\nNaN NaN NaN NaN\n",
        );
        for n in ["frame_2.png", "frame_10.png", "frame_1.png"] {
            write_frame(&s.join("img").join(n), 16, 16, [1, 1, 5, 5]);
        }
        std::fs::create_dir_all(dir.path().join("not_a_sequence")).unwrap();
        let ds = FolderDataset::open(dir.path()).unwrap();
        assert_eq!(ds.num_sequences(), 1);
        assert!(ds.frame_path(0, 2).ends_with("frame_10.png"));
        assert_eq!(
            ds.sequence_anno(0).unwrap().visible,
            vec![true, true, false]
        );
        write(&s.join("groundtruth.txt"), "1 1 5 5\n");
        assert!(ds
            .sequence_anno(0)
            .unwrap_err()
            .to_string()
            .contains("3 frames but 1 boxes"));
        assert_eq!(frame_number(Path::new("a/0007.jpg")), Some(7));
    }
}
