//! Differentiable building blocks on candle.
//!
//! Every op here has a backward pass: `candle_nn::LayerNorm` (its contiguous fast path)
//! and `candle_nn::ops::softmax_last_dim` have none and silently cut the autograd
//! graph, so layer norm and softmax are written from elementary tensor ops.

use candle_core::{DType, Module, Result, Tensor, Var, D};
use candle_nn::{Init, VarBuilder};
use rand::{Rng, RngCore};

/// Std of the truncated-normal init timm uses for ViT linear layers (we use a plain
/// normal: only relevant when a layer is not loaded from ImageNet weights).
const LINEAR_INIT_STD: f64 = 0.02;

/// Differentiable softmax over the last dimension (the max is subtracted for
/// stability and detached: softmax is invariant to it, so no gradient is lost).
pub fn softmax_last_dim(x: &Tensor) -> Result<Tensor> {
    let m = x.max_keepdim(D::Minus1)?.detach();
    let e = x.broadcast_sub(&m)?.exp()?;
    let s = e.sum_keepdim(D::Minus1)?;
    e.broadcast_div(&s)
}

/// `Linear(in, out, bias)` with PyTorch's `weight [out, in]` layout, on inputs of any rank.
#[derive(Debug, Clone)]
pub struct Linear {
    weight: Tensor,
    bias: Option<Tensor>,
}

impl Linear {
    /// Loads `weight` and `bias` under `vb`.
    pub fn new(vb: VarBuilder, in_dim: usize, out_dim: usize) -> Result<Self> {
        Self::with_init_std(vb, in_dim, out_dim, LINEAR_INIT_STD)
    }

    /// As [`Linear::new`], initialising a fresh weight with standard deviation `std`.
    pub fn with_init_std(vb: VarBuilder, in_dim: usize, out_dim: usize, std: f64) -> Result<Self> {
        let mut l = Self::no_bias(vb.clone(), in_dim, out_dim, std)?;
        l.bias = Some(vb.get_with_hints(out_dim, "bias", Init::Const(0.0))?);
        Ok(l)
    }

    /// `Linear(in, out, bias=False)`: loads `weight` only.
    pub fn no_bias(vb: VarBuilder, in_dim: usize, out_dim: usize, std: f64) -> Result<Self> {
        let weight = vb.get_with_hints(
            (out_dim, in_dim),
            "weight",
            Init::Randn {
                mean: 0.0,
                stdev: std,
            },
        )?;
        Ok(Self { weight, bias: None })
    }

    /// `x W^T + bias` with an explicit bias `[out]` (EVA-02's assembled qkv bias).
    pub fn forward_with_bias(&self, x: &Tensor, bias: &Tensor) -> Result<Tensor> {
        let y = self.forward(x)?;
        y.broadcast_add(bias)
    }
}

impl Module for Linear {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let dims = x.dims();
        let in_dim = dims[dims.len() - 1];
        let rows = x.elem_count() / in_dim;
        let mut y = x.reshape((rows, in_dim))?.matmul(&self.weight.t()?)?;
        if let Some(b) = &self.bias {
            y = y.broadcast_add(b)?;
        }
        let mut out_shape = dims.to_vec();
        *out_shape.last_mut().expect("rank >= 1") = self.weight.dim(0)?;
        y.reshape(out_shape)
    }
}

/// Layer normalisation over the last dimension (biased variance, as PyTorch), built
/// from differentiable ops.
#[derive(Debug, Clone)]
pub struct LayerNorm {
    weight: Tensor,
    bias: Tensor,
    eps: f64,
}

impl LayerNorm {
    /// Loads `weight` and `bias` (init 1 and 0) under `vb`.
    pub fn new(vb: VarBuilder, dim: usize, eps: f64) -> Result<Self> {
        let weight = vb.get_with_hints(dim, "weight", Init::Const(1.0))?;
        let bias = vb.get_with_hints(dim, "bias", Init::Const(0.0))?;
        Ok(Self { weight, bias, eps })
    }
}

impl Module for LayerNorm {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let mean = x.mean_keepdim(D::Minus1)?;
        let xc = x.broadcast_sub(&mean)?;
        let var = xc.sqr()?.mean_keepdim(D::Minus1)?;
        let inv = (var + self.eps)?.sqrt()?.recip()?;
        xc.broadcast_mul(&inv)?
            .broadcast_mul(&self.weight)?
            .broadcast_add(&self.bias)
    }
}

/// `Conv2d(in, out, k, stride 1, padding k / 2, bias)`, PyTorch weight layout
/// `[out, in, k, k]`; Xavier-uniform init like the reference center head.
#[derive(Debug, Clone)]
pub struct Conv2d {
    weight: Tensor,
    bias: Tensor,
    padding: usize,
}

