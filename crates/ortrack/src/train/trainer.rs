//! The training loop shared by the teacher (`ortrack train`, ORR) and the student
//! (`ortrack distill`, AFKD).
//!
//! One step: the batch's template and search crops go through the network in
//! training mode; the prediction loss is computed on that clean forward; with ORR
//! on, a second forward with the masked template gives `L_orr` (the masked forward
//! detached); for a student the frozen teacher runs in eval mode without graph and
//! `L_afkd` pulls the student's `backbone_feat` towards the teacher's. The total is
//! back-propagated and AdamW steps (clipped gradients, backbone at 0.1x).
//!
//! Reproducibility: the data of batch `b` of epoch `e` depends only on
//! `(seed, e, b)` (see [`BatchSource`]), and the masks and stochastic depth of
//! global step `s` only on `(seed, s)`; a checkpoint holds the weights (BatchNorm
//! statistics included), the optimiser moments and the position, so `--resume`
//! continues with the very same sequence of numbers.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use candle_core::{DType, Device, Tensor, Var};
use candle_nn::VarMap;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::network::ModelConfig;
use crate::train::checkpoint::{self, CheckpointError, TrainState, TRAIN_STATE_KEY};
use crate::train::config::RunConfig;
use crate::train::logging::{EventWriter, MetricsLog};
use crate::train::losses::{self, Afkd, OrrLoss, PredictionLossWeights};
use crate::train::optim::{self, AdamW, AdamWConfig, OptimError, StepDecay};

/// Errors of a training run.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// A tensor operation failed.
    #[error("training step {step}: {context}: {source}")]
    Candle {
        /// Global step.
        step: u64,
        /// What was being done.
        context: &'static str,
        /// The underlying error.
        #[source]
        source: candle_core::Error,
    },
    /// Optimiser failure.
    #[error(transparent)]
    Optim(#[from] OptimError),
    /// Checkpoint failure.
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    /// The data pipeline failed.
    #[error("training data, epoch {epoch} batch {batch}: {message}")]
    Data {
        /// Epoch.
        epoch: usize,
        /// Batch.
        batch: usize,
        /// What failed.
        message: String,
    },
    /// Log files could not be written.
    #[error("log {path}: {source}")]
    Log {
        /// The file.
        path: String,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// The run cannot start as configured.
    #[error("{0}")]
    Setup(String),
    /// The loss is not finite.
    #[error("training step {step}: the loss is {value} (diverged)")]
    Diverged {
        /// Global step.
        step: u64,
        /// The loss.
        value: f64,
    },
    /// A signal stopped the run after step `step`, checkpointed there so
    /// `--resume` continues.
    #[error("{signal} after step {step}; checkpointed, continue with --resume")]
    Interrupted {
        /// The last finished step.
        step: u64,
        /// The signal.
        signal: crate::cancel::Interrupted,
    },
}

/// How a forward pass runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ForwardMode {
    /// Training: BatchNorm on batch statistics (updating the running ones),
    /// stochastic depth drawn from this seed.
    Train {
        /// Seed of this forward's stochastic-depth draws.
        seed: u64,
    },
    /// Evaluation: BatchNorm on running statistics, no stochastic depth.
    Eval,
}

/// What the training losses need from a forward pass.
#[derive(Debug, Clone)]
pub struct NetworkOutput {
    /// Final-LayerNorm output over all tokens, `[B, Nz + Nx, D]`.
    pub backbone_feat: Tensor,
    /// Clamped-sigmoid score map `[B, 1, H, W]`.
    pub score_map: Tensor,
    /// Clamped-sigmoid size map `[B, 2, H, W]`.
    pub size_map: Tensor,
    /// Offset map `[B, 2, H, W]`.
    pub offset_map: Tensor,
}

/// A network the loop can train: the candle network with its parameters in a `VarMap`.
pub trait TrainableNetwork {
    /// Its architecture.
    fn model_config(&self) -> &ModelConfig;
    /// Batched forward of normalised crops `[B, 3, Hz, Wz]` and `[B, 3, Hx, Wx]`.
    fn forward_train(
        &self,
        template: &Tensor,
        search: &Tensor,
        mode: ForwardMode,
    ) -> candle_core::Result<NetworkOutput>;
}

/// One training batch, on the training device.
#[derive(Debug, Clone)]
pub struct Batch {
    /// Normalised template crops `[B, 3, Hz, Wz]`.
    pub template: Tensor,
    /// Normalised search crops `[B, 3, Hx, Wx]`.
    pub search: Tensor,
    /// Search GT `(x, y, w, h)` normalised to the crop, `[B, 4]` (not clamped).
    pub search_anno: Tensor,
    /// Gaussian heat-map targets `[B, H, W]`.
    pub heatmap: Tensor,
}

/// A deterministic source of batches: batch `index` of `epoch` (1-based) must be
/// the same whenever it is asked for, so runs are reproducible and resumable.
pub trait BatchSource {
    /// The batch.
    fn batch(&mut self, epoch: usize, index: usize) -> Result<Batch, String>;
}

/// Masks template crops (the ORR operator `m`).
pub trait TemplateMasker {
    /// The masked templates `[B, 3, Hz, Wz]`, random draws from `rng`.
    fn mask(&self, template: &Tensor, rng: &mut ChaCha8Rng) -> candle_core::Result<Tensor>;
}

impl TemplateMasker for crate::train::masking::Masking {
    /// One mask per sample, a masked block zeroed in every channel.
    fn mask(&self, template: &Tensor, rng: &mut ChaCha8Rng) -> candle_core::Result<Tensor> {
        let (b, _, h, w) = template.dims4()?;
        let (rows, cols) = self.grid();
        if rows == 0 || cols == 0 || h % rows != 0 || w % cols != 0 {
            candle_core::bail!("template {h}x{w} does not split into the {rows}x{cols} mask grid");
        }
        let (bh, bw) = (h / rows, w / cols);
        let mut keep = vec![1f32; b * h * w];
        for i in 0..b {
            let m = self.sample(rng);
            for r in 0..rows {
                for c in 0..cols {
                    if m.is_masked(r, c) {
                        for y in r * bh..(r + 1) * bh {
                            keep[(i * h + y) * w + c * bw..(i * h + y) * w + (c + 1) * bw]
                                .fill(0.0);
                        }
                    }
                }
            }
        }
        let keep =
            Tensor::from_vec(keep, (b, 1, h, w), template.device())?.to_dtype(template.dtype())?;
        template.broadcast_mul(&keep)
    }
}

