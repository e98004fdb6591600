//! The on-disk layouts, one reader per benchmark.

use std::path::{Path, PathBuf};

use serde::Deserialize;

use super::{
    io_err, list_dir, same_sequence, Benchmark, BenchmarkKind, DatasetError, LoadOptions, Sequence,
};
use crate::data::datasets::{got10k, lasot, read_list};
use crate::eval::metrics::BBox;
use crate::eval::results::read_ground_truth;

/// UAV123's 12 attribute flags, in the order of `anno/UAV123/att/<seq>.txt`.
pub const UAV123_ATTRIBUTES: [&str; 12] = [
    "SV", "ARC", "LR", "FM", "FOC", "POC", "OV", "BC", "IV", "VC", "CM", "SOB",
];

/// VisDrone2018-SOT's 12 attribute flags, in the order of
/// `attributes/<seq>_attr.txt` (the VisDrone toolkit's alphabetical order).
pub const VISDRONE_ATTRIBUTES: [&str; 12] = [
    "ARC", "BC", "CM", "FM", "FOC", "IV", "LR", "OV", "POC", "SOB", "SV", "VC",
];

/// DTB70's 11 attribute flags, in the order read from `<seq>/attributes.txt`
/// (the order of the DTB70 paper's attribute table).
pub const DTB70_ATTRIBUTES: [&str; 11] = [
    "SV", "ARV", "OCC", "DEF", "FCM", "IPR", "OPR", "OV", "BC", "SOA", "MB",
];

const IMAGE_EXTS: [&str; 4] = ["jpg", "jpeg", "png", "bmp"];

#[derive(Deserialize)]
#[serde(rename_all = "camelCase")]
struct TableEntry {
    name: String,
    path: String,
    start_frame: usize,
    end_frame: usize,
    nz: Option<usize>,
    ext: Option<String>,
    #[serde(rename = "anno_path")]
    anno_path: Option<String>,
}

static UAV123_TABLE: &str = include_str!("../../../assets/benchmarks/uav123.json");
static UAV123_10FPS_TABLE: &str = include_str!("../../../assets/benchmarks/uav123_10fps.json");

fn table(kind: BenchmarkKind) -> Vec<TableEntry> {
    let text = match kind {
        BenchmarkKind::Uav123 => UAV123_TABLE,
        _ => UAV123_10FPS_TABLE,
    };
    // The tables are compiled in and covered by a test.
    serde_json::from_str(text).expect("embedded UAV123 sequence table is valid JSON")
}

/// Reads benchmark `kind` at `root`.
pub fn load(
    kind: BenchmarkKind,
    root: &Path,
    opts: &LoadOptions,
) -> Result<Benchmark, DatasetError> {
    if !root.is_dir() {
        return Err(DatasetError::Missing {
            what: "benchmark root",
            path: root.to_path_buf(),
        });
    }
    let mut sequences = match kind {
        BenchmarkKind::Uav123 | BenchmarkKind::Uav123_10fps => uav123(kind, root, opts)?,
        BenchmarkKind::Uav123Layout => uav123_layout(root, opts)?,
        BenchmarkKind::Dtb70 => otb_like(kind, root, opts)?,
        BenchmarkKind::Otb => otb_like(kind, root, opts)?,
        BenchmarkKind::Uavdt => uavdt(root, opts)?,
        BenchmarkKind::VisDrone2018 => visdrone(root, opts)?,
        BenchmarkKind::Lasot => lasot(root, opts)?,
        BenchmarkKind::Got10kVal => got10k_val(root, opts)?,
    };
    if sequences.is_empty() && opts.sequences.is_empty() {
        return Err(DatasetError::NoSequences(root.to_path_buf()));
    }
    super::check_unique_names(&sequences)?;
    if opts.check_frames {
        // Layouts whose frame list is numbered from the ground truth's rows (as the
        // reference toolkits build it): frames past the last row are not tracked,
        // which is worth a word (a cut annotation file). UAV123's sequences are
        // frame ranges of shared folders by design.
        let numbered_from_gt = !matches!(
            kind,
            BenchmarkKind::Uav123
                | BenchmarkKind::Uav123_10fps
                | BenchmarkKind::Uav123Layout
                | BenchmarkKind::Otb
        );
        for s in &sequences {
            check_frames(s)?;
            if numbered_from_gt {
                warn_on_untracked_frames(s);
            }
        }
    }
    if !opts.sequences.is_empty() {
        let mut picked = Vec::new();
        for want in &opts.sequences {
            match sequences.iter().position(|s| same_sequence(&s.name, want)) {
                Some(i) => picked.push(sequences.swap_remove(i)),
                None => {
                    if !picked
                        .iter()
                        .any(|s: &Sequence| same_sequence(&s.name, want))
                    {
                        return Err(DatasetError::UnknownSequence {
                            benchmark: kind.display_name().into(),
                            name: want.clone(),
                        });
                    }
                }
            }
        }
        sequences = picked;
    }
    Ok(Benchmark {
        kind,
        root: root.to_path_buf(),
        sequences,
    })
}

