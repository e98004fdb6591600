//! Training losses on candle tensors, all differentiable (docs/spec.md, section 5).
//!
//! - the prediction loss of the OSTrack actor: `L_pred = L_focal + 2 L_giou + 5 L_l1`
//!   ([`prediction_loss`]), with the CornerNet focal loss on the score map
//!   ([`focal_loss`]), the generalised IoU loss ([`giou_loss`]) and the L1 loss on
//!   `(x1, y1, x2, y2)` boxes ([`l1_loss`]), the ground truth clamped to `[0, 1]` for
//!   the last two only (fixtures README quirk 14);
//! - the occlusion-robust representation loss [`OrrLoss`] of the teacher;
//! - the adaptive feature-based knowledge distillation loss [`Afkd`] of the student.
//!
//! Every function works on any candle device and keeps the autograd graph, so the
//! returned scalars can be `backward()`-ed directly.

use candle_core::{DType, Result, Tensor, D};

/// `(cx, cy, w, h)` to `(x1, y1, x2, y2)` over the last dimension (size 4).
pub fn box_cxcywh_to_xyxy(boxes: &Tensor) -> Result<Tensor> {
    let cx = boxes.narrow(D::Minus1, 0, 1)?;
    let cy = boxes.narrow(D::Minus1, 1, 1)?;
    let hw = (boxes.narrow(D::Minus1, 2, 1)? * 0.5)?;
    let hh = (boxes.narrow(D::Minus1, 3, 1)? * 0.5)?;
    Tensor::cat(
        &[(&cx - &hw)?, (&cy - &hh)?, (&cx + &hw)?, (&cy + &hh)?],
        D::Minus1,
    )
}

/// `(x, y, w, h)` (top-left corner and size) to `(x1, y1, x2, y2)` over the last dimension.
pub fn box_xywh_to_xyxy(boxes: &Tensor) -> Result<Tensor> {
    let xy = boxes.narrow(D::Minus1, 0, 2)?;
    let wh = boxes.narrow(D::Minus1, 2, 2)?;
    Tensor::cat(&[xy.clone(), (xy + wh)?], D::Minus1)
}

/// Element-wise generalised IoU of two `[N, 4]` xyxy box sets.
///
/// Returns `(giou, iou)`, both `[N]`, or `None` when a box is degenerate
/// (`x2 < x1`, `y2 < y1` or NaN): the reference asserts on that and its actor turns
/// the failure into a zero loss (quirk 14), which [`giou_loss`] reproduces.
pub fn generalized_box_iou(boxes1: &Tensor, boxes2: &Tensor) -> Result<Option<(Tensor, Tensor)>> {
    if !boxes_are_ordered(boxes1)? || !boxes_are_ordered(boxes2)? {
        return Ok(None);
    }
    let (lo1, hi1) = (boxes1.narrow(1, 0, 2)?, boxes1.narrow(1, 2, 2)?);
    let (lo2, hi2) = (boxes2.narrow(1, 0, 2)?, boxes2.narrow(1, 2, 2)?);
    let area1 = box_area(boxes1)?;
    let area2 = box_area(boxes2)?;
    let inter_wh = (hi1.minimum(&hi2)? - lo1.maximum(&lo2)?)?.maximum(0.0)?;
    let inter = (inter_wh.narrow(1, 0, 1)? * inter_wh.narrow(1, 1, 1)?)?.squeeze(1)?;
    let union = ((area1 + area2)? - &inter)?;
    let iou = (&inter / &union)?;
    let hull_wh = (hi1.maximum(&hi2)? - lo1.minimum(&lo2)?)?.maximum(0.0)?;
    let hull = (hull_wh.narrow(1, 0, 1)? * hull_wh.narrow(1, 1, 1)?)?.squeeze(1)?;
    let giou = (&iou - ((&hull - &union)? / &hull)?)?;
    Ok(Some((giou, iou)))
}