impl TemplateMasker for crate::train::masking::CutMix {
    /// Sample `i` gets a [`CutMix::sample_box`](crate::train::masking::CutMix::sample_box)
    /// box of sample `(i + 1) % B` (a batch of one mixes with itself: unchanged).
    fn mask(&self, template: &Tensor, rng: &mut ChaCha8Rng) -> candle_core::Result<Tensor> {
        let (b, _, h, w) = template.dims4()?;
        let mut paste = vec![0f32; b * h * w];
        for i in 0..b {
            let c = crate::train::masking::CutMix::sample_box(h, w, rng);
            for y in c.y0..c.y1 {
                paste[(i * h + y) * w + c.x0..(i * h + y) * w + c.x1].fill(1.0);
            }
        }
        let paste =
            Tensor::from_vec(paste, (b, 1, h, w), template.device())?.to_dtype(template.dtype())?;
        let next: Vec<u32> = (0..b as u32).map(|i| (i + 1) % b as u32).collect();
        let next = Tensor::new(next.as_slice(), template.device())?;
        let partner = template.index_select(&next, 0)?;
        let keep = paste.affine(-1.0, 1.0)?;
        template
            .broadcast_mul(&keep)?
            .add(&partner.broadcast_mul(&paste)?)
    }
}

/// The second template view of ORR (`TRAIN.MASKING.OPERATOR`).
#[derive(Debug, Clone)]
pub enum OrrView {
    /// A masking operator (`m_C`, `m_U` or none).
    Mask(crate::train::masking::Masking),
    /// CutMix from another template of the batch.
    CutMix(crate::train::masking::CutMix),
}

impl TemplateMasker for OrrView {
    fn mask(&self, template: &Tensor, rng: &mut ChaCha8Rng) -> candle_core::Result<Tensor> {
        match self {
            OrrView::Mask(m) => m.mask(template, rng),
            OrrView::CutMix(c) => c.mask(template, rng),
        }
    }
}

/// The ORR view of `TRAIN.MASKING` for the run's template size (blocks of one
/// patch), or `None` when ORR is off.
pub fn masking_from_config(cfg: &RunConfig) -> Result<Option<OrrView>, TrainError> {
    use crate::train::masking::{CutMix, Masking, MaskingKind};
    if !cfg.train.orr.enabled {
        return Ok(None);
    }
    let kind = match cfg.train.masking.operator.as_str() {
        "cox" => MaskingKind::Cox,
        "uniform" => MaskingKind::Uniform,
        "cutmix" => return Ok(Some(OrrView::CutMix(CutMix))),
        _ => MaskingKind::None,
    };
    let size = cfg.data.template.size;
    Masking::new(
        kind,
        size,
        size,
        cfg.model.backbone.stride,
        cfg.train.masking.ratio,
    )
    .map(|m| Some(OrrView::Mask(m)))
    .map_err(|e| TrainError::Setup(format!("TRAIN.MASKING: {e}")))
}

/// The distillation part of a student run.
pub struct Distillation<'a> {
    /// The frozen teacher.
    pub teacher: &'a dyn TrainableNetwork,
    /// The AFKD weights.
    pub afkd: Afkd,
    /// Run the teacher in train mode (BatchNorm on batch statistics, as the
    /// reference does) instead of eval mode.
    pub teacher_train_mode: bool,
}

/// Command-line options of a run.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// `RUN_DIR`.
    pub output: PathBuf,
    /// Stop after this many optimiser steps in total (a checkpoint is written there).
    pub max_steps: Option<u64>,
    /// Continue from the latest checkpoint in `RUN_DIR/checkpoints/`.
    pub resume: bool,
    /// Show a progress bar.
    pub progress: bool,
}

/// Averages over a logging window.
#[derive(Debug, Default, Clone)]
struct Window {
    n: usize,
    sums: HashMap<&'static str, f64>,
}

/// Every metric a window sums (the keys a checkpoint's window may restore, and
/// those a metrics line reports), the distillation-only ones last.
const WINDOW_KEYS: [&str; 9] = [
    "loss",
    "loss_giou",
    "loss_l1",
    "loss_focal",
    "loss_orr",
    "iou",
    "grad_norm",
    "loss_afkd",
    "feat_distance",
];

impl Window {
    fn to_state(&self, started: Instant) -> checkpoint::MetricsWindow {
        checkpoint::MetricsWindow {
            steps: self.n,
            seconds: started.elapsed().as_secs_f64(),
            sums: self.sums.iter().map(|(k, v)| (k.to_string(), *v)).collect(),
        }
    }

    fn from_state(w: &checkpoint::MetricsWindow) -> Self {
        let sums = WINDOW_KEYS
            .iter()
            .filter_map(|k| w.sums.get(*k).map(|v| (*k, *v)))
            .collect();
        Self { n: w.steps, sums }
    }

    fn add(&mut self, k: &'static str, v: f64) {
        *self.sums.entry(k).or_insert(0.0) += v;
    }
    fn mean(&self, k: &str) -> f64 {
        self.sums.get(k).copied().unwrap_or(0.0) / self.n.max(1) as f64
    }
}

/// Figures of a finished (or stopped) run.
#[derive(Debug, Clone)]
pub struct RunSummary {
    /// Optimiser steps done in total.
    pub global_step: u64,
    /// Last epoch worked on.
    pub epoch: usize,
    /// The last checkpoint written (weights file).
    pub last_checkpoint: Option<PathBuf>,
}

/// Differentiable box decoding of the center head (OSTrack `cal_bbox`): the
/// score map's argmax cell (first maximum), size and offset read there;
/// `(cx, cy, w, h)` normalised, `[B, 4]`.
pub fn decode_boxes(score: &Tensor, size: &Tensor, offset: &Tensor) -> candle_core::Result<Tensor> {
    let (b, _, h, w) = score.dims4()?;
    let idx = score.flatten_from(1)?.argmax_keepdim(1)?; // [B, 1] u32
    let idx2 = idx.unsqueeze(1)?.expand((b, 2, 1))?.contiguous()?;
    let size = size
        .flatten_from(2)?
        .contiguous()?
        .gather(&idx2, 2)?
        .squeeze(2)?; // [B, 2]
    let offset = offset
        .flatten_from(2)?
        .contiguous()?
        .gather(&idx2, 2)?
        .squeeze(2)?;
    let idx_f = idx.to_dtype(DType::F32)?.to_dtype(score.dtype())?;
    let col = (&idx_f - ((&idx_f / w as f64)?.floor()? * w as f64)?)?;
    let row = (&idx_f / w as f64)?.floor()?;
    let cx = ((col + offset.narrow(1, 0, 1)?)? / w as f64)?;
    let cy = ((row + offset.narrow(1, 1, 1)?)? / h as f64)?;
    Tensor::cat(&[cx, cy, size], 1)
}

/// Names and variables of a `VarMap`, sorted by name.
pub fn named_vars(varmap: &VarMap) -> Vec<(String, Var)> {
    let data = varmap.data().lock().expect("VarMap lock");
    let mut v: Vec<(String, Var)> = data.iter().map(|(k, v)| (k.clone(), v.clone())).collect();
    v.sort_by(|a, b| a.0.cmp(&b.0));
    v
}

