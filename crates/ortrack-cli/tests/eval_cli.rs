//! `ortrack eval` end to end: a generated benchmark is tracked, results are
//! written in the pytracking layout, and a second run resumes (skips them).

use std::path::PathBuf;
use std::process::Command;

fn ortrack() -> Command {
    Command::new(env!("CARGO_BIN_EXE_ortrack"))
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
    let st = ortrack()
        .args([
            "synth",
            "--sequences",
            "2",
            "--frames",
            "12",
            "--size",
            "256x144",
            "--seed",
            "5",
        ])
        .arg("--out")
        .arg(&root)
        .status()
        .unwrap();
    assert!(st.success());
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
    assert!(ortrack()
        .args([
            "synth",
            "--sequences",
            "1",
            "--frames",
            "3",
            "--size",
            "256x144",
            "--seed",
            "1"
        ])
        .arg("--out")
        .arg(&root)
        .status()
        .unwrap()
        .success());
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
