//! `ortrack forward`: one batched forward pass of the network (the fast CPU engine,
//! sample by sample, or the candle model), for debugging and parity checks against
//! the PyTorch reference.

use anyhow::{bail, Context, Result};
use candle_core::{Device, Tensor};
use ortrack::backend::EngineKind;
use ortrack::checkpoint::{WeightTensor, Weights};
use ortrack::engine::FastNetwork;
use ortrack::model::OrTrack;
use ortrack::network::HeadMaps;
use ortrack::network::ModelConfig;
use ortrack::tracker::decode::decode_windowed;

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
    /// Inference engine: `fast` (this crate's CPU engine) or `candle` (the
    /// reference implementation; on GPU 0 with the `cuda` feature).
    #[arg(long, default_value = "fast")]
    pub engine: EngineKind,
    /// Threads of the fast engine (0: all cores).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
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

/// The inputs of `path`, checked against the architecture: `(template, search)`
/// as `(shape, values)`.
fn read_inputs(path: &std::path::Path, cfg: &ModelConfig) -> Result<[WeightTensor; 2]> {
    let inputs = Weights::load_tensors(path)?;
    let read = |name: &str, side: usize| -> Result<WeightTensor> {
        let t = input(&inputs, name)?;
        match t.shape[..] {
            [_, 3, h, w] if h == side && w == side => Ok(t.clone()),
            _ => bail!(
                "{}: `{name}` has shape {:?}, expected [B, 3, {side}, {side}]",
                path.display(),
                t.shape
            ),
        }
    };
    let z = read("template", cfg.template_size)?;
    let x = read("search", cfg.search_size)?;
    if z.shape[0] == 0 {
        bail!(
            "{}: the inputs hold no sample (batch size 0); expected [B, 3, H, W] with B >= 1",
            path.display()
        );
    }
    for (name, t) in [("template", &z), ("search", &x)] {
        if let Some(i) = t.data.iter().position(|v| !v.is_finite()) {
            let per = t.data.len() / t.shape[0].max(1);
            bail!(
                "{}: `{name}` holds a non-finite value ({}) in sample {}; the network needs finite inputs",
                path.display(),
                t.data[i],
                i / per.max(1)
            );
        }
    }
    if z.shape[0] != x.shape[0] {
        bail!(
            "{}: template and search have different batch sizes ({} and {})",
            path.display(),
            z.shape[0],
            x.shape[0]
        );
    }
    Ok([z, x])
}

/// Runs `ortrack forward`.
pub fn run(args: Args) -> Result<()> {
    ortrack::files::check_outputs_spare_inputs(
        &[("--output", &args.output)],
        &[
            ("--inputs", &args.inputs),
            ("--checkpoint", &args.checkpoint),
        ],
    )?;
    let weights = Weights::load(&args.checkpoint)
        .with_context(|| format!("loading checkpoint {}", args.checkpoint.display()))?;
    let cfg = weights.config()?;
    let [z, x] = read_inputs(&args.inputs, &cfg)?;
    let start = std::time::Instant::now();
    let outputs = match args.engine {
        EngineKind::Fast => forward_fast(&weights, &cfg, &z, &x, args.threads)?,
        EngineKind::Candle => forward_candle(&weights, &z, &x)?,
    };
    tracing::info!(
        "{} forward of batch {} in {:.1} ms",
        args.engine,
        z.shape[0],
        start.elapsed().as_secs_f64() * 1e3
    );
    let out = Weights::from_tensors("forward output", outputs, None);
    out.save_safetensors(&args.output, None)?;
    eprintln!("wrote {}", args.output.display());
    Ok(())
}

/// The candle model on the whole batch.
fn forward_candle(
    weights: &Weights,
    z: &WeightTensor,
    x: &WeightTensor,
) -> Result<Vec<(String, WeightTensor)>> {
    // With the `cuda` feature the network runs on GPU 0 when one is present.
    let dev = if cfg!(feature = "cuda") {
        Device::cuda_if_available(0)?
    } else {
        Device::Cpu
    };
    let model = OrTrack::from_weights(weights, &dev)?;
    let z = Tensor::from_slice(&z.data, z.shape.as_slice(), &dev)?;
    let x = Tensor::from_slice(&x.data, x.shape.as_slice(), &dev)?;
    let o = model.forward(&z, &x)?;
    Ok(vec![
        ("backbone_feat".to_string(), to_weight(o.backbone_feat())?),
        ("score_map".to_string(), to_weight(&o.score_map)?),
        ("size_map".to_string(), to_weight(&o.size_map)?),
        ("offset_map".to_string(), to_weight(&o.offset_map)?),
        ("pred_boxes".to_string(), to_weight(&o.pred_boxes)?),
    ])
}

/// The fast engine, one sample at a time (it is built for batch 1); the box is
/// the plain score maximum's, as the network's own `cal_bbox` decodes it.
fn forward_fast(
    weights: &Weights,
    cfg: &ModelConfig,
    z: &WeightTensor,
    x: &WeightTensor,
    threads: usize,
) -> Result<Vec<(String, WeightTensor)>> {
    let mut net = FastNetwork::new(cfg, weights, crate::cmd::resolve_threads(threads))?;
    let b = z.shape[0];
    let (nz, nx) = (z.data.len() / b.max(1), x.data.len() / b.max(1));
    let fs = cfg.search_feat_size();
    let ones = vec![1.0f32; fs * fs];
    let mut maps = HeadMaps::zeros(fs);
    let mut scratch = Vec::new();
    let (mut feat, mut score, mut size, mut offset, mut boxes) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for i in 0..b {
        let trace = net.forward_traced(
            &z.data[i * nz..(i + 1) * nz],
            &x.data[i * nx..(i + 1) * nx],
            &mut maps,
        )?;
        feat.extend_from_slice(&trace.backbone_feat);
        score.extend_from_slice(&maps.score);
        size.extend_from_slice(&maps.size);
        offset.extend_from_slice(&maps.offset);
        boxes.extend_from_slice(&decode_windowed(&maps, &ones, &mut scratch).box_cxcywh);
    }
    let tokens = feat.len() / (b.max(1) * cfg.embed_dim);
    let t = |data: Vec<f32>, shape: Vec<usize>| WeightTensor { shape, data };
    Ok(vec![
        (
            "backbone_feat".to_string(),
            t(feat, vec![b, tokens, cfg.embed_dim]),
        ),
        ("score_map".to_string(), t(score, vec![b, 1, fs, fs])),
        ("size_map".to_string(), t(size, vec![b, 2, fs, fs])),
        ("offset_map".to_string(), t(offset, vec![b, 2, fs, fs])),
        ("pred_boxes".to_string(), t(boxes, vec![b, 4])),
    ])
}
