//! TrackingNet training chunks `TRAIN_0` .. `TRAIN_11`.
//!
//! Layout: `ROOT/TRAIN_<k>/anno/<seq>.txt` (`x,y,w,h` per frame) and frames
//! `ROOT/TRAIN_<k>/frames/<seq>/<i>.jpg` from 0. The class of each sequence comes
//! from `assets/data_specs/trackingnet_classmap.txt` (pytracking's map). Every frame
//! with a valid box is visible (TrackingNet has no occlusion labels).

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use super::{box_valid, read_boxes_f32, sorted_entries, DataError, SequenceAnno, TrackingDataset};

/// The shipped class map (`<seq>\t<class>` per line).
pub const CLASS_MAP: &str = include_str!("../../../assets/data_specs/trackingnet_classmap.txt");

fn class_map() -> &'static HashMap<&'static str, &'static str> {
    static MAP: OnceLock<HashMap<&'static str, &'static str>> = OnceLock::new();
    MAP.get_or_init(|| {
        CLASS_MAP
            .lines()
            .filter_map(|l| l.split_once('\t'))
            .collect()
    })
}

/// The TrackingNet training set.
#[derive(Debug, Clone)]
pub struct TrackingNet {
    root: PathBuf,
    /// (chunk id, sequence name)
    sequences: Vec<(usize, String)>,
}

impl TrackingNet {
    /// Opens chunks `sets` (default: every `TRAIN_0..TRAIN_11` folder present) at `root`.
    pub fn open(root: &Path, sets: Option<&[usize]>) -> Result<Self, DataError> {
        let sets: Vec<usize> = match sets {
            Some(s) => s.to_vec(),
            None => (0..12)
                .filter(|k| root.join(format!("TRAIN_{k}")).is_dir())
                .collect(),
        };
        if sets.is_empty() {
            return Err(DataError::Layout {
                path: root.to_path_buf(),
                message: "no TRAIN_0 .. TRAIN_11 folder found".into(),
            });
        }
        let mut sequences = Vec::new();
        for k in sets {
            let anno = root.join(format!("TRAIN_{k}")).join("anno");
            for p in sorted_entries(&anno)? {
                if p.extension().is_some_and(|e| e == "txt") {
                    if let Some(stem) = p.file_stem().and_then(|s| s.to_str()) {
                        sequences.push((k, stem.to_string()));
                    }
                }
            }
        }
        if sequences.is_empty() {
            return Err(DataError::Layout {
                path: root.to_path_buf(),
                message: "no annotation files under TRAIN_*/anno".into(),
            });
        }
        Ok(Self {
            root: root.to_path_buf(),
            sequences,
        })
    }

    /// The object class of sequence `seq` from the class map, if listed.
    pub fn class_name(&self, seq: usize) -> Option<&'static str> {
        class_map().get(self.sequences[seq].1.as_str()).copied()
    }
}

impl TrackingDataset for TrackingNet {
    fn name(&self) -> &str {
        "trackingnet"
    }

    fn num_sequences(&self) -> usize {
        self.sequences.len()
    }

    fn sequence_name(&self, seq: usize) -> String {
        self.sequences[seq].1.clone()
    }

    fn sequence_anno(&self, seq: usize) -> Result<SequenceAnno, DataError> {
        let (k, name) = &self.sequences[seq];
        let p = self
            .root
            .join(format!("TRAIN_{k}"))
            .join("anno")
            .join(format!("{name}.txt"));
        let boxes = read_boxes_f32(&p)?;
        let visible = boxes.iter().map(box_valid).collect();
        Ok(SequenceAnno { boxes, visible })
    }

    fn frame_path(&self, seq: usize, frame: usize) -> PathBuf {
        let (k, name) = &self.sequences[seq];
        self.root
            .join(format!("TRAIN_{k}"))
            .join("frames")
            .join(name)
            .join(format!("{frame}.jpg"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::train::data::testutil::{write, write_frame};

    #[test]
    fn reads_chunks_and_classes() {
        let dir = tempfile::tempdir().unwrap();
        let r = dir.path();
        write(
            &r.join("TRAIN_0/anno/Nf1aqv5Fg5o_0.txt"),
            "1,1,10,10\n2,2,0,10\n",
        );
        write(&r.join("TRAIN_3/anno/AAB6lO-XiKE_0.txt"), "5,5,10,10\n");
        write_frame(
            &r.join("TRAIN_3/frames/AAB6lO-XiKE_0/0.jpg"),
            32,
            32,
            [5, 5, 10, 10],
        );
        let ds = TrackingNet::open(r, None).unwrap();
        assert_eq!(ds.num_sequences(), 2);
        assert_eq!(ds.class_name(0), Some("airplane"));
        assert_eq!(ds.class_name(1), Some("person"));
        assert_eq!(ds.sequence_anno(0).unwrap().visible, vec![true, false]);
        assert!(ds
            .frame_path(1, 0)
            .ends_with("TRAIN_3/frames/AAB6lO-XiKE_0/0.jpg"));
        assert!(ds.frame_path(1, 0).is_file());
        let only3 = TrackingNet::open(r, Some(&[3])).unwrap();
        assert_eq!(only3.num_sequences(), 1);
        assert!(TrackingNet::open(r, Some(&[5])).is_err());
        assert!(TrackingNet::open(&r.join("nothing"), None).is_err());
    }
}