fn box_area(boxes: &Tensor) -> Result<Tensor> {
    let w = (boxes.narrow(1, 2, 1)? - boxes.narrow(1, 0, 1)?)?;
    let h = (boxes.narrow(1, 3, 1)? - boxes.narrow(1, 1, 1)?)?;
    (w * h)?.squeeze(1)
}

/// The reference's `assert (boxes[:, 2:] >= boxes[:, :2]).all()`; NaN fails it.
fn boxes_are_ordered(boxes: &Tensor) -> Result<bool> {
    let ok = boxes
        .narrow(1, 2, 2)?
        .ge(&boxes.narrow(1, 0, 2)?)?
        .to_dtype(DType::F32)?
        .min_all()?
        .to_dtype(DType::F32)?
        .to_scalar::<f32>()?;
    Ok(ok == 1.0)
}

/// The generalised IoU loss of a batch of predictions.
#[derive(Debug, Clone)]
pub struct GiouLoss {
    /// `mean(1 - giou)`, a differentiable scalar (zero on degenerate boxes, quirk 14).
    pub loss: Tensor,
    /// Per-sample `1 - giou`, `[N]`, detached (the AFKD difficulty `g_i`; zeros on
    /// degenerate boxes).
    pub per_sample: Tensor,
    /// Per-sample IoU `[N]`, detached (zeros on degenerate boxes).
    pub iou: Tensor,
}

/// `giou_loss` of the reference on `[N, 4]` xyxy boxes: `mean(1 - giou)`.
pub fn giou_loss(pred_xyxy: &Tensor, gt_xyxy: &Tensor) -> Result<GiouLoss> {
    match generalized_box_iou(pred_xyxy, gt_xyxy)? {
        Some((giou, iou)) => {
            let per_sample = (1.0 - &giou)?;
            Ok(GiouLoss {
                loss: per_sample.mean_all()?,
                per_sample: per_sample.detach(),
                iou: iou.detach(),
            })
        }
        None => {
            tracing::warn!("degenerate box in the GIoU loss: loss set to 0 as the reference does");
            let n = pred_xyxy.dim(0)?;
            let zeros = Tensor::zeros(n, pred_xyxy.dtype(), pred_xyxy.device())?;
            Ok(GiouLoss {
                loss: Tensor::zeros((), pred_xyxy.dtype(), pred_xyxy.device())?,
                per_sample: zeros.clone(),
                iou: zeros,
            })
        }
    }
}

/// `F.l1_loss`: the mean absolute difference over all elements.
pub fn l1_loss(pred: &Tensor, target: &Tensor) -> Result<Tensor> {
    (pred - target)?.abs()?.mean_all()
}

/// CornerNet focal loss (alpha 2, beta 4) of a score map against a Gaussian heat map.
///
/// Positives are the pixels where the target is exactly 1.0; the sum over the
/// whole batch is divided by the number of positives, or, with no positive at all,
/// the negative part is returned unnormalised (quirk 13). `pred` is clamped below
/// at 1e-12 as in the reference. Shapes must match (e.g. `[B, 1, 16, 16]`).
pub fn focal_loss(pred: &Tensor, target: &Tensor) -> Result<Tensor> {
    const ALPHA: f64 = 2.0;
    const BETA: f64 = 4.0;
    let positive = target.eq(1.0)?.to_dtype(pred.dtype())?;
    let negative = target.lt(1.0)?.to_dtype(pred.dtype())?;
    let negative_weights = (1.0 - target)?.powf(BETA)?;
    let pred = pred.maximum(1e-12)?;
    let one_minus = (1.0 - &pred)?;
    let positive_loss = (pred.log()? * one_minus.powf(ALPHA)?)?
        .mul(&positive)?
        .sum_all()?;
    let negative_loss = (one_minus.log()? * pred.powf(ALPHA)?)?
        .mul(&negative_weights)?
        .mul(&negative)?
        .sum_all()?;
    let num_positive = positive
        .sum_all()?
        .to_dtype(DType::F64)?
        .to_scalar::<f64>()?;
    if num_positive == 0.0 {
        negative_loss.neg()
    } else {
        (positive_loss + negative_loss)? / -num_positive
    }
}

