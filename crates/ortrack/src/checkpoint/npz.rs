//! ViT ImageNet weights in the JAX layout of the AugReg release (`vit_jax` /
//! `big_vision` `.npz` files, e.g. `Ti_16-i21k-300ep-lr_0.001-aug_none-wd_0.03-do_0.0-sd_0.0--imagenet2012-steps_20k-lr_0.03-res_224.npz`),
//! read under timm's PyTorch key names, so that ORTrack-ViT's backbone
//! initialisation ([`crate::train::init::load_imagenet`]) takes them exactly
//! like a DeiT `.pth`.
//!
//! The archive is a zip of `.npy` arrays named by their parameter path. The
//! conversion is timm's (`vision_transformer._load_weights`):
//!
//! | JAX array | shape | timm key | conversion |
//! | --- | --- | --- | --- |
//! | `embedding/kernel` | `[p, p, 3, D]` (HWIO) | `patch_embed.proj.weight` | to `[D, 3, p, p]` |
//! | `embedding/bias` | `[D]` | `patch_embed.proj.bias` | |
//! | `cls` | `[1, 1, D]` | `cls_token` | |
//! | `Transformer/posembed_input/pos_embedding` | `[1, N, D]` | `pos_embed` | |
//! | `Transformer/encoder_norm/{scale,bias}` | `[D]` | `norm.{weight,bias}` | |
//! | `…/LayerNorm_0/{scale,bias}` | `[D]` | `blocks.i.norm1.*` | |
//! | `…/MultiHeadDotProductAttention_1/{query,key,value}/kernel` | `[D, H, d]` | `blocks.i.attn.qkv.weight` `[3D, D]` | each `[D, H d]` transposed, stacked q, k, v |
//! | `…/MultiHeadDotProductAttention_1/{query,key,value}/bias` | `[H, d]` | `blocks.i.attn.qkv.bias` | flattened, stacked |
//! | `…/MultiHeadDotProductAttention_1/out/kernel` | `[H, d, D]` | `blocks.i.attn.proj.weight` | `[H d, D]` transposed |
//! | `…/LayerNorm_2/*`, `…/MlpBlock_3/Dense_{0,1}/*` | | `blocks.i.norm2.*`, `blocks.i.mlp.fc{1,2}.*` | kernels transposed |
//!
//! (`…` is `Transformer/encoderblock_i`; `big_vision` checkpoints number the
//! sub-modules `LayerNorm_0`, `MultiHeadDotProductAttention_0`, `LayerNorm_1`,
//! `MlpBlock_0` instead, and optimiser checkpoints prefix everything with
//! `opt/target/`; both are recognised.) The classifier (`head/*`,
//! `pre_logits/*`) is not carried over.
//!
//! # Why not `candle_core::npy`
//!
//! candle's `.npy` / `.npz` readers allocate whatever a header declares: a
//! 134-byte `.npy` (or an `.npz` holding it) whose header claims 2^40 float32
//! values makes `Tensor::read_npy` / `Tensor::read_npz` request 4 TiB and abort the
//! process (candle 0.11, measured). The reader here checks every declared size
//! against the bytes present before it allocates, so such a file is an error that
//! names the array.

use std::collections::HashMap;
use std::io::Read;
use std::path::Path;

use super::{WeightTensor, Weights, WeightsError};

/// Whether a zip archive with these entry names is an `.npz` (arrays only, no
/// PyTorch `data.pkl`).
pub(crate) fn is_npz<'a>(mut names: impl Iterator<Item = &'a str>) -> bool {
    let mut any_npy = false;
    for n in names.by_ref() {
        if n == "data.pkl" || n.ends_with("/data.pkl") {
            return false;
        }
        any_npy |= n.ends_with(".npy");
    }
    any_npy
}