/// Whether a sequence is wanted, so unwanted ones are not read at all.
fn wanted(opts: &LoadOptions, name: &str) -> bool {
    opts.sequences.is_empty() || opts.sequences.iter().any(|w| same_sequence(w, name))
}

/// Warns when the folder of `s`'s frames holds more images than it has
/// ground-truth rows: the frames after the last row are not tracked nor scored.
fn warn_on_untracked_frames(s: &Sequence) {
    let Some(dir) = s.frames.first().and_then(|f| f.parent()) else {
        return;
    };
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    let images = entries
        .flatten()
        .filter(|e| {
            let name = e.file_name().to_string_lossy().to_ascii_lowercase();
            [".jpg", ".jpeg", ".png"].iter().any(|x| name.ends_with(x))
        })
        .count();
    if images > s.frames.len() {
        tracing::warn!(
            sequence = %s.name,
            annotation = %s.annotation.as_ref().map_or_else(String::new, |p| p.display().to_string()),
            "{} holds {images} frames but the ground truth {} rows: the last {} frames are not tracked",
            dir.display(),
            s.frames.len(),
            images - s.frames.len()
        );
    }
}

fn check_frames(s: &Sequence) -> Result<(), DatasetError> {
    for f in &s.frames {
        if !f.is_file() {
            return Err(DatasetError::Missing {
                what: "frame",
                path: f.clone(),
            });
        }
    }
    if s.frames.len() != s.ground_truth.len() {
        return Err(DatasetError::Invalid {
            path: s
                .frames
                .first()
                .and_then(|f| f.parent())
                .unwrap_or(Path::new(""))
                .to_path_buf(),
            why: format!(
                "sequence {}: {} frames but {} ground-truth boxes{}",
                s.name,
                s.frames.len(),
                s.ground_truth.len(),
                s.annotation
                    .as_ref()
                    .map_or_else(String::new, |a| format!(" in {}", a.display()))
            ),
        });
    }
    Ok(())
}

fn numbered(
    dir: &Path,
    prefix: &str,
    digits: usize,
    ext: &str,
    range: std::ops::RangeInclusive<usize>,
) -> Vec<PathBuf> {
    range
        .map(|i| dir.join(format!("{prefix}{i:0digits$}.{ext}")))
        .collect()
}

/// The image files of a folder in frame order: by the number in their names,
/// as a frames folder is read ([`crate::data::frame_dir::order_by_number`]).
fn images_in(dir: &Path) -> Result<Vec<PathBuf>, DatasetError> {
    let images = list_dir(dir)?
        .into_iter()
        .filter(|(n, p)| {
            p.is_file()
                && Path::new(n)
                    .extension()
                    .is_some_and(|e| IMAGE_EXTS.iter().any(|x| e.eq_ignore_ascii_case(x)))
        })
        .map(|(_, p)| p)
        .collect();
    Ok(crate::data::frame_dir::order_by_number(images)?)
}

/// A list of sequence names (LaSOT `testing_set.txt`, GOT-10k `list.txt`);
/// a name listed twice is an error naming both lines.
fn read_sequence_list(path: &Path) -> Result<Vec<String>, DatasetError> {
    let names = read_list(path)?;
    if let Some(bad) = names.iter().find(|n| !super::is_plain_name(n)) {
        // Before any folder is looked up: `../x` or `/abs` would be read from,
        // and written to (`<output>/<name>.txt`), outside the benchmark.
        return Err(DatasetError::BadSequenceName {
            origin: listed_at(path, bad),
            name: bad.clone(),
        });
    }
    if names.is_empty() {
        return Err(DatasetError::NoSequences(path.to_path_buf()));
    }
    let mut seen = std::collections::HashSet::new();
    if names.iter().all(|n| seen.insert(n.as_str())) {
        return Ok(names);
    }
    // Rare: find the lines for the message.
    let text = std::fs::read_to_string(path).map_err(io_err(path))?;
    let mut first_line = std::collections::HashMap::new();
    for (i, line) in text.lines().enumerate() {
        let name = line.trim();
        if name.is_empty() {
            continue;
        }
        if let Some(first) = first_line.insert(name, i + 1) {
            return Err(DatasetError::DuplicateSequence {
                name: name.to_string(),
                first: format!("{}:{first}", path.display()),
                second: format!("{}:{}", path.display(), i + 1),
            });
        }
    }
    Ok(names)
}

