//! The ViT backbone: patch embedding, position embeddings, pre-norm blocks, final norm
//! (docs/spec.md, section 2), on the joint template + search token sequence. The
//! same modules build the EVA-02 family ([`BackboneFamily::Eva`]): separate q / v
//! attention biases, a SwiGLU MLP and no final norm.

use candle_core::{Module, Result, Tensor};
use candle_nn::{Init, VarBuilder};
use rand::RngCore;

use super::layers::{drop_path, softmax_last_dim, LayerNorm, Linear};
use super::ModelConfig;
use crate::network::BackboneFamily;

/// Std of timm's truncated-normal init of the ViT / EVA-02 linear layers.
const INIT_STD: f64 = 0.02;

/// LayerNorm epsilon of the ViT (timm's `partial(nn.LayerNorm, eps=1e-6)`).
pub const LN_EPS: f64 = 1e-6;

/// `Conv2d(3 -> D, kernel P, stride P)` followed by a row-major flatten to tokens.
///
/// Since kernel = stride, the convolution is exactly a matrix product on the
/// non-overlapping patches, which is what this computes (cheap and differentiable).
#[derive(Debug, Clone)]
pub struct PatchEmbed {
    weight: Tensor,
    bias: Tensor,
    patch: usize,
}

impl PatchEmbed {
    /// Loads `proj.weight [D, 3, P, P]` and `proj.bias [D]` under `vb`.
    pub fn new(vb: VarBuilder, cfg: &ModelConfig) -> Result<Self> {
        let (d, p) = (cfg.embed_dim, cfg.patch_size);
        let vb = vb.pp("proj");
        let fan_in = (3 * p * p) as f64;
        let b = 1.0 / fan_in.sqrt();
        let weight = vb.get_with_hints((d, 3, p, p), "weight", Init::Uniform { lo: -b, up: b })?;
        let bias = vb.get_with_hints(d, "bias", Init::Uniform { lo: -b, up: b })?;
        Ok(Self {
            weight,
            bias,
            patch: p,
        })
    }

    /// `[B, 3, H, W]` -> `[B, (H/P) * (W/P), D]`, token `r * (W/P) + c` for patch row r, column c.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let (b, c, h, w) = x.dims4()?;
        let p = self.patch;
        if c != 3 || h % p != 0 || w % p != 0 {
            candle_core::bail!(
                "patch embedding: input [{b}, {c}, {h}, {w}] is not [B, 3, k*{p}, k*{p}]"
            );
        }
        let (gh, gw) = (h / p, w / p);
        let d = self.weight.dim(0)?;
        let patches = x
            .reshape((b, c, gh, p, gw, p))?
            .permute((0, 2, 4, 1, 3, 5))?
            .contiguous()?
            .reshape((b * gh * gw, c * p * p))?;
        let w2 = self.weight.reshape((d, c * p * p))?;
        patches
            .matmul(&w2.t()?)?
            .broadcast_add(&self.bias)?
            .reshape((b, gh * gw, d))
    }
}

/// EVA-02's attention biases: `q_bias` and `v_bias` parameters, the key's a zero
/// buffer (a key bias is a no-op under softmax), assembled as `[q, 0, v]`.
#[derive(Debug, Clone)]
struct SplitQkvBias {
    q: Tensor,
    v: Tensor,
}

impl SplitQkvBias {
    fn assembled(&self) -> Result<Tensor> {
        Tensor::cat(&[&self.q, &self.q.zeros_like()?, &self.v], 0)
    }
}

/// Multi-head self-attention with a fused `qkv` projection.
#[derive(Debug, Clone)]
pub struct Attention {
    qkv: Linear,
    /// EVA-02: the bias of `qkv` (which then has none).
    split_bias: Option<SplitQkvBias>,
    proj: Linear,
    num_heads: usize,
    scale: f64,
}

impl Attention {
    /// Loads `qkv` and `proj` (and EVA-02's `q_bias` / `v_bias`) under `vb`; a fresh
    /// `proj` weight of block `layer` is initialised as the family's reference does.
    pub fn new(vb: VarBuilder, cfg: &ModelConfig, layer: usize) -> Result<Self> {
        let d = cfg.embed_dim;
        let (qkv, split_bias) = match cfg.family {
            BackboneFamily::Vit => (Linear::new(vb.pp("qkv"), d, 3 * d)?, None),
            BackboneFamily::Eva => (
                Linear::no_bias(vb.pp("qkv"), d, 3 * d, INIT_STD)?,
                Some(SplitQkvBias {
                    q: vb.get_with_hints(d, "q_bias", Init::Const(0.0))?,
                    v: vb.get_with_hints(d, "v_bias", Init::Const(0.0))?,
                }),
            ),
        };
        Ok(Self {
            qkv,
            split_bias,
            proj: Linear::with_init_std(vb.pp("proj"), d, d, residual_init_std(cfg, layer))?,
            num_heads: cfg.num_heads,
            scale: (cfg.head_dim() as f64).powf(-0.5),
        })
    }

