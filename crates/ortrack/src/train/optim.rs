//! AdamW with parameter groups, global-norm gradient clipping and the step
//! learning-rate schedule of the reference trainer (docs/spec.md, section 5, optimisation).
//!
//! `candle_nn::AdamW` has neither parameter groups nor a way to save its moments,
//! both of which training needs (the backbone learns at 0.1x the rate, and
//! `--resume` must continue with the same moments), so this is a small optimiser
//! of our own with PyTorch's `torch.optim.AdamW` semantics:
//!
//! ```text
//! p <- p * (1 - lr * wd)                      (decoupled weight decay)
//! m <- b1 m + (1 - b1) g,  v <- b2 v + (1 - b2) g^2
//! p <- p - lr / (1 - b1^t) * m / (sqrt(v) / sqrt(1 - b2^t) + eps)
//! ```
//!
//! As in PyTorch a parameter without a gradient in a step is left untouched (no
//! decay, no moment update), and each parameter counts its own steps.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use candle_core::backprop::GradStore;
use candle_core::{DType, Device, Tensor, Var};

/// Errors of the optimiser.
#[derive(Debug, thiserror::Error)]
pub enum OptimError {
    /// A tensor operation failed.
    #[error("optimiser: {context}: {source}")]
    Candle {
        /// What was being done.
        context: String,
        /// The underlying error.
        #[source]
        source: candle_core::Error,
    },
    /// The saved state does not fit the parameters.
    #[error("optimiser state {path}: {message}")]
    State {
        /// The state file.
        path: String,
        /// What is wrong.
        message: String,
    },
}

trait Ctx<T> {
    fn ctx(self, context: impl FnOnce() -> String) -> Result<T, OptimError>;
}

impl<T> Ctx<T> for candle_core::Result<T> {
    fn ctx(self, context: impl FnOnce() -> String) -> Result<T, OptimError> {
        self.map_err(|source| OptimError::Candle {
            context: context(),
            source,
        })
    }
}

/// Hyper-parameters of AdamW.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AdamWConfig {
    /// First-moment decay (0.9).
    pub beta1: f64,
    /// Second-moment decay (0.999).
    pub beta2: f64,
    /// Denominator epsilon (1e-8).
    pub eps: f64,
    /// Decoupled weight decay (`TRAIN.WEIGHT_DECAY`, 1e-4).
    pub weight_decay: f64,
}

impl Default for AdamWConfig {
    fn default() -> Self {
        Self {
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            weight_decay: 1e-4,
        }
    }
}

/// A set of parameters sharing a learning-rate multiplier.
#[derive(Debug, Clone)]
pub struct ParamGroup {
    /// Name of the group, for logs (`head`, `backbone`).
    pub name: String,
    /// Learning rate of the group = base learning rate x this.
    pub lr_multiplier: f64,
    /// The parameters, by their PyTorch key names.
    pub params: Vec<(String, Var)>,
}

/// The two parameter groups of OSTrack's `get_optimizer`: everything whose name
/// contains `backbone` at `backbone_multiplier` x the rate, the rest at 1x.
///
/// BatchNorm running statistics (`running_mean`, `running_var`,
/// `num_batches_tracked`) are buffers, not parameters, and are left out.
pub fn backbone_head_groups(
    params: impl IntoIterator<Item = (String, Var)>,
    backbone_multiplier: f64,
) -> Vec<ParamGroup> {
    let mut all: Vec<(String, Var)> = params.into_iter().filter(|(n, _)| !is_buffer(n)).collect();
    all.sort_by(|a, b| a.0.cmp(&b.0));
    let (backbone, head): (Vec<_>, Vec<_>) =
        all.into_iter().partition(|(n, _)| n.contains("backbone"));
    vec![
        ParamGroup {
            name: "head".into(),
            lr_multiplier: 1.0,
            params: head,
        },
        ParamGroup {
            name: "backbone".into(),
            lr_multiplier: backbone_multiplier,
            params: backbone,
        },
    ]
}

/// Whether a state-dict key names a buffer rather than a trainable parameter.
pub fn is_buffer(name: &str) -> bool {
    name.ends_with("running_mean")
        || name.ends_with("running_var")
        || name.ends_with("num_batches_tracked")
}

struct Moments {
    m: Tensor,
    v: Tensor,
    step: u64,
}

