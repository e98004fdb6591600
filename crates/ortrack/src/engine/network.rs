//! [`FastNetwork`]: the ORTrack forward pass on pre-packed weights and buffers
//! allocated once.
//!
//! Data layout: the token sequence is row-major `[T, D]` (T = 64 + 256 tokens for
//! the paper's models), so the backbone is a chain of `[T, K] x [K, N]` products.
//! The head works channels-last (`[H*W, C]`), which is exactly the layout of the
//! search tokens, so its 3x3 convolutions (Winograd, or im2col + GEMM on odd map
//! sides) need no transpose.
//!
//! Fusions (each saves a pass over a `[T, D]` or larger buffer):
//! - patch embedding: the position embedding and the conv bias are the GEMM's
//!   starting value, and block 0's LayerNorm runs on each thread's rows as soon as
//!   they are done;
//! - attention: the 1/sqrt(d) scale is folded into the q rows of the qkv weights;
//!   per head and per 32-query block, the scores (32 x T) are computed, turned into
//!   the softmax's numerators `exp(s - max)` and multiplied by V while they sit in
//!   cache, and the 32 x head-width product is divided by the row sums (not the
//!   32 x T numerators);
//! - projection and fc2: bias and residual add in the GEMM epilogue, then the next
//!   LayerNorm (norm2, the next block's norm1, or the final norm) on the same rows;
//! - fc1: bias + exact GELU on each output tile while it is in L1; for EVA-02's
//!   SwiGLU, both input projections are one GEMM (the packed `fc1`) and the gate
//!   `silu(gate) * value` is applied as each value tile is stored, into the gate
//!   columns, which fc2 then reads in place (row stride 2 x hidden);
//! - head: BatchNorm folded into the 3x3 convolutions (f64 arithmetic at load),
//!   Winograd F(2x2, 3x3) for them when the map side is even ([`super::winograd`]),
//!   ReLU after the output transform, the three branches' first convolutions (which
//!   share their input) as one convolution with 3 x 256 outputs, and their later
//!   convolutions as one Winograd batch per layer.
//!
//! Threads: every GEMM of a block splits the tokens by rows over the pool, the same
//! split each time, so a thread keeps its own rows from qkv through fc2 (the MLP's
//! `[T, 4D]` hidden rows never cross cores; splitting fc1 by weight panels instead
//! was ~3% slower at 2 threads). Attention is split by (head, query block).

use std::time::Instant;

use super::gemm::{checked_product, split, Activation, Gemm, MatMul, PackedB, SendPtr};
use super::kernels;
use super::params::ParamSource;
use super::pool::Workers;
use super::qgemm::{PackedQ, QGemm, QMatMul, QRows, QRowsWriter, QView};
use super::winograd::{self, WinogradConv3x3, WinogradJob, WinogradScratch};
use super::{EngineError, Precision};
use crate::isa::Isa;
use crate::network::schema::HEAD_BRANCHES;
use crate::network::{
    check_inputs, BackboneFamily, HeadMaps, ModelConfig, NetworkError, TrackingNetwork,
};

/// LayerNorm epsilon of the ViT blocks and final norm.
const LN_EPS: f32 = 1e-6;
/// BatchNorm2d epsilon of the head.
const BN_EPS: f64 = 1e-5;
/// Query rows per attention task, about: the rows are cut into `ceil(rows / 32)`
/// blocks of whole microkernel tiles (`split` in units of the tile height `mr`), so
/// only the last block ends in a partial tile (with blocks of exactly 32 rows, AVX2's
/// 6-row tiles left a 2-row tile in every block).
const QUERY_BLOCK: usize = 32;
/// The most rows a block can get: `ceil(32 / mr) mr <= 32 + mr - 1` (`mr <= 8`).
pub(super) const QUERY_BLOCK_MAX: usize = QUERY_BLOCK + 7;
/// Clamp of the score and size maps (`clamp(sigmoid, 1e-4, 1 - 1e-4)`).
const SIGMOID_CLAMP: f32 = 1e-4;

struct Block {
    ln1_g: Vec<f32>,
    ln1_b: Vec<f32>,
    qkv: Linear,
    proj: Linear,
    ln2_g: Vec<f32>,
    ln2_b: Vec<f32>,
    fc1: Linear,
    fc2: Linear,
}

/// A block's linear layer in the network's precision.
enum Linear {
    F32(PackedB),
    I8(PackedQ),
}

impl Linear {
    /// Packs a PyTorch `Linear` weight `[n, k]` and its bias.
    fn new(isa: Isa, precision: Precision, w: &[f32], n: usize, k: usize, bias: &[f32]) -> Self {
        match precision {
            Precision::Fp32 => Linear::F32(PackedB::from_linear(isa, w, n, k, Some(bias))),
            Precision::Int8 => Linear::I8(PackedQ::from_linear(w, n, k, Some(bias))),
        }
    }

    /// `C[m x n] (+)= act(A W^T + bias)` split by rows, then `after` on each task's
    /// rows. The fp32 layer reads `a` (row stride `lda`); the int8 one reads `aq`,
    /// the same rows quantised.
    #[allow(clippy::too_many_arguments)]
    fn run_rows<F>(
        &self,
        g: &Gemm,
        qg: &QGemm,
        m: usize,
        (a, lda): (&[f32], usize),
        aq: Option<QView<'_>>,
        c: &mut [f32],
        ldc: usize,
        accumulate: bool,
        act: Activation,
        pool: &Workers,
        after: F,
    ) where
        F: Fn(std::ops::Range<usize>, &mut [f32]) + Sync,
    {
        match self {
            Linear::F32(b) => {
                let mm = MatMul {
                    m,
                    a,
                    lda,
                    b,
                    ldc,
                    accumulate,
                    act,
                };
                g.run_par_rows(&mm, c, pool, after);
            }
            Linear::I8(b) => {
                let a = aq.expect("an int8 layer is given its quantised input");
                let mm = QMatMul {
                    m,
                    a,
                    b,
                    ldc,
                    accumulate,
                    act,
                };
                qg.run_par_rows(&mm, c, pool, after);
            }
        }
    }
}

/// The int8 network's quantised activations: the inputs of qkv / fc1 (LayerNorm
/// outputs), of proj (attention outputs) and of fc2 (GELU / SwiGLU outputs), and
/// attention's operands.
struct QuantBuffers {
    h: QRows,
    attn: QRows,
    mlp: QRows,
    att: QuantAttention,
}

/// Attention's second product in int8, per head: `P V` with the probabilities per
/// query row as unsigned bytes (zero point 0, the row's largest probability at 255,
/// written by the softmax) and V per channel (7 bits). The scores `Q K^T` stay fp32:
/// the softmax turns an absolute error of the logits into a relative error of the
/// probabilities, and quantising Q and K (8 / 7 bits) lost tracking accuracy on the
/// bench seeds (14 sequences down, 3 up; docs/performance-log.md), where `P V` alone
/// did not.
pub(super) struct QuantAttention {
    /// Per head: V (`T x hd`, per channel), packed per frame, zero point 0.
    v: Vec<PackedQ>,
    /// Per worker thread: one `QUERY_BLOCK_MAX x T` block of quantised probabilities.
    p: Vec<QRows>,
}

struct OutConv {
    /// `[c, cin]`.
    w: Vec<f32>,
    b: Vec<f32>,
    c: usize,
}

struct Params {
    patch: PackedB,
    /// `[T, D]`: position embedding + patch-embedding bias, the patch GEMM's start value.
    pos_bias: Vec<f32>,
    blocks: Vec<Block>,
    /// The final LayerNorm's weight and bias (none in EVA-02).
    norm: Option<(Vec<f32>, Vec<f32>)>,
    /// fc1's activation: GELU, or SwiGLU (EVA-02).
    mlp_act: Activation,
    /// The three branches' first 3x3 convolutions side by side (N = 3 x widths[0]).
    conv1: Conv3x3,
    /// Per branch: convolutions 2, 3, 4.
    convs: Vec<Vec<Conv3x3>>,
    out: Vec<OutConv>,
}

struct Buffers {
    /// im2col scratch (patches, then the head's 3x3 windows).
    cols: Vec<f32>,
    /// Residual stream `[T, D]`.
    x: Vec<f32>,
    /// LayerNorm output `[T, D]` (input of qkv / fc1).
    h: Vec<f32>,
    /// `[T, 3D]`.
    qkv: Vec<f32>,
    /// Concatenated head outputs `[T, D]`.
    attn: Vec<f32>,
    /// fc1's output `[T, fc1 width]` (SwiGLU: the result in the first half of each row).
    mlp: Vec<f32>,
    /// Per head: K^T (`hd x T`) and V (`T x hd`, fp32 precision only), packed per frame.
    kt: Vec<PackedB>,
    v: Vec<PackedB>,
    /// Per worker thread: one `QUERY_BLOCK_MAX x T` score block.
    scores: Vec<f32>,
    /// Final LayerNorm output `[T, D]` (`backbone_feat`).
    feat: Vec<f32>,
    /// Winograd transforms of the head's convolutions.
    winograd: WinogradScratch,
    /// Quantised activations (int8 precision only).
    q: Option<QuantBuffers>,
    /// Head activations after conv1: `[S, 3 w0]` (the branches side by side).
    head1: Vec<f32>,
    /// Outputs of conv2, conv3, conv4: the three branches' `[S, w]` maps one after another.
    head2: Vec<f32>,
    head3: Vec<f32>,
    head4: Vec<f32>,
}

