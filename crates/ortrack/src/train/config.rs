//! Run configuration: the reference's `experiments/ortrack/*.yaml` schema
//! (DATA / MODEL / TRAIN / TEST, upper-case keys) plus our additions, and
//! `--set KEY.PATH=VALUE` command-line overrides.
//!
//! Every key of the reference configs (`fixtures/config/*_resolved_cfg.json`, plus
//! `MODEL.IS_DISTILL` of the ORTrack repository) is accepted; keys that only
//! configure code paths ORTrack does not use (candidate elimination, `SEP_SEG`, ...)
//! are parsed and ignored. Unknown keys are errors, so a typo in a config or an
//! override never silently does nothing.
//!
//! Our additions (all optional, with the paper's values as defaults):
//!
//! | key | meaning |
//! | --- | --- |
//! | `MODEL.BACKBONE.EMBED_DIM / DEPTH / NUM_HEADS / MLP_RATIO` | size of a reduced model (default: from `TYPE`) |
//! | `MODEL.BACKBONE.POS_EMBED_INIT` | `zero` (reference) or `imagenet` (bicubic from the ImageNet `pos_embed`) |
//! | `TRAIN.SEED` | seed of all randomness of the run |
//! | `TRAIN.FOCAL_WEIGHT` | weight of the focal loss (1) |
//! | `TRAIN.CHECKPOINT_INTERVAL` | also checkpoint every N steps (0: only at epoch ends) |
//! | `TRAIN.LOG_INTERVAL` | steps between metrics-log lines (default `PRINT_INTERVAL`) |
//! | `TRAIN.MASKING.OPERATOR / RATIO` | `cox`, `uniform`, `cutmix` or `none`; sigma (0.3) |
//! | `TRAIN.ORR.ENABLED / GAMMA` | the ORR term and its weight (2e-4) |
//! | `TRAIN.AFKD.KD / TAU0 / RHO` | AFKD weights (2e-5, 10, 10) |
//! | `TRAIN.AFKD.STUDENT_INIT` | `imagenet` or `teacher` |
//! | `TRAIN.AFKD.TEACHER_MODE` | `eval` (frozen, BatchNorm on running statistics) or `train` (the reference's: BatchNorm on batch statistics) |
//! | `DATA.VAL.ENABLED` | run validation every `VAL_EPOCH_INTERVAL` epochs |

use std::path::Path;

use serde::{Deserialize, Serialize};
use serde_json::Value;

use crate::network::ModelConfig;

/// Errors of configuration loading.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("config {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// The YAML is malformed.
    #[error("config {path}: YAML: {message}")]
    Yaml {
        /// The file (or `--set` for an override value).
        path: String,
        /// Parser message with line and column.
        message: String,
    },
    /// A key or value does not fit the schema.
    #[error("config {path}: {message}")]
    Schema {
        /// The file.
        path: String,
        /// What is wrong (names the key).
        message: String,
    },
    /// A `--set` override is malformed.
    #[error("override `{text}`: {message}")]
    Override {
        /// The override as given.
        text: String,
        /// What is wrong.
        message: String,
    },
}

