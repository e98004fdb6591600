//! One-pass evaluation metrics: overlap (IoU), centre error, success and
//! precision curves, under the three protocols the field uses.
//!
//! Toolkits disagree on the same raw results because they treat frames
//! differently, not because the formulas differ much:
//!
//! | | [`Protocol::Ortrack`] | [`Protocol::PytrackingUav`] | [`Protocol::Got10k`] |
//! | --- | --- | --- | --- |
//! | reference | ORTrack/AVTrack `extract_results` (dataset keys `uav123`, `dtb70`, `uavdt`, `visdrone2018`) | pytracking/OSTrack `extract_results`, dataset `uav` | GOT-10k toolkit `ExperimentUAV123`/`ExperimentOTB` |
//! | invalid GT frame (NaN, w or h <= 0) | kept; overlap -1, centre error +Inf | kept; overlap -1, centre error -1 (a precision *hit*) | NaN frames dropped; zero-size GT kept (IoU 0) |
//! | zero-size prediction | replaced by the previous prediction | same | used as is |
//! | IoU | inclusive pixels (`x + w - 1`) | same | continuous, `+eps` in the union, clipped to [0, 1] |
//! | length mismatch | truncate / zero-pad | same | error |
//! | arithmetic | curves float32, averaged in float32 | same | float64 |
//!
//! All three replace frame 0's prediction by the ground truth. The normalised
//! centre error (both centres divided by the GT size) is -1 on invalid frames in
//! both pytracking-family protocols; GOT-10k has no normalised precision.
//!
//! Numerical contract: the pytracking-family functions reproduce the reference's
//! float32 curves bit for bit (counts `k as f32 / n as f32`), and the reductions
//! follow the reference order; GOT-10k values follow numpy's float64 order
//! (pairwise summation for the 21-point mean). See `tests/analyze_fixture.rs`.

use serde::Serialize;

/// A box `[x, y, w, h]` in pixels, `x, y` the top-left corner (as stored in
/// annotation and result files; no 0/1-based conversion is applied).
pub type BBox = [f64; 4];

/// Number of points of the success curve (overlap thresholds 0, 0.05, ..., 1).
pub const SUCCESS_POINTS: usize = 21;
/// Number of points of the precision curves (0..=50 px, or 0..=0.5 normalised).
pub const PRECISION_POINTS: usize = 51;
/// Index of the 20 px (or 0.2 normalised) threshold on a precision curve.
pub const PRECISION_INDEX: usize = 20;
/// Index of the 0.5 overlap threshold on the success curve (OP50).
pub const OP50_INDEX: usize = 10;
/// Index of the 0.75 overlap threshold on the success curve (OP75).
pub const OP75_INDEX: usize = 15;

/// Which toolkit's conventions to follow.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Protocol {
    /// The ORTrack/AVTrack analysis code: invalid GT frames get overlap -1
    /// and centre error +Inf (never a precision hit).
    Ortrack,
    /// pytracking's `uav` dataset tag: invalid GT frames get overlap -1 and
    /// centre error -1 (always a precision hit).
    PytrackingUav,
    /// The GOT-10k toolkit's UAV123/OTB experiment: NaN frames dropped,
    /// continuous IoU, float64.
    Got10k,
}

impl Protocol {
    /// All protocols, in the order the CLI lists them.
    pub const ALL: [Protocol; 3] = [Protocol::Ortrack, Protocol::PytrackingUav, Protocol::Got10k];

    /// The name used on the command line and in JSON.
    pub fn name(self) -> &'static str {
        match self {
            Protocol::Ortrack => "ortrack",
            Protocol::PytrackingUav => "pytracking-uav",
            Protocol::Got10k => "got10k",
        }
    }

    /// Whether the protocol computes its curves in float32 (the pytracking family).
    pub fn is_float32(self) -> bool {
        !matches!(self, Protocol::Got10k)
    }
}

impl std::fmt::Display for Protocol {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Protocol {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Protocol::ALL
            .into_iter()
            .find(|p| p.name().eq_ignore_ascii_case(s))
            .ok_or_else(|| {
                format!("unknown protocol '{s}': expected one of ortrack, pytracking-uav, got10k")
            })
    }
}

