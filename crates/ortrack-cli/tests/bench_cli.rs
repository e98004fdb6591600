//! `ortrack bench`: the multiply-add peak (`--peak`) and the peak fraction of the
//! forward pass in the JSON report (on the bundled demo model: no fixtures needed).

use std::process::Command;

fn bench_json(args: &[&str]) -> serde_json::Value {
    bench_json_env(args, &[])
}

/// `ortrack bench ARGS` with extra environment variables; its last stdout line.
fn bench_json_env(args: &[&str], env: &[(&str, &str)]) -> serde_json::Value {
    let out = Command::new(env!("CARGO_BIN_EXE_ortrack"))
        .arg("bench")
        .args(args)
        .envs(env.iter().copied())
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

/// A short JSON run on one thread: one timed pass, no warm-up, no tracking run.
const QUICK: [&str; 9] = [
    "--json",
    "--iters",
    "1",
    "--warmup",
    "0",
    "--track-frames",
    "0",
    "--threads",
    "1",
];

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
    let mut args = QUICK.to_vec();
    assert_eq!(args[1], "--iters");
    args[2] = "2"; // two timed passes: a median of more than one
    let v = bench_json(&args);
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

#[test]
fn bench_json_names_its_precision_and_int8_kernels() {
    let fp32 = bench_json(&QUICK);
    assert_eq!(fp32["precision"], "fp32", "{fp32}");
    assert!(fp32["int8_kernels"].is_null(), "{fp32}");
    let mut args = QUICK.to_vec();
    args.extend(["--precision", "int8"]);
    let int8 = bench_json(&args);
    assert_eq!(int8["precision"], "int8", "{int8}");
    let k = int8["int8_kernels"]
        .as_str()
        .unwrap_or_default()
        .to_string();
    let known = ["portable", "avx2", "avx-vnni", "avx512-vnni"];
    assert!(known.iter().any(|n| k.starts_with(n)), "{int8}");
    // Capped to the portable level, the portable kernels run.
    let v = bench_json_env(&args, &[("ORTRACK_ENGINE_ISA", "scalar")]);
    assert_eq!(v["int8_kernels"], "portable", "{v}");
}

#[test]
fn a_signal_stops_a_long_bench_with_128_plus_its_number() {
    // A million passes: hours of work, unless the loop polls the signal flag.
    for (signal, code, name) in [("-INT", 130, "SIGINT"), ("-TERM", 143, "SIGTERM")] {
        let child = Command::new(env!("CARGO_BIN_EXE_ortrack"))
            .args(["bench", "--iters", "1000000", "--track-frames", "0"])
            .args(["--threads", "1"])
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        // Past the handlers' installation (the first thing `main` does).
        std::thread::sleep(std::time::Duration::from_millis(1500));
        ortrack_testing::send_signal(&child, signal);
        let o = ortrack_testing::output_within(child, 60);
        let e = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(code), "{e}");
        assert!(e.contains(&format!("interrupted by {name}")), "{e}");
        assert!(o.stdout.is_empty(), "no report of an interrupted run");
    }
}