/// Intermediate tensors of one forward pass, for parity checks (row-major `[T, D]`).
#[derive(Debug, Clone, Default)]
pub struct Trace {
    /// Input of block 0: `[z + pos_embed_z; x + pos_embed_x]`.
    pub tokens_in: Vec<f32>,
    /// Output of block 0.
    pub block0_out: Vec<f32>,
    /// Output of the last block, before the final LayerNorm.
    pub block_last_out: Vec<f32>,
    /// After the final LayerNorm (`backbone_feat`).
    pub backbone_feat: Vec<f32>,
}

/// The fast CPU ORTrack network.
pub struct FastNetwork {
    cfg: ModelConfig,
    precision: Precision,
    gemm: Gemm,
    qgemm: QGemm,
    isa: Isa,
    workers: Workers,
    p: Params,
    b: Buffers,
    times: Vec<f64>,
}

impl std::fmt::Debug for FastNetwork {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FastNetwork")
            .field("cfg", &self.cfg)
            .field("isa", &self.isa)
            .field("precision", &self.precision)
            .field("threads", &self.workers.threads())
            .finish_non_exhaustive()
    }
}

/// One of the head's 3x3 / pad 1 convolutions with its folded BatchNorm and ReLU:
/// Winograd F(2x2, 3x3) when the map side is even (the paper's 16, the demo's 8),
/// else im2col + GEMM.
enum Conv3x3 {
    Im2col { w: PackedB, cin: usize },
    Winograd(WinogradConv3x3),
}

impl Conv3x3 {
    /// From the folded `[cout, 9 cin]` filters (im2col column order) and bias.
    /// `precision` applies to the Winograd form; odd map sides (im2col) run fp32.
    #[allow(clippy::too_many_arguments)]
    fn new(
        isa: Isa,
        precision: Precision,
        fs: usize,
        w: &[f32],
        b: &[f32],
        cin: usize,
        cout: usize,
    ) -> Self {
        if fs.is_multiple_of(2) {
            Conv3x3::Winograd(WinogradConv3x3::new(isa, precision, w, b, cin, cout))
        } else {
            Conv3x3::Im2col {
                w: PackedB::from_linear(isa, w, cout, 9 * cin, Some(b)),
                cin,
            }
        }
    }

    /// Layer `l` of the head's convolutions after conv1 (0: conv2) for the three
    /// branches: branch `i` reads `src[off[i]..]` at row stride `ld` and writes the
    /// `i`-th third of `dst` (packed `[fs*fs, cout]` maps). One Winograd batch, so
    /// the branches share the parallel phases.
    #[allow(clippy::too_many_arguments)]
    fn run_branches(
        g: Gemm,
        nt: &Workers,
        fs: usize,
        convs: &[Vec<Conv3x3>],
        l: usize,
        src: &[f32],
        ld: usize,
        off: [usize; 3],
        dst: &mut [f32],
        cols: &mut [f32],
        scratch: &mut WinogradScratch,
    ) {
        let per = dst.len() / 3;
        let mut outs = dst.chunks_exact_mut(per);
        let mut outs: [&mut [f32]; 3] = std::array::from_fn(|_| outs.next().expect("3 branches"));
        let wino: Option<[&WinogradConv3x3; 3]> = match [&convs[0][l], &convs[1][l], &convs[2][l]] {
            [Conv3x3::Winograd(a), Conv3x3::Winograd(b), Conv3x3::Winograd(c)] => Some([a, b, c]),
            _ => None,
        };
        match wino {
            Some(cv) => {
                let [d0, d1, d2] = outs;
                let mut jobs = [(cv[0], d0), (cv[1], d1), (cv[2], d2)]
                    .into_iter()
                    .zip(off)
                    .map(|((conv, dst), o)| WinogradJob {
                        conv,
                        src: &src[o..],
                        ld,
                        ldc: conv.cout(),
                        dst,
                    });
                let mut jobs: [WinogradJob<'_>; 3] =
                    std::array::from_fn(|_| jobs.next().expect("3 branches"));
                winograd::run_batch(&g, nt, fs, &mut jobs, true, scratch);
            }
            None => {
                for (bi, out) in outs.iter_mut().enumerate() {
                    convs[bi][l].run(g, nt, fs, &src[off[bi]..], ld, out, cols, scratch);
                }
            }
        }
    }

    /// `dst = relu(conv(src) + b)`: `src` is `[fs*fs, cin]` at row stride `ld`, `dst`
    /// `[fs*fs, cout]` packed (row stride `cout`).
    #[allow(clippy::too_many_arguments)]
    fn run(
        &self,
        g: Gemm,
        nt: &Workers,
        fs: usize,
        src: &[f32],
        ld: usize,
        dst: &mut [f32],
        cols: &mut [f32],
        scratch: &mut WinogradScratch,
    ) {
        match self {
            Conv3x3::Winograd(c) => {
                c.run(&g, nt, fs, src, ld, dst, c.cout(), true, scratch);
            }
            Conv3x3::Im2col { w, cin } => {
                let s = fs * fs;
                im2col3x3(nt, src, ld, *cin, fs, cols);
                let mm = MatMul {
                    m: s,
                    a: &cols[..s * 9 * cin],
                    lda: 9 * cin,
                    b: w,
                    ldc: w.n(),
                    accumulate: false,
                    act: Activation::Relu,
                };
                g.run_par(&mm, dst, nt);
            }
        }
    }
}

/// Channels-last 3x3 / pad 1 im2col: `src` is `[fs*fs, c]` at row stride `ld`,
/// `dst` is `[fs*fs, 9c]` with column `(ky*3 + kx)*c + ch`.
fn im2col3x3(pool: &Workers, src: &[f32], ld: usize, c: usize, fs: usize, dst: &mut [f32]) {
    // The bound the raw slices below rely on: `fs` rows of pixels, `row_len = 9 fs c`
    // values each, fit in `dst` (overflow-checked: a wrapped product would pass any
    // length; the whole product not overflowing, neither does `row_len`).
    let fits = checked_product(&[fs, fs, 9, c]).is_some_and(|n| dst.len() >= n);
    assert!(fits, "im2col output too short for fs x fs x 9c");
    let row_len = fs * 9 * c;
    let dp = SendPtr(dst.as_mut_ptr());
    pool.run(fs, |y, _| {
        // SAFETY: task y alone takes values y*row_len..(y+1)*row_len (pixel row y of
        // the output), within `dst` as y < fs and fs x row_len <= dst.len() (asserted).
        let out = unsafe { std::slice::from_raw_parts_mut(dp.get().add(y * row_len), row_len) };
        for x in 0..fs {
            for ky in 0..3 {
                for kx in 0..3 {
                    let o = (x * 9 + ky * 3 + kx) * c;
                    let d = &mut out[o..o + c];
                    let (sy, sx) = (y as isize + ky as isize - 1, x as isize + kx as isize - 1);
                    if sy < 0 || sx < 0 || sy >= fs as isize || sx >= fs as isize {
                        d.fill(0.0);
                    } else {
                        let s = (sy as usize * fs + sx as usize) * ld;
                        d.copy_from_slice(&src[s..s + c]);
                    }
                }
            }
        }
    });
}

/// Patch im2col of one row of patches `py` of a CHW image of side `size` into
/// `dst`, its `grid` rows of `[3 p p]` (column `ch*p*p + ky*p + kx`, the Conv2d
/// weight's flattening).
fn im2col_patch_row(img: &[f32], size: usize, p: usize, py: usize, dst: &mut [f32]) {
    let g = size / p;
    let k = 3 * p * p;
    for px in 0..g {
        let row = &mut dst[px * k..(px + 1) * k];
        for ch in 0..3 {
            for ky in 0..p {
                let s = ch * size * size + (py * p + ky) * size + px * p;
                let o = ch * p * p + ky * p;
                row[o..o + p].copy_from_slice(&img[s..s + p]);
            }
        }
    }
}

fn owned(src: &dyn ParamSource, name: &str, shape: &[usize]) -> Result<Vec<f32>, EngineError> {
    Ok(src.param(name, shape)?.to_vec())
}

impl FastNetwork {
    /// Builds the network for `cfg` from `src` (official key names), packing every
    /// weight for this CPU's best instruction set, with a pool of `threads` threads.
    pub fn new(
        cfg: &ModelConfig,
        src: &dyn ParamSource,
        threads: usize,
    ) -> Result<Self, EngineError> {
        Self::with_isa(cfg, src, threads, Isa::detect())
    }

