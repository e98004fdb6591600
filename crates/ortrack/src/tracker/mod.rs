//! The online tracker (one-pass evaluation protocol, docs/spec.md, section 4).
//!
//! [`Tracker::initialize`] cuts the template (factor 2, 128 px) around the
//! given box once; every [`Tracker::track`] cuts a search region (factor 4,
//! 256 px) around the previous box, runs the network, multiplies the score map
//! by a Hann window, decodes the box at the windowed maximum and maps it back
//! into the frame (`map_box_back`, `clip_box` with a 10 px margin). Every step
//! follows the reference's arithmetic, float32 and float64 where it uses them,
//! so a network that computes the reference's maps gives the reference's
//! trajectory.
//!
//! [`TrackerParams`] also holds three optional guards on the state update, all
//! off by default (the reference has none): hold the state when the confidence
//! says the target is hidden, keep the size when the confidence is low, and cap
//! the per-frame size change. See [`TrackerParams::hold_below`].
//!
//! ```no_run
//! # use ortrack::tracker::{Tracker, TrackerParams};
//! # use ortrack::network::TrackingNetwork;
//! # use ortrack::data::FrameBuf;
//! # fn demo(network: Box<dyn TrackingNetwork>, frames: &[FrameBuf]) -> Result<(), Box<dyn std::error::Error>> {
//! let mut tracker = Tracker::new(network, TrackerParams::default())?;
//! tracker.initialize(&frames[0].view(), [237.0, 191.0, 46.0, 31.0])?;
//! for frame in &frames[1..] {
//!     let p = tracker.track(&frame.view())?;
//!     println!("{:?} confidence {:.3}", p.bbox, p.score);
//! }
//! # Ok(()) }
//! ```

pub mod decode;
pub mod hann;
pub mod run;

use std::time::{Duration, Instant};

use crate::data::Frame;
use crate::network::{HeadMaps, NetworkError, TrackingNetwork};
use crate::preprocess::{CropError, CropGeometry, CropSampler, Normalizer};
use decode::{box_in_crop_pixels, clip_box, decode_windowed, map_box_back};

/// Tracking parameters (the reference's `lib/test/parameter/ostrack.py`).
/// Crop sizes come from the network's [`crate::network::ModelConfig`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackerParams {
    /// Template area factor (2.0): the template crop side is
    /// `ceil(sqrt(w * h) * template_factor)` frame pixels.
    pub template_factor: f64,
    /// Search area factor (4.0).
    pub search_factor: f64,
    /// `clip_box` margin in pixels (10).
    pub clip_margin: f64,
    /// Occlusion hold (not in the reference; `0.0`, off, by default). When the
    /// confidence ([`Prediction::score`]) is below this value the target is
    /// taken as occluded or out of view: the state does not move, so the next
    /// search region stays where the target was last seen, and the previous
    /// box is reported. Without it, a hidden target's search region follows
    /// whatever the network finds best, usually a distractor.
    pub hold_below: f32,
    /// Size hold (not in the reference; `0.0`, off, by default). When the
    /// confidence is below this value (but not below [`Self::hold_below`]) the
    /// box centre follows the prediction and the size stays as it was: a
    /// partly hidden target's predicted size is the least reliable output.
    pub keep_size_below: f32,
    /// Size-step cap (not in the reference; infinite, off, by default): the
    /// largest factor by which the box's width, and its height, may change from
    /// one frame to the next. A size that runs away makes the search region
    /// run away with it; targets seen from a UAV change size slowly.
    pub max_size_step: f64,
}

impl Default for TrackerParams {
    /// The reference's parameters, with the three guards off.
    fn default() -> Self {
        Self {
            template_factor: 2.0,
            search_factor: 4.0,
            clip_margin: 10.0,
            hold_below: 0.0,
            keep_size_below: 0.0,
            max_size_step: f64::INFINITY,
        }
    }
}

impl TrackerParams {
    /// Whether all three state-update guards are off, so that the tracker
    /// follows the reference exactly.
    pub fn is_reference(&self) -> bool {
        self.hold_below <= 0.0 && self.keep_size_below <= 0.0 && self.max_size_step.is_infinite()
    }

