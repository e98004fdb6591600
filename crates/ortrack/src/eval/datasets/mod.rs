//! Benchmark readers: the on-disk layouts of the UAV benchmarks (docs/spec.md,
//! section 6) and of the generic layouts (OTB, LaSOT, GOT-10k), read into
//! [`Sequence`]s of frame paths, ground-truth boxes and attribute flags. The
//! LaSOT and GOT-10k files are parsed by [`crate::data::datasets`], the
//! parsers training shares; boxes by [`crate::data::boxfile`].
//!
//! NaN rows and absent targets are normal data. A stray folder, a missing
//! annotation or a missing frame is an error that names it.

use std::path::{Path, PathBuf};

use super::metrics::BBox;
use super::results::{read_ground_truth, BoxFileError};
use crate::data::datasets::AnnotationError;

/// One sequence of a benchmark.
#[derive(Debug, Clone, PartialEq)]
pub struct Sequence {
    /// Sequence name as result files are named (`uav_bike1`, `Animal1`, ...).
    pub name: String,
    /// Frame image paths in order (empty when only annotations were read).
    pub frames: Vec<PathBuf>,
    /// Ground-truth box per frame (`NaN` rows where the target is absent).
    pub ground_truth: Vec<BBox>,
    /// Names of the attributes the sequence carries (e.g. `SV`, `FOC`).
    pub attributes: Vec<String>,
    /// Per-frame visibility where the benchmark ships it (LaSOT, GOT-10k):
    /// frames with `false` are invalid for scoring.
    pub target_visible: Option<Vec<bool>>,
    /// The ground-truth file the boxes were read from (`None` for a sequence
    /// built in memory): named in errors, and kept safe from outputs.
    pub annotation: Option<PathBuf>,
}

/// Failure to read a benchmark.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    /// A box or flag file is unreadable or malformed.
    #[error(transparent)]
    File(#[from] BoxFileError),
    /// A folder could not be listed.
    #[error("{path}: {source}")]
    Io {
        /// The folder.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// Something the layout requires is absent.
    #[error("{what} not found: {path}")]
    Missing {
        /// What was looked for ("frame", "annotation", "sequence folder", ...).
        what: &'static str,
        /// Where.
        path: PathBuf,
    },
    /// A file where the layout (or an option such as `--anno`) expects a folder.
    #[error("{0} is a file; expected a folder")]
    NotAFolder(PathBuf),
    /// A name in a sequence list (GOT-10k `list.txt`, LaSOT
    /// `testing_set.txt`) whose folder does not exist.
    #[error("{list}: sequence '{name}' is listed but its folder {path} does not exist")]
    ListedMissing {
        /// The list and line (`list.txt:3`).
        list: String,
        /// The name listed.
        name: String,
        /// The folder it stands for.
        path: PathBuf,
    },
    /// A folder in the benchmark does not belong to the layout.
    #[error("stray entry in {benchmark}: {path} ({why})")]
    Stray {
        /// The benchmark.
        benchmark: String,
        /// The entry.
        path: PathBuf,
        /// Why it does not fit.
        why: String,
    },
    /// A file's content contradicts the layout.
    #[error("{path}: {why}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        why: String,
    },
    /// Unknown benchmark name.
    #[error("unknown benchmark '{0}': expected one of uav123, uav123_10fps, uav123-layout (alias synth), dtb70, uavdt, visdrone2018, otb, lasot, got10k-val")]
    UnknownBenchmark(String),
    /// Two sequences have the same name (their results would share one file).
    #[error("two sequences are named '{name}': {first} and {second} (rename or remove one)")]
    DuplicateSequence {
        /// The name.
        name: String,
        /// Where the first comes from (file, or list file and line).
        first: String,
        /// Where the second comes from.
        second: String,
    },
    /// A sequence name that is not a plain folder name: its results file
    /// (`<output>/<name>.txt`) would be written outside the results folder.
    #[error(
        "{origin}: sequence name '{name}' is not a plain folder name (no '/', '\\', '..' or \
         absolute path): its results would be written outside the results folder"
    )]
    BadSequenceName {
        /// Where the name comes from (a list file and line, or a sequence).
        origin: String,
        /// The name.
        name: String,
    },
    /// The benchmark holds no sequence (an empty root or an empty list).
    #[error("no sequences found in {0}")]
    NoSequences(PathBuf),
    /// A frames folder cannot be ordered (names without numbers, two with one number).
    #[error(transparent)]
    Frames(#[from] crate::data::FrameDirError),
    /// A requested sequence is not in the benchmark.
    #[error("no sequence named '{name}' in {benchmark}")]
    UnknownSequence {
        /// The benchmark.
        benchmark: String,
        /// The requested name.
        name: String,
    },
}

impl From<AnnotationError> for DatasetError {
    fn from(e: AnnotationError) -> Self {
        match e {
            AnnotationError::File(e) => DatasetError::File(e),
            AnnotationError::Missing { what, path } => DatasetError::Missing { what, path },
            AnnotationError::Length { path, got, frames } => DatasetError::Invalid {
                path,
                why: format!("{got} values for {frames} annotated frames"),
            },
        }
    }
}