    /// As [`FastNetwork::new`] on the instruction set `isa` (a detected token,
    /// possibly lowered with [`Isa::capped`]).
    pub fn with_isa(
        cfg: &ModelConfig,
        src: &dyn ParamSource,
        threads: usize,
        isa: Isa,
    ) -> Result<Self, EngineError> {
        Self::with_precision(cfg, src, threads, isa, Precision::Fp32)
    }

    /// As [`FastNetwork::with_isa`] with the blocks' linear layers in `precision`
    /// ([`Precision::Int8`]: weights quantised per output channel here, activations
    /// per token on the fly; see [`Precision`]).
    pub fn with_precision(
        cfg: &ModelConfig,
        src: &dyn ParamSource,
        threads: usize,
        isa: Isa,
        precision: Precision,
    ) -> Result<Self, EngineError> {
        validate(cfg)?;
        if threads > super::MAX_THREADS {
            return Err(EngineError::ThreadPool(format!(
                "{threads} threads requested; the engine runs on at most {}",
                super::MAX_THREADS
            )));
        }
        let threads = threads.max(1);
        let d = cfg.embed_dim;
        let t = cfg.num_tokens();
        let (tz, ts) = (cfg.num_template_tokens(), cfg.num_search_tokens());
        let p = cfg.patch_size;
        let hd = cfg.head_dim();
        let (hid, fc1w) = (cfg.mlp_hidden(), cfg.mlp_fc1_width());
        let eva = cfg.family == BackboneFamily::Eva;
        let fs = cfg.search_feat_size();
        let s = fs * fs;
        let widths = cfg.head_widths();

        // Patch embedding.
        let pw = src.param("backbone.patch_embed.proj.weight", &[d, 3, p, p])?;
        let pb = src.param("backbone.patch_embed.proj.bias", &[d])?;
        let patch = PackedB::from_linear(isa, pw, d, 3 * p * p, None);
        let pz = src.param("backbone.pos_embed_z", &[1, tz, d])?;
        let px = src.param("backbone.pos_embed_x", &[1, ts, d])?;
        let mut pos_bias = Vec::with_capacity(t * d);
        for row in pz.chunks_exact(d).chain(px.chunks_exact(d)) {
            pos_bias.extend(row.iter().zip(pb).map(|(a, b)| a + b));
        }

        // Blocks. The attention scale is folded into q's weights and bias
        // (exact when head_dim is a power of 4, as 64 is: scale 0.125).
        let scale = (hd as f32).powf(-0.5);
        let mut blocks = Vec::with_capacity(cfg.depth);
        for i in 0..cfg.depth {
            let n = |s: &str| format!("backbone.blocks.{i}.{s}");
            let mut qkv_w = owned(src, &n("attn.qkv.weight"), &[3 * d, d])?;
            let mut qkv_b = if eva {
                // EVA-02: q and v biases, none for k (a zero buffer in the reference).
                let mut b = vec![0.0; 3 * d];
                b[..d].copy_from_slice(src.param(&n("attn.q_bias"), &[d])?);
                b[2 * d..].copy_from_slice(src.param(&n("attn.v_bias"), &[d])?);
                b
            } else {
                owned(src, &n("attn.qkv.bias"), &[3 * d])?
            };
            qkv_w[..d * d].iter_mut().for_each(|v| *v *= scale);
            qkv_b[..d].iter_mut().for_each(|v| *v *= scale);
            blocks.push(Block {
                ln1_g: owned(src, &n("norm1.weight"), &[d])?,
                ln1_b: owned(src, &n("norm1.bias"), &[d])?,
                qkv: Linear::new(isa, precision, &qkv_w, 3 * d, d, &qkv_b),
                proj: Linear::new(
                    isa,
                    precision,
                    src.param(&n("attn.proj.weight"), &[d, d])?,
                    d,
                    d,
                    src.param(&n("attn.proj.bias"), &[d])?,
                ),
                ln2_g: owned(src, &n("norm2.weight"), &[d])?,
                ln2_b: owned(src, &n("norm2.bias"), &[d])?,
                fc1: Linear::new(
                    isa,
                    precision,
                    src.param(&n("mlp.fc1.weight"), &[fc1w, d])?,
                    fc1w,
                    d,
                    src.param(&n("mlp.fc1.bias"), &[fc1w])?,
                ),
                fc2: Linear::new(
                    isa,
                    precision,
                    src.param(&n("mlp.fc2.weight"), &[d, hid])?,
                    d,
                    hid,
                    src.param(&n("mlp.fc2.bias"), &[d])?,
                ),
            });
        }
        let norm = if cfg.has_final_norm() {
            Some((
                owned(src, "backbone.norm.weight", &[d])?,
                owned(src, "backbone.norm.bias", &[d])?,
            ))
        } else {
            None
        };
        let mlp_act = if eva {
            Activation::SwiGlu { hidden: hid }
        } else {
            Activation::Gelu
        };

        // Head: fold BN, reorder to im2col columns, fuse the branches' conv1.
        let mut conv1_w: Vec<f32> = Vec::with_capacity(3 * widths[0] * 9 * d);
        let mut conv1_b: Vec<f32> = Vec::with_capacity(3 * widths[0]);
        let mut convs = Vec::with_capacity(3);
        let mut out = Vec::with_capacity(3);
        for br in HEAD_BRANCHES {
            let mut cin = d;
            let mut rest = Vec::with_capacity(3);
            for (l, &cout) in widths.iter().enumerate() {
                let (w, b) =
                    folded_conv3x3(src, &format!("box_head.conv{}_{br}", l + 1), cin, cout)?;
                if l == 0 {
                    conv1_w.extend_from_slice(&w);
                    conv1_b.extend_from_slice(&b);
                } else {
                    rest.push(Conv3x3::new(isa, precision, fs, &w, &b, cin, cout));
                }
                cin = cout;
            }
            convs.push(rest);
            let c = if br == "ctr" { 1 } else { 2 };
            out.push(OutConv {
                w: owned(src, &format!("box_head.conv5_{br}.weight"), &[c, cin, 1, 1])?,
                b: owned(src, &format!("box_head.conv5_{br}.bias"), &[c])?,
                c,
            });
        }
        let conv1 = Conv3x3::new(isa, precision, fs, &conv1_w, &conv1_b, d, 3 * widths[0]);

        let cols = (t * 3 * p * p).max(s * 9 * d).max(s * 9 * widths[0]);
        let b = Buffers {
            cols: vec![0.0; cols],
            x: vec![0.0; t * d],
            h: vec![0.0; t * d],
            qkv: vec![0.0; t * 3 * d],
            attn: vec![0.0; t * d],
            mlp: vec![0.0; t * fc1w],
            kt: (0..cfg.num_heads)
                .map(|_| PackedB::zeros(isa, hd, t))
                .collect(),
            // int8 keeps its V in `q.att`.
            v: match precision {
                Precision::Fp32 => (0..cfg.num_heads)
                    .map(|_| PackedB::zeros(isa, t, hd))
                    .collect(),
                Precision::Int8 => Vec::new(),
            },
            scores: vec![0.0; threads * QUERY_BLOCK_MAX * t],
            feat: vec![0.0; t * d],
            // The largest Winograd batches: conv1 (d in, 3 w0 out) and the three
            // branches' conv2 (3 w0 in, 3 w1 out).
            winograd: WinogradScratch::new(
                if fs.is_multiple_of(2) { fs } else { 0 },
                d.max(3 * widths[0]),
                3 * widths[0],
            ),
            q: (precision == Precision::Int8).then(|| QuantBuffers {
                h: QRows::zeros(t, d),
                attn: QRows::zeros(t, d),
                mlp: QRows::zeros(t, hid),
                att: QuantAttention {
                    v: (0..cfg.num_heads)
                        .map(|_| PackedQ::zeros(t, hd, 0))
                        .collect(),
                    p: (0..threads)
                        .map(|_| QRows::zeros(QUERY_BLOCK_MAX, t))
                        .collect(),
                },
            }),
            head1: vec![0.0; s * 3 * widths[0]],
            head2: vec![0.0; 3 * s * widths[1]],
            head3: vec![0.0; 3 * s * widths[2]],
            head4: vec![0.0; 3 * s * widths[3]],
        };
        let workers = Workers::new(threads)
            .map_err(|e| EngineError::ThreadPool(format!("cannot start {threads} threads: {e}")))?;
        let n_stages = stage_count(cfg.depth);
        Ok(Self {
            cfg: cfg.clone(),
            precision,
            gemm: Gemm::new(isa),
            qgemm: QGemm::new(isa),
            isa,
            workers,
            p: Params {
                patch,
                pos_bias,
                blocks,
                norm,
                mlp_act,
                conv1,
                convs,
                out,
            },
            b,
            times: vec![0.0; n_stages],
        })
    }

    /// The instruction set the kernels run with.
    pub fn isa(&self) -> Isa {
        self.isa
    }

