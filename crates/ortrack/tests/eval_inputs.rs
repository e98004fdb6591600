//! Benchmark inputs that used to be read wrongly without a word: frames in
//! name order instead of number order, two sequences with one name, a
//! results folder over the ground truth, a selection that still read every
//! sequence, ground truth with no valid box.

use std::fs;
use std::path::{Path, PathBuf};

use ortrack::eval::analysis::{analyze, AnalysisError, TrackerResults};
use ortrack::eval::datasets::{load, read_anno_dir, BenchmarkKind, DatasetError, LoadOptions};
use ortrack::eval::metrics::Protocol;
use ortrack::eval::runner::{run_benchmark, RunError, SequenceTracker, TrackError};

fn write(p: &Path, s: &str) {
    fs::create_dir_all(p.parent().unwrap()).unwrap();
    fs::write(p, s).unwrap();
}

fn gt_lines(n: usize) -> String {
    (0..n).map(|i| format!("{},7,10,20\n", 5 + i)).collect()
}

fn names(files: &[PathBuf]) -> Vec<String> {
    files
        .iter()
        .map(|f| f.file_name().unwrap().to_string_lossy().into_owned())
        .collect()
}

/// The error of loading a GOT-10k val benchmark whose `val/list.txt` is
/// `list` and which holds one sequence, `GOT-10k_Val_000001`, of 2 frames.
fn got10k_val_error(list: &str) -> DatasetError {
    let g = tempfile::tempdir().unwrap();
    let val = g.path().join("val");
    write(&val.join("list.txt"), list);
    write(
        &val.join("GOT-10k_Val_000001/groundtruth.txt"),
        &gt_lines(2),
    );
    load(
        BenchmarkKind::Got10kVal,
        g.path(),
        &LoadOptions::annotations_only(),
    )
    .unwrap_err()
}

#[test]
fn unpadded_frame_names_are_read_in_number_order() {
    let d = tempfile::tempdir().unwrap();
    let r = d.path();
    write(&r.join("anno/UAV123/s.txt"), &gt_lines(12));
    for i in 1..=12 {
        write(&r.join(format!("data_seq/UAV123/s/{i}.jpg")), "x");
    }
    let b = load(BenchmarkKind::Uav123Layout, r, &LoadOptions::with_frames()).unwrap();
    let want: Vec<String> = (1..=12).map(|i| format!("{i}.jpg")).collect();
    assert_eq!(names(&b.sequences[0].frames), want);

    // OTB's img/ folder likewise.
    let o = tempfile::tempdir().unwrap();
    write(&o.path().join("Car/groundtruth_rect.txt"), &gt_lines(10));
    for i in 1..=10 {
        write(&o.path().join(format!("Car/img/{i}.jpg")), "x");
    }
    let b = load(BenchmarkKind::Otb, o.path(), &LoadOptions::with_frames()).unwrap();
    let want: Vec<String> = (1..=10).map(|i| format!("{i}.jpg")).collect();
    assert_eq!(names(&b.sequences[0].frames), want);

    // Two files with one number: the order would be a guess.
    write(&o.path().join("Car/img/010.jpg"), "x");
    let e = load(BenchmarkKind::Otb, o.path(), &LoadOptions::with_frames()).unwrap_err();
    assert!(e.to_string().contains("carry the same number"), "{e}");
}

#[test]
fn two_sequences_with_one_name_are_refused_naming_both() {
    let d = tempfile::tempdir().unwrap();
    let r = d.path();
    write(&r.join("anno/UAV123/a.txt"), &gt_lines(3));
    write(&r.join("anno/UAV123/uav_a.txt"), &gt_lines(3));
    let e = load(
        BenchmarkKind::Uav123Layout,
        r,
        &LoadOptions::annotations_only(),
    )
    .unwrap_err();
    assert!(matches!(e, DatasetError::DuplicateSequence { .. }), "{e}");
    let msg = e.to_string();
    assert!(
        msg.contains("two sequences are named 'uav_a'")
            && msg.contains("anno/UAV123/a.txt")
            && msg.contains("anno/UAV123/uav_a.txt"),
        "{msg}"
    );
    // A folder of annotation files (analyze --anno) likewise.
    let e = read_anno_dir(&r.join("anno/UAV123")).unwrap_err();
    assert!(matches!(e, DatasetError::DuplicateSequence { .. }), "{e}");

    // GOT-10k's list.txt naming a sequence twice: both lines named.
    let e = got10k_val_error("GOT-10k_Val_000001\nGOT-10k_Val_000001\n");
    let msg = e.to_string();
    assert!(
        msg.contains("list.txt:1 and ") && msg.contains("list.txt:2"),
        "{msg}"
    );
}

#[test]
fn a_selection_reads_only_the_selected_sequences() {
    let d = tempfile::tempdir().unwrap();
    let r = d.path();
    write(&r.join("anno/UAV123/good.txt"), &gt_lines(2));
    write(&r.join("data_seq/UAV123/good/000001.jpg"), "x");
    write(&r.join("data_seq/UAV123/good/000002.jpg"), "x");
    // A broken neighbour: a corrupt annotation and no frames.
    write(&r.join("anno/UAV123/broken.txt"), "1,2,x,4\n");
    let opts = LoadOptions {
        sequences: vec!["good".into()],
        ..LoadOptions::with_frames()
    };
    let b = load(BenchmarkKind::Uav123Layout, r, &opts).unwrap();
    assert_eq!(b.sequences.len(), 1);
    assert_eq!(b.sequences[0].name, "uav_good");
    assert!(load(BenchmarkKind::Uav123Layout, r, &LoadOptions::with_frames()).is_err());
}

