//! Initialisation of a network before training (docs/spec.md, sections 3 and 5).
//!
//! - [`init_fresh`]: every parameter from a seeded generator with the reference's
//!   initialisers (candle's own draw from an unseeded generator, which would make
//!   runs irreproducible): the box head's convolutions Xavier-uniform with
//!   PyTorch's default conv biases, BatchNorm weight 1 / bias 0, linear layers
//!   timm-style truncated normal (std 0.02) with zero bias, LayerNorm 1 / 0,
//!   `pos_embed_z/x` zero;
//! - [`load_imagenet`]: patch embedding, the first `depth` blocks and the final
//!   norm from a DeiT-tiny ImageNet checkpoint (keys without the `backbone.`
//!   prefix), optionally `pos_embed_z/x` resized from its `pos_embed`
//!   ([`resize_pos_embed`], bicubic as `F.interpolate`);
//! - [`load_from_network`]: the same names from another network's weights (a
//!   student from its teacher's first blocks).

use candle_core::{Tensor, Var};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

use crate::checkpoint::{WeightTensor, Weights};

/// Errors of initialisation.
#[derive(Debug, thiserror::Error)]
pub enum InitError {
    /// The weight file lacks a key or has it with another shape.
    #[error("{source_file}: {message}")]
    Weights {
        /// The file.
        source_file: String,
        /// What is wrong (names the key and both shapes).
        message: String,
    },
    /// A tensor operation failed.
    #[error("initialising `{name}`: {source}")]
    Candle {
        /// The parameter.
        name: String,
        /// The underlying error.
        #[source]
        source: candle_core::Error,
    },
}

fn set(var: &Var, name: &str, data: Vec<f32>) -> Result<(), InitError> {
    let t = Tensor::from_vec(data, var.shape(), var.device())
        .and_then(|t| t.to_dtype(var.dtype()))
        .map_err(|source| InitError::Candle {
            name: name.to_string(),
            source,
        })?;
    var.set(&t).map_err(|source| InitError::Candle {
        name: name.to_string(),
        source,
    })
}

/// Draws every parameter afresh from `seed` (see the module documentation).
/// BatchNorm running statistics are reset to mean 0 / variance 1.
pub fn init_fresh(vars: &[(String, Var)], seed: u64) -> Result<(), InitError> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let trunc = Normal::new(0.0f64, 0.02).expect("valid normal");
    for (name, var) in vars {
        let dims = var.dims().to_vec();
        let n = var.elem_count();
        let is_head = name.starts_with("box_head.");
        let data: Vec<f32> = if name.ends_with("running_var") {
            vec![1.0; n]
        } else if name.ends_with("running_mean") || name.contains("pos_embed") {
            vec![0.0; n]
        } else if is_head && dims.len() == 4 && name.ends_with("weight") {
            // Xavier-uniform: bound sqrt(6 / (fan_in + fan_out)).
            let rf: usize = dims[2..].iter().product();
            let bound = (6.0 / ((dims[1] * rf + dims[0] * rf) as f64)).sqrt();
            (0..n)
                .map(|_| rng.random_range(-bound..bound) as f32)
                .collect()
        } else if is_head && name.ends_with("bias") && conv_fan_in(vars, name).is_some() {
            // PyTorch's default Conv2d bias: U(-1/sqrt(fan_in), 1/sqrt(fan_in)).
            let bound = 1.0 / (conv_fan_in(vars, name).unwrap_or(1) as f64).sqrt();
            (0..n)
                .map(|_| rng.random_range(-bound..bound) as f32)
                .collect()
        } else if dims.len() == 1 && name.ends_with("weight") {
            vec![1.0; n] // LayerNorm / BatchNorm scale
        } else if dims.len() == 1 {
            vec![0.0; n] // biases, norm shifts
        } else {
            // Linear and patch-embedding weights: truncated normal at +-2 std.
            (0..n)
                .map(|_| loop {
                    let v = trunc.sample(&mut rng);
                    if v.abs() <= 0.04 {
                        break v as f32;
                    }
                })
                .collect()
        };
        set(var, name, data)?;
    }
    Ok(())
}

/// Fan-in of the convolution whose bias is `bias_name`, if it is one.
fn conv_fan_in(vars: &[(String, Var)], bias_name: &str) -> Option<usize> {
    let w = format!("{}weight", bias_name.strip_suffix("bias")?);
    let (_, v) = vars.iter().find(|(n, _)| *n == w)?;
    let d = v.dims();
    (d.len() == 4).then(|| d[1] * d[2] * d[3])
}

/// How `pos_embed_z/x` start.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PosEmbedInit {
    /// Zero, learned from scratch (the reference ORTrack code).
    Zero,
    /// Bicubic resize of the ImageNet `pos_embed` (OSTrack's `finetune_track`).
    ImageNet,
}

