//! `track` and `eval` never write over their own inputs, `eval --sequences`
//! reads only the selection, and a stalled `--video -` stream still stops on
//! the first signal with the boxes tracked so far.

use std::io::Write;
use std::path::Path;
use std::process::{Command, Output, Stdio};

fn ortrack(args: &[&std::ffi::OsStr]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_ortrack"))
        .args(args)
        .env("RUST_BACKTRACE", "0")
        .output()
        .unwrap()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// `n` 48x32 PNG frames `000001.png`, ... in `dir`.
fn frames(dir: &Path, n: usize) {
    std::fs::create_dir_all(dir).unwrap();
    for i in 1..=n {
        let img = image::RgbImage::from_fn(48, 32, |x, y| {
            image::Rgb([(x * 5) as u8, (y * 7) as u8, (i * 30) as u8])
        });
        img.save(dir.join(format!("{i:06}.png"))).unwrap();
    }
}

fn track(frames: &Path, output: &Path, extra: &[&std::ffi::OsStr]) -> Output {
    let mut args: Vec<&std::ffi::OsStr> = vec![
        "track".as_ref(),
        "--threads".as_ref(),
        "1".as_ref(),
        "--frames".as_ref(),
        frames.as_os_str(),
        "--init".as_ref(),
        "10,8,12,10".as_ref(),
        "--output".as_ref(),
        output.as_os_str(),
    ];
    args.extend_from_slice(extra);
    ortrack(&args)
}

fn snapshot(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut v: Vec<_> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| {
            let e = e.unwrap();
            (
                e.file_name().to_string_lossy().into_owned(),
                std::fs::read(e.path()).unwrap(),
            )
        })
        .collect();
    v.sort();
    v
}

#[test]
fn track_refuses_outputs_that_are_its_inputs() {
    let d = tempfile::tempdir().unwrap();
    let f = d.path().join("f");
    frames(&f, 3);
    let before = snapshot(&f);
    let frame = f.join("000001.png");
    // The boxes, the times, or the scores over an input frame (also spelled
    // another way), the annotated PNGs into the frames folder itself.
    let dotted = f.join(".");
    let frame2 = f.join("./000002.png");
    let cases: [(&Path, Vec<&std::ffi::OsStr>, &str); 4] = [
        (&frame, vec![], "--output"),
        (
            &d.path().join("b.txt"),
            vec!["--times".as_ref(), frame2.as_os_str()],
            "--times",
        ),
        (
            &d.path().join("b.txt"),
            vec!["--visualize".as_ref(), f.as_os_str()],
            "--visualize",
        ),
        (
            &d.path().join("b.txt"),
            vec!["--visualize".as_ref(), dotted.as_os_str()],
            "--visualize",
        ),
    ];
    for (out, extra, opt) in cases {
        let o = track(&f, out, &extra);
        assert_eq!(o.status.code(), Some(1), "{opt}: {}", stderr(&o));
        let e = stderr(&o);
        assert!(
            e.contains(&format!("Error: {opt} "))
                && e.contains("writing it would destroy the input"),
            "{opt}: {e}"
        );
        assert_eq!(snapshot(&f), before, "{opt}: the frames folder changed");
        assert!(!d.path().join("b.txt").exists());
    }

    // A video file as its own --output or --visualize.
    let y4m = d.path().join("v.y4m");
    std::fs::write(&y4m, y4m_bytes(2)).unwrap();
    let bytes = std::fs::read(&y4m).unwrap();
    for opt in ["--output", "--visualize"] {
        let mut args: Vec<&std::ffi::OsStr> = vec![
            "track".as_ref(),
            "--threads".as_ref(),
            "1".as_ref(),
            "--video".as_ref(),
            y4m.as_os_str(),
            "--init".as_ref(),
            "4,4,8,8".as_ref(),
        ];
        let other = d.path().join("o.txt");
        if opt == "--output" {
            args.extend(["--output".as_ref(), y4m.as_os_str()]);
        } else {
            args.extend([
                "--output".as_ref(),
                other.as_os_str(),
                "--visualize".as_ref(),
                y4m.as_os_str(),
            ]);
        }
        let o = ortrack(&args);
        assert_eq!(o.status.code(), Some(1), "{opt}: {}", stderr(&o));
        assert!(
            stderr(&o).contains("is the --video input"),
            "{opt}: {}",
            stderr(&o)
        );
        assert_eq!(std::fs::read(&y4m).unwrap(), bytes, "{opt}");
    }
}

