//! The demo model's training configs (`configs/demo_*.yaml`, issue 9) parse and
//! describe the reduced architecture the tracker can run.

use std::path::Path;

use ortrack::model::ModelConfig;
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
            depth: 2,
            ..expected
        }
    );
    // The second stages (`--resume` in the same run directories) keep the
    // architecture and the seed (resume refuses another TRAIN.SEED) and extend the
    // schedule.
    for (first, second) in [
        (&teacher, load("demo_teacher_finetune.yaml")),
        (&student, load("demo_student_finetune.yaml")),
    ] {
        assert_eq!(
            second.model_config().unwrap(),
            first.model_config().unwrap()
        );
        assert_eq!(second.train.seed, first.train.seed);
        assert!(second.train.epoch > first.train.epoch);
        assert!(second.train.lr_drop_epoch > first.train.epoch);
        assert_eq!(second.model.is_distill, first.model.is_distill);
        assert_eq!(second.train.orr.enabled, first.train.orr.enabled);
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
/// CLI) is the student of `configs/demo_student.yaml`: the architecture in its
/// metadata is that config's, every tensor the network needs is there, and it
/// stays under the 10 MB the repository allows it.
#[test]
fn bundled_model_is_the_demo_student() {
    let path =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/demo/ortrack_demo.safetensors");
    let size = std::fs::metadata(&path).unwrap().len();
    assert!(size <= 10_000_000, "{} is {size} bytes", path.display());
    let w = ortrack::model::Weights::load(&path).unwrap();
    let student = load("demo_student.yaml");
    assert_eq!(w.config().unwrap(), student.model_config().unwrap());
    ortrack::model::OrTrack::from_weights(&w, &candle_core::Device::Cpu).unwrap();
}