    /// The next state from the previous one, the mapped-back and clipped
    /// prediction and its confidence, under the three guards.
    fn guarded_state(&self, prev: [f64; 4], bbox: [f64; 4], score: f32) -> [f64; 4] {
        if score < self.hold_below {
            return prev;
        }
        let keep_size = score < self.keep_size_below;
        if !keep_size && self.max_size_step.is_infinite() {
            return bbox;
        }
        let (cx, cy) = (bbox[0] + 0.5 * bbox[2], bbox[1] + 0.5 * bbox[3]);
        let (w, h) = if keep_size {
            (prev[2], prev[3])
        } else {
            let m = self.max_size_step;
            (
                bbox[2].clamp(prev[2] / m, prev[2] * m),
                bbox[3].clamp(prev[3] / m, prev[3] * m),
            )
        };
        [cx - 0.5 * w, cy - 0.5 * h, w, h]
    }
}

/// The tracker's output for one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Prediction {
    /// `[x, y, w, h]` in frame pixels (top-left corner, float64): the new
    /// state (with the guards of [`TrackerParams`] off, the decoded box).
    pub bbox: [f64; 4],
    /// Confidence: the maximum of the Hann-windowed score map, in `(0, 1)`.
    /// Low values signal that the target may be lost or occluded.
    pub score: f32,
}

/// Intermediate values of the last [`Tracker::track`] call, named as in the
/// fixtures (`tracking.json`), for parity checks and debugging.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepDetails {
    /// The box the search region was centred on (the previous state).
    pub previous_bbox: [f64; 4],
    /// Where the search crop was cut.
    pub search_geometry: CropGeometry,
    /// `search_size / crop_size`.
    pub search_resize_factor: f64,
    /// Row-major cell of the windowed score maximum.
    pub cell: usize,
    /// Decoded `(cx, cy, w, h)` in search-crop pixels scaled to frame units
    /// (`pred_box_crop_px_cxcywh`, float32).
    pub pred_box_crop_px_cxcywh: [f32; 4],
    /// `map_box_back` result before `clip_box`.
    pub box_before_clip_xywh: [f64; 4],
}

/// Wall-clock time of the parts of one [`Tracker::track`] call.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StepTiming {
    /// Crop, resize and normalisation.
    pub preprocess: Duration,
    /// The network's forward pass.
    pub network: Duration,
    /// Windowing, decode, map back and clip.
    pub postprocess: Duration,
}

impl StepTiming {
    /// The whole step.
    pub fn total(&self) -> Duration {
        self.preprocess + self.network + self.postprocess
    }
}

/// Why the tracker cannot proceed.
#[derive(Debug, thiserror::Error)]
pub enum TrackerError {
    /// The network configuration cannot drive a tracker.
    #[error("network configuration: {0}")]
    Config(String),
    /// A tracker parameter is out of its range (checked by [`Tracker::new`]).
    #[error("tracker parameters: {0}")]
    Params(String),
    /// A frame buffer handed over by the caller does not hold the frame it claims.
    #[error("frame: {0}")]
    Frame(#[from] crate::data::FrameError),
    /// [`Tracker::track`] before [`Tracker::initialize`].
    #[error("track() called before initialize()")]
    NotInitialized,
    /// [`Tracker::predict`] without a search crop from [`Tracker::crop_search`]
    /// since the last prediction, initialisation or state change.
    #[error("predict() called without a search crop (crop_search() first)")]
    NoSearchCrop,
    /// The frame is too small to crop from (the reference's crop leaves out the
    /// last row and column, so a frame needs at least 2x2 pixels).
    #[error(
        "the first frame is {width}x{height} pixels: too small to track in (at least 2x2 needed)"
    )]
    FrameTooSmall {
        /// Frame width.
        width: usize,
        /// Frame height.
        height: usize,
    },
    /// The initial box does not overlap the frame.
    #[error("initial box {bbox:?} lies outside the {width}x{height} frame")]
    InitOutsideFrame {
        /// The box.
        bbox: [f64; 4],
        /// Frame width.
        width: usize,
        /// Frame height.
        height: usize,
    },
    /// A crop could not be taken.
    #[error("{what} crop: {source}")]
    Crop {
        /// "template" or "search".
        what: &'static str,
        /// Why.
        source: CropError,
    },
    /// A frame's size differs from the first frame's.
    #[error("frame is {got_w}x{got_h}, but the sequence started with {want_w}x{want_h}")]
    FrameSize {
        /// This frame's width.
        got_w: usize,
        /// This frame's height.
        got_h: usize,
        /// The initial frame's width.
        want_w: usize,
        /// The initial frame's height.
        want_h: usize,
    },
    /// The forward pass failed.
    #[error(transparent)]
    Network(#[from] NetworkError),
    /// The network returned maps of the wrong shape or with NaN/infinite values.
    #[error("network output: {0}")]
    BadMaps(String),
}

