//! `ortrack demo` and the bundled model: the demo's outputs and JSON, its
//! scores on the held-out sequence, and `track` / `eval` falling back to the
//! bundled model when no `--checkpoint` is given. Needs no fixtures.

use std::process::{Command, Output};

fn ortrack() -> Command {
    Command::new(env!("CARGO_BIN_EXE_ortrack"))
}

fn ok(o: &Output) -> String {
    assert!(
        o.status.success(),
        "exit {:?}\nstdout:\n{}\nstderr:\n{}",
        o.status,
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8_lossy(&o.stdout).into_owned()
}

#[test]
fn demo_writes_its_outputs_and_prints_the_json_it_promises() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("demo");
    let o = ortrack()
        .args(["demo", "--frames", "40", "--json", "--threads", "1"])
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    let stdout = ok(&o);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(stderr.contains("bundled demo model"), "{stderr}");
    let j: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap();
    let keys: Vec<&str> = j.as_object().unwrap().keys().map(|k| k.as_str()).collect();
    let mut sorted = keys.clone();
    sorted.sort();
    assert_eq!(
        sorted,
        ["auc", "baseline_auc", "fps", "frames", "precision"]
    );
    assert_eq!(j["frames"], 40);
    for k in ["auc", "precision", "baseline_auc"] {
        let v = j[k].as_f64().unwrap();
        assert!((0.0..=100.0).contains(&v), "{k} = {v} is not a percentage");
    }
    assert!(j["fps"].as_f64().unwrap() > 0.0);
    let boxes = ortrack::eval::results::read_boxes(&out.join("boxes.txt")).unwrap();
    let gt_text = std::fs::read_to_string(out.join("groundtruth.txt")).unwrap();
    assert_eq!(boxes.len(), 40);
    assert_eq!(gt_text.lines().count(), 40);
    // Frame 0 is the initial box, the ground truth's.
    assert_eq!(
        gt_text.lines().next().unwrap(),
        std::fs::read_to_string(out.join("boxes.txt"))
            .unwrap()
            .lines()
            .next()
            .unwrap()
    );
    let gif = std::fs::read(out.join("demo.gif")).unwrap();
    assert_eq!(&gif[..6], b"GIF89a");
    // demo.mp4: every frame, readable by ortrack's own video reader.
    let mut video = ortrack::data::FrameSource::open(&out.join("demo.mp4")).unwrap();
    let mut n = 0;
    while video.next_frame().unwrap().is_some() {
        n += 1;
    }
    assert_eq!(n, 40);
    let scores: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("scores.json")).unwrap()).unwrap();
    assert_eq!(scores["auc"], j["auc"]);
}

/// The bundled model tracks the held-out demo sequence (300 frames, moderate
/// occlusion, seed 77, never seen in training) far better than keeping the
/// initial box. Recorded in `models/demo/MODEL_CARD.md`: AUC 69.5 % against the
/// baseline's 3.4 % (23.4 % with `--reference-tracker`), the same on the fast
/// engine's AVX-512, AVX2 and scalar kernels and on the candle engine. The
/// bound leaves 4.5 points, because on a CPU whose last float bits differ a
/// confidence on the edge of a guard's threshold can flip a hold decision.
#[test]
fn bundled_model_beats_the_keep_initial_box_baseline_on_the_demo_sequence() {
    let dir = tempfile::tempdir().unwrap();
    let o = ortrack()
        .args(["demo", "--json"])
        .arg("--out")
        .arg(dir.path())
        .output()
        .unwrap();
    let j: serde_json::Value = serde_json::from_str(ok(&o).trim()).unwrap();
    let auc = j["auc"].as_f64().unwrap();
    let base = j["baseline_auc"].as_f64().unwrap();
    assert_eq!(j["frames"], 300);
    assert!(auc >= DEMO_MIN_AUC, "AUC {auc} < {DEMO_MIN_AUC}");
    assert!(auc >= base + 10.0, "AUC {auc} vs baseline {base}");
}

/// The bundled model runs with its state-update guards unless told otherwise;
/// `--reference-tracker` turns them off, and an out-of-range guard is refused
/// with the parameter's name.
#[test]
fn the_bundled_model_runs_with_its_tracker_guards_and_they_can_be_turned_off() {
    let dir = tempfile::tempdir().unwrap();
    let run = |extra: &[&str]| {
        ortrack()
            .args(["demo", "--frames", "60", "--json", "--threads", "1"])
            .args(extra)
            .arg("--out")
            .arg(dir.path())
            .output()
            .unwrap()
    };
    let guarded = run(&[]);
    let j: serde_json::Value = serde_json::from_str(ok(&guarded).trim()).unwrap();
    let stderr = String::from_utf8_lossy(&guarded.stderr);
    assert!(stderr.contains("guards on"), "{stderr}");
    let reference = run(&["--reference-tracker"]);
    let r: serde_json::Value = serde_json::from_str(ok(&reference).trim()).unwrap();
    let stderr = String::from_utf8_lossy(&reference.stderr);
    assert!(stderr.contains("reference's state update"), "{stderr}");
    // Frame 60 of the demo sequence lies past its first occlusion, where the
    // two trackers part.
    assert_ne!(j["auc"], r["auc"]);

    let bad = run(&["--hold-below", "1.5"]);
    assert!(!bad.status.success());
    let stderr = String::from_utf8_lossy(&bad.stderr);
    assert!(stderr.contains("hold_below = 1.5"), "{stderr}");
    let both = run(&["--reference-tracker", "--max-size-step", "1.1"]);
    assert!(!both.status.success());
}

/// Lower bound on the demo sequence's AUC (percent); see the model card.
const DEMO_MIN_AUC: f64 = 65.0;

#[test]
fn track_and_eval_fall_back_to_the_bundled_model_and_say_so() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("synth");
    ok(&ortrack()
        .args([
            "synth",
            "--sequences",
            "1",
            "--frames",
            "8",
            "--size",
            "256x144",
        ])
        .args(["--seed", "3", "--occlusion", "none", "--no-out-of-view"])
        .arg("--out")
        .arg(&root)
        .output()
        .unwrap());
    let seq = std::fs::read_dir(root.join("data_seq/UAV123"))
        .unwrap()
        .next()
        .unwrap()
        .unwrap()
        .path();
    let name = seq.file_name().unwrap().to_string_lossy().into_owned();
    let gt =
        ortrack::eval::results::read_boxes(&root.join(format!("anno/UAV123/{name}.txt"))).unwrap();
    let init = gt[0].map(|v| v.to_string()).join(",");
    let boxes = dir.path().join("boxes.txt");
    let o = ortrack()
        .args(["track", "--threads", "1", "--init", &init])
        .arg("--frames")
        .arg(&seq)
        .arg("--output")
        .arg(&boxes)
        .output()
        .unwrap();
    ok(&o);
    assert!(String::from_utf8_lossy(&o.stderr).contains("bundled demo model"));
    assert_eq!(ortrack::eval::results::read_boxes(&boxes).unwrap().len(), 8);

    let results = dir.path().join("results");
    let o = ortrack()
        .args(["eval", "--benchmark", "synth", "--jobs", "1"])
        .arg("--root")
        .arg(&root)
        .arg("--output")
        .arg(&results)
        .output()
        .unwrap();
    ok(&o);
    assert!(String::from_utf8_lossy(&o.stderr).contains("bundled demo model"));
    assert_eq!(
        ortrack::eval::results::read_boxes(&results.join(format!("uav_{name}.txt")))
            .unwrap()
            .len(),
        8
    );
}