impl Conv2d {
    /// Loads `weight` and `bias` under `vb`.
    pub fn new(vb: VarBuilder, in_ch: usize, out_ch: usize, k: usize) -> Result<Self> {
        let fan_in = (in_ch * k * k) as f64;
        let fan_out = (out_ch * k * k) as f64;
        let a = (6.0 / (fan_in + fan_out)).sqrt();
        let weight = vb.get_with_hints(
            (out_ch, in_ch, k, k),
            "weight",
            Init::Uniform { lo: -a, up: a },
        )?;
        // PyTorch's default conv bias init: U(-1/sqrt(fan_in), 1/sqrt(fan_in)).
        let b = 1.0 / fan_in.sqrt();
        let bias = vb.get_with_hints(out_ch, "bias", Init::Uniform { lo: -b, up: b })?;
        Ok(Self {
            weight,
            bias,
            padding: k / 2,
        })
    }
}

impl Module for Conv2d {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let c = self.bias.dim(0)?;
        x.conv2d(&self.weight, self.padding, 1, 1, 1)?
            .broadcast_add(&self.bias.reshape((1, c, 1, 1))?)
    }
}

/// BatchNorm2d (eps 1e-5, momentum 0.1). In training mode it normalises with the batch
/// statistics (differentiably) and updates the running statistics; in eval mode it uses
/// the running statistics. The running statistics are [`Var`]s that never receive a
/// gradient; with a `VarMap`-backed builder they are the map's own variables (so they are
/// saved with it), with a tensor-backed builder they are private copies.
#[derive(Debug, Clone)]
pub struct BatchNorm2d {
    weight: Tensor,
    bias: Tensor,
    running_mean: Var,
    running_var: Var,
    eps: f64,
    momentum: f64,
}

impl BatchNorm2d {
    /// Loads `weight`, `bias`, `running_mean`, `running_var` under `vb`.
    pub fn new(vb: VarBuilder, ch: usize) -> Result<Self> {
        let weight = vb.get_with_hints(ch, "weight", Init::Const(1.0))?;
        let bias = vb.get_with_hints(ch, "bias", Init::Const(0.0))?;
        let rm = vb.get_with_hints(ch, "running_mean", Init::Const(0.0))?;
        let rv = vb.get_with_hints(ch, "running_var", Init::Const(1.0))?;
        Ok(Self {
            weight,
            bias,
            running_mean: Var::from_tensor(&rm)?,
            running_var: Var::from_tensor(&rv)?,
            eps: 1e-5,
            momentum: 0.1,
        })
    }

    /// Normalises `x` `[B, C, H, W]`; `train` selects batch statistics and updates
    /// the running ones.
    pub fn forward_t(&self, x: &Tensor, train: bool) -> Result<Tensor> {
        let c = self.weight.dim(0)?;
        let shape = (1, c, 1, 1);
        let (mean, var) = if train {
            let (b, _, h, w) = x.dims4()?;
            let n = b * h * w;
            let mean = x.mean_keepdim(0)?.mean_keepdim(2)?.mean_keepdim(3)?;
            let var = x
                .broadcast_sub(&mean)?
                .sqr()?
                .mean_keepdim(0)?
                .mean_keepdim(2)?
                .mean_keepdim(3)?;
            // Running statistics: unbiased variance, as PyTorch.
            let m = self.momentum;
            let unbias = if n > 1 {
                n as f64 / (n - 1) as f64
            } else {
                1.0
            };
            let bm = mean.detach().reshape(c)?;
            let bv = (var.detach().reshape(c)? * unbias)?;
            let rm = ((self.running_mean.as_tensor().detach() * (1.0 - m))? + (bm * m)?)?;
            let rv = ((self.running_var.as_tensor().detach() * (1.0 - m))? + (bv * m)?)?;
            self.running_mean.set(&rm)?;
            self.running_var.set(&rv)?;
            (mean, var)
        } else {
            (
                self.running_mean.as_tensor().detach().reshape(shape)?,
                self.running_var.as_tensor().detach().reshape(shape)?,
            )
        };
        let inv = (var + self.eps)?.sqrt()?.recip()?;
        x.broadcast_sub(&mean)?
            .broadcast_mul(&inv)?
            .broadcast_mul(&self.weight.reshape(shape)?)?
            .broadcast_add(&self.bias.reshape(shape)?)
    }
}

