//! COCO 2017 as a tracking set: each non-crowd object annotation is a one-frame
//! sequence (template and search are both cut from its image).
//!
//! Layout (pytracking's): `ROOT/annotations/instances_train2017.json` and
//! `ROOT/images/train2017/<file_name>`; the official archive layout
//! `ROOT/train2017/<file_name>` is accepted too.
//!
//! The instances file is 450 MB; it is parsed as a stream from a buffered reader and
//! only what training needs is kept (image id -> file name; per annotation its image,
//! box and category). Segmentations are skipped by the parser without being built.

use std::collections::HashMap;
use std::fmt;
use std::fs::File;
use std::io::BufReader;
use std::path::{Path, PathBuf};

use serde::de::{DeserializeSeed, Deserializer, IgnoredAny, MapAccess, SeqAccess, Visitor};
use serde::Deserialize;

use super::{box_valid, BoxXywh, DataError, SequenceAnno, TrackingDataset};

#[derive(Deserialize)]
struct RawImage {
    id: u64,
    file_name: String,
}

#[derive(Deserialize)]
struct RawAnnotation {
    image_id: u64,
    bbox: [f64; 4],
    #[serde(default)]
    iscrowd: u8,
    #[serde(default)]
    category_id: u64,
}

#[derive(Default)]
struct Index {
    images: Vec<RawImage>,
    annotations: Vec<RawAnnotation>,
}

/// Streams the `annotations` array, dropping crowd annotations as they pass.
struct NonCrowd<'a>(&'a mut Vec<RawAnnotation>);

impl<'de> DeserializeSeed<'de> for NonCrowd<'_> {
    type Value = ();
    fn deserialize<D: Deserializer<'de>>(self, d: D) -> Result<(), D::Error> {
        d.deserialize_seq(self)
    }
}

impl<'de> Visitor<'de> for NonCrowd<'_> {
    type Value = ();
    fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
        f.write_str("an array of COCO annotations")
    }
    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<(), A::Error> {
        while let Some(a) = seq.next_element::<RawAnnotation>()? {
            if a.iscrowd == 0 {
                self.0.push(a);
            }
        }
        Ok(())
    }
}

struct TopLevel;

impl<'de> Visitor<'de> for TopLevel {
    type Value = Index;
    fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
        f.write_str("a COCO instances object with \"images\" and \"annotations\"")
    }
    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<Index, A::Error> {
        let mut idx = Index::default();
        let (mut saw_images, mut saw_anns) = (false, false);
        while let Some(key) = map.next_key::<String>()? {
            match key.as_str() {
                "images" => {
                    idx.images = map.next_value()?;
                    saw_images = true;
                }
                "annotations" => {
                    map.next_value_seed(NonCrowd(&mut idx.annotations))?;
                    saw_anns = true;
                }
                _ => {
                    map.next_value::<IgnoredAny>()?;
                }
            }
        }
        if !saw_images {
            return Err(serde::de::Error::missing_field("images"));
        }
        if !saw_anns {
            return Err(serde::de::Error::missing_field("annotations"));
        }
        Ok(idx)
    }
}

/// One object: its image (index into the file names), box and category.
#[derive(Debug, Clone, Copy)]
struct Object {
    image: u32,
    bbox: BoxXywh,
    category: u32,
}

/// COCO 2017 (train by default) as one-frame sequences.
#[derive(Debug, Clone)]
pub struct Coco {
    image_dir: PathBuf,
    file_names: Vec<String>,
    objects: Vec<Object>,
}

impl Coco {
    /// Opens COCO 2017 train at `root`.
    pub fn open(root: &Path) -> Result<Self, DataError> {
        Self::open_split(root, "train2017")
    }

    /// Opens split `split` (`train2017`, `val2017`) at `root`.
    pub fn open_split(root: &Path, split: &str) -> Result<Self, DataError> {
        let ann = root
            .join("annotations")
            .join(format!("instances_{split}.json"));
        let image_dir = [root.join("images").join(split), root.join(split)]
            .into_iter()
            .find(|p| p.is_dir())
            .ok_or_else(|| DataError::Layout {
                path: root.to_path_buf(),
                message: format!("no images/{split}/ or {split}/ folder"),
            })?;
        Self::from_files(&ann, image_dir)
    }

    /// Reads an instances JSON file whose images live in `image_dir`.
    pub fn from_files(annotation_file: &Path, image_dir: PathBuf) -> Result<Self, DataError> {
        let f = File::open(annotation_file).map_err(|source| DataError::Io {
            path: annotation_file.to_path_buf(),
            source,
        })?;
        Self::from_reader(
            BufReader::with_capacity(1 << 20, f),
            annotation_file,
            image_dir,
        )
    }