    /// The precision of the blocks' linear layers.
    pub fn precision(&self) -> Precision {
        self.precision
    }

    /// The int8 kernel family the network runs ([`Precision::Int8`]), `None` in fp32.
    pub fn int8_kernels(&self) -> Option<super::Int8Kernels> {
        (self.precision == Precision::Int8).then(|| self.qgemm.family())
    }

    /// Size of the thread pool.
    pub fn threads(&self) -> usize {
        self.workers.threads()
    }

    /// Seconds each stage of the last forward pass took, with the stage names
    /// (patch embedding, each block's parts, the head).
    pub fn last_profile(&self) -> Vec<(String, f64)> {
        (0..self.times.len())
            .map(|i| (stage_name(i, self.cfg.depth), self.times[i]))
            .collect()
    }

    /// One forward pass that also returns the intermediate token tensors
    /// (allocates; for parity checks only).
    pub fn forward_traced(
        &mut self,
        template: &[f32],
        search: &[f32],
        out: &mut HeadMaps,
    ) -> Result<Trace, NetworkError> {
        let mut trace = Trace::default();
        self.forward_dispatch(template, search, out, Some(&mut trace))?;
        Ok(trace)
    }

    fn forward_dispatch(
        &mut self,
        template: &[f32],
        search: &[f32],
        out: &mut HeadMaps,
        trace: Option<&mut Trace>,
    ) -> Result<(), NetworkError> {
        check_inputs(&self.cfg, template, search)?;
        // Workers spin between the pass's ~100 parallel regions, park after it.
        self.workers.set_hot(true);
        self.forward_impl(template, search, out, trace);
        self.workers.set_hot(false);
        Ok(())
    }