fn seed_for(seed: u64, stream: u64, position: u64) -> u64 {
    // SplitMix64 finaliser over the combined words: independent streams per use.
    let mut z = seed
        ^ stream.wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ position.wrapping_mul(0xD1B5_4A32_D192_ED03);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Refuses to resume a checkpoint under a config that changes what a step
/// is: the pairs per step and per epoch fix the data position the checkpoint
/// stores, so a changed value would silently train a different run.
fn check_resumable(saved: &serde_json::Value, cfg: &RunConfig) -> Result<(), TrainError> {
    let now = cfg.to_tree();
    for key in ["TRAIN.BATCH_SIZE", "DATA.TRAIN.SAMPLE_PER_EPOCH"] {
        let get = |tree: &serde_json::Value| {
            key.split('.')
                .try_fold(tree, |node, k| node.get(k))
                .cloned()
        };
        let (was, is) = (get(saved), get(&now));
        if was.is_some() && was != is {
            return Err(TrainError::Setup(format!(
                "--resume: the checkpoint was trained with {key} {} but the config says {}; \
                 resume with the same value, or train into a new output folder",
                was.unwrap_or_default(),
                is.unwrap_or_default()
            )));
        }
    }
    Ok(())
}

/// The files of an earlier run in the run folder `output`, as the trainer writes
/// them: `metrics.jsonl`, checkpoints (`checkpoints/*.safetensors`) and
/// TensorBoard event files (`tensorboard/events.out.tfevents.*`). Relative to
/// `output`, sorted.
pub fn earlier_run_files(output: &Path) -> Vec<PathBuf> {
    let mut found = Vec::new();
    if output.join("metrics.jsonl").exists() {
        found.push(PathBuf::from("metrics.jsonl"));
    }
    for (dir, wanted) in [
        (
            "checkpoints",
            (|n: &str| n.ends_with(".safetensors")) as fn(&str) -> bool,
        ),
        ("tensorboard", |n: &str| {
            n.starts_with("events.out.tfevents.")
        }),
    ] {
        let Ok(entries) = std::fs::read_dir(output.join(dir)) else {
            continue;
        };
        let mut names: Vec<String> = entries
            .filter_map(|e| e.ok())
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .filter(|n| wanted(n) && !n.contains(".ortrack-tmp."))
            .collect();
        names.sort();
        found.extend(names.into_iter().map(|n| Path::new(dir).join(n)));
    }
    found
}

/// Refuses to start a new run (no `--resume`) in a folder that holds an earlier
/// one: its metrics would be cut and its step checkpoints stay beside the new
/// run's, where a later `--resume` would pick the newest of either run.
pub fn check_fresh_run_folder(output: &Path) -> Result<(), TrainError> {
    let found = earlier_run_files(output);
    if found.is_empty() {
        return Ok(());
    }
    let shown: Vec<String> = found
        .iter()
        .take(3)
        .map(|p| p.display().to_string())
        .collect();
    Err(TrainError::Setup(format!(
        "run folder {} already holds a run ({}{}): give --resume to continue it, or \
         another --output to start a new run (or delete those files first)",
        output.display(),
        shown.join(", "),
        if found.len() > 3 {
            format!(" and {} more files", found.len() - 3)
        } else {
            String::new()
        }
    )))
}

/// Runs training (teacher when `distill` is `None`, student otherwise). Without
/// `opts.resume`, the run folder must not hold an earlier run
/// ([`check_fresh_run_folder`]).
#[allow(clippy::too_many_arguments)]
pub fn run(
    cfg: &RunConfig,
    net: &dyn TrainableNetwork,
    varmap: &VarMap,
    data: &mut dyn BatchSource,
    mut validation: Option<&mut dyn BatchSource>,
    masker: Option<&dyn TemplateMasker>,
    distill: Option<Distillation<'_>>,
    opts: &RunOptions,
) -> Result<RunSummary, TrainError> {
    let t = &cfg.train;
    if !opts.resume {
        check_fresh_run_folder(&opts.output)?;
    }
    let ckpt_dir = opts.output.join("checkpoints");
    crate::files::create_dir_all(&ckpt_dir).map_err(|source| TrainError::Log {
        path: ckpt_dir.display().to_string(),
        source,
    })?;
    crate::files::remove_stale_temps(&ckpt_dir);
    let vars = named_vars(varmap);
    let groups = optim::backbone_head_groups(vars.clone(), t.backbone_multiplier);
    let mut opt = AdamW::new(
        groups,
        t.lr,
        AdamWConfig {
            weight_decay: t.weight_decay,
            ..AdamWConfig::default()
        },
    );
    let schedule = StepDecay {
        base_lr: t.lr,
        drop_epoch: t.lr_drop_epoch,
        decay_rate: t.scheduler.decay_rate,
    };
    let steps_per_epoch = (cfg.data.train.sample_per_epoch / t.batch_size).max(1);
    let (mut epoch, mut batch, mut global_step) = (1usize, 0usize, 0u64);
    let mut resumed_window = None;
    if opts.resume {
        match checkpoint::latest_checkpoint(&ckpt_dir)? {
            Some((weights, train_file, state)) => {
                load_weights(&weights, &vars)?;
                opt.load(&train_file)?;
                if state.seed != t.seed {
                    return Err(TrainError::Setup(format!(
                        "--resume: the checkpoint was trained with TRAIN.SEED {} but the config says {}",
                        state.seed, t.seed
                    )));
                }
                check_resumable(&state.config, cfg)?;
                resumed_window = state.metrics_window.clone();
                epoch = state.epoch;
                batch = state.batch_in_epoch;
                global_step = state.global_step;
                tracing::info!(
                    "resuming from {} (epoch {epoch}, batch {batch}, step {global_step})",
                    weights.display()
                );
            }
            None => tracing::warn!(
                "--resume: no checkpoint in {}, starting afresh",
                ckpt_dir.display()
            ),
        }
    }
    let metrics_path = opts.output.join("metrics.jsonl");
    let log_err = |p: &Path| {
        let path = p.display().to_string();
        move |source| TrainError::Log { path, source }
    };
    let mut metrics =
        MetricsLog::open(&metrics_path, Some(global_step)).map_err(log_err(&metrics_path))?;
    let tb_dir = opts.output.join("tensorboard");
    let mut tb = EventWriter::create(&tb_dir).map_err(log_err(&tb_dir))?;
    let total_steps = (t.epoch * steps_per_epoch) as u64;
    let end_step = opts.max_steps.map_or(total_steps, |m| m.min(total_steps));
    let bar = if opts.progress {
        let b = indicatif::ProgressBar::new(end_step);
        b.set_style(
            indicatif::ProgressStyle::with_template(
                "{bar:30} {pos}/{len} [{elapsed_precise}<{eta_precise}] {msg}",
            )
            .expect("valid template"),
        );
        b.set_position(global_step);
        b
    } else {
        indicatif::ProgressBar::hidden()
    };
    let weights = PredictionLossWeights {
        giou: t.giou_weight,
        l1: t.l1_weight,
        focal: t.focal_weight,
    };
    let orr = t.orr.enabled.then_some(OrrLoss { gamma: t.orr.gamma });
    if orr.is_some() && masker.is_none() {
        return Err(TrainError::Setup(
            "TRAIN.ORR.ENABLED needs a masking operator".into(),
        ));
    }
    let pred_weight = if distill.is_some() {
        t.afkd.pred_weight
    } else {
        1.0
    };
    let model_cfg = net.model_config().clone();
    let nz = model_cfg.num_template_tokens();
    let clip = (t.grad_clip_norm > 0.0).then_some(t.grad_clip_norm);
    let mut window = resumed_window
        .as_ref()
        .map(Window::from_state)
        .unwrap_or_default();
    let mut last_checkpoint = None;
    let resumed_secs = resumed_window.map_or(std::time::Duration::ZERO, |w| {
        std::time::Duration::from_secs_f64(w.seconds.clamp(0.0, 1e7))
    });
    let mut window_start = Instant::now()
        .checked_sub(resumed_secs)
        .unwrap_or_else(Instant::now);
    let log_every = cfg.log_interval() as u64;
    let save = |tag: &str,
                epoch: usize,
                batch: usize,
                step: u64,
                opt: &AdamW,
                window: &Window,
                window_start: Instant|
     -> Result<PathBuf, TrainError> {
        save_checkpoint_with_window(
            &ckpt_dir,
            tag,
            &vars,
            &model_cfg,
            opt,
            cfg,
            (epoch, batch, step),
            Some(window.to_state(window_start)),
        )
    };

    'epochs: while epoch <= t.epoch {
        opt.set_learning_rate(schedule.lr_at(epoch));
        while batch < steps_per_epoch {
            if global_step >= end_step {
                break 'epochs;
            }
            // On SIGINT / SIGTERM: checkpoint the finished steps and stop.
            if let Some(signal) = crate::cancel::requested() {
                if batch > 0 {
                    save(
                        &format!("step{global_step:08}"),
                        epoch,
                        batch,
                        global_step,
                        &opt,
                        &window,
                        window_start,
                    )?;
                }
                bar.finish();
                return Err(TrainError::Interrupted {
                    step: global_step,
                    signal,
                });
            }
            let step = global_step + 1;
            let ce = |context: &'static str| {
                move |source| TrainError::Candle {
                    step,
                    context,
                    source,
                }
            };
            let b = data
                .batch(epoch, batch)
                .map_err(|message| TrainError::Data {
                    epoch,
                    batch,
                    message,
                })?;
            let mode = ForwardMode::Train {
                seed: seed_for(t.seed, 1, step),
            };
            let out = net
                .forward_train(&b.template, &b.search, mode)
                .map_err(ce("forward"))?;
            let pred_boxes = decode_boxes(&out.score_map, &out.size_map, &out.offset_map)
                .map_err(ce("box decode"))?;
            let pl = losses::prediction_loss(
                &pred_boxes,
                &out.score_map,
                &b.search_anno,
                &b.heatmap,
                weights,
            )
            .map_err(ce("prediction loss"))?;
            let mut total = (&pl.total * pred_weight).map_err(ce("loss"))?;
            let mut loss_orr = 0.0;
            if let (Some(orr), Some(masker)) = (orr, masker) {
                let mut rng = ChaCha8Rng::seed_from_u64(seed_for(t.seed, 2, step));
                let masked = masker.mask(&b.template, &mut rng).map_err(ce("masking"))?;
                let mode = ForwardMode::Train {
                    seed: seed_for(t.seed, 3, step),
                };
                let out_m = net
                    .forward_train(&masked, &b.search, mode)
                    .map_err(ce("masked forward"))?;
                let l = orr
                    .loss(&out.backbone_feat, &out_m.backbone_feat, nz)
                    .map_err(ce("ORR loss"))?;
                loss_orr = scalar(&l).map_err(ce("ORR loss"))?;
                total = (total + (l * orr.gamma).map_err(ce("ORR loss"))?).map_err(ce("loss"))?;
            }
            let mut afkd_terms = None;
            if let Some(d) = &distill {
                let teacher_mode = if d.teacher_train_mode {
                    ForwardMode::Train {
                        seed: seed_for(t.seed, 4, step),
                    }
                } else {
                    ForwardMode::Eval
                };
                let tout = d
                    .teacher
                    .forward_train(&b.template, &b.search, teacher_mode)
                    .map_err(ce("teacher forward"))?;
                let a = d
                    .afkd
                    .loss(
                        &out.backbone_feat,
                        &tout.backbone_feat.detach(),
                        &pl.per_sample_giou_loss,
                    )
                    .map_err(ce("AFKD loss"))?;
                let dist = scalar(&a.per_sample_mse.mean_all().map_err(ce("AFKD"))?)
                    .map_err(ce("AFKD"))?;
                afkd_terms = Some((scalar(&a.loss).map_err(ce("AFKD"))?, dist));
                total = (total + a.loss).map_err(ce("loss"))?;
            }
            let loss = scalar(&total).map_err(ce("loss"))?;
            if !loss.is_finite() {
                return Err(TrainError::Diverged { step, value: loss });
            }
            let grads = total.backward().map_err(ce("backward"))?;
            let rep = opt.step(&grads, clip)?;
            global_step = step;
            batch += 1;

            window.n += 1;
            window.add("loss", loss);
            window.add("loss_giou", scalar(&pl.giou).map_err(ce("stats"))?);
            window.add("loss_l1", scalar(&pl.l1).map_err(ce("stats"))?);
            window.add("loss_focal", scalar(&pl.focal).map_err(ce("stats"))?);
            window.add("loss_orr", loss_orr);
            window.add("iou", scalar(&pl.mean_iou).map_err(ce("stats"))?);
            window.add("grad_norm", rep.grad_norm);
            if let Some((a, d)) = afkd_terms {
                window.add("loss_afkd", a);
                window.add("feat_distance", d);
            }
            bar.set_position(global_step);
            if global_step % log_every == 0 || global_step == end_step {
                let secs = window_start.elapsed().as_secs_f64().max(1e-9);
                let pairs_per_s = (window.n * t.batch_size) as f64 / secs;
                let mut rec = serde_json::json!({
                    "step": global_step,
                    "epoch": epoch,
                    "lr": opt.learning_rate(),
                    "pairs_per_s": pairs_per_s,
                });
                // Every window key; the last two (AFKD's) only when distilling.
                let keys = if distill.is_some() {
                    &WINDOW_KEYS[..]
                } else {
                    &WINDOW_KEYS[..WINDOW_KEYS.len() - 2]
                };
                for k in keys {
                    rec[*k] = serde_json::json!(window.mean(k));
                }
                metrics.write(&rec).map_err(log_err(&metrics_path))?;
                let mut scalars: Vec<(&str, f32)> =
                    keys.iter().map(|k| (*k, window.mean(k) as f32)).collect();
                scalars.push(("lr", opt.learning_rate() as f32));
                scalars.push(("pairs_per_s", pairs_per_s as f32));
                tb.scalars(global_step, &scalars)
                    .map_err(log_err(tb.path()))?;
                let afkd_msg = if distill.is_some() {
                    format!(
                        " afkd {:.3e} dist {:.4}",
                        window.mean("loss_afkd"),
                        window.mean("feat_distance")
                    )
                } else {
                    String::new()
                };
                bar.set_message(format!(
                    "ep {epoch} loss {:.3} giou {:.3} l1 {:.3} focal {:.3} orr {:.4}{afkd_msg} IoU {:.3} lr {:.1e} {:.1} pairs/s",
                    window.mean("loss"),
                    window.mean("loss_giou"),
                    window.mean("loss_l1"),
                    window.mean("loss_focal"),
                    window.mean("loss_orr"),
                    window.mean("iou"),
                    opt.learning_rate(),
                    pairs_per_s
                ));
                if !opts.progress {
                    tracing::info!(
                        "step {global_step}: loss {:.4} IoU {:.3}",
                        window.mean("loss"),
                        window.mean("iou")
                    );
                }
                // A line written only because the run stops here (--max-steps)
                // leaves the window open, so a resumed run's next line covers
                // the same steps as an uninterrupted run's.
                if global_step % log_every == 0 {
                    window = Window::default();
                    window_start = Instant::now();
                }
            }
            if t.checkpoint_interval > 0
                && global_step % t.checkpoint_interval as u64 == 0
                && batch < steps_per_epoch
            {
                last_checkpoint = Some(save(
                    &format!("step{global_step:08}"),
                    epoch,
                    batch,
                    global_step,
                    &opt,
                    &window,
                    window_start,
                )?);
            }
        }
        // End of the epoch: checkpoint, then validation.
        let tag = format!("ep{epoch:04}");
        last_checkpoint = Some(save(
            &tag,
            epoch + 1,
            0,
            global_step,
            &opt,
            &window,
            window_start,
        )?);
        if cfg.data.val.enabled && t.val_epoch_interval > 0 && epoch % t.val_epoch_interval == 0 {
            if let Some(val) = validation.as_deref_mut() {
                let v = validate(cfg, net, val, epoch, weights)?;
                tracing::info!(
                    "validation after epoch {epoch}: loss {:.4} IoU {:.3}",
                    v.0,
                    v.1
                );
                let rec = serde_json::json!({"step": global_step, "epoch": epoch, "val_loss": v.0, "val_iou": v.1});
                metrics.write(&rec).map_err(log_err(&metrics_path))?;
                tb.scalars(
                    global_step,
                    &[("val_loss", v.0 as f32), ("val_iou", v.1 as f32)],
                )
                .map_err(log_err(tb.path()))?;
            }
        }
        epoch += 1;
        batch = 0;
    }
    // Stopped by --max-steps mid-epoch: checkpoint there so --resume continues.
    if global_step == end_step && batch > 0 && batch < steps_per_epoch {
        last_checkpoint = Some(save(
            &format!("step{global_step:08}"),
            epoch,
            batch,
            global_step,
            &opt,
            &window,
            window_start,
        )?);
    }
    bar.finish();
    Ok(RunSummary {
        global_step,
        epoch: epoch.min(t.epoch),
        last_checkpoint,
    })
}

