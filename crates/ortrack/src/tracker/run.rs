//! The tracking loop that front ends call: frames from a [`FrameSource`] in,
//! one [`FrameRecord`] (box, confidence, times) per frame out, handed to a
//! sink that writes or draws it.
//!
//! Two pacing modes:
//! - **every frame** (the default): each frame is tracked, as fast as the
//!   tracker goes; what an evaluation needs;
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

use super::{Tracker, TrackerError};
use crate::data::video::{FrameSource, VideoError};
use crate::data::FrameBuf;
use crate::network::TrackingNetwork;

/// How to run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RunOptions {
    /// The target box `[x, y, w, h]` in frame [`Self::init_frame`].
    pub init: [f64; 4],
    /// The frame to initialise on (frames before it are decoded and skipped).
    pub init_frame: usize,
    /// Stop after this many frames (counting the initial one), if set.
    pub max_frames: Option<usize>,
    /// Real-time pacing (see the module documentation).
    pub realtime: bool,
    /// Frame rate assumed in real-time mode for a source that declares none
    /// (a frames directory).
    pub default_fps: f64,
}

impl Default for RunOptions {
    fn default() -> Self {
        Self {
            init: [0.0; 4],
            init_frame: 0,
            max_frames: None,
            realtime: false,
            default_fps: 30.0,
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
    /// Time in [`Tracker::track`].
    pub track_time: Duration,
    /// Of which the network's forward passes.
    pub network: Duration,
    /// Of which crops, resizing, normalisation and decoding of the maps.
    pub pre_post: Duration,
    /// Time spent reading, decoding and converting frames (every-frame mode).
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
        source: TrackerError,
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

/// Where records go: called once per record with the frame it was made on
/// (and the frame's file, for a frames directory).
pub type SinkResult = Result<(), Box<dyn std::error::Error + Send + Sync>>;

/// Runs `tracker` over `source` with `opts`, calling `sink` for each record.
pub fn run<N: TrackingNetwork>(
    source: &mut FrameSource,
    tracker: &mut Tracker<N>,
    opts: &RunOptions,
    sink: impl FnMut(&FrameRecord, &FrameBuf, Option<&Path>) -> SinkResult,
) -> Result<RunSummary, RunError> {
    if opts.realtime {
        run_realtime(source, tracker, opts, sink)
    } else {
        run_every_frame(source, tracker, opts, sink)
    }
}

/// Initialises or tracks on one frame; updates `summary`.
fn step<N: TrackingNetwork>(
    tracker: &mut Tracker<N>,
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
        tracker.initialize(&image.view(), opts.init).map_err(fail)?;
        return Ok((opts.init, 1.0, t.elapsed().as_secs_f64()));
    }
    let p = tracker.track(&image.view()).map_err(fail)?;
    let dt = t.elapsed();
    let timing = tracker.last_timing();
    summary.tracked += 1;
    summary.track_time += dt;
    summary.network += timing.network;
    summary.pre_post += timing.preprocess + timing.postprocess;
    Ok((p.bbox, p.score, dt.as_secs_f64()))
}

fn run_every_frame<N: TrackingNetwork>(
    source: &mut FrameSource,
    tracker: &mut Tracker<N>,
    opts: &RunOptions,
    mut sink: impl FnMut(&FrameRecord, &FrameBuf, Option<&Path>) -> SinkResult,
) -> Result<RunSummary, RunError> {
    let mut summary = RunSummary::default();
    let mut seen = 0;
    loop {
        if opts.max_frames.is_some_and(|m| summary.frames >= m) {
            break;
        }
        // On SIGINT / SIGTERM: stop before the next frame.
        crate::cancel::check()?;
        let t = Instant::now();
        let Some(f) = source.next_frame()? else { break };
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
        sink(&record, f.image, f.file).map_err(RunError::Sink)?;
    }
    if summary.frames == 0 {
        return Err(RunError::NoInitFrame {
            init_frame: opts.init_frame,
            frames: seen,
        });
    }
    Ok(summary)
}

/// A frame waiting in the slot.
struct Slot {
    index: usize,
    timestamp: Option<f64>,
    arrived: Instant,
    image: FrameBuf,
    file: Option<PathBuf>,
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

fn run_realtime<N: TrackingNetwork>(
    source: &mut FrameSource,
    tracker: &mut Tracker<N>,
    opts: &RunOptions,
    mut sink: impl FnMut(&FrameRecord, &FrameBuf, Option<&Path>) -> SinkResult,
) -> Result<RunSummary, RunError> {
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
                            done?;
                            return Ok(());
                        }
                        s = ready
                            .wait_timeout(s, Duration::from_millis(100))
                            .unwrap_or_else(std::sync::PoisonError::into_inner)
                            .0;
                    }
                };
                let file = slot.file.as_deref();
                let (bbox, score, seconds) =
                    step(tracker, opts, &mut summary, slot.index, &slot.image, file)?;
                let latency = slot.arrived.elapsed().as_secs_f64();
                lat_sum += latency;
                lat_max = lat_max.max(latency);
                let record = FrameRecord {
                    index: slot.index,
                    timestamp: slot.timestamp,
                    bbox,
                    score,
                    seconds,
                    latency: Some(latency),
                    is_init: summary.frames == 0,
                };
                summary.frames += 1;
                sink(&record, &slot.image, file).map_err(RunError::Sink)?;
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