    fn forward_impl(
        &mut self,
        template: &[f32],
        search: &[f32],
        out: &mut HeadMaps,
        mut trace: Option<&mut Trace>,
    ) {
        let cfg = &self.cfg;
        let (d, t, nt) = (cfg.embed_dim, cfg.num_tokens(), &self.workers);
        let (tz, p) = (cfg.num_template_tokens(), cfg.patch_size);
        let (heads, hd, fc1w) = (cfg.num_heads, cfg.head_dim(), cfg.mlp_fc1_width());
        let hid = cfg.mlp_hidden();
        let (g, qg) = (self.gemm, self.qgemm);
        let isa = self.isa;
        let Params {
            patch,
            pos_bias,
            blocks,
            norm,
            mlp_act,
            conv1,
            convs,
            out: outc,
        } = &self.p;
        let Buffers {
            cols,
            x,
            h,
            qkv,
            attn,
            mlp,
            kt,
            v,
            scores,
            feat,
            winograd,
            q,
            head1,
            head2,
            head3,
            head4,
        } = &mut self.b;
        let (mut hq, mut aq, mut mq, mut attq) = match q {
            Some(QuantBuffers { h, attn, mlp, att }) => (Some(h), Some(attn), Some(mlp), Some(att)),
            None => (None, None, None, None),
        };
        let times = &mut self.times;
        let mut clock = Instant::now();
        let mut stage = 0usize;
        let mut lap = |times: &mut Vec<f64>, stage: &mut usize| {
            let now = Instant::now();
            times[*stage] = (now - clock).as_secs_f64();
            clock = now;
            *stage += 1;
        };

        // Patch embedding (template tokens first), + pos + bias, then block 0's norm1.
        let k = 3 * p * p;
        // im2col of both crops and the GEMM's start value (pos + bias), one task per
        // row of patches (template rows first).
        {
            let (gz, gs) = (cfg.template_size / p, cfg.search_size / p);
            let (cp, xp) = (SendPtr(cols.as_mut_ptr()), SendPtr(x.as_mut_ptr()));
            nt.run(gz + gs, |r, _| {
                let (img, size, py, tok0) = if r < gz {
                    (template, cfg.template_size, r, r * gz)
                } else {
                    (search, cfg.search_size, r - gz, tz + (r - gz) * gs)
                };
                let n = size / p;
                // SAFETY: task r alone writes tokens tok0..tok0+n (<= T) of cols and x,
                // which hold T rows of k and of d (sizes `validate` checked for overflow).
                let (dst, xr) = unsafe {
                    (
                        std::slice::from_raw_parts_mut(cp.get().add(tok0 * k), n * k),
                        std::slice::from_raw_parts_mut(xp.get().add(tok0 * d), n * d),
                    )
                };
                im2col_patch_row(img, size, p, py, dst);
                xr.copy_from_slice(&pos_bias[tok0 * d..(tok0 + n) * d]);
            });
        }
        let hp = SendPtr(h.as_mut_ptr());
        let mm = MatMul {
            m: t,
            a: &cols[..t * k],
            lda: k,
            b: patch,
            ldc: d,
            accumulate: true,
            act: Activation::None,
        };
        // SAFETY: the GEMM's tasks get disjoint row ranges within 0..T, once each;
        // `hp` is the `[T, d]` buffer `h` (T x d values: `validate` checked the size)
        // and `hq` holds T rows; neither is otherwise accessed during the product.
        let after = unsafe {
            ln_rows(
                isa,
                d,
                Some((&blocks[0].ln1_g, &blocks[0].ln1_b)),
                hp,
                hq.as_deref_mut().map(|q| (q.writer(), 0)),
            )
        };
        g.run_par_rows(&mm, x, nt, after);
        if let Some(tr) = trace.as_deref_mut() {
            tr.tokens_in = x.clone();
        }
        lap(times, &mut stage);

        // The head reads only the search tokens, so after the last block's qkv
        // (template keys and values are still needed) its queries, projection and
        // MLP run on the search rows alone (rows tz..t), 20% of that block's work.
        // The traced pass keeps every row, as the parity fixtures hold them all.
        let trim = trace.is_none();
        for (bi, blk) in blocks.iter().enumerate() {
            let last = bi + 1 == blocks.len();
            let r0 = if last && trim { tz } else { 0 };
            let rows = t - r0;
            // qkv
            blk.qkv.run_rows(
                &g,
                &qg,
                t,
                (h, d),
                hq.as_deref().map(|q| q.rows_from(0)),
                qkv,
                3 * d,
                false,
                Activation::None,
                nt,
                |_, _| {},
            );
            lap(times, &mut stage);

            // attention: pack K^T and V per head, then per (head, query block).
            let values = match attq.as_deref_mut() {
                Some(att) => Values::Int8(att),
                None => Values::Fp32(v),
            };
            attention(
                isa,
                (&g, &qg),
                nt,
                kt,
                values,
                qkv,
                attn,
                scores,
                (t, d, heads, hd),
                r0,
            );
            // int8: the projection's input, quantised per token.
            if let Some(aq) = aq.as_deref_mut() {
                let (w, attn_r): (QRowsWriter, &[f32]) = (aq.writer(), attn);
                let tasks = nt.threads();
                nt.run(tasks, |task, _| {
                    for r in split(rows, tasks, task, 1) {
                        let r = r0 + r;
                        // SAFETY: task `task` alone quantises its share of the rows.
                        unsafe { w.quantize_row(isa, r, &attn_r[r * d..(r + 1) * d]) };
                    }
                });
            }
            lap(times, &mut stage);

            // x += attn proj, then norm2 -> h (rows r0..t).
            // SAFETY: r0 <= t rows of the `[T, d]` buffer behind `hp`.
            let hp_r0 = SendPtr(unsafe { hp.get().add(r0 * d) });
            // SAFETY: the GEMM's tasks get disjoint ranges of its t - r0 rows, once
            // each: rows r0.. of `h` behind `hp_r0` and of `hq` (T rows), neither
            // otherwise accessed during the product.
            let after = unsafe {
                ln_rows(
                    isa,
                    d,
                    Some((&blk.ln2_g, &blk.ln2_b)),
                    hp_r0,
                    hq.as_deref_mut().map(|q| (q.writer(), r0)),
                )
            };
            blk.proj.run_rows(
                &g,
                &qg,
                rows,
                (&attn[r0 * d..], d),
                aq.as_deref().map(|q| q.rows_from(r0)),
                &mut x[r0 * d..],
                d,
                true,
                Activation::None,
                nt,
                after,
            );
            lap(times, &mut stage);

            // MLP: fc1 + GELU, or SwiGLU (fc2 reads the gate columns of each row);
            // int8: each task then quantises its rows of fc2's input.
            let mqw = mq.as_deref_mut().map(|q| q.writer());
            blk.fc1.run_rows(
                &g,
                &qg,
                rows,
                (&h[r0 * d..], d),
                hq.as_deref().map(|q| q.rows_from(r0)),
                &mut mlp[..rows * fc1w],
                fc1w,
                false,
                *mlp_act,
                nt,
                |rr, c| {
                    if let Some(w) = mqw {
                        for (i, r) in rr.enumerate() {
                            // SAFETY: these rows are this task's alone.
                            unsafe { w.quantize_row(isa, r, &c[i * fc1w..i * fc1w + hid]) };
                        }
                    }
                },
            );
            lap(times, &mut stage);

            // x += fc2, then the next norm (next block's norm1, or the final norm;
            // EVA-02 has none: backbone_feat is the last block's output).
            let (ln, dst, qn) = if last {
                (
                    norm.as_ref().map(|(g, b)| (&g[..], &b[..])),
                    SendPtr(feat[r0 * d..].as_mut_ptr()),
                    None,
                )
            } else {
                (
                    Some((&blocks[bi + 1].ln1_g[..], &blocks[bi + 1].ln1_b[..])),
                    hp,
                    hq.as_deref_mut().map(|q| (q.writer(), r0)),
                )
            };
            blk.fc2.run_rows(
                &g,
                &qg,
                rows,
                (mlp, fc1w),
                mq.as_deref().map(|q| q.rows_from(0)),
                &mut x[r0 * d..],
                d,
                true,
                Activation::None,
                nt,
                // SAFETY: the GEMM's tasks get disjoint ranges of its t - r0 rows,
                // once each: rows r0.. of `feat` (last block, r0 <= t) or of `h` and
                // `hq` (r0 = 0), T rows of d each, none otherwise accessed meanwhile.
                unsafe { ln_rows(isa, d, ln, dst, qn) },
            );
            if let Some(tr) = trace.as_deref_mut() {
                if bi == 0 {
                    tr.block0_out = x.clone();
                }
                if last {
                    tr.block_last_out = x.clone();
                }
            }
            lap(times, &mut stage);
        }
        if let Some(tr) = trace {
            tr.backbone_feat = feat.clone();
        }

        // Head on the search tokens (channels-last [S, D]).
        let fs = cfg.search_feat_size();
        let s = fs * fs;
        let w = cfg.head_widths();
        conv1.run(g, nt, fs, &feat[tz * d..], d, head1, cols, winograd);
        lap(times, &mut stage);

        out.feat_size = fs;
        out.score.resize(s, 0.0);
        out.size.resize(2 * s, 0.0);
        out.offset.resize(2 * s, 0.0);
        // conv2, conv3, conv4 of the three branches, one batch per layer; conv2
        // reads each branch's columns of head1.
        let c0 = [0, w[0], 2 * w[0]];
        Conv3x3::run_branches(
            g,
            nt,
            fs,
            convs,
            0,
            head1,
            3 * w[0],
            c0,
            head2,
            cols,
            winograd,
        );
        let o1 = [0, s * w[1], 2 * s * w[1]];
        Conv3x3::run_branches(g, nt, fs, convs, 1, head2, w[1], o1, head3, cols, winograd);
        let o2 = [0, s * w[2], 2 * s * w[2]];
        Conv3x3::run_branches(g, nt, fs, convs, 2, head3, w[2], o2, head4, cols, winograd);
        for (bi, oc) in outc.iter().enumerate() {
            let head_a = &head4[bi * s * w[3]..(bi + 1) * s * w[3]];
            // conv5 (1x1) and the output non-linearity, channel-major maps.
            let dst: &mut [f32] = match bi {
                0 => &mut out.score,
                1 => &mut out.offset,
                _ => &mut out.size,
            };
            let cin = w[3];
            for o in 0..oc.c {
                let wr = &oc.w[o * cin..(o + 1) * cin];
                for pos in 0..s {
                    let xr = &head_a[pos * cin..(pos + 1) * cin];
                    let z = oc.b[o] + xr.iter().zip(wr).map(|(a, b)| a * b).sum::<f32>();
                    dst[o * s + pos] = if bi == 1 {
                        z
                    } else {
                        (1.0 / (1.0 + (-z).exp())).clamp(SIGMOID_CLAMP, 1.0 - SIGMOID_CLAMP)
                    };
                }
            }
        }
        lap(times, &mut stage);
        debug_assert_eq!(stage, times.len());
    }
}

/// Attention's V operands: fp32 (one packed V per head), or int8 (V per channel and
/// the probabilities as bytes, see [`QuantAttention`]).
pub(super) enum Values<'a> {
    Fp32(&'a mut [PackedB]),
    Int8(&'a mut QuantAttention),
}

/// Attention of one block: `attn[r0..t]` = `softmax(q k^T) v` per head from the
/// `[T, 3D]` `qkv` rows (the attention scale is already in q), one task per (head,
/// block of about `QUERY_BLOCK` queries) with its score block softmaxed in cache. `kt` holds one fp32
/// K^T operand per head and `values` the V operands, both packed here per frame.
/// `dims` = `(T, D, heads, head dim)`; `scores` holds one `QUERY_BLOCK_MAX x T` block per
/// worker thread.
#[allow(clippy::too_many_arguments)]
pub(super) fn attention(
    isa: Isa,
    (g, qg): (&Gemm, &QGemm),
    nt: &Workers,
    kt: &mut [PackedB],
    mut values: Values<'_>,
    qkv: &[f32],
    attn: &mut [f32],
    scores: &mut [f32],
    (t, d, heads, hd): (usize, usize, usize, usize),
    r0: usize,
) {
    // The bounds the raw writes below rely on: every task's output block (rows of
    // its query block, columns hh hd..(hh + 1) hd) lies inside `attn` and no other
    // task's block, and each product with V is at most hd wide.
    assert!(
        checked_product(&[t, 3, d]).is_some_and(|n| qkv.len() >= n),
        "qkv too short"
    );
    assert!(
        checked_product(&[t, d]).is_some_and(|n| attn.len() >= n),
        "attn too short"
    );
    assert!(r0 <= t, "first row {r0} past {t} tokens");
    assert!(
        heads.checked_mul(hd).is_some_and(|w| w <= d),
        "{heads} heads of {hd} > {d}"
    );
    let blocks = checked_product(&[nt.threads(), QUERY_BLOCK_MAX, t]);
    assert!(
        blocks.is_some_and(|n| scores.len() >= n),
        "score blocks too short"
    );
    assert_eq!(kt.len(), heads);
    match &values {
        Values::Fp32(v) => assert!(v.len() == heads && v.iter().all(|v| v.n() <= hd)),
        Values::Int8(att) => assert!(
            att.v.len() == heads
                && att.v.iter().all(|v| v.n() <= hd)
                && att.p.len() >= nt.threads()
        ),
    }
    // Pack K^T and V, one task per (head, operand).
    {
        // The V operands by address (each task touches one).
        #[derive(Clone, Copy)]
        enum VPtr {
            Fp32(usize),
            Int8(usize),
        }
        let ktp = kt.as_mut_ptr() as usize;
        let vp = match &mut values {
            Values::Fp32(v) => VPtr::Fp32(v.as_mut_ptr() as usize),
            Values::Int8(att) => VPtr::Int8(att.v.as_mut_ptr() as usize),
        };
        nt.run(2 * heads, |i, _| {
            let hh = i / 2;
            let src = &qkv[if i % 2 == 0 { d } else { 2 * d } + hh * hd..];
            // Task i alone touches operand hh of K^T (even i) or of V (odd i); each
            // holds `heads` operands (asserted).
            match (i % 2, vp) {
                (0, _) => {
                    // SAFETY: as above, K^T's operand hh.
                    let k = unsafe { &mut *(ktp as *mut PackedB).add(hh) };
                    k.pack_strided(src, 1, 3 * d);
                }
                (_, VPtr::Int8(p)) => {
                    // SAFETY: as above, the int8 V operand hh.
                    let v = unsafe { &mut *(p as *mut PackedQ).add(hh) };
                    v.refill(isa, src, 3 * d, 1);
                }
                (_, VPtr::Fp32(p)) => {
                    // SAFETY: as above, the fp32 V operand hh.
                    let v = unsafe { &mut *(p as *mut PackedB).add(hh) };
                    v.pack_strided(src, 3 * d, 1);
                }
            }
        });
    }
    let rows = t - r0;
    let qb = rows.div_ceil(QUERY_BLOCK);
    let mr = isa.tile_rows();
    let kt: &[PackedB] = kt;
    // What the tasks read of the V operands (the probability blocks by address: one
    // per worker thread, each written by its thread alone).
    #[derive(Clone, Copy)]
    enum V<'a> {
        Fp32(&'a [PackedB]),
        Int8(&'a [PackedQ], usize),
    }
    let v = match values {
        Values::Fp32(v) => V::Fp32(v),
        Values::Int8(att) => V::Int8(&att.v, att.p.as_mut_ptr() as usize),
    };
    let sp = SendPtr(scores.as_mut_ptr());
    let ap = SendPtr(attn.as_mut_ptr());
    nt.run(heads * qb, |task, worker| {
        let (hh, qi) = (task / qb, task % qb);
        // Whole tiles per block: at most ceil(32 / mr) mr <= QUERY_BLOCK_MAX rows, and
        // at least one tile (qb <= the number of tiles, as mr <= 32).
        let blk = split(rows, qb, qi, mr);
        let (r, m) = (r0 + blk.start, blk.len());
        assert!(m <= QUERY_BLOCK_MAX, "query block of {m} rows");
        // SAFETY: one `QUERY_BLOCK_MAX x T` score block per worker thread (the buffer
        // holds one per thread, and m <= QUERY_BLOCK_MAX, both asserted), and a worker
        // runs one task at a time.
        let s = unsafe {
            std::slice::from_raw_parts_mut(sp.get().add(worker * QUERY_BLOCK_MAX * t), m * t)
        };
        let mm = MatMul {
            m,
            a: &qkv[r * 3 * d + hh * hd..],
            lda: 3 * d,
            b: &kt[hh],
            ldc: t,
            accumulate: false,
            act: Activation::None,
        };
        g.run(&mm, s);
        // SAFETY: task (hh, qi) alone writes rows r..r+m (within r0..T) and columns
        // hh*hd..(hh+1)*hd of the `[T, D]` output (asserted: `attn` holds T rows of D,
        // heads x hd <= D, each V at most hd wide).
        let out = unsafe { ap.get().add(r * d + hh * hd) };
        match v {
            V::Int8(vq, pp) => {
                // SAFETY: one probability block per worker thread (asserted), as above.
                let p = unsafe { &mut *(pp as *mut QRows).add(worker) };
                for (i, row) in s.chunks_exact_mut(t).enumerate() {
                    p.softmax_row(isa, i, row);
                }
                let mm = QMatMul {
                    m,
                    a: p.rows_from(0),
                    b: &vq[hh],
                    ldc: d,
                    accumulate: false,
                    act: Activation::None,
                };
                // SAFETY: `out` is this task's block (above).
                unsafe { qg.run_ptr(&mm, out) };
            }
            V::Fp32(v) => {
                // softmax(s) V = diag(1 / sum) (exp(s - max) V): the m x hd product
                // is divided, not the m x T probabilities.
                let mut inv = [0f32; QUERY_BLOCK_MAX];
                for (row, iv) in s.chunks_exact_mut(t).zip(&mut inv) {
                    *iv = 1.0 / kernels::softmax_numerator(isa, row);
                }
                let mm = MatMul {
                    m,
                    a: s,
                    lda: t,
                    b: &v[hh],
                    ldc: d,
                    accumulate: false,
                    act: Activation::None,
                };
                // SAFETY: `out` is this task's block (above).
                unsafe { g.run_ptr(&mm, out) };
                for (i, &iv) in inv[..m].iter().enumerate() {
                    // SAFETY: row i of this task's block: hd values at `out + i d`,
                    // written by the product above and by no other task.
                    let o = unsafe { std::slice::from_raw_parts_mut(out.add(i * d), hd) };
                    o.iter_mut().for_each(|x| *x *= iv);
                }
            }
        }
    });
}

/// The `after` step of a row-split GEMM: LayerNorm `(gamma, beta)` of the finished
/// rows of `src` into the same rows of `dst` (`[T, d]`), or a copy when `ln` is `None`;
/// with `q = (writer, r0)`, each result row `r` is also quantised into row `r0 + r`
/// (the int8 input of the next product).
///
/// # Safety
/// The returned closure writes through `dst` and `q` unchecked, so for as long as it
/// lives, every call `(rows, src)` must have: `dst` valid for writes of rows `rows`
/// (`d` values at `dst + r d` each) that no one else accesses meanwhile (calls that
/// run at the same time get disjoint rows), and with `q = (writer, r0)`, the writer's
/// `QRows` alive and not otherwise borrowed, and rows `r0 + r` quantised by no other
/// call at the same time (the row itself is bounds-checked). A row-split GEMM's
/// `after` gets each task's own row range, once.
unsafe fn ln_rows<'a>(
    isa: Isa,
    d: usize,
    ln: Option<(&'a [f32], &'a [f32])>,
    dst: SendPtr,
    q: Option<(QRowsWriter, usize)>,
) -> impl Fn(std::ops::Range<usize>, &mut [f32]) + Sync + 'a {
    move |rows, src| {
        for (i, r) in rows.enumerate() {
            // SAFETY: row r of `dst`, valid and this call's alone (the contract).
            let o = unsafe { std::slice::from_raw_parts_mut(dst.get().add(r * d), d) };
            let x = &src[i * d..(i + 1) * d];
            match ln {
                Some((gamma, beta)) => kernels::layer_norm(isa, x, gamma, beta, LN_EPS, o),
                None => o.copy_from_slice(x),
            }
            if let Some((w, r0)) = q {
                // SAFETY: the writer's rows alive and row r0 + r this call's alone
                // (the contract).
                unsafe { w.quantize_row(isa, r0 + r, o) };
            }
        }
    }
}

/// Number of profiled stages: patch embedding, 5 per block, head conv1, head branches.
fn stage_count(depth: usize) -> usize {
    1 + 5 * depth + 2
}

fn stage_name(i: usize, depth: usize) -> String {
    const PARTS: [&str; 5] = [
        "qkv",
        "attention (scores, softmax, x V)",
        "proj + residual + norm2",
        "fc1 + GELU / SwiGLU",
        "fc2 + residual + next norm",
    ];
    if i == 0 {
        "patch embedding + pos + norm1".to_string()
    } else if i <= 5 * depth {
        format!("block {:2} {}", (i - 1) / 5, PARTS[(i - 1) % 5])
    } else if i == 5 * depth + 1 {
        "head conv1 (3 branches fused)".to_string()
    } else {
        "head conv2..5 (3 branches)".to_string()
    }
}

/// Checks that `cfg` has shapes the engine (and the network) can represent.
fn validate(cfg: &ModelConfig) -> Result<(), EngineError> {
    let bad = |what: String| Err(EngineError::Config(what));
    cfg.validate().map_err(EngineError::Config)?;
    // Every buffer size the engine allocates, overflow-checked: the forward pass
    // writes the token rows (`T x D`, `T x 3 p^2`, ...) through raw pointers sized by
    // these products, and a wrapped one would allocate a buffer too short for them.
    let sizes = || -> Option<()> {
        let (p, d) = (cfg.patch_size, cfg.embed_dim);
        let (gz, gs) = (cfg.template_size / p, cfg.search_size / p);
        let t = gz.checked_mul(gz)?.checked_add(gs.checked_mul(gs)?)?;
        // The widest token row: qkv, a patch, or fc1 (at most 2 x ratio x D).
        let patch = checked_product(&[p, p, 3])?;
        let fc1 = checked_product(&[cfg.mlp_ratio, d, 2])?;
        t.checked_mul(d.checked_mul(3)?.max(patch).max(fc1))?;
        checked_product(&[t, super::MAX_THREADS, QUERY_BLOCK_MAX])?;
        // The head's maps and im2col windows (S = gs^2 pixels, widths <= head_channels).
        let head = d.max(cfg.head_channels.checked_mul(3)?).checked_mul(9)?;
        checked_product(&[gs, gs, head])?;
        // The inputs (3 x size^2 values each).
        let side = cfg.template_size.max(cfg.search_size);
        checked_product(&[side, side, 3])?;
        Some(())
    };
    if sizes().is_none() {
        return bad(format!("sizes in {cfg:?} overflow"));
    }
    Ok(())
}

/// A 3x3 conv + BatchNorm (eval) folded into one conv, as a `[cout, 9 cin]` matrix
/// in im2col column order `(ky*3 + kx)*cin + c`, and its bias. Folding in f64.
fn folded_conv3x3(
    src: &dyn ParamSource,
    prefix: &str,
    cin: usize,
    cout: usize,
) -> Result<(Vec<f32>, Vec<f32>), EngineError> {
    let w = src.param(&format!("{prefix}.0.weight"), &[cout, cin, 3, 3])?;
    let cb = src.param(&format!("{prefix}.0.bias"), &[cout])?;
    let g = src.param(&format!("{prefix}.1.weight"), &[cout])?;
    let be = src.param(&format!("{prefix}.1.bias"), &[cout])?;
    let mean = src.param(&format!("{prefix}.1.running_mean"), &[cout])?;
    let var = src.param(&format!("{prefix}.1.running_var"), &[cout])?;
    let mut fw = vec![0f32; cout * 9 * cin];
    let mut fb = vec![0f32; cout];
    for o in 0..cout {
        let sc = g[o] as f64 / (var[o] as f64 + BN_EPS).sqrt();
        fb[o] = ((cb[o] as f64 - mean[o] as f64) * sc + be[o] as f64) as f32;
        for c in 0..cin {
            for tap in 0..9 {
                fw[o * 9 * cin + tap * cin + c] = (w[(o * cin + c) * 9 + tap] as f64 * sc) as f32;
            }
        }
    }
    Ok((fw, fb))
}

impl TrackingNetwork for FastNetwork {
    fn config(&self) -> &ModelConfig {
        &self.cfg
    }