pub(crate) fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> DatasetError + '_ {
    move |source| DatasetError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Sorted names of the entries of a folder (files and folders).
pub(crate) fn list_dir(dir: &Path) -> Result<Vec<(String, PathBuf)>, DatasetError> {
    if dir.exists() && !dir.is_dir() {
        return Err(DatasetError::NotAFolder(dir.to_path_buf()));
    }
    if !dir.is_dir() {
        return Err(DatasetError::Missing {
            what: "folder",
            path: dir.to_path_buf(),
        });
    }
    let mut v = Vec::new();
    for e in std::fs::read_dir(dir).map_err(io_err(dir))? {
        let e = e.map_err(io_err(dir))?;
        let name = e.file_name().to_string_lossy().into_owned();
        if name.starts_with('.') {
            continue;
        }
        v.push((name, e.path()));
    }
    v.sort();
    Ok(v)
}

/// Reads a folder of annotation files, one `<seq>.txt` per sequence (the
/// layout of `anno/UAV123` and of the metrics fixture). Files ending in
/// `_time.txt` are ignored; any other entry is a stray entry.
pub fn read_anno_dir(dir: &Path) -> Result<Vec<Sequence>, DatasetError> {
    let mut out = Vec::new();
    for (name, path) in list_dir(dir)? {
        if path.is_dir() {
            // UAV123's `att/` folder (and ortrack synth's `occ/`) sit beside the annotations.
            if name == "att" || name == "occ" {
                continue;
            }
            return Err(DatasetError::Stray {
                benchmark: dir.display().to_string(),
                path,
                why: "a folder among annotation files".into(),
            });
        }
        let Some(seq) = name.strip_suffix(".txt") else {
            return Err(DatasetError::Stray {
                benchmark: dir.display().to_string(),
                path,
                why: "not a .txt annotation file".into(),
            });
        };
        out.push(Sequence {
            name: seq.to_string(),
            frames: Vec::new(),
            ground_truth: read_ground_truth(&path)?,
            attributes: Vec::new(),
            target_visible: None,
            annotation: Some(path),
        });
    }
    if out.is_empty() {
        return Err(DatasetError::Missing {
            what: "annotation files (*.txt)",
            path: dir.to_path_buf(),
        });
    }
    check_unique_names(&out)?;
    Ok(out)
}

/// Whether `name` can name a sequence: one plain path component (its results
/// go to `<output>/<name>.txt`, its frames are looked up under the root).
pub(crate) fn is_plain_name(name: &str) -> bool {
    !name.is_empty() && name != "." && name != ".." && !name.contains(['/', '\\', '\0'])
}

/// Error unless every sequence has a plain name ([`is_plain_name`]), and when
/// two sequences carry the same name, or names that denote the same sequence
/// (`uav_bike1` and `bike1`, see [`same_sequence`]): their result files would
/// be one file, and one set of results would be scored against both.
pub(crate) fn check_unique_names(sequences: &[Sequence]) -> Result<(), DatasetError> {
    // Where a sequence comes from, for the messages: its annotation file.
    let origin = |s: &Sequence| {
        s.annotation.as_ref().map_or_else(
            || format!("sequence {:?}", s.name),
            |p| p.display().to_string(),
        )
    };
    if let Some(s) = sequences.iter().find(|s| !is_plain_name(&s.name)) {
        return Err(DatasetError::BadSequenceName {
            origin: origin(s),
            name: s.name.clone(),
        });
    }
    let mut seen: std::collections::HashMap<String, &Sequence> = Default::default();
    for s in sequences {
        let bare = s.name.strip_prefix("uav_").unwrap_or(&s.name).to_string();
        if let Some(first) = seen.insert(bare, s) {
            return Err(DatasetError::DuplicateSequence {
                name: s.name.clone(),
                first: origin(first),
                second: origin(s),
            });
        }
    }
    Ok(())
}

mod layouts;
pub use layouts::{load, DTB70_ATTRIBUTES, UAV123_ATTRIBUTES, VISDRONE_ATTRIBUTES};