/// The online ORTrack tracker over any [`TrackingNetwork`] (the candle model,
/// the fast engine, or a `Box<dyn TrackingNetwork>` of either).
pub struct Tracker<N: TrackingNetwork> {
    network: N,
    params: TrackerParams,
    template_size: usize,
    search_size: usize,
    feat_size: usize,
    window: Vec<f32>,
    normalizer: Normalizer,
    sampler: CropSampler,
    template: Vec<f32>,
    search_u8: Vec<u8>,
    search: Vec<f32>,
    maps: HeadMaps,
    response: Vec<f32>,
    state: Option<[f64; 4]>,
    frame_size: (usize, usize),
    last: Option<StepDetails>,
    timing: StepTiming,
    pending: Option<PendingSearch>,
}

/// A search crop cut by [`Tracker::crop_search`] (in `Tracker::search`), awaiting
/// [`Tracker::predict`].
#[derive(Debug, Clone, Copy)]
struct PendingSearch {
    prev: [f64; 4],
    geometry: CropGeometry,
    resize_factor: f64,
    started: Instant,
    cut: Instant,
}

impl<N: TrackingNetwork> std::fmt::Debug for Tracker<N> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Tracker")
            .field("params", &self.params)
            .field("state", &self.state)
            .finish_non_exhaustive()
    }
}

