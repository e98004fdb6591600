//! Loading and saving network weights: official PyTorch checkpoints and safetensors.
//!
//! - PyTorch zip checkpoints (`*.pth.tar`, `*.pth`): the ORTrack/OSTrack training
//!   format `{'net': state_dict, 'epoch': ..}`, the DeiT release format
//!   `{'model': state_dict}` and bare state dicts. They are read through the restricted
//!   unpickler of `pickle`, which builds tensors and plain containers only and
//!   refuses every other global, so loading a checkpoint never runs code.
//! - safetensors, with the [`ModelConfig`] as JSON in the metadata (key
//!   [`CONFIG_METADATA_KEY`]) for our own files, so a file is self-describing.
//!
//! Key names are PyTorch's (`backbone.blocks.0.attn.qkv.weight`, ...). Only
//! floating-point tensors are kept (converted to f32); integer tensors such as
//! BatchNorm's `num_batches_tracked` are skipped.

use std::collections::{BTreeMap, HashMap};
use std::io::Read;
use std::path::{Path, PathBuf};

pub mod npz;
mod pickle;

pub use pickle::PickleError;

use crate::network::{BackboneFamily, ModelConfig};
use pickle::{StorageDtype, TensorRef, Value};

/// safetensors metadata key under which our files store the [`ModelConfig`] as JSON.
pub const CONFIG_METADATA_KEY: &str = "ortrack.config";

/// One float32 tensor of a checkpoint, row-major (C-contiguous).
#[derive(Debug, Clone, PartialEq)]
pub struct WeightTensor {
    /// Dimensions, outermost first.
    pub shape: Vec<usize>,
    /// `shape.iter().product()` values, row-major.
    pub data: Vec<f32>,
}

/// Everything that can go wrong reading or writing weights.
#[derive(Debug, thiserror::Error)]
pub enum WeightsError {
    /// The file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// The file is not a checkpoint in any supported format.
    #[error("{path}: not a checkpoint: {reason}")]
    NotACheckpoint {
        /// The file.
        path: PathBuf,
        /// What was wrong with it.
        reason: String,
    },
    /// The checkpoint's pickle was refused or is malformed.
    #[error("{path}: {source}")]
    Pickle {
        /// The file.
        path: PathBuf,
        /// What the unpickler said.
        source: PickleError,
    },
    /// A tensor's storage is missing or too small in the archive.
    #[error("{path}: tensor `{key}`: {reason}")]
    BadTensor {
        /// The file.
        path: PathBuf,
        /// The tensor's state-dict key.
        key: String,
        /// What is wrong.
        reason: String,
    },
    /// A key the network needs is absent.
    #[error("{source_name}: missing weight `{key}` (expected shape {expected:?})")]
    MissingKey {
        /// Where the weights came from.
        source_name: String,
        /// The key.
        key: String,
        /// The shape the network expects.
        expected: Vec<usize>,
    },
    /// A key the network needs holds integers or booleans, not floats.
    #[error("{source_name}: weight `{key}` has dtype {dtype}, expected a floating-point tensor")]
    Dtype {
        /// Where the weights came from.
        source_name: String,
        /// The key.
        key: String,
        /// The dtype in the file.
        dtype: String,
    },
    /// A key has another shape than the network expects.
    #[error("{source_name}: weight `{key}` has shape {got:?}, expected {expected:?}")]
    Shape {
        /// Where the weights came from.
        source_name: String,
        /// The key.
        key: String,
        /// The shape the network expects.
        expected: Vec<usize>,
        /// The shape in the file.
        got: Vec<usize>,
    },
    /// The architecture could not be determined from the weights.
    #[error("{source_name}: cannot infer the model configuration: {reason}")]
    Config {
        /// Where the weights came from.
        source_name: String,
        /// Why.
        reason: String,
    },
}

/// A set of named float32 tensors with PyTorch key names, from a checkpoint file or
/// built in memory.
#[derive(Debug, Clone, Default)]
pub struct Weights {
    tensors: BTreeMap<String, WeightTensor>,
    /// The tensors of the file that are not floating-point (BatchNorm's
    /// `num_batches_tracked`, ...), by name, with their dtype: not loaded, but
    /// named as such when the network asks for one.
    skipped: BTreeMap<String, String>,
    config: Option<ModelConfig>,
    source: String,
}

impl Weights {
    /// Weights from in-memory tensors; `source` names them in error messages.
    pub fn from_tensors(
        source: impl Into<String>,
        tensors: impl IntoIterator<Item = (String, WeightTensor)>,
        config: Option<ModelConfig>,
    ) -> Self {
        Self {
            tensors: tensors.into_iter().collect(),
            skipped: BTreeMap::new(),
            config,
            source: source.into(),
        }
    }