/// Parses one `.npy` array (format versions 1-3, little-endian `f4`, `f8` or
/// `f2`, C order) into float32.
pub fn read_npy(bytes: &[u8]) -> Result<WeightTensor, String> {
    if bytes.len() < 10 || &bytes[..6] != b"\x93NUMPY" {
        return Err("not an .npy array (bad magic)".into());
    }
    let (len, start) = match bytes[6] {
        1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10),
        2 | 3 if bytes.len() >= 12 => (
            u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize,
            12,
        ),
        v => return Err(format!("unsupported .npy format version {v}")),
    };
    let header = bytes
        .get(start..start + len)
        .ok_or("truncated .npy header")?;
    let header = std::str::from_utf8(header).map_err(|_| "the .npy header is not text")?;
    let field = |key: &str| -> Result<&str, String> {
        let at = header
            .find(&format!("'{key}'"))
            .ok_or_else(|| format!("the .npy header has no '{key}': {header}"))?;
        let rest = header[at + key.len() + 2..].trim_start();
        Ok(rest.strip_prefix(':').unwrap_or(rest).trim_start())
    };
    let descr = field("descr")?;
    let descr = descr
        .strip_prefix('\'')
        .and_then(|d| d.split('\'').next())
        .ok_or_else(|| format!("cannot read 'descr' in {header}"))?;
    if field("fortran_order")?.starts_with("True") {
        return Err("Fortran-ordered arrays are not supported (save with C order)".into());
    }
    let shape_text = field("shape")?;
    let shape_text = shape_text
        .strip_prefix('(')
        .and_then(|s| s.split(')').next())
        .ok_or_else(|| format!("cannot read 'shape' in {header}"))?;
    let shape: Vec<usize> = shape_text
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| {
            s.parse()
                .map_err(|_| format!("bad dimension {s:?} in {header}"))
        })
        .collect::<Result<_, _>>()?;
    let n = shape
        .iter()
        .try_fold(1usize, |a, &d| a.checked_mul(d))
        .ok_or_else(|| format!("shape {shape:?} overflows"))?;
    let body = &bytes[start + len..];
    let (width, convert): (usize, fn(&[u8]) -> f32) = match descr {
        "<f4" => (4, |b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])),
        "<f8" => (8, |b| {
            f64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]) as f32
        }),
        "<f2" => (2, |b| half::f16::from_le_bytes([b[0], b[1]]).to_f32()),
        other => {
            return Err(format!(
                "dtype {other:?} is not supported (expected little-endian float: <f4, <f8, <f2)"
            ))
        }
    };
    let needed = n
        .checked_mul(width)
        .ok_or_else(|| format!("shape {shape:?} overflows"))?;
    if body.len() < needed {
        return Err(format!(
            "truncated data: shape {shape:?} needs {needed} bytes, the file has {}",
            body.len()
        ));
    }
    let data = body[..n * width].chunks_exact(width).map(convert).collect();
    Ok(WeightTensor { shape, data })
}

/// Reads an `.npz` archive in the AugReg / big_vision ViT layout into timm key
/// names (see the module documentation).
pub(crate) fn load_npz(path: &Path, bytes: &[u8]) -> Result<Weights, WeightsError> {
    let bad = |reason: String| WeightsError::NotACheckpoint {
        path: path.to_path_buf(),
        reason,
    };
    let mut zip = zip::ZipArchive::new(std::io::Cursor::new(bytes))
        .map_err(|e| bad(format!("damaged zip archive (truncated file?): {e}")))?;
    let mut arrays = HashMap::new();
    for i in 0..zip.len() {
        let mut f = zip
            .by_index(i)
            .map_err(|e| bad(format!("zip entry {i}: {e}")))?;
        let entry = f
            .name()
            .map_err(|e| bad(format!("zip entry {i}: {e}")))?
            .into_owned();
        let Some(name) = entry.strip_suffix(".npy").map(str::to_string) else {
            continue;
        };
        // The header's size is a hint, capped by the archive's own size.
        let mut buf = Vec::with_capacity(f.size().min(bytes.len() as u64) as usize);
        f.read_to_end(&mut buf)
            .map_err(|e| bad(format!("zip entry `{name}.npy`: {e}")))?;
        let t = read_npy(&buf).map_err(|reason| WeightsError::BadTensor {
            path: path.to_path_buf(),
            key: name.clone(),
            reason,
        })?;
        arrays.insert(name, t);
    }
    let tensors = big_vision_to_timm(&arrays).map_err(|reason| WeightsError::BadTensor {
        path: path.to_path_buf(),
        key: reason.0,
        reason: reason.1,
    })?;
    Ok(Weights::from_tensors(
        path.display().to_string(),
        tensors,
        None,
    ))
}