/// Why a sequence could not be scored.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MetricsError {
    /// The ground truth has no frames.
    #[error("the ground truth has no frames")]
    EmptyGroundTruth,
    /// A prediction is NaN or has a negative size (pytracking raises here too).
    #[error("invalid prediction on frame {frame} (1-based): {bbox:?} (NaN or negative size)")]
    InvalidPrediction {
        /// 1-based frame number.
        frame: usize,
        /// The offending box.
        bbox: BBox,
    },
    /// GOT-10k requires as many result boxes as GT frames.
    #[error("{predictions} result boxes for {ground_truth} ground-truth frames (the got10k protocol needs equal lengths)")]
    LengthMismatch {
        /// Number of result boxes.
        predictions: usize,
        /// Number of GT frames.
        ground_truth: usize,
    },
    /// No GT frame is annotated (all NaN) under got10k.
    #[error("no frame of the ground truth is annotated")]
    NoValidFrames,
}

/// The overlap thresholds of pytracking's success curve, exactly as
/// `torch.arange(0.0, 1.05, 0.05, dtype=float64)` produces them on CPU (its
/// vectorised kernel rounds differently from `i * 0.05`: 0.6500000000000001,
/// 0.7500000000000001, ...). An IoU equal to a threshold fails, so the last
/// bit matters on knife-edge sequences.
pub const PYTRACKING_OVERLAP_THRESHOLDS: [f64; SUCCESS_POINTS] = [
    0.0,
    0.05,
    0.1,
    0.15000000000000002,
    0.2,
    0.25,
    0.30000000000000004,
    0.35000000000000003,
    0.4,
    0.45,
    0.5,
    0.55,
    0.6000000000000001,
    0.6500000000000001,
    0.7000000000000001,
    0.7500000000000001,
    0.8,
    0.8500000000000001,
    0.9,
    0.9500000000000001,
    1.0,
];

/// The overlap thresholds of the GOT-10k toolkit, `np.linspace(0, 1, 21)`:
/// `i * 0.05` in float64, the last one set to exactly 1.0.
pub fn linspace_overlap_thresholds() -> [f64; SUCCESS_POINTS] {
    std::array::from_fn(|i| {
        if i == SUCCESS_POINTS - 1 {
            1.0
        } else {
            i as f64 * 0.05
        }
    })
}

/// The overlap thresholds `protocol` compares IoUs with.
pub fn overlap_thresholds(protocol: Protocol) -> [f64; SUCCESS_POINTS] {
    match protocol {
        Protocol::Ortrack | Protocol::PytrackingUav => PYTRACKING_OVERLAP_THRESHOLDS,
        Protocol::Got10k => linspace_overlap_thresholds(),
    }
}

/// The centre-error thresholds in pixels: 0, 1, ..., 50.
pub fn center_thresholds() -> [f64; PRECISION_POINTS] {
    std::array::from_fn(|i| i as f64)
}

/// The normalised centre-error thresholds: `i / 100`, i = 0..=50.
pub fn norm_center_thresholds() -> [f64; PRECISION_POINTS] {
    std::array::from_fn(|i| i as f64 / 100.0)
}

/// Whether a GT box annotates a visible target (w > 0 and h > 0; NaN is not).
pub fn is_valid_gt(b: &BBox) -> bool {
    b[2] > 0.0 && b[3] > 0.0
}

/// IoU with inclusive pixel coordinates (pytracking's `calc_iou_overlap`):
/// `br = min(x + w - 1)`, `size = (br - tl + 1).clamp(0)`.
pub fn iou_inclusive(pred: &BBox, gt: &BBox) -> f64 {
    let tlx = pred[0].max(gt[0]);
    let tly = pred[1].max(gt[1]);
    let brx = (pred[0] + pred[2] - 1.0).min(gt[0] + gt[2] - 1.0);
    let bry = (pred[1] + pred[3] - 1.0).min(gt[1] + gt[3] - 1.0);
    let sw = (brx - tlx + 1.0).max(0.0);
    let sh = (bry - tly + 1.0).max(0.0);
    let inter = sw * sh;
    let union = pred[2] * pred[3] + gt[2] * gt[3] - inter;
    inter / union
}

