//! Putting a run together: the candle network with its parameters in a `VarMap`,
//! its initialisation, the data pipeline, the masking operator and (for a student)
//! the frozen teacher, then [`trainer::run`]. `ortrack train` and `ortrack distill`
//! are thin wrappers around [`train()`] and [`distill()`].

use std::path::{Path, PathBuf};
use std::sync::Arc;

use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::checkpoint::Weights;
use crate::model::OrTrack;
use crate::network::ModelConfig;
use crate::train::config::RunConfig;
use crate::train::data::loader::{BatchStream, LoaderConfig, PairSource};
use crate::train::data::processing::{Processing, ProcessingConfig};
use crate::train::data::{open_dataset, Sampler, SamplerConfig, TrackingDataset};
use crate::train::distill;
use crate::train::init::{self, PosEmbedInit};
use crate::train::trainer::{
    self, Batch, BatchSource, ForwardMode, NetworkOutput, RunOptions, RunSummary, TrainError,
    TrainableNetwork,
};

/// Everything a run needs besides its config.
#[derive(Debug, Clone)]
pub struct SessionOptions {
    /// `--data NAME=DIR` pairs (`val.NAME=DIR` for a validation-only folder).
    pub data: Vec<(String, PathBuf)>,
    /// `RUN_DIR` and the stopping / resuming options.
    pub run: RunOptions,
    /// Where tensors live.
    pub device: Device,
}

/// The candle network as the loop trains it.
pub struct Trainable {
    net: OrTrack,
}

impl Trainable {
    /// The wrapped network.
    pub fn network(&self) -> &OrTrack {
        &self.net
    }
}

impl TrainableNetwork for Trainable {
    fn model_config(&self) -> &ModelConfig {
        self.net.config()
    }

    fn forward_train(
        &self,
        template: &Tensor,
        search: &Tensor,
        mode: ForwardMode,
    ) -> candle_core::Result<NetworkOutput> {
        let out = match mode {
            ForwardMode::Train { seed } => {
                let mut rng = ChaCha8Rng::seed_from_u64(seed);
                self.net.forward_t(template, search, Some(&mut rng))?
            }
            ForwardMode::Eval => {
                let o = self.net.forward_t(template, search, None)?;
                // A frozen network: no graph is kept behind its outputs.
                return Ok(NetworkOutput {
                    backbone_feat: o.backbone.feat.detach(),
                    score_map: o.score_map.detach(),
                    size_map: o.size_map.detach(),
                    offset_map: o.offset_map.detach(),
                });
            }
        };
        Ok(NetworkOutput {
            backbone_feat: out.backbone.feat,
            score_map: out.score_map,
            size_map: out.size_map,
            offset_map: out.offset_map,
        })
    }
}

/// Batches of the data pipeline as tensors on the training device.
pub struct StreamSource {
    stream: BatchStream,
    device: Device,
}

impl BatchSource for StreamSource {
    fn batch(&mut self, epoch: usize, index: usize) -> Result<Batch, String> {
        let b = self
            .stream
            .batch(epoch as u64, index)
            .map_err(|e| e.to_string())?;
        let e = |e: candle_core::Error| e.to_string();
        Ok(Batch {
            template: Tensor::from_slice(&b.template, &b.template_shape()[..], &self.device)
                .map_err(e)?,
            search: Tensor::from_slice(&b.search, &b.search_shape()[..], &self.device)
                .map_err(e)?,
            search_anno: Tensor::from_slice(&b.search_anno, (b.batch_size, 4), &self.device)
                .map_err(e)?,
            heatmap: Tensor::from_slice(&b.heatmap, &b.heatmap_shape()[..], &self.device)
                .map_err(e)?,
        })
    }
}

/// `cpu`, `cuda` or `cuda:N` (CUDA needs the `cuda` feature and a GPU).
pub fn parse_device(s: &str) -> Result<Device, TrainError> {
    let bad = || TrainError::Setup(format!("--device `{s}`: expected cpu, cuda or cuda:N"));
    if s == "cpu" {
        return Ok(Device::Cpu);
    }
    let ordinal = match s.strip_prefix("cuda") {
        Some("") => 0,
        Some(rest) => rest
            .strip_prefix(':')
            .and_then(|n| n.parse().ok())
            .ok_or_else(bad)?,
        None => return Err(bad()),
    };
    Device::new_cuda(ordinal).map_err(|e| {
        TrainError::Setup(format!(
            "--device {s}: {e} (build with `--features cuda` on a machine with an NVIDIA GPU)"
        ))
    })
}