macro_rules! section {
    ($(#[$m:meta])* $name:ident { $($(#[$fm:meta])* $field:ident : $ty:ty = $default:expr),* $(,)? }) => {
        $(#[$m])*
        #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
        #[serde(deny_unknown_fields, rename_all = "SCREAMING_SNAKE_CASE", default)]
        pub struct $name { $($(#[$fm])* pub $field: $ty),* }
        impl Default for $name {
            fn default() -> Self { Self { $($field: $default),* } }
        }
    };
}

section!(
    /// A crop (`DATA.TEMPLATE` / `DATA.SEARCH`).
    CropConfig {
        /// Output side in pixels.
        size: usize = 128,
        /// Crop side = factor x sqrt(w h).
        factor: f64 = 2.0,
        /// Centre jitter factor.
        center_jitter: f64 = 0.0,
        /// Scale jitter (log-normal sigma).
        scale_jitter: f64 = 0.0,
        /// Frames per pair (1).
        number: usize = 1,
    }
);

section!(
    /// A dataset mix (`DATA.TRAIN` / `DATA.VAL`).
    DatasetMix {
        /// Dataset names (`GOT10K_vottrain`, `LASOT`, `COCO17`, `TRACKINGNET`, ...);
        /// each must be given a folder with `--data NAME=DIR`.
        datasets_name: Vec<String> = Vec::new(),
        /// Sampling ratio of each dataset.
        datasets_ratio: Vec<f64> = Vec::new(),
        /// Pairs per epoch.
        sample_per_epoch: usize = 60000,
        /// Ours (`DATA.VAL` only): run validation.
        enabled: bool = true,
    }
);

section!(
    /// `DATA`.
    DataConfig {
        /// Sampler mode of the reference (`causal`; ORTrack samples pairs).
        sampler_mode: String = "causal".into(),
        /// Normalisation mean.
        mean: [f64; 3] = [0.485, 0.456, 0.406],
        /// Normalisation standard deviation.
        std: [f64; 3] = [0.229, 0.224, 0.225],
        /// Largest frame gap of a pair.
        max_sample_interval: usize = 200,
        /// Training mix.
        train: DatasetMix = DatasetMix::default(),
        /// Validation mix.
        val: DatasetMix = DatasetMix { sample_per_epoch: 10000, ..DatasetMix::default() },
        /// Search crop.
        search: CropConfig = CropConfig { size: 256, factor: 4.0, center_jitter: 3.0, scale_jitter: 0.25, number: 1 },
        /// Template crop.
        template: CropConfig = CropConfig::default(),
    }
);

section!(
    /// `MODEL.BACKBONE`.
    BackboneConfig {
        /// `deit_tiny_patch16_224`, `vit_tiny_patch16_224`, `deit_tiny_distilled_patch16_224` (6 blocks), ...
        r#type: String = "deit_tiny_patch16_224".into(),
        /// Patch size.
        stride: usize = 16,
        /// Reference key, unused.
        mid_pe: bool = false,
        /// Reference key, unused.
        sep_seg: bool = false,
        /// Reference key (`direct` only).
        cat_mode: String = "direct".into(),
        /// Reference key, unused.
        merge_layer: usize = 0,
        /// Reference key (must be false: no class token in the sequence).
        add_cls_token: bool = false,
        /// Reference key, unused.
        cls_token_use_mode: String = "ignore".into(),
        /// Reference key, unused (candidate elimination).
        ce_loc: Vec<usize> = Vec::new(),
        /// Reference key, unused.
        ce_keep_ratio: Vec<f64> = Vec::new(),
        /// Reference key, unused.
        ce_template_range: String = "ALL".into(),
        /// Ours: token width (default from `TYPE`).
        embed_dim: Option<usize> = None,
        /// Ours: number of blocks.
        depth: Option<usize> = None,
        /// Ours: attention heads.
        num_heads: Option<usize> = None,
        /// Ours: MLP ratio.
        mlp_ratio: Option<usize> = None,
        /// Ours: `zero` or `imagenet`.
        pos_embed_init: String = "zero".into(),
    }
);

section!(
    /// `MODEL.HEAD`.
    HeadConfig {
        /// `CENTER`.
        r#type: String = "CENTER".into(),
        /// First head width (256).
        num_channels: usize = 256,
    }
);

section!(
    /// `MODEL`.
    ModelSection {
        /// ImageNet backbone (`.pth` DeiT, `.npz` ViT AugReg); empty: random init.
        pretrain_file: String = String::new(),
        /// ORTrack key: a student config.
        is_distill: bool = false,
        /// Reference key, unused.
        extra_merger: bool = false,
        /// Reference key, unused.
        return_inter: bool = false,
        /// Reference key, unused.
        return_stages: Vec<usize> = Vec::new(),
        /// Backbone.
        backbone: BackboneConfig = BackboneConfig::default(),
        /// Head.
        head: HeadConfig = HeadConfig::default(),
    }
);

section!(
    /// `TRAIN.SCHEDULER`.
    SchedulerConfig {
        /// `step` (only this one is implemented).
        r#type: String = "step".into(),
        /// Learning-rate factor at each drop.
        decay_rate: f64 = 0.1,
    }
);

section!(
    /// `TRAIN.MASKING` (ours).
    MaskingConfig {
        /// `cox`, `uniform`, `cutmix` (a CutMix box from another template of the
        /// batch instead of masking; the paper's data-mixing baseline) or `none`.
        operator: String = "cox".into(),
        /// Mask ratio sigma.
        ratio: f64 = 0.3,
    }
);

section!(
    /// `TRAIN.ORR` (ours).
    OrrConfig {
        /// Second forward with the masked template.
        enabled: bool = true,
        /// Weight of the ORR term.
        gamma: f64 = 2e-4,
    }
);

section!(
    /// `TRAIN.AFKD` (ours).
    AfkdConfig {
        /// Overall scale.
        kd: f64 = 2e-5,
        /// Base weight.
        tau0: f64 = 10.0,
        /// Difficulty slope (0: plain KD).
        rho: f64 = 10.0,
        /// `imagenet` (first blocks of `MODEL.PRETRAIN_FILE`) or `teacher`.
        student_init: String = "imagenet".into(),
        /// Weight of the prediction loss in the student objective (1; 0 isolates AFKD).
        pred_weight: f64 = 1.0,
        /// How the teacher runs: `eval` (BatchNorm on its running statistics, ours)
        /// or `train` (BatchNorm on batch statistics: the reference never puts its
        /// teacher in eval mode).
        teacher_mode: String = "eval".into(),
    }
);

section!(
    /// `TRAIN`.
    TrainSection {
        /// Base (head) learning rate.
        lr: f64 = 4e-4,
        /// AdamW weight decay.
        weight_decay: f64 = 1e-4,
        /// Epochs.
        epoch: usize = 300,
        /// Epochs between learning-rate drops.
        lr_drop_epoch: usize = 240,
        /// Pairs per step.
        batch_size: usize = 32,
        /// Data-loading worker threads.
        num_worker: usize = 4,
        /// `ADAMW`.
        optimizer: String = "ADAMW".into(),
        /// Backbone learning-rate multiplier.
        backbone_multiplier: f64 = 0.1,
        /// GIoU weight.
        giou_weight: f64 = 2.0,
        /// L1 weight.
        l1_weight: f64 = 5.0,
        /// Ours: focal weight.
        focal_weight: f64 = 1.0,
        /// Reference key, unused.
        freeze_layers: Vec<usize> = vec![0],
        /// Steps between progress lines.
        print_interval: usize = 50,
        /// Ours: steps between metrics-log lines (0: `PRINT_INTERVAL`).
        log_interval: usize = 0,
        /// Epochs between validations.
        val_epoch_interval: usize = 20,
        /// Global gradient-norm clip (0: off).
        grad_clip_norm: f64 = 0.1,
        /// Reference key (must be false).
        amp: bool = false,
        /// Reference key, unused.
        ce_start_epoch: usize = 20,
        /// Reference key, unused.
        ce_warm_epoch: usize = 80,
        /// Stochastic depth rate of the last block (0: the reference builds its
        /// backbones without passing a rate, so it trains with none).
        drop_path_rate: f64 = 0.0,
        /// Schedule.
        scheduler: SchedulerConfig = SchedulerConfig::default(),
        /// Ours: seed.
        seed: u64 = 42,
        /// Ours: checkpoint every N steps as well (0: epoch ends only).
        checkpoint_interval: usize = 0,
        /// Ours: masking.
        masking: MaskingConfig = MaskingConfig::default(),
        /// Ours: ORR.
        orr: OrrConfig = OrrConfig::default(),
        /// Ours: AFKD.
        afkd: AfkdConfig = AfkdConfig::default(),
    }
);

section!(
    /// `TEST`.
    TestSection {
        /// Template factor.
        template_factor: f64 = 2.0,
        /// Template size.
        template_size: usize = 128,
        /// Search factor.
        search_factor: f64 = 4.0,
        /// Search size.
        search_size: usize = 256,
        /// Epoch of the checkpoint to test.
        epoch: usize = 300,
    }
);

section!(
    /// A whole run configuration.
    RunConfig {
        /// `DATA`.
        data: DataConfig = DataConfig::default(),
        /// `MODEL`.
        model: ModelSection = ModelSection::default(),
        /// `TRAIN`.
        train: TrainSection = TrainSection::default(),
        /// `TEST`.
        test: TestSection = TestSection::default(),
    }
);

impl RunConfig {
    /// Reads a YAML file and applies `--set` overrides (`TRAIN.LR=1e-4`, values in
    /// YAML syntax: `DATA.TRAIN.DATASETS_NAME=[GOT10K_vottrain]`).
    pub fn load(path: &Path, overrides: &[String]) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
            path: path.display().to_string(),
            source,
        })?;
        Self::from_yaml(&text, &path.display().to_string(), overrides)
    }

    /// Parses YAML text (`origin` names it in errors) and applies overrides.
    pub fn from_yaml(text: &str, origin: &str, overrides: &[String]) -> Result<Self, ConfigError> {
        let mut tree: Value = if text.trim().is_empty() {
            Value::Object(Default::default())
        } else {
            parse_yaml(text).map_err(|message| ConfigError::Yaml {
                path: origin.to_string(),
                message,
            })?
        };
        if tree.is_null() {
            tree = Value::Object(Default::default());
        }
        for o in overrides {
            apply_override(&mut tree, o)?;
        }
        let (key, message) = match Self::deserialize_tree(tree) {
            Ok(cfg) => return cfg.validated(origin),
            Err(e) => e,
        };
        // The override that set `key` (or a section above it), if one did.
        let set_by = |key: &str| {
            overrides.iter().rev().find(|o| {
                o.split_once('=').is_some_and(|(k, _)| {
                    let k = k.trim();
                    key == k
                        || key.starts_with(&format!("{k}."))
                        || key.starts_with(&format!("{k}["))
                })
            })
        };
        // The file's own first error (in its order, with its line), unless an
        // override replaced that value; else the merged tree's, naming the
        // override that gave the value.
        if let Some((k, m, line)) = yaml_error(text) {
            if set_by(&k).is_none() {
                return Err(ConfigError::Schema {
                    path: line.map_or_else(|| origin.to_string(), |l| format!("{origin}:{l}")),
                    message: if k.is_empty() { m } else { format!("{k}: {m}") },
                });
            }
        }
        let message = match set_by(&key) {
            Some(o) => format!("{key} (from --set {o}): {message}"),
            None if key.is_empty() => message,
            None => format!("{key}: {message}"),
        };
        Err(ConfigError::Schema {
            path: origin.to_string(),
            message,
        })
    }

    /// The configuration from a JSON tree of YAML keys (e.g. stored in a checkpoint).
    pub fn from_tree(tree: Value, origin: &str) -> Result<Self, ConfigError> {
        Self::deserialize_tree(tree)
            .map_err(|(key, message)| ConfigError::Schema {
                path: origin.to_string(),
                message: if key.is_empty() {
                    message
                } else {
                    format!("{key}: {message}")
                },
            })?
            .validated(origin)
    }

    /// The tree deserialised; on error, the key path of the value that failed
    /// (`TRAIN.BATCH_SIZE`, empty at the top) and serde's message.
    fn deserialize_tree(tree: Value) -> Result<Self, (String, String)> {
        serde_path_to_error::deserialize(tree)
            .map_err(|e| (key_path(e.path()), e.inner().to_string()))
    }

    fn validated(self, origin: &str) -> Result<Self, ConfigError> {
        self.validate().map_err(|message| ConfigError::Schema {
            path: origin.to_string(),
            message,
        })?;
        Ok(self)
    }

    /// The configuration as a JSON tree of YAML keys.
    pub fn to_tree(&self) -> Value {
        serde_json::to_value(self).expect("the config serialises")
    }

    fn validate(&self) -> Result<(), String> {
        self.check_ranges()?;
        let t = &self.train;
        if !t.scheduler.r#type.eq_ignore_ascii_case("step") {
            return Err(format!(
                "TRAIN.SCHEDULER.TYPE `{}`: only `step` is implemented",
                t.scheduler.r#type
            ));
        }
        if !t.optimizer.eq_ignore_ascii_case("ADAMW") {
            return Err(format!(
                "TRAIN.OPTIMIZER `{}`: only ADAMW is implemented",
                t.optimizer
            ));
        }
        if t.amp {
            return Err("TRAIN.AMP: mixed precision is not implemented".into());
        }
        if self.model.backbone.add_cls_token {
            return Err(
                "MODEL.BACKBONE.ADD_CLS_TOKEN: ORTrack has no class token in the sequence".into(),
            );
        }
        if !["cox", "uniform", "cutmix", "none"].contains(&t.masking.operator.as_str()) {
            return Err(format!(
                "TRAIN.MASKING.OPERATOR `{}`: expected cox, uniform, cutmix or none",
                t.masking.operator
            ));
        }
        if !["zero", "imagenet"].contains(&self.model.backbone.pos_embed_init.as_str()) {
            return Err(format!(
                "MODEL.BACKBONE.POS_EMBED_INIT `{}`: expected zero or imagenet",
                self.model.backbone.pos_embed_init
            ));
        }
        if !["imagenet", "teacher"].contains(&t.afkd.student_init.as_str()) {
            return Err(format!(
                "TRAIN.AFKD.STUDENT_INIT `{}`: expected imagenet or teacher",
                t.afkd.student_init
            ));
        }
        if !["eval", "train"].contains(&t.afkd.teacher_mode.as_str()) {
            return Err(format!(
                "TRAIN.AFKD.TEACHER_MODE `{}`: expected eval or train",
                t.afkd.teacher_mode
            ));
        }
        let d = &self.data.train;
        if !d.datasets_ratio.is_empty() && d.datasets_ratio.len() != d.datasets_name.len() {
            return Err(format!(
                "DATA.TRAIN: {} DATASETS_NAME but {} DATASETS_RATIO",
                d.datasets_name.len(),
                d.datasets_ratio.len()
            ));
        }
        self.model_config().map(|_| ())
    }

    /// Checks every numeric key against its range; the error names the key,
    /// the value and the range expected.
    fn check_ranges(&self) -> Result<(), String> {
        use Range::*;
        let (d, m, t, x) = (&self.data, &self.model, &self.train, &self.test);
        let b = &m.backbone;
        let opt = |v: Option<usize>| v.map_or(1.0, |v| v as f64);
        let mut keys: Vec<(&str, f64, Range)> = vec![
            (
                "DATA.MAX_SAMPLE_INTERVAL",
                d.max_sample_interval as f64,
                AtLeastOne,
            ),
            (
                "DATA.TRAIN.SAMPLE_PER_EPOCH",
                d.train.sample_per_epoch as f64,
                AtLeastOne,
            ),
            ("MODEL.BACKBONE.STRIDE", b.stride as f64, AtLeastOne),
            (
                "MODEL.HEAD.NUM_CHANNELS",
                m.head.num_channels as f64,
                Count(4096),
            ),
            ("MODEL.BACKBONE.EMBED_DIM", opt(b.embed_dim), Count(4096)),
            ("MODEL.BACKBONE.DEPTH", opt(b.depth), Count(64)),
            ("MODEL.BACKBONE.NUM_HEADS", opt(b.num_heads), Count(64)),
            ("MODEL.BACKBONE.MLP_RATIO", opt(b.mlp_ratio), Count(16)),
            ("TRAIN.LR", t.lr, Positive),
            ("TRAIN.WEIGHT_DECAY", t.weight_decay, NonNegative),
            ("TRAIN.EPOCH", t.epoch as f64, AtLeastOne),
            ("TRAIN.LR_DROP_EPOCH", t.lr_drop_epoch as f64, AtLeastOne),
            ("TRAIN.BATCH_SIZE", t.batch_size as f64, Count(4096)),
            (
                "TRAIN.BACKBONE_MULTIPLIER",
                t.backbone_multiplier,
                NonNegative,
            ),
            ("TRAIN.GIOU_WEIGHT", t.giou_weight, NonNegative),
            ("TRAIN.L1_WEIGHT", t.l1_weight, NonNegative),
            ("TRAIN.FOCAL_WEIGHT", t.focal_weight, NonNegative),
            ("TRAIN.PRINT_INTERVAL", t.print_interval as f64, AtLeastOne),
            (
                "TRAIN.VAL_EPOCH_INTERVAL",
                t.val_epoch_interval as f64,
                AtLeastOne,
            ),
            ("TRAIN.GRAD_CLIP_NORM", t.grad_clip_norm, NonNegative),
            ("TRAIN.DROP_PATH_RATE", t.drop_path_rate, Fraction),
            (
                "TRAIN.SCHEDULER.DECAY_RATE",
                t.scheduler.decay_rate,
                Positive,
            ),
            ("TRAIN.MASKING.RATIO", t.masking.ratio, Fraction),
            ("TRAIN.ORR.GAMMA", t.orr.gamma, NonNegative),
            ("TRAIN.AFKD.KD", t.afkd.kd, NonNegative),
            ("TRAIN.AFKD.TAU0", t.afkd.tau0, NonNegative),
            ("TRAIN.AFKD.RHO", t.afkd.rho, NonNegative),
            ("TRAIN.AFKD.PRED_WEIGHT", t.afkd.pred_weight, NonNegative),
            ("TEST.TEMPLATE_FACTOR", x.template_factor, Positive),
            (
                "TEST.TEMPLATE_SIZE",
                x.template_size as f64,
                Count(MAX_CROP),
            ),
            ("TEST.SEARCH_FACTOR", x.search_factor, Positive),
            ("TEST.SEARCH_SIZE", x.search_size as f64, Count(MAX_CROP)),
        ];
        if d.val.enabled && !d.val.datasets_name.is_empty() {
            keys.push((
                "DATA.VAL.SAMPLE_PER_EPOCH",
                d.val.sample_per_epoch as f64,
                AtLeastOne,
            ));
        }
        for (i, (&mean, &std)) in d.mean.iter().zip(&d.std).enumerate() {
            if !mean.is_finite() {
                return Err(format!("DATA.MEAN[{i}] = {mean}: expected a finite number"));
            }
            if !(std.is_finite() && std > 0.0) {
                return Err(format!("DATA.STD[{i}] = {std}: expected a number > 0"));
            }
        }
        for (i, &r) in d.train.datasets_ratio.iter().enumerate() {
            if !(r.is_finite() && r >= 0.0) {
                return Err(format!(
                    "DATA.TRAIN.DATASETS_RATIO[{i}] = {r}: expected a number >= 0"
                ));
            }
        }
        if !d.train.datasets_ratio.is_empty() && d.train.datasets_ratio.iter().sum::<f64>() <= 0.0 {
            return Err(
                "DATA.TRAIN.DATASETS_RATIO: the ratios sum to 0 (no dataset would be sampled)"
                    .into(),
            );
        }
        let check = |key: &str, v: f64, range: Range| {
            let ok = v.is_finite()
                && match range {
                    Positive => v > 0.0,
                    NonNegative => v >= 0.0,
                    Fraction => (0.0..1.0).contains(&v),
                    AtLeastOne => v >= 1.0,
                    Count(max) => v >= 1.0 && v <= max as f64,
                };
            if ok {
                Ok(())
            } else {
                Err(format!("{key} = {v}: expected {}", range.describe()))
            }
        };
        for (key, v, range) in keys {
            check(key, v, range)?;
        }
        for (name, c) in [("DATA.TEMPLATE", &d.template), ("DATA.SEARCH", &d.search)] {
            check(&format!("{name}.SIZE"), c.size as f64, Count(MAX_CROP))?;
            check(&format!("{name}.FACTOR"), c.factor, Positive)?;
            check(
                &format!("{name}.CENTER_JITTER"),
                c.center_jitter,
                NonNegative,
            )?;
            check(&format!("{name}.SCALE_JITTER"), c.scale_jitter, NonNegative)?;
            check(&format!("{name}.NUMBER"), c.number as f64, Count(16))?;
        }
        Ok(())
    }

    /// The network architecture: defaults from `MODEL.BACKBONE.TYPE`, then our size
    /// overrides, crop sizes from `DATA.TEMPLATE/SEARCH.SIZE`, head width from
    /// `MODEL.HEAD.NUM_CHANNELS`.
    pub fn model_config(&self) -> Result<ModelConfig, String> {
        let b = &self.model.backbone;
        let ty = b.r#type.to_ascii_lowercase();
        let distill = ty.contains("distill") || self.model.is_distill;
        let sized = b.embed_dim.is_some() && b.depth.is_some() && b.num_heads.is_some();
        let base = if ty.starts_with("eva") {
            if !(sized || ty.contains("tiny") && ty.contains("patch14")) {
                return Err(format!(
                    "MODEL.BACKBONE.TYPE `{}`: expected the EVA-02-tiny patch-14 backbone (eva02_tiny_patch14_224), or give EMBED_DIM, DEPTH and NUM_HEADS",
                    b.r#type
                ));
            }
            if distill {
                ModelConfig::ortrack_d_eva()
            } else {
                ModelConfig::ortrack_eva()
            }
        } else if distill {
            ModelConfig::ortrack_d_deit()
        } else if (ty.contains("tiny") && ty.contains("patch16")) || sized {
            ModelConfig::ortrack_deit()
        } else {
            return Err(format!(
                "MODEL.BACKBONE.TYPE `{}`: expected a ViT/DeiT-tiny patch-16 or EVA-02-tiny patch-14 backbone, or give EMBED_DIM, DEPTH and NUM_HEADS",
                b.r#type
            ));
        };
        let cfg = ModelConfig {
            family: base.family,
            embed_dim: b.embed_dim.unwrap_or(base.embed_dim),
            depth: b.depth.unwrap_or(base.depth),
            num_heads: b.num_heads.unwrap_or(base.num_heads),
            mlp_ratio: b.mlp_ratio.unwrap_or(base.mlp_ratio),
            patch_size: b.stride,
            template_size: self.data.template.size,
            search_size: self.data.search.size,
            head_channels: self.model.head.num_channels,
        };
        if cfg.embed_dim == 0 || cfg.num_heads == 0 || !cfg.embed_dim.is_multiple_of(cfg.num_heads)
        {
            return Err(format!(
                "MODEL.BACKBONE: EMBED_DIM {} must be a positive multiple of NUM_HEADS {}",
                cfg.embed_dim, cfg.num_heads
            ));
        }
        if cfg.patch_size == 0
            || !cfg.template_size.is_multiple_of(cfg.patch_size)
            || !cfg.search_size.is_multiple_of(cfg.patch_size)
        {
            return Err(format!(
                "DATA.TEMPLATE.SIZE {} and DATA.SEARCH.SIZE {} must be multiples of MODEL.BACKBONE.STRIDE {}",
                cfg.template_size, cfg.search_size, cfg.patch_size
            ));
        }
        if cfg.head_channels < 8 || !cfg.head_channels.is_multiple_of(8) {
            return Err(format!(
                "MODEL.HEAD.NUM_CHANNELS {} must be a multiple of 8",
                cfg.head_channels
            ));
        }
        Ok(cfg)
    }

    /// Steps between metrics-log lines.
    pub fn log_interval(&self) -> usize {
        match self.train.log_interval {
            0 => self.train.print_interval.max(1),
            n => n,
        }
    }
}

/// The range a numeric config key must lie in.
#[derive(Debug, Clone, Copy)]
enum Range {
    /// `> 0`.
    Positive,
    /// `>= 0`.
    NonNegative,
    /// `[0, 1)`.
    Fraction,
    /// An integer `>= 1`.
    AtLeastOne,
    /// An integer in `1..=max`: a size or count that buffers are allocated by, bounded
    /// well above any tracker's so that a typo is an error, not an allocation failure.
    Count(usize),
}

/// The largest crop side (`DATA.*.SIZE`, `TEST.*_SIZE`) a config may ask for; the
/// paper's crops are 128 and 256 px (the masking operators take up to 4096).
const MAX_CROP: usize = 1024;

impl Range {
    fn describe(self) -> String {
        match self {
            Range::Positive => "a number > 0".into(),
            Range::NonNegative => "a number >= 0".into(),
            Range::Fraction => "a number in [0, 1)".into(),
            Range::AtLeastOne => "an integer >= 1".into(),
            Range::Count(max) => format!("an integer in 1..={max}"),
        }
    }
}

/// A serde path as a config key path: `TRAIN.BATCH_SIZE`, `A.B[0]`; empty for
/// the top level.
fn key_path(path: &serde_path_to_error::Path) -> String {
    let p = path.to_string();
    if p == "." {
        String::new()
    } else {
        p
    }
}

/// Where deserialising `text` straight from YAML fails, if it does: the key path,
/// serde's message and the line.
fn yaml_error(text: &str) -> Option<(String, String, Option<usize>)> {
    let de = serde_norway::Deserializer::from_str(text);
    let e = serde_path_to_error::deserialize::<_, RunConfig>(de).err()?;
    let key = key_path(e.path());
    let location = e.inner().location();
    // serde_norway's message carries the key path before it and the location
    // after it; both are given apart here.
    let text = e.inner().to_string();
    let mut m = text.as_str();
    if let Some(l) = &location {
        m = m
            .strip_suffix(&format!(" at line {} column {}", l.line(), l.column()))
            .unwrap_or(m);
    }
    // The path serde_norway gives is the key's, or its section's (unknown keys).
    let mut section = key.as_str();
    let m = loop {
        if let Some(rest) = m.strip_prefix(&format!("{section}: ")) {
            break rest;
        }
        match section.rsplit_once('.') {
            Some((up, _)) => section = up,
            None => break m,
        }
    };
    Some((key, m.to_string(), location.map(|l| l.line())))
}

/// YAML text as a JSON tree. YAML has `.nan` and `.inf`, JSON has neither (they would
/// become `null` and fail later without a key), so a non-finite number is refused here,
/// naming its key path.
fn parse_yaml(text: &str) -> Result<Value, String> {
    let yaml: serde_norway::Value = serde_norway::from_str(text).map_err(|e| e.to_string())?;
    fn non_finite(v: &serde_norway::Value, path: &str) -> Option<String> {
        match v {
            serde_norway::Value::Number(n) => n.as_f64().filter(|f| !f.is_finite()).map(|f| {
                format!(
                    "{}: {f} is not a finite number",
                    if path.is_empty() { "value" } else { path }
                )
            }),
            serde_norway::Value::Sequence(s) => s
                .iter()
                .enumerate()
                .find_map(|(i, x)| non_finite(x, &format!("{path}[{i}]"))),
            serde_norway::Value::Mapping(m) => m.iter().find_map(|(k, x)| {
                let k = k.as_str().map_or_else(|| format!("{k:?}"), str::to_string);
                non_finite(
                    x,
                    &if path.is_empty() {
                        k
                    } else {
                        format!("{path}.{k}")
                    },
                )
            }),
            serde_norway::Value::Tagged(t) => non_finite(&t.value, path),
            _ => None,
        }
    }
    if let Some(e) = non_finite(&yaml, "") {
        return Err(e);
    }
    serde_json::to_value(yaml).map_err(|e| e.to_string())
}

/// Applies one `A.B.C=value` override to a YAML tree; the value is parsed as YAML.
pub fn apply_override(tree: &mut Value, text: &str) -> Result<(), ConfigError> {
    let err = |message: String| ConfigError::Override {
        text: text.to_string(),
        message,
    };
    let (key, value) = text
        .split_once('=')
        .ok_or_else(|| err("expected KEY.PATH=VALUE".into()))?;
    let key = key.trim();
    if key.is_empty() || key.split('.').any(str::is_empty) {
        return Err(err("empty key segment".into()));
    }
    let value: Value = if value.trim().is_empty() {
        Value::String(String::new())
    } else {
        parse_yaml(value).map_err(|e| err(format!("value is not a finite YAML value: {e}")))?
    };
    let parts: Vec<&str> = key.split('.').collect();
    let mut node = tree;
    for (i, p) in parts.iter().enumerate() {
        let obj = node
            .as_object_mut()
            .ok_or_else(|| err(format!("`{}` is not a section", parts[..i].join("."))))?;
        if i + 1 == parts.len() {
            obj.insert((*p).to_string(), value);
            return Ok(());
        }
        node = obj
            .entry((*p).to_string())
            .or_insert_with(|| Value::Object(Default::default()));
    }
    unreachable!("the loop returns at the last segment")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reference_configs_parse_with_their_values() {
        let dir = ortrack_testing::fixtures();
        let c = RunConfig::load(&dir.join("config/ortrack_deit.yaml"), &[]).unwrap();
        assert_eq!(c.model_config().unwrap(), ModelConfig::ortrack_deit());
        assert_eq!(c.train.drop_path_rate, 0.0);
        assert!(!c.model.extra_merger);
        let d = RunConfig::load(&dir.join("config/ortrack_d_deit.yaml"), &[]).unwrap();
        assert_eq!(d.model_config().unwrap(), ModelConfig::ortrack_d_deit());
        // The resolved config (every key of the reference schema) parses too.
        let json =
            std::fs::read_to_string(dir.join("config/ortrack_deit_resolved_cfg.json")).unwrap();
        let r = RunConfig::from_yaml(&json, "resolved", &[]).unwrap();
        assert_eq!(r.train.lr, 1e-4);
        assert_eq!(r.train.lr_drop_epoch, 400);
        assert_eq!(r.data.train.datasets_name, vec!["LASOT", "GOT10K_vottrain"]);
    }

    #[test]
    fn a_value_of_the_wrong_type_is_named_by_its_key_and_line_or_override() {
        let text = "TRAIN:\n  LR: 0.001\n  BATCH_SIZE: abc\nDATA:\n  SEARCH:\n    SIZE: [1]\n";
        let e = RunConfig::from_yaml(text, "x.yaml", &[]).unwrap_err();
        assert_eq!(
            e.to_string(),
            "config x.yaml:3: TRAIN.BATCH_SIZE: invalid type: string \"abc\", expected usize"
        );
        // Fixed by an override, the next bad key is named (without a line: the
        // file alone fails before it).
        let fix = ["TRAIN.BATCH_SIZE=8".to_string()];
        let e = RunConfig::from_yaml(text, "x.yaml", &fix).unwrap_err();
        assert_eq!(
            e.to_string(),
            "config x.yaml: DATA.SEARCH.SIZE: invalid type: sequence, expected usize"
        );
        // A bad value from --set names the override, not a line of the file.
        let set = ["TRAIN.BATCH_SIZE=abc".to_string()];
        let e = RunConfig::from_yaml("TRAIN:\n  LR: 0.001\n", "x.yaml", &set).unwrap_err();
        assert_eq!(
            e.to_string(),
            "config x.yaml: TRAIN.BATCH_SIZE (from --set TRAIN.BATCH_SIZE=abc): invalid type: \
             string \"abc\", expected usize"
        );
        // A whole section replaced by a scalar.
        let set = ["TRAIN=5".to_string()];
        let e = RunConfig::from_yaml("", "x.yaml", &set).unwrap_err();
        assert!(
            e.to_string()
                .contains("TRAIN (from --set TRAIN=5): invalid type"),
            "{e}"
        );
        // An unknown key is named with its section and line.
        let e = RunConfig::from_yaml("TRAIN:\n  LR: 0.001\n  BATCHSIZE: 8\n", "x.yaml", &[])
            .unwrap_err()
            .to_string();
        assert!(
            e.starts_with("config x.yaml:3: TRAIN.BATCHSIZE: unknown field `BATCHSIZE`"),
            "{e}"
        );
    }

    #[test]
    fn shipped_configs_parse() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs");
        for name in [
            "ortrack_deit.yaml",
            "ortrack_vit.yaml",
            "ortrack_d_deit.yaml",
            "ortrack_eva.yaml",
            "ortrack_d_eva.yaml",
            "smoke.yaml",
            "smoke_distill.yaml",
        ] {
            let c =
                RunConfig::load(&root.join(name), &[]).unwrap_or_else(|e| panic!("{name}: {e}"));
            c.model_config().unwrap();
        }
        let deit = RunConfig::load(&root.join("ortrack_deit.yaml"), &[]).unwrap();
        assert_eq!(deit.train.lr, 4e-4);
        assert_eq!(deit.train.batch_size, 32);
        assert_eq!(deit.train.lr_drop_epoch, 240);
        assert_eq!(deit.train.drop_path_rate, 0.0);
        assert_eq!(deit.data.train.datasets_name.len(), 4);
    }

    #[test]
    fn eva_configs_describe_the_eva_networks() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
        for (file, want) in [
            ("configs/ortrack_eva.yaml", ModelConfig::ortrack_eva()),
            ("configs/ortrack_d_eva.yaml", ModelConfig::ortrack_d_eva()),
        ] {
            let c = RunConfig::load(&root.join(file), &[]).unwrap();
            assert_eq!(c.model_config().unwrap(), want, "{file}");
            assert_eq!(c.train.drop_path_rate, 0.0, "{file}");
        }
        // The reference's own YAMLs (copied into the Eva fixtures) give the same networks.
        if let Some(dir) = ortrack_testing::full_fixtures_dir() {
            for (file, want) in [
                ("eva02_tiny_patch14_224.yaml", ModelConfig::ortrack_eva()),
                (
                    "eva02_tiny_distilled_patch14_224.yaml",
                    ModelConfig::ortrack_d_eva(),
                ),
            ] {
                let c = RunConfig::load(&dir.join("eva/config").join(file), &[]).unwrap();
                assert_eq!(c.model_config().unwrap(), want, "{file}");
            }
        }
        let e = RunConfig::from_yaml(
            "MODEL:\n  BACKBONE:\n    TYPE: eva02_base_patch16_224\n",
            "t",
            &[],
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("MODEL.BACKBONE.TYPE") && e.contains("EVA-02-tiny"),
            "{e}"
        );
    }

    #[test]
    fn overrides_set_values_and_unknown_keys_fail() {
        let c = RunConfig::from_yaml(
            "TRAIN:\n  LR: 0.0004\n",
            "t",
            &[
                "TRAIN.LR=1e-4".into(),
                "TRAIN.MASKING.OPERATOR=uniform".into(),
                "MODEL.BACKBONE.DEPTH=2".into(),
                "DATA.TRAIN.DATASETS_NAME=[GOT10K_vottrain]".into(),
            ],
        )
        .unwrap();
        assert_eq!(c.train.lr, 1e-4);
        assert_eq!(c.train.masking.operator, "uniform");
        assert_eq!(c.model_config().unwrap().depth, 2);
        assert_eq!(c.data.train.datasets_name, vec!["GOT10K_vottrain"]);
        let e = RunConfig::from_yaml("", "t", &["TRAIN.LRR=1".into()]).unwrap_err();
        assert!(e.to_string().contains("LRR"), "{e}");
        let e = RunConfig::from_yaml("", "t", &["TRAIN.LR".into()]).unwrap_err();
        assert!(e.to_string().contains("KEY.PATH=VALUE"), "{e}");
        let e = RunConfig::from_yaml("TRAIN: [1\n", "bad.yaml", &[]).unwrap_err();
        assert!(e.to_string().contains("bad.yaml"), "{e}");
    }

    #[test]
    fn ablation_operators_and_teacher_modes_parse_and_bad_names_fail() {
        let c = RunConfig::from_yaml(
            "",
            "t",
            &[
                "TRAIN.MASKING.OPERATOR=cutmix".into(),
                "TRAIN.AFKD.TEACHER_MODE=train".into(),
            ],
        )
        .unwrap();
        assert_eq!(c.train.masking.operator, "cutmix");
        assert_eq!(c.train.afkd.teacher_mode, "train");
        assert_eq!(
            RunConfig::from_yaml("", "t", &[])
                .unwrap()
                .train
                .afkd
                .teacher_mode,
            "eval"
        );
        for (set, key) in [
            ("TRAIN.MASKING.OPERATOR=mixup", "TRAIN.MASKING.OPERATOR"),
            ("TRAIN.AFKD.TEACHER_MODE=frozen", "TRAIN.AFKD.TEACHER_MODE"),
        ] {
            let e = RunConfig::from_yaml("", "t", &[set.into()])
                .unwrap_err()
                .to_string();
            assert!(e.contains(key) && e.contains("expected"), "{set}: {e}");
        }
    }

    #[test]
    fn non_finite_yaml_numbers_are_refused_naming_the_key() {
        for (yaml, key) in [
            ("TRAIN:\n  LR: .nan\n", "TRAIN.LR"),
            (
                "TRAIN:\n  MASKING:\n    RATIO: .inf\n",
                "TRAIN.MASKING.RATIO",
            ),
            ("DATA:\n  MEAN: [0.4, -.inf, 0.4]\n", "DATA.MEAN[1]"),
        ] {
            let e = RunConfig::from_yaml(yaml, "bad.yaml", &[])
                .unwrap_err()
                .to_string();
            assert!(
                e.contains("bad.yaml") && e.contains(key) && e.contains("finite"),
                "{e}"
            );
        }
        let e = RunConfig::from_yaml("", "t", &["TRAIN.LR=.nan".into()])
            .unwrap_err()
            .to_string();
        assert!(e.contains("TRAIN.LR") && e.contains("finite"), "{e}");
    }

    #[test]
    fn out_of_range_values_are_refused_naming_the_key() {
        for (set, key) in [
            ("TRAIN.LR=-1e-4", "TRAIN.LR"),
            ("TRAIN.LR=0", "TRAIN.LR"),
            ("TRAIN.GRAD_CLIP_NORM=-1", "TRAIN.GRAD_CLIP_NORM"),
            ("MODEL.BACKBONE.DEPTH=0", "MODEL.BACKBONE.DEPTH"),
            (
                "DATA.TRAIN.SAMPLE_PER_EPOCH=0",
                "DATA.TRAIN.SAMPLE_PER_EPOCH",
            ),
            ("TRAIN.EPOCH=0", "TRAIN.EPOCH"),
            ("TRAIN.BATCH_SIZE=0", "TRAIN.BATCH_SIZE"),
            ("TRAIN.PRINT_INTERVAL=0", "TRAIN.PRINT_INTERVAL"),
            ("TRAIN.DROP_PATH_RATE=1.5", "TRAIN.DROP_PATH_RATE"),
            ("TRAIN.MASKING.RATIO=-0.1", "TRAIN.MASKING.RATIO"),
            ("DATA.SEARCH.FACTOR=0", "DATA.SEARCH.FACTOR"),
            ("DATA.STD=[0.2, 0, 0.2]", "DATA.STD[1]"),
            ("TRAIN.WEIGHT_DECAY=-1e-4", "TRAIN.WEIGHT_DECAY"),
            ("TRAIN.AFKD.RHO=-1", "TRAIN.AFKD.RHO"),
            // Sizes and counts that buffers are allocated by (these aborted in the
            // allocator, or built 10^8 blocks).
            ("TRAIN.BATCH_SIZE=1000000000000", "TRAIN.BATCH_SIZE"),
            ("DATA.TEMPLATE.SIZE=1000000", "DATA.TEMPLATE.SIZE"),
            ("DATA.SEARCH.SIZE=1000000", "DATA.SEARCH.SIZE"),
            ("DATA.SEARCH.NUMBER=1000000", "DATA.SEARCH.NUMBER"),
            ("TEST.SEARCH_SIZE=1000000", "TEST.SEARCH_SIZE"),
            (
                "MODEL.BACKBONE.EMBED_DIM=100000000",
                "MODEL.BACKBONE.EMBED_DIM",
            ),
            ("MODEL.BACKBONE.DEPTH=100000000", "MODEL.BACKBONE.DEPTH"),
            ("MODEL.BACKBONE.MLP_RATIO=1000", "MODEL.BACKBONE.MLP_RATIO"),
            (
                "MODEL.HEAD.NUM_CHANNELS=100000000",
                "MODEL.HEAD.NUM_CHANNELS",
            ),
        ] {
            let e = RunConfig::from_yaml("", "run.yaml", &[set.into()]).unwrap_err();
            let e = e.to_string();
            assert!(
                e.starts_with(&format!("config run.yaml: {key} = ")),
                "{set}: {e}"
            );
            assert!(e.contains("expected"), "{set}: {e}");
        }
        // The documented zero values stay valid.
        RunConfig::from_yaml(
            "",
            "t",
            &[
                "TRAIN.CHECKPOINT_INTERVAL=0".into(),
                "TRAIN.GRAD_CLIP_NORM=0".into(),
            ],
        )
        .unwrap();
    }

    #[test]
    fn the_tree_round_trips() {
        let c = RunConfig::from_yaml("", "t", &["TRAIN.SEED=7".into()]).unwrap();
        assert_eq!(RunConfig::from_tree(c.to_tree(), "tree").unwrap(), c);
    }
}
