//! The plain description of an ORTrack network.

use serde::{Deserialize, Serialize};

/// Which ViT-tiny family the backbone's blocks follow.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum BackboneFamily {
    /// DeiT / ViT (ORTrack-DeiT, ORTrack-ViT): fused `qkv` with one bias, GELU MLP
    /// of `mlp_ratio x D`, a final LayerNorm (`backbone.norm`).
    #[default]
    Vit,
    /// EVA-02 (ORTrack-Eva): `qkv` without bias plus separate `q_bias` / `v_bias`
    /// (the key has none), a SwiGLU MLP whose packed `fc1` gives gate (first half)
    /// and value of `mlp_ratio x D x 2 / 3` hidden units each, and no final norm
    /// (`backbone_feat` is the last block's output). Its rotary embedding is built
    /// but never applied by the reference, so it is not part of the network.
    Eva,
}

impl BackboneFamily {
    /// The family's name (`vit`, `eva`).
    pub fn as_str(self) -> &'static str {
        match self {
            BackboneFamily::Vit => "vit",
            BackboneFamily::Eva => "eva",
        }
    }
}

/// The most transformer blocks a configuration may have (ViT-g has 40; the paper's
/// models 12 and 6). A depth read from a file decides how many tensors the network
/// expects and allocates, so a forged one must not ask for millions.
pub const MAX_DEPTH: usize = 64;

/// The widest token (embed dim) and head a configuration may have (ViT-e: 1792).
pub const MAX_WIDTH: usize = 8192;

/// The largest crop side in pixels a configuration may have (the paper's: 256).
pub const MAX_CROP: usize = 2048;

/// Architecture of an ORTrack network (docs/spec.md, section 2).
///
/// The same struct describes the teachers (ORTrack-DeiT / -ViT / -Eva, 12 blocks), the
/// students (ORTrack-D-*, 6 blocks) and reduced models such as the bundled demo model.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ModelConfig {
    /// Block family (DeiT/ViT or EVA-02); configs written before Eva existed are ViT.
    #[serde(default)]
    pub family: BackboneFamily,
    /// Token width D (192 for ViT-tiny / DeiT-tiny).
    pub embed_dim: usize,
    /// Number of transformer blocks.
    pub depth: usize,
    /// Number of attention heads.
    pub num_heads: usize,
    /// MLP hidden width as a multiple of `embed_dim`.
    pub mlp_ratio: usize,
    /// Side of a square patch in pixels.
    pub patch_size: usize,
    /// Side of the template crop in pixels (128).
    pub template_size: usize,
    /// Side of the search crop in pixels (256).
    pub search_size: usize,
    /// Channels of the center head's first convolution (256); each of the four
    /// convolutions halves it.
    pub head_channels: usize,
}

impl ModelConfig {
    /// ORTrack-DeiT: the 12-block DeiT-tiny teacher.
    pub fn ortrack_deit() -> Self {
        Self {
            family: BackboneFamily::Vit,
            embed_dim: 192,
            depth: 12,
            num_heads: 3,
            mlp_ratio: 4,
            patch_size: 16,
            template_size: 128,
            search_size: 256,
            head_channels: 256,
        }
    }

    /// ORTrack-D-DeiT: the 6-block student distilled from ORTrack-DeiT.
    pub fn ortrack_d_deit() -> Self {
        Self {
            depth: 6,
            ..Self::ortrack_deit()
        }
    }

    /// ORTrack-Eva: the 12-block EVA-02-tiny teacher (patch 14, 112 / 224 px crops,
    /// 8x8 + 16x16 tokens, head 192 channels).
    pub fn ortrack_eva() -> Self {
        Self {
            family: BackboneFamily::Eva,
            embed_dim: 192,
            depth: 12,
            num_heads: 3,
            mlp_ratio: 4,
            patch_size: 14,
            template_size: 112,
            search_size: 224,
            head_channels: 192,
        }
    }

    /// ORTrack-D-Eva: the 6-block student distilled from ORTrack-Eva.
    pub fn ortrack_d_eva() -> Self {
        Self {
            depth: 6,
            ..Self::ortrack_eva()
        }
    }

    /// Checks that the sizes describe a network that can be built: every width and
    /// count positive and within [`MAX_DEPTH`], [`MAX_WIDTH`], [`MAX_CROP`], the
    /// heads dividing the embed dim, the crops whole numbers of patches, and at least
    /// one channel in the head's narrowest convolution. The error names the field.
    pub fn validate(&self) -> Result<(), String> {
        let range = |name: &str, v: usize, max: usize| {
            if v == 0 || v > max {
                Err(format!("{name} is {v}: expected 1 to {max}"))
            } else {
                Ok(())
            }
        };
        range("depth", self.depth, MAX_DEPTH)?;
        range("embed_dim", self.embed_dim, MAX_WIDTH)?;
        range("num_heads", self.num_heads, self.embed_dim)?;
        if !self.embed_dim.is_multiple_of(self.num_heads) {
            return Err(format!(
                "num_heads {} does not divide embed_dim {}",
                self.num_heads, self.embed_dim
            ));
        }
        range("mlp_ratio", self.mlp_ratio, 16)?;
        if self.mlp_hidden() == 0 {
            return Err(format!(
                "mlp_ratio {} x embed_dim {} leaves no hidden units",
                self.mlp_ratio, self.embed_dim
            ));
        }
        range("patch_size", self.patch_size, 64)?;
        for (name, side) in [
            ("template_size", self.template_size),
            ("search_size", self.search_size),
        ] {
            range(name, side, MAX_CROP)?;
            if !side.is_multiple_of(self.patch_size) {
                return Err(format!(
                    "{name} {side} is not a multiple of patch_size {}",
                    self.patch_size
                ));
            }
        }
        if self.head_channels < 8 || self.head_channels > MAX_WIDTH {
            return Err(format!(
                "head_channels is {}: expected 8 to {MAX_WIDTH} (the fourth convolution has \
                 head_channels / 8)",
                self.head_channels
            ));
        }
        Ok(())
    }

