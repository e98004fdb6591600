//! `ortrack convert`: a checkpoint to our self-describing safetensors format.

use anyhow::{Context, Result};
use ortrack::checkpoint::Weights;
use ortrack::network::parameter_specs;

/// Arguments of `ortrack convert`.
#[derive(clap::Args)]
pub struct Args {
    /// Input checkpoint: .pth.tar / .pth (PyTorch zip) or .safetensors.
    pub input: std::path::PathBuf,
    /// Output .safetensors file (written atomically), with the model config in its metadata.
    pub output: std::path::PathBuf,
}

/// Runs `ortrack convert`.
pub fn run(args: Args) -> Result<()> {
    // Before reading: a .pth.tar would become safetensors under its own name,
    // a .safetensors lose its training metadata.
    ortrack::files::check_outputs_spare_inputs(
        &[("OUTPUT", &args.output)],
        &[("INPUT", &args.input)],
    )?;
    let w = Weights::load(&args.input)?;
    let cfg = w
        .config()
        .with_context(|| format!("reading the architecture of {}", args.input.display()))?;
    let specs = parameter_specs(&cfg);
    let missing: Vec<&str> = specs
        .iter()
        .filter(|s| w.get(&s.name).is_none())
        .map(|s| s.name.as_str())
        .collect();
    if missing.is_empty() {
        // A full tracker checkpoint: every tensor must have the network's shape.
        for s in &specs {
            w.require(&s.name, &s.shape)?;
        }
    } else {
        tracing::warn!(
            "{} lacks {} of the network's {} tensors (e.g. `{}`): converted as-is (a backbone for training, not a tracker)",
            args.input.display(),
            missing.len(),
            specs.len(),
            missing[0]
        );
    }
    w.save_safetensors(&args.output, Some(&cfg))?;
    eprintln!(
        "wrote {} ({} tensors, config: D={} depth={} heads={} template={} search={})",
        args.output.display(),
        w.len(),
        cfg.embed_dim,
        cfg.depth,
        cfg.num_heads,
        cfg.template_size,
        cfg.search_size
    );
    Ok(())
}
