//! The demo (`ortrack demo`): a held-out synthetic sequence with occlusion, tracked
//! by a network and scored against its ground truth and against the trivial
//! tracker that keeps the initial box; an annotated GIF of the run.
//!
//! The sequences come from [`crate::data::synth`], rendered in memory (no JPEG
//! round trip, no files). The demo sequence and the benchmark preset use seeds
//! that the bundled demo model never saw in training (its training scenes are
//! drawn with the seeds [`TRAINING_SEEDS`]; see `models/demo/MODEL_CARD.md`).
//!
//! Scores follow the ORTrack analysis protocol ([`Protocol::Ortrack`]): frames
//! where the target is not seen at all have no ground truth and count as failures
//! for every tracker, so neither tracker reaches 100 % on an occluded sequence.

use std::path::{Path, PathBuf};

use serde::Serialize;

use crate::backend::LoadError;
use crate::data::draw::{draw_box, draw_label};
use crate::data::synth::{self, OcclusionLevel, SynthConfig, SynthError, SynthFrame};
use crate::data::video::{Frames, SourceFrame, VideoError};
use crate::data::{FrameBuf, FrameWriter, FrameWriterError, FrameWriterOptions};
use crate::eval::metrics::{self, BBox, MetricsError, Protocol, Scores};
use crate::network::TrackingNetwork;
use crate::tracker::run::{self as track_loop, RunOptions, TrackError};
use crate::tracker::{Tracker, TrackerParams};

/// Seed of the demo sequence (disjoint from the bundled model's training seed
/// and from the benchmark preset's 20250611).
pub const DEMO_SEED: u64 = 77;

/// Seeds of the synthetic scenes the bundled demo model was trained on
/// (`ortrack synth --layout got10k --seed 1000 ...` and `--seed 2000`, see
/// `models/demo/MODEL_CARD.md`).
pub const TRAINING_SEEDS: [u64; 2] = [1000, 2000];