fn scalar(t: &Tensor) -> candle_core::Result<f64> {
    t.to_dtype(DType::F64)?.to_scalar::<f64>()
}

/// Mean prediction loss and IoU over the validation batches of `epoch`, in eval mode.
fn validate(
    cfg: &RunConfig,
    net: &dyn TrainableNetwork,
    val: &mut dyn BatchSource,
    epoch: usize,
    weights: PredictionLossWeights,
) -> Result<(f64, f64), TrainError> {
    let n = (cfg.data.val.sample_per_epoch / cfg.train.batch_size).max(1);
    let (mut loss, mut iou) = (0.0, 0.0);
    for i in 0..n {
        let ce = |context: &'static str| {
            move |source| TrainError::Candle {
                step: 0,
                context,
                source,
            }
        };
        let b = val.batch(epoch, i).map_err(|message| TrainError::Data {
            epoch,
            batch: i,
            message,
        })?;
        let out = net
            .forward_train(&b.template, &b.search, ForwardMode::Eval)
            .map_err(ce("validation forward"))?;
        let boxes = decode_boxes(&out.score_map, &out.size_map, &out.offset_map)
            .map_err(ce("validation"))?;
        let pl =
            losses::prediction_loss(&boxes, &out.score_map, &b.search_anno, &b.heatmap, weights)
                .map_err(ce("validation loss"))?;
        loss += scalar(&pl.total).map_err(ce("validation"))?;
        iou += scalar(&pl.mean_iou).map_err(ce("validation"))?;
    }
    Ok((loss / n as f64, iou / n as f64))
}