/// Weights of the three prediction-loss terms (`TRAIN.GIOU_WEIGHT`, `TRAIN.L1_WEIGHT`,
/// the focal weight 1 of the reference actor).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PredictionLossWeights {
    /// Weight of the GIoU loss (2).
    pub giou: f64,
    /// Weight of the L1 loss (5).
    pub l1: f64,
    /// Weight of the focal loss (1).
    pub focal: f64,
}

impl Default for PredictionLossWeights {
    fn default() -> Self {
        Self {
            giou: 2.0,
            l1: 5.0,
            focal: 1.0,
        }
    }
}

/// The prediction loss of one batch, its terms and the statistics the log shows.
#[derive(Debug, Clone)]
pub struct PredictionLoss {
    /// `focal * L_focal + giou * L_giou + l1 * L_l1`, differentiable.
    pub total: Tensor,
    /// `L_giou`, differentiable scalar.
    pub giou: Tensor,
    /// `L_l1`, differentiable scalar.
    pub l1: Tensor,
    /// `L_focal`, differentiable scalar.
    pub focal: Tensor,
    /// Per-sample `1 - GIoU`, `[B]`, detached (AFKD's `g_i`).
    pub per_sample_giou_loss: Tensor,
    /// Mean IoU of the batch (detached scalar).
    pub mean_iou: Tensor,
}

/// `OSTrackActor.compute_losses` for one search frame and one query.
///
/// - `pred_boxes`: `[B, 4]` or `[B, 1, 4]`, `(cx, cy, w, h)` normalised to the search crop;
/// - `score_map`: `[B, 1, H, W]`, already passed through the clamped sigmoid;
/// - `gt_xywh`: `[B, 4]` ground-truth boxes `(x, y, w, h)` normalised, not clamped;
/// - `heatmap`: the Gaussian targets, `[B, H, W]` or `[B, 1, H, W]` (built from the
///   unclamped boxes).
pub fn prediction_loss(
    pred_boxes: &Tensor,
    score_map: &Tensor,
    gt_xywh: &Tensor,
    heatmap: &Tensor,
    weights: PredictionLossWeights,
) -> Result<PredictionLoss> {
    let pred_xyxy = box_cxcywh_to_xyxy(&pred_boxes.reshape(((), 4))?)?;
    let gt_xyxy = box_xywh_to_xyxy(&gt_xywh.reshape(((), 4))?)?.clamp(0.0, 1.0)?;
    let giou = giou_loss(&pred_xyxy, &gt_xyxy)?;
    let l1 = l1_loss(&pred_xyxy, &gt_xyxy)?;
    let focal = focal_loss(score_map, &heatmap.reshape(score_map.shape())?)?;
    let total =
        (((&giou.loss * weights.giou)? + (&l1 * weights.l1)?)? + (&focal * weights.focal)?)?;
    Ok(PredictionLoss {
        total,
        mean_iou: giou.iou.mean_all()?,
        giou: giou.loss,
        l1,
        focal,
        per_sample_giou_loss: giou.per_sample,
    })
}

/// The occlusion-robust representation loss of the teacher (docs/spec.md, section 5, ORR).
///
/// `L_orr = MSE(t_Z(Z, X), stopgrad(t_Z(Z', X)))`: the mean squared difference over
/// the template tokens x channels x batch of `backbone_feat`, with the masked
/// forward detached. The training objective adds `gamma * L_orr`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OrrLoss {
    /// Weight of the term in the objective (2e-4 in the reference).
    pub gamma: f64,
}

impl Default for OrrLoss {
    fn default() -> Self {
        Self { gamma: 2e-4 }
    }
}