    /// `[B, N, D]` -> `[B, N, D]`.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let (b, n, d) = x.dims3()?;
        let h = self.num_heads;
        let hd = d / h;
        let qkv = match &self.split_bias {
            None => self.qkv.forward(x)?,
            Some(sb) => self.qkv.forward_with_bias(x, &sb.assembled()?)?,
        };
        let qkv = qkv.reshape((b, n, 3, h, hd))?.permute((2, 0, 3, 1, 4))?; // [3, B, H, N, hd]
        let q = qkv.get(0)?.contiguous()?;
        let k = qkv.get(1)?.contiguous()?;
        let v = qkv.get(2)?.contiguous()?;
        let attn = (q.matmul(&k.t()?)? * self.scale)?;
        let attn = softmax_last_dim(&attn)?;
        let out = attn
            .matmul(&v)?
            .transpose(1, 2)?
            .contiguous()?
            .reshape((b, n, d))?;
        self.proj.forward(&out)
    }
}

/// timm's init of a residual branch's output projection (`attn.proj`, `mlp.fc2`) in
/// block `layer`: 0.02 for ViT, divided by `sqrt(2 (layer + 1))` for EVA-02
/// (`Eva.fix_init_weight`). Only used when the weight is created, not loaded.
fn residual_init_std(cfg: &ModelConfig, layer: usize) -> f64 {
    match cfg.family {
        BackboneFamily::Vit => INIT_STD,
        BackboneFamily::Eva => INIT_STD / (2.0 * (layer + 1) as f64).sqrt(),
    }
}

/// The MLP: `fc1`, exact (erf) GELU, `fc2` (ViT); or SwiGLU (EVA-02): `fc1` gives
/// gate and value halves, `fc2(silu(gate) * value)`.
#[derive(Debug, Clone)]
pub struct Mlp {
    fc1: Linear,
    fc2: Linear,
    swiglu: bool,
}

impl Mlp {
    /// Loads `fc1` and `fc2` under `vb` (block `layer`, for the init of a fresh `fc2`).
    pub fn new(vb: VarBuilder, cfg: &ModelConfig, layer: usize) -> Result<Self> {
        let d = cfg.embed_dim;
        Ok(Self {
            fc1: Linear::new(vb.pp("fc1"), d, cfg.mlp_fc1_width())?,
            fc2: Linear::with_init_std(
                vb.pp("fc2"),
                cfg.mlp_hidden(),
                d,
                residual_init_std(cfg, layer),
            )?,
            swiglu: cfg.family == BackboneFamily::Eva,
        })
    }

    /// `[.., D]` -> `[.., D]`.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let h = self.fc1.forward(x)?;
        if !self.swiglu {
            return self.fc2.forward(&h.gelu_erf()?);
        }
        let last = h.rank() - 1;
        let half = h.dim(last)? / 2;
        let gate = h.narrow(last, 0, half)?;
        let value = h.narrow(last, half, half)?;
        // SiLU from elementary ops (each with a backward pass): g / (1 + exp(-g)).
        let silu = (&gate / (gate.neg()?.exp()? + 1.0)?)?;
        self.fc2.forward(&(silu * value)?)
    }
}

/// A pre-norm ViT block: `x += attn(norm1(x)); x += mlp(norm2(x))`, with stochastic
/// depth on both residual branches in training mode.
#[derive(Debug, Clone)]
pub struct Block {
    norm1: LayerNorm,
    attn: Attention,
    norm2: LayerNorm,
    mlp: Mlp,
    /// Drop-path rate of this block (training mode only).
    pub drop_path: f64,
}

impl Block {
    /// Loads block `layer` under `vb` (`norm1`, `attn`, `norm2`, `mlp`).
    pub fn new(vb: VarBuilder, cfg: &ModelConfig, layer: usize) -> Result<Self> {
        Ok(Self {
            norm1: LayerNorm::new(vb.pp("norm1"), cfg.embed_dim, LN_EPS)?,
            attn: Attention::new(vb.pp("attn"), cfg, layer)?,
            norm2: LayerNorm::new(vb.pp("norm2"), cfg.embed_dim, LN_EPS)?,
            mlp: Mlp::new(vb.pp("mlp"), cfg, layer)?,
            drop_path: 0.0,
        })
    }

