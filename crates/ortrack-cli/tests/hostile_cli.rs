//! The hostile-input campaign, end to end: bad inputs a new user (or a
//! corrupted disk) gives the CLI are refused with an error that names the
//! file and line, and nothing is left behind.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn ortrack(args: &[&std::ffi::OsStr]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_ortrack"))
        .args(args)
        .output()
        .unwrap()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// A copy of the metrics fixture's annotations and tracker A's results.
fn metrics_copy(dir: &Path) -> (PathBuf, PathBuf) {
    let m = ortrack_testing::fixtures().join("metrics/uav_tiny");
    let anno = dir.join("anno");
    let res = dir.join("res");
    copy_dir(&m.join("anno/UAV123"), &anno);
    copy_dir(&m.join("results/trackerA"), &res);
    (anno, res)
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        let dst = to.join(e.file_name());
        if e.path().is_dir() {
            copy_dir(&e.path(), &dst);
        } else {
            std::fs::copy(e.path(), dst).unwrap();
        }
    }
}

fn analyze(anno: &Path, res: &Path) -> Output {
    ortrack(&[
        "analyze".as_ref(),
        "--anno".as_ref(),
        anno.as_os_str(),
        "--results".as_ref(),
        res.as_os_str(),
        "--json".as_ref(),
    ])
}

/// Rewrites line `line` (1-based) of `path` with `f`.
fn edit_line(path: &Path, line: usize, f: impl FnOnce(&str) -> String) {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines: Vec<String> = text.lines().map(String::from).collect();
    lines[line - 1] = f(&lines[line - 1]);
    std::fs::write(path, lines.join("\n") + "\n").unwrap();
}

#[test]
fn analyze_refuses_corrupt_result_time_and_annotation_files() {
    type Corruption = (&'static str, fn(&Path, &Path), &'static str);
    let cases: [Corruption; 8] = [
        (
            "blank line",
            |_, r| edit_line(&r.join("uav_tiny1.txt"), 3, |_| String::new()),
            "uav_tiny1.txt:3: blank line",
        ),
        (
            "5 numbers",
            |_, r| edit_line(&r.join("uav_tiny2.txt"), 4, |l| format!("{l},1")),
            "uav_tiny2.txt:4: expected 4 numbers",
        ),
        (
            "inf",
            |_, r| edit_line(&r.join("uav_tiny3.txt"), 2, |_| "1,2,inf,4".into()),
            "uav_tiny3.txt:2: value 'inf' is out of range",
        ),
        (
            "1e308",
            |_, r| edit_line(&r.join("uav_tiny3.txt"), 2, |_| "1e308,2,3,4".into()),
            "uav_tiny3.txt:2: value '1e308' is out of range",
        ),
        (
            "short time file",
            |_, r| {
                let t = r.join("times/uav_tiny1_time.txt");
                let text = std::fs::read_to_string(&t).unwrap();
                let keep: Vec<&str> = text.lines().take(5).collect();
                std::fs::write(&t, keep.join("\n") + "\n").unwrap();
            },
            "uav_tiny1_time.txt:6: 5 frame times for",
        ),
        (
            // A subnormal time: its FPS was printed as inf (null in JSON).
            "subnormal time",
            |_, r| edit_line(&r.join("times/uav_tiny1_time.txt"), 2, |_| "1e-320".into()),
            "uav_tiny1_time.txt:2: frame time 1e-320 s is below 1e-9 s",
        ),
        (
            // A 300-digit FPS.
            "tiny time",
            |_, r| edit_line(&r.join("times/uav_tiny2_time.txt"), 3, |_| "1e-300".into()),
            "uav_tiny2_time.txt:3: frame time 1e-300 s is below 1e-9 s",
        ),
        (
            "empty ground truth",
            |a, _| std::fs::write(a.join("uav_tiny2.txt"), "").unwrap(),
            "anno/uav_tiny2.txt: the ground-truth file holds no box",
        ),
    ];
    for (what, corrupt, want) in cases {
        let d = tempfile::tempdir().unwrap();
        let (anno, res) = metrics_copy(d.path());
        assert!(analyze(&anno, &res).status.success(), "{what}: clean copy");
        corrupt(&anno, &res);
        let o = analyze(&anno, &res);
        assert!(!o.status.success(), "{what}: accepted");
        assert!(stderr(&o).contains(want), "{what}: {}", stderr(&o));
    }
}