/// A tracker that repeats the initial box.
struct Still([f64; 4]);

impl SequenceTracker for Still {
    fn initialize(&mut self, _: &ortrack::data::Frame<'_>, b: [f64; 4]) -> Result<(), TrackError> {
        self.0 = b;
        Ok(())
    }
    fn track(
        &mut self,
        _: &ortrack::data::Frame<'_>,
    ) -> Result<ortrack::tracker::Prediction, TrackError> {
        Ok(ortrack::tracker::Prediction {
            bbox: self.0,
            score: 1.0,
        })
    }
}

#[test]
fn results_are_never_written_over_the_benchmark() {
    let d = tempfile::tempdir().unwrap();
    let r = d.path();
    let gt = gt_lines(2);
    write(&r.join("anno/UAV123/a.txt"), &gt);
    for i in 1..=2 {
        let p = r.join(format!("data_seq/UAV123/a/{i:06}.png"));
        fs::create_dir_all(p.parent().unwrap()).unwrap();
        image::RgbImage::new(32, 24).save(&p).unwrap();
    }
    let b = load(BenchmarkKind::Uav123Layout, r, &LoadOptions::with_frames()).unwrap();
    let make = || Ok(Still([0.0; 4]));
    for out in [
        r.join("anno/UAV123"),
        r.join("anno"),
        r.to_path_buf(),
        r.join("data_seq/UAV123/a"),
    ] {
        let e = run_benchmark(&b.sequences, &out, 1, make, None).unwrap_err();
        assert!(matches!(e, RunError::OutputInBenchmark { .. }), "{e}");
        assert!(
            e.to_string().contains("give --output a folder of its own"),
            "{e}"
        );
    }
    assert_eq!(fs::read_to_string(r.join("anno/UAV123/a.txt")).unwrap(), gt);
    // A folder of its own, even inside the root, is fine.
    let s = run_benchmark(&b.sequences, &r.join("results"), 1, make, None).unwrap();
    assert_eq!(s.ran, ["uav_a"]);
}

#[test]
fn ground_truth_without_a_valid_box_is_refused_under_every_protocol() {
    let d = tempfile::tempdir().unwrap();
    let anno = d.path().join("anno");
    let res = d.path().join("res");
    write(&anno.join("s1.txt"), "NaN,NaN,NaN,NaN\nNaN,NaN,NaN,NaN\n");
    write(&res.join("s1.txt"), "1,2,3,4\n1,2,3,4\n");
    let seqs = read_anno_dir(&anno).unwrap();
    let t = [TrackerResults::parse(res.to_str().unwrap())];
    for p in Protocol::ALL {
        let e = analyze(&seqs, &t, p, false).unwrap_err();
        assert!(
            matches!(e, AnalysisError::NoValidGroundTruth { .. }),
            "{p}: {e}"
        );
        assert!(
            e.to_string()
                .contains("s1.txt: sequence 's1' has no valid ground-truth box"),
            "{p}: {e}"
        );
    }
}

#[test]
fn a_listed_name_that_leaves_the_benchmark_is_refused_naming_its_line() {
    // `../../evil/victim` in GOT-10k's list.txt read frames outside the root and
    // wrote `<output>/../../evil/victim.txt` over a file outside the results.
    for bad in ["../../evil/victim", "/tmp/victim", "a/b", ".."] {
        let e = got10k_val_error(&format!("GOT-10k_Val_000001\n{bad}\n"));
        assert!(
            matches!(e, DatasetError::BadSequenceName { .. }),
            "{bad}: {e}"
        );
        let msg = e.to_string();
        assert!(msg.contains("list.txt:2") && msg.contains(bad), "{msg}");
        // LaSOT's testing_set.txt likewise.
        let l = tempfile::tempdir().unwrap();
        write(&l.path().join("testing_set.txt"), &format!("{bad}\n"));
        let e = load(
            BenchmarkKind::Lasot,
            l.path(),
            &LoadOptions::annotations_only(),
        )
        .unwrap_err();
        assert!(e.to_string().contains("testing_set.txt:1"), "{bad}: {e}");
    }
}

#[test]
fn a_benchmark_without_sequences_is_an_error() {
    let empty = tempfile::tempdir().unwrap();
    for kind in [BenchmarkKind::Lasot, BenchmarkKind::Got10kVal] {
        let e = load(kind, empty.path(), &LoadOptions::annotations_only());
        assert!(e.is_err(), "{kind:?} of an empty root loaded");
    }
    let e = load(
        BenchmarkKind::Lasot,
        empty.path(),
        &LoadOptions::annotations_only(),
    )
    .unwrap_err();
    assert!(matches!(e, DatasetError::NoSequences(_)), "{e}");
    // An empty list file.
    let e = got10k_val_error("");
    assert!(
        matches!(e, DatasetError::NoSequences(ref p) if p.ends_with("list.txt")),
        "{e}"
    );
}
