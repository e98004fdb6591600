//! Adaptive feature-based knowledge distillation of a student (docs/spec.md, section 5, AFKD).
//!
//! The loop is [`crate::train::trainer::run`] with a [`Distillation`]: the teacher
//! runs in eval mode (or, with `TRAIN.AFKD.TEACHER_MODE: train`, in train mode as the
//! reference leaves it: BatchNorm on batch statistics) and its features are detached, the student's prediction loss
//! gives the per-sample difficulty `g_i` (detached), and [`crate::train::losses::Afkd`]
//! weights the per-sample feature distances, whose graph is kept so the term trains
//! the student (the reference code loses that gradient). This module checks that a
//! student and a teacher can be paired and builds the [`Distillation`].

use crate::network::ModelConfig;
use crate::train::config::RunConfig;
use crate::train::losses::Afkd;
use crate::train::trainer::{Distillation, TrainableNetwork};

/// Whether `student` can be distilled from `teacher`: `backbone_feat` must have
/// the same shape (width and token layout); depth and head may differ.
pub fn check_pair(student: &ModelConfig, teacher: &ModelConfig) -> Result<(), String> {
    if student.embed_dim != teacher.embed_dim {
        return Err(format!(
            "student width {} differs from the teacher's {}: AFKD compares backbone features",
            student.embed_dim, teacher.embed_dim
        ));
    }
    if student.patch_size != teacher.patch_size
        || student.template_size != teacher.template_size
        || student.search_size != teacher.search_size
    {
        return Err(format!(
            "student crops {}/{} patch {} differ from the teacher's {}/{} patch {}",
            student.template_size,
            student.search_size,
            student.patch_size,
            teacher.template_size,
            teacher.search_size,
            teacher.patch_size
        ));
    }
    Ok(())
}