    /// Loads a checkpoint: a PyTorch zip pickle (`.pth.tar` / `.pth`: `{'net': sd}`,
    /// `{'model': sd}` or a bare state dict), a safetensors file, or a ViT `.npz` in
    /// the AugReg / big_vision layout (read under timm's names, see [`npz`]). The format is
    /// recognised from the content, not the file name. A NaN or infinite weight and a
    /// negative BatchNorm running variance are refused ([`Weights::load_tensors`] reads
    /// data tensors without that check).
    pub fn load(path: impl AsRef<Path>) -> Result<Weights, WeightsError> {
        let path = path.as_ref();
        let w = Self::load_tensors(path)?;
        w.check_values(path)?;
        Ok(w)
    }

    /// Reads a checkpoint held in memory (the formats of [`Weights::load`], e.g. a
    /// model embedded with `include_bytes!`); `path` names it in error messages.
    pub fn from_bytes(path: impl AsRef<Path>, bytes: &[u8]) -> Result<Weights, WeightsError> {
        let path = path.as_ref();
        let w = Self::tensors_from_bytes(path, bytes)?;
        w.check_values(path)?;
        Ok(w)
    }

    /// Reads a file of named float tensors in the formats of [`Weights::load`]
    /// without the checks only network weights need (finite values, variances):
    /// for data such as `ortrack forward`'s inputs, which make their own.
    pub fn load_tensors(path: impl AsRef<Path>) -> Result<Weights, WeightsError> {
        let path = path.as_ref();
        let bytes = std::fs::read(path).map_err(|source| WeightsError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::tensors_from_bytes(path, &bytes)
    }

    /// The tensors of `bytes` in any supported format, unchecked.
    fn tensors_from_bytes(path: &Path, bytes: &[u8]) -> Result<Weights, WeightsError> {
        let w = if bytes.starts_with(b"PK\x03\x04") {
            if zip_is_npz(bytes) {
                npz::load_npz(path, bytes)?
            } else {
                load_torch_zip(path, bytes)?
            }
        } else if looks_like_safetensors(bytes) {
            load_safetensors(path, bytes)?
        } else if bytes.first() == Some(&0x80) {
            return Err(not_ckpt(
                path,
                "legacy (pre-1.6, non-zip) PyTorch serialization is not supported; re-save with torch.save(..., _use_new_zipfile_serialization=True)",
            ));
        } else {
            return Err(not_ckpt(
                path,
                "neither a PyTorch zip checkpoint nor a safetensors file",
            ));
        };
        tracing::debug!("loaded {} tensors from {}", w.tensors.len(), path.display());
        Ok(w)
    }

    /// Refuses a NaN or infinite weight and a negative BatchNorm running variance,
    /// naming the tensor and the value's index: the network would not fail on them
    /// but track with garbage (a NaN backbone feature becomes a constant score
    /// after the head's ReLUs, and a negative variance a NaN in the folded
    /// convolution).
    fn check_values(&self, path: &Path) -> Result<(), WeightsError> {
        for (key, t) in &self.tensors {
            let bad = |i: usize, reason: String| WeightsError::BadTensor {
                path: path.to_path_buf(),
                key: key.clone(),
                reason: format!("value {i} of {} {reason}", t.data.len()),
            };
            if let Some(i) = t.data.iter().position(|v| !v.is_finite()) {
                return Err(bad(i, format!("is {}: weights must be finite", t.data[i])));
            }
            if key.ends_with("running_var") {
                if let Some(i) = t.data.iter().position(|&v| v < 0.0) {
                    return Err(bad(
                        i,
                        format!("is {}: a running variance cannot be negative", t.data[i]),
                    ));
                }
            }
        }
        Ok(())
    }

    /// The tensor named `name`, if present.
    pub fn get(&self, name: &str) -> Option<&WeightTensor> {
        self.tensors.get(name)
    }

    /// The tensor named `name`, which must have shape `shape`; the error names the
    /// key and both shapes.
    pub fn require(&self, name: &str, shape: &[usize]) -> Result<&WeightTensor, WeightsError> {
        match self.tensors.get(name) {
            None if self.skipped.contains_key(name) => Err(WeightsError::Dtype {
                source_name: self.source.clone(),
                key: name.to_string(),
                dtype: self.skipped[name].clone(),
            }),
            None => Err(WeightsError::MissingKey {
                source_name: self.source.clone(),
                key: name.to_string(),
                expected: shape.to_vec(),
            }),
            Some(t) if t.shape != shape => Err(WeightsError::Shape {
                source_name: self.source.clone(),
                key: name.to_string(),
                expected: shape.to_vec(),
                got: t.shape.clone(),
            }),
            Some(t) => Ok(t),
        }
    }

    /// All tensor names, sorted.
    pub fn names(&self) -> impl Iterator<Item = &str> {
        self.tensors.keys().map(|s| s.as_str())
    }

    /// All tensors, sorted by name.
    pub fn iter(&self) -> impl Iterator<Item = (&str, &WeightTensor)> {
        self.tensors.iter().map(|(k, v)| (k.as_str(), v))
    }

    /// Number of tensors.
    pub fn len(&self) -> usize {
        self.tensors.len()
    }

    /// Whether there are no tensors.
    pub fn is_empty(&self) -> bool {
        self.tensors.is_empty()
    }

    /// Where the weights came from (a path, or the name given to [`Weights::from_tensors`]).
    pub fn source(&self) -> &str {
        &self.source
    }

    /// Adds or replaces a tensor.
    pub fn insert(&mut self, name: impl Into<String>, tensor: WeightTensor) {
        self.tensors.insert(name.into(), tensor);
    }

    /// Removes a tensor, returning it.
    pub fn remove(&mut self, name: &str) -> Option<WeightTensor> {
        self.tensors.remove(name)
    }

    /// The config stored in the file's metadata, if any (our own safetensors files).
    pub fn stored_config(&self) -> Option<&ModelConfig> {
        self.config.as_ref()
    }

    /// The architecture: from the safetensors metadata if present, else inferred from
    /// the keys and shapes.
    ///
    /// Inference: the family from the attention biases (EVA-02's `attn.q_bias` /
    /// `attn.v_bias`, else DeiT/ViT), embed dim and patch size from
    /// `patch_embed.proj.weight`, depth from the number of `blocks.{i}`, heads = embed
    /// dim / 64 (head width 64, as in every ViT-tiny / DeiT-tiny / EVA-02-tiny), MLP
    /// ratio from `mlp.fc1`, template / search sizes from the `pos_embed_z` /
    /// `pos_embed_x` token counts times the patch size, head channels from
    /// `box_head.conv1_ctr.0.weight`. Keys may carry the `backbone.` prefix (tracker
    /// checkpoints) or not (ImageNet backbones such as the DeiT or timm EVA-02 release,
    /// which have no `pos_embed_z/x` nor head: the family's paper crops and head width,
    /// 128 / 256 / 256 or 112 / 224 / 192, are assumed).
    ///
    /// Either way the config must pass [`ModelConfig::validate`], and the file must
    /// hold no block past its depth (a stored config of depth 2 over three blocks'
    /// weights would silently drop one).
    pub fn config(&self) -> Result<ModelConfig, WeightsError> {
        let err = |reason: String| WeightsError::Config {
            source_name: self.source.clone(),
            reason,
        };
        let cfg = match &self.config {
            Some(c) => c.clone(),
            None => self.infer_config()?,
        };
        cfg.validate().map_err(err)?;
        for prefix in ["backbone.", ""] {
            if let Some(&last) = self.block_indices(prefix).last() {
                if last >= cfg.depth {
                    return Err(err(format!(
                        "the file holds `{prefix}blocks.{last}.*` but the model has {} blocks",
                        cfg.depth
                    )));
                }
            }
        }
        Ok(cfg)
    }

    /// The indices `i` of the `{prefix}blocks.{i}.*` keys, sorted.
    fn block_indices(&self, prefix: &str) -> std::collections::BTreeSet<usize> {
        let block_prefix = format!("{prefix}blocks.");
        self.tensors
            .keys()
            .filter_map(|name| {
                let rest = name.strip_prefix(&block_prefix)?;
                rest.split('.').next()?.parse::<usize>().ok()
            })
            .collect()
    }

    /// [`Weights::config`] for a file without a stored config.
    fn infer_config(&self) -> Result<ModelConfig, WeightsError> {
        let err = |reason: String| WeightsError::Config {
            source_name: self.source.clone(),
            reason,
        };
        let prefix = if self
            .tensors
            .contains_key("backbone.patch_embed.proj.weight")
        {
            "backbone."
        } else if self.tensors.contains_key("patch_embed.proj.weight") {
            ""
        } else {
            return Err(err(
                "no `backbone.patch_embed.proj.weight` (nor `patch_embed.proj.weight`)".into(),
            ));
        };
        let pe = &self.tensors[&format!("{prefix}patch_embed.proj.weight")];
        let [embed_dim, 3, p1, p2] = pe.shape[..] else {
            return Err(err(format!(
                "`{prefix}patch_embed.proj.weight` has shape {:?}, expected [D, 3, P, P]",
                pe.shape
            )));
        };
        if p1 != p2 || p1 == 0 {
            return Err(err(format!("non-square patch {p1}x{p2}")));
        }
        let patch_size = p1;
        // The blocks are 0, 1, ..., depth - 1, each with keys: a gap (or one stray
        // key with a huge index) is an error, not a model of that many blocks.
        let blocks = self.block_indices(prefix);
        let depth = blocks.len();
        if depth == 0 {
            return Err(err(format!("no `{prefix}blocks.{{i}}.*` keys")));
        }
        if let Some(gap) = (0..depth).find(|i| !blocks.contains(i)) {
            return Err(err(format!(
                "`{prefix}blocks.{gap}.*` is missing but `{prefix}blocks.{}.*` is there: \
                 the blocks must be numbered 0, 1, 2, ... without a gap",
                blocks.last().unwrap_or(&0)
            )));
        }
        if embed_dim % 64 != 0 {
            return Err(err(format!(
                "embed dim {embed_dim} is not a multiple of the head width 64"
            )));
        }
        let num_heads = embed_dim / 64;
        let family = self.family(prefix).map_err(err)?;
        let fc1 = format!("{prefix}blocks.0.mlp.fc1.weight");
        let fc1_out = match self.tensors.get(&fc1) {
            Some(t) if t.shape.len() == 2 && t.shape[1] == embed_dim => t.shape[0],
            Some(t) => {
                return Err(err(format!(
                    "`{fc1}` has shape {:?}, expected [H, {embed_dim}]",
                    t.shape
                )))
            }
            None => return Err(err(format!("no `{fc1}`"))),
        };
        // ViT: fc1 has mlp_ratio x D outputs; EVA-02: two SwiGLU halves of
        // floor(mlp_ratio x D x 2 / 3) each.
        let mlp_ratio = match family {
            BackboneFamily::Vit if fc1_out % embed_dim == 0 => fc1_out / embed_dim,
            BackboneFamily::Eva if fc1_out % 2 == 0 => (1..=16)
                .find(|r| r * embed_dim * 2 / 3 == fc1_out / 2)
                .ok_or_else(|| {
                    err(format!(
                        "`{fc1}` has {fc1_out} outputs: not 2 x floor(r x {embed_dim} x 2 / 3) for an MLP ratio r"
                    ))
                })?,
            _ => {
                return Err(err(format!(
                    "`{fc1}` has {fc1_out} outputs, not a multiple of the embed dim {embed_dim}"
                )))
            }
        };
        let side = |key: &str, default: usize| -> Result<usize, WeightsError> {
            let name = format!("{prefix}{key}");
            match self.tensors.get(&name) {
                None => Ok(default),
                Some(t) => {
                    let n = match t.shape[..] {
                        [1, n, d] if d == embed_dim => n,
                        _ => {
                            return Err(err(format!(
                                "`{name}` has shape {:?}, expected [1, N, {embed_dim}]",
                                t.shape
                            )))
                        }
                    };
                    let s = (n as f64).sqrt().round() as usize;
                    if s * s != n {
                        return Err(err(format!("`{name}` has {n} tokens, not a square grid")));
                    }
                    Ok(s * patch_size)
                }
            }
        };
        // ImageNet backbones have no pos_embed_z/x nor head: the paper's crops and
        // head width for the family.
        let paper = match family {
            BackboneFamily::Vit => ModelConfig::ortrack_deit(),
            BackboneFamily::Eva => ModelConfig::ortrack_eva(),
        };
        let template_size = side("pos_embed_z", paper.template_size)?;
        let search_size = side("pos_embed_x", paper.search_size)?;
        let head_channels = match self.tensors.get("box_head.conv1_ctr.0.weight") {
            None => paper.head_channels,
            Some(t) => match t.shape[..] {
                [c, d, 3, 3] if d == embed_dim => c,
                _ => {
                    return Err(err(format!(
                    "`box_head.conv1_ctr.0.weight` has shape {:?}, expected [C, {embed_dim}, 3, 3]",
                    t.shape
                )))
                }
            },
        };
        Ok(ModelConfig {
            family,
            embed_dim,
            depth,
            num_heads,
            mlp_ratio,
            patch_size,
            template_size,
            search_size,
            head_channels,
        })
    }

    /// The block family from the keys: EVA-02 has `attn.q_bias` / `attn.v_bias` and no
    /// `attn.qkv.bias` nor final `norm`; a file with keys of both is refused, naming
    /// one key of each.
    fn family(&self, prefix: &str) -> Result<BackboneFamily, String> {
        let find = |suffixes: &[&str], top: &[&str]| -> Option<String> {
            let blocks = format!("{prefix}blocks.");
            self.tensors
                .keys()
                .find(|k| {
                    k.strip_prefix(&blocks)
                        .and_then(|r| r.split_once('.'))
                        .is_some_and(|(_, rest)| suffixes.contains(&rest))
                        || top.iter().any(|t| k.as_str() == format!("{prefix}{t}"))
                })
                .cloned()
        };
        let eva = find(&["attn.q_bias", "attn.v_bias"], &[]);
        let vit = find(&["attn.qkv.bias"], &["norm.weight", "norm.bias"]);
        match (eva, vit) {
            (Some(e), Some(v)) => Err(format!(
                "mixes EVA-02 keys (`{e}`) with DeiT/ViT keys (`{v}`): one checkpoint holds one backbone family"
            )),
            (Some(_), None) => Ok(BackboneFamily::Eva),
            (None, _) => Ok(BackboneFamily::Vit),
        }
    }

    /// Writes all tensors to a safetensors file (atomically: temporary file in the same
    /// directory, then rename), with `config` as JSON in the metadata under
    /// [`CONFIG_METADATA_KEY`].
    pub fn save_safetensors(
        &self,
        path: impl AsRef<Path>,
        config: Option<&ModelConfig>,
    ) -> Result<(), WeightsError> {
        let path = path.as_ref();
        let bytes =
            self.to_safetensors_bytes(config)
                .map_err(|reason| WeightsError::NotACheckpoint {
                    path: path.to_path_buf(),
                    reason,
                })?;
        write_atomic(path, &bytes)
    }

    /// The safetensors serialisation of [`Weights::save_safetensors`].
    fn to_safetensors_bytes(&self, config: Option<&ModelConfig>) -> Result<Vec<u8>, String> {
        let raw: Vec<(&str, Vec<u8>, &[usize])> = self
            .tensors
            .iter()
            .map(|(k, t)| {
                let mut b = Vec::with_capacity(t.data.len() * 4);
                for v in &t.data {
                    b.extend_from_slice(&v.to_le_bytes());
                }
                (k.as_str(), b, t.shape.as_slice())
            })
            .collect();
        let views = raw
            .iter()
            .map(|(k, b, s)| {
                safetensors::tensor::TensorView::new(safetensors::Dtype::F32, s.to_vec(), b)
                    .map(|v| (*k, v))
                    .map_err(|e| format!("tensor `{k}`: {e}"))
            })
            .collect::<Result<Vec<_>, _>>()?;
        let meta = match config {
            Some(c) => {
                let mut m = HashMap::new();
                m.insert(
                    CONFIG_METADATA_KEY.to_string(),
                    serde_json::to_string(c).map_err(|e| e.to_string())?,
                );
                Some(m)
            }
            None => None,
        };
        safetensors::tensor::serialize(views, meta).map_err(|e| e.to_string())
    }
}

/// Writes `bytes` to `path` through a temporary file in the same directory and a rename.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), WeightsError> {
    crate::files::write_atomic(path, bytes).map_err(|source| WeightsError::Io {
        path: path.to_path_buf(),
        source,
    })
}