/// `[r, c]` row-major to `[c, r]`.
fn transpose(data: &[f32], r: usize, c: usize) -> Vec<f32> {
    let mut out = vec![0.0; data.len()];
    for i in 0..r {
        for j in 0..c {
            out[j * r + i] = data[i * c + j];
        }
    }
    out
}

/// The timm tensors of a ViT given its JAX arrays by name; an error is
/// `(array name, what is wrong)`.
pub fn big_vision_to_timm(
    arrays: &HashMap<String, WeightTensor>,
) -> Result<Vec<(String, WeightTensor)>, (String, String)> {
    let prefix = if arrays.contains_key("opt/target/embedding/kernel") {
        "opt/target/"
    } else {
        ""
    };
    let get = |name: &str, rank: usize| -> Result<&WeightTensor, (String, String)> {
        let full = format!("{prefix}{name}");
        let t = arrays.get(&full).ok_or_else(|| {
            (
                full.clone(),
                "missing (not a ViT checkpoint in the AugReg / big_vision layout?)".to_string(),
            )
        })?;
        if t.shape.len() != rank {
            return Err((
                full,
                format!("has shape {:?}, expected rank {rank}", t.shape),
            ));
        }
        Ok(t)
    };
    let t = |shape: Vec<usize>, data: Vec<f32>| WeightTensor { shape, data };
    let mut out = Vec::new();

    let k = get("embedding/kernel", 4)?;
    let [p, q, cin, d] = [k.shape[0], k.shape[1], k.shape[2], k.shape[3]];
    // HWIO -> OIHW.
    let mut w = vec![0.0; k.data.len()];
    for y in 0..p {
        for x in 0..q {
            for c in 0..cin {
                for o in 0..d {
                    w[((o * cin + c) * p + y) * q + x] = k.data[((y * q + x) * cin + c) * d + o];
                }
            }
        }
    }
    out.push(("patch_embed.proj.weight".into(), t(vec![d, cin, p, q], w)));
    out.push((
        "patch_embed.proj.bias".into(),
        get("embedding/bias", 1)?.clone(),
    ));
    if let Ok(c) = get("cls", 3) {
        out.push(("cls_token".into(), c.clone()));
    }
    out.push((
        "pos_embed".into(),
        get("Transformer/posembed_input/pos_embedding", 3)?.clone(),
    ));
    out.push((
        "norm.weight".into(),
        get("Transformer/encoder_norm/scale", 1)?.clone(),
    ));
    out.push((
        "norm.bias".into(),
        get("Transformer/encoder_norm/bias", 1)?.clone(),
    ));

    let big_vision = arrays.contains_key(&format!(
        "{prefix}Transformer/encoderblock_0/MultiHeadDotProductAttention_0/query/kernel"
    ));
    let (mha, ln2, mlp) = if big_vision {
        (
            "MultiHeadDotProductAttention_0",
            "LayerNorm_1",
            "MlpBlock_0",
        )
    } else {
        (
            "MultiHeadDotProductAttention_1",
            "LayerNorm_2",
            "MlpBlock_3",
        )
    };
    for i in 0.. {
        let b = format!("Transformer/encoderblock_{i}");
        if !arrays.contains_key(&format!("{prefix}{b}/LayerNorm_0/scale")) {
            break;
        }
        let o = format!("blocks.{i}");
        for (jax, timm) in [("LayerNorm_0", "norm1"), (ln2, "norm2")] {
            out.push((
                format!("{o}.{timm}.weight"),
                get(&format!("{b}/{jax}/scale"), 1)?.clone(),
            ));
            out.push((
                format!("{o}.{timm}.bias"),
                get(&format!("{b}/{jax}/bias"), 1)?.clone(),
            ));
        }
        let (mut qkv_w, mut qkv_b) = (Vec::new(), Vec::new());
        let mut inner = None;
        for part in ["query", "key", "value"] {
            let name = format!("{b}/{mha}/{part}/kernel");
            let k = get(&name, 3)?;
            // [D, H, d] -> [D, H d] -> [H d, D]; q, k and v stacked, so all three
            // must have the query's shape.
            let hd = k.shape[1] * k.shape[2];
            let want = *inner.get_or_insert(hd);
            if k.shape[0] != d || hd != want {
                return Err((
                    format!("{prefix}{name}"),
                    format!(
                        "has shape {:?}: expected [{d}, H, d] with H x d = {want} (the embed \
                         dim and the query kernel's heads)",
                        k.shape
                    ),
                ));
            }
            let bias_name = format!("{b}/{mha}/{part}/bias");
            let bias = get(&bias_name, 2)?;
            if bias.data.len() != hd {
                return Err((
                    format!("{prefix}{bias_name}"),
                    format!(
                        "has shape {:?}: expected [H, d] with H x d = {hd}",
                        bias.shape
                    ),
                ));
            }
            qkv_w.extend(transpose(&k.data, k.shape[0], hd));
            qkv_b.extend_from_slice(&bias.data);
        }
        let inner = inner.unwrap_or(0);
        out.push((format!("{o}.attn.qkv.weight"), t(vec![3 * inner, d], qkv_w)));
        out.push((format!("{o}.attn.qkv.bias"), t(vec![3 * inner], qkv_b)));
        let k = get(&format!("{b}/{mha}/out/kernel"), 3)?;
        // [H, d, D] -> [H d, D] -> [D, H d].
        let hd = k.shape[0] * k.shape[1];
        out.push((
            format!("{o}.attn.proj.weight"),
            t(vec![k.shape[2], hd], transpose(&k.data, hd, k.shape[2])),
        ));
        out.push((
            format!("{o}.attn.proj.bias"),
            get(&format!("{b}/{mha}/out/bias"), 1)?.clone(),
        ));
        for (r, fc) in [(0, "fc1"), (1, "fc2")] {
            let k = get(&format!("{b}/{mlp}/Dense_{r}/kernel"), 2)?;
            out.push((
                format!("{o}.mlp.{fc}.weight"),
                t(
                    vec![k.shape[1], k.shape[0]],
                    transpose(&k.data, k.shape[0], k.shape[1]),
                ),
            ));
            out.push((
                format!("{o}.mlp.{fc}.bias"),
                get(&format!("{b}/{mlp}/Dense_{r}/bias"), 1)?.clone(),
            ));
        }
    }
    if !out.iter().any(|(n, _)| n.starts_with("blocks.0.")) {
        return Err((
            format!("{prefix}Transformer/encoderblock_0/LayerNorm_0/scale"),
            "missing: the archive has no transformer blocks".into(),
        ));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Write;

    /// An `.npy` v1 file of float32 values.
    fn npy(shape: &[usize], data: &[f32]) -> Vec<u8> {
        let dims: Vec<String> = shape.iter().map(|d| d.to_string()).collect();
        let shape_text = match dims.len() {
            1 => format!("({},)", dims[0]),
            _ => format!("({})", dims.join(", ")),
        };
        let mut header =
            format!("{{'descr': '<f4', 'fortran_order': False, 'shape': {shape_text}, }}");
        while (10 + header.len() + 1) % 64 != 0 {
            header.push(' ');
        }
        header.push('\n');
        let mut out = b"\x93NUMPY\x01\x00".to_vec();
        out.extend((header.len() as u16).to_le_bytes());
        out.extend(header.as_bytes());
        for v in data {
            out.extend(v.to_le_bytes());
        }
        out
    }

    fn ramp(n: usize, seed: f32) -> Vec<f32> {
        (0..n)
            .map(|i| (i as f32 * 0.37 + seed).sin() * 0.5)
            .collect()
    }

    /// A 2-block, width-8, 2-head ViT in the AugReg layout, and its arrays.
    fn tiny_npz() -> (Vec<u8>, HashMap<String, WeightTensor>) {
        let (d, h, hd, p) = (8usize, 2usize, 4usize, 2usize);
        let mut arrays: Vec<(String, Vec<usize>)> = vec![
            ("embedding/kernel".into(), vec![p, p, 3, d]),
            ("embedding/bias".into(), vec![d]),
            ("cls".into(), vec![1, 1, d]),
            (
                "Transformer/posembed_input/pos_embedding".into(),
                vec![1, 5, d],
            ),
            ("Transformer/encoder_norm/scale".into(), vec![d]),
            ("Transformer/encoder_norm/bias".into(), vec![d]),
            ("head/kernel".into(), vec![d, 3]),
        ];
        for i in 0..2 {
            let b = format!("Transformer/encoderblock_{i}");
            for ln in ["LayerNorm_0", "LayerNorm_2"] {
                arrays.push((format!("{b}/{ln}/scale"), vec![d]));
                arrays.push((format!("{b}/{ln}/bias"), vec![d]));
            }
            for part in ["query", "key", "value"] {
                let m = format!("{b}/MultiHeadDotProductAttention_1/{part}");
                arrays.push((format!("{m}/kernel"), vec![d, h, hd]));
                arrays.push((format!("{m}/bias"), vec![h, hd]));
            }
            let m = format!("{b}/MultiHeadDotProductAttention_1/out");
            arrays.push((format!("{m}/kernel"), vec![h, hd, d]));
            arrays.push((format!("{m}/bias"), vec![d]));
            arrays.push((format!("{b}/MlpBlock_3/Dense_0/kernel"), vec![d, 4 * d]));
            arrays.push((format!("{b}/MlpBlock_3/Dense_0/bias"), vec![4 * d]));
            arrays.push((format!("{b}/MlpBlock_3/Dense_1/kernel"), vec![4 * d, d]));
            arrays.push((format!("{b}/MlpBlock_3/Dense_1/bias"), vec![d]));
        }
        let mut map = HashMap::new();
        let mut buf = Vec::new();
        {
            let mut zip = zip::ZipWriter::new(std::io::Cursor::new(&mut buf));
            for (k, (name, shape)) in arrays.into_iter().enumerate() {
                let data = ramp(shape.iter().product(), k as f32);
                zip.start_file(
                    format!("{name}.npy"),
                    zip::write::SimpleFileOptions::default(),
                )
                .unwrap();
                zip.write_all(&npy(&shape, &data)).unwrap();
                map.insert(name, WeightTensor { shape, data });
            }
            zip.finish().unwrap();
        }
        (buf, map)
    }

    #[test]
    fn npy_headers_and_dtypes_are_read_and_bad_files_refused() {
        let t = read_npy(&npy(&[2, 3], &[1.0, 2.0, 3.0, 4.0, 5.0, 6.0])).unwrap();
        assert_eq!(t.shape, [2, 3]);
        assert_eq!(t.data, [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
        let scalar = read_npy(&npy(&[], &[7.5])).unwrap();
        assert!(scalar.shape.is_empty());
        assert_eq!(scalar.data, [7.5]);
        let mut f8 = npy(&[2], &[0.0]);
        let at = f8.windows(3).position(|w| w == b"<f4").unwrap();
        f8[at + 2] = b'8';
        f8.truncate(f8.len() - 4);
        f8.extend(1.25f64.to_le_bytes());
        f8.extend((-3.0f64).to_le_bytes());
        assert_eq!(read_npy(&f8).unwrap().data, [1.25, -3.0]);
        let full = npy(&[4], &[1.0, 2.0, 3.0, 4.0]);
        let e = read_npy(&full[..full.len() - 3]).unwrap_err();
        assert!(e.contains("truncated data"), "{e}");
        let mut fortran = npy(&[2, 2], &[0.0; 4]);
        let at = fortran.windows(5).position(|w| w == b"False").unwrap();
        fortran[at..at + 5].copy_from_slice(b"True ");
        assert!(read_npy(&fortran).unwrap_err().contains("Fortran"));
        assert!(read_npy(b"PK\x03\x04 not an array")
            .unwrap_err()
            .contains("magic"));
    }

    #[test]
    fn augreg_arrays_convert_to_timm_names_with_jax_semantics() {
        let (bytes, arrays) = tiny_npz();
        let w = Weights::from_bytes("tiny.npz", &bytes).unwrap();
        let (d, h, hd) = (8usize, 2usize, 4usize);
        // Patch embedding: out[o] = sum_{y,x,c} kernel[y,x,c,o] * img[c,y,x].
        let pw = w.get("patch_embed.proj.weight").unwrap();
        assert_eq!(pw.shape, [d, 3, 2, 2]);
        let k = &arrays["embedding/kernel"];
        for o in 0..d {
            for c in 0..3 {
                for y in 0..2 {
                    for x in 0..2 {
                        assert_eq!(
                            pw.data[((o * 3 + c) * 2 + y) * 2 + x],
                            k.data[((y * 2 + x) * 3 + c) * d + o]
                        );
                    }
                }
            }
        }
        // Attention: JAX computes q[n,h,k] = sum_d x[n,d] kernel[d,h,k] + bias[h,k];
        // timm computes qkv = x W^T + b and splits it q | k | v, heads major.
        let x: Vec<f32> = ramp(d, 11.0);
        let qkv_w = w.get("blocks.1.attn.qkv.weight").unwrap();
        let qkv_b = w.get("blocks.1.attn.qkv.bias").unwrap();
        assert_eq!(qkv_w.shape, [3 * d, d]);
        for (pi, part) in ["query", "key", "value"].iter().enumerate() {
            let kern = &arrays[&format!(
                "Transformer/encoderblock_1/MultiHeadDotProductAttention_1/{part}/kernel"
            )];
            let bias = &arrays
                [&format!("Transformer/encoderblock_1/MultiHeadDotProductAttention_1/{part}/bias")];
            for hh in 0..h {
                for kk in 0..hd {
                    let jax: f32 = (0..d)
                        .map(|dd| x[dd] * kern.data[(dd * h + hh) * hd + kk])
                        .sum::<f32>()
                        + bias.data[hh * hd + kk];
                    let row = pi * d + hh * hd + kk;
                    let timm: f32 = (0..d)
                        .map(|dd| x[dd] * qkv_w.data[row * d + dd])
                        .sum::<f32>()
                        + qkv_b.data[row];
                    assert!((jax - timm).abs() < 1e-6, "{part} head {hh} dim {kk}");
                }
            }
        }
        // Output projection: JAX y[d] = sum_{h,k} a[h,k] out[h,k,d]; timm y = a W^T.
        let a: Vec<f32> = ramp(h * hd, 3.0);
        let out = &arrays["Transformer/encoderblock_1/MultiHeadDotProductAttention_1/out/kernel"];
        let proj = w.get("blocks.1.attn.proj.weight").unwrap();
        assert_eq!(proj.shape, [d, h * hd]);
        for dd in 0..d {
            let jax: f32 = (0..h * hd).map(|i| a[i] * out.data[i * d + dd]).sum();
            let timm: f32 = (0..h * hd).map(|i| a[i] * proj.data[dd * h * hd + i]).sum();
            assert!((jax - timm).abs() < 1e-6);
        }
        // MLP: JAX y = x kernel, timm y = x W^T.
        let fc1 = w.get("blocks.0.mlp.fc1.weight").unwrap();
        let k0 = &arrays["Transformer/encoderblock_0/MlpBlock_3/Dense_0/kernel"];
        assert_eq!(fc1.shape, [4 * d, d]);
        assert_eq!(fc1.data[5 * d + 3], k0.data[3 * 4 * d + 5]);
        // Norms, biases, positions are copied; the classifier is not.
        assert_eq!(
            w.get("blocks.0.norm2.weight").unwrap().data,
            arrays["Transformer/encoderblock_0/LayerNorm_2/scale"].data
        );
        assert_eq!(w.get("pos_embed").unwrap().shape, [1, 5, d]);
        assert_eq!(
            w.get("norm.bias").unwrap().data,
            arrays["Transformer/encoder_norm/bias"].data
        );
        assert!(w.names().all(|n| !n.starts_with("head")));
        assert!(w.get("blocks.2.norm1.weight").is_none());
    }

    /// The DeiT-tiny fixture written in the AugReg layout (the inverse of the
    /// conversion, by the JAX shapes) reads back to the same timm tensors, all
    /// twelve blocks and three heads of 64.
    #[test]
    fn deit_fixture_in_the_augreg_layout_reads_back_exactly() {
        let Some(dir) = ortrack_testing::full_fixtures("checkpoint::npz::tests") else {
            return;
        };
        let w = Weights::load(dir.join("checkpoints/deit_tiny_patch16_224_random.pth")).unwrap();
        let (d, h, hd) = (192usize, 3usize, 64usize);
        let mut arrays: Vec<(String, Vec<usize>, Vec<f32>)> = Vec::new();
        let g = |k: &str| w.get(k).unwrap().clone();
        let pw = g("patch_embed.proj.weight");
        let mut hwio = vec![0.0; pw.data.len()];
        for o in 0..d {
            for c in 0..3 {
                for y in 0..16 {
                    for x in 0..16 {
                        hwio[((y * 16 + x) * 3 + c) * d + o] =
                            pw.data[((o * 3 + c) * 16 + y) * 16 + x];
                    }
                }
            }
        }
        arrays.push(("embedding/kernel".into(), vec![16, 16, 3, d], hwio));
        arrays.push((
            "embedding/bias".into(),
            vec![d],
            g("patch_embed.proj.bias").data,
        ));
        let pe = g("pos_embed");
        arrays.push((
            "Transformer/posembed_input/pos_embedding".into(),
            pe.shape,
            pe.data,
        ));
        arrays.push((
            "Transformer/encoder_norm/scale".into(),
            vec![d],
            g("norm.weight").data,
        ));
        arrays.push((
            "Transformer/encoder_norm/bias".into(),
            vec![d],
            g("norm.bias").data,
        ));
        for i in 0..12 {
            let b = format!("Transformer/encoderblock_{i}");
            let o = format!("blocks.{i}");
            for (jax, timm) in [("LayerNorm_0", "norm1"), ("LayerNorm_2", "norm2")] {
                arrays.push((
                    format!("{b}/{jax}/scale"),
                    vec![d],
                    g(&format!("{o}.{timm}.weight")).data,
                ));
                arrays.push((
                    format!("{b}/{jax}/bias"),
                    vec![d],
                    g(&format!("{o}.{timm}.bias")).data,
                ));
            }
            let qw = g(&format!("{o}.attn.qkv.weight"));
            let qb = g(&format!("{o}.attn.qkv.bias"));
            for (pi, part) in ["query", "key", "value"].iter().enumerate() {
                let rows = &qw.data[pi * d * d..(pi + 1) * d * d];
                let m = format!("{b}/MultiHeadDotProductAttention_1/{part}");
                arrays.push((format!("{m}/kernel"), vec![d, h, hd], transpose(rows, d, d)));
                arrays.push((
                    format!("{m}/bias"),
                    vec![h, hd],
                    qb.data[pi * d..(pi + 1) * d].to_vec(),
                ));
            }
            let m = format!("{b}/MultiHeadDotProductAttention_1/out");
            arrays.push((
                format!("{m}/kernel"),
                vec![h, hd, d],
                transpose(&g(&format!("{o}.attn.proj.weight")).data, d, d),
            ));
            arrays.push((
                format!("{m}/bias"),
                vec![d],
                g(&format!("{o}.attn.proj.bias")).data,
            ));
            for (r, fc, (rows, cols)) in [(0, "fc1", (4 * d, d)), (1, "fc2", (d, 4 * d))] {
                let fw = g(&format!("{o}.mlp.{fc}.weight"));
                arrays.push((
                    format!("{b}/MlpBlock_3/Dense_{r}/kernel"),
                    vec![cols, rows],
                    transpose(&fw.data, rows, cols),
                ));
                arrays.push((
                    format!("{b}/MlpBlock_3/Dense_{r}/bias"),
                    vec![rows],
                    g(&format!("{o}.mlp.{fc}.bias")).data,
                ));
            }
        }
        let mut buf = Vec::new();
        {
            let mut zip = zip::ZipWriter::new(std::io::Cursor::new(&mut buf));
            for (name, shape, data) in &arrays {
                // As numpy.savez writes them, under the optimiser prefix.
                zip.start_file(
                    format!("opt/target/{name}.npy"),
                    zip::write::SimpleFileOptions::default(),
                )
                .unwrap();
                zip.write_all(&npy(shape, data)).unwrap();
            }
            zip.finish().unwrap();
        }
        let back = Weights::from_bytes("deit_augreg.npz", &buf).unwrap();
        let mut compared = 0;
        for name in back.names() {
            assert_eq!(back.get(name), w.get(name), "{name}");
            compared += 1;
        }
        assert_eq!(compared, 4 + 1 + 12 * 12);
    }

    #[test]
    fn an_npz_without_vit_arrays_is_an_error_naming_the_array() {
        let mut buf = Vec::new();
        {
            let mut zip = zip::ZipWriter::new(std::io::Cursor::new(&mut buf));
            zip.start_file("weights.npy", zip::write::SimpleFileOptions::default())
                .unwrap();
            zip.write_all(&npy(&[2], &[1.0, 2.0])).unwrap();
            zip.finish().unwrap();
        }
        let e = Weights::from_bytes("other.npz", &buf)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("other.npz") && e.contains("embedding/kernel"),
            "{e}"
        );
    }

    #[test]
    fn attention_kernels_of_unequal_shapes_are_named() {
        let (_, arrays) = tiny_npz();
        let m = "Transformer/encoderblock_1/MultiHeadDotProductAttention_1";
        let mut short = arrays.clone();
        short.insert(
            format!("{m}/value/kernel"),
            WeightTensor {
                shape: vec![8, 1, 4],
                data: vec![0.0; 32],
            },
        );
        let (name, why) = big_vision_to_timm(&short).unwrap_err();
        assert_eq!(name, format!("{m}/value/kernel"));
        assert!(
            why.contains("[8, 1, 4]") && why.contains("H x d = 8"),
            "{why}"
        );
        let mut bias = arrays;
        bias.insert(
            format!("{m}/key/bias"),
            WeightTensor {
                shape: vec![1, 4],
                data: vec![0.0; 4],
            },
        );
        let (name, why) = big_vision_to_timm(&bias).unwrap_err();
        assert_eq!(name, format!("{m}/key/bias"));
        assert!(why.contains("[1, 4]"), "{why}");
    }
}