/// IoU of the GOT-10k toolkit (`rect_iou`): continuous intersection,
/// `inter / (union + eps)` clipped to [0, 1].
pub fn iou_got10k(pred: &BBox, gt: &BBox) -> f64 {
    let x1 = pred[0].max(gt[0]);
    let y1 = pred[1].max(gt[1]);
    let x2 = (pred[0] + pred[2]).min(gt[0] + gt[2]);
    let y2 = (pred[1] + pred[3]).min(gt[1] + gt[3]);
    let w = (x2 - x1).max(0.0);
    let h = (y2 - y1).max(0.0);
    let inter = w * h;
    let union = pred[2] * pred[3] + gt[2] * gt[3] - inter;
    (inter / (union + f64::EPSILON)).clamp(0.0, 1.0)
}

/// Box centre `x + 0.5 * (w - 1)` (the inclusive-pixel convention of both toolkits).
pub fn center(b: &BBox) -> [f64; 2] {
    [b[0] + 0.5 * (b[2] - 1.0), b[1] + 0.5 * (b[3] - 1.0)]
}

/// Euclidean distance between the centres of `pred` and `gt`, in pixels.
pub fn center_error(pred: &BBox, gt: &BBox) -> f64 {
    let p = center(pred);
    let g = center(gt);
    let dx = p[0] - g[0];
    let dy = p[1] - g[1];
    (dx * dx + dy * dy).sqrt()
}

/// Centre error after dividing both centres by the GT size (pytracking's
/// normalised error; precision at 0.2 is "NormPrec").
pub fn norm_center_error(pred: &BBox, gt: &BBox) -> f64 {
    let p = center(pred);
    let g = center(gt);
    let dx = p[0] / gt[2] - g[0] / gt[2];
    let dy = p[1] / gt[3] - g[1] / gt[3];
    (dx * dx + dy * dy).sqrt()
}

/// Per-frame errors of one sequence, after the protocol's frame handling.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameErrors {
    /// Overlap per frame (-1 on invalid frames in the pytracking family).
    pub overlap: Vec<f64>,
    /// Centre error in pixels per frame.
    pub center: Vec<f64>,
    /// Normalised centre error per frame (absent under got10k).
    pub norm_center: Option<Vec<f64>>,
    /// Denominator of the curves (all frames, or the valid ones under got10k).
    pub length: usize,
}

/// Per-frame errors of `pred` against `gt` under `protocol` (see the module
/// table for what each protocol does with invalid frames and lengths).
pub fn frame_errors(
    gt: &[BBox],
    pred: &[BBox],
    protocol: Protocol,
) -> Result<FrameErrors, MetricsError> {
    if gt.is_empty() {
        return Err(MetricsError::EmptyGroundTruth);
    }
    match protocol {
        Protocol::Ortrack | Protocol::PytrackingUav => Ok(pytracking_errors(gt, pred, protocol)?),
        Protocol::Got10k => got10k_errors(gt, pred),
    }
}

