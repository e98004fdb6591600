//! The parameter list of an ORTrack network: every tensor the inference network
//! reads, with its PyTorch key, shape and component. Used to validate checkpoints
//! before building the model, to list unused checkpoint entries, and by `profile`.

use super::{BackboneFamily, ModelConfig};

/// What a tensor is to the network.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ParamKind {
    /// A learned parameter (receives gradients in training).
    Trainable,
    /// A BatchNorm running statistic (a buffer: updated in training mode, never by gradient).
    RunningStat,
}

/// One tensor of the network.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ParamSpec {
    /// PyTorch key, e.g. `backbone.blocks.0.attn.qkv.weight`.
    pub name: String,
    /// Expected shape.
    pub shape: Vec<usize>,
    /// Learned parameter or running statistic.
    pub kind: ParamKind,
    /// Component for profiling: `patch_embed`, `pos_embed`, `blocks.{i}`, `norm`,
    /// `box_head.{ctr,offset,size}`.
    pub component: String,
}

impl ParamSpec {
    /// Number of values.
    pub fn numel(&self) -> usize {
        self.shape.iter().product()
    }
}

/// The three center-head branches, in the reference's key spelling.
pub const HEAD_BRANCHES: [&str; 3] = ["ctr", "offset", "size"];

/// Output channels of a head branch's final 1x1 conv (score 1, offset 2, size 2).
pub fn branch_out_channels(branch: &str) -> usize {
    if branch == "ctr" {
        1
    } else {
        2
    }
}

/// Every tensor the inference network reads, in forward order.
pub fn parameter_specs(cfg: &ModelConfig) -> Vec<ParamSpec> {
    let mut v = Vec::new();
    let d = cfg.embed_dim;
    let p = cfg.patch_size;
    let mut add = |name: String, shape: Vec<usize>, kind: ParamKind, comp: &str| {
        v.push(ParamSpec {
            name,
            shape,
            kind,
            component: comp.to_string(),
        })
    };
    use ParamKind::*;
    add(
        "backbone.patch_embed.proj.weight".into(),
        vec![d, 3, p, p],
        Trainable,
        "patch_embed",
    );
    add(
        "backbone.patch_embed.proj.bias".into(),
        vec![d],
        Trainable,
        "patch_embed",
    );
    add(
        "backbone.pos_embed_z".into(),
        vec![1, cfg.num_template_tokens(), d],
        Trainable,
        "pos_embed",
    );
    add(
        "backbone.pos_embed_x".into(),
        vec![1, cfg.num_search_tokens(), d],
        Trainable,
        "pos_embed",
    );
    let (hidden, fc1) = (cfg.mlp_hidden(), cfg.mlp_fc1_width());
    let eva = cfg.family == BackboneFamily::Eva;
    for i in 0..cfg.depth {
        let comp = format!("blocks.{i}");
        let b = format!("backbone.blocks.{i}");
        add(format!("{b}.norm1.weight"), vec![d], Trainable, &comp);
        add(format!("{b}.norm1.bias"), vec![d], Trainable, &comp);
        if eva {
            // EVA-02: the qkv Linear has no bias; q and v have their own, k none.
            add(format!("{b}.attn.q_bias"), vec![d], Trainable, &comp);
            add(format!("{b}.attn.v_bias"), vec![d], Trainable, &comp);
            add(
                format!("{b}.attn.qkv.weight"),
                vec![3 * d, d],
                Trainable,
                &comp,
            );
        } else {
            add(
                format!("{b}.attn.qkv.weight"),
                vec![3 * d, d],
                Trainable,
                &comp,
            );
            add(format!("{b}.attn.qkv.bias"), vec![3 * d], Trainable, &comp);
        }
        for (m, out, inp) in [
            ("attn.proj", d, d),
            ("norm2", d, 0),
            ("mlp.fc1", fc1, d),
            ("mlp.fc2", d, hidden),
        ] {
            let wshape = if inp == 0 { vec![out] } else { vec![out, inp] };
            add(format!("{b}.{m}.weight"), wshape, Trainable, &comp);
            add(format!("{b}.{m}.bias"), vec![out], Trainable, &comp);
        }
    }
    if cfg.has_final_norm() {
        add("backbone.norm.weight".into(), vec![d], Trainable, "norm");
        add("backbone.norm.bias".into(), vec![d], Trainable, "norm");
    }
    for br in HEAD_BRANCHES {
        let comp = format!("box_head.{br}");
        let mut cin = d;
        for (j, cout) in cfg.head_widths().into_iter().enumerate() {
            let c = format!("box_head.conv{}_{br}", j + 1);
            add(
                format!("{c}.0.weight"),
                vec![cout, cin, 3, 3],
                Trainable,
                &comp,
            );
            add(format!("{c}.0.bias"), vec![cout], Trainable, &comp);
            add(format!("{c}.1.weight"), vec![cout], Trainable, &comp);
            add(format!("{c}.1.bias"), vec![cout], Trainable, &comp);
            add(
                format!("{c}.1.running_mean"),
                vec![cout],
                RunningStat,
                &comp,
            );
            add(format!("{c}.1.running_var"), vec![cout], RunningStat, &comp);
            cin = cout;
        }
        let c5 = branch_out_channels(br);
        add(
            format!("box_head.conv5_{br}.weight"),
            vec![c5, cin, 1, 1],
            Trainable,
            &comp,
        );
        add(
            format!("box_head.conv5_{br}.bias"),
            vec![c5],
            Trainable,
            &comp,
        );
    }
    v
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_official_checkpoint_sizes_are_reproduced() {
        // The 12-block checkpoint holds 8,081,541 float values: ours plus cls_token
        // (192) and the ImageNet pos_embed (197 * 192), which inference does not use.
        let s = parameter_specs(&ModelConfig::ortrack_deit());
        let all: usize = s.iter().map(ParamSpec::numel).sum();
        assert_eq!(all + 192 + 197 * 192, 8_081_541);
        // 242 entries = ours + cls_token + pos_embed + 12 num_batches_tracked.
        assert_eq!(s.len() + 2 + 12, 242);
        assert_eq!(
            parameter_specs(&ModelConfig::ortrack_d_deit()).len() + 14,
            170
        );
    }

    #[test]
    fn the_eva_checkpoint_sizes_are_reproduced() {
        // ortrack_eva.pth.tar: 254 entries, 7,217,633 values = ours plus cls_token
        // (192), the ImageNet pos_embed (257 x 192), fc_norm (2 x 192), all unused by
        // the reference forward, and 12 num_batches_tracked (one value each).
        for (cfg, entries, values) in [
            (ModelConfig::ortrack_eva(), 254, 7_217_633),
            (ModelConfig::ortrack_d_eva(), 176, 4_548_065),
        ] {
            let s = parameter_specs(&cfg);
            let all: usize = s.iter().map(ParamSpec::numel).sum();
            assert_eq!(all + 192 + 257 * 192 + 2 * 192 + 12, values);
            assert_eq!(s.len() + 4 + 12, entries);
            assert!(s.iter().all(|p| !p.name.starts_with("backbone.norm.")));
        }
    }
}