/// Errors of the demo; each says which step failed.
#[derive(Debug, thiserror::Error)]
pub enum DemoError {
    /// The synthetic sequence could not be generated.
    #[error("generating the synthetic sequence: {0}")]
    Synth(#[from] SynthError),
    /// The tracker failed on a frame.
    #[error("sequence {sequence}, frame {frame}: {source}")]
    Track {
        /// Sequence name.
        sequence: String,
        /// 0-based frame index.
        frame: usize,
        /// What the tracker reported.
        #[source]
        source: TrackError,
    },
    /// The network could not be built.
    #[error("building the network: {0}")]
    Network(#[from] LoadError),
    /// The first frame has no ground truth (the target is not seen).
    #[error(
        "sequence {0}: the target is not visible in the first frame, nothing to initialise on"
    )]
    NoInitialBox(String),
    /// The scores could not be computed.
    #[error("scoring sequence {sequence}: {source}")]
    Metrics {
        /// Sequence name.
        sequence: String,
        /// What the metrics reported.
        #[source]
        source: MetricsError,
    },
    /// A signal stopped the run ([`crate::cancel`]).
    #[error(transparent)]
    Interrupted(#[from] crate::cancel::Interrupted),
    /// The tracking loop stopped for another reason (its sink failed).
    #[error(transparent)]
    Run(track_loop::RunError),
    /// Writing an output file failed.
    #[error("writing {path}: {reason}")]
    Write {
        /// The file.
        path: PathBuf,
        /// Why.
        reason: String,
    },
}

impl From<FrameWriterError> for DemoError {
    fn from(e: FrameWriterError) -> Self {
        DemoError::Write {
            path: e.path,
            reason: e.reason,
        }
    }
}

/// The held-out demo sequence: 300 frames at 640x360, moderate occlusion (about
/// one occluder per 100 frames, tree crowns, buildings, poles or bridges covering
/// 30-80 % of the target, some of them all of it), camera motion blur. The
/// benchmark figure of the model card is the harder `synth --preset bench`
/// (`ortrack demo --bench`).
pub fn demo_synth_config() -> SynthConfig {
    SynthConfig {
        sequences: 1,
        frames: 300,
        seed: DEMO_SEED,
        occlusion: OcclusionLevel::Moderate,
        motion_blur: true,
        ..SynthConfig::default()
    }
}

/// A ground-truth box of the generator as an `[x, y, w, h]` box, `NaN` where the
/// target is not seen (the UAV123 files' convention).
pub fn gt_box(f: &SynthFrame) -> BBox {
    match f.gt {
        Some(b) => [b.x as f64, b.y as f64, b.w as f64, b.h as f64],
        None => [f64::NAN; 4],
    }
}

/// One sequence as tracked.
#[derive(Debug, Clone)]
pub struct TrackedSequence {
    /// Sequence name.
    pub name: String,
    /// Ground truth per frame (`NaN` where the target is not seen).
    pub gt: Vec<BBox>,
    /// The tracker's box per frame (frame 0: the initial box).
    pub boxes: Vec<BBox>,
    /// Seconds per frame spent in the tracker (frame 0: initialisation).
    pub times: Vec<f64>,
}

impl TrackedSequence {
    /// Tracking speed: mean of `1 / t` over the tracked frames (initialisation
    /// excluded), as the toolkits compute it.
    pub fn fps(&self) -> Option<f64> {
        metrics::sequence_fps(self.times.get(1..).unwrap_or(&[]))
    }
}

/// Rendered frames as the tracking loop reads them: each frame's pixels (the
/// image moved, not copied) with its ground truth ([`gt_box`]).
struct SynthFrames<I> {
    frames: I,
    image: Option<FrameBuf>,
}

impl<I: Iterator<Item = SynthFrame>> Frames for SynthFrames<I> {
    fn next_frame(&mut self) -> Result<Option<SourceFrame<'_>>, VideoError> {
        let Some(f) = self.frames.next() else {
            return Ok(None);
        };
        let ground_truth = Some(gt_box(&f));
        let index = f.index;
        let image = self.image.insert(FrameBuf::from(f.image));
        Ok(Some(SourceFrame {
            index,
            timestamp: None,
            image,
            file: None,
            ground_truth,
        }))
    }
}