/// Loads the backbone from an ImageNet ViT/DeiT state dict (`patch_embed.*`,
/// `blocks.{i}.*` for the model's blocks, `norm.*`) into the `backbone.*` variables.
/// Returns the number of tensors copied. Keys the network does not have (the
/// classifier, deeper blocks, `cls_token`) are ignored.
pub fn load_imagenet(
    vars: &[(String, Var)],
    weights: &Weights,
    pos: PosEmbedInit,
) -> Result<usize, InitError> {
    let mut copied = 0;
    for (name, var) in vars {
        let Some(key) = name.strip_prefix("backbone.") else {
            continue;
        };
        if key == "pos_embed_z" || key == "pos_embed_x" {
            if pos == PosEmbedInit::ImageNet {
                let src = require(weights, "pos_embed", None)?;
                let d = var.dims();
                let side = ((d[1] as f64).sqrt()) as usize;
                let data = resize_pos_embed(src, side).map_err(|message| InitError::Weights {
                    source_file: weights.source().to_string(),
                    message,
                })?;
                set(var, name, data)?;
                copied += 1;
            }
            continue;
        }
        if !(key.starts_with("patch_embed.")
            || key.starts_with("blocks.")
            || key.starts_with("norm."))
        {
            continue;
        }
        let t = require(weights, key, Some(var.dims()))?;
        set(var, name, t.data.clone())?;
        copied += 1;
    }
    Ok(copied)
}

/// Copies every variable whose name is in `weights` with the same shape (a student
/// from its teacher: the first blocks, patch embedding, norm, head). Variables the
/// file lacks keep their value; returns how many were copied.
pub fn load_from_network(vars: &[(String, Var)], weights: &Weights) -> Result<usize, InitError> {
    let mut copied = 0;
    for (name, var) in vars {
        if let Some(t) = weights.get(name) {
            if t.shape != var.dims() {
                return Err(InitError::Weights {
                    source_file: weights.source().to_string(),
                    message: format!(
                        "`{name}` has shape {:?} there, the network {:?}",
                        t.shape,
                        var.dims()
                    ),
                });
            }
            set(var, name, t.data.clone())?;
            copied += 1;
        }
    }
    Ok(copied)
}

fn require<'a>(
    weights: &'a Weights,
    key: &str,
    shape: Option<&[usize]>,
) -> Result<&'a WeightTensor, InitError> {
    let t = weights.get(key).ok_or_else(|| InitError::Weights {
        source_file: weights.source().to_string(),
        message: format!("ImageNet checkpoint has no `{key}`"),
    })?;
    if let Some(s) = shape {
        if t.shape != s {
            return Err(InitError::Weights {
                source_file: weights.source().to_string(),
                message: format!("`{key}` has shape {:?}, the network needs {:?}", t.shape, s),
            });
        }
    }
    Ok(t)
}

/// Cubic convolution kernel with A = -0.75 (PyTorch's bicubic).
fn cubic(x: f64) -> f64 {
    const A: f64 = -0.75;
    let x = x.abs();
    if x <= 1.0 {
        ((A + 2.0) * x - (A + 3.0)) * x * x + 1.0
    } else if x < 2.0 {
        ((A * x - 5.0 * A) * x + 8.0 * A) * x - 4.0 * A
    } else {
        0.0
    }
}

/// 1-D bicubic resampling matrix `out x in` (align_corners False, taps clamped).
fn bicubic_matrix(n_in: usize, n_out: usize) -> Vec<f64> {
    let mut m = vec![0.0; n_out * n_in];
    let scale = n_in as f64 / n_out as f64;
    for o in 0..n_out {
        let src = (o as f64 + 0.5) * scale - 0.5;
        let i0 = src.floor();
        let t = src - i0;
        for k in -1i64..=2 {
            let w = cubic(t - k as f64);
            let i = (i0 as i64 + k).clamp(0, n_in as i64 - 1) as usize;
            m[o * n_in + i] += w;
        }
    }
    m
}

