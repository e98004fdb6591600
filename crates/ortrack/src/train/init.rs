//! Initialisation of a network before training (docs/spec.md, sections 3 and 5).
//!
//! - [`init_fresh`]: every parameter from a seeded generator with the reference's
//!   initialisers (candle's own draw from an unseeded generator, which would make
//!   runs irreproducible): the box head's convolutions Xavier-uniform with
//!   PyTorch's default conv biases, BatchNorm weight 1 / bias 0, linear layers
//!   timm-style truncated normal (std 0.02) with zero bias, LayerNorm 1 / 0,
//!   `pos_embed_z/x` zero;
//!   EVA-02 blocks follow timm's `Eva` init: `attn.proj` / `mlp.fc2` weights of block
//!   `i` divided by `sqrt(2 (i + 1))`, `q_bias` / `v_bias` zero;
//! - [`load_imagenet`]: patch embedding, the first `depth` blocks and the final
//!   norm from a DeiT-tiny ImageNet checkpoint (keys without the `backbone.`
//!   prefix), or from a timm EVA-02-tiny state dict read through
//!   [`eva_imagenet_keys`] (the reference's `checkpoint_filter_fn`), optionally
//!   `pos_embed_z/x` resized from its `pos_embed` ([`resize_pos_embed`], bicubic as
//!   `F.interpolate`); the file's blocks past the model's depth are ignored, and
//!   the log says how many;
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
    let eva = vars.iter().any(|(n, _)| n.ends_with("attn.q_bias"));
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
            // Linear and patch-embedding weights: truncated normal at +-2 std,
            // EVA-02's residual projections rescaled by depth.
            let scale = if eva { eva_residual_scale(name) } else { 1.0 };
            (0..n)
                .map(|_| loop {
                    let v = trunc.sample(&mut rng);
                    if v.abs() <= 0.04 {
                        break (v * scale) as f32;
                    }
                })
                .collect()
        };
        set(var, name, data)?;
    }
    Ok(())
}

/// `1 / sqrt(2 (i + 1))` for `backbone.blocks.{i}.attn.proj.weight` and
/// `.mlp.fc2.weight` (timm `Eva.fix_init_weight`), else 1.
fn eva_residual_scale(name: &str) -> f64 {
    let Some(rest) = name.strip_prefix("backbone.blocks.") else {
        return 1.0;
    };
    match rest.split_once('.') {
        Some((i, "attn.proj.weight" | "mlp.fc2.weight")) => i
            .parse::<usize>()
            .map_or(1.0, |i| 1.0 / (2.0 * (i + 1) as f64).sqrt()),
        _ => 1.0,
    }
}