impl OrrLoss {
    /// `L_orr` (unweighted) from the clean and masked `backbone_feat` `[B, N, D]`,
    /// whose first `num_template_tokens` tokens are the template's.
    pub fn loss(
        &self,
        clean_feat: &Tensor,
        masked_feat: &Tensor,
        num_template_tokens: usize,
    ) -> Result<Tensor> {
        let clean = clean_feat.narrow(1, 0, num_template_tokens)?;
        let masked = masked_feat.narrow(1, 0, num_template_tokens)?.detach();
        (clean - masked)?.sqr()?.mean_all()
    }
}

/// Adaptive feature-based knowledge distillation (docs/spec.md, section 5, AFKD).
///
/// Per sample `d_i` = mean over all tokens x channels of `(teacher - student)^2` of
/// `backbone_feat`, `w_i = kd * (tau0 + rho * (g_i - mean g))` with `g_i` the student's
/// detached per-sample GIoU loss, and `L_afkd = mean_i w_i d_i`. Unlike the reference
/// code the distances keep their graph, so the term trains the student.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Afkd {
    /// Overall scale `kd` (2e-5).
    pub kd: f64,
    /// Base weight `tau0` (10).
    pub tau0: f64,
    /// Difficulty slope `rho` (10; 0 gives plain feature distillation).
    pub rho: f64,
}

impl Default for Afkd {
    fn default() -> Self {
        Self {
            kd: 2e-5,
            tau0: 10.0,
            rho: 10.0,
        }
    }
}

/// The AFKD loss of a batch and its parts.
#[derive(Debug, Clone)]
pub struct AfkdLoss {
    /// `L_afkd`, differentiable with respect to the student features.
    pub loss: Tensor,
    /// Per-sample weights `w_i`, `[B]` (constants).
    pub weights: Tensor,
    /// Per-sample distances `d_i`, `[B]` (differentiable).
    pub per_sample_mse: Tensor,
}

