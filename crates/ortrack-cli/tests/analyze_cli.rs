//! End-to-end: `ortrack analyze --json` on the metrics fixture reproduces the
//! three reference files (fixtures README section 10), and `--out` writes the
//! tables and plots.

use std::process::Command;

use serde_json::Value;

/// The acceptance bound, in percentage points.
const TOL_PCT: f64 = 1e-4;

fn analyze(protocol: &str, extra: &[&str]) -> Value {
    let m = ortrack_testing::fixtures().join("metrics/uav_tiny");
    let out = Command::new(env!("CARGO_BIN_EXE_ortrack"))
        .arg("analyze")
        .arg("--anno")
        .arg(m.join("anno/UAV123"))
        .arg("--results")
        .arg(m.join("results/trackerA"))
        .arg("--results")
        .arg(m.join("results/trackerB"))
        .args(["--protocol", protocol, "--json"])
        .args(extra)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

fn expected(name: &str) -> Value {
    let p = ortrack_testing::fixtures().join("metrics").join(name);
    serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
}

fn close(what: &str, got: &Value, want: f64) {
    let g = got
        .as_f64()
        .unwrap_or_else(|| panic!("{what}: not a number: {got}"));
    assert!((g - want).abs() <= TOL_PCT, "{what}: {g} vs {want}");
}

fn scalar(v: &Value) -> f64 {
    v.as_f64().or_else(|| v[0].as_f64()).unwrap()
}

#[test]
fn json_reproduces_pytracking_and_ortrack_references() {
    for (protocol, file) in [
        ("pytracking-uav", "expected_pytracking.json"),
        ("ortrack", "expected_ortrack.json"),
    ] {
        let got = analyze(protocol, &[]);
        assert_eq!(got["protocol"], protocol);
        let e = expected(file);
        for t in ["trackerA", "trackerB"] {
            let (o, per) = if protocol == "ortrack" {
                (
                    &e["trackers"][t]["overall"],
                    &e["trackers"][t]["per_sequence"],
                )
            } else {
                (&e["overall"][t], &e["per_sequence"][t])
            };
            let g = &got["trackers"][t]["overall"];
            close("auc", &g["auc"], scalar(&o["AUC"]));
            close("precision", &g["precision"], scalar(&o["Precision@20"]));
            close(
                "norm_precision",
                &g["norm_precision"],
                scalar(&o["NormPrecision@0.20"]),
            );
            close("op50", &g["op50"], scalar(&o["OP50"]));
            close("op75", &g["op75"], scalar(&o["OP75"]));
            close("fps", &g["fps"], 100.0); // time files hold 0.01 s per frame
            for seq in [
                "uav_tiny1",
                "uav_tiny2",
                "uav_tiny3",
                "uav_tiny4",
                "uav_tiny5",
            ] {
                let gs = &got["trackers"][t]["per_sequence"][seq];
                close(seq, &gs["auc"], scalar(&per[seq]["AUC"]));
                close(seq, &gs["precision"], scalar(&per[seq]["Precision@20"]));
                close(
                    seq,
                    &gs["norm_precision"],
                    scalar(&per[seq]["NormPrecision@0.20"]),
                );
            }
        }
    }
}

#[test]
fn json_reproduces_got10k_reference() {
    let got = analyze("got10k", &[]);
    let e = expected("expected_got10k.json");
    for t in ["trackerA", "trackerB"] {
        let g = &got["trackers"][t]["overall"];
        let o = &e[t]["overall"];
        close("auc", &g["auc"], 100.0 * scalar(&o["success_score"]));
        close(
            "precision",
            &g["precision"],
            100.0 * scalar(&o["precision_score"]),
        );
        close("op50", &g["op50"], 100.0 * scalar(&o["success_rate"]));
        assert!(g["norm_precision"].is_null());
        for (i, w) in o["success_curve"].as_array().unwrap().iter().enumerate() {
            close(
                "success_curve",
                &g["success_curve"][i],
                100.0 * w.as_f64().unwrap(),
            );
        }
        for (seq, p) in e[t]["seq_wise"].as_object().unwrap() {
            let gs = &got["trackers"][t]["per_sequence"][seq];
            close(seq, &gs["auc"], 100.0 * scalar(&p["success_score"]));
            close(seq, &gs["fps"], scalar(&p["speed_fps"]));
        }
    }
}

#[test]
fn out_writes_tables_and_plots() {
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("report");
    analyze("ortrack", &["--out", out.to_str().unwrap()]);
    for f in [
        "results.csv",
        "results.md",
        "results.tex",
        "results.json",
        "success_plot.png",
        "success_plot.svg",
        "precision_plot.png",
        "precision_plot.svg",
    ] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    let md = std::fs::read_to_string(out.join("results.md")).unwrap();
    // trackerA ranks first, with the best Succ. in bold (68.9 under ortrack).
    let first = md.lines().find(|l| l.starts_with("| tracker")).unwrap();
    assert!(
        first.starts_with("| trackerA | **82.2** | **68.9** |"),
        "{md}"
    );
    let csv = std::fs::read_to_string(out.join("results.csv")).unwrap();
    assert_eq!(csv.lines().count(), 1 + 2 + 2 * 5);
    let svg = std::fs::read_to_string(out.join("success_plot.svg")).unwrap();
    assert!(svg.find("[68.9] trackerA").unwrap() < svg.find("[28.0] trackerB").unwrap());
}

#[test]
fn bad_input_is_an_error_not_a_panic() {
    let d = tempfile::tempdir().unwrap();
    std::fs::write(d.path().join("s.txt"), "1,2,3,4\n").unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_ortrack"))
        .args(["analyze", "--anno"])
        .arg(d.path())
        .arg("--results")
        .arg(d.path().join("nowhere"))
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("the results folder") && err.contains("nowhere does not exist"),
        "{err}"
    );
    // An --out that is a file is refused before any table is printed.
    let file = d.path().join("s.txt");
    let out = Command::new(env!("CARGO_BIN_EXE_ortrack"))
        .args(["analyze", "--anno"])
        .arg(d.path())
        .arg("--results")
        .arg(d.path())
        .arg("--out")
        .arg(&file)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("is a file; expected a folder"), "{err}");
    assert!(
        out.stdout.is_empty(),
        "{}",
        String::from_utf8_lossy(&out.stdout)
    );
}