/// A timm EVA-02 state dict in the names of ORTrack's Eva backbone, as the
/// reference's `checkpoint_filter_fn` maps it: rotary-embedding buffers dropped;
/// `mlp.w12` -> `mlp.fc1`, `mlp.w3` -> `mlp.fc2`; separate `mlp.w1` / `mlp.w2` (gate /
/// value) packed into `mlp.fc1` (gate first) where the reference would silently
/// leave `fc1` at its random init; a masked-image-modelling file's `mask_token` /
/// `lm_head.*` dropped and its `norm.*` read as `fc_norm.*`; the classifier `head.*`
/// dropped. `mlp.ffn_ln` / `attn.inner_attn_ln` (sub-norms, absent in EVA-02-tiny,
/// whose blocks have none) are kept under timm's new names and so are not loaded.
pub fn eva_imagenet_keys(weights: &Weights) -> Weights {
    let mim = weights.get("mask_token").is_some();
    let mut out = Weights::from_tensors(weights.source(), Vec::new(), None);
    for (key, t) in weights.iter() {
        if key.contains("rope")
            || key.starts_with("head.")
            || (mim && (key == "mask_token" || key.starts_with("lm_head.")))
        {
            continue;
        }
        let mut k = key
            .replace("mlp.ffn_ln", "mlp.norm")
            .replace("attn.inner_attn_ln", "attn.norm")
            .replace("mlp.w12", "mlp.fc1")
            .replace("mlp.w3", "mlp.fc2");
        if mim && k.starts_with("norm.") {
            k = format!("fc_{k}");
        }
        out.insert(k, t.clone());
    }
    // Unpacked SwiGLU projections: gate (w1) then value (w2) rows, as the packed fc1.
    let blocks: Vec<String> = out
        .names()
        .filter_map(|n| n.strip_suffix(".mlp.w1.weight").map(str::to_string))
        .collect();
    for b in blocks {
        for part in ["weight", "bias"] {
            let (g, v) = (format!("{b}.mlp.w1.{part}"), format!("{b}.mlp.w2.{part}"));
            if let (Some(gt), Some(vt)) = (out.remove(&g), out.remove(&v)) {
                if gt.shape[1..] == vt.shape[1..] {
                    let mut shape = gt.shape.clone();
                    shape[0] += vt.shape[0];
                    let data = gt.data.iter().chain(&vt.data).copied().collect();
                    out.insert(format!("{b}.mlp.fc1.{part}"), WeightTensor { shape, data });
                } else {
                    out.insert(g, gt);
                    out.insert(v, vt);
                }
            }
        }
    }
    out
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
    let eva_net = vars.iter().any(|(n, _)| n.ends_with("attn.q_bias"));
    let eva_file = weights.names().any(|n| n.ends_with("attn.q_bias"));
    if eva_net != eva_file {
        let family = |eva: bool| if eva { "EVA-02" } else { "ViT/DeiT" };
        return Err(InitError::Weights {
            source_file: weights.source().to_string(),
            message: format!(
                "an ImageNet {} backbone for an ORTrack network of the {} family",
                family(eva_file),
                family(eva_net)
            ),
        });
    }
    let mapped;
    let weights = if eva_file {
        mapped = eva_imagenet_keys(weights);
        &mapped
    } else {
        weights
    };
    let depth = vars
        .iter()
        .filter_map(|(n, _)| block_index(n.strip_prefix("backbone.")?))
        .max()
        .map_or(0, |i| i + 1);
    let ignored: Vec<&str> = weights
        .names()
        .filter(|k| block_index(k).is_some_and(|i| i >= depth))
        .collect();
    if !ignored.is_empty() {
        let blocks = ignored
            .iter()
            .filter_map(|k| block_index(k))
            .max()
            .unwrap_or(0)
            + 1;
        tracing::info!(
            "{}: the network has {depth} blocks; blocks {depth}..{blocks} of the file ({} tensors) are ignored",
            weights.source(),
            ignored.len()
        );
    }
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

/// `i` of a `blocks.{i}.*` key.
fn block_index(key: &str) -> Option<usize> {
    key.strip_prefix("blocks.")?.split('.').next()?.parse().ok()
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

    fn wt(shape: &[usize], v: f32) -> WeightTensor {
        WeightTensor {
            shape: shape.to_vec(),
            data: vec![v; shape.iter().product()],
        }
    }

    #[test]
    fn eva_keys_are_mapped_as_the_reference_filter_maps_them() {
        let file = Weights::from_tensors(
            "mim.pth",
            vec![
                ("mask_token".to_string(), wt(&[1, 1, 4], 0.0)),
                ("lm_head.weight".to_string(), wt(&[8, 4], 0.0)),
                ("norm.weight".to_string(), wt(&[4], 2.0)),
                ("rope.freqs".to_string(), wt(&[2], 0.0)),
                ("head.weight".to_string(), wt(&[10, 4], 0.0)),
                ("blocks.0.mlp.w12.weight".to_string(), wt(&[6, 4], 1.0)),
                ("blocks.0.mlp.w3.weight".to_string(), wt(&[4, 3], 3.0)),
                ("blocks.1.mlp.w1.weight".to_string(), wt(&[3, 4], 4.0)),
                ("blocks.1.mlp.w2.weight".to_string(), wt(&[3, 4], 5.0)),
                ("blocks.1.mlp.w1.bias".to_string(), wt(&[3], 6.0)),
                ("blocks.1.mlp.w2.bias".to_string(), wt(&[3], 7.0)),
                ("blocks.1.attn.q_bias".to_string(), wt(&[4], 8.0)),
            ],
            None,
        );
        let m = eva_imagenet_keys(&file);
        let mut names: Vec<&str> = m.names().collect();
        names.sort_unstable();
        assert_eq!(
            names,
            [
                "blocks.0.mlp.fc1.weight",
                "blocks.0.mlp.fc2.weight",
                "blocks.1.attn.q_bias",
                "blocks.1.mlp.fc1.bias",
                "blocks.1.mlp.fc1.weight",
                "fc_norm.weight",
            ]
        );
        // w1 (gate) rows first, then w2 (value).
        let fc1 = m.get("blocks.1.mlp.fc1.weight").unwrap();
        assert_eq!(fc1.shape, [6, 4]);
        assert_eq!((fc1.data[0], fc1.data[12]), (4.0, 5.0));
        assert_eq!(
            m.get("blocks.1.mlp.fc1.bias").unwrap().data,
            [6.0, 6.0, 6.0, 7.0, 7.0, 7.0]
        );
    }

    #[test]
    fn eva_fresh_init_scales_the_residual_projections_by_depth() {
        let vars = vec![
            ("backbone.blocks.0.attn.q_bias".to_string(), var(&[64])),
            (
                "backbone.blocks.0.mlp.fc1.weight".to_string(),
                var(&[64, 64]),
            ),
            (
                "backbone.blocks.0.mlp.fc2.weight".to_string(),
                var(&[64, 64]),
            ),
            (
                "backbone.blocks.7.attn.proj.weight".to_string(),
                var(&[64, 64]),
            ),
        ];
        init_fresh(&vars, 1).unwrap();
        let std = |x: &Var| -> f64 {
            let v: Vec<f32> = x.flatten_all().unwrap().to_vec1().unwrap();
            (v.iter().map(|&a| (a as f64).powi(2)).sum::<f64>() / v.len() as f64).sqrt()
        };
        let base = std(&vars[1].1);
        // Truncation at 2 std leaves ~0.88 of the std; the ratios are what matter.
        assert!((std(&vars[2].1) / base - 0.5f64.sqrt()).abs() < 0.05);
        assert!((std(&vars[3].1) / base - 16f64.sqrt().recip()).abs() < 0.02);
        assert!(std(&vars[0].1) == 0.0, "q_bias starts at zero");
        // A ViT network keeps one std everywhere.
        let vit = vec![(
            "backbone.blocks.7.attn.proj.weight".to_string(),
            var(&[64, 64]),
        )];
        init_fresh(&vit, 1).unwrap();
        assert!((std(&vit[0].1) / base - 1.0).abs() < 0.05);
    }
}