    /// Reads an instances JSON document from `reader`; `annotation_file` names
    /// it in errors.
    pub fn from_reader(
        reader: impl std::io::Read,
        annotation_file: &Path,
        image_dir: PathBuf,
    ) -> Result<Self, DataError> {
        let mut de = serde_json::Deserializer::from_reader(reader);
        let json_err = |source| DataError::Json {
            path: annotation_file.to_path_buf(),
            source,
        };
        let idx = de.deserialize_map(TopLevel).map_err(json_err)?;
        de.end().map_err(json_err)?;
        let mut by_id = HashMap::with_capacity(idx.images.len());
        let mut file_names = Vec::with_capacity(idx.images.len());
        for (i, im) in idx.images.into_iter().enumerate() {
            by_id.insert(im.id, i as u32);
            file_names.push(im.file_name);
        }
        let mut objects = Vec::with_capacity(idx.annotations.len());
        for a in idx.annotations {
            let image = *by_id.get(&a.image_id).ok_or_else(|| DataError::Layout {
                path: annotation_file.to_path_buf(),
                message: format!("annotation refers to unknown image_id {}", a.image_id),
            })?;
            let b = a.bbox;
            objects.push(Object {
                image,
                bbox: [b[0] as f32, b[1] as f32, b[2] as f32, b[3] as f32],
                category: a.category_id as u32,
            });
        }
        if objects.is_empty() {
            return Err(DataError::Layout {
                path: annotation_file.to_path_buf(),
                message: "no non-crowd annotations".into(),
            });
        }
        Ok(Self {
            image_dir,
            file_names,
            objects,
        })
    }

    /// The category id of object `seq`.
    pub fn category(&self, seq: usize) -> u32 {
        self.objects[seq].category
    }
}

impl TrackingDataset for Coco {
    fn name(&self) -> &str {
        "coco"
    }

    fn is_video(&self) -> bool {
        false
    }

    fn num_sequences(&self) -> usize {
        self.objects.len()
    }

    fn sequence_name(&self, seq: usize) -> String {
        let o = &self.objects[seq];
        format!("{}#{seq}", self.file_names[o.image as usize])
    }

    fn sequence_anno(&self, seq: usize) -> Result<SequenceAnno, DataError> {
        let b = self.objects[seq].bbox;
        Ok(SequenceAnno {
            boxes: vec![b],
            visible: vec![box_valid(&b)],
        })
    }

    fn frame_path(&self, seq: usize, _frame: usize) -> PathBuf {
        self.image_dir
            .join(&self.file_names[self.objects[seq].image as usize])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::train::data::testutil::{write, write_frame};

    #[test]
    fn streams_instances_json() {
        let dir = tempfile::tempdir().unwrap();
        let r = dir.path();
        let json = r#"{"info": {"year": 2017, "nested": [1, {"a": []}]},
          "licenses": [],
          "annotations": [
            {"segmentation": [[1.0, 2.0, 3.0]], "area": 10.0, "iscrowd": 0, "image_id": 9,
             "bbox": [1.5, 2.0, 10.0, 12.0], "category_id": 18, "id": 1},
            {"segmentation": {"counts": [1, 2, 3], "size": [4, 5]}, "iscrowd": 1, "image_id": 9,
             "bbox": [0, 0, 40, 40], "category_id": 1, "id": 2},
            {"iscrowd": 0, "image_id": 7, "bbox": [3, 3, 0, 5], "category_id": 2, "id": 3}
          ],
          "images": [{"id": 9, "file_name": "000000000009.jpg", "height": 32, "width": 48},
                     {"id": 7, "file_name": "000000000007.jpg", "height": 32, "width": 48}],
          "categories": [{"id": 18, "name": "dog"}]}"#;
        write(&r.join("annotations/instances_train2017.json"), json);
        write_frame(
            &r.join("images/train2017/000000000009.jpg"),
            48,
            32,
            [1, 2, 10, 12],
        );
        let ds = Coco::open(r).unwrap();
        assert!(!ds.is_video());
        assert_eq!(ds.num_sequences(), 2, "the crowd annotation is dropped");
        assert_eq!(
            ds.sequence_anno(0).unwrap().boxes,
            vec![[1.5, 2.0, 10.0, 12.0]]
        );
        assert_eq!(ds.category(0), 18);
        assert_eq!(ds.sequence_anno(1).unwrap().visible, vec![false]);
        assert!(ds.frame_path(0, 0).is_file());
        assert!(ds.frame_path(1, 0).ends_with("000000000007.jpg"));

        write(
            &r.join("annotations/instances_train2017.json"),
            r#"{"images": [], "annotations": [{"image_id": 1,"#,
        );
        let e = Coco::open(r).unwrap_err().to_string();
        assert!(e.contains("instances_train2017.json"), "{e}");
        write(
            &r.join("annotations/instances_train2017.json"),
            r#"{"images": []}"#,
        );
        assert!(Coco::open(r)
            .unwrap_err()
            .to_string()
            .contains("annotations"));
    }
}
