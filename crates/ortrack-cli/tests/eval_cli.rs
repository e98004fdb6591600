//! `ortrack eval` end to end: a generated benchmark is tracked, results are
//! written in the pytracking layout, and a second run resumes (skips them).

use std::path::PathBuf;
use std::process::Command;

fn ortrack() -> Command {
    Command::new(env!("CARGO_BIN_EXE_ortrack"))
}

/// `ortrack synth` of `sequences` x `frames` 256x144 frames at `seed` into `root`.
fn synth(root: &std::path::Path, sequences: u32, frames: u32, seed: u32) {
    let st = ortrack()
        .args(["synth", "--size", "256x144"])
        .args(["--sequences", &sequences.to_string()])
        .args(["--frames", &frames.to_string()])
        .args(["--seed", &seed.to_string()])
        .arg("--out")
        .arg(root)
        .status()
        .unwrap();
    assert!(st.success(), "ortrack synth");
}

#[test]
fn eval_runs_a_generated_benchmark_and_resumes() {
    let Some(_) =
        ortrack_testing::full_fixtures("eval_cli::eval_runs_a_generated_benchmark_and_resumes")
    else {
        return;
    };
    let fixtures = ortrack_testing::fixtures();
    let ckpt: PathBuf = fixtures.join("checkpoints/ortrack_d_deit.pth.tar");
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("synth");
    let out = dir.path().join("results");
    synth(&root, 2, 12, 5);
    let run = || {
        ortrack()
            .args(["eval", "--benchmark", "synth", "--jobs", "2"])
            .arg("--root")
            .arg(&root)
            .arg("--checkpoint")
            .arg(&ckpt)
            .arg("--output")
            .arg(&out)
            .output()
            .unwrap()
    };
    let first = run();
    assert!(
        first.status.success(),
        "{}",
        String::from_utf8_lossy(&first.stderr)
    );
    let first_out = String::from_utf8_lossy(&first.stdout).to_string();
    assert!(
        first_out.contains("2 sequences tracked, 0 already complete"),
        "{first_out}"
    );
    let mut names: Vec<String> = std::fs::read_dir(&out)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert_eq!(names.len(), 4, "{names:?}");
    for n in names.iter().filter(|n| !n.ends_with("_time.txt")) {
        let text = std::fs::read_to_string(out.join(n)).unwrap();
        assert_eq!(text.lines().count(), 12, "{n}: one box per frame");
        assert!(
            text.lines().all(|l| l.split('\t').count() == 4),
            "{n}: tab-separated x,y,w,h"
        );
    }
    let before = std::fs::metadata(out.join(&names[0]))
        .unwrap()
        .modified()
        .unwrap();
    let second = run();
    assert!(second.status.success());
    let second_out = String::from_utf8_lossy(&second.stdout).to_string();
    assert!(
        second_out.contains("0 sequences tracked, 2 already complete"),
        "{second_out}"
    );
    let after = std::fs::metadata(out.join(&names[0]))
        .unwrap()
        .modified()
        .unwrap();
    assert_eq!(before, after, "complete results must not be rewritten");
}

#[test]
fn eval_names_a_missing_checkpoint() {
    let Some(_) = ortrack_testing::full_fixtures("eval_cli::eval_names_a_missing_checkpoint")
    else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("synth");
    synth(&root, 1, 3, 1);
    let o = ortrack()
        .args([
            "eval",
            "--benchmark",
            "synth",
            "--checkpoint",
            "/nonexistent.pth.tar",
        ])
        .arg("--root")
        .arg(&root)
        .arg("--output")
        .arg(dir.path().join("r"))
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("/nonexistent.pth.tar"));
}

#[test]
fn eval_perturb_maps_changes_the_boxes_and_refuses_a_bad_size() {
    // The bundled model: no fixtures needed.
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("synth");
    synth(&root, 1, 20, 3);
    let boxes = |eps: Option<&str>, out: &str| -> Vec<Vec<f64>> {
        let mut c = ortrack();
        c.args(["eval", "--benchmark", "synth", "--jobs", "1"])
            .arg("--root")
            .arg(&root)
            .arg("--output")
            .arg(dir.path().join(out));
        if let Some(e) = eps {
            c.args(["--perturb-maps", e]);
        }
        let o = c.output().unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let f = std::fs::read_dir(dir.path().join(out))
            .unwrap()
            .map(|e| e.unwrap().path())
            .find(|p| !p.to_string_lossy().ends_with("_time.txt"))
            .unwrap();
        std::fs::read_to_string(f)
            .unwrap()
            .lines()
            .map(|l| l.split('\t').map(|v| v.parse().unwrap()).collect())
            .collect()
    };
    let plain = boxes(None, "plain");
    assert_eq!(
        boxes(Some("0"), "zero"),
        plain,
        "EPS 0 is the plain network"
    );
    let moved = boxes(Some("0.02"), "moved");
    assert_eq!(moved[0], plain[0], "frame 1 is the given box");
    let most = plain
        .iter()
        .zip(&moved)
        .flat_map(|(a, b)| a.iter().zip(b).map(|(x, y)| (x - y).abs()))
        .fold(0.0, f64::max);
    assert!(most > 0.0, "a 2% perturbation changes some box");

    let o = ortrack()
        .args(["eval", "--benchmark", "synth", "--perturb-maps", "1.5"])
        .arg("--root")
        .arg(&root)
        .arg("--output")
        .arg(dir.path().join("bad"))
        .output()
        .unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("--perturb-maps") && err.contains("[0, 1)"),
        "{err}"
    );
    assert!(
        !dir.path().join("bad").exists(),
        "nothing written for a refused run"
    );
}

#[test]
fn an_unusable_init_box_names_its_annotation_file_and_line() {
    // The bundled model: no fixtures needed.
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("synth");
    synth(&root, 1, 3, 2);
    let anno = root.join("anno/UAV123/synth_0001.txt");
    let text = std::fs::read_to_string(&anno).unwrap();
    let rest: String = text.lines().skip(1).map(|l| format!("{l}\n")).collect();
    for (first, want) in [
        (
            "NaN,NaN,NaN,NaN",
            "box NaN,NaN,NaN,NaN cannot initialise the tracker",
        ),
        ("76,51,0,18", "box 76,51,0,18 cannot initialise the tracker"),
        ("500,500,8,18", "lies outside the 256x144 frame"),
    ] {
        std::fs::write(&anno, format!("{first}\n{rest}")).unwrap();
        let o = ortrack()
            .args(["eval", "--benchmark", "synth", "--jobs", "1"])
            .arg("--root")
            .arg(&root)
            .arg("--output")
            .arg(dir.path().join("r"))
            .env("RUST_BACKTRACE", "0")
            .output()
            .unwrap();
        assert!(!o.status.success(), "{first}");
        let err = String::from_utf8_lossy(&o.stderr);
        let at = format!("sequence uav_synth_0001, frame 1: {}:1: ", anno.display());
        assert!(err.contains(&at) && err.contains(want), "{first}: {err}");
    }
}
