//! End to end on the real candle network and data pipeline, tiny sizes: a teacher run
//! killed mid-epoch and resumed repeats the uninterrupted loss curve; a student
//! distilled from it loads like any network checkpoint.

use std::path::Path;

use candle_core::Device;
use ortrack::checkpoint::Weights;
use ortrack::model::OrTrack;
use ortrack::train::config::RunConfig;
use ortrack::train::session::{self, SessionOptions, StudentInit};
use ortrack::train::trainer::RunOptions;

/// A GOT-10k-layout folder: `list.txt` and sequences of 96x96 JPEGs with a moving
/// bright square, `groundtruth.txt` in pixels.
fn write_got10k(root: &Path, sequences: usize, frames: usize) {
    let mut list = String::new();
    for s in 0..sequences {
        let name = format!("seq_{s:03}");
        let dir = root.join(&name);
        std::fs::create_dir_all(&dir).unwrap();
        let mut gt = String::new();
        for f in 0..frames {
            let (x, y) = (20 + (f * 3 + s * 7) % 40, 30 + (f * 2 + s * 5) % 30);
            let (w, h) = (14u32, 12u32);
            let img = image::RgbImage::from_fn(96, 96, |px, py| {
                let inside =
                    px >= x as u32 && px < x as u32 + w && py >= y as u32 && py < y as u32 + h;
                if inside {
                    image::Rgb([230, 200, 40])
                } else {
                    image::Rgb([(px * 2) as u8, (py * 2) as u8, 90])
                }
            });
            img.save(dir.join(format!("{:08}.jpg", f + 1))).unwrap();
            gt.push_str(&format!("{x}.0000,{y}.0000,{w}.0000,{h}.0000\n"));
        }
        std::fs::write(dir.join("groundtruth.txt"), gt).unwrap();
        list.push_str(&name);
        list.push('\n');
    }
    std::fs::write(root.join("list.txt"), list).unwrap();
}

const TINY: &str = "
DATA:
  SEARCH: {SIZE: 64, FACTOR: 4.0, CENTER_JITTER: 3, SCALE_JITTER: 0.25}
  TEMPLATE: {SIZE: 32, FACTOR: 2.0}
  TRAIN: {DATASETS_NAME: [GOT10K], DATASETS_RATIO: [1], SAMPLE_PER_EPOCH: 8}
  VAL: {ENABLED: False}
MODEL:
  BACKBONE: {TYPE: deit_tiny_patch16_224, EMBED_DIM: 16, DEPTH: 2, NUM_HEADS: 2}
  HEAD: {NUM_CHANNELS: 16}
TRAIN:
  BATCH_SIZE: 2
  EPOCH: 2
  LR: 0.001
  NUM_WORKER: 1
  LOG_INTERVAL: 1
  CHECKPOINT_INTERVAL: 2
  DROP_PATH_RATE: 0.1
";

fn options(data: &Path, out: &Path, max_steps: Option<u64>, resume: bool) -> SessionOptions {
    SessionOptions {
        data: vec![("GOT10K".into(), data.to_path_buf())],
        run: RunOptions {
            output: out.to_path_buf(),
            max_steps,
            resume,
            progress: false,
        },
        device: Device::Cpu,
    }
}