/// The benchmarks (and generic layouts) ortrack reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum BenchmarkKind {
    /// UAV123: 123 frame-range sequences of 91 videos (`data_seq/UAV123`, `anno/UAV123`).
    Uav123,
    /// UAV123@10fps: the same sequences subsampled (`data_seq/UAV123_10fps`, `anno/UAV123_10fps`).
    Uav123_10fps,
    /// The UAV123 layout with any sequences: the list is read from `anno/UAV123/*.txt`
    /// and each sequence's frames are all images of `data_seq/UAV123/<seq>/`
    /// (what `ortrack synth` writes).
    Uav123Layout,
    /// DTB70: `<seq>/img/%05d.jpg`, `<seq>/groundtruth_rect.txt`.
    Dtb70,
    /// UAVDT single-object: `sequences/<seq>/img%06d.jpg`, `anno/<seq>_gt.txt`.
    Uavdt,
    /// VisDrone2018-SOT: `sequences/<seq>/img%07d.jpg`, `annotations/<seq>.txt`.
    VisDrone2018,
    /// Generic OTB layout: `<seq>/img/*.jpg` (any image names, sorted), `<seq>/groundtruth_rect.txt`.
    Otb,
    /// LaSOT test: `<class>/<class>-<n>/img/%08d.jpg`, `groundtruth.txt`,
    /// `full_occlusion.txt`, `out_of_view.txt` (the 280 test sequences of
    /// `testing_set.txt` when present at the root, else every sequence found).
    Lasot,
    /// GOT-10k validation: `val/<seq>/%08d.jpg`, `groundtruth.txt`, `absence.label`.
    Got10kVal,
}

impl BenchmarkKind {
    /// Every kind, in the order `--benchmark` lists them.
    pub const ALL: [BenchmarkKind; 9] = [
        BenchmarkKind::Uav123,
        BenchmarkKind::Uav123_10fps,
        BenchmarkKind::Uav123Layout,
        BenchmarkKind::Dtb70,
        BenchmarkKind::Uavdt,
        BenchmarkKind::VisDrone2018,
        BenchmarkKind::Otb,
        BenchmarkKind::Lasot,
        BenchmarkKind::Got10kVal,
    ];

    /// The command-line name.
    pub fn name(self) -> &'static str {
        match self {
            BenchmarkKind::Uav123 => "uav123",
            BenchmarkKind::Uav123_10fps => "uav123_10fps",
            BenchmarkKind::Uav123Layout => "uav123-layout",
            BenchmarkKind::Dtb70 => "dtb70",
            BenchmarkKind::Uavdt => "uavdt",
            BenchmarkKind::VisDrone2018 => "visdrone2018",
            BenchmarkKind::Otb => "otb",
            BenchmarkKind::Lasot => "lasot",
            BenchmarkKind::Got10kVal => "got10k-val",
        }
    }

    /// The name papers use.
    pub fn display_name(self) -> &'static str {
        match self {
            BenchmarkKind::Uav123 => "UAV123",
            BenchmarkKind::Uav123_10fps => "UAV123@10fps",
            BenchmarkKind::Uav123Layout => "UAV123-layout",
            BenchmarkKind::Dtb70 => "DTB70",
            BenchmarkKind::Uavdt => "UAVDT",
            BenchmarkKind::VisDrone2018 => "VisDrone2018",
            BenchmarkKind::Otb => "OTB",
            BenchmarkKind::Lasot => "LaSOT",
            BenchmarkKind::Got10kVal => "GOT-10k val",
        }
    }
}

impl std::str::FromStr for BenchmarkKind {
    type Err = DatasetError;
    fn from_str(s: &str) -> Result<Self, DatasetError> {
        let norm = |x: &str| x.to_ascii_lowercase().replace(['-', '_', '@', ' '], "");
        let aliases = [
            ("synth", BenchmarkKind::Uav123Layout),
            ("uav123at10fps", BenchmarkKind::Uav123_10fps),
            ("visdrone", BenchmarkKind::VisDrone2018),
            ("got10k", BenchmarkKind::Got10kVal),
        ];
        BenchmarkKind::ALL
            .into_iter()
            .find(|k| norm(k.name()) == norm(s))
            .or_else(|| {
                aliases
                    .iter()
                    .find(|(a, _)| norm(a) == norm(s))
                    .map(|(_, k)| *k)
            })
            .ok_or_else(|| DatasetError::UnknownBenchmark(s.to_string()))
    }
}

/// What to read besides the annotations.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LoadOptions {
    /// Resolve the frame paths and check that every frame exists (needed to
    /// run a tracker; not to score results).
    pub check_frames: bool,
    /// Only these sequences (names with or without the `uav_` prefix); all if empty.
    pub sequences: Vec<String>,
}

impl LoadOptions {
    /// Annotations and attributes only (what `analyze` needs).
    pub fn annotations_only() -> Self {
        LoadOptions {
            check_frames: false,
            sequences: Vec::new(),
        }
    }

    /// Frames checked too (what `eval` needs).
    pub fn with_frames() -> Self {
        LoadOptions {
            check_frames: true,
            sequences: Vec::new(),
        }
    }
}

/// A benchmark read from disk.
#[derive(Debug, Clone, PartialEq)]
pub struct Benchmark {
    /// Which benchmark.
    pub kind: BenchmarkKind,
    /// Its root folder.
    pub root: PathBuf,
    /// The sequences, in the benchmark's order.
    pub sequences: Vec<Sequence>,
}

/// Whether two sequence names denote the same sequence (`uav_bike1` = `bike1`).
pub fn same_sequence(a: &str, b: &str) -> bool {
    let bare = |s: &str| s.strip_prefix("uav_").unwrap_or(s).to_string();
    a == b || bare(a) == bare(b)
}