/// `list:N`, the list file and the line that names `name` (the list alone if
/// no line does), for an error about that entry: read again only then.
fn listed_at(list: &Path, name: &str) -> String {
    let line = std::fs::read_to_string(list)
        .ok()
        .and_then(|t| t.lines().position(|l| l.trim() == name))
        .map_or_else(String::new, |i| format!(":{}", i + 1));
    format!("{}{line}", list.display())
}

/// Error unless the folder `dir` of sequence `name`, listed in `list`, exists.
fn require_listed(list: &Path, name: &str, dir: &Path) -> Result<(), DatasetError> {
    if dir.is_dir() {
        return Ok(());
    }
    if dir.exists() {
        return Err(DatasetError::NotAFolder(dir.to_path_buf()));
    }
    Err(DatasetError::ListedMissing {
        list: listed_at(list, name),
        name: name.to_string(),
        path: dir.to_path_buf(),
    })
}

fn require_file(path: PathBuf, what: &'static str) -> Result<PathBuf, DatasetError> {
    if path.is_file() {
        Ok(path)
    } else {
        Err(DatasetError::Missing { what, path })
    }
}

/// Reads an attribute file (0/1 flags, one per attribute of `names`, on one
/// line, comma or space separated) and names the set flags. A value other
/// than 0 or 1 is an error naming `file:line`.
fn read_attributes(path: &Path, names: &[&str]) -> Result<Vec<String>, DatasetError> {
    let v = crate::data::boxfile::read_flags(path)?;
    if v.len() != names.len() {
        return Err(DatasetError::Invalid {
            path: path.to_path_buf(),
            why: format!(
                "expected {} attribute flags ({}), found {}",
                names.len(),
                names.join(", "),
                v.len()
            ),
        });
    }
    Ok(v.iter()
        .zip(names)
        .filter(|(&f, _)| f)
        .map(|(_, n)| n.to_string())
        .collect())
}

fn sequence(
    name: String,
    frames: Vec<PathBuf>,
    (ground_truth, annotation): (Vec<BBox>, PathBuf),
    attributes: Vec<String>,
) -> Sequence {
    Sequence {
        name,
        frames,
        ground_truth,
        attributes,
        target_visible: None,
        annotation: Some(annotation),
    }
}

fn uav123(
    kind: BenchmarkKind,
    root: &Path,
    opts: &LoadOptions,
) -> Result<Vec<Sequence>, DatasetError> {
    let anno_folder = if kind == BenchmarkKind::Uav123 {
        "anno/UAV123"
    } else {
        "anno/UAV123_10fps"
    };
    let anno_dir = root.join(anno_folder);
    if !anno_dir.is_dir() {
        return Err(DatasetError::Missing {
            what: "annotation folder",
            path: anno_dir,
        });
    }
    let entries = table(kind);
    // Annotation files the table does not know are reported, not silently read.
    for (n, p) in list_dir(&anno_dir)? {
        if let Some(stem) = n.strip_suffix(".txt") {
            if !entries.iter().any(|e| same_sequence(&e.name, stem)) {
                tracing::warn!(file = %p.display(), "annotation not among the 123 {} sequences (use --benchmark uav123-layout to read any sequence)", kind.display_name());
            }
        }
    }
    let mut out = Vec::new();
    for e in entries {
        if !wanted(opts, &e.name) {
            continue;
        }
        let bare = e.name.strip_prefix("uav_").unwrap_or(&e.name).to_string();
        let anno = match &e.anno_path {
            Some(a) => root.join(a),
            None => anno_dir.join(format!("{bare}.txt")),
        };
        let anno = require_file(anno, "annotation")?;
        let gt = (read_ground_truth(&anno)?, anno);
        let frames = numbered(
            &root.join(&e.path),
            "",
            e.nz.unwrap_or(6),
            e.ext.as_deref().unwrap_or("jpg"),
            e.start_frame..=e.end_frame,
        );
        let att = anno_dir.join("att").join(format!("{bare}.txt"));
        let attributes = if att.is_file() {
            read_attributes(&att, &UAV123_ATTRIBUTES)?
        } else {
            Vec::new()
        };
        out.push(sequence(e.name, frames, gt, attributes));
    }
    Ok(out)
}

