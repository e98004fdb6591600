//! Running a tracker over a benchmark (one-pass evaluation): every sequence,
//! in parallel across sequences, results in the pytracking layout
//! (`<seq>.txt` tab-separated boxes, `<seq>_time.txt` seconds per frame),
//! written atomically; sequences already complete are skipped, so an
//! interrupted run resumes where it stopped. Each sequence is tracked by the
//! library's one tracking loop, [`crate::tracker::run`].

use std::path::{Path, PathBuf};
use std::sync::Mutex;

use indicatif::ProgressBar;
use rayon::prelude::*;

use super::datasets::Sequence;
use super::metrics::BBox;
use super::results::{
    format_boxes, format_times, read_boxes, read_numbers, write_atomic, BoxFileError,
};
use crate::data::video::{DirSource, VideoError};
use crate::data::FrameDir;
use crate::tracker::run::{self as track_loop, RunOptions};
pub use crate::tracker::run::{SequenceTracker, TrackError};

/// Failure of an evaluation run.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// A result file could not be written (or an existing one read).
    #[error(transparent)]
    File(#[from] BoxFileError),
    /// A frame could not be loaded.
    #[error("sequence {sequence}: {source}")]
    Frame {
        /// The sequence.
        sequence: String,
        /// What went wrong.
        source: crate::data::FrameError,
    },
    /// The tracker failed.
    #[error("sequence {sequence}, frame {frame} (1-based): {source}")]
    Tracker {
        /// The sequence.
        sequence: String,
        /// 1-based frame number.
        frame: usize,
        /// The tracker's error.
        source: TrackError,
    },
    /// Frame 1's ground-truth box cannot start the tracker (no valid box, or
    /// one the tracker refuses, such as a box outside the frame).
    #[error("sequence {sequence}, frame 1: {annotation}: {why}")]
    InitBox {
        /// The sequence.
        sequence: String,
        /// Where the box comes from: the annotation file and line
        /// (`anno/UAV123/bike1.txt:1`), or "ground truth" when unknown.
        annotation: String,
        /// What is wrong with it.
        why: String,
    },
    /// The sequence cannot be tracked (no frames).
    #[error("sequence {sequence}: {why}")]
    Sequence {
        /// The sequence.
        sequence: String,
        /// Why.
        why: String,
    },
    /// The results folder holds (or is) benchmark files it would overwrite.
    #[error("the results folder {output} is or contains the benchmark's {what} {path}: results written there could overwrite it; give --output a folder of its own")]
    OutputInBenchmark {
        /// The results folder.
        output: PathBuf,
        /// "ground truth" or "frames".
        what: &'static str,
        /// The benchmark file or folder inside it.
        path: PathBuf,
    },
    /// A tracker could not be built.
    #[error("building a tracker: {0}")]
    Build(TrackError),
    /// The worker pool could not be started.
    #[error("thread pool: {0}")]
    Pool(String),
    /// A signal stopped the run; finished sequences are written, the one in
    /// progress is discarded (and rerun by the next run).
    #[error(transparent)]
    Interrupted(#[from] crate::cancel::Interrupted),
}

/// What a run did.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RunSummary {
    /// Sequences tracked in this run.
    pub ran: Vec<String>,
    /// Sequences skipped because their results were already complete.
    pub skipped: Vec<String>,
    /// Frames tracked in this run.
    pub frames: usize,
    /// Sum of per-frame tracker times in this run, in seconds.
    pub tracker_seconds: f64,
}

impl RunSummary {
    /// Frames per second of the tracker itself (frames / tracker time).
    pub fn fps(&self) -> Option<f64> {
        (self.tracker_seconds > 0.0).then(|| self.frames as f64 / self.tracker_seconds)
    }
}

/// Result files of sequence `seq` in `dir`: boxes and times.
pub fn result_paths(dir: &Path, seq: &str) -> (PathBuf, PathBuf) {
    (
        dir.join(format!("{seq}.txt")),
        dir.join(format!("{seq}_time.txt")),
    )
}

