//! Parameter and multiply-accumulate counts of an ORTrack network.
//!
//! **Our convention** (the `params` / `macs` figures): `params` counts every learned
//! tensor the inference network reads ([`ParamKind::Trainable`]: no BatchNorm running
//! statistics, no unused checkpoint entries such as `cls_token` or the ImageNet
//! `pos_embed`); `macs` counts every multiply-accumulate of one batch-1 forward
//! (template + search): convolutions and linear layers (the patch embedding as a
//! convolution on both crops) and the two attention products `q kᵀ` and `attn v`.
//! Element-wise work (bias adds, LayerNorm, softmax, GELU, BatchNorm, sigmoid) is not
//! counted.
//!
//! **thop convention** (the paper's Table 1, measured with `thop.profile`): thop only
//! sees `nn.Module` leaves. Conv2d and Linear count as above (biases ignored);
//! BatchNorm2d and LayerNorm count 4 per element (thop's `count_normalization` for an
//! affine norm); the attention products are functional `matmul` calls and are **not
//! counted**; parameters are those of leaf modules, so the backbone's own
//! `nn.Parameter`s `pos_embed_z` / `pos_embed_x` (and EVA-02's `q_bias` / `v_bias`,
//! parameters of the attention module, not of a leaf) are not counted either. The
//! SwiGLU gate (`chunk`, SiLU, product) is element-wise and uncounted in both.

use super::schema::{branch_out_channels, parameter_specs, ParamKind, HEAD_BRANCHES};
use super::ModelConfig;

/// Counts for one component.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct ComponentProfile {
    /// `patch_embed`, `pos_embed`, `blocks.{i}`, `norm`, `box_head.{ctr,offset,size}`.
    pub name: String,
    /// Learned parameters.
    pub params: u64,
    /// Multiply-accumulates per frame (our convention).
    pub macs: u64,
}

/// Counts for a whole network.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct Profile {
    /// Learned parameters the inference network uses.
    pub params: u64,
    /// Multiply-accumulates per frame (batch 1, our convention).
    pub macs: u64,
    /// Per component, in forward order.
    pub components: Vec<ComponentProfile>,
    /// Parameters under thop's convention (leaf modules only).
    pub thop_params: u64,
    /// Operations under thop's convention (what the paper calls MACs).
    pub thop_macs: u64,
}

/// Profiles the network described by `cfg`.
pub fn profile(cfg: &ModelConfig) -> Profile {
    let d = cfg.embed_dim as u64;
    let n = cfg.num_tokens() as u64;
    let nz = cfg.num_template_tokens() as u64;
    let nx = cfg.num_search_tokens() as u64;
    let p = cfg.patch_size as u64;
    let (hidden, fc1) = (cfg.mlp_hidden() as u64, cfg.mlp_fc1_width() as u64);
    let cells = nx; // head maps: one output per search token
    let mut comps: Vec<ComponentProfile> = Vec::new();
    let mut push = |name: String, macs: u64| {
        comps.push(ComponentProfile {
            name,
            params: 0,
            macs,
        })
    };
    push("patch_embed".into(), (nz + nx) * 3 * p * p * d);
    push("pos_embed".into(), 0);
    let attn_products = 2 * n * n * d; // q kᵀ and attn v over all heads
    let block_linear = n * d * 3 * d + n * d * d + n * d * fc1 + n * hidden * d;
    for i in 0..cfg.depth {
        push(format!("blocks.{i}"), block_linear + attn_products);
    }
    push("norm".into(), 0);
    let mut head_bn_elems = 0u64;
    for br in HEAD_BRANCHES {
        let mut cin = d;
        let mut macs = 0;
        for c in cfg.head_widths() {
            let c = c as u64;
            macs += cells * cin * 9 * c;
            head_bn_elems += cells * c;
            cin = c;
        }
        macs += cells * cin * branch_out_channels(br) as u64;
        push(format!("box_head.{br}"), macs);
    }
    let mut thop_params = 0;
    for s in parameter_specs(cfg) {
        if s.kind != ParamKind::Trainable {
            continue;
        }
        let c = comps
            .iter_mut()
            .find(|c| c.name == s.component)
            .expect("every spec has a component");
        c.params += s.numel() as u64;
        let non_leaf = s.name.ends_with("attn.q_bias") || s.name.ends_with("attn.v_bias");
        if s.component != "pos_embed" && !non_leaf {
            thop_params += s.numel() as u64;
        }
    }
    let params = comps.iter().map(|c| c.params).sum();
    let macs: u64 = comps.iter().map(|c| c.macs).sum();
    let layer_norms = 2 * cfg.depth as u64 + u64::from(cfg.has_final_norm());
    let thop_macs =
        macs - cfg.depth as u64 * attn_products + 4 * layer_norms * n * d + 4 * head_bn_elems;
    Profile {
        params,
        macs,
        components: comps,
        thop_params,
        thop_macs,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_table_1_under_the_thop_convention() {
        let t = profile(&ModelConfig::ortrack_deit());
        // 8,081,541 floats in the checkpoint - cls_token - ImageNet pos_embed - BN stats.
        assert_eq!(t.params, 8_081_541 - 192 - 197 * 192 - 2 * 3 * 480);
        assert_eq!(t.thop_params, t.params - 320 * 192);
        // Paper: 7.9M / 2.4 GMac (teacher), 5.3M / 1.5 GMac (student).
        assert_eq!(t.thop_params / 100_000, 79);
        assert_eq!((t.thop_macs as f64 / 1e8).round(), 24.0);
        let s = profile(&ModelConfig::ortrack_d_deit());
        assert_eq!((s.thop_params as f64 / 1e5).round(), 53.0);
        assert_eq!((s.thop_macs as f64 / 1e8).round(), 15.0);
        // A block of ViT-tiny on 320 tokens: 141.6M linear + 39.3M attention MACs.
        assert_eq!(t.components[2].macs, 141_557_760 + 39_321_600);
        assert_eq!(t.components.len(), 2 + 12 + 1 + 3);
    }

    #[test]
    fn eva_counts() {
        let e = profile(&ModelConfig::ortrack_eva());
        // 7,217,633 values in ortrack_eva.pth.tar - cls_token - ImageNet pos_embed
        // - fc_norm (unused) - BN running stats (2 x 3 x 360) - 12 num_batches_tracked.
        assert_eq!(
            e.params,
            7_217_633 - 192 - 257 * 192 - 2 * 192 - 2 * 3 * 360 - 12
        );
        assert_eq!(e.thop_params, e.params - 320 * 192 - 12 * 2 * 192);
        // A block on 320 tokens: qkv 35.4M + proj 11.8M + fc1 62.9M + fc2 31.5M linear
        // MACs, plus 39.3M in the two attention products.
        assert_eq!(
            e.components[2].macs,
            320 * 192 * (576 + 192 + 1024) + 320 * 512 * 192 + 39_321_600
        );
        assert_eq!(e.components.len(), 2 + 12 + 1 + 3);
        let s = profile(&ModelConfig::ortrack_d_eva());
        assert!(s.macs < e.macs && s.params < e.params);
    }
}