fn uav123_layout(root: &Path, opts: &LoadOptions) -> Result<Vec<Sequence>, DatasetError> {
    let anno_dir = root.join("anno/UAV123");
    let mut out = Vec::new();
    for (n, p) in list_dir(&anno_dir)? {
        if p.is_dir() {
            // `att/` (attribute flags) and `occ/` (ortrack synth's per-frame
            // occlusion fractions) sit beside the annotations.
            if n == "att" || n == "occ" {
                continue;
            }
            return Err(DatasetError::Stray {
                benchmark: "UAV123-layout".into(),
                path: p,
                why: "a folder among annotation files".into(),
            });
        }
        let Some(stem) = n.strip_suffix(".txt") else {
            continue;
        };
        let name = if stem.starts_with("uav_") {
            stem.to_string()
        } else {
            format!("uav_{stem}")
        };
        if !wanted(opts, &name) {
            continue;
        }
        let gt = (read_ground_truth(&p)?, p);
        let frames = if opts.check_frames {
            let dir = root.join("data_seq/UAV123").join(stem);
            if !dir.is_dir() {
                return Err(DatasetError::Missing {
                    what: "frame folder",
                    path: dir,
                });
            }
            images_in(&dir)?
        } else {
            Vec::new()
        };
        let att = anno_dir.join("att").join(&n);
        let attributes = if att.is_file() {
            read_attributes(&att, &UAV123_ATTRIBUTES)?
        } else {
            Vec::new()
        };
        out.push(sequence(name, frames, gt, attributes));
    }
    if out.is_empty() && opts.sequences.is_empty() {
        return Err(DatasetError::Missing {
            what: "annotation files (*.txt)",
            path: anno_dir,
        });
    }
    // Stray frame folders (no annotation) are named.
    if opts.check_frames && opts.sequences.is_empty() {
        for (n, p) in list_dir(&root.join("data_seq/UAV123"))? {
            if p.is_dir() && !out.iter().any(|s| same_sequence(&s.name, &n)) {
                return Err(DatasetError::Stray {
                    benchmark: "UAV123-layout".into(),
                    path: p,
                    why: format!("no annotation anno/UAV123/{n}.txt"),
                });
            }
        }
    }
    Ok(out)
}

/// DTB70 and OTB: one folder per sequence with `img/` and `groundtruth_rect.txt`.
fn otb_like(
    kind: BenchmarkKind,
    root: &Path,
    opts: &LoadOptions,
) -> Result<Vec<Sequence>, DatasetError> {
    let mut out = Vec::new();
    for (name, dir) in list_dir(root)? {
        if !dir.is_dir() {
            continue;
        }
        let gt_path = dir.join("groundtruth_rect.txt");
        if !gt_path.is_file() {
            return Err(DatasetError::Stray {
                benchmark: kind.display_name().into(),
                path: dir,
                why: "no groundtruth_rect.txt".into(),
            });
        }
        if !wanted(opts, &name) {
            continue;
        }
        let gt = (read_ground_truth(&gt_path)?, gt_path);
        let img = dir.join("img");
        let frames = match kind {
            BenchmarkKind::Dtb70 => numbered(&img, "", 5, "jpg", 1..=gt.0.len()),
            _ if opts.check_frames => images_in(&img)?,
            _ => Vec::new(),
        };
        let attributes = if kind == BenchmarkKind::Dtb70 && dir.join("attributes.txt").is_file() {
            read_attributes(&dir.join("attributes.txt"), &DTB70_ATTRIBUTES)?
        } else {
            Vec::new()
        };
        out.push(sequence(name, frames, gt, attributes));
    }
    if out.is_empty() && opts.sequences.is_empty() {
        return Err(DatasetError::Missing {
            what: "sequence folders",
            path: root.to_path_buf(),
        });
    }
    Ok(out)
}

/// Sequences of a `sequences/<seq>/` + annotation-file layout.
fn folder_sequences(
    kind: BenchmarkKind,
    root: &Path,
    anno_of: impl Fn(&str) -> PathBuf,
) -> Result<Vec<(String, PathBuf, PathBuf)>, DatasetError> {
    let seq_dir = root.join("sequences");
    let mut v = Vec::new();
    for (name, dir) in list_dir(&seq_dir)? {
        if !dir.is_dir() {
            continue;
        }
        let anno = anno_of(&name);
        if !anno.is_file() {
            return Err(DatasetError::Stray {
                benchmark: kind.display_name().into(),
                path: dir,
                why: format!("no annotation {}", anno.display()),
            });
        }
        v.push((name, dir, anno));
    }
    if v.is_empty() {
        return Err(DatasetError::Missing {
            what: "sequence folders",
            path: seq_dir,
        });
    }
    Ok(v)
}