    fn forward(
        &mut self,
        template: &[f32],
        search: &[f32],
        out: &mut HeadMaps,
    ) -> Result<(), NetworkError> {
        self.forward_dispatch(template, search, out, None)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::engine::{reference, SyntheticWeights};

    fn image(len: usize, seed: u32) -> Vec<f32> {
        (0..len)
            .map(|i| {
                (((i as u32).wrapping_mul(2654435761).wrapping_add(seed) >> 16) % 1000) as f32
                    / 400.0
                    - 1.2
            })
            .collect()
    }

    fn max_diff(a: &[f32], b: &[f64]) -> f64 {
        assert_eq!(a.len(), b.len());
        a.iter()
            .zip(b)
            .map(|(x, y)| (*x as f64 - y).abs())
            .fold(0.0, f64::max)
    }

    /// `attention` in fp32 and with int8 values against attention in f64 on the same
    /// `qkv`, for token counts with a partial query block and a depth (T) that is no
    /// multiple of 4, with and without the last block's trim (`r0 > 0`), on every ISA
    /// at 1 and 2 threads. fp32 is held to `1e-5 (|v|_max + 1)` (f32 rounding of
    /// O(1) logits and of sums of T terms); int8 to what the two quantisations allow:
    /// each probability is within half a level (`p_max / 510`) and each V value within
    /// half a step (`max |v| / 126`) of its real value, so an output is within
    /// `T p_max |v|_max / 510 + |v|_max / 126` (plus f32 rounding). A wrong layout,
    /// scale or padding is off by O(1).
    #[test]
    fn attention_matches_f64_within_its_rounding_or_quantisation_bound() {
        let (d, heads) = (24usize, 2usize);
        let hd = d / heads;
        for (t, r0) in [(29usize, 0usize), (29, 4), (70, 6)] {
            let qkv: Vec<f32> = image(t * 3 * d, t as u32)
                .iter()
                .enumerate()
                .map(|(i, v)| v * (1.0 + (i % 7) as f32 * 0.3))
                .collect();
            // f64 reference, per head and query row.
            let mut want = vec![0f64; t * d];
            let mut bound = vec![0f64; t * d];
            let mut fp32_bound = vec![0f64; t * d];
            for hh in 0..heads {
                let col = |r: usize, part: usize, c: usize| {
                    qkv[r * 3 * d + part * d + hh * hd + c] as f64
                };
                let vmax = (0..t)
                    .flat_map(|r| (0..hd).map(move |c| (r, c)))
                    .fold(0f64, |m, (r, c)| m.max(col(r, 2, c).abs()));
                for i in r0..t {
                    let logits: Vec<f64> = (0..t)
                        .map(|j| (0..hd).map(|c| col(i, 0, c) * col(j, 1, c)).sum())
                        .collect();
                    let mx = logits.iter().cloned().fold(f64::MIN, f64::max);
                    let z: f64 = logits.iter().map(|l| (l - mx).exp()).sum();
                    for c in 0..hd {
                        want[i * d + hh * hd + c] = (0..t)
                            .map(|j| (logits[j] - mx).exp() / z * col(j, 2, c))
                            .sum();
                        bound[i * d + hh * hd + c] =
                            t as f64 * vmax / z / 510.0 + vmax / 126.0 + 1e-5;
                        fp32_bound[i * d + hh * hd + c] = 1e-5 * (vmax + 1.0);
                    }
                }
            }
            for isa in Isa::all_supported() {
                for (threads, int8) in [(1, false), (2, false), (1, true), (2, true)] {
                    let bound = if int8 { &bound } else { &fp32_bound };
                    let attn = run_attention(isa, threads, int8, &qkv, (t, d, heads), r0);
                    for i in 0..t * d {
                        if i / d < r0 {
                            assert!(attn[i].is_nan(), "{isa} t{threads}: row {} written", i / d);
                            continue;
                        }
                        let err = (attn[i] as f64 - want[i]).abs();
                        assert!(
                            err <= bound[i],
                            "{isa} t{threads} int8 {int8} T {t}: out[{i}] = {} vs {} (bound {})",
                            attn[i],
                            want[i],
                            bound[i]
                        );
                    }
                }
            }
        }
    }

    /// `attention` on fresh operands (fp32 or int8 V, `threads` workers): the `[T, D]`
    /// output, NaN in the rows before `r0` (which it must not write).
    fn run_attention(
        isa: Isa,
        threads: usize,
        int8: bool,
        qkv: &[f32],
        (t, d, heads): (usize, usize, usize),
        r0: usize,
    ) -> Vec<f32> {
        let hd = d / heads;
        let nt = Workers::new(threads).unwrap();
        let mut att = QuantAttention {
            v: (0..heads).map(|_| PackedQ::zeros(t, hd, 0)).collect(),
            p: (0..threads)
                .map(|_| QRows::zeros(QUERY_BLOCK_MAX, t))
                .collect(),
        };
        let mut v: Vec<PackedB> = (0..heads).map(|_| PackedB::zeros(isa, t, hd)).collect();
        let values = match int8 {
            true => Values::Int8(&mut att),
            false => Values::Fp32(&mut v),
        };
        let mut kt: Vec<PackedB> = (0..heads).map(|_| PackedB::zeros(isa, hd, t)).collect();
        let mut scores = vec![0f32; threads * QUERY_BLOCK_MAX * t];
        let mut attn = vec![f32::NAN; t * d];
        attention(
            isa,
            (&Gemm::new(isa), &QGemm::new(isa)),
            &nt,
            &mut kt,
            values,
            qkv,
            &mut attn,
            &mut scores,
            (t, d, heads, hd),
            r0,
        );
        attn
    }

    /// A NaN key makes every score of its head NaN: that head's outputs are NaN (so the
    /// tracker's finiteness check sees a corrupt checkpoint), the other head's finite,
    /// on every ISA, fp32 and int8. AVX2's exp once clamped NaN to -87, which turned
    /// such rows into finite, uniform weights.
    #[test]
    fn attention_propagates_a_nan_key_to_its_head_only() {
        let (t, d, heads, r0) = (29usize, 24usize, 2usize, 3usize);
        let hd = d / heads;
        let mut qkv = image(t * 3 * d, 5);
        // Key of token 7, head 0, channel 3.
        qkv[7 * 3 * d + d + 3] = f32::NAN;
        for isa in Isa::all_supported() {
            for (threads, int8) in [(1, false), (2, false), (1, true), (2, true)] {
                let attn = run_attention(isa, threads, int8, &qkv, (t, d, heads), r0);
                for (i, a) in attn.iter().enumerate().skip(r0 * d) {
                    let head = (i % d) / hd;
                    assert_eq!(
                        a.is_nan(),
                        head == 0,
                        "{isa} t{threads} int8 {int8}: out[{i}] = {a} (head {head})"
                    );
                }
            }
        }
    }

    /// `im2col3x3` hands each task a raw slice of `row_len = 9 fs c` values: sizes
    /// whose products overflow (here `fs x row_len` wraps to 0, so an empty `dst`
    /// passed a wrapping check) or a `dst` one value short are refused before a write.
    #[test]
    fn im2col3x3_refuses_outputs_that_do_not_fit() {
        let nt = Workers::new(1).unwrap();
        let src = vec![1f32; 64];
        // (c, fs, dst length)
        let cases = [(1usize, 1usize << 32, 0usize), (2, 2, 2 * 2 * 9 * 2 - 1)];
        for (i, &(c, fs, len)) in cases.iter().enumerate() {
            let mut dst = vec![0f32; len];
            let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                im2col3x3(&nt, &src, c, c, fs, &mut dst)
            }));
            assert!(r.is_err(), "case {i} was accepted");
            assert!(
                dst.iter().all(|&x| x == 0.0),
                "case {i} wrote before refusing"
            );
        }
        // The exact size is accepted.
        let mut dst = vec![0f32; 2 * 2 * 9 * 2];
        im2col3x3(&nt, &src, 2, 2, 2, &mut dst);
    }

    /// `attention` is a safe function writing through raw pointers: operands that
    /// would put a task's output block outside `attn` (or onto another task's) are
    /// refused with a panic before anything is written, never written out of bounds.
    #[test]
    fn attention_refuses_operands_that_do_not_fit() {
        let isa = Isa::detect();
        let (g, qg) = (Gemm::new(isa), QGemm::new(isa));
        let nt = Workers::new(1).unwrap();
        // (tokens, width, heads, head width, V width, attn length, first row)
        let cases = [
            (8usize, 8usize, 2usize, 5usize, 5usize, 64usize, 0usize), // heads x hd > D
            (8, 8, 2, 4, 6, 64, 0),                                    // V wider than hd
            (8, 8, 2, 4, 4, 63, 0),                                    // attn one short
            (8, 8, 2, 4, 4, 64, 9),                                    // r0 past T
            (usize::MAX / 2, 8, 2, 4, 4, 64, 0),                       // T x 3D overflows
        ];
        for (i, &(t, d, heads, hd, vw, alen, r0)) in cases.iter().enumerate() {
            let tt = t.min(8);
            // Room past T x 3D, so that only the output bounds can stop a case.
            let qkv = vec![0.5f32; 8 * 3 * 8 + 64];
            let mut attn = vec![0f32; alen];
            let mut kt: Vec<PackedB> = (0..heads).map(|_| PackedB::zeros(isa, hd, tt)).collect();
            let mut v: Vec<PackedB> = (0..heads).map(|_| PackedB::zeros(isa, tt, vw)).collect();
            let mut scores = vec![0f32; QUERY_BLOCK_MAX * tt];
            let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                attention(
                    isa,
                    (&g, &qg),
                    &nt,
                    &mut kt,
                    Values::Fp32(&mut v),
                    &qkv,
                    &mut attn,
                    &mut scores,
                    (t, d, heads, hd),
                    r0,
                )
            }));
            assert!(r.is_err(), "case {i} was accepted");
            assert!(
                attn.iter().all(|&x| x == 0.0),
                "case {i} wrote before refusing"
            );
        }
    }

    /// Reduced configurations (odd widths, several query blocks, tails in every
    /// GEMM dimension) on every instruction set and 1 / 2 threads, against the naive
    /// f64 reference.
    #[test]
    fn matches_naive_reference_on_reduced_configs() {
        let configs = [
            ModelConfig {
                family: Default::default(),
                embed_dim: 40,
                depth: 2,
                num_heads: 2,
                mlp_ratio: 4,
                patch_size: 8,
                template_size: 16,
                search_size: 32,
                head_channels: 24,
            },
            ModelConfig {
                family: Default::default(),
                embed_dim: 64,
                depth: 1,
                num_heads: 4,
                mlp_ratio: 2,
                patch_size: 4,
                template_size: 16,
                search_size: 40,
                head_channels: 32,
            },
            // Odd map side (5): the head's im2col path instead of Winograd.
            ModelConfig {
                family: Default::default(),
                embed_dim: 24,
                depth: 1,
                num_heads: 2,
                mlp_ratio: 2,
                patch_size: 8,
                template_size: 16,
                search_size: 40,
                head_channels: 16,
            }, // EVA-02 blocks: q/v biases, SwiGLU with a hidden width (53) that is no
            // multiple of a panel, no final norm; patch 7 and an odd map side (5).
            ModelConfig {
                family: BackboneFamily::Eva,
                embed_dim: 40,
                depth: 2,
                num_heads: 2,
                mlp_ratio: 2,
                patch_size: 7,
                template_size: 14,
                search_size: 35,
                head_channels: 24,
            },
        ];
        for (ci, cfg) in configs.iter().enumerate() {
            let w = SyntheticWeights::new(cfg, 11 + ci as u64);
            let z = image(3 * cfg.template_size * cfg.template_size, 1);
            let x = image(3 * cfg.search_size * cfg.search_size, 2);
            let (feat, score, size, offset) = reference::forward(cfg, &w, &z, &x);
            for isa in Isa::all_supported() {
                for threads in [1, 2] {
                    let mut net = FastNetwork::with_isa(cfg, &w, threads, isa).unwrap();
                    let mut out = HeadMaps::default();
                    let tr = net.forward_traced(&z, &x, &mut out).unwrap();
                    let tag = format!("cfg {ci} {} t{threads}", net.isa());
                    // f32 sums of <= 4k terms against f64: ~1e-6 relative on O(1) values.
                    assert!(
                        max_diff(&tr.backbone_feat, &feat) < 1e-4,
                        "{tag} feat {}",
                        max_diff(&tr.backbone_feat, &feat)
                    );
                    assert!(
                        max_diff(&out.score, &score) < 1e-5,
                        "{tag} score {}",
                        max_diff(&out.score, &score)
                    );
                    assert!(
                        max_diff(&out.size, &size) < 1e-5,
                        "{tag} size {}",
                        max_diff(&out.size, &size)
                    );
                    assert!(
                        max_diff(&out.offset, &offset) < 1e-4,
                        "{tag} offset {}",
                        max_diff(&out.offset, &offset)
                    );
                    // An untraced pass on the same buffers (the last block on the
                    // search rows only) gives the same bits.
                    let mut again = HeadMaps::default();
                    net.forward(&z, &x, &mut again).unwrap();
                    assert_eq!(again, out, "{tag} repeat");
                }
            }
        }
    }

    #[test]
    fn rejects_wrong_input_sizes_and_bad_configs() {
        let cfg = ModelConfig {
            family: Default::default(),
            embed_dim: 16,
            depth: 1,
            num_heads: 2,
            mlp_ratio: 2,
            patch_size: 8,
            template_size: 16,
            search_size: 16,
            head_channels: 8,
        };
        let w = SyntheticWeights::new(&cfg, 3);
        let mut net = FastNetwork::new(&cfg, &w, 1).unwrap();
        let mut out = HeadMaps::default();
        let err = net
            .forward(&[0.0; 5], &vec![0.0; 3 * 256], &mut out)
            .unwrap_err();
        assert!(
            matches!(
                err,
                NetworkError::InputSize {
                    what: "template",
                    got: 5,
                    ..
                }
            ),
            "{err}"
        );
        let bad = ModelConfig {
            num_heads: 3,
            ..cfg.clone()
        };
        assert!(matches!(
            FastNetwork::new(&bad, &w, 1),
            Err(EngineError::Config(_))
        ));
        // No blocks: refused, not a panic (block 0's norm1 is part of the embedding).
        let shallow = ModelConfig {
            depth: 0,
            ..cfg.clone()
        };
        assert!(matches!(
            FastNetwork::new(&shallow, &w, 1),
            Err(EngineError::Config(_))
        ));
        let wider = ModelConfig {
            embed_dim: 32,
            ..cfg
        };
        match FastNetwork::new(&wider, &w, 1) {
            Err(EngineError::ParamShape { name, .. }) => {
                assert_eq!(name, "backbone.patch_embed.proj.weight")
            }
            other => panic!("expected a shape error, got {other:?}"),
        }
    }

    /// The forward pass writes token rows through raw pointers into buffers sized
    /// from the configuration: one whose sizes overflow is refused before any
    /// parameter is read or buffer allocated (a configuration is data: a checkpoint
    /// carries one). The first case made every buffer and input check wrap to a few
    /// values on 1024 threads (T = 2^54 + 4 tokens of D = 2^10, 32-pixel patches of a
    /// 2^32-pixel template), which an empty template then passed.
    #[test]
    fn a_configuration_whose_sizes_overflow_is_refused() {
        struct NoParams;
        impl ParamSource for NoParams {
            fn param(&self, name: &str, _: &[usize]) -> Result<&[f32], EngineError> {
                Err(EngineError::MissingParam { name: name.into() })
            }
        }
        let base = ModelConfig {
            family: BackboneFamily::Vit,
            embed_dim: 1024,
            depth: 1,
            num_heads: 1,
            mlp_ratio: 1,
            patch_size: 32,
            template_size: 1 << 32,
            search_size: 64,
            head_channels: 8,
        };
        let cases = [
            base.clone(),
            ModelConfig {
                template_size: 64,
                patch_size: 1,
                search_size: 1 << 32,
                ..base.clone()
            },
            ModelConfig {
                template_size: 64,
                mlp_ratio: usize::MAX / 1024,
                ..base.clone()
            },
            ModelConfig {
                template_size: 64,
                head_channels: usize::MAX / 2,
                ..base.clone()
            },
            ModelConfig {
                template_size: 64,
                embed_dim: usize::MAX / 2,
                ..base.clone()
            },
        ];
        for (i, cfg) in cases.iter().enumerate() {
            assert!(validate(cfg).is_err(), "case {i} validated");
            let e = FastNetwork::with_precision(cfg, &NoParams, 1, Isa::detect(), Precision::Fp32)
                .expect_err("refused");
            assert!(matches!(e, EngineError::Config(_)), "case {i}: {e}");
        }
        // The reduced configurations still validate.
        assert!(validate(&ModelConfig {
            template_size: 64,
            ..base
        })
        .is_ok());
    }

    #[test]
    fn a_thread_count_past_the_bound_is_refused_before_anything_is_allocated() {
        let cfg = ModelConfig {
            family: BackboneFamily::Vit,
            embed_dim: 24,
            depth: 1,
            num_heads: 2,
            mlp_ratio: 2,
            patch_size: 4,
            template_size: 8,
            search_size: 16,
            head_channels: 8,
        };
        let w = SyntheticWeights::new(&cfg, 3);
        for threads in [super::super::MAX_THREADS + 1, usize::MAX] {
            for precision in [Precision::Fp32, Precision::Int8] {
                let e = FastNetwork::with_precision(&cfg, &w, threads, Isa::detect(), precision)
                    .expect_err("refused");
                assert!(
                    e.to_string()
                        .contains(&format!("{threads} threads requested")),
                    "{e}"
                );
            }
        }
        // 0 is taken as 1.
        assert_eq!(
            FastNetwork::with_isa(&cfg, &w, 0, Isa::detect())
                .unwrap()
                .threads(),
            1
        );
    }
}