fn pytracking_errors(
    gt: &[BBox],
    pred: &[BBox],
    protocol: Protocol,
) -> Result<FrameErrors, MetricsError> {
    let mut pred = pred.to_vec();
    if let Some((i, b)) = pred
        .iter()
        .enumerate()
        .find(|(_, b)| b.iter().any(|v| v.is_nan()) || b[2] < 0.0 || b[3] < 0.0)
    {
        return Err(MetricsError::InvalidPrediction {
            frame: i + 1,
            bbox: *b,
        });
    }
    // Zero-size predictions take the previous frame's box (chained), except
    // where the GT is NaN; done before the lengths are reconciled, as in the
    // reference, so zero padding is never replaced.
    for i in 1..pred.len() {
        let gt_nan = gt.get(i).is_some_and(|g| g.iter().any(|v| v.is_nan()));
        if (pred[i][2] == 0.0 || pred[i][3] == 0.0) && !gt_nan {
            pred[i] = pred[i - 1];
        }
    }
    pred.resize(gt.len(), [0.0; 4]);
    pred[0] = gt[0];
    let invalid_center = match protocol {
        Protocol::PytrackingUav => -1.0,
        _ => f64::INFINITY,
    };
    let mut overlap = Vec::with_capacity(gt.len());
    let mut center = Vec::with_capacity(gt.len());
    let mut norm = Vec::with_capacity(gt.len());
    for (p, g) in pred.iter().zip(gt) {
        if is_valid_gt(g) {
            overlap.push(iou_inclusive(p, g));
            center.push(center_error(p, g));
            norm.push(norm_center_error(p, g));
        } else {
            overlap.push(-1.0);
            center.push(invalid_center);
            norm.push(-1.0);
        }
    }
    Ok(FrameErrors {
        overlap,
        center,
        norm_center: Some(norm),
        length: gt.len(),
    })
}

fn got10k_errors(gt: &[BBox], pred: &[BBox]) -> Result<FrameErrors, MetricsError> {
    if pred.len() != gt.len() {
        return Err(MetricsError::LengthMismatch {
            predictions: pred.len(),
            ground_truth: gt.len(),
        });
    }
    let mut pred = pred.to_vec();
    pred[0] = gt[0];
    let mut overlap = Vec::new();
    let mut center = Vec::new();
    for (p, g) in pred.iter().zip(gt) {
        if g.iter().any(|v| v.is_nan()) {
            continue;
        }
        overlap.push(iou_got10k(p, g));
        center.push(center_error(p, g));
    }
    if overlap.is_empty() {
        return Err(MetricsError::NoValidFrames);
    }
    let length = overlap.len();
    Ok(FrameErrors {
        overlap,
        center,
        norm_center: None,
        length,
    })
}

/// Number of frames with overlap strictly above each threshold (an IoU equal
/// to the threshold fails).
pub fn success_counts(overlap: &[f64], thresholds: &[f64]) -> Vec<u32> {
    thresholds
        .iter()
        .map(|&t| overlap.iter().filter(|&&o| o > t).count() as u32)
        .collect()
}

/// Number of frames with error at most each threshold (`<=`, so an error
/// equal to the threshold is a hit).
pub fn precision_counts(errors: &[f64], thresholds: &[f64]) -> Vec<u32> {
    thresholds
        .iter()
        .map(|&t| errors.iter().filter(|&&e| e <= t).count() as u32)
        .collect()
}

/// The curves of one sequence, as fractions of its length.
///
/// Under the pytracking-family protocols every value is a float32 (stored
/// widened to f64, exactly); under got10k they are float64.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SequenceCurves {
    /// Success curve (21 points over overlap thresholds 0..1).
    pub success: Vec<f64>,
    /// Precision curve (51 points over 0..50 px).
    pub precision: Vec<f64>,
    /// Normalised precision curve (51 points over 0..0.5), absent under got10k.
    pub norm_precision: Option<Vec<f64>>,
}

/// The curves of one sequence: counts over thresholds divided by the length,
/// in float32 for the pytracking family (`count.float() / seq_length`) and in
/// float64 for got10k.
pub fn sequence_curves(errors: &FrameErrors, protocol: Protocol) -> SequenceCurves {
    let n = errors.length;
    let frac = |k: u32| -> f64 {
        if protocol.is_float32() {
            (k as f32 / n as f32) as f64
        } else {
            k as f64 / n as f64
        }
    };
    let success = success_counts(&errors.overlap, &overlap_thresholds(protocol))
        .into_iter()
        .map(frac)
        .collect();
    let precision = precision_counts(&errors.center, &center_thresholds())
        .into_iter()
        .map(frac)
        .collect();
    let norm_precision = errors.norm_center.as_ref().map(|e| {
        precision_counts(e, &norm_center_thresholds())
            .into_iter()
            .map(frac)
            .collect()
    });
    SequenceCurves {
        success,
        precision,
        norm_precision,
    }
}