// ---- track: output paths, leftovers, corrupt frames ----

const INIT: &str = "237,191,46,31";

/// The first `n` fixture frames (PNG) in a temporary folder (`None`, after a
/// skip line, without the full fixture set).
fn frames(test: &str, n: usize) -> Option<tempfile::TempDir> {
    let seq = ortrack_testing::full_fixtures(test)?.join("tracking/data_seq/UAV123/synth_public");
    let d = tempfile::tempdir().unwrap();
    for i in 1..=n {
        let name = format!("{i:06}.png");
        std::fs::copy(seq.join(&name), d.path().join(&name)).unwrap();
    }
    Some(d)
}

/// `ortrack track` with the bundled model on `frames`, on one engine thread.
fn track(frames: &Path, init: &str, extra: &[&std::ffi::OsStr]) -> Output {
    track_on(frames, init, "1", extra)
}

/// `ortrack track` with the bundled model on `frames`, on `threads` engine threads.
fn track_on(frames: &Path, init: &str, threads: &str, extra: &[&std::ffi::OsStr]) -> Output {
    let mut args: Vec<&std::ffi::OsStr> = vec![
        "track".as_ref(),
        "--frames".as_ref(),
        frames.as_os_str(),
        "--init".as_ref(),
        init.as_ref(),
        "--threads".as_ref(),
        threads.as_ref(),
    ];
    args.extend_from_slice(extra);
    ortrack(&args)
}

#[test]
fn track_outputs_follow_the_umask_and_write_through_symlinks() {
    use std::os::unix::fs::PermissionsExt;
    let Some(f) = frames(
        "hostile_cli::track_outputs_follow_the_umask_and_write_through_symlinks",
        3,
    ) else {
        return;
    };
    let out = tempfile::tempdir().unwrap();
    let real = out.path().join("real.txt");
    std::fs::write(&real, "old").unwrap();
    let link = out.path().join("boxes.txt");
    std::os::unix::fs::symlink("real.txt", &link).unwrap();
    let times = out.path().join("times.txt");
    let o = track(
        f.path(),
        INIT,
        &[
            "--output".as_ref(),
            link.as_os_str(),
            "--times".as_ref(),
            times.as_os_str(),
        ],
    );
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(std::fs::symlink_metadata(&link)
        .unwrap()
        .file_type()
        .is_symlink());
    assert_eq!(std::fs::read_to_string(&real).unwrap().lines().count(), 3);
    // A file this process creates gets 0666 less the umask: so must the outputs.
    let reference = out.path().join("reference");
    std::fs::write(&reference, "").unwrap();
    let mode = |p: &Path| std::fs::metadata(p).unwrap().permissions().mode() & 0o777;
    assert_eq!(mode(&times), mode(&reference));
    assert_eq!(
        ortrack_testing::dir_names(out.path()),
        ["boxes.txt", "real.txt", "reference", "times.txt"]
    );
}