impl Afkd {
    /// `L_afkd` from the student's and the teacher's `backbone_feat` `[B, N, D]` and the
    /// student's per-sample GIoU loss `g` `[B]`. The teacher features and `g` are
    /// detached here whatever the caller passes.
    pub fn loss(
        &self,
        student_feat: &Tensor,
        teacher_feat: &Tensor,
        g: &Tensor,
    ) -> Result<AfkdLoss> {
        let teacher = teacher_feat.detach();
        let g = g.detach().to_dtype(student_feat.dtype())?;
        let per_sample_mse = (student_feat - teacher)?.sqr()?.flatten_from(1)?.mean(1)?;
        let centred = g.broadcast_sub(&g.mean_all()?)?;
        let weights = (((centred * self.rho)? + self.tau0)? * self.kd)?;
        let loss = (&per_sample_mse * &weights)?.mean_all()?;
        Ok(AfkdLoss {
            loss,
            weights,
            per_sample_mse,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Var};
    use std::collections::HashMap;

    fn load(path: &std::path::Path) -> HashMap<String, Tensor> {
        candle_core::safetensors::load(path, &Device::Cpu).expect("fixture safetensors")
    }

    fn values(t: &Tensor) -> Vec<f32> {
        t.flatten_all()
            .unwrap()
            .to_dtype(DType::F32)
            .unwrap()
            .to_vec1()
            .unwrap()
    }

    fn scalar(t: &Tensor) -> f64 {
        t.to_dtype(DType::F64).unwrap().to_scalar::<f64>().unwrap()
    }

    /// Relative error against a reference, with an absolute floor for values near 0.
    fn assert_close(got: &[f32], want: &[f32], rel: f32, what: &str) {
        assert_eq!(got.len(), want.len(), "{what}: length");
        let scale = want.iter().fold(0f32, |m, v| m.max(v.abs())).max(1e-30);
        for (i, (g, w)) in got.iter().zip(want).enumerate() {
            let err = (g - w).abs();
            assert!(
                err <= rel * w.abs().max(scale * 1e-3),
                "{what}[{i}]: got {g}, want {w} (err {err})"
            );
        }
    }

    fn json() -> serde_json::Value {
        let dir = ortrack_testing::fixtures();
        serde_json::from_str(&std::fs::read_to_string(dir.join("losses/losses.json")).unwrap())
            .unwrap()
    }

    #[test]
    fn prediction_loss_matches_the_reference_actor() {
        let dir = ortrack_testing::fixtures();
        let t = load(&dir.join("losses/losses.safetensors"));
        let js = json();
        for case in ["caseA", "caseB"] {
            let get = |k: &str| t[&format!("{case}.{k}")].clone();
            let gt = get("search_anno").get(0).unwrap();
            let out = prediction_loss(
                &get("pred_boxes"),
                &get("score_map"),
                &gt,
                &get("heatmap"),
                PredictionLossWeights::default(),
            )
            .unwrap();
            // Stored intermediate tensors: the conversions and the element-wise GIoU.
            let pred_xyxy =
                box_cxcywh_to_xyxy(&get("pred_boxes").reshape(((), 4)).unwrap()).unwrap();
            let gt_xyxy = box_xywh_to_xyxy(&gt).unwrap().clamp(0.0, 1.0).unwrap();
            // 1e-5 relative: the loss tolerance (f32, different summation order).
            assert_close(
                &values(&pred_xyxy),
                &values(&get("pred_xyxy")),
                1e-5,
                "pred_xyxy",
            );
            assert_close(
                &values(&gt_xyxy),
                &values(&get("gt_xyxy_clamped")),
                1e-5,
                "gt_xyxy",
            );
            let (giou, iou) = generalized_box_iou(&pred_xyxy, &gt_xyxy).unwrap().unwrap();
            assert_close(&values(&giou), &values(&get("giou")), 1e-5, "giou");
            assert_close(&values(&iou), &values(&get("iou")), 1e-5, "iou");
            let j = &js[case];
            for (name, got, key) in [
                ("giou_loss", &out.giou, "giou_loss"),
                ("l1", &out.l1, "l1_loss"),
                ("focal", &out.focal, "focal_loss"),
                ("total", &out.total, "total_loss"),
                ("mean_iou", &out.mean_iou, "mean_iou"),
            ] {
                let want = j[key].as_f64().unwrap();
                let got = scalar(got);
                // 1e-5 relative: the loss tolerance.
                assert!(
                    ((got - want) / want).abs() <= 1e-5,
                    "{case} {name}: got {got}, want {want}"
                );
            }
        }
    }

    #[test]
    fn focal_loss_without_positives_is_the_unnormalised_negative_part() {
        // caseB target 1 has no positive pixel (centre rounds to column 16).
        let dir = ortrack_testing::fixtures();
        let t = load(&dir.join("losses/losses.safetensors"));
        let pred = t["caseB.score_map"].narrow(0, 1, 1).unwrap();
        let target = t["caseB.heatmap"]
            .narrow(0, 1, 1)
            .unwrap()
            .reshape(pred.shape())
            .unwrap();
        let loss = scalar(&focal_loss(&pred, &target).unwrap());
        let p = values(&pred);
        let g = values(&target);
        assert!(g.iter().all(|&v| v < 1.0), "fixture has no positive");
        let want: f64 = p
            .iter()
            .zip(&g)
            .map(|(&p, &g)| {
                let (p, g) = (p as f64, g as f64);
                -((1.0 - p).ln() * p * p * (1.0 - g).powi(4))
            })
            .sum();
        // 1e-5 relative: f32 against an f64 sum of the same 256 terms.
        assert!(
            ((loss - want) / want).abs() < 1e-5,
            "got {loss}, want {want}"
        );
    }

    #[test]
    fn degenerate_boxes_give_a_zero_giou_loss() {
        let dev = Device::Cpu;
        let pred = Tensor::new(&[[0.5f32, 0.5, 0.4, 0.6]], &dev).unwrap();
        let gt = Tensor::new(&[[0.1f32, 0.1, 0.3, 0.3]], &dev).unwrap();
        let out = giou_loss(&pred, &gt).unwrap();
        assert_eq!(scalar(&out.loss), 0.0);
        let ok = giou_loss(&gt, &gt).unwrap();
        // identical boxes: giou 1, loss 0 up to rounding of 1 - 1.
        assert!(scalar(&ok.loss).abs() < 1e-7);
        assert!((scalar(&ok.iou.mean_all().unwrap()) - 1.0).abs() < 1e-7);
    }

    fn orr_afkd() -> Option<HashMap<String, Tensor>> {
        let dir = ortrack_testing::full_fixtures("train::losses::tests (ORR / AFKD)")?;
        Some(load(&dir.join("losses/orr_afkd_losses.safetensors")))
    }

    #[test]
    fn orr_loss_and_gradient_match_the_reference() {
        let Some(t) = orr_afkd() else { return };
        let clean = Var::from_tensor(&t["clean_feat"]).unwrap();
        let masked = Var::from_tensor(&t["masked_feat"]).unwrap();
        let loss = OrrLoss::default().loss(&clean, &masked, 64).unwrap();
        // 1e-5 relative: the loss tolerance.
        assert_close(
            &[scalar(&loss) as f32],
            &values(&t["orr_loss"]),
            1e-5,
            "orr_loss",
        );
        let grads = loss.backward().unwrap();
        let g = grads
            .get(&clean)
            .expect("gradient reaches the clean forward");
        assert_close(
            &values(g),
            &values(&t["orr_grad_clean"]),
            1e-5,
            "orr_grad_clean",
        );
        assert!(
            grads.get(&masked).is_none(),
            "the masked forward is detached"
        );
    }

    #[test]
    fn afkd_loss_and_student_gradient_match_the_reference() {
        let Some(t) = orr_afkd() else { return };
        let student = Var::from_tensor(&t["student_feat"]).unwrap();
        let teacher = Var::from_tensor(&t["teacher_feat"]).unwrap();
        let g = (1.0 - &t["giou"]).unwrap();
        let out = Afkd::default().loss(&student, &teacher, &g).unwrap();
        // 1e-5 relative: the loss tolerance.
        assert_close(
            &values(&out.weights),
            &values(&t["afkd_coef"]),
            1e-5,
            "afkd_coef",
        );
        assert_close(
            &values(&out.per_sample_mse),
            &values(&t["afkd_per_sample_mse"]),
            1e-5,
            "afkd_per_sample_mse",
        );
        assert_close(
            &[scalar(&out.loss) as f32],
            &values(&t["afkd_loss"]),
            1e-5,
            "afkd_loss",
        );
        let grads = out.loss.backward().unwrap();
        let gs = grads
            .get(&student)
            .expect("AFKD gradient reaches the student");
        assert_close(
            &values(gs),
            &values(&t["afkd_grad_student"]),
            1e-5,
            "afkd_grad_student",
        );
        assert!(grads.get(&teacher).is_none(), "the teacher is frozen");
    }

    #[test]
    fn afkd_with_rho_zero_is_plain_feature_distillation() {
        let Some(t) = orr_afkd() else { return };
        let kd = Afkd {
            rho: 0.0,
            ..Afkd::default()
        };
        let g = (1.0 - &t["giou"]).unwrap();
        let out = kd.loss(&t["student_feat"], &t["teacher_feat"], &g).unwrap();
        let mse = (&t["student_feat"] - &t["teacher_feat"])
            .unwrap()
            .sqr()
            .unwrap()
            .mean_all()
            .unwrap();
        let want = scalar(&mse) * 2e-5 * 10.0;
        // 1e-5 relative: equal-size samples make the mean of means the global mean.
        assert!(((scalar(&out.loss) - want) / want).abs() < 1e-5);
    }
}