fn uavdt(root: &Path, opts: &LoadOptions) -> Result<Vec<Sequence>, DatasetError> {
    let mut out = Vec::new();
    for (name, dir, anno) in folder_sequences(BenchmarkKind::Uavdt, root, |n| {
        root.join("anno").join(format!("{n}_gt.txt"))
    })? {
        if !wanted(opts, &name) {
            continue;
        }
        let gt = (read_ground_truth(&anno)?, anno);
        let frames = numbered(&dir, "img", 6, "jpg", 1..=gt.0.len());
        out.push(sequence(name, frames, gt, Vec::new()));
    }
    Ok(out)
}

fn visdrone(root: &Path, opts: &LoadOptions) -> Result<Vec<Sequence>, DatasetError> {
    let mut out = Vec::new();
    for (name, dir, anno) in folder_sequences(BenchmarkKind::VisDrone2018, root, |n| {
        root.join("annotations").join(format!("{n}.txt"))
    })? {
        if !wanted(opts, &name) {
            continue;
        }
        let gt = (read_ground_truth(&anno)?, anno);
        let frames = numbered(&dir, "img", 7, "jpg", 1..=gt.0.len());
        let att = root.join("attributes").join(format!("{name}_attr.txt"));
        let attributes = if att.is_file() {
            read_attributes(&att, &VISDRONE_ATTRIBUTES)?
        } else {
            Vec::new()
        };
        out.push(sequence(name, frames, gt, attributes));
    }
    Ok(out)
}

fn lasot(root: &Path, opts: &LoadOptions) -> Result<Vec<Sequence>, DatasetError> {
    let list = root.join("testing_set.txt");
    let names: Vec<String> = if list.is_file() {
        read_sequence_list(&list)?
    } else {
        let mut v = Vec::new();
        for (class, cdir) in list_dir(root)? {
            if !cdir.is_dir() {
                continue;
            }
            for (seq, sdir) in list_dir(&cdir)? {
                if !sdir.is_dir() {
                    continue;
                }
                if !seq.starts_with(&format!("{class}-")) {
                    return Err(DatasetError::Stray {
                        benchmark: "LaSOT".into(),
                        path: sdir,
                        why: format!("sequence folders of class {class} are named {class}-<n>"),
                    });
                }
                v.push(seq);
            }
        }
        v
    };
    let mut out = Vec::new();
    for name in names {
        if !wanted(opts, &name) {
            continue;
        }
        let dir = lasot::sequence_dir(root, &name);
        if list.is_file() {
            require_listed(&list, &name, &dir)?;
        }
        let anno = lasot::read(&dir)?;
        // The toolkit's visibility: neither fully occluded nor out of view.
        let visible = anno.seen();
        let frames = (0..anno.boxes.len())
            .map(|i| lasot::frame_path(&dir, i))
            .collect();
        let gt = (anno.boxes, dir.join("groundtruth.txt"));
        let mut s = sequence(name, frames, gt, Vec::new());
        s.target_visible = Some(visible);
        out.push(s);
    }
    Ok(out)
}

fn got10k_val(root: &Path, opts: &LoadOptions) -> Result<Vec<Sequence>, DatasetError> {
    let base = if root.join("val").is_dir() {
        root.join("val")
    } else {
        root.to_path_buf()
    };
    let list = base.join("list.txt");
    let names: Vec<String> = if list.is_file() {
        read_sequence_list(&list)?
    } else {
        list_dir(&base)?
            .into_iter()
            .filter(|(_, p)| p.is_dir())
            .map(|(n, _)| n)
            .collect()
    };
    let mut out = Vec::new();
    for name in names {
        let dir = base.join(&name);
        if list.is_file() {
            require_listed(&list, &name, &dir)?;
        }
        let gt_path = dir.join("groundtruth.txt");
        if !gt_path.is_file() {
            return Err(DatasetError::Stray {
                benchmark: "GOT-10k val".into(),
                path: dir,
                why: "no groundtruth.txt".into(),
            });
        }
        if !wanted(opts, &name) {
            continue;
        }
        let anno = got10k::read(&dir)?;
        // The toolkit's visibility: the target is not absent.
        let visible = anno.absent.map(|a| a.iter().map(|&x| !x).collect());
        let frames = (0..anno.boxes.len())
            .map(|i| got10k::frame_path(&dir, i))
            .collect();
        let mut s = sequence(name, frames, (anno.boxes, gt_path), Vec::new());
        s.target_visible = visible;
        out.push(s);
    }
    Ok(out)
}