/// Tracks `frames` (a sequence from its frame 0) with `network` under
/// `params` in the library's tracking loop ([`crate::tracker::run`]),
/// initialised on the first frame's ground truth. `on_frame` sees each frame
/// (its [`SourceFrame::ground_truth`] is the frame's [`gt_box`]) with the
/// tracker's box.
pub fn track_frames<I>(
    name: &str,
    network: Box<dyn TrackingNetwork>,
    params: TrackerParams,
    frames: I,
    mut on_frame: impl FnMut(&SourceFrame<'_>, &BBox),
) -> Result<TrackedSequence, DemoError>
where
    I: IntoIterator<Item = SynthFrame>,
    I::IntoIter: Send,
{
    let track_err = |frame, source| DemoError::Track {
        sequence: name.to_string(),
        frame,
        source,
    };
    let mut tracker =
        Tracker::new(network, params).map_err(|e| track_err(0, Box::new(e) as TrackError))?;
    let mut seq = TrackedSequence {
        name: name.to_string(),
        gt: Vec::new(),
        boxes: Vec::new(),
        times: Vec::new(),
    };
    let mut frames = frames.into_iter().peekable();
    let Some(first) = frames.peek() else {
        return Ok(seq);
    };
    let init = gt_box(first);
    if !metrics::is_valid_gt(&init) {
        return Err(DemoError::NoInitialBox(name.to_string()));
    }
    let mut source = SynthFrames {
        frames,
        image: None,
    };
    let opts = RunOptions {
        init,
        ..RunOptions::default()
    };
    track_loop::run(&mut source, &mut tracker, &opts, |r, f| {
        on_frame(f, &r.bbox);
        seq.gt.push(f.ground_truth.unwrap_or([f64::NAN; 4]));
        seq.boxes.push(r.bbox);
        seq.times.push(r.seconds);
        Ok(())
    })
    .map_err(|e| match e {
        track_loop::RunError::Tracker { frame, source, .. } => track_err(frame, source),
        track_loop::RunError::Interrupted(i) => DemoError::Interrupted(i),
        e => DemoError::Run(e),
    })?;
    Ok(seq)
}

/// The trivial tracker: the initial box on every frame.
pub fn keep_initial_box(gt: &[BBox]) -> Vec<BBox> {
    gt.first().map(|b| vec![*b; gt.len()]).unwrap_or_default()
}

/// Success and precision curves of one sequence's boxes under the ORTrack protocol.
pub fn sequence_curves(
    name: &str,
    gt: &[BBox],
    boxes: &[BBox],
) -> Result<metrics::SequenceCurves, DemoError> {
    let e = metrics::frame_errors(gt, boxes, Protocol::Ortrack).map_err(|source| {
        DemoError::Metrics {
            sequence: name.to_string(),
            source,
        }
    })?;
    Ok(metrics::sequence_curves(&e, Protocol::Ortrack))
}

/// What [`score`] measured on a set of sequences.
#[derive(Debug, Clone, Serialize)]
pub struct DemoScores {
    /// Success AUC of the network, percent.
    pub auc: f64,
    /// Precision at 20 px of the network, percent.
    pub precision: f64,
    /// Success AUC of the keep-the-initial-box baseline, percent.
    pub baseline_auc: f64,
    /// Precision at 20 px of the baseline, percent.
    pub baseline_precision: f64,
    /// Frames tracked in total.
    pub frames: usize,
    /// Tracking speed (frames per second, mean over sequences).
    pub fps: f64,
}

/// Scores of tracked sequences (per-sequence curves averaged, as the toolkits do)
/// and of the keep-the-initial-box baseline on the same sequences.
pub fn score(seqs: &[TrackedSequence]) -> Result<DemoScores, DemoError> {
    let mut ours = Vec::new();
    let mut base = Vec::new();
    for s in seqs {
        ours.push(sequence_curves(&s.name, &s.gt, &s.boxes)?);
        base.push(sequence_curves(&s.name, &s.gt, &keep_initial_box(&s.gt))?);
    }
    let fps: Vec<Option<f64>> = seqs.iter().map(|s| s.fps()).collect();
    let o: Scores = metrics::scores(&ours.iter().collect::<Vec<_>>(), &fps, Protocol::Ortrack);
    let b: Scores = metrics::scores(&base.iter().collect::<Vec<_>>(), &[], Protocol::Ortrack);
    Ok(DemoScores {
        auc: o.auc,
        precision: o.precision,
        baseline_auc: b.auc,
        baseline_precision: b.precision,
        frames: seqs.iter().map(|s| s.boxes.len()).sum(),
        fps: o.fps.unwrap_or(0.0),
    })
}

/// Tracks every sequence of `config` in memory under `params`, each with a
/// fresh network from `make_network`.
pub fn track_synth(
    config: &SynthConfig,
    params: TrackerParams,
    mut make_network: impl FnMut() -> Result<Box<dyn TrackingNetwork>, LoadError>,
    mut on_sequence: impl FnMut(&TrackedSequence),
) -> Result<Vec<TrackedSequence>, DemoError> {
    let assets = synth::SynthAssets::load(config)?;
    let mut out = Vec::with_capacity(config.sequences);
    for i in 0..config.sequences {
        let r = synth::SequenceRenderer::new(config, &assets, i)?;
        let name = r.name().to_string();
        let s = track_frames(&name, make_network()?, params, r, |_, _| {})?;
        on_sequence(&s);
        out.push(s);
    }
    Ok(out)
}

/// Colour of the ground-truth box in the GIF.
pub const GT_COLOUR: [u8; 3] = [40, 230, 60];
/// Colour of the tracker's box in the GIF.
pub const TRACKER_COLOUR: [u8; 3] = [255, 40, 40];

/// Halves an image (2x2 box filter, rounded; an odd last row or column is
/// dropped).
pub fn half_size(img: &FrameBuf) -> FrameBuf {
    let view = img.view();
    let (iw, ih) = (img.width(), img.height());
    let (w, h) = ((iw / 2).max(1), (ih / 2).max(1));
    let mut out = Vec::with_capacity(3 * w * h);
    for y in 0..h {
        for x in 0..w {
            let mut s = [0u32; 3];
            for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                let p = view.pixel((2 * x + dx).min(iw - 1), (2 * y + dy).min(ih - 1));
                for c in 0..3 {
                    s[c] += p[c] as u32;
                }
            }
            out.extend(s.map(|v| ((v + 2) / 4) as u8));
        }
    }
    FrameBuf::from_raw(out, w, h).expect("the buffer has w * h * 3 bytes")
}