fn find_dir<'a>(data: &'a [(String, PathBuf)], name: &str, validation: bool) -> Option<&'a Path> {
    let find = |key: &str| {
        data.iter()
            .find(|(n, _)| n.eq_ignore_ascii_case(key))
            .map(|(_, p)| p.as_path())
    };
    if validation {
        if let Some(p) = find(&format!("val.{name}")) {
            return Some(p);
        }
    }
    find(name)
}

/// The data pipeline of `DATA.TRAIN` (or `DATA.VAL`) over the `--data` folders.
pub fn batch_source(
    cfg: &RunConfig,
    data: &[(String, PathBuf)],
    validation: bool,
    device: &Device,
) -> Result<StreamSource, TrainError> {
    let mix = if validation {
        &cfg.data.val
    } else {
        &cfg.data.train
    };
    let what = if validation { "DATA.VAL" } else { "DATA.TRAIN" };
    if mix.datasets_name.is_empty() {
        return Err(TrainError::Setup(format!("{what}.DATASETS_NAME is empty")));
    }
    let mut sets: Vec<Arc<dyn TrackingDataset>> = Vec::new();
    for name in &mix.datasets_name {
        let dir = find_dir(data, name, validation).ok_or_else(|| {
            TrainError::Setup(format!(
                "{what} names `{name}` but no `--data {name}=DIR` was given{}",
                if validation {
                    format!(" (or `--data val.{name}=DIR`)")
                } else {
                    String::new()
                }
            ))
        })?;
        let ds = open_dataset(name, dir)
            .map_err(|e| TrainError::Setup(format!("{name} at {}: {e}", dir.display())))?;
        sets.push(Arc::from(ds));
    }
    let sampler = Sampler::new(
        sets,
        SamplerConfig {
            ratios: mix.datasets_ratio.clone(),
            max_gap: cfg.data.max_sample_interval,
            ..SamplerConfig::default()
        },
    )
    .map_err(|e| TrainError::Setup(format!("{what}: {e}")))?;
    let d = &cfg.data;
    let f32x3 = |v: [f64; 3]| [v[0] as f32, v[1] as f32, v[2] as f32];
    let processing = Processing::new(ProcessingConfig {
        template_factor: d.template.factor,
        template_size: d.template.size,
        search_factor: d.search.factor,
        search_size: d.search.size,
        stride: cfg.model.backbone.stride,
        search_scale_jitter: d.search.scale_jitter,
        search_center_jitter: d.search.center_jitter,
        template_scale_jitter: d.template.scale_jitter,
        template_center_jitter: d.template.center_jitter,
        mean: f32x3(d.mean),
        std: f32x3(d.std),
        ..ProcessingConfig::default()
    })
    .map_err(|e| TrainError::Setup(format!("DATA: {e}")))?;
    // Validation draws its own pairs: a different seed stream.
    let seed = if validation {
        cfg.train.seed ^ 0x5641_4c49_4441_5445
    } else {
        cfg.train.seed
    };
    let source = PairSource::new(sampler, processing, seed);
    let stream = BatchStream::new(
        Arc::new(source),
        LoaderConfig {
            batch_size: cfg.train.batch_size,
            samples_per_epoch: mix.sample_per_epoch,
            num_workers: cfg.train.num_worker.max(1),
            prefetch: 2,
        },
    );
    Ok(StreamSource {
        stream,
        device: device.clone(),
    })
}