/// AdamW over parameter groups (see the module documentation).
pub struct AdamW {
    config: AdamWConfig,
    groups: Vec<ParamGroup>,
    base_lr: f64,
    state: HashMap<String, Moments>,
}

/// What one optimiser step saw.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepReport {
    /// Global L2 norm of the gradients before clipping.
    pub grad_norm: f64,
    /// Number of parameters that had a gradient and were updated.
    pub updated: usize,
}

impl AdamW {
    /// A fresh optimiser at base learning rate `lr`.
    pub fn new(groups: Vec<ParamGroup>, lr: f64, config: AdamWConfig) -> Self {
        Self {
            config,
            groups,
            base_lr: lr,
            state: HashMap::new(),
        }
    }

    /// The base learning rate (the head's).
    pub fn learning_rate(&self) -> f64 {
        self.base_lr
    }

    /// Sets the base learning rate; every group keeps its multiplier.
    pub fn set_learning_rate(&mut self, lr: f64) {
        self.base_lr = lr;
    }

    /// The parameter groups.
    pub fn groups(&self) -> &[ParamGroup] {
        &self.groups
    }

    /// Clips the gradients to global norm `max_norm` (if `Some`) as
    /// `torch.nn.utils.clip_grad_norm_` does (`coef = max_norm / (norm + 1e-6)`,
    /// applied when below 1), then applies one AdamW update.
    pub fn step(
        &mut self,
        grads: &GradStore,
        max_norm: Option<f64>,
    ) -> Result<StepReport, OptimError> {
        let mut present: Vec<(usize, usize, Tensor)> = Vec::new();
        let mut sq = 0f64;
        for (gi, group) in self.groups.iter().enumerate() {
            for (pi, (name, var)) in group.params.iter().enumerate() {
                if let Some(g) = grads.get(var.as_tensor()) {
                    let n = g
                        .to_dtype(DType::F64)
                        .and_then(|g| g.sqr()?.sum_all()?.to_scalar::<f64>())
                        .ctx(|| format!("gradient norm of {name}"))?;
                    sq += n;
                    // candle leaves a leaf variable's gradient attached to the
                    // graph that computed it (backprop detaches only interior
                    // nodes' gradients). Moments derived from it would chain every
                    // step's forward graph to the next: memory grew ~100 MB per
                    // step on the demo config until the OOM killer stopped it.
                    present.push((gi, pi, g.detach()));
                }
            }
        }
        let grad_norm = sq.sqrt();
        let clip = match max_norm {
            Some(max) => {
                let coef = max / (grad_norm + 1e-6);
                (coef < 1.0).then_some(coef)
            }
            None => None,
        };
        let c = self.config;
        for (gi, pi, g) in &present {
            let group = &self.groups[*gi];
            let lr = self.base_lr * group.lr_multiplier;
            let (name, var) = &group.params[*pi];
            let ctx = || format!("AdamW update of {name}");
            let g = match clip {
                Some(coef) => (g * coef).ctx(ctx)?,
                None => g.clone(),
            };
            let entry = match self.state.remove(name) {
                Some(e) => e,
                None => Moments {
                    m: var.zeros_like().ctx(ctx)?,
                    v: var.zeros_like().ctx(ctx)?,
                    step: 0,
                },
            };
            let step = entry.step + 1;
            let m = ((&entry.m * c.beta1).ctx(ctx)? + (&g * (1.0 - c.beta1)).ctx(ctx)?).ctx(ctx)?;
            let v = ((&entry.v * c.beta2).ctx(ctx)?
                + (g.sqr().ctx(ctx)? * (1.0 - c.beta2)).ctx(ctx)?)
            .ctx(ctx)?;
            let bc1 = 1.0 - c.beta1.powi(step as i32);
            let bc2 = 1.0 - c.beta2.powi(step as i32);
            let decayed = (var.as_tensor() * (1.0 - lr * c.weight_decay)).ctx(ctx)?;
            let denom = ((v.sqrt().ctx(ctx)? / bc2.sqrt()).ctx(ctx)? + c.eps).ctx(ctx)?;
            let update = ((&m / &denom).ctx(ctx)? * (lr / bc1)).ctx(ctx)?;
            let new = (decayed - update).ctx(ctx)?;
            var.set(&new).ctx(ctx)?;
            self.state.insert(name.clone(), Moments { m, v, step });
        }
        Ok(StepReport {
            grad_norm,
            updated: present.len(),
        })
    }