/// `pos_embed` `[1, 1 + s*s, D]` (class entry first) to a `side x side` grid,
/// `[1, side*side, D]` flattened row-major: bicubic as `F.interpolate(mode='bicubic',
/// align_corners=False)`, computed in f64.
pub fn resize_pos_embed(pos_embed: &WeightTensor, side: usize) -> Result<Vec<f32>, String> {
    let s = &pos_embed.shape;
    if s.len() != 3 || s[0] != 1 {
        return Err(format!(
            "`pos_embed` has shape {s:?}, expected [1, 1 + n*n, D]"
        ));
    }
    let d = s[2];
    let grid = s[1] - 1;
    let n = (grid as f64).sqrt().round() as usize;
    if n * n != grid {
        return Err(format!(
            "`pos_embed` has {} grid entries, not a square",
            grid
        ));
    }
    let m = bicubic_matrix(n, side);
    let src = &pos_embed.data[d..]; // drop the class entry
                                    // rows: tmp[o_r][c][ch] = sum_r m[o_r][r] src[r][c][ch]
    let mut tmp = vec![0.0f64; side * n * d];
    for or in 0..side {
        for r in 0..n {
            let w = m[or * n + r];
            if w == 0.0 {
                continue;
            }
            for c in 0..n {
                for ch in 0..d {
                    tmp[(or * n + c) * d + ch] += w * src[(r * n + c) * d + ch] as f64;
                }
            }
        }
    }
    let mut out = vec![0.0f32; side * side * d];
    for or in 0..side {
        for oc in 0..side {
            for c in 0..n {
                let w = m[oc * n + c];
                if w == 0.0 {
                    continue;
                }
                for ch in 0..d {
                    out[(or * side + oc) * d + ch] += (w * tmp[(or * n + c) * d + ch]) as f32;
                }
            }
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Device};

    fn deit() -> Option<Weights> {
        let dir = ortrack_testing::full_fixtures("train::init::tests")?;
        Some(Weights::load(dir.join("checkpoints/deit_tiny_patch16_224_random.pth")).unwrap())
    }

    #[test]
    fn pos_embed_resize_matches_finetune_track() {
        let Some(dir) = ortrack_testing::full_fixtures("train::init::tests") else {
            return;
        };
        let want = Weights::load(dir.join("checkpoints/deit_pos_embed.safetensors")).unwrap();
        let Some(w) = deit() else { return };
        for (key, side) in [("pos_embed_z", 8), ("pos_embed_x", 16)] {
            let got = resize_pos_embed(w.get("pos_embed").unwrap(), side).unwrap();
            let exp = &want.get(key).unwrap().data;
            assert_eq!(got.len(), exp.len());
            let err = got
                .iter()
                .zip(exp)
                .map(|(a, b)| (a - b).abs())
                .fold(0f32, f32::max);
            // 1e-6 absolute: the fixtures README's tolerance for these tensors.
            assert!(err <= 1e-6, "{key}: max error {err}");
        }
    }

    fn var(shape: &[usize]) -> Var {
        Var::zeros(shape, DType::F32, &Device::Cpu).unwrap()
    }

    #[test]
    fn imagenet_init_copies_the_backbone_and_only_the_model_blocks() {
        let Some(w) = deit() else { return };
        let vars = vec![
            (
                "backbone.patch_embed.proj.weight".to_string(),
                var(&[192, 3, 16, 16]),
            ),
            (
                "backbone.blocks.5.attn.qkv.weight".to_string(),
                var(&[576, 192]),
            ),
            ("backbone.norm.bias".to_string(), var(&[192])),
            ("backbone.pos_embed_z".to_string(), var(&[1, 64, 192])),
            ("box_head.conv5_ctr.weight".to_string(), var(&[1, 32, 1, 1])),
        ];
        assert_eq!(load_imagenet(&vars, &w, PosEmbedInit::Zero).unwrap(), 3);
        let got: Vec<f32> = vars[1].1.flatten_all().unwrap().to_vec1().unwrap();
        assert_eq!(got, w.get("blocks.5.attn.qkv.weight").unwrap().data);
        let z: Vec<f32> = vars[3].1.flatten_all().unwrap().to_vec1().unwrap();
        assert!(
            z.iter().all(|&v| v == 0.0),
            "pos_embed_z stays zero by default"
        );
        assert_eq!(load_imagenet(&vars, &w, PosEmbedInit::ImageNet).unwrap(), 4);
        // A wrongly shaped network names the key and both shapes.
        let bad = vec![("backbone.norm.bias".to_string(), var(&[64]))];
        let e = load_imagenet(&bad, &w, PosEmbedInit::Zero)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("norm.bias") && e.contains("[192]") && e.contains("[64]"),
            "{e}"
        );
    }

    #[test]
    fn fresh_init_is_seeded_and_follows_the_reference_initialisers() {
        let mk = || {
            vec![
                (
                    "box_head.conv1_ctr.0.weight".to_string(),
                    var(&[16, 8, 3, 3]),
                ),
                ("box_head.conv1_ctr.0.bias".to_string(), var(&[16])),
                ("box_head.conv1_ctr.1.weight".to_string(), var(&[16])),
                ("box_head.conv1_ctr.1.running_var".to_string(), var(&[16])),
                (
                    "backbone.blocks.0.mlp.fc1.weight".to_string(),
                    var(&[32, 8]),
                ),
                ("backbone.pos_embed_x".to_string(), var(&[1, 4, 8])),
            ]
        };
        let (a, b) = (mk(), mk());
        init_fresh(&a, 3).unwrap();
        init_fresh(&b, 3).unwrap();
        let v = |x: &Var| -> Vec<f32> { x.flatten_all().unwrap().to_vec1().unwrap() };
        for i in 0..a.len() {
            assert_eq!(v(&a[i].1), v(&b[i].1), "{} is seeded", a[i].0);
        }
        let bound = (6.0f32 / (8.0 * 9.0 + 16.0 * 9.0)).sqrt();
        assert!(v(&a[0].1).iter().all(|x| x.abs() <= bound));
        assert!(v(&a[0].1).iter().any(|x| x.abs() > bound / 2.0));
        assert!(v(&a[2].1).iter().all(|&x| x == 1.0));
        assert!(v(&a[3].1).iter().all(|&x| x == 1.0));
        assert!(v(&a[4].1).iter().all(|x| x.abs() <= 0.04));
        assert!(v(&a[5].1).iter().all(|&x| x == 0.0));
    }
}