/// Stochastic depth: zeroes the residual branch `x` `[B, ...]` per sample with
/// probability `rate` and scales the kept samples by `1 / (1 - rate)` (timm's `DropPath`).
pub fn drop_path(x: &Tensor, rate: f64, rng: &mut dyn RngCore) -> Result<Tensor> {
    if rate <= 0.0 {
        return Ok(x.clone());
    }
    let keep = 1.0 - rate;
    let b = x.dim(0)?;
    let mask: Vec<f32> = (0..b)
        .map(|_| {
            if rng.random::<f64>() < keep {
                (1.0 / keep) as f32
            } else {
                0.0
            }
        })
        .collect();
    let mut shape = vec![1usize; x.rank()];
    shape[0] = b;
    let mask = Tensor::from_vec(mask, shape, x.device())?.to_dtype(x.dtype())?;
    x.broadcast_mul(&mask)
}

/// Whether `dtype` is a float type the model runs in.
pub(crate) fn check_float(dtype: DType) -> Result<()> {
    match dtype {
        DType::F32 | DType::F64 | DType::F16 | DType::BF16 => Ok(()),
        other => candle_core::bail!("the model needs a float dtype, got {other:?}"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    #[test]
    fn softmax_matches_candle_and_has_a_gradient() {
        let dev = Device::Cpu;
        let v =
            Var::from_tensor(&Tensor::new(&[[1.0f32, 2.0, -3.0], [0.5, 0.5, 9.0]], &dev).unwrap())
                .unwrap();
        let ours = softmax_last_dim(v.as_tensor()).unwrap();
        let theirs = candle_nn::ops::softmax_last_dim(v.as_tensor()).unwrap();
        let d = (ours.clone() - theirs)
            .unwrap()
            .abs()
            .unwrap()
            .max_all()
            .unwrap()
            .to_scalar::<f32>()
            .unwrap();
        assert!(d < 1e-7, "{d}"); // same formula in f32: a few ulp at most
                                  // d/dx of sum(softmax * w) is non-zero for a non-constant w.
        let w = Tensor::new(&[[1.0f32, 0.0, 2.0], [3.0, 1.0, 0.0]], &dev).unwrap();
        let g = ours.mul(&w).unwrap().sum_all().unwrap().backward().unwrap();
        let gx = g.get(v.as_tensor()).expect("gradient reaches the input");
        assert!(
            gx.abs()
                .unwrap()
                .sum_all()
                .unwrap()
                .to_scalar::<f32>()
                .unwrap()
                > 0.0
        );
    }

    #[test]
    fn layer_norm_matches_candle() {
        let dev = Device::Cpu;
        let x = Tensor::randn(0f32, 1.0, (4, 7, 16), &dev).unwrap();
        let ln = LayerNorm {
            weight: Tensor::ones(16, DType::F32, &dev).unwrap(),
            bias: Tensor::zeros(16, DType::F32, &dev).unwrap(),
            eps: 1e-6,
        };
        let ours = ln.forward(&x).unwrap();
        let theirs = candle_nn::ops::layer_norm(
            &x,
            &Tensor::ones(16, DType::F32, &dev).unwrap(),
            &Tensor::zeros(16, DType::F32, &dev).unwrap(),
            1e-6,
        )
        .unwrap();
        let d = (ours - theirs)
            .unwrap()
            .abs()
            .unwrap()
            .max_all()
            .unwrap()
            .to_scalar::<f32>()
            .unwrap();
        assert!(d < 1e-5, "{d}"); // unit-variance data: f32 rounding of two formulas
    }

    #[test]
    fn batch_norm_train_updates_running_stats() {
        let dev = Device::Cpu;
        let vm = candle_nn::VarMap::new();
        let vb = VarBuilder::from_varmap(&vm, DType::F32, &dev);
        let bn = BatchNorm2d::new(vb, 2).unwrap();
        // Channel 0 all 2.0, channel 1 values 0..8 (mean 3.5, unbiased var 6.0).
        let mut data = vec![2.0f32; 8];
        data.extend((0..8).map(|i| i as f32));
        let x = Tensor::from_vec(data, (1, 2, 2, 4), &dev).unwrap();
        let y = bn.forward_t(&x, true).unwrap();
        let rm = vm.data().lock().unwrap()["running_mean"]
            .as_tensor()
            .to_vec1::<f32>()
            .unwrap();
        let rv = vm.data().lock().unwrap()["running_var"]
            .as_tensor()
            .to_vec1::<f32>()
            .unwrap();
        assert_eq!(rm, vec![0.2, 0.35]);
        assert!(
            (rv[0] - 0.9).abs() < 1e-6 && (rv[1] - (0.9 + 0.6)).abs() < 1e-6,
            "{rv:?}"
        );
        let y1 = y
            .get(0)
            .unwrap()
            .get(1)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        let sd = (42.0f32 / 8.0 + 1e-5).sqrt(); // biased var 5.25 normalises
        assert!((y1[0] - (0.0 - 3.5) / sd).abs() < 1e-5);
    }
}