    /// The moments as named tensors (`exp_avg.<param>`, `exp_avg_sq.<param>`) and
    /// metadata (base learning rate, per-parameter step counts as JSON).
    pub fn state_tensors(&self) -> (Vec<(String, Tensor)>, HashMap<String, String>) {
        let mut tensors = Vec::new();
        let mut steps = BTreeMap::new();
        let mut names: Vec<&String> = self.state.keys().collect();
        names.sort();
        for n in names {
            let s = &self.state[n];
            tensors.push((format!("exp_avg.{n}"), s.m.clone()));
            tensors.push((format!("exp_avg_sq.{n}"), s.v.clone()));
            steps.insert(n.clone(), s.step);
        }
        let mut meta = HashMap::new();
        meta.insert("base_lr".to_string(), format!("{:e}", self.base_lr));
        meta.insert(
            "steps".to_string(),
            serde_json::to_string(&steps).expect("a map of integers serialises"),
        );
        (tensors, meta)
    }

    /// Writes the state to a safetensors file (through a temporary file and a rename).
    pub fn save(&self, path: &Path) -> Result<(), OptimError> {
        let (tensors, meta) = self.state_tensors();
        let cpu: Vec<(String, Tensor)> = tensors
            .into_iter()
            .map(|(n, t)| t.to_device(&Device::Cpu).map(|t| (n, t)))
            .collect::<candle_core::Result<_>>()
            .ctx(|| "copying the optimiser state to the CPU".into())?;
        crate::train::checkpoint::write_safetensors(path, &cpu, meta).map_err(|e| {
            OptimError::State {
                path: path.display().to_string(),
                message: e.to_string(),
            }
        })
    }

    /// Restores the state written by [`AdamW::save`]; every saved parameter must
    /// exist in the groups with the same shape.
    pub fn load(&mut self, path: &Path) -> Result<(), OptimError> {
        let err = |message: String| OptimError::State {
            path: path.display().to_string(),
            message,
        };
        let bytes = std::fs::read(path).map_err(|e| err(e.to_string()))?;
        let (_, st_meta) =
            safetensors::SafeTensors::read_metadata(&bytes).map_err(|e| err(e.to_string()))?;
        let meta = st_meta.metadata().clone().unwrap_or_default();
        let steps: BTreeMap<String, u64> = meta
            .get("steps")
            .ok_or_else(|| err("metadata has no `steps`".into()))
            .and_then(|s| serde_json::from_str(s).map_err(|e| err(format!("`steps`: {e}"))))?;
        let base_lr: f64 = meta
            .get("base_lr")
            .ok_or_else(|| err("metadata has no `base_lr`".into()))?
            .parse()
            .map_err(|e| err(format!("`base_lr`: {e}")))?;
        let mut by_name: HashMap<&str, &Var> = HashMap::new();
        for g in &self.groups {
            for (n, v) in &g.params {
                by_name.insert(n, v);
            }
        }
        let device = self
            .groups
            .iter()
            .flat_map(|g| g.params.first())
            .map(|(_, v)| v.device().clone())
            .next()
            .unwrap_or(Device::Cpu);
        let tensors = candle_core::safetensors::load_buffer(&bytes, &device)
            .ctx(|| format!("reading {}", path.display()))?;
        let mut state = HashMap::new();
        for (name, step) in steps {
            let var = by_name
                .get(name.as_str())
                .ok_or_else(|| err(format!("parameter `{name}` is not in the model")))?;
            let get = |prefix: &str| -> Result<Tensor, OptimError> {
                let key = format!("{prefix}.{name}");
                let t = tensors
                    .get(&key)
                    .ok_or_else(|| err(format!("missing `{key}`")))?;
                if t.dims() != var.dims() {
                    return Err(err(format!(
                        "`{key}` has shape {:?}, the parameter {:?}",
                        t.dims(),
                        var.dims()
                    )));
                }
                t.to_dtype(var.dtype()).ctx(|| key.clone())
            };
            state.insert(
                name.clone(),
                Moments {
                    m: get("exp_avg")?,
                    v: get("exp_avg_sq")?,
                    step,
                },
            );
        }
        self.state = state;
        self.base_lr = base_lr;
        Ok(())
    }
}