/// The distillation settings of a run (`TRAIN.AFKD`) around a frozen teacher.
pub fn distillation<'a>(cfg: &RunConfig, teacher: &'a dyn TrainableNetwork) -> Distillation<'a> {
    Distillation {
        teacher,
        afkd: Afkd {
            kd: cfg.train.afkd.kd,
            tau0: cfg.train.afkd.tau0,
            rho: cfg.train.afkd.rho,
        },
        teacher_train_mode: cfg.train.afkd.teacher_mode == "train",
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::train::losses::{prediction_loss, PredictionLossWeights};
    use crate::train::trainer::tests::{
        losses_of, tiny_config, tiny_run_config, SquareBatches, TinyNet,
    };
    use crate::train::trainer::{
        decode_boxes, named_vars, run, BatchSource, ForwardMode, RunOptions,
    };
    use candle_core::{DType, Device, Tensor};
    use candle_nn::{VarBuilder, VarMap};
    use rand::{Rng, SeedableRng};

    fn net(seed: u64) -> (VarMap, TinyNet) {
        let varmap = VarMap::new();
        let vb = VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
        let n = TinyNet::new(vb, tiny_config()).unwrap();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        for (_, v) in named_vars(&varmap) {
            let vals: Vec<f32> = (0..v.elem_count())
                .map(|_| rng.random_range(-0.3..0.3))
                .collect();
            v.set(&Tensor::from_vec(vals, v.shape(), &Device::Cpu).unwrap())
                .unwrap();
        }
        (varmap, n)
    }

    #[test]
    fn the_distillation_term_alone_trains_the_student_backbone() {
        let (svars, student) = net(1);
        let (_tvars, teacher) = net(2);
        let b = SquareBatches {
            seed: 3,
            batch_size: 4,
        }
        .batch(1, 0)
        .unwrap();
        let out = student
            .forward_train(&b.template, &b.search, ForwardMode::Train { seed: 0 })
            .unwrap();
        let tout = teacher
            .forward_train(&b.template, &b.search, ForwardMode::Eval)
            .unwrap();
        let boxes = decode_boxes(&out.score_map, &out.size_map, &out.offset_map).unwrap();
        let pl = prediction_loss(
            &boxes,
            &out.score_map,
            &b.search_anno,
            &b.heatmap,
            PredictionLossWeights::default(),
        )
        .unwrap();
        // Only L_afkd is back-propagated (prediction and ORR terms off).
        let a = Afkd::default()
            .loss(
                &out.backbone_feat,
                &tout.backbone_feat,
                &pl.per_sample_giou_loss,
            )
            .unwrap();
        let grads = a.loss.backward().unwrap();
        let mut backbone = 0;
        for (name, var) in named_vars(&svars) {
            let g = grads.get(var.as_tensor());
            if name.starts_with("backbone.") {
                let g = g.unwrap_or_else(|| panic!("{name} gets no gradient from L_afkd"));
                let norm: f32 = g.sqr().unwrap().sum_all().unwrap().to_scalar().unwrap();
                assert!(norm > 0.0, "{name}: zero gradient");
                backbone += 1;
            } else {
                // The head is not behind backbone_feat, and g_i is detached, so no
                // gradient reaches it through the AFKD weights either.
                assert!(g.is_none(), "{name}: the head got gradient from L_afkd");
            }
        }
        assert!(backbone >= 3);
    }

    /// Distils `student` from `teacher` on the square batches (seed 1) into a fresh
    /// run directory, which is returned.
    fn distil_squares(
        cfg: &RunConfig,
        student: &TinyNet,
        svars: &VarMap,
        teacher: &dyn TrainableNetwork,
        batch_size: usize,
        max_steps: Option<u64>,
    ) -> tempfile::TempDir {
        let dir = tempfile::tempdir().unwrap();
        let mut data = SquareBatches {
            seed: 1,
            batch_size,
        };
        run(
            cfg,
            student,
            svars,
            &mut data,
            None,
            None,
            Some(distillation(cfg, teacher)),
            &RunOptions {
                output: dir.path().to_path_buf(),
                max_steps,
                resume: false,
                progress: false,
            },
        )
        .unwrap();
        dir
    }

    #[test]
    fn distilling_pulls_student_features_towards_the_teacher() {
        let (_tv, teacher) = net(2);
        let (svars, student) = net(1);
        let mut cfg = tiny_run_config(40, 1);
        cfg.train.orr.enabled = false;
        cfg.train.afkd.pred_weight = 0.0;
        // Large kd so the tiny run moves visibly; the schedule is the paper's otherwise.
        cfg.train.afkd.kd = 1.0;
        cfg.train.log_interval = 10;
        cfg.train.checkpoint_interval = 0;
        cfg.data.val.enabled = false;
        let dir = distil_squares(&cfg, &student, &svars, &teacher, 4, None);
        let text = std::fs::read_to_string(dir.path().join("metrics.jsonl")).unwrap();
        let dist: Vec<f64> = text
            .lines()
            .map(|l| {
                serde_json::from_str::<serde_json::Value>(l).unwrap()["feat_distance"]
                    .as_f64()
                    .unwrap()
            })
            .collect();
        assert_eq!(dist.len(), 4);
        assert!(
            dist[3] < 0.8 * dist[0],
            "teacher-student distance falls: {dist:?}"
        );
        assert!(losses_of(dir.path()).iter().all(|(_, l)| l.is_finite()));
        assert!(text.contains("loss_afkd"));
    }

    /// A teacher that records the mode of every forward.
    struct Recording<'a> {
        net: &'a TinyNet,
        train_modes: std::cell::RefCell<Vec<bool>>,
    }

    impl TrainableNetwork for Recording<'_> {
        fn model_config(&self) -> &ModelConfig {
            self.net.model_config()
        }
        fn forward_train(
            &self,
            z: &Tensor,
            x: &Tensor,
            mode: ForwardMode,
        ) -> candle_core::Result<crate::train::trainer::NetworkOutput> {
            self.train_modes
                .borrow_mut()
                .push(matches!(mode, ForwardMode::Train { .. }));
            self.net.forward_train(z, x, mode)
        }
    }

    #[test]
    fn teacher_mode_chooses_eval_or_the_references_train_mode() {
        let (_tv, tiny_teacher) = net(2);
        for (mode, want_train) in [("eval", false), ("train", true)] {
            let (svars, student) = net(1);
            let mut cfg = tiny_run_config(3, 1);
            cfg.train.orr.enabled = false;
            cfg.train.checkpoint_interval = 0;
            cfg.data.val.enabled = false;
            cfg.train.afkd.teacher_mode = mode.into();
            let teacher = Recording {
                net: &tiny_teacher,
                train_modes: Default::default(),
            };
            distil_squares(&cfg, &student, &svars, &teacher, 2, Some(3));
            let modes = teacher.train_modes.into_inner();
            assert_eq!(modes.len(), 3, "{mode}: one teacher forward per step");
            assert!(modes.iter().all(|&m| m == want_train), "{mode}: {modes:?}");
        }
    }

    #[test]
    fn pairs_need_the_same_feature_layout() {
        let t = ModelConfig::ortrack_deit();
        assert!(check_pair(&ModelConfig::ortrack_d_deit(), &t).is_ok());
        let narrow = ModelConfig {
            embed_dim: 96,
            ..ModelConfig::ortrack_d_deit()
        };
        assert!(check_pair(&narrow, &t).unwrap_err().contains("width"));
    }
}