fn not_ckpt(path: &Path, reason: impl Into<String>) -> WeightsError {
    WeightsError::NotACheckpoint {
        path: path.to_path_buf(),
        reason: reason.into(),
    }
}

fn looks_like_safetensors(bytes: &[u8]) -> bool {
    bytes.len() >= 9 && bytes[8] == b'{'
}

fn load_safetensors(path: &Path, bytes: &[u8]) -> Result<Weights, WeightsError> {
    let st = safetensors::SafeTensors::deserialize(bytes)
        .map_err(|e| not_ckpt(path, format!("invalid safetensors: {e}")))?;
    let (_, meta) = safetensors::SafeTensors::read_metadata(bytes)
        .map_err(|e| not_ckpt(path, format!("invalid safetensors: {e}")))?;
    let config = match meta
        .metadata()
        .as_ref()
        .and_then(|m| m.get(CONFIG_METADATA_KEY))
    {
        None => None,
        Some(js) => Some(serde_json::from_str::<ModelConfig>(js).map_err(|e| {
            not_ckpt(
                path,
                format!("metadata `{CONFIG_METADATA_KEY}` is not a model config: {e}"),
            )
        })?),
    };
    let (mut tensors, mut skipped) = (BTreeMap::new(), BTreeMap::new());
    for (name, view) in st.tensors() {
        let d = view.data();
        let data: Vec<f32> = match view.dtype() {
            safetensors::Dtype::F32 => d
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect(),
            safetensors::Dtype::F64 => d
                .chunks_exact(8)
                .map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes")) as f32)
                .collect(),
            safetensors::Dtype::F16 => d
                .chunks_exact(2)
                .map(|c| half::f16::from_le_bytes([c[0], c[1]]).to_f32())
                .collect(),
            safetensors::Dtype::BF16 => d
                .chunks_exact(2)
                .map(|c| half::bf16::from_le_bytes([c[0], c[1]]).to_f32())
                .collect(),
            other => {
                tracing::debug!(
                    "{}: skipping non-float tensor `{name}` ({other:?})",
                    path.display()
                );
                skipped.insert(name.to_string(), format!("{other:?}"));
                continue;
            }
        };
        tensors.insert(
            name.to_string(),
            WeightTensor {
                shape: view.shape().to_vec(),
                data,
            },
        );
    }
    Ok(Weights {
        tensors,
        skipped,
        config,
        source: path.display().to_string(),
    })
}