/// A Y4M stream of `n` 32x32 grey frames.
fn y4m_bytes(n: usize) -> Vec<u8> {
    let mut v = b"YUV4MPEG2 W32 H32 F25:1 Ip A1:1 C420jpeg\n".to_vec();
    for i in 0..n {
        v.extend_from_slice(b"FRAME\n");
        v.extend(std::iter::repeat_n(60 + i as u8 * 20, 32 * 32));
        v.extend(std::iter::repeat_n(128u8, 2 * 16 * 16));
    }
    v
}

#[test]
fn a_stalled_stream_stops_on_the_first_sigterm_with_its_boxes() {
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("boxes.txt");
    for mode in [None, Some("--no-read-ahead"), Some("--realtime")] {
        let mut child = Command::new(env!("CARGO_BIN_EXE_ortrack"))
            .args([
                "track",
                "--threads",
                "1",
                "--video",
                "-",
                "--init",
                "4,4,8,8",
            ])
            .args(mode)
            .arg("--output")
            .arg(&out)
            .stdin(Stdio::piped())
            .stderr(Stdio::piped())
            .stdout(Stdio::null())
            .spawn()
            .unwrap();
        // Two frames, then the stream goes quiet (the pipe stays open).
        let mut stdin = child.stdin.take().unwrap();
        stdin.write_all(&y4m_bytes(2)).unwrap();
        stdin.flush().unwrap();
        std::thread::sleep(std::time::Duration::from_millis(2500));
        ortrack_testing::send_signal(&child, "-TERM");
        // It must exit on its own while the writer still holds the pipe open.
        let start = std::time::Instant::now();
        let status = loop {
            if let Some(s) = child.try_wait().unwrap() {
                break s;
            }
            if start.elapsed().as_secs() > 20 {
                let _ = child.kill();
                panic!("{mode:?}: still waiting for standard input 20 s after SIGTERM");
            }
            std::thread::sleep(std::time::Duration::from_millis(50));
        };
        drop(stdin);
        let mut err = String::new();
        std::io::Read::read_to_string(&mut child.stderr.take().unwrap(), &mut err).unwrap();
        assert_eq!(status.code(), Some(143), "{mode:?}: {err}");
        assert!(err.contains("interrupted by SIGTERM"), "{mode:?}: {err}");
        let lines = std::fs::read_to_string(&out).unwrap().lines().count();
        // Real time may drop a frame that arrives while the tracker is busy.
        assert!((1..=2).contains(&lines), "{mode:?}: {lines} boxes");
        assert_eq!(
            ortrack_testing::dir_names(d.path()),
            ["boxes.txt"],
            "{mode:?}"
        );
        std::fs::remove_file(&out).unwrap();
    }
}

/// A uav123-layout benchmark with sequences `a` (good, 3 frames) and, with
/// `broken`, `b` whose annotation is corrupt and whose frames are missing.
fn benchmark(root: &Path, broken: bool) {
    let anno = root.join("anno/UAV123");
    std::fs::create_dir_all(&anno).unwrap();
    std::fs::write(anno.join("a.txt"), "10,8,12,10\n10,8,12,10\n10,8,12,10\n").unwrap();
    frames(&root.join("data_seq/UAV123/a"), 3);
    if broken {
        std::fs::write(anno.join("b.txt"), "1,2,x,4\n").unwrap();
    }
}

fn eval(root: &Path, out: &Path, extra: &[&str]) -> Output {
    let mut args: Vec<&std::ffi::OsStr> = vec![
        "eval".as_ref(),
        "--benchmark".as_ref(),
        "synth".as_ref(),
        "--root".as_ref(),
        root.as_os_str(),
        "--output".as_ref(),
        out.as_os_str(),
        "--jobs".as_ref(),
        "1".as_ref(),
    ];
    args.extend(extra.iter().map(std::ffi::OsStr::new));
    ortrack(&args)
}

#[test]
fn eval_sequences_reads_only_the_selection() {
    let d = tempfile::tempdir().unwrap();
    benchmark(d.path(), true);
    let out = d.path().join("res");
    let o = eval(d.path(), &out, &["--sequences", "a"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(out.join("uav_a.txt").is_file());
    let o = eval(d.path(), &out, &["--sequences", "nope"]);
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("no sequence named 'nope'"),
        "{}",
        stderr(&o)
    );
}

#[test]
fn eval_refuses_a_results_folder_over_the_ground_truth() {
    let d = tempfile::tempdir().unwrap();
    benchmark(d.path(), false);
    let anno = d.path().join("anno/UAV123");
    let before = snapshot(&anno);
    for out in [anno.clone(), d.path().to_path_buf()] {
        let o = eval(d.path(), &out, &[]);
        assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
        assert!(
            stderr(&o).contains("is or contains the benchmark's ground truth"),
            "{}",
            stderr(&o)
        );
        assert_eq!(snapshot(&anno), before);
    }
}