/// A fresh trainable network for `model`: seeded initialisation, then the ImageNet
/// backbone of `MODEL.PRETRAIN_FILE` if one is given.
pub fn build_network(
    cfg: &RunConfig,
    model: &ModelConfig,
    device: &Device,
) -> Result<(VarMap, Trainable), TrainError> {
    let varmap = VarMap::new();
    let vb = VarBuilder::from_varmap(&varmap, DType::F32, device);
    let mut net = OrTrack::new(vb, model).map_err(|source| TrainError::Candle {
        step: 0,
        context: "building the network",
        source,
    })?;
    net.set_drop_path_rate(cfg.train.drop_path_rate);
    let vars = trainer::named_vars(&varmap);
    init::init_fresh(&vars, cfg.train.seed).map_err(|e| TrainError::Setup(e.to_string()))?;
    let file = cfg.model.pretrain_file.trim();
    if !file.is_empty() {
        let w = Weights::load(file)
            .map_err(|e| TrainError::Setup(format!("MODEL.PRETRAIN_FILE: {e}")))?;
        let pos = if cfg.model.backbone.pos_embed_init == "imagenet" {
            PosEmbedInit::ImageNet
        } else {
            PosEmbedInit::Zero
        };
        let n =
            init::load_imagenet(&vars, &w, pos).map_err(|e| TrainError::Setup(e.to_string()))?;
        tracing::info!("ImageNet backbone: {n} tensors from {file}");
    }
    Ok((varmap, Trainable { net }))
}

fn model_config(cfg: &RunConfig) -> Result<ModelConfig, TrainError> {
    cfg.model_config().map_err(TrainError::Setup)
}

fn validation_source(
    cfg: &RunConfig,
    opts: &SessionOptions,
) -> Result<Option<StreamSource>, TrainError> {
    if !cfg.data.val.enabled || cfg.data.val.datasets_name.is_empty() {
        return Ok(None);
    }
    batch_source(cfg, &opts.data, true, &opts.device).map(Some)
}

/// `ortrack train`: a teacher with ORR.
pub fn train(cfg: &RunConfig, opts: &SessionOptions) -> Result<RunSummary, TrainError> {
    // Before the data and the network are loaded (the trainer checks it again).
    if !opts.run.resume {
        trainer::check_fresh_run_folder(&opts.run.output)?;
    }
    let model = model_config(cfg)?;
    let (varmap, net) = build_network(cfg, &model, &opts.device)?;
    let mut data = batch_source(cfg, &opts.data, false, &opts.device)?;
    let mut val = validation_source(cfg, opts)?;
    let masking = trainer::masking_from_config(cfg)?;
    trainer::run(
        cfg,
        &net,
        &varmap,
        &mut data,
        val.as_mut().map(|v| v as &mut dyn BatchSource),
        masking.as_ref().map(|m| m as &dyn trainer::TemplateMasker),
        None,
        &opts.run,
    )
}

/// How a student starts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StudentInit {
    /// Fresh head, first blocks from `MODEL.PRETRAIN_FILE` (random if empty).
    ImageNet,
    /// Every tensor the teacher has with the same name and shape: its first blocks,
    /// embeddings, final norm and head.
    Teacher,
}

/// `ortrack distill`: a student distilled from the teacher checkpoint with AFKD.
pub fn distill(
    cfg: &RunConfig,
    opts: &SessionOptions,
    teacher_path: &Path,
    student_init: StudentInit,
) -> Result<RunSummary, TrainError> {
    if !opts.run.resume {
        trainer::check_fresh_run_folder(&opts.run.output)?;
    }
    let model = model_config(cfg)?;
    let tw =
        Weights::load(teacher_path).map_err(|e| TrainError::Setup(format!("--teacher: {e}")))?;
    let teacher_net = OrTrack::from_weights(&tw, &opts.device)
        .map_err(|e| TrainError::Setup(format!("--teacher {}: {e}", teacher_path.display())))?;
    distill::check_pair(&model, teacher_net.config()).map_err(TrainError::Setup)?;
    let teacher = Trainable { net: teacher_net };
    let (varmap, student) = build_network(cfg, &model, &opts.device)?;
    if student_init == StudentInit::Teacher && !opts.run.resume {
        let vars = trainer::named_vars(&varmap);
        let n =
            init::load_from_network(&vars, &tw).map_err(|e| TrainError::Setup(e.to_string()))?;
        tracing::info!(
            "student: {n} tensors from the teacher {}",
            teacher_path.display()
        );
    }
    let mut data = batch_source(cfg, &opts.data, false, &opts.device)?;
    let mut val = validation_source(cfg, opts)?;
    let masking = trainer::masking_from_config(cfg)?;
    trainer::run(
        cfg,
        &student,
        &varmap,
        &mut data,
        val.as_mut().map(|v| v as &mut dyn BatchSource),
        masking.as_ref().map(|m| m as &dyn trainer::TemplateMasker),
        Some(distill::distillation(cfg, &teacher)),
        &opts.run,
    )
}