/// Writes checkpoint `tag`: the weights (official key names, model config in the
/// metadata) then the optimiser moments with the trainer state.
#[allow(clippy::too_many_arguments)]
pub fn save_checkpoint(
    dir: &Path,
    tag: &str,
    vars: &[(String, Var)],
    model: &ModelConfig,
    opt: &AdamW,
    cfg: &RunConfig,
    epoch: usize,
    batch_in_epoch: usize,
    global_step: u64,
) -> Result<PathBuf, TrainError> {
    save_checkpoint_with_window(
        dir,
        tag,
        vars,
        model,
        opt,
        cfg,
        (epoch, batch_in_epoch, global_step),
        None,
    )
}

/// [`save_checkpoint`] with the open metrics window; `position` is
/// `(epoch, batch_in_epoch, global_step)`.
#[allow(clippy::too_many_arguments)]
fn save_checkpoint_with_window(
    dir: &Path,
    tag: &str,
    vars: &[(String, Var)],
    model: &ModelConfig,
    opt: &AdamW,
    cfg: &RunConfig,
    position: (usize, usize, u64),
    metrics_window: Option<checkpoint::MetricsWindow>,
) -> Result<PathBuf, TrainError> {
    let (epoch, batch_in_epoch, global_step) = position;
    let (wpath, tpath) = checkpoint::checkpoint_paths(dir, tag);
    let tensors: Vec<(String, Tensor)> = vars
        .iter()
        .map(|(n, v)| (n.clone(), v.as_tensor().clone()))
        .collect();
    let mut meta = HashMap::new();
    meta.insert(
        "ortrack.epoch".to_string(),
        epoch.saturating_sub(1).to_string(),
    );
    meta.insert("ortrack.global_step".to_string(), global_step.to_string());
    checkpoint::save_weights(&wpath, &tensors, model, meta)?;
    let state = TrainState {
        epoch,
        global_step,
        batch_in_epoch,
        seed: cfg.train.seed,
        config: cfg.to_tree(),
        metrics_window,
    };
    let (moments, mut meta) = opt.state_tensors();
    meta.insert(
        TRAIN_STATE_KEY.to_string(),
        serde_json::to_string(&state).expect("TrainState serialises"),
    );
    checkpoint::write_safetensors(&tpath, &moments, meta)?;
    tracing::debug!("checkpoint {}", wpath.display());
    Ok(wpath)
}

/// Copies a weight file's tensors into the variables of the same names (all must be there).
pub fn load_weights(path: &Path, vars: &[(String, Var)]) -> Result<(), TrainError> {
    let fmt = |message: String| {
        TrainError::Checkpoint(CheckpointError::Format {
            path: path.display().to_string(),
            message,
        })
    };
    let device = vars
        .first()
        .map(|(_, v)| v.device().clone())
        .unwrap_or(Device::Cpu);
    let tensors = candle_core::safetensors::load(path, &device).map_err(|e| fmt(e.to_string()))?;
    for (name, var) in vars {
        let t = tensors
            .get(name)
            .ok_or_else(|| fmt(format!("missing `{name}`")))?;
        if t.dims() != var.dims() {
            return Err(fmt(format!(
                "`{name}` has shape {:?}, the model {:?}",
                t.dims(),
                var.dims()
            )));
        }
        var.set(&t.to_dtype(var.dtype()).map_err(|e| fmt(e.to_string()))?)
            .map_err(|e| fmt(format!("`{name}`: {e}")))?;
    }
    Ok(())
}