#[test]
fn track_writes_into_a_fifo_and_to_standard_output() {
    let Some(f) = frames(
        "hostile_cli::track_writes_into_a_fifo_and_to_standard_output",
        2,
    ) else {
        return;
    };
    let out = tempfile::tempdir().unwrap();
    let fifo = out.path().join("pipe");
    assert!(Command::new("mkfifo")
        .arg(&fifo)
        .status()
        .unwrap()
        .success());
    let reader = {
        let fifo = fifo.clone();
        std::thread::spawn(move || std::fs::read_to_string(fifo).unwrap())
    };
    let o = track(f.path(), INIT, &["--output".as_ref(), fifo.as_os_str()]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(reader.join().unwrap().lines().count(), 2);
    assert_eq!(
        ortrack_testing::dir_names(out.path()),
        ["pipe"],
        "the FIFO was not replaced"
    );
    let o = track(f.path(), INIT, &["--output".as_ref(), "-".as_ref()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = String::from_utf8(o.stdout.clone()).unwrap();
    assert_eq!(text.lines().count(), 2, "{text}");
    assert!(text.starts_with("237,191,46,31\n"), "{text}");
    assert!(
        stderr(&o).contains("tracked 2 frames"),
        "the summary goes to stderr"
    );
}

#[test]
fn track_refuses_two_outputs_with_one_path_and_leaves_nothing_on_a_first_frame_failure() {
    let Some(f) = frames("hostile_cli::track_refuses_two_outputs_with_one_path_and_leaves_nothing_on_a_first_frame_failure", 2) else {
        return;
    };
    let out = tempfile::tempdir().unwrap();
    let b = out.path().join("b.txt");
    let same = out.path().join(".").join("b.txt");
    let o = track(
        f.path(),
        INIT,
        &[
            "--output".as_ref(),
            b.as_os_str(),
            "--scores".as_ref(),
            same.as_os_str(),
        ],
    );
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("--output and --scores are the same file"),
        "{}",
        stderr(&o)
    );
    // The target box lies outside frame 0: nothing is tracked, nothing is written.
    let times = out.path().join("t.txt");
    let o = track(
        f.path(),
        "700,10,20,20",
        &[
            "--output".as_ref(),
            b.as_os_str(),
            "--times".as_ref(),
            times.as_os_str(),
        ],
    );
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("no output was written"),
        "{}",
        stderr(&o)
    );
    assert!(
        ortrack_testing::dir_names(out.path()).is_empty(),
        "{:?}",
        ortrack_testing::dir_names(out.path())
    );
}

#[test]
fn track_stops_at_a_truncated_jpeg_frame_naming_it() {
    let Some(f) = frames(
        "hostile_cli::track_stops_at_a_truncated_jpeg_frame_naming_it",
        4,
    ) else {
        return;
    };
    let img = image::open(f.path().join("000003.png"))
        .unwrap()
        .into_rgb8();
    std::fs::remove_file(f.path().join("000003.png")).unwrap();
    let jpg = f.path().join("000003.jpg");
    img.save(&jpg).unwrap();
    let bytes = std::fs::read(&jpg).unwrap();
    std::fs::write(&jpg, &bytes[..bytes.len() * 2 / 3]).unwrap();
    let out = tempfile::tempdir().unwrap();
    let b = out.path().join("b.txt");
    let o = track(f.path(), INIT, &["--output".as_ref(), b.as_os_str()]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("corrupt JPEG frame"), "{}", stderr(&o));
    assert!(stderr(&o).contains("000003.jpg"), "{}", stderr(&o));
    assert_eq!(std::fs::read_to_string(&b).unwrap().lines().count(), 2);
    assert_eq!(ortrack_testing::dir_names(out.path()), ["b.txt"]);
}

// ---- forward, synth, demo ----

fn save(path: &Path, tensors: Vec<(&str, Vec<usize>)>, fill: f32) {
    let w = ortrack::checkpoint::Weights::from_tensors(
        "test",
        tensors.into_iter().map(|(n, shape)| {
            let len = shape.iter().product();
            (
                n.to_string(),
                ortrack::checkpoint::WeightTensor {
                    shape,
                    data: vec![fill; len],
                },
            )
        }),
        None,
    );
    w.save_safetensors(path, None).unwrap();
}

#[test]
fn forward_refuses_batch_zero_and_non_finite_inputs() {
    let model =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/demo/ortrack_demo.safetensors");
    let cfg = ortrack::checkpoint::Weights::load(&model)
        .unwrap()
        .config()
        .unwrap();
    let (t, s) = (cfg.template_size, cfg.search_size);
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("out.safetensors");
    for (what, batch, fill, want) in [
        ("batch 0", 0, 0.0, "batch size 0"),
        ("NaN", 1, f32::NAN, "non-finite value (NaN) in sample 0"),
        ("Inf", 1, f32::INFINITY, "non-finite value (inf)"),
    ] {
        let inputs = d.path().join("in.safetensors");
        save(
            &inputs,
            vec![
                ("template", vec![batch, 3, t, t]),
                ("search", vec![batch, 3, s, s]),
            ],
            fill,
        );
        for engine in ["fast", "candle"] {
            let o = ortrack(&[
                "forward".as_ref(),
                "--checkpoint".as_ref(),
                model.as_os_str(),
                "--inputs".as_ref(),
                inputs.as_os_str(),
                "--output".as_ref(),
                out.as_os_str(),
                "--engine".as_ref(),
                engine.as_ref(),
            ]);
            assert!(!o.status.success(), "{what} / {engine}: accepted");
            assert!(
                stderr(&o).contains(want),
                "{what} / {engine}: {}",
                stderr(&o)
            );
            assert!(!out.exists());
        }
    }
}

fn synth(out: &Path, extra: &[&str]) -> Output {
    let mut args: Vec<&std::ffi::OsStr> = vec![
        "synth".as_ref(),
        "--out".as_ref(),
        out.as_os_str(),
        "--preset".as_ref(),
        "tiny".as_ref(),
        "--sequences".as_ref(),
        "1".as_ref(),
        "--frames".as_ref(),
        "3".as_ref(),
    ];
    args.extend(extra.iter().map(|s| std::ffi::OsStr::new(*s)));
    ortrack(&args)
}

#[test]
fn synth_refuses_a_non_empty_folder_unless_forced() {
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("s");
    assert!(synth(&out, &[]).status.success());
    let stale = out.join("data_seq/UAV123/synth_0001/000099.jpg");
    std::fs::write(&stale, b"stale").unwrap();
    let o = synth(&out, &[]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("is not empty"), "{}", stderr(&o));
    assert!(stale.exists(), "nothing was touched");
    let o = synth(&out, &["--force"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(!stale.exists(), "--force cleared the folder");
    assert!(out.join("data_seq/UAV123/synth_0001/000003.jpg").exists());
}

#[test]
fn a_failed_demo_leaves_no_output_folder() {
    let d = tempfile::tempdir().unwrap();
    let bad = d.path().join("bad.safetensors");
    save(&bad, vec![("x", vec![2])], 0.0);
    let out = d.path().join("demo_out");
    let o = ortrack(&[
        "demo".as_ref(),
        "--out".as_ref(),
        out.as_os_str(),
        "--checkpoint".as_ref(),
        bad.as_os_str(),
        "--frames".as_ref(),
        "2".as_ref(),
    ]);
    assert!(!o.status.success());
    assert!(!out.exists(), "{}", stderr(&o));
}

// ---- signals ----

/// Every file under `dir` (relative paths), recursively.
fn tree(dir: &Path) -> Vec<String> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.push(p.strip_prefix(dir).unwrap().display().to_string());
            }
        }
    }
    out.sort();
    out
}

