//! The tracking loop that every front end calls (`ortrack track`, the
//! evaluation runner [`crate::eval::runner`], the demo [`crate::demo`]):
//! frames from a [`Frames`] source in (a [`crate::data::FrameSource`], a
//! benchmark sequence's files, frames rendered in memory), one
//! [`FrameRecord`] (box, confidence, times) per frame out, handed to a sink
//! that writes, draws or collects it. The loop polls [`crate::cancel`]
//! before each frame.
//!
//! Two pacing modes:
//! - **every frame** (the default): each frame is tracked, as fast as the
//!   tracker goes; what an evaluation needs. With [`RunOptions::read_ahead`]
//!   (the default) a reader thread decodes the next frame while the tracker
//!   works on this one, through a queue of two frames in reused buffers, so
//!   the loop waits only for decoding that is slower than tracking; frames,
//!   records and errors come in the same order as without it (a source error
//!   at frame n still comes after the records of every earlier frame);
//! - **real time** ([`RunOptions::realtime`]): the source runs on its own
//!   clock in a reader thread (a live stream as it arrives; a file at its
//!   frame rate, as a camera would deliver it) and the tracker always takes
//!   the newest frame: frames that arrive while it is busy are dropped and
//!   counted, and each record carries its end-to-end latency (from the
//!   frame's arrival to its box). The reader and the tracker pass frames
//!   through a single slot of three reused buffers, so nothing is allocated
//!   per frame.

use std::path::{Path, PathBuf};
use std::sync::{Condvar, Mutex};
use std::time::{Duration, Instant};

use super::{Prediction, StepTiming, Tracker};
use crate::data::video::{Frames, SourceFrame, VideoError};
use crate::data::{Frame, FrameBuf};
use crate::network::TrackingNetwork;

/// Error type trackers report through [`SequenceTracker`].
pub type TrackError = Box<dyn std::error::Error + Send + Sync>;

/// What the loop drives: start on a frame with a box, then one prediction
/// per following frame. [`Tracker`] is the tracker; tests use stand-ins.
pub trait SequenceTracker {
    /// Starts tracking the target `bbox` (`[x, y, w, h]`) in `frame`.
    fn initialize(&mut self, frame: &Frame<'_>, bbox: [f64; 4]) -> Result<(), TrackError>;
    /// The target's box and confidence in the next frame.
    fn track(&mut self, frame: &Frame<'_>) -> Result<Prediction, TrackError>;
    /// Where the last [`Self::track`] spent its time (zero if not measured).
    fn last_timing(&self) -> StepTiming {
        StepTiming::default()
    }
}

impl<N: TrackingNetwork> SequenceTracker for Tracker<N> {
    fn initialize(&mut self, frame: &Frame<'_>, bbox: [f64; 4]) -> Result<(), TrackError> {
        Ok(Tracker::initialize(self, frame, bbox)?)
    }

    fn track(&mut self, frame: &Frame<'_>) -> Result<Prediction, TrackError> {
        Ok(Tracker::track(self, frame)?)
    }

    fn last_timing(&self) -> StepTiming {
        Tracker::last_timing(self)
    }
}

/// How to run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RunOptions {
    /// The target box `[x, y, w, h]` in frame [`Self::init_frame`].
    pub init: [f64; 4],
    /// The frame to initialise on. The frames before it are skipped without
    /// being decoded where the source allows ([`Frames::skip`]: a frames
    /// directory), else decoded and dropped (a video).
    pub init_frame: usize,
    /// Stop after this many frames (counting the initial one), if set.
    pub max_frames: Option<usize>,
    /// Real-time pacing (see the module documentation).
    pub realtime: bool,
    /// Frame rate assumed in real-time mode for a source that declares none
    /// (a frames directory).
    pub default_fps: f64,
    /// Every-frame mode: decode the next frame in a reader thread while the
    /// tracker runs (the default); `false` decodes on the calling thread.
    pub read_ahead: bool,
}

impl Default for RunOptions {
    fn default() -> Self {
        Self {
            init: [0.0; 4],
            init_frame: 0,
            max_frames: None,
            realtime: false,
            default_fps: 30.0,
            read_ahead: true,
        }
    }
}

/// What the tracker made of one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameRecord {
    /// The frame's index in the source.
    pub index: usize,
    /// The frame's presentation time in seconds, when the source has one.
    pub timestamp: Option<f64>,
    /// The box `[x, y, w, h]` (the initial box on the first record).
    pub bbox: [f64; 4],
    /// Confidence (1 on the first record, whose box is given).
    pub score: f32,
    /// Seconds the tracker took on this frame (initialisation on the first).
    pub seconds: f64,
    /// Real-time mode: seconds from the frame's arrival to its box.
    pub latency: Option<f64>,
    /// Whether this is the initial frame.
    pub is_init: bool,
}