#[cfg(test)]
pub(crate) mod tests {
    //! The loop on a tiny stand-in network (patch embedding + one linear token mixer
    //! + 1x1-conv heads) and synthetic batches: real losses, optimiser, checkpoints.
    use super::*;
    use candle_nn::{Module, VarBuilder};
    use rand::Rng;

    pub(crate) struct TinyNet {
        cfg: ModelConfig,
        patch: candle_nn::Conv2d,
        mix: candle_nn::Linear,
        norm: candle_nn::LayerNorm,
        ctr: candle_nn::Conv2d,
        size: candle_nn::Conv2d,
        offset: candle_nn::Conv2d,
    }

    impl TinyNet {
        pub(crate) fn new(vb: VarBuilder, cfg: ModelConfig) -> candle_core::Result<Self> {
            let d = cfg.embed_dim;
            let cc = candle_nn::Conv2dConfig {
                stride: cfg.patch_size,
                ..Default::default()
            };
            Ok(Self {
                patch: candle_nn::conv2d(
                    3,
                    d,
                    cfg.patch_size,
                    cc,
                    vb.pp("backbone.patch_embed.proj"),
                )?,
                mix: candle_nn::linear(d, d, vb.pp("backbone.blocks.0.mlp.fc1"))?,
                norm: candle_nn::layer_norm(d, 1e-6, vb.pp("backbone.norm"))?,
                ctr: candle_nn::conv2d(d, 1, 1, Default::default(), vb.pp("box_head.conv5_ctr"))?,
                size: candle_nn::conv2d(d, 2, 1, Default::default(), vb.pp("box_head.conv5_size"))?,
                offset: candle_nn::conv2d(
                    d,
                    2,
                    1,
                    Default::default(),
                    vb.pp("box_head.conv5_offset"),
                )?,
                cfg,
            })
        }
    }

    impl TrainableNetwork for TinyNet {
        fn model_config(&self) -> &ModelConfig {
            &self.cfg
        }
        fn forward_train(
            &self,
            z: &Tensor,
            x: &Tensor,
            _mode: ForwardMode,
        ) -> candle_core::Result<NetworkOutput> {
            let tz = self.patch.forward(z)?.flatten_from(2)?.transpose(1, 2)?;
            let tx = self.patch.forward(x)?.flatten_from(2)?.transpose(1, 2)?;
            let t = Tensor::cat(&[tz, tx], 1)?;
            // Global mixing so template tokens influence the search tokens.
            let mixed = (&t
                + self
                    .mix
                    .forward(&t.mean_keepdim(1)?)?
                    .broadcast_as(t.shape())?)?;
            // LayerNorm written out: candle_nn's fused layer_norm has no backward pass.
            let mu = mixed.mean_keepdim(2)?;
            let xc = mixed.broadcast_sub(&mu)?;
            let var = xc.sqr()?.mean_keepdim(2)?;
            let feat = xc
                .broadcast_div(&(var + 1e-6)?.sqrt()?)?
                .broadcast_mul(self.norm.weight())?
                .broadcast_add(self.norm.bias().expect("affine LayerNorm"))?;
            let nz = self.cfg.num_template_tokens();
            let s = self.cfg.search_feat_size();
            let (b, n, d) = feat.dims3()?;
            let xs = feat
                .narrow(1, nz, n - nz)?
                .transpose(1, 2)?
                .reshape((b, d, s, s))?;
            let sig = |t: Tensor| candle_nn::ops::sigmoid(&t)?.clamp(1e-4, 1.0 - 1e-4);
            Ok(NetworkOutput {
                score_map: sig(self.ctr.forward(&xs)?)?,
                size_map: sig(self.size.forward(&xs)?)?,
                offset_map: self.offset.forward(&xs)?,
                backbone_feat: feat,
            })
        }
    }

    pub(crate) fn tiny_config() -> ModelConfig {
        ModelConfig {
            family: Default::default(),
            embed_dim: 8,
            depth: 1,
            num_heads: 1,
            mlp_ratio: 1,
            patch_size: 8,
            template_size: 16,
            search_size: 32,
            head_channels: 8,
        }
    }

    /// Bright squares on noise, a function of (seed, epoch, index) only.
    pub(crate) struct SquareBatches {
        pub(crate) seed: u64,
        pub(crate) batch_size: usize,
    }

    impl BatchSource for SquareBatches {
        fn batch(&mut self, epoch: usize, index: usize) -> Result<Batch, String> {
            let mut rng =
                ChaCha8Rng::seed_from_u64(seed_for(self.seed, epoch as u64, index as u64));
            let bsz = self.batch_size;
            let (zs, xs, fs) = (16usize, 32usize, 4usize);
            let mut z = vec![0f32; bsz * 3 * zs * zs];
            let mut x = vec![0f32; bsz * 3 * xs * xs];
            let mut anno = Vec::new();
            let mut heat = vec![0f32; bsz * fs * fs];
            for i in 0..bsz {
                for v in z[i * 3 * zs * zs..(i + 1) * 3 * zs * zs].iter_mut() {
                    *v = rng.random_range(-0.5..0.5);
                }
                for v in x[i * 3 * xs * xs..(i + 1) * 3 * xs * xs].iter_mut() {
                    *v = rng.random_range(-0.5..0.5);
                }
                let (w, h) = (8usize, 8usize);
                let x0 = rng.random_range(0..xs - w);
                let y0 = rng.random_range(0..xs - h);
                for c in 0..3 {
                    for r in 0..h {
                        for q in 0..w {
                            x[((i * 3 + c) * xs + y0 + r) * xs + x0 + q] = 2.0;
                        }
                    }
                    for r in 4..12 {
                        for q in 4..12 {
                            z[((i * 3 + c) * zs + r) * zs + q] = 2.0;
                        }
                    }
                }
                anno.extend([
                    x0 as f32 / xs as f32,
                    y0 as f32 / xs as f32,
                    w as f32 / xs as f32,
                    h as f32 / xs as f32,
                ]);
                let cx = ((x0 as f32 + 4.0) / xs as f32 * fs as f32).floor() as usize;
                let cy = ((y0 as f32 + 4.0) / xs as f32 * fs as f32).floor() as usize;
                heat[i * fs * fs + cy.min(fs - 1) * fs + cx.min(fs - 1)] = 1.0;
            }
            let dev = Device::Cpu;
            let e = |e: candle_core::Error| e.to_string();
            Ok(Batch {
                template: Tensor::from_vec(z, (bsz, 3, zs, zs), &dev).map_err(e)?,
                search: Tensor::from_vec(x, (bsz, 3, xs, xs), &dev).map_err(e)?,
                search_anno: Tensor::from_vec(anno, (bsz, 4), &dev).map_err(e)?,
                heatmap: Tensor::from_vec(heat, (bsz, fs, fs), &dev).map_err(e)?,
            })
        }
    }

