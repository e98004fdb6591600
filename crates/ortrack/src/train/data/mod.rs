//! Training data: dataset readers, the pair sampler, processing (jitter, crops,
//! augmentation, targets) and the prefetching loader (docs/spec.md, section 5).
//!
//! The rooms follow pytracking's `lib/train/data` and `lib/train/dataset`:
//!
//! | module | what it holds |
//! | --- | --- |
//! | [`got10k`], [`lasot`], [`coco`], [`trackingnet`], [`folder`] | readers: one [`TrackingDataset`] per training set |
//! | [`sampler`] | template/search pairs: dataset ratios, max gap, visible frames |
//! | [`processing`] | jitter, `sample_target` crops, GT in the crop, augmentation, normalisation |
//! | [`heatmap`] | the Gaussian heat-map targets of the center head |
//! | [`loader`] | worker threads with prefetching; batches of plain `f32` buffers |
//!
//! Every random choice of training pair `i` of epoch `e` is drawn from one generator
//! seeded by `(seed, e, i)`, so a run is reproducible and resumable from any step
//! regardless of thread timing.

pub mod coco;
pub mod folder;
pub mod got10k;
pub mod heatmap;
pub mod lasot;
pub mod loader;
pub mod processing;
pub mod sampler;
pub mod trackingnet;

use std::path::{Path, PathBuf};

use crate::data::boxfile::BoxFileError;
use crate::data::datasets::AnnotationError;

pub use loader::{Batch, BatchStream, Loader, LoaderConfig, PairSource, Sample};
pub use processing::{Processing, ProcessingConfig, Rejection, TrainingPair};
pub use sampler::{FramePair, Sampler, SamplerConfig};

/// An axis-aligned box `[x, y, w, h]` in pixels (top-left corner, size).
pub type BoxXywh = [f32; 4];