fn analyze_paths(anno: &std::path::Path, results: &std::path::Path) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_ortrack"))
        .args(["analyze", "--anno"])
        .arg(anno)
        .arg("--results")
        .arg(results)
        .env("RUST_BACKTRACE", "0")
        .output()
        .unwrap();
    assert!(!out.status.success());
    String::from_utf8_lossy(&out.stderr).into_owned()
}

#[test]
fn a_path_of_the_wrong_kind_is_named_as_such() {
    let d = tempfile::tempdir().unwrap();
    let gt = d.path().join("gt");
    std::fs::create_dir(&gt).unwrap();
    std::fs::write(gt.join("s1.txt"), "10,10,20,20\n12,12,20,20\n").unwrap();
    let res = d.path().join("res");
    std::fs::create_dir(&res).unwrap();
    std::fs::write(res.join("s1.txt"), "10,10,20,20\n12,12,20,20\n").unwrap();
    // A results folder that is not there: not "no result file for sequence s1".
    let err = analyze_paths(&gt, &d.path().join("nonexist"));
    assert!(
        err.contains("tracker 'nonexist': the results folder")
            && err.contains("nonexist does not exist"),
        "{err}"
    );
    assert!(!err.contains("no result file"), "{err}");
    // A results "folder" that is a file.
    let err = analyze_paths(&gt, &res.join("s1.txt"));
    assert!(
        err.contains("s1.txt is a file; expected a folder of <seq>.txt result files"),
        "{err}"
    );
    // --anno a file: not "folder not found".
    let err = analyze_paths(&gt.join("s1.txt"), &res);
    assert!(err.contains("s1.txt is a file; expected a folder"), "{err}");
    assert!(!err.contains("not found"), "{err}");
    // A NUL byte in a row is shown escaped, not written to the terminal.
    std::fs::write(res.join("s1.txt"), "10,10,20,20\n12,12,20,20,\0\n").unwrap();
    let err = analyze_paths(&gt, &res);
    assert!(
        err.contains("s1.txt:2: expected 4 numbers, found '12,12,20,20,\\0'"),
        "{err}"
    );
    assert!(!err.contains('\0'), "{err:?}");
}