    /// Zeroes random 8x8 blocks.
    pub(crate) struct HalfMask;

    impl TemplateMasker for HalfMask {
        fn mask(&self, z: &Tensor, rng: &mut ChaCha8Rng) -> candle_core::Result<Tensor> {
            let (b, _, h, w) = z.dims4()?;
            let mut m = vec![1f32; b * h * w];
            for i in 0..b {
                let (by, bx) = (rng.random_range(0..h / 8), rng.random_range(0..w / 8));
                for r in 0..8 {
                    for c in 0..8 {
                        m[(i * h + by * 8 + r) * w + bx * 8 + c] = 0.0;
                    }
                }
            }
            let m = Tensor::from_vec(m, (b, 1, h, w), z.device())?;
            z.broadcast_mul(&m)
        }
    }

    pub(crate) fn tiny_run_config(steps_per_epoch: usize, epochs: usize) -> RunConfig {
        let mut cfg = RunConfig::from_yaml("", "test", &[]).unwrap();
        cfg.train.batch_size = 4;
        cfg.data.train.sample_per_epoch = 4 * steps_per_epoch;
        cfg.train.epoch = epochs;
        cfg.train.lr = 1e-2;
        cfg.train.lr_drop_epoch = 2;
        cfg.train.log_interval = 1;
        cfg.train.checkpoint_interval = 2;
        cfg.data.val.sample_per_epoch = 8;
        cfg.train.val_epoch_interval = 1;
        cfg
    }

    fn train_once(cfg: &RunConfig, dir: &Path, max_steps: Option<u64>, resume: bool) -> RunSummary {
        try_train_once(cfg, dir, max_steps, resume).unwrap()
    }

    fn try_train_once(
        cfg: &RunConfig,
        dir: &Path,
        max_steps: Option<u64>,
        resume: bool,
    ) -> Result<RunSummary, TrainError> {
        let varmap = VarMap::new();
        let vb = VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
        let net = TinyNet::new(vb, tiny_config()).unwrap();
        // Deterministic init (candle's own initialisers draw from an unseeded generator).
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        for (_, v) in named_vars(&varmap) {
            let n = v.elem_count();
            let vals: Vec<f32> = (0..n).map(|_| rng.random_range(-0.3..0.3)).collect();
            v.set(&Tensor::from_vec(vals, v.shape(), &Device::Cpu).unwrap())
                .unwrap();
        }
        let mut data = SquareBatches {
            seed: 1,
            batch_size: 4,
        };
        let mut val = SquareBatches {
            seed: 99,
            batch_size: 4,
        };
        run(
            cfg,
            &net,
            &varmap,
            &mut data,
            Some(&mut val),
            Some(&HalfMask),
            None,
            &RunOptions {
                output: dir.to_path_buf(),
                max_steps,
                resume,
                progress: false,
            },
        )
    }