/// Whether a zip archive holds `.npy` arrays and no PyTorch pickle.
fn zip_is_npz(bytes: &[u8]) -> bool {
    zip::ZipArchive::new(std::io::Cursor::new(bytes)).is_ok_and(|z| {
        let names: Vec<String> = z
            .file_names()
            .filter_map(|n| n.ok().map(|n| n.into_owned()))
            .collect();
        npz::is_npz(names.iter().map(String::as_str))
    })
}

fn load_torch_zip(path: &Path, bytes: &[u8]) -> Result<Weights, WeightsError> {
    let mut zip = zip::ZipArchive::new(std::io::Cursor::new(bytes))
        .map_err(|e| not_ckpt(path, format!("damaged zip archive (truncated file?): {e}")))?;
    let pkl_name = zip
        .file_names()
        .filter_map(|n| n.ok().map(|n| n.into_owned()))
        .find(|n| n == "data.pkl" || n.ends_with("/data.pkl"))
        .ok_or_else(|| {
            not_ckpt(
                path,
                "zip archive without `data.pkl`: not a PyTorch checkpoint",
            )
        })?;
    let prefix = pkl_name.strip_suffix("data.pkl").unwrap_or("").to_string();
    let read_entry = |zip: &mut zip::ZipArchive<std::io::Cursor<&[u8]>>,
                      name: &str|
     -> Result<Option<Vec<u8>>, WeightsError> {
        let mut f = match zip.by_name(name) {
            Ok(f) => f,
            Err(zip::result::ZipError::FileNotFound) => return Ok(None),
            Err(e) => return Err(not_ckpt(path, format!("zip entry `{name}`: {e}"))),
        };
        // The size in the entry's header is a hint, not a promise: cap it by
        // what the archive could hold, so a forged header cannot reserve memory.
        let hint = f.size().min(bytes.len() as u64) as usize;
        let mut buf = Vec::with_capacity(hint);
        f.read_to_end(&mut buf)
            .map_err(|e| not_ckpt(path, format!("zip entry `{name}`: {e}")))?;
        Ok(Some(buf))
    };
    if let Some(bo) = read_entry(&mut zip, &format!("{prefix}byteorder"))? {
        if bo.trim_ascii() != b"little" {
            return Err(not_ckpt(path, "big-endian checkpoints are not supported"));
        }
    }
    let pkl = read_entry(&mut zip, &pkl_name)?.expect("listed above");
    let root = pickle::unpickle(&pkl).map_err(|source| WeightsError::Pickle {
        path: path.to_path_buf(),
        source,
    })?;
    let sd = find_state_dict(&root).ok_or_else(|| {
        not_ckpt(
            path,
            format!(
                "no state dict found (expected {{'net': state_dict}}, {{'model': state_dict}} or a bare state dict); top-level keys: {:?}",
                dict_keys(&root)
            ),
        )
    })?;
    let mut storages: HashMap<String, Vec<u8>> = HashMap::new();
    let (mut tensors, mut skipped) = (BTreeMap::new(), BTreeMap::new());
    for (k, v) in sd {
        let Value::Str(name) = k else { continue };
        let Value::Tensor(t) = v else {
            tracing::debug!("{}: skipping non-tensor entry `{name}`", path.display());
            continue;
        };
        if !t.dtype.is_float() {
            tracing::debug!(
                "{}: skipping non-float tensor `{name}` ({:?})",
                path.display(),
                t.dtype
            );
            skipped.insert(name.clone(), format!("{:?}", t.dtype));
            continue;
        }
        if !storages.contains_key(&t.key) {
            let entry = format!("{prefix}data/{}", t.key);
            let buf = read_entry(&mut zip, &entry)?.ok_or_else(|| WeightsError::BadTensor {
                path: path.to_path_buf(),
                key: name.clone(),
                reason: format!("storage `{entry}` missing from the archive"),
            })?;
            storages.insert(t.key.clone(), buf);
        }
        let data = gather(&storages[&t.key], t).map_err(|reason| WeightsError::BadTensor {
            path: path.to_path_buf(),
            key: name.clone(),
            reason,
        })?;
        tensors.insert(
            name.clone(),
            WeightTensor {
                shape: t.shape.clone(),
                data,
            },
        );
    }
    Ok(Weights {
        tensors,
        skipped,
        config: None,
        source: path.display().to_string(),
    })
}

