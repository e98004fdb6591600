//! A deliberately naive f64 forward pass written straight from docs/spec.md, section 2
//! (NCHW convolutions, explicit loops), to test [`super::FastNetwork`] on
//! configurations the fixtures do not cover.

use super::params::ParamSource;
use crate::network::schema::HEAD_BRANCHES;
use crate::network::ModelConfig;

fn p64(src: &dyn ParamSource, name: &str, shape: &[usize]) -> Vec<f64> {
    src.param(name, shape)
        .unwrap()
        .iter()
        .map(|&v| v as f64)
        .collect()
}

fn layer_norm(x: &mut [f64], d: usize, g: &[f64], b: &[f64]) {
    for row in x.chunks_exact_mut(d) {
        let mean = row.iter().sum::<f64>() / d as f64;
        let var = row.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / d as f64;
        for (i, v) in row.iter_mut().enumerate() {
            *v = (*v - mean) / (var + 1e-6).sqrt() * g[i] + b[i];
        }
    }
}

/// `y[t][o] = sum_i x[t][i] w[o][i] + b[o]`.
fn linear(x: &[f64], k: usize, w: &[f64], b: &[f64]) -> Vec<f64> {
    let n = b.len();
    let mut y = Vec::with_capacity(x.len() / k * n);
    for row in x.chunks_exact(k) {
        for o in 0..n {
            y.push(
                b[o] + row
                    .iter()
                    .zip(&w[o * k..(o + 1) * k])
                    .map(|(a, b)| a * b)
                    .sum::<f64>(),
            );
        }
    }
    y
}

