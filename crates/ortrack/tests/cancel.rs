//! Cancellation by signal, in a process of its own (the flag is process-wide):
//! an evaluation interrupted mid-sequence keeps the finished sequences'
//! results, discards the one in progress and leaves no temporary behind.

use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};

use ortrack::data::Frame;
use ortrack::eval::datasets::Sequence;
use ortrack::eval::metrics::BBox;
use ortrack::eval::results::read_boxes;
use ortrack::eval::runner::{run_benchmark, RunError, SequenceTracker, TrackError};
use ortrack::tracker::Prediction;

static CALLS: AtomicUsize = AtomicUsize::new(0);

/// Keeps the initial box; "receives" SIGTERM on its fifth `track` call.
struct Still([f64; 4]);

impl SequenceTracker for Still {
    fn initialize(&mut self, _: &Frame<'_>, bbox: BBox) -> Result<(), TrackError> {
        self.0 = bbox;
        Ok(())
    }
    fn track(&mut self, _: &Frame<'_>) -> Result<Prediction, TrackError> {
        if CALLS.fetch_add(1, Ordering::SeqCst) + 1 == 5 {
            ortrack::cancel::request(15);
        }
        Ok(Prediction {
            bbox: self.0,
            score: 1.0,
        })
    }
}

fn sequence(dir: &Path, name: &str, n: usize) -> Sequence {
    let frames: Vec<_> = (1..=n)
        .map(|i| {
            let p = dir.join(format!("{name}_{i}.png"));
            image::RgbImage::new(32, 24).save(&p).unwrap();
            p
        })
        .collect();
    Sequence {
        name: name.into(),
        frames,
        ground_truth: vec![[2.0, 3.0, 5.0, 4.0]; n],
        attributes: Vec::new(),
        target_visible: None,
        annotation: None,
    }
}

#[test]
fn an_interrupted_eval_keeps_finished_sequences_only() {
    let d = tempfile::tempdir().unwrap();
    let seqs = vec![sequence(d.path(), "a", 4), sequence(d.path(), "b", 4)];
    let out = d.path().join("results");
    let e = run_benchmark(&seqs, &out, 1, || Ok(Still([0.0; 4])), None).unwrap_err();
    match e {
        RunError::Interrupted(i) => assert_eq!(i.exit_code(), 143),
        other => panic!("expected an interruption, got {other}"),
    }
    assert_eq!(read_boxes(&out.join("a.txt")).unwrap().len(), 4);
    let mut names: Vec<String> = std::fs::read_dir(&out)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert_eq!(
        names,
        ["a.txt", "a_time.txt"],
        "b discarded, no temporaries"
    );
}