/// Whether `seq`'s results in `dir` are complete: both files present with
/// one line per frame. (Files are written atomically, times first, so a
/// present box file means a finished sequence; the line count guards against
/// results from another benchmark version.)
pub fn is_complete(dir: &Path, seq: &Sequence) -> bool {
    let (b, t) = result_paths(dir, &seq.name);
    let n = seq.ground_truth.len();
    matches!(read_boxes(&b), Ok(v) if v.len() == n)
        && matches!(read_numbers(&t), Ok(v) if v.len() == n)
}

/// Error when the results folder `output` is, or is above, a folder holding
/// the sequences' ground-truth files or frames (a result file `<seq>.txt`
/// could be an annotation file, and the folder fills with files the benchmark
/// reader then trips on). A folder that does not exist yet holds nothing.
fn check_output_apart(sequences: &[Sequence], output: &Path) -> Result<(), RunError> {
    let Ok(out) = output.canonicalize() else {
        return Ok(());
    };
    let mut checked = std::collections::HashSet::new();
    for s in sequences {
        let files = s
            .annotation
            .iter()
            .map(|a| ("ground truth", a))
            .chain(s.frames.first().map(|f| ("frames", f)));
        for (what, file) in files {
            let Some(dir) = file.parent() else { continue };
            if !checked.insert(dir.to_path_buf()) {
                continue;
            }
            let dir = if dir.as_os_str().is_empty() {
                Path::new(".")
            } else {
                dir
            };
            if dir.canonicalize().is_ok_and(|d| d.starts_with(&out)) {
                return Err(RunError::OutputInBenchmark {
                    output: output.to_path_buf(),
                    what,
                    path: file.clone(),
                });
            }
        }
    }
    Ok(())
}

/// Tracks one sequence: frame 1 initialises with its GT box (written as the
/// frame's result, as pytracking does), each later frame gets the tracker's box.
/// Returns the boxes and the seconds each frame took (initialisation for frame 1).
pub fn track_sequence<T: SequenceTracker>(
    tracker: &mut T,
    seq: &Sequence,
    progress: Option<&ProgressBar>,
) -> Result<(Vec<BBox>, Vec<f64>), RunError> {
    let seq_err = |why: String| RunError::Sequence {
        sequence: seq.name.clone(),
        why,
    };
    if seq.frames.is_empty() {
        return Err(seq_err("no frames".into()));
    }
    let init = seq.ground_truth[0];
    // Frame 1's box is the first row of the annotation file (a blank line
    // before it is refused by the reader, so it is line 1).
    let init_err = |why: String| RunError::InitBox {
        sequence: seq.name.clone(),
        annotation: seq.annotation.as_ref().map_or_else(
            || "ground truth".to_string(),
            |p| format!("{}:1", p.display()),
        ),
        why,
    };
    if !super::metrics::is_valid_gt(&init) {
        let b = init.map(|v| v.to_string()).join(",");
        return Err(init_err(format!(
            "box {b} cannot initialise the tracker (frame 1 needs the target's box, \
             width and height above 0)"
        )));
    }
    let mut boxes = Vec::with_capacity(seq.frames.len());
    let mut times = Vec::with_capacity(seq.frames.len());
    let mut source = DirSource::new(FrameDir::from_files(seq.frames.clone()));
    let opts = RunOptions {
        init,
        ..RunOptions::default()
    };
    track_loop::run(&mut source, tracker, &opts, |r, _| {
        boxes.push(r.bbox);
        times.push(r.seconds);
        if let Some(p) = progress {
            p.inc(1);
        }
        Ok(())
    })
    .map_err(|e| match e {
        track_loop::RunError::Source(VideoError::Frame { source, .. }) => RunError::Frame {
            sequence: seq.name.clone(),
            source,
        },
        // The one tracker call on frame 1 is the initialisation with its box.
        track_loop::RunError::Tracker {
            frame: 0, source, ..
        } => init_err(source.to_string()),
        track_loop::RunError::Tracker { frame, source, .. } => RunError::Tracker {
            sequence: seq.name.clone(),
            frame: frame + 1,
            source,
        },
        track_loop::RunError::Interrupted(i) => RunError::Interrupted(i),
        e => seq_err(e.to_string()),
    })?;
    Ok((boxes, times))
}

