//! The demo model's training configs (`configs/demo_*.yaml`) parse and
//! describe the reduced architecture the tracker can run.

use std::path::Path;

use ortrack::network::ModelConfig;
use ortrack::train::config::RunConfig;

fn load(name: &str) -> RunConfig {
    let p = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../configs")
        .join(name);
    RunConfig::load(&p, &[]).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

#[test]
fn demo_configs_describe_the_reduced_teacher_and_student() {
    let teacher = load("demo_teacher.yaml");
    let student = load("demo_student.yaml");
    let expected = ModelConfig {
        family: Default::default(),
        embed_dim: 128,
        depth: 4,
        num_heads: 2,
        mlp_ratio: 4,
        patch_size: 16,
        template_size: 64,
        search_size: 128,
        head_channels: 64,
    };
    assert_eq!(teacher.model_config().unwrap(), expected);
    assert_eq!(
        student.model_config().unwrap(),
        ModelConfig {
            depth: 3,
            ..expected
        }
    );
    // The teacher's later stages (`--resume` in the same run directory) keep the
    // architecture and the seed (resume refuses another TRAIN.SEED), ORR and
    // extend the schedule, each dropping the learning rate after the previous
    // stage's end.
    let mut previous = teacher.clone();
    for name in ["demo_teacher_finetune.yaml", "demo_teacher_stage3.yaml"] {
        let next = load(name);
        assert_eq!(
            next.model_config().unwrap(),
            previous.model_config().unwrap(),
            "{name}"
        );
        assert_eq!(next.train.seed, previous.train.seed, "{name}");
        assert!(next.train.epoch > previous.train.epoch, "{name}");
        assert!(next.train.lr_drop_epoch > previous.train.epoch, "{name}");
        assert!(!next.model.is_distill && next.train.orr.enabled, "{name}");
        previous = next;
    }
    assert!(teacher.train.orr.enabled && !teacher.model.is_distill);
    assert!(student.model.is_distill);
    assert_eq!(student.train.afkd.student_init, "teacher");
    // The tracker crops with factors 2 / 4 whatever the crop size; training must match.
    for c in [&teacher, &student] {
        assert_eq!((c.data.template.factor, c.data.search.factor), (2.0, 4.0));
        assert_eq!(c.data.train.datasets_name, vec!["GOT10K".to_string()]);
    }
}

/// The bundled model (`models/demo/ortrack_demo.safetensors`, embedded in the
/// CLI) is the 3-block student of `configs/demo_student.yaml`: the architecture in its
/// metadata is that config's, every tensor the network needs is there, and it
/// stays under the 10 MB the repository allows it.
#[test]
fn bundled_model_is_the_demo_student() {
    let path =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/demo/ortrack_demo.safetensors");
    let size = std::fs::metadata(&path).unwrap().len();
    assert!(size <= 10_000_000, "{} is {size} bytes", path.display());
    let w = ortrack::checkpoint::Weights::load(&path).unwrap();
    let student = load("demo_student.yaml");
    assert_eq!(w.config().unwrap(), student.model_config().unwrap());
    ortrack::model::OrTrack::from_weights(&w, &candle_core::Device::Cpu).unwrap();
}
