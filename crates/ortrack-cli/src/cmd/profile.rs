//! `ortrack profile`: exact parameter count and multiply-accumulates of a network.

use anyhow::{Context, Result};
use ortrack::checkpoint::Weights;
use ortrack::network::profile::profile;
use ortrack::network::{parameter_specs, ModelConfig};

/// Arguments of `ortrack profile`.
#[derive(clap::Args)]
pub struct Args {
    /// Checkpoint (.pth.tar, .pth or .safetensors) whose architecture to profile; its
    /// tensors are checked against the network. Without it, a preset is profiled.
    #[arg(long)]
    pub checkpoint: Option<std::path::PathBuf>,
    /// Without --checkpoint: profile the 6-block student (ORTrack-D-DeiT) instead of
    /// the 12-block teacher (ORTrack-DeiT).
    #[arg(long)]
    pub student: bool,
    /// Print `{"params", "macs", "components": [{"name", "params", "macs"}]}` as JSON.
    #[arg(long)]
    pub json: bool,
}

/// Runs `ortrack profile`.
pub fn run(args: Args) -> Result<()> {
    let (cfg, what) = match &args.checkpoint {
        Some(path) => {
            let w = Weights::load(path)?;
            let cfg = w
                .config()
                .with_context(|| format!("reading the architecture of {}", path.display()))?;
            // The counts below are the network's; make sure the file really is that network.
            for s in parameter_specs(&cfg) {
                w.require(&s.name, &s.shape)?;
            }
            (cfg, path.display().to_string())
        }
        None if args.student => (
            ModelConfig::ortrack_d_deit(),
            "preset ORTrack-D-DeiT".into(),
        ),
        None => (ModelConfig::ortrack_deit(), "preset ORTrack-DeiT".into()),
    };
    let p = profile(&cfg);
    if args.json {
        let js = serde_json::json!({
            "params": p.params,
            "macs": p.macs,
            "components": p.components,
        });
        println!("{}", serde_json::to_string_pretty(&js)?);
        return Ok(());
    }
    println!(
        "{what}: {} family, D={} depth={} heads={} patch={} template={} search={} MLP hidden={} head channels={}",
        cfg.family.as_str(),
        cfg.embed_dim,
        cfg.depth,
        cfg.num_heads,
        cfg.patch_size,
        cfg.template_size,
        cfg.search_size,
        cfg.mlp_hidden(),
        cfg.head_channels
    );
    println!("{:<16} {:>12} {:>16}", "component", "params", "MACs/frame");
    let mut blocks = (0u64, 0u64, 0usize);
    for c in &p.components {
        if c.name.starts_with("blocks.") {
            blocks.0 += c.params;
            blocks.1 += c.macs;
            blocks.2 += 1;
            continue;
        }
        if blocks.2 > 0 {
            println!(
                "{:<16} {:>12} {:>16}",
                format!("blocks x{}", blocks.2),
                blocks.0,
                blocks.1
            );
            blocks.2 = 0;
        }
        println!("{:<16} {:>12} {:>16}", c.name, c.params, c.macs);
    }
    println!("{:<16} {:>12} {:>16}", "total", p.params, p.macs);
    println!(
        "\nours: {:.3}M params, {:.3} GMac per frame (batch 1, template + search): every conv and\n\
         linear multiply-accumulate plus the attention products q·kᵀ and attn·v; element-wise\n\
         ops not counted; params exclude BatchNorm running stats and unused checkpoint entries.",
        p.params as f64 / 1e6,
        p.macs as f64 / 1e9
    );
    println!(
        "thop convention (paper Table 1): {:.3}M params, {:.3} GMac: thop sees nn.Module leaves only,\n\
         so the attention matmuls ({:.3} GMac) and the parameters held outside leaf modules\n\
         ({} params: pos_embed_z/x{}) are not counted, while BatchNorm/LayerNorm add 4 ops per element.",
        p.thop_params as f64 / 1e6,
        p.thop_macs as f64 / 1e9,
        (cfg.depth * 2 * cfg.num_tokens() * cfg.num_tokens() * cfg.embed_dim) as f64 / 1e9,
        p.params - p.thop_params,
        if cfg.family == ortrack::network::BackboneFamily::Eva {
            ", EVA-02's attn.q_bias/v_bias"
        } else {
            ""
        }
    );
    Ok(())
}