impl<N: TrackingNetwork> Tracker<N> {
    /// A tracker over `network`; crop sizes and the window size come from the
    /// network's configuration.
    pub fn new(network: N, params: TrackerParams) -> Result<Self, TrackerError> {
        let cfg = network.config();
        cfg.validate().map_err(TrackerError::Config)?;
        let (template_size, search_size) = (cfg.template_size, cfg.search_size);
        let feat_size = cfg.search_feat_size();
        for (name, v) in [
            ("template_factor", params.template_factor),
            ("search_factor", params.search_factor),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(TrackerError::Params(format!(
                    "{name} = {v} is not a positive number"
                )));
            }
        }
        if !(params.clip_margin.is_finite() && params.clip_margin >= 0.0) {
            return Err(TrackerError::Params(format!(
                "clip_margin = {} is not a non-negative number",
                params.clip_margin
            )));
        }
        for (name, v) in [
            ("hold_below", params.hold_below),
            ("keep_size_below", params.keep_size_below),
        ] {
            if !(v.is_finite() && (0.0..=1.0).contains(&v)) {
                return Err(TrackerError::Params(format!(
                    "{name} = {v} is not a confidence in [0, 1]"
                )));
            }
        }
        // Negated so that NaN is refused too.
        #[allow(clippy::neg_cmp_op_on_partial_ord)]
        if !(params.max_size_step >= 1.0) {
            return Err(TrackerError::Params(format!(
                "max_size_step = {} is not a factor of at least 1",
                params.max_size_step
            )));
        }
        Ok(Self {
            network,
            params,
            template_size,
            search_size,
            feat_size,
            window: hann::hann2d(feat_size),
            normalizer: Normalizer::imagenet(),
            sampler: CropSampler::new(),
            template: vec![0.0; 3 * template_size * template_size],
            search_u8: vec![0; 3 * search_size * search_size],
            search: vec![0.0; 3 * search_size * search_size],
            maps: HeadMaps::zeros(feat_size),
            response: Vec::with_capacity(feat_size * feat_size),
            state: None,
            frame_size: (0, 0),
            last: None,
            timing: StepTiming::default(),
            pending: None,
        })
    }

    /// Starts tracking the target in box `bbox` (`[x, y, w, h]`, frame pixels)
    /// of `frame`: cuts and stores the template. The frame's size becomes the
    /// sequence's; later frames must have it. Reported box of this frame: `bbox`.
    pub fn initialize(&mut self, frame: &Frame<'_>, bbox: [f64; 4]) -> Result<(), TrackerError> {
        let (w, h) = (frame.width(), frame.height());
        let [x, y, bw, bh] = bbox;
        let crop_err = |source| TrackerError::Crop {
            what: "template",
            source,
        };
        if !bbox.iter().all(|v| v.is_finite()) {
            return Err(crop_err(CropError::NonFiniteBox(bbox)));
        }
        if bw <= 0.0 || bh <= 0.0 {
            return Err(crop_err(CropError::EmptyBox(bbox)));
        }
        if w < 2 || h < 2 {
            return Err(TrackerError::FrameTooSmall {
                width: w,
                height: h,
            });
        }
        if x >= w as f64 || y >= h as f64 || x + bw <= 0.0 || y + bh <= 0.0 {
            return Err(TrackerError::InitOutsideFrame {
                bbox,
                width: w,
                height: h,
            });
        }
        let mut crop = vec![0u8; 3 * self.template_size * self.template_size];
        self.sampler
            .sample_into(
                frame,
                bbox,
                self.params.template_factor,
                self.template_size,
                &mut crop,
            )
            .map_err(crop_err)?;
        self.normalizer.normalize_into(&crop, &mut self.template);
        self.state = Some(bbox);
        self.frame_size = (w, h);
        self.last = None;
        self.pending = None;
        Ok(())
    }

    /// Tracks the target into `frame` and returns its box and confidence.
    /// On error the state is left unchanged. The same as [`Tracker::crop_search`]
    /// then [`Tracker::predict`].
    pub fn track(&mut self, frame: &Frame<'_>) -> Result<Prediction, TrackerError> {
        self.crop_search(frame)?;
        self.predict()
    }

    /// The half of [`Tracker::track`] that reads `frame`: cuts the search region
    /// around the current box and normalises it, for [`Tracker::predict`]. A caller
    /// whose frame may change once it is handed back (a Python array, with the GIL
    /// released for the network) reads it here only. On error nothing changes.
    pub fn crop_search(&mut self, frame: &Frame<'_>) -> Result<(), TrackerError> {
        let prev = self.state.ok_or(TrackerError::NotInitialized)?;
        let (w, h) = (frame.width(), frame.height());
        if (w, h) != self.frame_size {
            return Err(TrackerError::FrameSize {
                got_w: w,
                got_h: h,
                want_w: self.frame_size.0,
                want_h: self.frame_size.1,
            });
        }
        let started = Instant::now();
        let geometry = self
            .sampler
            .sample_into(
                frame,
                prev,
                self.params.search_factor,
                self.search_size,
                &mut self.search_u8,
            )
            .map_err(|source| TrackerError::Crop {
                what: "search",
                source,
            })?;
        let resize_factor = geometry.resize_factor(self.search_size);
        self.normalizer
            .normalize_into(&self.search_u8, &mut self.search);
        self.pending = Some(PendingSearch {
            prev,
            geometry,
            resize_factor,
            started,
            cut: Instant::now(),
        });
        Ok(())
    }

    /// The half of [`Tracker::track`] after the frame is read: the network on the
    /// template and the crop of the last [`Tracker::crop_search`], the box decoded
    /// and the state updated. Each crop is predicted from once; on error the state
    /// is left unchanged (and the crop is spent).
    pub fn predict(&mut self) -> Result<Prediction, TrackerError> {
        let PendingSearch {
            prev,
            geometry,
            resize_factor,
            started,
            cut,
        } = self.pending.take().ok_or(TrackerError::NoSearchCrop)?;
        let (w, h) = self.frame_size;
        self.network
            .forward(&self.template, &self.search, &mut self.maps)?;
        let t2 = Instant::now();
        self.check_maps()?;
        let d = decode_windowed(&self.maps, &self.window, &mut self.response);
        let pred = box_in_crop_pixels(d.box_cxcywh, self.search_size, resize_factor);
        let before_clip = map_box_back(pred.map(f64::from), prev, self.search_size, resize_factor);
        let clipped = clip_box(before_clip, h, w, self.params.clip_margin);
        let bbox = self.params.guarded_state(prev, clipped, d.score);
        self.state = Some(bbox);
        self.last = Some(StepDetails {
            previous_bbox: prev,
            search_geometry: geometry,
            search_resize_factor: resize_factor,
            cell: d.cell,
            pred_box_crop_px_cxcywh: pred,
            box_before_clip_xywh: before_clip,
        });
        let t3 = Instant::now();
        self.timing = StepTiming {
            preprocess: cut - started,
            network: t2 - cut,
            postprocess: t3 - t2,
        };
        Ok(Prediction {
            bbox,
            score: d.score,
        })
    }

    fn check_maps(&self) -> Result<(), TrackerError> {
        let m = &self.maps;
        let n = self.feat_size * self.feat_size;
        if m.feat_size != self.feat_size
            || m.score.len() != n
            || m.size.len() != 2 * n
            || m.offset.len() != 2 * n
        {
            return Err(TrackerError::BadMaps(format!(
                "maps of side {} with {}/{}/{} score/size/offset values, expected side {} ({n}/{}/{})",
                m.feat_size,
                m.score.len(),
                m.size.len(),
                m.offset.len(),
                self.feat_size,
                2 * n,
                2 * n
            )));
        }
        let finite = |v: &[f32]| v.iter().all(|x| x.is_finite());
        if !(finite(&m.score) && finite(&m.size) && finite(&m.offset)) {
            return Err(TrackerError::BadMaps(
                "NaN or infinite values in the head maps".into(),
            ));
        }
        Ok(())
    }

    /// The current box (`None` before [`Tracker::initialize`]).
    pub fn state(&self) -> Option<[f64; 4]> {
        self.state
    }

    /// Replaces the current box: the next search region is centred on it
    /// (re-detection, or replaying a reference trajectory frame by frame).
    pub fn set_state(&mut self, bbox: [f64; 4]) -> Result<(), TrackerError> {
        if self.state.is_none() {
            return Err(TrackerError::NotInitialized);
        }
        self.state = Some(bbox);
        // A search crop cut around the old box is stale.
        self.pending = None;
        Ok(())
    }

    /// Intermediate values of the last successful [`Tracker::track`].
    pub fn last_step(&self) -> Option<&StepDetails> {
        self.last.as_ref()
    }

    /// Timing of the last successful [`Tracker::track`].
    pub fn last_timing(&self) -> StepTiming {
        self.timing
    }

    /// The parameters.
    pub fn params(&self) -> &TrackerParams {
        &self.params
    }

    /// The Hann window (row-major, `feat_size^2`).
    pub fn window(&self) -> &[f32] {
        &self.window
    }

    /// The network.
    pub fn network(&self) -> &N {
        &self.network
    }

    /// The network, mutably.
    pub fn network_mut(&mut self) -> &mut N {
        &mut self.network
    }

    /// Gives the network back.
    pub fn into_network(self) -> N {
        self.network
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::FrameBuf;
    use crate::network::ModelConfig;

    /// A network whose score peaks at a fixed cell with a fixed box.
    struct Fixed {
        cfg: ModelConfig,
        cell: usize,
        calls: usize,
        nan: bool,
        /// The score at `cell` (0.1 everywhere else).
        peak: f32,
    }

    impl TrackingNetwork for Fixed {
        fn config(&self) -> &ModelConfig {
            &self.cfg
        }
        fn forward(
            &mut self,
            t: &[f32],
            s: &[f32],
            out: &mut HeadMaps,
        ) -> Result<(), NetworkError> {
            assert_eq!(t.len(), 3 * 128 * 128);
            assert_eq!(s.len(), 3 * 256 * 256);
            self.calls += 1;
            *out = HeadMaps::zeros(16);
            out.score.iter_mut().for_each(|v| *v = 0.1);
            out.score[self.cell] = if self.nan { f32::NAN } else { self.peak };
            out.size[self.cell] = 0.25;
            out.size[256 + self.cell] = 0.125;
            Ok(())
        }
    }

    fn net(cell: usize) -> Fixed {
        Fixed {
            cfg: ModelConfig::ortrack_deit(),
            cell,
            calls: 0,
            nan: false,
            peak: 0.9,
        }
    }

    #[test]
    fn a_centred_peak_keeps_the_target_centre() {
        let f = FrameBuf::filled(320, 240, [90, 120, 150]).unwrap();
        // Cell (8, 8) with zero offset is the crop centre (128 px).
        let mut t = Tracker::new(net(8 * 16 + 8), TrackerParams::default()).unwrap();
        assert!(matches!(
            t.track(&f.view()),
            Err(TrackerError::NotInitialized)
        ));
        t.initialize(&f.view(), [140.0, 100.0, 40.0, 40.0]).unwrap();
        let p = t.track(&f.view()).unwrap();
        // crop_sz = 160, resize factor 1.6: size 0.25 * 256 / 1.6 = 40 px.
        let want = [140.0, 110.0, 40.0, 20.0];
        for (g, w) in p.bbox.iter().zip(want) {
            // 256 / 1.6 is not exact in float32/float64: a few ulps of 100 px.
            assert!((g - w).abs() < 1e-9, "{:?}", p.bbox);
        }
        assert_eq!(p.score, 0.9 * t.window()[8 * 16 + 8]);
        assert_eq!(t.network().calls, 1);
        let d = t.last_step().unwrap();
        assert_eq!(d.cell, 136);
        assert_eq!(d.search_geometry.crop_size, 160);
    }

    /// `track` is `crop_search` then `predict`; a crop is predicted from once, and
    /// initialising or setting the state drops a crop cut around the old box.
    #[test]
    fn crop_search_then_predict_is_track() {
        let f = FrameBuf::filled(320, 240, [90, 120, 150]).unwrap();
        let (mut a, mut b) = (
            Tracker::new(net(5 * 16 + 11), TrackerParams::default()).unwrap(),
            Tracker::new(net(5 * 16 + 11), TrackerParams::default()).unwrap(),
        );
        assert!(matches!(
            b.crop_search(&f.view()),
            Err(TrackerError::NotInitialized)
        ));
        assert!(matches!(b.predict(), Err(TrackerError::NoSearchCrop)));
        for t in [&mut a, &mut b] {
            t.initialize(&f.view(), [140.0, 100.0, 40.0, 40.0]).unwrap();
        }
        for _ in 0..3 {
            let want = a.track(&f.view()).unwrap();
            b.crop_search(&f.view()).unwrap();
            assert_eq!(b.predict().unwrap(), want);
            assert_eq!(b.state(), a.state());
            assert!(matches!(b.predict(), Err(TrackerError::NoSearchCrop)));
        }
        assert_eq!(b.network().calls, 3);
        b.crop_search(&f.view()).unwrap();
        b.set_state([100.0, 100.0, 20.0, 20.0]).unwrap();
        assert!(matches!(b.predict(), Err(TrackerError::NoSearchCrop)));
        b.crop_search(&f.view()).unwrap();
        b.initialize(&f.view(), [140.0, 100.0, 40.0, 40.0]).unwrap();
        assert!(matches!(b.predict(), Err(TrackerError::NoSearchCrop)));
        assert_eq!(b.network().calls, 3);
    }

    #[test]
    fn bad_input_is_an_error_not_a_panic() {
        let f = FrameBuf::filled(320, 240, [0, 0, 0]).unwrap();
        let mut t = Tracker::new(
            Box::new(net(0)) as Box<dyn TrackingNetwork>,
            TrackerParams::default(),
        )
        .unwrap();
        for b in [
            [f64::NAN, 0.0, 10.0, 10.0],
            [10.0, 10.0, 0.0, 10.0],
            [400.0, 10.0, 10.0, 10.0],
            [-20.0, 10.0, 10.0, 10.0],
        ] {
            assert!(t.initialize(&f.view(), b).is_err(), "{b:?}");
        }
        t.initialize(&f.view(), [10.0, 10.0, 30.0, 30.0]).unwrap();
        let other = FrameBuf::filled(321, 240, [0, 0, 0]).unwrap();
        assert!(matches!(
            t.track(&other.view()),
            Err(TrackerError::FrameSize { .. })
        ));
        // The corner peak pulls the box to the frame corner; clip keeps it inside.
        let p = t.track(&f.view()).unwrap();
        assert!(p.bbox[0] >= 0.0 && p.bbox[1] >= 0.0 && p.bbox[2] >= 10.0);

        let mut n = net(3);
        n.nan = true;
        let mut t = Tracker::new(n, TrackerParams::default()).unwrap();
        t.initialize(&f.view(), [10.0, 10.0, 30.0, 30.0]).unwrap();
        assert!(matches!(t.track(&f.view()), Err(TrackerError::BadMaps(_))));
        assert_eq!(t.state(), Some([10.0, 10.0, 30.0, 30.0]));

        let bad = TrackerParams {
            search_factor: 0.0,
            ..TrackerParams::default()
        };
        assert!(Tracker::new(net(0), bad).is_err());
        for bad in [
            TrackerParams {
                hold_below: 1.5,
                ..TrackerParams::default()
            },
            TrackerParams {
                keep_size_below: f32::NAN,
                ..TrackerParams::default()
            },
            TrackerParams {
                max_size_step: 0.5,
                ..TrackerParams::default()
            },
        ] {
            let e = Tracker::new(net(0), bad).unwrap_err().to_string();
            assert!(e.starts_with("tracker parameters: "), "{e}");
        }
    }

    /// One step from the box `[140, 100, 40, 40]` with the peak (score
    /// `peak` > 0.12 before the window, so that it beats the 0.1 elsewhere) at
    /// cell (8, 10): the decoded box is centred 20 px right of the previous
    /// centre and is 40 x 20 px.
    fn step(params: TrackerParams, peak: f32) -> (Prediction, [f64; 4]) {
        let f = FrameBuf::filled(320, 240, [90, 120, 150]).unwrap();
        let mut n = net(8 * 16 + 10);
        n.peak = peak;
        let mut t = Tracker::new(n, params).unwrap();
        t.initialize(&f.view(), [140.0, 100.0, 40.0, 40.0]).unwrap();
        let p = t.track(&f.view()).unwrap();
        assert_eq!(Some(p.bbox), t.state());
        (p, t.last_step().unwrap().box_before_clip_xywh)
    }

    fn close(a: [f64; 4], b: [f64; 4]) -> bool {
        a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-9)
    }

    #[test]
    fn the_guards_are_off_by_default() {
        assert!(TrackerParams::default().is_reference());
        let (p, decoded) = step(TrackerParams::default(), 0.15);
        // Off: even a confidence below 0.15 moves the box (clip_box leaves it).
        assert!(p.score < 0.15);
        assert!(close(p.bbox, decoded), "{:?} vs {decoded:?}", p.bbox);
        assert!(close(p.bbox, [160.0, 110.0, 40.0, 20.0]), "{:?}", p.bbox);
    }

    #[test]
    fn a_low_confidence_holds_the_state() {
        let params = TrackerParams {
            hold_below: 0.3,
            ..TrackerParams::default()
        };
        assert!(!params.is_reference());
        let (p, _) = step(params, 0.25);
        assert!(p.score < 0.3);
        assert_eq!(p.bbox, [140.0, 100.0, 40.0, 40.0]);
        let (p, decoded) = step(params, 0.9);
        assert!(p.score >= 0.3);
        assert!(close(p.bbox, decoded), "{:?}", p.bbox);
    }

    #[test]
    fn a_middling_confidence_moves_the_centre_and_keeps_the_size() {
        let params = TrackerParams {
            hold_below: 0.1,
            keep_size_below: 0.5,
            ..TrackerParams::default()
        };
        let (p, _) = step(params, 0.4);
        assert!((0.1..0.5).contains(&p.score), "{}", p.score);
        // Centre (180, 120) of the decoded box, size of the previous one.
        assert!(close(p.bbox, [160.0, 100.0, 40.0, 40.0]), "{:?}", p.bbox);
    }

    #[test]
    fn the_size_step_is_capped() {
        let params = TrackerParams {
            max_size_step: 1.25,
            ..TrackerParams::default()
        };
        let (p, _) = step(params, 0.9);
        // Height 40 -> 20 is capped at 40 / 1.25 = 32; width 40 -> 40 is free.
        assert!(close(p.bbox, [160.0, 104.0, 40.0, 32.0]), "{:?}", p.bbox);
    }
}
