//! The plain description of an ORTrack network.

use serde::{Deserialize, Serialize};

/// Architecture of an ORTrack network (docs/spec.md, section 2).
///
/// The same struct describes the teachers (ORTrack-DeiT / -ViT, 12 blocks), the
/// students (ORTrack-D-*, 6 blocks) and reduced models such as the bundled demo model.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ModelConfig {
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
    }
}