    /// Runs the block; `rng` is `Some` in training mode (drop path active).
    pub fn forward(&self, x: &Tensor, rng: Option<&mut dyn RngCore>) -> Result<Tensor> {
        let a = self.attn.forward(&self.norm1.forward(x)?)?;
        match rng {
            Some(rng) if self.drop_path > 0.0 => {
                let x = (x + drop_path(&a, self.drop_path, rng)?)?;
                let m = self.mlp.forward(&self.norm2.forward(&x)?)?;
                x + drop_path(&m, self.drop_path, rng)?
            }
            _ => {
                let x = (x + a)?;
                let m = self.mlp.forward(&self.norm2.forward(&x)?)?;
                x + m
            }
        }
    }
}

/// Intermediate and final backbone outputs.
#[derive(Debug, Clone)]
pub struct BackboneOutput {
    /// Patch embedding of the template, before the position embedding: `[B, Nz, D]`.
    pub patch_embed_z: Tensor,
    /// Patch embedding of the search crop, before the position embedding: `[B, Nx, D]`.
    pub patch_embed_x: Tensor,
    /// Output of every block, `[B, Nz + Nx, D]` each.
    pub block_outputs: Vec<Tensor>,
    /// After the final LayerNorm (EVA-02: the last block's output): `backbone_feat`,
    /// `[B, Nz + Nx, D]`.
    pub feat: Tensor,
}

/// The ViT backbone (`backbone.*` keys).
#[derive(Debug, Clone)]
pub struct Backbone {
    patch_embed: PatchEmbed,
    pos_embed_z: Tensor,
    pos_embed_x: Tensor,
    blocks: Vec<Block>,
    /// The final LayerNorm (none in EVA-02).
    norm: Option<LayerNorm>,
}

impl Backbone {
    /// Loads the backbone under `vb` (the `backbone` prefix already applied).
    pub fn new(vb: VarBuilder, cfg: &ModelConfig) -> Result<Self> {
        let d = cfg.embed_dim;
        let blocks = (0..cfg.depth)
            .map(|i| Block::new(vb.pp("blocks").pp(i), cfg, i))
            .collect::<Result<Vec<_>>>()?;
        Ok(Self {
            patch_embed: PatchEmbed::new(vb.pp("patch_embed"), cfg)?,
            // Zero-initialised when trained from scratch, as in the reference ORTrack code.
            pos_embed_z: vb.get_with_hints(
                (1, cfg.num_template_tokens(), d),
                "pos_embed_z",
                Init::Const(0.0),
            )?,
            pos_embed_x: vb.get_with_hints(
                (1, cfg.num_search_tokens(), d),
                "pos_embed_x",
                Init::Const(0.0),
            )?,
            blocks,
            norm: if cfg.has_final_norm() {
                Some(LayerNorm::new(vb.pp("norm"), d, LN_EPS)?)
            } else {
                None
            },
        })
    }

    /// Sets stochastic depth: rates rising linearly from 0 (first block) to `rate`
    /// (last block), as timm's `linspace(0, drop_path_rate, depth)`.
    pub fn set_drop_path_rate(&mut self, rate: f64) {
        let n = self.blocks.len();
        for (i, b) in self.blocks.iter_mut().enumerate() {
            b.drop_path = if n > 1 {
                rate * i as f64 / (n - 1) as f64
            } else {
                rate
            };
        }
    }

    /// Number of blocks.
    pub fn depth(&self) -> usize {
        self.blocks.len()
    }

    /// Runs the backbone on template `z` `[B, 3, Hz, Wz]` and search `x` `[B, 3, Hx, Wx]`;
    /// `rng` is `Some` in training mode.
    pub fn forward(
        &self,
        z: &Tensor,
        x: &Tensor,
        mut rng: Option<&mut dyn RngCore>,
    ) -> Result<BackboneOutput> {
        let patch_embed_x = self.patch_embed.forward(x)?;
        let patch_embed_z = self.patch_embed.forward(z)?;
        let tz = patch_embed_z.broadcast_add(&self.pos_embed_z)?;
        let tx = patch_embed_x.broadcast_add(&self.pos_embed_x)?;
        let mut t = Tensor::cat(&[&tz, &tx], 1)?;
        let mut block_outputs = Vec::with_capacity(self.blocks.len());
        for b in &self.blocks {
            t = b.forward(&t, rng.as_mut().map(|r| &mut **r as &mut dyn RngCore))?;
            block_outputs.push(t.clone());
        }
        let feat = match &self.norm {
            Some(n) => n.forward(&t)?,
            None => t,
        };
        Ok(BackboneOutput {
            patch_embed_z,
            patch_embed_x,
            block_outputs,
            feat,
        })
    }
}