/// Waits until `ready()` (at most 60 s), then sends `signal` to the child.
fn signal_when(child: &std::process::Child, signal: &str, ready: impl Fn() -> bool) {
    let start = std::time::Instant::now();
    while !ready() {
        assert!(
            start.elapsed().as_secs() < 60,
            "the command never got going"
        );
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    ortrack_testing::send_signal(child, signal);
}

#[test]
fn sigint_during_track_writes_complete_outputs_and_exits_130() {
    // 90 frames (the fixture's 30, three times) and a GIF: seconds of work.
    let Some(fx) = ortrack_testing::full_fixtures(
        "hostile_cli::sigint_during_track_writes_complete_outputs_and_exits_130",
    ) else {
        return;
    };
    let seq = fx.join("tracking/data_seq/UAV123/synth_public");
    let f = tempfile::tempdir().unwrap();
    for i in 0..90 {
        let src = seq.join(format!("{:06}.png", i % 30 + 1));
        std::fs::copy(src, f.path().join(format!("{:06}.png", i + 1))).unwrap();
    }
    let out = tempfile::tempdir().unwrap();
    let (b, t, v) = (
        out.path().join("b.txt"),
        out.path().join("t.txt"),
        out.path().join("v.gif"),
    );
    let child = Command::new(env!("CARGO_BIN_EXE_ortrack"))
        .args(["track", "--threads", "1", "--init", INIT])
        .arg("--frames")
        .arg(f.path())
        .arg("--output")
        .arg(&b)
        .arg("--times")
        .arg(&t)
        .arg("--visualize")
        .arg(&v)
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // Once the temporaries exist and a few frames went by.
    let dir = out.path().to_path_buf();
    signal_when(&child, "-INT", || {
        let busy = ortrack_testing::dir_names(&dir)
            .iter()
            .any(|n| n.contains(".ortrack-tmp."));
        if busy {
            std::thread::sleep(std::time::Duration::from_millis(700));
        }
        busy
    });
    let o = child.wait_with_output().unwrap();
    assert_eq!(o.status.code(), Some(130), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("interrupted by SIGINT"),
        "{}",
        stderr(&o)
    );
    assert_eq!(
        ortrack_testing::dir_names(out.path()),
        ["b.txt", "t.txt", "v.gif"],
        "no temporaries left"
    );
    let k = std::fs::read_to_string(&b).unwrap().lines().count();
    assert!((1..90).contains(&k), "{k} frames");
    assert_eq!(std::fs::read_to_string(&t).unwrap().lines().count(), k);
    use image::AnimationDecoder;
    let gif = image::codecs::gif::GifDecoder::new(std::io::BufReader::new(
        std::fs::File::open(&v).unwrap(),
    ))
    .unwrap();
    assert_eq!(
        gif.into_frames().collect_frames().unwrap().len(),
        k,
        "a whole GIF"
    );
}

#[test]
fn sigterm_during_synth_leaves_whole_frames_and_exits_143() {
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("s");
    let child = Command::new(env!("CARGO_BIN_EXE_ortrack"))
        .args(["synth", "--sequences", "2", "--frames", "300"])
        .arg("--out")
        .arg(&out)
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let seq = out.join("data_seq/UAV123");
    signal_when(&child, "-TERM", || {
        seq.is_dir() && tree(&seq).iter().filter(|n| n.ends_with(".jpg")).count() >= 5
    });
    let o = child.wait_with_output().unwrap();
    assert_eq!(o.status.code(), Some(143), "{}", stderr(&o));
    let files = tree(&out);
    assert!(
        files.iter().all(|n| !n.contains(".ortrack-tmp.")),
        "{files:?}"
    );
    let jpgs: Vec<&String> = files.iter().filter(|n| n.ends_with(".jpg")).collect();
    assert!(jpgs.len() < 600, "stopped early");
    for j in jpgs {
        ortrack::data::FrameBuf::load(out.join(j)).unwrap_or_else(|e| panic!("{j}: {e}"));
    }
}

/// The tiny synthetic benchmark in the GOT-10k layout, written to `dir/data`
/// (training data for the `train` / `distill` tests).
fn tiny_got10k(dir: &Path) -> PathBuf {
    let data = dir.join("data");
    let o = ortrack(&[
        "synth".as_ref(),
        "--preset".as_ref(),
        "tiny".as_ref(),
        "--layout".as_ref(),
        "got10k".as_ref(),
        "--out".as_ref(),
        data.as_os_str(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    data
}

#[test]
fn sigterm_during_train_checkpoints_the_last_step_and_resume_continues() {
    let d = tempfile::tempdir().unwrap();
    let data = tiny_got10k(d.path());
    let config = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/smoke.yaml");
    let run = d.path().join("run");
    let train = |extra: &[&str]| {
        let mut c = Command::new(env!("CARGO_BIN_EXE_ortrack"));
        c.arg("train")
            .arg("--config")
            .arg(&config)
            .arg("--data")
            .arg(format!("GOT10K={}", data.display()))
            .arg("--output")
            .arg(&run)
            .args([
                "--no-progress",
                "--set",
                "TRAIN.LOG_INTERVAL=1",
                "--set",
                "TRAIN.NUM_WORKER=1",
            ])
            .args(extra)
            .stderr(std::process::Stdio::piped());
        c
    };
    let child = train(&[]).spawn().unwrap();
    let metrics = run.join("metrics.jsonl");
    signal_when(&child, "-TERM", || {
        std::fs::read_to_string(&metrics).is_ok_and(|t| t.lines().count() >= 2)
    });
    let o = child.wait_with_output().unwrap();
    assert_eq!(o.status.code(), Some(143), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("checkpointed, continue with --resume"),
        "{}",
        stderr(&o)
    );
    let ck = tree(&run.join("checkpoints"));
    assert!(ck.iter().all(|n| !n.contains(".ortrack-tmp.")), "{ck:?}");
    let step: u64 = ck
        .iter()
        .filter_map(|n| {
            n.strip_prefix("step")?
                .strip_suffix(".train.safetensors")?
                .parse()
                .ok()
        })
        .max()
        .expect("a step checkpoint");
    let o = train(&["--resume", "--max-steps", &(step + 1).to_string()])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        stderr(&o).contains(&format!("step {step})")),
        "{}",
        stderr(&o)
    );
}

#[test]
fn a_one_pixel_frame_gets_a_clear_message() {
    let f = tempfile::tempdir().unwrap();
    for i in 1..=2 {
        image::RgbImage::new(1, 1)
            .save(f.path().join(format!("{i:06}.png")))
            .unwrap();
    }
    let out = tempfile::tempdir().unwrap();
    let b = out.path().join("b.txt");
    let o = track(f.path(), "0,0,1,1", &["--output".as_ref(), b.as_os_str()]);
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("1x1 pixels: too small to track in"),
        "{}",
        stderr(&o)
    );
}

#[test]
fn track_refuses_absurd_thread_and_frame_counts_with_one_clear_line() {
    let Some(f) = frames(
        "hostile_cli::track_refuses_absurd_thread_and_frame_counts_with_one_clear_line",
        2,
    ) else {
        return;
    };
    let out = tempfile::tempdir().unwrap();
    let b = out.path().join("b.txt");
    let o = track(
        f.path(),
        INIT,
        &[
            "--output".as_ref(),
            b.as_os_str(),
            "--max-frames".as_ref(),
            "0".as_ref(),
        ],
    );
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("'--max-frames <MAX_FRAMES>'"),
        "{}",
        stderr(&o)
    );
    // A thread count no machine has: refused before any buffer is sized by it (it
    // used to abort in the allocator), the reason printed once.
    for threads in ["1000000000", "18446744073709551615"] {
        let o = track_on(
            f.path(),
            INIT,
            threads,
            &["--output".as_ref(), b.as_os_str()],
        );
        let e = stderr(&o);
        assert_eq!(o.status.code(), Some(1), "{e}");
        assert_eq!(
            e.matches("threads requested; the engine runs on at most 1024")
                .count(),
            1,
            "{e}"
        );
    }
    assert!(ortrack_testing::dir_names(out.path()).is_empty());
}

#[test]
fn train_and_distill_refuse_a_folder_holding_a_run_unless_resumed() {
    let d = tempfile::tempdir().unwrap();
    let data = tiny_got10k(d.path());
    let configs = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs");
    let run = d.path().join("run");
    let go = |cmd: &str, config: &str, extra: &[&str]| {
        let mut c = Command::new(env!("CARGO_BIN_EXE_ortrack"));
        c.arg(cmd)
            .arg("--config")
            .arg(configs.join(config))
            .arg("--data")
            .arg(format!("GOT10K={}", data.display()))
            .arg("--output")
            .arg(&run)
            .args(["--no-progress", "--set", "TRAIN.NUM_WORKER=1"])
            .args(extra);
        c.output().unwrap()
    };
    let o = go("train", "smoke.yaml", &["--max-steps", "2"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let before: Vec<(String, Vec<u8>)> = tree(&run)
        .into_iter()
        .map(|n| (n.clone(), std::fs::read(run.join(&n)).unwrap()))
        .collect();
    let teacher = run.join("checkpoints/step00000002.safetensors");
    assert!(teacher.exists(), "{:?}", tree(&run));
    // A second run (another architecture even) into the same folder, and a
    // student distilled into it: refused before anything is written.
    let teacher_arg = teacher.display().to_string();
    for o in [
        go(
            "train",
            "smoke.yaml",
            &["--max-steps", "2", "--set", "MODEL.BACKBONE.EMBED_DIM=128"],
        ),
        go(
            "distill",
            "smoke_distill.yaml",
            &["--teacher", &teacher_arg],
        ),
    ] {
        let e = stderr(&o);
        assert_eq!(o.status.code(), Some(1), "{e}");
        assert!(
            e.contains(&format!("run folder {} already holds a run", run.display()))
                && e.contains("metrics.jsonl")
                && e.contains("give --resume to continue it, or another --output"),
            "{e}"
        );
        let after: Vec<(String, Vec<u8>)> = tree(&run)
            .into_iter()
            .map(|n| (n.clone(), std::fs::read(run.join(&n)).unwrap()))
            .collect();
        assert!(after == before, "the earlier run is untouched");
    }
    // --resume continues it.
    let o = go("train", "smoke.yaml", &["--resume", "--max-steps", "3"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("step 2)"), "{}", stderr(&o));
}

#[test]
fn a_config_value_of_the_wrong_type_names_its_key_and_line() {
    let d = tempfile::tempdir().unwrap();
    let config = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/smoke.yaml");
    let text = std::fs::read_to_string(&config).unwrap();
    let line = 1 + text
        .lines()
        .position(|l| l.contains("BATCH_SIZE:"))
        .unwrap();
    let bad = d.path().join("bad.yaml");
    std::fs::write(&bad, text.replace("BATCH_SIZE: 8", "BATCH_SIZE: abc")).unwrap();
    let train = |config: &Path, extra: &[&str]| {
        Command::new(env!("CARGO_BIN_EXE_ortrack"))
            .arg("train")
            .arg("--config")
            .arg(config)
            .args(["--data", "GOT10K=/nonexistent", "--output"])
            .arg(d.path().join("run"))
            .args(extra)
            .output()
            .unwrap()
    };
    let o = train(&bad, &[]);
    let e = stderr(&o);
    assert_eq!(o.status.code(), Some(1), "{e}");
    assert!(
        e.contains(&format!(
            "config {}:{line}: TRAIN.BATCH_SIZE: invalid type: string \"abc\", expected usize",
            bad.display()
        )),
        "{e}"
    );
    let o = train(&config, &["--set", "TRAIN.BATCH_SIZE=abc"]);
    let e = stderr(&o);
    assert_eq!(o.status.code(), Some(1), "{e}");
    assert!(
        e.contains("TRAIN.BATCH_SIZE (from --set TRAIN.BATCH_SIZE=abc): invalid type"),
        "{e}"
    );
    assert!(!d.path().join("run").exists());
}