/// A video of a run for `demo.gif` / `demo.mp4`: every `stride`-th frame (at half
/// size if `half`) with the ground truth (green) and the tracker's box (red),
/// played at the sequence's 30 frames per second, written by
/// [`crate::data::FrameWriter`] (the kind follows the file's extension).
pub struct AnnotatedRun {
    path: PathBuf,
    writer: FrameWriter,
    stride: usize,
    half: bool,
}

impl AnnotatedRun {
    /// Starts the video for `path`, keeping every `stride`-th frame.
    pub fn create(path: &Path, stride: usize, half: bool) -> Result<Self, DemoError> {
        let stride = stride.max(1);
        let opts = FrameWriterOptions {
            fps: 30.0 / stride as f64,
            // The fastest quantiser: the scenes have few colours.
            gif_speed: 30,
        };
        Ok(Self {
            path: path.to_path_buf(),
            writer: FrameWriter::create(path, opts)?,
            stride,
            half,
        })
    }

    /// Adds frame `f` (as [`track_frames`] hands it over) with the tracker's
    /// box `b` (if it is a kept frame); the ground-truth box is
    /// `f.ground_truth`, none drawn where it is `None` or `NaN`.
    pub fn add(&mut self, f: &SourceFrame<'_>, b: &BBox) -> Result<(), DemoError> {
        if !f.index.is_multiple_of(self.stride) {
            return Ok(());
        }
        let (mut img, k) = if self.half {
            (half_size(f.image), 0.5)
        } else {
            (f.image.clone(), 1.0)
        };
        let scaled = |b: &BBox| b.map(|v| v * k);
        let gt = f.ground_truth.unwrap_or([f64::NAN; 4]);
        draw_box(&mut img, scaled(&gt), GT_COLOUR, 1);
        draw_box(&mut img, scaled(b), TRACKER_COLOUR, 2);
        draw_label(&mut img, 4, 4, &format!("#{}", f.index), [255, 255, 255], 2);
        let name = format!("{:06}", f.index);
        Ok(self.writer.write(img, Path::new(&name))?)
    }

    /// Ends the video and writes it.
    pub fn finish(self) -> Result<PathBuf, DemoError> {
        self.writer.finish()?;
        Ok(self.path)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_baseline_repeats_the_first_box() {
        let gt = vec![[1.0, 2.0, 3.0, 4.0], [5.0, 6.0, 7.0, 8.0], [f64::NAN; 4]];
        assert_eq!(keep_initial_box(&gt), vec![[1.0, 2.0, 3.0, 4.0]; 3]);
        assert!(keep_initial_box(&[]).is_empty());
    }

    #[test]
    fn half_size_averages_two_by_two_blocks() {
        let img = image::RgbImage::from_fn(4, 2, |x, _| image::Rgb([(x * 10) as u8, 0, 255]));
        let h = half_size(&FrameBuf::from(img));
        assert_eq!((h.width(), h.height()), (2, 1));
        assert_eq!(h.view().pixel(0, 0), [5, 0, 255]);
        assert_eq!(h.view().pixel(1, 0), [25, 0, 255]);
    }
}