fn curve(dir: &Path) -> Vec<(u64, f64, f64)> {
    std::fs::read_to_string(dir.join("metrics.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap())
        .map(|v| {
            (
                v["step"].as_u64().unwrap(),
                v["loss"].as_f64().unwrap(),
                v["loss_orr"].as_f64().unwrap(),
            )
        })
        .collect()
}

#[test]
fn resumed_teacher_run_matches_and_a_student_distils_from_it() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("got10k");
    write_got10k(&data, 2, 20); // the sampler wants videos of at least 20 frames
    let cfg = RunConfig::from_yaml(TINY, "tiny", &[]).unwrap();

    let full = tmp.path().join("full");
    let s = session::train(&cfg, &options(&data, &full, None, false)).unwrap();
    assert_eq!(s.global_step, 8);

    // Killed after step 5 (mid-epoch 2) with the step-4 checkpoint on disk.
    let cut = tmp.path().join("cut");
    session::train(&cfg, &options(&data, &cut, Some(5), false)).unwrap();
    for f in ["step00000005.safetensors", "step00000005.train.safetensors"] {
        std::fs::remove_file(cut.join("checkpoints").join(f)).unwrap();
    }
    session::train(&cfg, &options(&data, &cut, None, true)).unwrap();
    let (a, b) = (curve(&full), curve(&cut));
    assert_eq!(a.len(), 8);
    assert_eq!(a, b, "resumed run repeats the loss curve");
    // A 2x2 template grid: some Cox draws mask nothing, so ORR is zero on those steps.
    assert!(
        a.iter().any(|(_, _, orr)| *orr > 0.0),
        "the ORR forward ran"
    );

    // The checkpoint is a network file: it loads as any other.
    let teacher = full.join("checkpoints/ep0002.safetensors");
    let w = Weights::load(&teacher).unwrap();
    assert_eq!(w.config().unwrap(), cfg.model_config().unwrap());
    OrTrack::load(&teacher, &Device::Cpu).unwrap();

    // A 1-block student from the teacher's first block, AFKD logged.
    let scfg = RunConfig::from_yaml(
        TINY,
        "tiny",
        &[
            "MODEL.BACKBONE.DEPTH=1".into(),
            "TRAIN.EPOCH=1".into(),
            "TRAIN.AFKD.KD=0.01".into(),
        ],
    )
    .unwrap();
    let sdir = tmp.path().join("student");
    let st = session::distill(
        &scfg,
        &options(&data, &sdir, None, false),
        &teacher,
        StudentInit::Teacher,
    )
    .unwrap();
    assert_eq!(st.global_step, 4);
    let text = std::fs::read_to_string(sdir.join("metrics.jsonl")).unwrap();
    let first: serde_json::Value = serde_json::from_str(text.lines().next().unwrap()).unwrap();
    assert!(first["loss_afkd"].as_f64().unwrap() > 0.0);
    assert!(first["feat_distance"].as_f64().unwrap() > 0.0);
    let student = OrTrack::load(sdir.join("checkpoints/ep0001.safetensors"), &Device::Cpu).unwrap();
    assert_eq!(student.config().depth, 1);
}

/// The Eva family trains end to end: a 2-block EVA-02 teacher with ORR (m_C), then a
/// 1-block D-Eva student distilled from it with AFKD, starting from the teacher's
/// first block and head (the smoke run of the Eva issue).
#[test]
fn an_eva_teacher_trains_and_a_d_eva_student_distils_from_it() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("got10k");
    write_got10k(&data, 2, 20);
    // Patch 14 as EVA-02, on 28 / 56 px crops (2x2 + 4x4 tokens).
    let eva = |extra: &[&str]| {
        let mut set: Vec<String> = [
            "MODEL.BACKBONE.TYPE=eva02_tiny_patch14_224",
            "MODEL.BACKBONE.STRIDE=14",
            "DATA.TEMPLATE.SIZE=28",
            "DATA.SEARCH.SIZE=56",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        set.extend(extra.iter().map(|s| s.to_string()));
        RunConfig::from_yaml(TINY, "tiny-eva", &set).unwrap()
    };
    let cfg = eva(&[]);
    let model = cfg.model_config().unwrap();
    assert_eq!(model.family, ortrack::network::BackboneFamily::Eva);
    let tdir = tmp.path().join("teacher");
    let s = session::train(&cfg, &options(&data, &tdir, None, false)).unwrap();
    assert_eq!(s.global_step, 8);
    assert!(curve(&tdir).iter().all(|(_, l, _)| l.is_finite()));
    let teacher = tdir.join("checkpoints/ep0002.safetensors");
    let w = Weights::load(&teacher).unwrap();
    assert_eq!(w.config().unwrap(), model);
    assert!(w.get("backbone.blocks.1.attn.q_bias").is_some());
    assert!(w.get("backbone.norm.weight").is_none());

    let scfg = eva(&[
        "MODEL.BACKBONE.DEPTH=1",
        "TRAIN.EPOCH=1",
        "TRAIN.AFKD.KD=0.01",
    ]);
    let sdir = tmp.path().join("student");
    let st = session::distill(
        &scfg,
        &options(&data, &sdir, None, false),
        &teacher,
        StudentInit::Teacher,
    )
    .unwrap();
    assert_eq!(st.global_step, 4);
    let text = std::fs::read_to_string(sdir.join("metrics.jsonl")).unwrap();
    let first: serde_json::Value = serde_json::from_str(text.lines().next().unwrap()).unwrap();
    assert!(first["loss_afkd"].as_f64().unwrap() > 0.0);
    let student = OrTrack::load(sdir.join("checkpoints/ep0001.safetensors"), &Device::Cpu).unwrap();
    assert_eq!(
        student.config().family,
        ortrack::network::BackboneFamily::Eva
    );
    assert_eq!(student.config().depth, 1);
    // Both run on the fast engine too.
    for ckpt in [teacher, sdir.join("checkpoints/ep0001.safetensors")] {
        ortrack::engine::FastNetwork::load(&ckpt, 1).unwrap();
    }
}