/// Runs a tracker over `sequences`, `jobs` sequences at a time, writing
/// results to `output`; sequences whose results are complete are skipped.
///
/// `make_tracker` builds one tracker per worker (trackers are reused across
/// the sequences a worker runs, re-initialised on each). `progress` counts
/// frames (its length is set here to the frames still to run).
pub fn run_benchmark<T, F>(
    sequences: &[Sequence],
    output: &Path,
    jobs: usize,
    make_tracker: F,
    progress: Option<&ProgressBar>,
) -> Result<RunSummary, RunError>
where
    T: SequenceTracker + Send,
    F: Fn() -> Result<T, TrackError> + Sync,
{
    check_output_apart(sequences, output)?;
    crate::files::create_dir_all(output).map_err(|source| BoxFileError::Io {
        path: output.to_path_buf(),
        source,
    })?;
    let (todo, done): (Vec<&Sequence>, Vec<&Sequence>) =
        sequences.iter().partition(|s| !is_complete(output, s));
    for s in &done {
        tracing::info!(sequence = %s.name, "results complete; skipped");
    }
    if let Some(p) = progress {
        p.set_length(todo.iter().map(|s| s.frames.len() as u64).sum());
    }
    // More workers than sequences to run would only sit idle (and a huge `jobs`
    // would make rayon allocate for threads that never start).
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(jobs.clamp(1, todo.len().max(1)))
        .build()
        .map_err(|e| RunError::Pool(e.to_string()))?;
    let idle: Mutex<Vec<T>> = Mutex::new(Vec::new());
    let ran: Mutex<Vec<(String, usize, f64)>> = Mutex::new(Vec::new());
    pool.install(|| {
        todo.par_iter().with_max_len(1).try_for_each(|seq| -> Result<(), RunError> {
            let taken = idle.lock().map(|mut v| v.pop()).unwrap_or(None);
            let mut tracker = match taken {
                Some(t) => t,
                None => make_tracker().map_err(RunError::Build)?,
            };
            let (boxes, times) = track_sequence(&mut tracker, seq, progress)?;
            let (bp, tp) = result_paths(output, &seq.name);
            // Times first: the box file's presence marks a finished sequence.
            write_atomic(&tp, format_times(&times).as_bytes())?;
            write_atomic(&bp, format_boxes(&boxes).as_bytes())?;
            let secs: f64 = times.iter().sum();
            tracing::info!(sequence = %seq.name, frames = boxes.len(), fps = boxes.len() as f64 / secs.max(1e-12), "done");
            if let Ok(mut v) = ran.lock() {
                v.push((seq.name.clone(), boxes.len(), secs));
            }
            if let Ok(mut v) = idle.lock() {
                v.push(tracker);
            }
            Ok(())
        })
    })?;
    let ran = ran.into_inner().unwrap_or_default();
    Ok(RunSummary {
        frames: ran.iter().map(|r| r.1).sum(),
        tracker_seconds: ran.iter().map(|r| r.2).sum(),
        ran: ran.into_iter().map(|r| r.0).collect(),
        skipped: done.iter().map(|s| s.name.clone()).collect(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::Frame;
    use crate::tracker::Prediction;
    use std::sync::atomic::{AtomicUsize, Ordering};

    /// A tracker that predicts the init box shifted by one pixel per frame,
    /// and fails on any frame whose top-left pixel is pure red.
    struct Drift {
        b: BBox,
        calls: &'static AtomicUsize,
    }

    impl SequenceTracker for Drift {
        fn initialize(&mut self, _f: &Frame<'_>, bbox: BBox) -> Result<(), TrackError> {
            self.b = bbox;
            Ok(())
        }
        fn track(&mut self, f: &Frame<'_>) -> Result<Prediction, TrackError> {
            self.calls.fetch_add(1, Ordering::SeqCst);
            if f.row(0)[..3] == [255, 0, 0] {
                return Err("red frame".into());
            }
            self.b[0] += 1.0;
            Ok(Prediction {
                bbox: self.b,
                score: 1.0,
            })
        }
    }

    fn write_seq(root: &Path, name: &str, n: usize, red_at: Option<usize>) -> Sequence {
        let dir = root.join(name);
        std::fs::create_dir_all(&dir).unwrap();
        let frames: Vec<PathBuf> = (0..n)
            .map(|i| {
                let p = dir.join(format!("{:06}.png", i + 1));
                let c = if Some(i) == red_at {
                    [255, 0, 0]
                } else {
                    [0, 0, 255]
                };
                image::RgbImage::from_pixel(16, 12, image::Rgb(c))
                    .save(&p)
                    .unwrap();
                p
            })
            .collect();
        Sequence {
            name: name.into(),
            frames,
            ground_truth: vec![[2.0, 3.0, 5.0, 4.0]; n],
            attributes: vec![],
            target_visible: None,
            annotation: None,
        }
    }

    #[test]
    fn writes_pytracking_layout_and_resumes_after_interruption() {
        static CALLS: AtomicUsize = AtomicUsize::new(0);
        let d = tempfile::tempdir().unwrap();
        let mut seqs = vec![
            write_seq(d.path(), "a", 4, None),
            write_seq(d.path(), "b", 3, Some(2)),
        ];
        let out = d.path().join("results");
        let make = || {
            Ok(Drift {
                b: [0.0; 4],
                calls: &CALLS,
            })
        };
        // Sequence b "crashes" on its third frame: a is written, b is not.
        let e = run_benchmark(&seqs, &out, 1, make, None).unwrap_err();
        assert!(e.to_string().contains("sequence b, frame 3"), "{e}");
        let boxes = read_boxes(&out.join("a.txt")).unwrap();
        assert_eq!(
            boxes,
            vec![
                [2.0, 3.0, 5.0, 4.0],
                [3.0, 3.0, 5.0, 4.0],
                [4.0, 3.0, 5.0, 4.0],
                [5.0, 3.0, 5.0, 4.0]
            ]
        );
        assert_eq!(read_numbers(&out.join("a_time.txt")).unwrap().len(), 4);
        assert!(!out.join("b.txt").exists());
        let text = std::fs::read_to_string(out.join("a.txt")).unwrap();
        assert_eq!(text.lines().next().unwrap(), "2\t3\t5\t4");
        // Fix b and run again: only b is tracked (2 track calls), a is skipped.
        seqs[1] = write_seq(d.path(), "b", 3, None);
        CALLS.store(0, Ordering::SeqCst);
        let s = run_benchmark(&seqs, &out, 2, make, None).unwrap();
        assert_eq!(s.skipped, vec!["a".to_string()]);
        assert_eq!(s.ran, vec!["b".to_string()]);
        assert_eq!(s.frames, 3);
        assert_eq!(CALLS.load(Ordering::SeqCst), 2);
        // A truncated result (e.g. from an older run) is not complete.
        std::fs::write(out.join("a.txt"), "2\t3\t5\t4\n").unwrap();
        assert!(!is_complete(&out, &seqs[0]));
        assert!(is_complete(&out, &seqs[1]));
    }

    #[test]
    fn any_number_of_jobs_runs_with_at_most_one_worker_per_sequence() {
        static CALLS: AtomicUsize = AtomicUsize::new(0);
        let d = tempfile::tempdir().unwrap();
        let seqs = vec![
            write_seq(d.path(), "a", 3, None),
            write_seq(d.path(), "b", 2, None),
        ];
        let make = || {
            Ok(Drift {
                b: [0.0; 4],
                calls: &CALLS,
            })
        };
        for (i, jobs) in [0, usize::MAX].into_iter().enumerate() {
            let out = d.path().join(format!("results{i}"));
            let s = run_benchmark(&seqs, &out, jobs, make, None).unwrap();
            assert_eq!((s.ran.len(), s.frames), (2, 5), "jobs = {jobs}");
        }
    }
}
