//! `ortrack forward`: one batched forward pass of the candle network, for debugging and
//! parity checks against the PyTorch reference.

use anyhow::{bail, Context, Result};
use candle_core::{Device, Tensor};
use ortrack::model::{OrTrack, WeightTensor, Weights};

/// Arguments of `ortrack forward`.
#[derive(clap::Args)]
pub struct Args {
    /// Checkpoint: .pth.tar / .pth (PyTorch zip) or .safetensors.
    #[arg(long)]
    pub checkpoint: std::path::PathBuf,
    /// safetensors with `template` [B,3,H,W] and `search` [B,3,H,W], float32, normalised
    /// (`input.template` / `input.search`, the fixture's names, are accepted too).
    #[arg(long)]
    pub inputs: std::path::PathBuf,
    /// Output safetensors: `backbone_feat` [B,N,D], `score_map` [B,1,F,F], `size_map`
    /// [B,2,F,F], `offset_map` [B,2,F,F], `pred_boxes` [B,4] (cx, cy, w, h normalised, no Hann window).
    #[arg(long)]
    pub output: std::path::PathBuf,
}

fn input<'a>(w: &'a Weights, name: &str) -> Result<&'a WeightTensor> {
    w.get(name)
        .or_else(|| w.get(&format!("input.{name}")))
        .with_context(|| format!("{}: no tensor `{name}` (nor `input.{name}`)", w.source()))
}

fn to_weight(t: &Tensor) -> Result<WeightTensor> {
    Ok(WeightTensor {
        shape: t.dims().to_vec(),
        data: t.to_device(&Device::Cpu)?.flatten_all()?.to_vec1::<f32>()?,
    })
}

/// Runs `ortrack forward`.
pub fn run(args: Args) -> Result<()> {
    // With the `cuda` feature the network runs on GPU 0 when one is present.
    let dev = if cfg!(feature = "cuda") {
        Device::cuda_if_available(0)?
    } else {
        Device::Cpu
    };
    let model = OrTrack::load(&args.checkpoint, &dev)?;
    let cfg = model.config().clone();
    let inputs = Weights::load(&args.inputs)?;
    let mut tensors = Vec::new();
    for (name, side) in [("template", cfg.template_size), ("search", cfg.search_size)] {
        let t = input(&inputs, name)?;
        match t.shape[..] {
            [_, 3, h, w] if h == side && w == side => {}
            _ => bail!(
                "{}: `{name}` has shape {:?}, expected [B, 3, {side}, {side}]",
                args.inputs.display(),
                t.shape
            ),
        }
        tensors.push(Tensor::from_slice(&t.data, t.shape.as_slice(), &dev)?);
    }
    if tensors[0].dim(0)? != tensors[1].dim(0)? {
        bail!("template and search have different batch sizes");
    }
    let start = std::time::Instant::now();
    let o = model.forward(&tensors[0], &tensors[1])?;
    tracing::info!(
        "forward of batch {} in {:.1} ms",
        tensors[0].dim(0)?,
        start.elapsed().as_secs_f64() * 1e3
    );
    let out = Weights::from_tensors(
        "forward output",
        [
            ("backbone_feat".to_string(), to_weight(o.backbone_feat())?),
            ("score_map".to_string(), to_weight(&o.score_map)?),
            ("size_map".to_string(), to_weight(&o.size_map)?),
            ("offset_map".to_string(), to_weight(&o.offset_map)?),
            ("pred_boxes".to_string(), to_weight(&o.pred_boxes)?),
        ],
        None,
    );
    out.save_safetensors(&args.output, None)?;
    eprintln!("wrote {}", args.output.display());
    Ok(())
}