/// The summary figures of a set of sequences (or of one), in percent.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Scores {
    /// Area under the success curve (its mean over the 21 thresholds): "Succ.".
    pub auc: f64,
    /// Precision at 20 px: "Prec.".
    pub precision: f64,
    /// Normalised precision at 0.2 (null under got10k).
    pub norm_precision: Option<f64>,
    /// Overlap precision at 0.5 (success rate).
    pub op50: f64,
    /// Overlap precision at 0.75.
    pub op75: f64,
    /// Frames per second (mean of 1 / frame time), when times are known.
    pub fps: Option<f64>,
    /// Success curve in percent.
    pub success_curve: Vec<f64>,
    /// Precision curve in percent.
    pub precision_curve: Vec<f64>,
    /// Normalised precision curve in percent (null under got10k).
    pub norm_precision_curve: Option<Vec<f64>>,
}

/// Mean curve of several sequences: in float32, summed in sequence order and
/// divided by the count, as `tensor.mean(0)`; in float64 likewise (numpy's
/// reduction over the first axis).
fn mean_curve(curves: &[&[f64]], f32_math: bool) -> Vec<f64> {
    let len = curves[0].len();
    (0..len)
        .map(|i| {
            if f32_math {
                let s = curves.iter().fold(0.0f32, |a, c| a + c[i] as f32);
                (s / curves.len() as f32) as f64
            } else {
                let mut s = curves[0][i];
                for c in &curves[1..] {
                    s += c[i];
                }
                s / curves.len() as f64
            }
        })
        .collect()
}

/// torch's float32 mean over a short contiguous row (`curve.mean(-1)`).
///
/// torch's CPU sum accumulates a row shorter than its vector block with four
/// interleaved partial sums (element `i` goes to accumulator `i % 4`), which it
/// then adds pairwise; `mean` divides the float32 sum by the length.
pub fn mean_f32_torch(v: &[f32]) -> f32 {
    let mut acc = [0.0f32; 4];
    for (i, x) in v.iter().enumerate() {
        acc[i % 4] += x;
    }
    ((acc[0] + acc[1]) + (acc[2] + acc[3])) / v.len() as f32
}

/// numpy's float64 mean of a contiguous 1-D array (pairwise summation:
/// eight interleaved partial sums for blocks of 8, combined as a tree, then
/// the tail added in order), for arrays of up to 128 values.
pub fn mean_f64_numpy(v: &[f64]) -> f64 {
    let n = v.len();
    let s = if n < 8 {
        v.iter().fold(0.0, |a, x| a + x)
    } else {
        let mut r = [0.0f64; 8];
        r.copy_from_slice(&v[..8]);
        let mut i = 8;
        while i + 8 <= n {
            for j in 0..8 {
                r[j] += v[i + j];
            }
            i += 8;
        }
        let mut s = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]));
        while i < n {
            s += v[i];
            i += 1;
        }
        s
    };
    s / n as f64
}