/// The step schedule (`TRAIN.SCHEDULER.TYPE: step`): the learning rate is
/// multiplied by `decay_rate` after every `drop_epoch` epochs (PyTorch `StepLR`
/// stepped once per epoch).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepDecay {
    /// Base learning rate (`TRAIN.LR`).
    pub base_lr: f64,
    /// Epochs between drops (`TRAIN.LR_DROP_EPOCH`, 240).
    pub drop_epoch: usize,
    /// Factor at each drop (`TRAIN.SCHEDULER.DECAY_RATE`, 0.1).
    pub decay_rate: f64,
}

impl StepDecay {
    /// Learning rate during 1-based `epoch`.
    pub fn lr_at(&self, epoch: usize) -> f64 {
        let drops = epoch.saturating_sub(1) / self.drop_epoch.max(1);
        self.base_lr * self.decay_rate.powi(drops as i32)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn moments_hold_no_autograd_graph() {
        // y = sum(w * w): w's gradient (grad * w) is computed from w, so candle
        // returns it attached to the forward graph.
        let w = var(&[1.0, -2.0, 0.5]);
        let y = (w.as_tensor() * w.as_tensor()).unwrap().sum_all().unwrap();
        let grads = y.backward().unwrap();
        assert!(grads.get(w.as_tensor()).unwrap().track_op());
        let mut opt = AdamW::new(
            vec![ParamGroup {
                name: "all".into(),
                lr_multiplier: 1.0,
                params: vec![("w".into(), w.clone())],
            }],
            1e-3,
            AdamWConfig::default(),
        );
        opt.step(&grads, Some(0.1)).unwrap();
        let m = &opt.state["w"];
        assert!(!m.m.track_op() && !m.v.track_op());
    }

    fn var(v: &[f32]) -> Var {
        Var::new(v, &Device::Cpu).unwrap()
    }

    fn vals(v: &Var) -> Vec<f32> {
        v.as_tensor().to_vec1().unwrap()
    }

    /// PyTorch AdamW written out in f64 for one scalar parameter.
    fn reference(p0: f64, grads: &[f64], lr: f64, wd: f64) -> f64 {
        let (b1, b2, eps) = (0.9f64, 0.999f64, 1e-8);
        let (mut p, mut m, mut v) = (p0, 0.0, 0.0);
        for (t, g) in grads.iter().enumerate() {
            let t = (t + 1) as i32;
            p *= 1.0 - lr * wd;
            m = b1 * m + (1.0 - b1) * g;
            v = b2 * v + (1.0 - b2) * g * g;
            let denom = (v.sqrt() / (1.0 - b2.powi(t)).sqrt()) + eps;
            p -= lr / (1.0 - b1.powi(t)) * m / denom;
        }
        p
    }

    #[test]
    fn adamw_follows_pytorch_and_scales_the_backbone_rate() {
        let head = var(&[0.5]);
        let backbone = var(&[-0.25]);
        let groups = backbone_head_groups(
            [
                ("box_head.conv5_ctr.bias".to_string(), head.clone()),
                ("backbone.norm.bias".to_string(), backbone.clone()),
                ("box_head.conv1_ctr.1.running_mean".to_string(), var(&[3.0])),
            ],
            0.1,
        );
        assert_eq!(
            groups[0].params.len(),
            1,
            "running stats are not parameters"
        );
        let mut opt = AdamW::new(groups, 1e-2, AdamWConfig::default());
        let targets = [2.0f32, 1.0];
        let mut hg = Vec::new();
        let mut bg = Vec::new();
        for _ in 0..5 {
            // loss = (h - 2)^2 + (b - 1)^2 -> gradients 2 (h - 2), 2 (b - 1)
            let loss = ((head.as_tensor() - targets[0] as f64)
                .unwrap()
                .sqr()
                .unwrap()
                + (backbone.as_tensor() - targets[1] as f64)
                    .unwrap()
                    .sqr()
                    .unwrap())
            .unwrap()
            .sum_all()
            .unwrap();
            hg.push(2.0 * (vals(&head)[0] as f64 - 2.0));
            bg.push(2.0 * (vals(&backbone)[0] as f64 - 1.0));
            let grads = loss.backward().unwrap();
            opt.step(&grads, None).unwrap();
        }
        let want_h = reference(0.5, &hg, 1e-2, 1e-4);
        let want_b = reference(-0.25, &bg, 1e-3, 1e-4);
        // 1e-6: f32 parameters against the f64 recurrence over 5 steps.
        assert!(
            (vals(&head)[0] as f64 - want_h).abs() < 1e-6,
            "{} vs {want_h}",
            vals(&head)[0]
        );
        assert!((vals(&backbone)[0] as f64 - want_b).abs() < 1e-6);
    }

    #[test]
    fn clipping_rescales_to_the_global_norm() {
        let a = var(&[0.0, 0.0]);
        let b = var(&[0.0]);
        let groups = vec![ParamGroup {
            name: "all".into(),
            lr_multiplier: 1.0,
            params: vec![("a".into(), a.clone()), ("b".into(), b.clone())],
        }];
        // gradients (3, 0) and (4): global norm 5
        let loss = ((a.as_tensor() * &Tensor::new(&[3f32, 0.0], &Device::Cpu).unwrap())
            .unwrap()
            .sum_all()
            .unwrap()
            + (b.as_tensor() * 4.0).unwrap().sum_all().unwrap())
        .unwrap();
        let grads = loss.backward().unwrap();
        let mut opt = AdamW::new(
            groups,
            0.1,
            AdamWConfig {
                weight_decay: 0.0,
                ..AdamWConfig::default()
            },
        );
        let rep = opt.step(&grads, Some(0.1)).unwrap();
        // 1e-9: the norm is computed in f64 from exact small integers.
        assert!((rep.grad_norm - 5.0).abs() < 1e-9);
        assert_eq!(rep.updated, 2);
        // The first Adam step moves every coordinate with a gradient by lr (sign of g),
        // whatever the scale: clipping is visible in the moments instead.
        let (t, _) = opt.state_tensors();
        let m_a: Vec<f32> = t
            .iter()
            .find(|(n, _)| n == "exp_avg.a")
            .unwrap()
            .1
            .to_vec1()
            .unwrap();
        // m = (1 - b1) * g * 0.1 / (5 + 1e-6); 1e-7 for f32 rounding.
        assert!((m_a[0] as f64 - 0.1 * 3.0 * 0.1 / (5.0 + 1e-6)).abs() < 1e-7);
        assert_eq!(vals(&a)[1], 0.0, "no gradient, no move besides decay 0");
    }

    #[test]
    fn state_round_trips_and_resumes_identically() {
        let run = |save_at: Option<usize>, dir: &Path| -> Vec<f32> {
            let p = var(&[1.0, -2.0, 0.5]);
            let groups = vec![ParamGroup {
                name: "all".into(),
                lr_multiplier: 1.0,
                params: vec![("backbone.x".into(), p.clone())],
            }];
            let mut opt = AdamW::new(groups.clone(), 0.05, AdamWConfig::default());
            for i in 0..6 {
                if save_at == Some(i) {
                    opt.save(&dir.join("opt.safetensors")).unwrap();
                    let mut fresh = AdamW::new(groups.clone(), 1.0, AdamWConfig::default());
                    fresh.load(&dir.join("opt.safetensors")).unwrap();
                    assert_eq!(fresh.learning_rate(), 0.05);
                    opt = fresh;
                }
                let loss = p.as_tensor().sqr().unwrap().sum_all().unwrap();
                opt.step(&loss.backward().unwrap(), Some(0.1)).unwrap();
            }
            vals(&p)
        };
        let dir = tempfile::tempdir().unwrap();
        assert_eq!(run(None, dir.path()), run(Some(3), dir.path()));
    }

    #[test]
    fn step_decay_drops_after_the_drop_epoch() {
        let s = StepDecay {
            base_lr: 4e-4,
            drop_epoch: 240,
            decay_rate: 0.1,
        };
        assert_eq!(s.lr_at(1), 4e-4);
        assert_eq!(s.lr_at(240), 4e-4);
        // 1e-18: one f64 multiplication.
        assert!((s.lr_at(241) - 4e-5).abs() < 1e-18);
        assert!((s.lr_at(300) - 4e-5).abs() < 1e-18);
    }
}