fn dict_keys(v: &Value) -> Vec<String> {
    match v {
        Value::Dict(d) => d
            .iter()
            .map(|(k, _)| match k {
                Value::Str(s) => s.clone(),
                other => format!("{other:?}"),
            })
            .collect(),
        _ => Vec::new(),
    }
}

fn is_state_dict(d: &[(Value, Value)]) -> bool {
    !d.is_empty()
        && d.iter().any(|(_, v)| matches!(v, Value::Tensor(_)))
        && d.iter().all(|(k, _)| matches!(k, Value::Str(_)))
}

fn find_state_dict(root: &Value) -> Option<&[(Value, Value)]> {
    let Value::Dict(d) = root else { return None };
    // The tracker's `net`, then timm's wrappers in the order its EVA-02 filter
    // unwraps them (`model_ema`, `model`, `module`, `state_dict`).
    for key in ["net", "model_ema", "model", "module", "state_dict"] {
        if let Some((_, Value::Dict(sd))) = d
            .iter()
            .find(|(k, _)| matches!(k, Value::Str(s) if s == key))
        {
            if is_state_dict(sd) {
                return Some(sd);
            }
        }
    }
    is_state_dict(d).then_some(d.as_slice())
}

/// Copies the (possibly strided) view `t` out of its raw little-endian storage as f32.
fn gather(storage: &[u8], t: &TensorRef) -> Result<Vec<f32>, String> {
    let es = t.dtype.size();
    if t.stride.len() != t.shape.len() {
        return Err(format!(
            "shape {:?} and stride {:?} have different ranks",
            t.shape, t.stride
        ));
    }
    let overflow = || format!("view of shape {:?} overflows the address space", t.shape);
    let numel = t
        .shape
        .iter()
        .try_fold(1usize, |a, &n| a.checked_mul(n))
        .ok_or_else(overflow)?;
    if numel == 0 {
        return Ok(Vec::new());
    }
    // The last byte the view reads, with every step checked: the shape and
    // strides come from the (untrusted) pickle.
    let needed = t
        .shape
        .iter()
        .zip(&t.stride)
        .try_fold(t.offset, |acc, (&n, &s)| {
            (n - 1).checked_mul(s)?.checked_add(acc)
        })
        .and_then(|max_index| max_index.checked_add(1)?.checked_mul(es))
        .ok_or_else(overflow)?;
    if needed > storage.len() {
        return Err(format!(
            "view needs {needed} bytes of storage `{}`, which has {} (truncated archive?)",
            t.key,
            storage.len()
        ));
    }
    // A view may repeat storage elements (stride 0), but not into an output
    // far larger than anything its storage could describe.
    if numel > (storage.len() / es).max(1 << 20) {
        return Err(format!(
            "view of shape {:?} has {numel} elements but storage `{}` only {}",
            t.shape,
            t.key,
            storage.len() / es
        ));
    }
    let read = |i: usize| -> f32 {
        let b = &storage[i * es..(i + 1) * es];
        match t.dtype {
            StorageDtype::F32 => f32::from_le_bytes([b[0], b[1], b[2], b[3]]),
            StorageDtype::F64 => f64::from_le_bytes(b.try_into().expect("8 bytes")) as f32,
            StorageDtype::F16 => half::f16::from_le_bytes([b[0], b[1]]).to_f32(),
            StorageDtype::BF16 => half::bf16::from_le_bytes([b[0], b[1]]).to_f32(),
            _ => unreachable!("only float storages are gathered"),
        }
    };
    let mut out = Vec::with_capacity(numel);
    let rank = t.shape.len();
    let mut idx = vec![0usize; rank];
    for _ in 0..numel {
        let lin = t.offset + idx.iter().zip(&t.stride).map(|(i, s)| i * s).sum::<usize>();
        out.push(read(lin));
        for d in (0..rank).rev() {
            idx[d] += 1;
            if idx[d] < t.shape[d] {
                break;
            }
            idx[d] = 0;
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gather_follows_strides() {
        // storage 0..6 as f32, view of shape [3, 2] with strides [1, 3] (a transpose).
        let storage: Vec<u8> = (0..6).flat_map(|i| (i as f32).to_le_bytes()).collect();
        let t = TensorRef {
            key: "0".into(),
            dtype: StorageDtype::F32,
            offset: 0,
            shape: vec![3, 2],
            stride: vec![1, 3],
        };
        assert_eq!(gather(&storage, &t).unwrap(), vec![0., 3., 1., 4., 2., 5.]);
        let short = TensorRef { offset: 1, ..t };
        assert!(gather(&storage, &short).is_err());
    }

    #[test]
    fn require_names_key_and_shapes() {
        let w = Weights::from_tensors(
            "mem",
            [(
                "a".to_string(),
                WeightTensor {
                    shape: vec![2, 3],
                    data: vec![0.0; 6],
                },
            )],
            None,
        );
        assert!(w.require("a", &[2, 3]).is_ok());
        let e = w.require("a", &[3, 2]).unwrap_err().to_string();
        assert!(
            e.contains("`a`") && e.contains("[2, 3]") && e.contains("[3, 2]"),
            "{e}"
        );
        let e = w.require("b", &[1]).unwrap_err().to_string();
        assert!(e.contains("missing weight `b`"), "{e}");
    }

    /// The bundled demo model re-read from safetensors bytes after `edit`, with
    /// its stored config or without one.
    fn demo_reloaded(
        edit: impl FnOnce(&mut Weights),
        config: Option<&ModelConfig>,
    ) -> Result<Weights, WeightsError> {
        let mut w = crate::bundled::weights().unwrap();
        edit(&mut w);
        let bytes = w.to_safetensors_bytes(config).unwrap();
        Weights::from_bytes("edited.safetensors", &bytes)
    }

    #[test]
    fn non_finite_weights_and_negative_variances_are_refused_at_load() {
        let key = "backbone.blocks.0.attn.qkv.weight";
        for (v, want) in [(f32::NAN, "is NaN"), (f32::NEG_INFINITY, "is -inf")] {
            let e = demo_reloaded(|w| w.tensors.get_mut(key).unwrap().data[5] = v, None)
                .unwrap_err()
                .to_string();
            assert!(
                e.contains("edited.safetensors")
                    && e.contains(key)
                    && e.contains("value 5 of")
                    && e.contains(want),
                "{e}"
            );
        }
        let var = "box_head.conv1_ctr.1.running_var";
        let e = demo_reloaded(|w| w.tensors.get_mut(var).unwrap().data[0] = -1.0, None)
            .unwrap_err()
            .to_string();
        assert!(e.contains(var) && e.contains("cannot be negative"), "{e}");
        // Untouched, the model loads.
        demo_reloaded(|_| {}, None).unwrap();
    }

    #[test]
    fn a_weight_stored_as_integers_is_named_with_its_dtype() {
        let mut w = crate::bundled::weights().unwrap();
        let key = "backbone.blocks.0.attn.proj.bias";
        let n = w.remove(key).unwrap().data.len();
        let mut st = w.to_safetensors_bytes(None).unwrap();
        // Re-serialise with the bias as I64 zeros beside the float tensors.
        let ints = vec![0u8; 8 * n];
        let view =
            safetensors::tensor::TensorView::new(safetensors::Dtype::I64, vec![n], &ints).unwrap();
        let floats = safetensors::SafeTensors::deserialize(&st).unwrap();
        let mut views: Vec<(String, safetensors::tensor::TensorView<'_>)> = floats
            .tensors()
            .into_iter()
            .map(|(k, v)| (k.to_string(), v))
            .collect();
        views.push((key.to_string(), view));
        st = safetensors::tensor::serialize(views, None).unwrap();
        let w = Weights::from_bytes("ints.safetensors", &st).unwrap();
        let e = w.require(key, &[n]).unwrap_err().to_string();
        assert!(
            e.contains(key) && e.contains("dtype I64") && e.contains("floating-point"),
            "{e}"
        );
    }

    #[test]
    fn the_depth_comes_from_the_blocks_present_and_is_checked() {
        let demo = crate::bundled::weights().unwrap().config().unwrap();
        let stray = |w: &mut Weights| {
            w.insert(
                "backbone.blocks.1000000000.foo",
                WeightTensor {
                    shape: vec![1],
                    data: vec![0.0],
                },
            )
        };
        // Inferred: a stray key far past the blocks is a gap, not a deep model.
        let e = demo_reloaded(stray, None)
            .unwrap()
            .config()
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("blocks.") && e.contains("is missing") && e.contains("blocks.1000000000.*"),
            "{e}"
        );
        // Stored: the config must cover every block in the file, and be valid.
        let e = demo_reloaded(stray, Some(&demo))
            .unwrap()
            .config()
            .unwrap_err()
            .to_string();
        assert!(e.contains("holds `backbone.blocks.1000000000.*`"), "{e}");
        let shallow = ModelConfig {
            depth: demo.depth - 1,
            ..demo.clone()
        };
        let e = demo_reloaded(|_| {}, Some(&shallow))
            .unwrap()
            .config()
            .unwrap_err()
            .to_string();
        assert!(
            e.contains(&format!("but the model has {} blocks", demo.depth - 1)),
            "{e}"
        );
        for (bad, want) in [
            (
                ModelConfig {
                    depth: 1_000_000_000,
                    ..demo.clone()
                },
                "depth is 1000000000",
            ),
            (
                ModelConfig {
                    patch_size: 0,
                    ..demo.clone()
                },
                "patch_size is 0",
            ),
        ] {
            let e = demo_reloaded(|_| {}, Some(&bad))
                .unwrap()
                .config()
                .unwrap_err()
                .to_string();
            assert!(e.contains("edited.safetensors") && e.contains(want), "{e}");
        }
        assert_eq!(demo_reloaded(|_| {}, None).unwrap().config().unwrap(), demo);
    }
}