/// Scores of a set of sequences under `protocol`: the per-sequence curves are
/// averaged (dataset scores are never frame-weighted), then AUC, Prec@20,
/// NormPrec@0.2, OP50 and OP75 are read off the mean curves.
///
/// `fps` is the list of per-sequence speeds; the set's speed is their mean
/// over the sequences that have one.
pub fn scores(curves: &[&SequenceCurves], fps: &[Option<f64>], protocol: Protocol) -> Scores {
    assert!(!curves.is_empty(), "scores of an empty set of sequences");
    let f32_math = protocol.is_float32();
    let succ: Vec<&[f64]> = curves.iter().map(|c| c.success.as_slice()).collect();
    let prec: Vec<&[f64]> = curves.iter().map(|c| c.precision.as_slice()).collect();
    let success = mean_curve(&succ, f32_math);
    let precision = mean_curve(&prec, f32_math);
    let norm = if curves.iter().all(|c| c.norm_precision.is_some()) {
        let n: Vec<&[f64]> = curves
            .iter()
            .map(|c| c.norm_precision.as_deref().unwrap_or(&[]))
            .collect();
        Some(mean_curve(&n, f32_math))
    } else {
        None
    };
    let (success_curve, precision_curve, norm_precision_curve, auc);
    if f32_math {
        // pytracking: `curve.mean(0) * 100.0` in float32, then `.mean(-1)`.
        let pct = |c: &[f64]| -> Vec<f32> { c.iter().map(|&x| x as f32 * 100.0f32).collect() };
        let s = pct(&success);
        auc = if protocol == Protocol::Ortrack {
            // ORTrack/AVTrack's report takes the mean of the fraction curve
            // and scales the score afterwards.
            let frac: Vec<f32> = success.iter().map(|&x| x as f32).collect();
            (mean_f32_torch(&frac) * 100.0f32) as f64
        } else {
            mean_f32_torch(&s) as f64
        };
        success_curve = s.iter().map(|&x| x as f64).collect::<Vec<_>>();
        precision_curve = pct(&precision)
            .iter()
            .map(|&x| x as f64)
            .collect::<Vec<_>>();
        norm_precision_curve = norm
            .as_ref()
            .map(|n| pct(n).iter().map(|&x| x as f64).collect::<Vec<_>>());
    } else {
        auc = mean_f64_numpy(&success) * 100.0;
        success_curve = success.iter().map(|x| x * 100.0).collect::<Vec<_>>();
        precision_curve = precision.iter().map(|x| x * 100.0).collect::<Vec<_>>();
        norm_precision_curve = None;
    }
    let known: Vec<f64> = fps.iter().flatten().copied().collect();
    let fps = (!known.is_empty()).then(|| known.iter().sum::<f64>() / known.len() as f64);
    Scores {
        auc,
        precision: precision_curve[PRECISION_INDEX],
        norm_precision: norm_precision_curve.as_ref().map(|c| c[PRECISION_INDEX]),
        op50: success_curve[OP50_INDEX],
        op75: success_curve[OP75_INDEX],
        fps,
        success_curve,
        precision_curve,
        norm_precision_curve,
    }
}

