//! The ViT backbone: patch embedding, position embeddings, pre-norm blocks, final norm
//! (docs/spec.md, section 2), on the joint template + search token sequence.

use candle_core::{Module, Result, Tensor};
use candle_nn::{Init, VarBuilder};
use rand::RngCore;

use super::layers::{drop_path, softmax_last_dim, LayerNorm, Linear};
use super::ModelConfig;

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

/// Multi-head self-attention with a fused `qkv` projection.
#[derive(Debug, Clone)]
pub struct Attention {
    qkv: Linear,
    proj: Linear,
    num_heads: usize,
    scale: f64,
}

impl Attention {
    /// Loads `qkv` and `proj` under `vb`.
    pub fn new(vb: VarBuilder, cfg: &ModelConfig) -> Result<Self> {
        let d = cfg.embed_dim;
        Ok(Self {
            qkv: Linear::new(vb.pp("qkv"), d, 3 * d)?,
            proj: Linear::new(vb.pp("proj"), d, d)?,
            num_heads: cfg.num_heads,
            scale: (cfg.head_dim() as f64).powf(-0.5),
        })
    }

    /// `[B, N, D]` -> `[B, N, D]`.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let (b, n, d) = x.dims3()?;
        let h = self.num_heads;
        let hd = d / h;
        let qkv = self
            .qkv
            .forward(x)?
            .reshape((b, n, 3, h, hd))?
            .permute((2, 0, 3, 1, 4))?; // [3, B, H, N, hd]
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

/// The MLP: `fc1`, exact (erf) GELU, `fc2`.
#[derive(Debug, Clone)]
pub struct Mlp {
    fc1: Linear,
    fc2: Linear,
}

impl Mlp {
    /// Loads `fc1` and `fc2` under `vb`.
    pub fn new(vb: VarBuilder, cfg: &ModelConfig) -> Result<Self> {
        let d = cfg.embed_dim;
        let hidden = d * cfg.mlp_ratio;
        Ok(Self {
            fc1: Linear::new(vb.pp("fc1"), d, hidden)?,
            fc2: Linear::new(vb.pp("fc2"), hidden, d)?,
        })
    }

    /// `[.., D]` -> `[.., D]`.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        self.fc2.forward(&self.fc1.forward(x)?.gelu_erf()?)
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
    /// Loads the block under `vb` (`norm1`, `attn`, `norm2`, `mlp`).
    pub fn new(vb: VarBuilder, cfg: &ModelConfig) -> Result<Self> {
        Ok(Self {
            norm1: LayerNorm::new(vb.pp("norm1"), cfg.embed_dim, LN_EPS)?,
            attn: Attention::new(vb.pp("attn"), cfg)?,
            norm2: LayerNorm::new(vb.pp("norm2"), cfg.embed_dim, LN_EPS)?,
            mlp: Mlp::new(vb.pp("mlp"), cfg)?,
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
    /// After the final LayerNorm: `backbone_feat`, `[B, Nz + Nx, D]`.
    pub feat: Tensor,
}

/// The ViT backbone (`backbone.*` keys).
#[derive(Debug, Clone)]
pub struct Backbone {
    patch_embed: PatchEmbed,
    pos_embed_z: Tensor,
    pos_embed_x: Tensor,
    blocks: Vec<Block>,
    norm: LayerNorm,
}

impl Backbone {
    /// Loads the backbone under `vb` (the `backbone` prefix already applied).
    pub fn new(vb: VarBuilder, cfg: &ModelConfig) -> Result<Self> {
        let d = cfg.embed_dim;
        let blocks = (0..cfg.depth)
            .map(|i| Block::new(vb.pp("blocks").pp(i), cfg))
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
            norm: LayerNorm::new(vb.pp("norm"), d, LN_EPS)?,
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
        let feat = self.norm.forward(&t)?;
        Ok(BackboneOutput {
            patch_embed_z,
            patch_embed_x,
            block_outputs,
            feat,
        })
    }
}