    /// Hidden width of the MLP: `mlp_ratio x D` (ViT), or per SwiGLU half
    /// `floor(mlp_ratio x D x 2 / 3)` (EVA-02, timm's `mlp_ratio = 4 x 2 / 3`: 512 for D 192).
    pub fn mlp_hidden(&self) -> usize {
        match self.family {
            BackboneFamily::Vit => self.mlp_ratio * self.embed_dim,
            BackboneFamily::Eva => self.mlp_ratio * self.embed_dim * 2 / 3,
        }
    }

    /// Output width of `mlp.fc1`: the hidden width, twice it for SwiGLU (gate and value).
    pub fn mlp_fc1_width(&self) -> usize {
        match self.family {
            BackboneFamily::Vit => self.mlp_hidden(),
            BackboneFamily::Eva => 2 * self.mlp_hidden(),
        }
    }

    /// Whether the backbone ends with a LayerNorm (`backbone.norm`).
    pub fn has_final_norm(&self) -> bool {
        self.family == BackboneFamily::Vit
    }

    /// Side of the template token grid (8 for 128 / 16).
    pub fn template_feat_size(&self) -> usize {
        self.template_size / self.patch_size
    }

    /// Side of the search token grid, which is also the side of the head's maps (16).
    pub fn search_feat_size(&self) -> usize {
        self.search_size / self.patch_size
    }

    /// Number of template tokens (64).
    pub fn num_template_tokens(&self) -> usize {
        self.template_feat_size() * self.template_feat_size()
    }

    /// Number of search tokens (256).
    pub fn num_search_tokens(&self) -> usize {
        self.search_feat_size() * self.search_feat_size()
    }

    /// Total tokens in the joint sequence (320).
    pub fn num_tokens(&self) -> usize {
        self.num_template_tokens() + self.num_search_tokens()
    }

    /// Width of one attention head (64).
    pub fn head_dim(&self) -> usize {
        self.embed_dim / self.num_heads
    }

    /// Channel widths of the center head's four 3x3 convolutions' outputs
    /// (256, 128, 64, 32 for the paper's models).
    pub fn head_widths(&self) -> [usize; 4] {
        let c = self.head_channels;
        [c, c / 2, c / 4, c / 8]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_have_the_paper_token_layout() {
        let c = ModelConfig::ortrack_deit();
        assert_eq!(c.num_template_tokens(), 64);
        assert_eq!(c.num_search_tokens(), 256);
        assert_eq!(c.num_tokens(), 320);
        assert_eq!(c.head_dim(), 64);
        assert_eq!(c.head_widths(), [256, 128, 64, 32]);
        assert_eq!(ModelConfig::ortrack_d_deit().depth, 6);
        assert_eq!(c.mlp_hidden(), 768);
        let e = ModelConfig::ortrack_eva();
        assert_eq!((e.num_template_tokens(), e.num_search_tokens()), (64, 256));
        assert_eq!((e.mlp_hidden(), e.mlp_fc1_width()), (512, 1024));
        assert_eq!(e.head_widths(), [192, 96, 48, 24]);
        assert!(!e.has_final_norm() && c.has_final_norm());
    }

    #[test]
    fn configs_without_a_family_are_vit() {
        let mut v = serde_json::to_value(ModelConfig::ortrack_deit()).unwrap();
        v.as_object_mut().unwrap().remove("family");
        let c: ModelConfig = serde_json::from_value(v).unwrap();
        assert_eq!(c, ModelConfig::ortrack_deit());
        let e = serde_json::to_string(&ModelConfig::ortrack_eva()).unwrap();
        assert!(e.contains(r#""family":"eva""#), "{e}");
    }

    #[test]
    fn validate_accepts_the_paper_models_and_names_a_bad_field() {
        for c in [
            ModelConfig::ortrack_deit(),
            ModelConfig::ortrack_d_deit(),
            ModelConfig::ortrack_eva(),
            ModelConfig::ortrack_d_eva(),
        ] {
            c.validate().unwrap();
        }
        let base = ModelConfig::ortrack_deit();
        let cases: [(ModelConfig, &str); 9] = [
            (
                ModelConfig {
                    patch_size: 0,
                    ..base.clone()
                },
                "patch_size is 0",
            ),
            (
                ModelConfig {
                    depth: 1_000_000_000,
                    ..base.clone()
                },
                "depth is 1000000000",
            ),
            (
                ModelConfig {
                    depth: 0,
                    ..base.clone()
                },
                "depth is 0",
            ),
            (
                ModelConfig {
                    num_heads: 0,
                    ..base.clone()
                },
                "num_heads is 0",
            ),
            (
                ModelConfig {
                    num_heads: 5,
                    ..base.clone()
                },
                "does not divide embed_dim",
            ),
            (
                ModelConfig {
                    template_size: 70,
                    ..base.clone()
                },
                "template_size 70",
            ),
            (
                ModelConfig {
                    search_size: 1 << 20,
                    ..base.clone()
                },
                "search_size is 1048576",
            ),
            (
                ModelConfig {
                    head_channels: 4,
                    ..base.clone()
                },
                "head_channels is 4",
            ),
            (
                ModelConfig {
                    mlp_ratio: 0,
                    ..base.clone()
                },
                "mlp_ratio is 0",
            ),
        ];
        for (c, want) in cases {
            let e = c.validate().unwrap_err();
            assert!(e.contains(want), "{e} (wanted {want})");
        }
    }
}