/// Tracking speed of one sequence from its per-frame times in seconds: the
/// mean of `1 / t` over frames with `t > 0` (as the GOT-10k toolkit and
/// pytracking's reports compute it). `None` when no frame has a positive time.
/// The times of a time file are 0 or at least a nanosecond
/// ([`super::results::read_times`]), so the figure read from one is finite.
pub fn sequence_fps(times: &[f64]) -> Option<f64> {
    let pos: Vec<f64> = times.iter().copied().filter(|&t| t > 0.0).collect();
    (!pos.is_empty()).then(|| pos.iter().map(|t| 1.0 / t).sum::<f64>() / pos.len() as f64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn thresholds_match_torch_arange_and_numpy_linspace() {
        let t = linspace_overlap_thresholds();
        // np.linspace(0, 1, 21) values (i * 0.05, endpoint exact).
        assert_eq!(t[3], 0.15000000000000002);
        assert_eq!(t[13], 0.65);
        assert_eq!(t[20], 1.0);
        assert_eq!(
            overlap_thresholds(Protocol::Ortrack)[13],
            0.6500000000000001
        );
        assert_eq!(norm_center_thresholds()[7], 0.07);
    }

    #[test]
    fn iou_conventions() {
        let a = [10.0, 10.0, 20.0, 10.0];
        // Inclusive-pixel IoU reduces to the continuous one for the same boxes.
        assert_eq!(iou_inclusive(&a, &a), 1.0);
        let b = [20.0, 10.0, 20.0, 10.0];
        assert!((iou_inclusive(&a, &b) - 100.0 / 300.0).abs() < 1e-15); // one rounding per op
        assert!((iou_got10k(&a, &b) - 100.0 / 300.0).abs() < 1e-15);
        // Zero-size GT: got10k gives IoU 0, not NaN.
        assert_eq!(iou_got10k(&a, &[0.0; 4]), 0.0);
        assert_eq!(iou_got10k(&[0.0; 4], &[0.0; 4]), 0.0);
    }

    #[test]
    fn invalid_frames_under_each_protocol() {
        let gt = [
            [0.0, 0.0, 10.0, 10.0],
            [f64::NAN; 4],
            [0.0, 0.0, 0.0, 0.0],
            [0.0, 0.0, 10.0, 10.0],
        ];
        let pred = [[0.0, 0.0, 10.0, 10.0]; 4];
        let o = frame_errors(&gt, &pred, Protocol::Ortrack).unwrap();
        assert_eq!(o.overlap, vec![1.0, -1.0, -1.0, 1.0]);
        assert_eq!(o.center[1], f64::INFINITY);
        assert_eq!(o.norm_center.as_ref().unwrap()[1], -1.0);
        assert_eq!(o.length, 4);
        let p = frame_errors(&gt, &pred, Protocol::PytrackingUav).unwrap();
        assert_eq!(p.center, vec![0.0, -1.0, -1.0, 0.0]);
        let g = frame_errors(&gt, &pred, Protocol::Got10k).unwrap();
        // NaN frame dropped, zero-size GT kept with IoU 0.
        assert_eq!(g.length, 3);
        assert_eq!(g.overlap, vec![1.0, 0.0, 1.0]);
        let c = sequence_curves(&p, Protocol::PytrackingUav);
        assert_eq!(c.precision[0], 1.0); // the invalid frames are precision hits
        let c = sequence_curves(&o, Protocol::Ortrack);
        assert_eq!(c.precision[50], 0.5); // ... and misses under ortrack
        assert_eq!(c.success[0], 0.5);
    }

    #[test]
    fn zero_size_predictions_take_previous_and_lengths_reconcile() {
        let gt = [[0.0, 0.0, 10.0, 10.0]; 4];
        let pred = [
            [0.0, 0.0, 10.0, 10.0],
            [2.0, 0.0, 10.0, 10.0],
            [5.0, 5.0, 0.0, 3.0],
        ];
        let e = frame_errors(&gt, &pred, Protocol::PytrackingUav).unwrap();
        // Frame 2 took frame 1's box; frame 3 is zero padding (IoU 0, not replaced).
        assert_eq!(e.overlap[2], e.overlap[1]);
        assert_eq!(e.overlap[3], 0.0);
        let long = [[0.0, 0.0, 10.0, 10.0]; 6];
        assert_eq!(
            frame_errors(&gt, &long, Protocol::Ortrack).unwrap().length,
            4
        );
        assert!(matches!(
            frame_errors(&gt, &long, Protocol::Got10k),
            Err(MetricsError::LengthMismatch {
                predictions: 6,
                ground_truth: 4
            })
        ));
        let bad = [[0.0, 0.0, 10.0, 10.0], [0.0, 0.0, -1.0, 2.0]];
        assert!(matches!(
            frame_errors(&gt, &bad, Protocol::Ortrack),
            Err(MetricsError::InvalidPrediction { frame: 2, .. })
        ));
    }

    #[test]
    fn success_is_strict_and_precision_inclusive() {
        let e = FrameErrors {
            overlap: vec![0.5, 0.5000001],
            center: vec![20.0, 20.5],
            norm_center: None,
            length: 2,
        };
        let c = sequence_curves(&e, Protocol::Got10k);
        assert_eq!(c.success[OP50_INDEX], 0.5);
        assert_eq!(c.precision[PRECISION_INDEX], 0.5);
        assert_eq!(c.precision[21], 1.0);
    }

    #[test]
    fn numpy_pairwise_mean_order() {
        let v: Vec<f64> = (0..21).map(|i| 0.1 * i as f64).collect();
        let mut r = [0.0; 8];
        for j in 0..8 {
            r[j] = v[j] + v[j + 8];
        }
        let mut s = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]));
        for x in &v[16..] {
            s += x;
        }
        assert_eq!(mean_f64_numpy(&v), s / 21.0);
        assert_eq!(mean_f64_numpy(&[1.0, 2.0]), 1.5);
    }

    #[test]
    fn fps_ignores_non_positive_times() {
        assert_eq!(sequence_fps(&[0.0, 0.01, 0.02]), Some((100.0 + 50.0) / 2.0));
        assert_eq!(sequence_fps(&[0.0]), None);
    }
}
