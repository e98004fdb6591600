//! End-to-end tests of `ortrack mask`.

use std::process::Command;

fn ortrack() -> Command {
    Command::new(env!("CARGO_BIN_EXE_ortrack"))
}

#[test]
fn stats_json_has_the_documented_keys() {
    let out = ortrack()
        .args([
            "mask",
            "--operator",
            "uniform",
            "--ratio",
            "0.3",
            "--samples",
            "5000",
            "--stats",
            "--json",
        ])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let keys: Vec<&str> = v.as_object().unwrap().keys().map(|k| k.as_str()).collect();
    for k in [
        "operator",
        "ratio",
        "samples",
        "mean_masked_blocks",
        "std_masked_blocks",
        "p_block_masked",
    ] {
        assert!(keys.contains(&k), "missing {k} in {keys:?}");
    }
    assert_eq!(v["operator"], "uniform");
    assert_eq!(v["samples"], 5000);
    assert_eq!(v["mean_masked_blocks"], 19.0);
    let rows = v["p_block_masked"].as_array().unwrap();
    assert_eq!(rows.len(), 8);
    assert!(rows.iter().all(|r| r.as_array().unwrap().len() == 8));
}

#[test]
fn renders_a_grid_on_the_fixture_frame() {
    let dir = tempfile::tempdir().unwrap();
    let png = dir.path().join("grid.png");
    let out = ortrack()
        .args(["mask", "--operator", "cox", "--examples", "3", "--out"])
        .arg(&png)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let img = image::open(&png).unwrap();
    // Clean template + 3 examples, 4 per row, 128 px tiles, 4 px gutters.
    assert_eq!((img.width(), img.height()), (4 * 128 + 5 * 4, 128 + 2 * 4));
    // Written through the atomic writer: the folder holds the grid alone.
    assert_eq!(
        ortrack_testing::dir_names(dir.path()),
        vec!["grid.png".to_string()]
    );
}

#[test]
fn bad_arguments_are_reported() {
    let out = ortrack()
        .args(["mask", "--operator", "thomas"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("unknown masking operator"));
    let out = ortrack()
        .args(["mask", "--image", "x.png", "--out", "y.png"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--bbox"));
    // Counts that would size an allocation past any machine (they used to abort
    // in the allocator), or a loop of 10^19 draws, are refused with their bounds.
    for (args, words) in [
        (
            &["--examples", "100000000", "--out", "y.png"][..],
            "0..=1000",
        ),
        (&["--samples", "18446744073709551615"][..], "1..=100000000"),
        (&["--samples", "0"][..], "1..=100000000"),
        (
            &["--template-size", "100000", "--samples", "10"][..],
            "larger than 4096x4096",
        ),
    ] {
        let out = ortrack().arg("mask").args(args).output().unwrap();
        let e = String::from_utf8_lossy(&out.stderr);
        assert_eq!(
            out.status.code(),
            Some(if words.starts_with("larger") { 1 } else { 2 }),
            "{e}"
        );
        assert!(e.contains(words), "{args:?}: {e}");
    }
    assert!(!std::path::Path::new("y.png").exists());
}

#[test]
fn a_rendering_past_its_memory_bound_is_refused_naming_the_options() {
    // Each option within its range, the product 50 GB: it used to abort in the
    // allocator (rc 134).
    let dir = tempfile::tempdir().unwrap();
    let png = dir.path().join("big.png");
    let out = ortrack()
        .args(["mask", "--template-size", "4096", "--examples", "1000"])
        .arg("--out")
        .arg(&png)
        .output()
        .unwrap();
    let e = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{e}");
    assert!(
        e.contains("--examples 1000 with --template-size 4096") && e.contains("256 MiB"),
        "{e}"
    );
    assert!(ortrack_testing::dir_names(dir.path()).is_empty());
    // Statistics of a day's work (10^5 masks of 16.7 million blocks) are refused
    // up front, with the count that fits.
    let out = ortrack()
        .args(["mask", "--template-size", "4096", "--block", "1", "--json"])
        .output()
        .unwrap();
    let e = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{e}");
    assert!(
        e.contains("--samples 100000 masks of 4096x4096 blocks")
            && e.contains("give --samples 596 or fewer"),
        "{e}"
    );
}

/// Sends `signal` (`-INT`, `-TERM`) to `child` once it has run `ms` milliseconds
/// (past the handlers' installation, the first thing `main` does).
fn kill_after(child: &std::process::Child, signal: &str, ms: u64) {
    std::thread::sleep(std::time::Duration::from_millis(ms));
    ortrack_testing::send_signal(child, signal);
}

#[test]
fn a_signal_stops_the_statistics_and_the_rendering_leaving_no_file() {
    // Statistics: 500 masks of 16.7 million blocks, minutes of work.
    let child = ortrack()
        .args(["mask", "--template-size", "4096", "--block", "1"])
        .args(["--samples", "500", "--json"])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    kill_after(&child, "-INT", 1500);
    let o = ortrack_testing::output_within(child, 60);
    let e = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(130), "{e}");
    assert!(e.contains("interrupted by SIGINT"), "{e}");
    assert!(o.stdout.is_empty(), "no statistics of an interrupted run");
    // A grid of 3 such masks (seconds of drawing): no grid, no temporary.
    let dir = tempfile::tempdir().unwrap();
    let png = dir.path().join("grid.png");
    let child = ortrack()
        .args(["mask", "--template-size", "4096", "--block", "1"])
        .args(["--examples", "3", "--out"])
        .arg(&png)
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    kill_after(&child, "-TERM", 1500);
    let o = ortrack_testing::output_within(child, 60);
    let e = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(143), "{e}");
    assert!(ortrack_testing::dir_names(dir.path()).is_empty(), "{e}");
}