    pub(crate) fn losses_of(dir: &Path) -> Vec<(u64, f64)> {
        std::fs::read_to_string(dir.join("metrics.jsonl"))
            .unwrap()
            .lines()
            .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap())
            .filter(|v| v.get("loss").is_some())
            .map(|v| (v["step"].as_u64().unwrap(), v["loss"].as_f64().unwrap()))
            .collect()
    }

    #[test]
    fn resume_refuses_a_changed_batch_size_and_falls_back_past_a_truncated_checkpoint() {
        let cfg = tiny_run_config(5, 2);
        let a = tempfile::tempdir().unwrap();
        train_once(&cfg, a.path(), None, false);
        let b = tempfile::tempdir().unwrap();
        train_once(&cfg, b.path(), Some(7), false);
        let ck = b.path().join("checkpoints");
        let mut other = cfg.clone();
        other.train.batch_size = 2;
        let e = try_train_once(&other, b.path(), None, true)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("TRAIN.BATCH_SIZE 4 but the config says 2"),
            "{e}"
        );
        // Killed while writing the step-7 pair: its weights cut short, and a
        // temporary of a dead process beside it.
        let w7 = ck.join("step00000007.safetensors");
        let bytes = std::fs::read(&w7).unwrap();
        std::fs::write(&w7, &bytes[..bytes.len() / 3]).unwrap();
        let orphan = ck.join(".step00000008.safetensors.ortrack-tmp.4294967295-0");
        std::fs::write(&orphan, b"partial").unwrap();
        let resumed = train_once(&cfg, b.path(), None, true);
        assert_eq!(resumed.global_step, 10);
        assert!(!orphan.exists(), "the orphan temporary was removed");
        assert_eq!(
            losses_of(a.path()),
            losses_of(b.path()),
            "resumed from step 6"
        );
    }

    #[test]
    fn the_first_metrics_line_after_a_resume_averages_the_same_steps() {
        let mut cfg = tiny_run_config(5, 2);
        cfg.train.log_interval = 4;
        cfg.train.checkpoint_interval = 3;
        let a = tempfile::tempdir().unwrap();
        train_once(&cfg, a.path(), None, false);
        let b = tempfile::tempdir().unwrap();
        // Stopped at step 7, mid-window: the step-8 line must still average steps 5..=8.
        train_once(&cfg, b.path(), Some(7), false);
        train_once(&cfg, b.path(), None, true);
        let la = losses_of(a.path());
        let lb: Vec<(u64, f64)> = losses_of(b.path())
            .into_iter()
            .filter(|(s, _)| *s != 7)
            .collect();
        assert_eq!(la.iter().map(|l| l.0).collect::<Vec<_>>(), vec![4, 8, 10]);
        assert_eq!(la, lb, "same windows, same means");
    }

    #[test]
    fn killed_and_resumed_run_repeats_the_uninterrupted_loss_curve() {
        let cfg = tiny_run_config(5, 2);
        let a = tempfile::tempdir().unwrap();
        let full = train_once(&cfg, a.path(), None, false);
        assert_eq!(full.global_step, 10);
        let b = tempfile::tempdir().unwrap();
        // Stop at step 7 (mid-epoch 2), then drop that checkpoint: as if killed after
        // the step-6 periodic checkpoint had been written.
        train_once(&cfg, b.path(), Some(7), false);
        let ck = b.path().join("checkpoints");
        std::fs::remove_file(ck.join("step00000007.safetensors")).unwrap();
        std::fs::remove_file(ck.join("step00000007.train.safetensors")).unwrap();
        let resumed = train_once(&cfg, b.path(), None, true);
        assert_eq!(resumed.global_step, 10);
        let (la, lb) = (losses_of(a.path()), losses_of(b.path()));
        assert_eq!(la.len(), 10);
        assert_eq!(la, lb, "same loss curve, step by step, bit for bit");
        // Epoch checkpoints of both runs hold identical weights.
        let load = |d: &Path| {
            candle_core::safetensors::load(d.join("checkpoints/ep0002.safetensors"), &Device::Cpu)
                .unwrap()
        };
        let (wa, wb) = (load(a.path()), load(b.path()));
        assert_eq!(wa.len(), wb.len());
        for (k, t) in &wa {
            let x: Vec<f32> = t.flatten_all().unwrap().to_vec1().unwrap();
            let y: Vec<f32> = wb[k].flatten_all().unwrap().to_vec1().unwrap();
            assert_eq!(x, y, "final weights of {k} differ");
        }
        // The metrics log has the required fields; validation ran after each epoch.
        let text = std::fs::read_to_string(a.path().join("metrics.jsonl")).unwrap();
        let first: serde_json::Value = serde_json::from_str(text.lines().next().unwrap()).unwrap();
        for k in [
            "step",
            "loss",
            "loss_giou",
            "loss_l1",
            "loss_focal",
            "loss_orr",
            "iou",
            "lr",
        ] {
            assert!(first.get(k).is_some(), "metrics lack {k}");
        }
        assert!(
            first["loss_orr"].as_f64().unwrap() > 0.0,
            "the ORR forward ran"
        );
        assert_eq!(text.lines().filter(|l| l.contains("val_iou")).count(), 2);
        // LR_DROP_EPOCH 2: both epochs run at the base rate.
        let lr: Vec<f64> = text
            .lines()
            .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap())
            .filter_map(|v| v.get("lr").and_then(|x| x.as_f64()))
            .collect();
        assert!(lr.iter().all(|&x| x == 1e-2));
        assert!(
            std::fs::read_dir(a.path().join("tensorboard"))
                .unwrap()
                .count()
                >= 1
        );
    }

    #[test]
    fn the_tiny_network_learns_the_squares() {
        let mut cfg = tiny_run_config(60, 1);
        cfg.train.checkpoint_interval = 0;
        cfg.data.val.enabled = false;
        cfg.train.log_interval = 20;
        let d = tempfile::tempdir().unwrap();
        train_once(&cfg, d.path(), None, false);
        let l = losses_of(d.path());
        assert_eq!(l.len(), 3);
        assert!(l[2].1 < l[0].1, "loss falls: {l:?}");
    }

    #[test]
    fn cox_masker_zeroes_whole_blocks_in_every_channel() {
        let mut cfg = RunConfig::from_yaml("", "t", &[]).unwrap();
        cfg.data.template.size = 64;
        let m = masking_from_config(&cfg).unwrap().unwrap();
        let z = Tensor::ones((8, 3, 64, 64), DType::F32, &Device::Cpu).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let out = m.mask(&z, &mut rng).unwrap();
        let v: Vec<f32> = out.flatten_all().unwrap().to_vec1().unwrap();
        let mut masked_blocks = 0;
        for i in 0..8 {
            for by in 0..4 {
                for bx in 0..4 {
                    let mut zeros = 0;
                    for c in 0..3 {
                        for y in by * 16..by * 16 + 16 {
                            for x in bx * 16..bx * 16 + 16 {
                                zeros += (v[((i * 3 + c) * 64 + y) * 64 + x] == 0.0) as usize;
                            }
                        }
                    }
                    assert!(zeros == 0 || zeros == 3 * 256, "partial block");
                    masked_blocks += (zeros > 0) as usize;
                }
            }
        }
        assert!(masked_blocks > 0, "some blocks masked over 8 samples");
        cfg.train.orr.enabled = false;
        assert!(masking_from_config(&cfg).unwrap().is_none());
    }

    #[test]
    fn cutmix_view_pastes_one_box_of_the_next_template() {
        let mut cfg = RunConfig::from_yaml("", "t", &[]).unwrap();
        cfg.data.template.size = 32;
        cfg.train.masking.operator = "cutmix".into();
        let view = masking_from_config(&cfg).unwrap().unwrap();
        assert!(matches!(view, OrrView::CutMix(_)));
        // Sample i is constant i + 1 in every channel, so each output pixel names
        // the template it came from.
        let (b, h, w) = (4usize, 32usize, 32usize);
        let data: Vec<f32> = (0..b * 3 * h * w)
            .map(|k| (k / (3 * h * w) + 1) as f32)
            .collect();
        let z = Tensor::from_vec(data, (b, 3, h, w), &Device::Cpu).unwrap();
        let mut pasted_any = false;
        for seed in 0..8 {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let out: Vec<f32> = view
                .mask(&z, &mut rng)
                .unwrap()
                .flatten_all()
                .unwrap()
                .to_vec1()
                .unwrap();
            for i in 0..b {
                let own = (i + 1) as f32;
                let next = ((i + 1) % b + 1) as f32;
                let plane = |c: usize| &out[(i * 3 + c) * h * w..(i * 3 + c + 1) * h * w];
                let (mut rows, mut cols) = (vec![false; h], vec![false; w]);
                let mut n = 0;
                for (y, row) in rows.iter_mut().enumerate() {
                    for (x, col) in cols.iter_mut().enumerate() {
                        let v = plane(0)[y * w + x];
                        assert!(v == own || v == next, "pixel from a third template");
                        for c in 1..3 {
                            assert_eq!(plane(c)[y * w + x], v, "channels differ");
                        }
                        if v == next {
                            (*row, *col, n) = (true, true, n + 1);
                        }
                    }
                }
                // The pasted pixels form one axis-aligned box.
                let (nr, nc) = (
                    rows.iter().filter(|&&r| r).count(),
                    cols.iter().filter(|&&c| c).count(),
                );
                assert_eq!(n, nr * nc, "pasted region is not a box");
                pasted_any |= n > 0;
            }
        }
        assert!(pasted_any);
        let boxes: Vec<_> = (0..2000)
            .map(|s| {
                crate::train::masking::CutMix::sample_box(64, 64, &mut ChaCha8Rng::seed_from_u64(s))
            })
            .collect();
        let mean_area = boxes
            .iter()
            .map(|c| ((c.y1 - c.y0) * (c.x1 - c.x0)) as f64 / 4096.0)
            .sum::<f64>()
            / boxes.len() as f64;
        // E[1 - lambda] = 0.5 before clipping at the border; clipping lowers it.
        assert!(
            (0.15..0.5).contains(&mean_area),
            "mean pasted area {mean_area}"
        );
    }

    #[test]
    fn decode_boxes_reads_size_and_offset_at_the_argmax() {
        let dev = Device::Cpu;
        let mut score = vec![0f32; 16];
        score[6] = 0.9; // row 1, col 2
        let score = Tensor::from_vec(score, (1, 1, 4, 4), &dev).unwrap();
        let mut size = vec![0f32; 32];
        size[6] = 0.5;
        size[16 + 6] = 0.25;
        let mut off = vec![0f32; 32];
        off[6] = 0.5;
        off[16 + 6] = 0.25;
        let size = Tensor::from_vec(size, (1, 2, 4, 4), &dev).unwrap();
        let off = Tensor::from_vec(off, (1, 2, 4, 4), &dev).unwrap();
        let b: Vec<f32> = decode_boxes(&score, &size, &off)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        assert_eq!(b, vec![2.5 / 4.0, 1.25 / 4.0, 0.5, 0.25]);
    }
}