/// Errors of the training-data readers and pipeline.
#[derive(Debug, thiserror::Error)]
pub enum DataError {
    /// A file or directory could not be read.
    #[error("{path}: {source}")]
    Io {
        /// The path.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// A box or flag file is malformed (the crate's one box-file reader,
    /// [`crate::data::boxfile`], names `file:line`).
    #[error(transparent)]
    File(#[from] BoxFileError),
    /// A line of an annotation file is malformed.
    #[error("{path}:{line}: {message}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// What was expected.
        message: String,
    },
    /// A dataset layout is not what the reader expects.
    #[error("{path}: {message}")]
    Layout {
        /// The directory or file.
        path: PathBuf,
        /// What was expected there.
        message: String,
    },
    /// An image could not be decoded.
    #[error("{path}: cannot decode image: {source}")]
    Image {
        /// The image file.
        path: PathBuf,
        /// The decoder's error.
        source: image::ImageError,
    },
    /// A JSON annotation file is malformed.
    #[error("{path}: {source}")]
    Json {
        /// The file.
        path: PathBuf,
        /// The parser's error (with line and column).
        source: serde_json::Error,
    },
    /// A sampler or loader setting is unusable.
    #[error("{0}")]
    Config(String),
    /// No valid pair was found after many redraws.
    #[error("no valid training pair after {attempts} draws (last: {last})")]
    NoValidPair {
        /// Number of draws.
        attempts: usize,
        /// Why the last draw was rejected.
        last: String,
    },
    /// A crop failed (from `sample_target`).
    #[error("crop failed: {0}")]
    Crop(String),
    /// Masking failed.
    #[error(transparent)]
    Masking(#[from] crate::train::masking::MaskingError),
}

impl From<AnnotationError> for DataError {
    fn from(e: AnnotationError) -> Self {
        match e {
            AnnotationError::File(BoxFileError::Io { path, source }) => {
                DataError::Io { path, source }
            }
            AnnotationError::File(e) => DataError::File(e),
            AnnotationError::Missing { what, path } => DataError::Layout {
                path,
                message: format!("{what} not found"),
            },
            AnnotationError::Length { path, got, frames } => DataError::Layout {
                path,
                message: format!("{got} values for {frames} annotated frames"),
            },
        }
    }
}

/// The per-frame annotation of one sequence: boxes and target visibility.
#[derive(Debug, Clone, PartialEq)]
pub struct SequenceAnno {
    /// Box per frame, pixels, xywh (NaN where the annotation is missing).
    pub boxes: Vec<BoxXywh>,
    /// Whether the target is visible in each frame (present, not fully occluded,
    /// with a valid box `w > 0 && h > 0`).
    pub visible: Vec<bool>,
}

impl SequenceAnno {
    /// Number of frames.
    pub fn len(&self) -> usize {
        self.boxes.len()
    }

    /// Whether the sequence has no frame.
    pub fn is_empty(&self) -> bool {
        self.boxes.is_empty()
    }

    /// Number of visible frames.
    pub fn num_visible(&self) -> usize {
        self.visible.iter().filter(|&&v| v).count()
    }
}

/// Whether a box is a valid annotation (`w > 0 && h > 0`, finite), pytracking's `valid`.
pub fn box_valid(b: &BoxXywh) -> bool {
    b.iter().all(|v| v.is_finite()) && b[2] > 0.0 && b[3] > 0.0
}

/// A training set: sequences of frames with one annotated target each.
///
/// Image datasets (COCO) are one-frame sequences (`is_video() == false`).
pub trait TrackingDataset: Send + Sync {
    /// Short name, e.g. `got10k`.
    fn name(&self) -> &str;
    /// Whether sequences are videos (template and search from different frames).
    fn is_video(&self) -> bool {
        true
    }
    /// Number of sequences.
    fn num_sequences(&self) -> usize;
    /// Name of sequence `seq` (folder name, or `image_id/annotation` for COCO).
    fn sequence_name(&self, seq: usize) -> String;
    /// Boxes and visibility of sequence `seq` (read from disk on demand).
    fn sequence_anno(&self, seq: usize) -> Result<SequenceAnno, DataError>;
    /// Path of frame `frame` (0-based) of sequence `seq`.
    fn frame_path(&self, seq: usize, frame: usize) -> PathBuf;
}

/// A decoded RGB8 frame.
pub type RgbFrame = image::RgbImage;

/// Decodes an image file to RGB8.
pub fn load_frame(path: &Path) -> Result<RgbFrame, DataError> {
    let img = image::ImageReader::open(path)
        .map_err(|source| DataError::Io {
            path: path.to_path_buf(),
            source,
        })?
        .with_guessed_format()
        .map_err(|source| DataError::Io {
            path: path.to_path_buf(),
            source,
        })?
        .decode()
        .map_err(|source| DataError::Image {
            path: path.to_path_buf(),
            source,
        })?;
    Ok(img.into_rgb8())
}

/// Boxes as training holds them (`f32`).
pub(crate) fn boxes_f32(boxes: &[[f64; 4]]) -> Vec<BoxXywh> {
    boxes.iter().map(|b| b.map(|v| v as f32)).collect()
}

/// Reads a box file with the crate's one box-file reader
/// ([`crate::data::boxfile::read_boxes`]: exactly `x, y, w, h` per line,
/// `NaN` allowed, errors naming `file:line`) as `f32` boxes.
pub(crate) fn read_boxes_f32(path: &Path) -> Result<Vec<BoxXywh>, DataError> {
    Ok(boxes_f32(&crate::data::boxfile::read_boxes(path)?))
}

/// Checks that a flag file has one value per frame.
pub(crate) fn check_len(path: &Path, got: usize, frames: usize) -> Result<(), DataError> {
    if got != frames {
        return Err(DataError::Layout {
            path: path.to_path_buf(),
            message: format!("{got} values for {frames} annotated frames"),
        });
    }
    Ok(())
}

/// Lists the entries of a directory, sorted by name.
pub(crate) fn sorted_entries(dir: &Path) -> Result<Vec<PathBuf>, DataError> {
    let rd = std::fs::read_dir(dir).map_err(|source| DataError::Io {
        path: dir.to_path_buf(),
        source,
    })?;
    let mut v = Vec::new();
    for e in rd {
        let e = e.map_err(|source| DataError::Io {
            path: dir.to_path_buf(),
            source,
        })?;
        v.push(e.path());
    }
    v.sort();
    Ok(v)
}

/// Opens one named training set at `root`: `got10k` (all of `train/`),
/// `got10k_vottrain`, `got10k_votval`, `got10k_train`, `got10k_val`, `lasot`, `coco`
/// (`coco17`), `trackingnet`, or `folder` (the generic layout of [`folder`]).
pub fn open_dataset(name: &str, root: &Path) -> Result<Box<dyn TrackingDataset>, DataError> {
    use got10k::{Got10k, Got10kSplit};
    let n = name.to_ascii_lowercase();
    Ok(match n.as_str() {
        "got10k" | "got10k_all" => Box::new(Got10k::open(root, Got10kSplit::All)?),
        "got10k_vottrain" => Box::new(Got10k::open(root, Got10kSplit::VotTrain)?),
        "got10k_votval" => Box::new(Got10k::open(root, Got10kSplit::VotVal)?),
        "got10k_train" => Box::new(Got10k::open(root, Got10kSplit::Train)?),
        "got10k_val" => Box::new(Got10k::open(root, Got10kSplit::Val)?),
        "got10k_train_full" => Box::new(Got10k::open(root, Got10kSplit::TrainFull)?),
        "lasot" => Box::new(lasot::Lasot::open(root)?),
        "coco" | "coco17" | "coco2017" => Box::new(coco::Coco::open(root)?),
        "trackingnet" => Box::new(trackingnet::TrackingNet::open(root, None)?),
        "folder" | "generic" => Box::new(folder::FolderDataset::open(root)?),
        _ => {
            return Err(DataError::Config(format!(
                "unknown dataset {name:?}: expected got10k, got10k_vottrain, got10k_votval, \
                 got10k_train, got10k_val, got10k_train_full, lasot, coco, trackingnet or folder"
            )))
        }
    })
}

#[cfg(test)]
pub(crate) mod testutil {
    //! Miniature dataset layouts written by tests.
    use std::path::Path;

    /// Writes a small RGB JPEG (or PNG if the name ends in .png) with a bright square.
    pub fn write_frame(path: &Path, w: u32, h: u32, square: [u32; 4]) {
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        let img = image::RgbImage::from_fn(w, h, |x, y| {
            let inside = x >= square[0]
                && x < square[0] + square[2]
                && y >= square[1]
                && y < square[1] + square[3];
            if inside {
                image::Rgb([230, 40, 40])
            } else {
                image::Rgb([(x * 7 % 200) as u8, (y * 5 % 200) as u8, 90])
            }
        });
        img.save(path).unwrap();
    }

    pub fn write(path: &Path, text: &str) {
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        std::fs::write(path, text).unwrap();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn box_and_flag_files() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("gt.txt");
        testutil::write(&p, "1,2,3,4\n5\t6\t7\t8\nNaN,NaN,NaN,NaN\n\n");
        let b = read_boxes_f32(&p).unwrap();
        assert_eq!(b.len(), 3);
        assert_eq!(b[1], [5.0, 6.0, 7.0, 8.0]);
        assert!(!box_valid(&b[2]));
        testutil::write(&p, "1,2,3\n");
        let e = read_boxes_f32(&p).unwrap_err().to_string();
        assert!(e.contains("gt.txt:1"), "{e}");
        let flags = crate::data::boxfile::read_flags;
        testutil::write(&p, "0,1,0,1\n");
        assert_eq!(flags(&p).unwrap(), vec![false, true, false, true]);
        testutil::write(&p, "0\n1\nx\n");
        assert!(flags(&p).unwrap_err().to_string().contains(":3"));
        assert!(open_dataset("imagenet", dir.path()).is_err());
    }
}
