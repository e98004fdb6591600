//! The center head (docs/spec.md, section 2): three convolutional branches (score, offset,
//! size) on the search tokens, and box decoding.

use candle_core::{Module, Result, Tensor};
use candle_nn::VarBuilder;

use super::layers::{BatchNorm2d, Conv2d};
use super::ModelConfig;
use crate::network::argmax_first;
use crate::network::schema::{branch_out_channels, HEAD_BRANCHES};

/// Lower clamp of the score and size maps (upper: `1 - SIGMOID_CLAMP`).
pub const SIGMOID_CLAMP: f64 = 1e-4;

/// One branch: 4 x [Conv3x3 + BatchNorm2d + ReLU], then Conv1x1.
#[derive(Debug, Clone)]
struct Branch {
    stages: Vec<(Conv2d, BatchNorm2d)>,
    out: Conv2d,
}

impl Branch {
    fn new(vb: &VarBuilder, cfg: &ModelConfig, name: &str) -> Result<Self> {
        let mut cin = cfg.embed_dim;
        let mut stages = Vec::new();
        for (j, cout) in cfg.head_widths().into_iter().enumerate() {
            let vbj = vb.pp(format!("conv{}_{name}", j + 1));
            stages.push((
                Conv2d::new(vbj.pp("0"), cin, cout, 3)?,
                BatchNorm2d::new(vbj.pp("1"), cout)?,
            ));
            cin = cout;
        }
        let out = Conv2d::new(
            vb.pp(format!("conv5_{name}")),
            cin,
            branch_out_channels(name),
            1,
        )?;
        Ok(Self { stages, out })
    }

    fn forward(&self, x: &Tensor, train: bool) -> Result<Tensor> {
        let mut h = x.clone();
        for (conv, bn) in &self.stages {
            h = bn.forward_t(&conv.forward(&h)?, train)?.relu()?;
        }
        self.out.forward(&h)
    }
}

/// The head's outputs as tensors.
#[derive(Debug, Clone)]
pub struct HeadOutput {
    /// `clamp(sigmoid, 1e-4, 1 - 1e-4)` score, `[B, 1, F, F]`.
    pub score_map: Tensor,
    /// `clamp(sigmoid, 1e-4, 1 - 1e-4)` size (w, h), `[B, 2, F, F]`.
    pub size_map: Tensor,
    /// Raw offset (x, y) in cells, `[B, 2, F, F]`.
    pub offset_map: Tensor,
}

/// The center head (`box_head.*` keys).
#[derive(Debug, Clone)]
pub struct CenterHead {
    ctr: Branch,
    offset: Branch,
    size: Branch,
    feat_size: usize,
}

impl CenterHead {
    /// Loads the head under `vb` (the `box_head` prefix already applied).
    pub fn new(vb: VarBuilder, cfg: &ModelConfig) -> Result<Self> {
        let [ctr, offset, size] = HEAD_BRANCHES;
        Ok(Self {
            ctr: Branch::new(&vb, cfg, ctr)?,
            offset: Branch::new(&vb, cfg, offset)?,
            size: Branch::new(&vb, cfg, size)?,
            feat_size: cfg.search_feat_size(),
        })
    }

    /// Runs the head on the search tokens `[B, F*F, D]`; `train` puts BatchNorm in
    /// training mode.
    pub fn forward(&self, search_tokens: &Tensor, train: bool) -> Result<HeadOutput> {
        let (b, n, d) = search_tokens.dims3()?;
        let f = self.feat_size;
        if n != f * f {
            candle_core::bail!("center head: {n} search tokens, expected {f}x{f}");
        }
        let x = search_tokens
            .transpose(1, 2)?
            .contiguous()?
            .reshape((b, d, f, f))?;
        let lo = SIGMOID_CLAMP;
        let hi = 1.0 - SIGMOID_CLAMP;
        let score = candle_nn::ops::sigmoid(&self.ctr.forward(&x, train)?)?.clamp(lo, hi)?;
        let size = candle_nn::ops::sigmoid(&self.size.forward(&x, train)?)?.clamp(lo, hi)?;
        let offset = self.offset.forward(&x, train)?;
        Ok(HeadOutput {
            score_map: score,
            size_map: size,
            offset_map: offset,
        })
    }
}

/// Batched, differentiable box decoding on tensors: `score [B,1,F,F]`, `size`/`offset`
/// `[B,2,F,F]` -> `pred_boxes [B,4]` (cx, cy, w, h). The argmax is taken on `score`
/// (first maximum); size and offset are gathered there, so gradients reach them.
pub fn decode_boxes(score: &Tensor, size: &Tensor, offset: &Tensor) -> Result<Tensor> {
    let (b, _, fh, fw) = score.dims4()?;
    let n = fh * fw;
    let flat = score.flatten_from(1)?.to_dtype(candle_core::DType::F32)?;
    let rows: Vec<Vec<f32>> = flat.to_vec2()?;
    let idx: Vec<u32> = rows.iter().map(|r| argmax_first(r) as u32).collect();
    let colrow: Vec<f32> = idx
        .iter()
        .flat_map(|&k| [(k as usize % fw) as f32, (k as usize / fw) as f32])
        .collect();
    let dev = score.device();
    let gidx = Tensor::from_vec(
        idx.iter().flat_map(|&k| [k, k]).collect::<Vec<u32>>(),
        (b, 2, 1),
        dev,
    )?;
    let off = offset
        .reshape((b, 2, n))?
        .gather(&gidx, 2)?
        .reshape((b, 2))?;
    let sz = size.reshape((b, 2, n))?.gather(&gidx, 2)?.reshape((b, 2))?;
    let colrow = Tensor::from_vec(colrow, (b, 2), dev)?.to_dtype(offset.dtype())?;
    let centre = ((colrow + off)? / fw as f64)?;
    Tensor::cat(&[&centre, &sz], 1)
}