/// Reference outputs: (backbone_feat [T*D], score, size, offset).
pub(crate) fn forward(
    cfg: &ModelConfig,
    src: &dyn ParamSource,
    z: &[f32],
    x: &[f32],
) -> (Vec<f64>, Vec<f64>, Vec<f64>, Vec<f64>) {
    let d = cfg.embed_dim;
    let p = cfg.patch_size;
    let pw = p64(src, "backbone.patch_embed.proj.weight", &[d, 3, p, p]);
    let pb = p64(src, "backbone.patch_embed.proj.bias", &[d]);
    let embed = |img: &[f32], size: usize, pos: &[f64]| -> Vec<f64> {
        let g = size / p;
        let mut out = vec![0f64; g * g * d];
        for py in 0..g {
            for px in 0..g {
                for o in 0..d {
                    let mut s = pb[o];
                    for c in 0..3 {
                        for ky in 0..p {
                            for kx in 0..p {
                                s += pw[((o * 3 + c) * p + ky) * p + kx]
                                    * img[c * size * size + (py * p + ky) * size + px * p + kx]
                                        as f64;
                            }
                        }
                    }
                    out[(py * g + px) * d + o] = s + pos[(py * g + px) * d + o];
                }
            }
        }
        out
    };
    let pz = p64(
        src,
        "backbone.pos_embed_z",
        &[1, cfg.num_template_tokens(), d],
    );
    let px_ = p64(
        src,
        "backbone.pos_embed_x",
        &[1, cfg.num_search_tokens(), d],
    );
    let mut tok = embed(z, cfg.template_size, &pz);
    tok.extend(embed(x, cfg.search_size, &px_));
    let t = cfg.num_tokens();
    let (nh, hd, hid, fc1w) = (
        cfg.num_heads,
        cfg.head_dim(),
        cfg.mlp_hidden(),
        cfg.mlp_fc1_width(),
    );
    let eva = cfg.family == crate::network::BackboneFamily::Eva;
    for i in 0..cfg.depth {
        let n = |s: &str| format!("backbone.blocks.{i}.{s}");
        let mut h = tok.clone();
        layer_norm(
            &mut h,
            d,
            &p64(src, &n("norm1.weight"), &[d]),
            &p64(src, &n("norm1.bias"), &[d]),
        );
        let qkv_bias = if eva {
            let mut b = p64(src, &n("attn.q_bias"), &[d]);
            b.extend(std::iter::repeat_n(0.0, d));
            b.extend(p64(src, &n("attn.v_bias"), &[d]));
            b
        } else {
            p64(src, &n("attn.qkv.bias"), &[3 * d])
        };
        let qkv = linear(
            &h,
            d,
            &p64(src, &n("attn.qkv.weight"), &[3 * d, d]),
            &qkv_bias,
        );
        let mut att = vec![0f64; t * d];
        for hh in 0..nh {
            for a in 0..t {
                let q = &qkv[a * 3 * d + hh * hd..][..hd];
                let mut s: Vec<f64> = (0..t)
                    .map(|b| {
                        q.iter()
                            .zip(&qkv[b * 3 * d + d + hh * hd..][..hd])
                            .map(|(x, y)| x * y)
                            .sum::<f64>()
                            / (hd as f64).sqrt()
                    })
                    .collect();
                let m = s.iter().cloned().fold(f64::MIN, f64::max);
                let z: f64 = s
                    .iter_mut()
                    .map(|v| {
                        *v = (*v - m).exp();
                        *v
                    })
                    .sum();
                for c in 0..hd {
                    att[a * d + hh * hd + c] = (0..t)
                        .map(|b| s[b] / z * qkv[b * 3 * d + 2 * d + hh * hd + c])
                        .sum();
                }
            }
        }
        let pr = linear(
            &att,
            d,
            &p64(src, &n("attn.proj.weight"), &[d, d]),
            &p64(src, &n("attn.proj.bias"), &[d]),
        );
        tok.iter_mut().zip(&pr).for_each(|(a, b)| *a += b);
        let mut h = tok.clone();
        layer_norm(
            &mut h,
            d,
            &p64(src, &n("norm2.weight"), &[d]),
            &p64(src, &n("norm2.bias"), &[d]),
        );
        let mut f1 = linear(
            &h,
            d,
            &p64(src, &n("mlp.fc1.weight"), &[fc1w, d]),
            &p64(src, &n("mlp.fc1.bias"), &[fc1w]),
        );
        if eva {
            // SwiGLU: silu(first half) * second half, per token.
            f1 = f1
                .chunks_exact(fc1w)
                .flat_map(|r| {
                    let (g, v) = r.split_at(hid);
                    g.iter()
                        .zip(v)
                        .map(|(g, v)| g / (1.0 + (-g).exp()) * v)
                        .collect::<Vec<_>>()
                })
                .collect();
        } else {
            f1.iter_mut()
                .for_each(|v| *v = super::kernels::gelu_ref(*v));
        }
        let f2 = linear(
            &f1,
            hid,
            &p64(src, &n("mlp.fc2.weight"), &[d, hid]),
            &p64(src, &n("mlp.fc2.bias"), &[d]),
        );
        tok.iter_mut().zip(&f2).for_each(|(a, b)| *a += b);
    }
    if cfg.has_final_norm() {
        layer_norm(
            &mut tok,
            d,
            &p64(src, "backbone.norm.weight", &[d]),
            &p64(src, "backbone.norm.bias", &[d]),
        );
    }
    // Head, NCHW.
    let fs = cfg.search_feat_size();
    let s = fs * fs;
    let tz = cfg.num_template_tokens();
    let mut maps = Vec::new();
    for br in HEAD_BRANCHES {
        let mut cin = d;
        // chw[c][pos]
        let mut f: Vec<f64> = (0..d)
            .flat_map(|c| (0..s).map(move |pos| (c, pos)))
            .map(|(c, pos)| tok[(tz + pos) * d + c])
            .collect();
        for (l, &cout) in cfg.head_widths().iter().enumerate() {
            let pre = format!("box_head.conv{}_{br}", l + 1);
            let w = p64(src, &format!("{pre}.0.weight"), &[cout, cin, 3, 3]);
            let cb = p64(src, &format!("{pre}.0.bias"), &[cout]);
            let g = p64(src, &format!("{pre}.1.weight"), &[cout]);
            let be = p64(src, &format!("{pre}.1.bias"), &[cout]);
            let mu = p64(src, &format!("{pre}.1.running_mean"), &[cout]);
            let var = p64(src, &format!("{pre}.1.running_var"), &[cout]);
            let mut y = vec![0f64; cout * s];
            for o in 0..cout {
                for r in 0..fs {
                    for c in 0..fs {
                        let mut acc = cb[o];
                        for ci in 0..cin {
                            for ky in 0..3 {
                                for kx in 0..3 {
                                    let (sy, sx) = (
                                        r as isize + ky as isize - 1,
                                        c as isize + kx as isize - 1,
                                    );
                                    if sy >= 0
                                        && sx >= 0
                                        && (sy as usize) < fs
                                        && (sx as usize) < fs
                                    {
                                        acc += w[((o * cin + ci) * 3 + ky) * 3 + kx]
                                            * f[ci * s + sy as usize * fs + sx as usize];
                                    }
                                }
                            }
                        }
                        let bn = (acc - mu[o]) / (var[o] + 1e-5).sqrt() * g[o] + be[o];
                        y[o * s + r * fs + c] = bn.max(0.0);
                    }
                }
            }
            f = y;
            cin = cout;
        }
        let c = if br == "ctr" { 1 } else { 2 };
        let w = p64(src, &format!("box_head.conv5_{br}.weight"), &[c, cin, 1, 1]);
        let b = p64(src, &format!("box_head.conv5_{br}.bias"), &[c]);
        let mut m = vec![0f64; c * s];
        for o in 0..c {
            for pos in 0..s {
                let z = b[o]
                    + (0..cin)
                        .map(|ci| w[o * cin + ci] * f[ci * s + pos])
                        .sum::<f64>();
                m[o * s + pos] = if br == "offset" {
                    z
                } else {
                    (1.0 / (1.0 + (-z).exp())).clamp(1e-4, 1.0 - 1e-4)
                };
            }
        }
        maps.push(m);
    }
    let size = maps.pop().unwrap();
    let offset = maps.pop().unwrap();
    let score = maps.pop().unwrap();
    (tok, score, size, offset)
}
