//! `ortrack bench`: the multiply-add peak (`--peak`) and the peak fraction of the
//! forward pass in the JSON report (on the bundled demo model: no fixtures needed).

use std::process::Command;

fn bench_json(args: &[&str]) -> serde_json::Value {
    let out = Command::new(env!("CARGO_BIN_EXE_ortrack"))
        .arg("bench")
        .args(args)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).unwrap();
    serde_json::from_str(text.trim().lines().last().unwrap()).unwrap()
}

fn positive(v: &serde_json::Value, key: &str) -> f64 {
    let x = v[key]
        .as_f64()
        .unwrap_or_else(|| panic!("{key} missing: {v}"));
    assert!(x.is_finite() && x > 0.0, "{key}: {v}");
    x
}

#[test]
fn bench_peak_json_gives_the_peak_at_1_and_n_threads() {
    let v = bench_json(&["--peak", "--json", "--threads", "2"]);
    assert_eq!(v["threads"], 2);
    positive(&v, "peak_gflops_1_thread");
    positive(&v, "peak_gflops");
    assert!(v["isa"].is_string() && v["kernel"].is_string(), "{v}");
}

#[test]
fn bench_json_gives_the_peak_fraction() {
    let v = bench_json(&[
        "--json",
        "--iters",
        "2",
        "--warmup",
        "0",
        "--track-frames",
        "0",
        "--threads",
        "1",
    ]);
    let peak = positive(&v, "peak_gflops");
    let fraction = positive(&v, "peak_fraction");
    let macs = v["macs"].as_u64().unwrap() as f64;
    let median = v["forward_ms"]["median"].as_f64().unwrap();
    let want = 2.0 * macs / (median * 1e-3) / 1e9 / peak;
    assert!((fraction - want).abs() <= 1e-9 * want, "{v}");
    // The engine cannot beat the loop that does nothing but multiply-adds.
    assert!(fraction < 1.5, "{v}");
    // The MACs are the total `ortrack profile` prints for the same model.
    let model = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../models/demo/ortrack_demo.safetensors");
    let out = Command::new(env!("CARGO_BIN_EXE_ortrack"))
        .args(["profile", "--json", "--checkpoint"])
        .arg(&model)
        .output()
        .unwrap();
    assert!(out.status.success());
    let p: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["macs"], p["macs"], "{v} vs {p}");
}