/// Totals of a run.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct RunSummary {
    /// Records produced (initial frame included).
    pub frames: usize,
    /// Frames tracked (records after the initial one).
    pub tracked: usize,
    /// Real-time mode: frames dropped because the tracker was busy.
    pub dropped: usize,
    /// Time in [`SequenceTracker::track`].
    pub track_time: Duration,
    /// Of which the network's forward passes.
    pub network: Duration,
    /// Of which crops, resizing, normalisation and decoding of the maps.
    pub pre_post: Duration,
    /// Every-frame mode: time the loop spent reading, decoding and converting
    /// frames, or, with read-ahead, waiting for the reader thread to have one.
    pub decode: Duration,
    /// Real-time mode: mean and largest end-to-end latency in seconds.
    pub latency_mean: Option<f64>,
    /// See `latency_mean`.
    pub latency_max: Option<f64>,
}

/// Why a run stopped. Records already handed to the sink stay valid.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// The source failed.
    #[error(transparent)]
    Source(#[from] VideoError),
    /// The tracker failed on a frame.
    #[error("frame {frame}{}: {source}", file.as_ref().map(|f| format!(" ({})", f.display())).unwrap_or_default())]
    Tracker {
        /// The frame index.
        frame: usize,
        /// Its file, for a frames directory.
        file: Option<PathBuf>,
        /// Why.
        source: TrackError,
    },
    /// The source has fewer frames than `init_frame + 1`.
    #[error("--init-frame {init_frame}: the source has only {frames} frame(s)")]
    NoInitFrame {
        /// The requested initial frame.
        init_frame: usize,
        /// Frames the source had.
        frames: usize,
    },
    /// The sink failed (writing an output).
    #[error(transparent)]
    Sink(Box<dyn std::error::Error + Send + Sync>),
    /// A signal asked the run to stop ([`crate::cancel`]); every record before
    /// it was handed to the sink.
    #[error(transparent)]
    Interrupted(#[from] crate::cancel::Interrupted),
}

/// What a sink returns: an error stops the run ([`RunError::Sink`]).
pub type SinkResult = Result<(), Box<dyn std::error::Error + Send + Sync>>;

/// Runs `tracker` over `source` with `opts`, calling `sink` once per record
/// with the frame it was made on (its pixels, file, ground truth).
pub fn run<S, T>(
    source: &mut S,
    tracker: &mut T,
    opts: &RunOptions,
    sink: impl FnMut(&FrameRecord, &SourceFrame<'_>) -> SinkResult,
) -> Result<RunSummary, RunError>
where
    S: Frames + Send + ?Sized,
    T: SequenceTracker + ?Sized,
{
    // Frames before the initial one: past them without decoding, if the
    // source can (the modes below drop any it hands over all the same).
    let skipped = source.skip(opts.init_frame);
    let result = if opts.realtime {
        run_realtime(source, tracker, opts, sink)
    } else if opts.read_ahead {
        run_read_ahead(source, tracker, opts, sink)
    } else {
        run_every_frame(source, tracker, opts, sink)
    };
    match result {
        Err(RunError::NoInitFrame { init_frame, frames }) => Err(RunError::NoInitFrame {
            init_frame,
            frames: frames.max(skipped),
        }),
        r => r,
    }
}

/// A source failure, or the interruption it stands for: a source waiting for
/// input (standard input) gives up when a signal arrives, and the run then
/// stops as interrupted, not as failed.
fn source_failed(e: VideoError) -> RunError {
    match crate::cancel::requested() {
        Some(i) => RunError::Interrupted(i),
        None => RunError::Source(e),
    }
}

/// Initialises or tracks on one frame; updates `summary`.
fn step<T: SequenceTracker + ?Sized>(
    tracker: &mut T,
    opts: &RunOptions,
    summary: &mut RunSummary,
    index: usize,
    image: &FrameBuf,
    file: Option<&Path>,
) -> Result<([f64; 4], f32, f64), RunError> {
    let fail = |source| RunError::Tracker {
        frame: index,
        file: file.map(Path::to_path_buf),
        source,
    };
    let t = Instant::now();
    if summary.frames == 0 {
        SequenceTracker::initialize(tracker, &image.view(), opts.init).map_err(fail)?;
        return Ok((opts.init, 1.0, t.elapsed().as_secs_f64()));
    }
    let p = SequenceTracker::track(tracker, &image.view()).map_err(fail)?;
    let dt = t.elapsed();
    let timing = SequenceTracker::last_timing(tracker);
    summary.tracked += 1;
    summary.track_time += dt;
    summary.network += timing.network;
    summary.pre_post += timing.preprocess + timing.postprocess;
    Ok((p.bbox, p.score, dt.as_secs_f64()))
}

fn run_every_frame<S, T>(
    source: &mut S,
    tracker: &mut T,
    opts: &RunOptions,
    mut sink: impl FnMut(&FrameRecord, &SourceFrame<'_>) -> SinkResult,
) -> Result<RunSummary, RunError>
where
    S: Frames + ?Sized,
    T: SequenceTracker + ?Sized,
{
    let mut summary = RunSummary::default();
    let mut seen = 0;
    loop {
        if opts.max_frames.is_some_and(|m| summary.frames >= m) {
            break;
        }
        // On SIGINT / SIGTERM: stop before the next frame.
        crate::cancel::check()?;
        let t = Instant::now();
        let Some(f) = source.next_frame().map_err(source_failed)? else {
            break;
        };
        summary.decode += t.elapsed();
        seen = f.index + 1;
        if f.index < opts.init_frame {
            continue;
        }
        let (bbox, score, seconds) = step(tracker, opts, &mut summary, f.index, f.image, f.file)?;
        let record = FrameRecord {
            index: f.index,
            timestamp: f.timestamp,
            bbox,
            score,
            seconds,
            latency: None,
            is_init: summary.frames == 0,
        };
        summary.frames += 1;
        sink(&record, &f).map_err(RunError::Sink)?;
    }
    if summary.frames == 0 {
        return Err(RunError::NoInitFrame {
            init_frame: opts.init_frame,
            frames: seen,
        });
    }
    Ok(summary)
}

/// Tracks the frame in `slot` and hands its record to `sink`; returns the
/// end-to-end latency (the slot's arrival to the box), which the record
/// carries when `realtime`.
fn track_slot<T: SequenceTracker + ?Sized>(
    tracker: &mut T,
    opts: &RunOptions,
    summary: &mut RunSummary,
    slot: &Slot,
    realtime: bool,
    sink: &mut impl FnMut(&FrameRecord, &SourceFrame<'_>) -> SinkResult,
) -> Result<f64, RunError> {
    let file = slot.file.as_deref();
    let (bbox, score, seconds) = step(tracker, opts, summary, slot.index, &slot.image, file)?;
    let latency = slot.arrived.elapsed().as_secs_f64();
    let record = FrameRecord {
        index: slot.index,
        timestamp: slot.timestamp,
        bbox,
        score,
        seconds,
        latency: realtime.then_some(latency),
        is_init: summary.frames == 0,
    };
    summary.frames += 1;
    let frame = SourceFrame {
        index: slot.index,
        timestamp: slot.timestamp,
        image: &slot.image,
        file,
        ground_truth: slot.ground_truth,
    };
    sink(&record, &frame).map_err(RunError::Sink)?;
    Ok(latency)
}

/// What the reader thread of the read-ahead mode hands over, in order.
enum Ahead {
    /// A frame at or after the initial one.
    Frame(Slot),
    /// The source failed on the frame after the last one handed over.
    Failed(VideoError),
}

fn run_read_ahead<S, T>(
    source: &mut S,
    tracker: &mut T,
    opts: &RunOptions,
    mut sink: impl FnMut(&FrameRecord, &SourceFrame<'_>) -> SinkResult,
) -> Result<RunSummary, RunError>
where
    S: Frames + Send + ?Sized,
    T: SequenceTracker + ?Sized,
{
    use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
    use std::sync::mpsc::{sync_channel, RecvTimeoutError};
    // Two frames in the queue, one being tracked, one being decoded: four
    // buffers circulate (`spare` brings them back), none allocated after that.
    let (full_tx, full_rx) = sync_channel::<Ahead>(2);
    let (spare_tx, spare_rx) = sync_channel::<FrameBuf>(4);
    let seen = AtomicUsize::new(0);
    let stop = AtomicBool::new(false);
    std::thread::scope(|scope| {
        scope.spawn(|| {
            let (full_tx, spare_rx) = (full_tx, spare_rx);
            while !stop.load(Ordering::Relaxed) {
                let f = match source.next_frame() {
                    Ok(Some(f)) => f,
                    Ok(None) => return,
                    Err(e) => {
                        let _ = full_tx.send(Ahead::Failed(e));
                        return;
                    }
                };
                seen.store(f.index + 1, Ordering::Relaxed);
                if f.index < opts.init_frame {
                    continue;
                }
                let mut spare = spare_rx.try_recv().ok();
                let slot = Slot {
                    index: f.index,
                    timestamp: f.timestamp,
                    arrived: Instant::now(),
                    image: copy_into(&mut spare, f.image),
                    file: f.file.map(Path::to_path_buf),
                    ground_truth: f.ground_truth,
                };
                if full_tx.send(Ahead::Frame(slot)).is_err() {
                    return; // the loop has stopped
                }
            }
        });

        let mut summary = RunSummary::default();
        let result = (|| -> Result<(), RunError> {
            loop {
                if opts.max_frames.is_some_and(|m| summary.frames >= m) {
                    return Ok(());
                }
                // On SIGINT / SIGTERM: stop before the next frame (polled while
                // waiting too, for a source that has gone quiet).
                crate::cancel::check()?;
                let t = Instant::now();
                // Queued frames come before a disconnect, so the end of the source
                // is seen only after its last frame.
                let slot = loop {
                    match full_rx.recv_timeout(Duration::from_millis(100)) {
                        Ok(Ahead::Frame(slot)) => break slot,
                        Ok(Ahead::Failed(e)) => return Err(source_failed(e)),
                        Err(RecvTimeoutError::Disconnected) => return Ok(()),
                        Err(RecvTimeoutError::Timeout) => crate::cancel::check()?,
                    }
                };
                summary.decode += t.elapsed();
                track_slot(tracker, opts, &mut summary, &slot, false, &mut sink)?;
                let _ = spare_tx.try_send(slot.image);
            }
        })();
        // Unblock and stop the reader: it sees `stop` before its next frame, and
        // a send into the dropped queue fails.
        stop.store(true, Ordering::Relaxed);
        drop(full_rx);
        result?;
        if summary.frames == 0 {
            return Err(RunError::NoInitFrame {
                init_frame: opts.init_frame,
                frames: seen.load(Ordering::Relaxed),
            });
        }
        Ok(summary)
    })
}

/// A frame waiting in the slot.
struct Slot {
    index: usize,
    timestamp: Option<f64>,
    arrived: Instant,
    image: FrameBuf,
    file: Option<PathBuf>,
    ground_truth: Option<[f64; 4]>,
}

#[derive(Default)]
struct Shared {
    slot: Option<Slot>,
    /// A buffer handed back for reuse by the reader.
    spare: Option<FrameBuf>,
    dropped: usize,
    seen: usize,
    /// The reader finished: `Some(Ok)` at the end, `Some(Err)` on failure.
    done: Option<Result<(), VideoError>>,
    /// The tracker stopped (max frames, error): the reader should too.
    stop: bool,
}

/// Copies `src` into `dst`, reusing `dst`'s allocation when the size matches.
fn copy_into(dst: &mut Option<FrameBuf>, src: &FrameBuf) -> FrameBuf {
    match dst.take() {
        Some(mut d) if d.width() == src.width() && d.height() == src.height() => {
            d.as_raw_mut().copy_from_slice(src.as_raw());
            d
        }
        _ => src.clone(),
    }
}

fn run_realtime<S, T>(
    source: &mut S,
    tracker: &mut T,
    opts: &RunOptions,
    mut sink: impl FnMut(&FrameRecord, &SourceFrame<'_>) -> SinkResult,
) -> Result<RunSummary, RunError>
where
    S: Frames + Send + ?Sized,
    T: SequenceTracker + ?Sized,
{
    let shared = Mutex::new(Shared::default());
    let ready = Condvar::new();
    let paced = !source.is_stream();
    let fps = source.frame_rate().unwrap_or(opts.default_fps).max(1e-3);
    let lock = || {
        shared
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
    };
    std::thread::scope(|scope| {
        let reader = scope.spawn(|| {
            let mut clock: Option<(Instant, f64)> = None;
            let result = (|| -> Result<(), VideoError> {
                loop {
                    if lock().stop {
                        return Ok(());
                    }
                    let Some(f) = source.next_frame()? else {
                        return Ok(());
                    };
                    if f.index < opts.init_frame {
                        lock().seen = f.index + 1;
                        continue;
                    }
                    // A file plays at its own rate from the initial frame on.
                    let t = f.timestamp.unwrap_or(f.index as f64 / fps);
                    if paced {
                        let (t0, ts0) = *clock.get_or_insert((Instant::now(), t));
                        let due = t0 + Duration::from_secs_f64((t - ts0).max(0.0));
                        if let Some(wait) = due.checked_duration_since(Instant::now()) {
                            std::thread::sleep(wait);
                        }
                    }
                    let mut s = lock();
                    s.seen = f.index + 1;
                    let mut spare = s.spare.take();
                    if let Some(old) = s.slot.take() {
                        s.dropped += 1;
                        spare = Some(old.image);
                    }
                    let image = copy_into(&mut spare, f.image);
                    s.spare = spare;
                    s.slot = Some(Slot {
                        index: f.index,
                        timestamp: f.timestamp,
                        arrived: Instant::now(),
                        image,
                        file: f.file.map(Path::to_path_buf),
                        ground_truth: f.ground_truth,
                    });
                    drop(s);
                    ready.notify_one();
                }
            })();
            lock().done = Some(result);
            ready.notify_one();
        });

        let mut summary = RunSummary::default();
        let (mut lat_sum, mut lat_max) = (0.0f64, 0.0f64);
        let result = (|| -> Result<(), RunError> {
            loop {
                if opts.max_frames.is_some_and(|m| summary.frames >= m) {
                    return Ok(());
                }
                let slot = {
                    let mut s = lock();
                    loop {
                        // On SIGINT / SIGTERM: stop before the next frame (polled
                        // while waiting too, for a source that has gone quiet).
                        crate::cancel::check()?;
                        if let Some(slot) = s.slot.take() {
                            break slot;
                        }
                        if let Some(done) = s.done.take() {
                            done.map_err(source_failed)?;
                            return Ok(());
                        }
                        s = ready
                            .wait_timeout(s, Duration::from_millis(100))
                            .unwrap_or_else(std::sync::PoisonError::into_inner)
                            .0;
                    }
                };
                let latency = track_slot(tracker, opts, &mut summary, &slot, true, &mut sink)?;
                lat_sum += latency;
                lat_max = lat_max.max(latency);
                let mut s = lock();
                if s.spare.is_none() {
                    s.spare = Some(slot.image);
                }
            }
        })();
        lock().stop = true;
        let _ = reader.join();
        let s = lock();
        summary.dropped = s.dropped;
        if summary.frames > 0 {
            summary.latency_mean = Some(lat_sum / summary.frames as f64);
            summary.latency_max = Some(lat_max);
        }
        result?;
        if summary.frames == 0 {
            return Err(RunError::NoInitFrame {
                init_frame: opts.init_frame,
                frames: s.seen,
            });
        }
        Ok(summary)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Frames made in memory, each with a ground-truth box; fails on frame
    /// `fail_at` if set.
    struct Painted {
        frames: Vec<FrameBuf>,
        next: usize,
        fail_at: Option<usize>,
    }

    impl Frames for Painted {
        fn next_frame(&mut self) -> Result<Option<SourceFrame<'_>>, VideoError> {
            let index = self.next;
            if self.fail_at == Some(index) {
                return Err(VideoError::Decode {
                    path: "painted".into(),
                    frame: index,
                    sample: index,
                    what: "test".into(),
                });
            }
            let Some(image) = self.frames.get(index) else {
                return Ok(None);
            };
            self.next += 1;
            Ok(Some(SourceFrame {
                index,
                timestamp: Some(index as f64 / 10.0),
                image,
                file: None,
                ground_truth: Some([index as f64, 0.0, 4.0, 4.0]),
            }))
        }
    }

    /// Moves the box one pixel right per frame with a falling score; fails
    /// on a frame whose top-left pixel is red.
    struct Drift([f64; 4], usize);

    impl SequenceTracker for Drift {
        fn initialize(&mut self, _: &Frame<'_>, bbox: [f64; 4]) -> Result<(), TrackError> {
            self.0 = bbox;
            Ok(())
        }

        fn track(&mut self, f: &Frame<'_>) -> Result<Prediction, TrackError> {
            if f.pixel(0, 0) == [255, 0, 0] {
                return Err("red frame".into());
            }
            self.0[0] += 1.0;
            self.1 += 1;
            Ok(Prediction {
                bbox: self.0,
                score: 1.0 / (1 + self.1) as f32,
            })
        }
    }

    fn painted(colours: &[[u8; 3]]) -> Painted {
        Painted {
            frames: colours
                .iter()
                .map(|&c| FrameBuf::filled(8, 6, c).unwrap())
                .collect(),
            next: 0,
            fail_at: None,
        }
    }

    #[test]
    fn any_frames_and_any_tracker_run_in_the_loop() {
        let mut source = painted(&[[0, 0, 255]; 5]);
        let mut tracker = Drift([0.0; 4], 0);
        let opts = RunOptions {
            init: [1.0, 2.0, 3.0, 4.0],
            init_frame: 1,
            max_frames: Some(3),
            ..RunOptions::default()
        };
        let mut seen = Vec::new();
        let summary = run(&mut source, &mut tracker, &opts, |r, f| {
            assert_eq!(r.index, f.index);
            assert_eq!(r.timestamp, f.timestamp);
            seen.push((r.index, r.bbox, r.score, r.is_init, f.ground_truth));
            Ok(())
        })
        .unwrap();
        assert_eq!(summary.frames, 3);
        assert_eq!(summary.tracked, 2);
        let gt = |i: usize| Some([i as f64, 0.0, 4.0, 4.0]);
        assert_eq!(
            seen,
            vec![
                (1, [1.0, 2.0, 3.0, 4.0], 1.0, true, gt(1)),
                (2, [2.0, 2.0, 3.0, 4.0], 0.5, false, gt(2)),
                (3, [3.0, 2.0, 3.0, 4.0], 1.0 / 3.0, false, gt(3)),
            ]
        );
    }

    #[test]
    fn a_tracker_error_names_the_frame_after_the_earlier_records() {
        let mut source = painted(&[[0, 0, 255], [0, 0, 255], [255, 0, 0], [0, 0, 255]]);
        let mut tracker = Drift([0.0; 4], 0);
        let opts = RunOptions {
            init: [1.0, 2.0, 3.0, 4.0],
            ..RunOptions::default()
        };
        let mut records = 0;
        let e = run(&mut source, &mut tracker, &opts, |_, _| {
            records += 1;
            Ok(())
        })
        .unwrap_err();
        assert_eq!(records, 2);
        match e {
            RunError::Tracker { frame, file, .. } => assert_eq!((frame, file), (2, None)),
            other => panic!("expected a tracker error, got {other}"),
        }
        assert_eq!(
            e_text(&mut painted(&[]), &opts),
            "--init-frame 0: the source has only 0 frame(s)"
        );
    }

    fn e_text(source: &mut Painted, opts: &RunOptions) -> String {
        let mut tracker = Drift([0.0; 4], 0);
        run(source, &mut tracker, opts, |_, _| Ok(()))
            .unwrap_err()
            .to_string()
    }

    #[test]
    fn real_time_mode_hands_the_ground_truth_through_the_slot() {
        let mut source = painted(&[[0, 0, 255]; 3]);
        let mut tracker = Drift([0.0; 4], 0);
        let opts = RunOptions {
            init: [1.0, 2.0, 3.0, 4.0],
            realtime: true,
            default_fps: 1000.0,
            ..RunOptions::default()
        };
        let mut gts = Vec::new();
        run(&mut source, &mut tracker, &opts, |r, f| {
            assert!(r.latency.is_some());
            gts.push((f.index, f.ground_truth));
            Ok(())
        })
        .unwrap();
        assert!(!gts.is_empty());
        for (i, g) in gts {
            assert_eq!(g, Some([i as f64, 0.0, 4.0, 4.0]));
        }
    }

    #[test]
    fn read_ahead_gives_the_records_and_errors_of_the_plain_loop() {
        let colours: Vec<[u8; 3]> = (0..9).map(|i| [0, 10 * i as u8, 255]).collect();
        let collect =
            |read_ahead: bool, init_frame: usize, max: Option<usize>, fail: Option<usize>| {
                let mut source = painted(&colours);
                source.fail_at = fail;
                let mut tracker = Drift([0.0; 4], 0);
                let opts = RunOptions {
                    init: [1.0, 2.0, 3.0, 4.0],
                    init_frame,
                    max_frames: max,
                    read_ahead,
                    ..RunOptions::default()
                };
                let mut seen = Vec::new();
                let r = run(&mut source, &mut tracker, &opts, |r, f| {
                    seen.push((
                        r.index,
                        r.bbox,
                        r.score,
                        f.image.as_raw()[1],
                        f.ground_truth,
                    ));
                    Ok(())
                });
                (
                    seen,
                    r.map(|s| (s.frames, s.tracked)).map_err(|e| e.to_string()),
                )
            };
        for (init_frame, max, fail) in [
            (0, None, None),
            (2, Some(4), None),
            (0, None, Some(5)),
            (3, None, Some(3)),
            (12, None, None),
        ] {
            let plain = collect(false, init_frame, max, fail);
            let ahead = collect(true, init_frame, max, fail);
            assert_eq!(ahead, plain, "init {init_frame} max {max:?} fail {fail:?}");
        }
        // The source error after the records of every earlier frame.
        let (seen, r) = collect(true, 0, None, Some(5));
        assert_eq!(seen.len(), 5);
        assert!(r.unwrap_err().contains("frame 5"));
    }
}
