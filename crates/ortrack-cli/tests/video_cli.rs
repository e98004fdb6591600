//! `ortrack track --video` end to end with the bundled model on the test
//! videos of `crates/ortrack/tests/data/video` (see its README), and its
//! behaviour on bad input: a clear error, a non-zero exit, outputs complete
//! up to the failing frame and no temporary files left.
//!
//! Tolerance for the boxes against tracking FFmpeg's PNGs: 0.05 px. The PNGs
//! come from FFmpeg's accurate nearest-chroma conversion, which differs from
//! ortrack's by one level in 0.8% of the RGB bytes (rounding ties); that
//! moves the boxes by < 0.02 px, while any real difference (a frame out of
//! order, a wrong matrix or range, a frame decoded wrongly) moves them by
//! far more.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};

/// See the module comment.
const TOL_PX: f64 = 0.05;
const INIT: &str = "156,89,9,14";

fn data(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../ortrack/tests/data/video")
        .join(name)
}

fn ortrack(args: &[&str], stdin: Option<&[u8]>) -> Output {
    let mut child = Command::new(env!("CARGO_BIN_EXE_ortrack"))
        .arg("track")
        .args(["--threads", "1"])
        .args(args)
        .stdin(if stdin.is_some() {
            Stdio::piped()
        } else {
            Stdio::null()
        })
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    if let Some(bytes) = stdin {
        let mut pipe = child.stdin.take().unwrap();
        // The tracker may stop reading early on bad input; a broken pipe is fine.
        let _ = pipe.write_all(bytes);
    }
    child.wait_with_output().unwrap()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[test]
fn video_boxes_match_tracking_ffmpegs_pngs() {
    let dir = tempfile::tempdir().unwrap();
    for name in [
        "baseline_faststart.mp4",
        "main_bframes_moov_at_end.mp4",
        "high_bt709_full.mov",
    ] {
        let out = dir.path().join("boxes.txt");
        let o = ortrack(
            &[
                "--video",
                data(name).to_str().unwrap(),
                "--init",
                INIT,
                "--output",
                out.to_str().unwrap(),
            ],
            None,
        );
        assert!(o.status.success(), "{name}: {}", stderr(&o));
        let stem = name.rsplit_once('.').unwrap().0;
        let want =
            ortrack::eval::results::read_boxes(&data(&format!("{stem}.ffmpeg_png.boxes.txt")))
                .unwrap();
        let got = ortrack::eval::results::read_boxes(&out).unwrap();
        assert_eq!(got.len(), want.len(), "{name}");
        for (i, (g, w)) in got.iter().zip(&want).enumerate() {
            let d = g
                .iter()
                .zip(w)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max);
            assert!(d <= TOL_PX, "{name} frame {i}: {g:?} vs {w:?}");
        }
    }
}

#[test]
fn init_frame_max_frames_timestamps_and_mp4_visualisation() {
    let dir = tempfile::tempdir().unwrap();
    let (out, times, vis) = (
        dir.path().join("b.txt"),
        dir.path().join("t.txt"),
        dir.path().join("vis.mp4"),
    );
    let o = ortrack(
        &[
            "--video",
            data("high_316x188.mp4").to_str().unwrap(),
            "--init",
            INIT,
            "--init-frame",
            "5",
            "--max-frames",
            "4",
            "--output",
            out.to_str().unwrap(),
            "--times",
            times.to_str().unwrap(),
            "--visualize",
            vis.to_str().unwrap(),
            "--json",
        ],
        None,
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let b = ortrack::eval::results::read_boxes(&out).unwrap();
    assert_eq!(b.len(), 4);
    assert_eq!(b[0], [156.0, 89.0, 9.0, 14.0]);
    // frame,timestamp,seconds: 29.97 fps container times.
    let t: Vec<Vec<f64>> = std::fs::read_to_string(&times)
        .unwrap()
        .lines()
        .map(|l| l.split(',').map(|x| x.parse().unwrap()).collect())
        .collect();
    for (k, row) in t.iter().enumerate() {
        assert_eq!(row.len(), 3);
        assert_eq!(row[0], (5 + k) as f64);
        assert!(
            (row[1] - (5 + k) as f64 * 1001.0 / 30000.0).abs() < 1e-6,
            "{row:?}"
        );
    }
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(j["frame_indices"], serde_json::json!([5, 6, 7, 8]));
    assert_eq!(j["first_frame"], 5);
    assert!((j["timestamps"][0].as_f64().unwrap() - 5.0 * 1001.0 / 30000.0).abs() < 1e-6);
    // The annotated MP4 reads back: 4 frames of the (even) input size.
    let mut src = ortrack::data::FrameSource::open(&vis).unwrap();
    let mut n = 0;
    while let Some(f) = src.next_frame().unwrap() {
        assert_eq!((f.image.width(), f.image.height()), (316, 188));
        n += 1;
    }
    assert_eq!(n, 4);
    assert_eq!(
        ortrack_testing::dir_names(dir.path()),
        ["b.txt", "t.txt", "vis.mp4"]
    );
}

#[test]
fn y4m_from_standard_input() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("b.txt");
    let y4m = std::fs::read(data("clip_96x64.y4m")).unwrap();
    let args = [
        "--video",
        "-",
        "--init",
        "40,28,9,14",
        "--output",
        out.to_str().unwrap(),
        "--json",
    ];
    let o = ortrack(&args, Some(&y4m));
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(ortrack::eval::results::read_boxes(&out).unwrap().len(), 3);
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(j["timestamps"], serde_json::json!([0.0, 0.04, 0.08]));
    // Cut inside the last frame: an error naming it; the two complete frames' boxes kept.
    let o = ortrack(&args, Some(&y4m[..y4m.len() - 100]));
    assert!(!o.status.success());
    let e = stderr(&o);
    assert!(
        e.contains("standard input") && e.contains("inside frame 2"),
        "{e}"
    );
    assert_eq!(ortrack::eval::results::read_boxes(&out).unwrap().len(), 2);
    assert_eq!(ortrack_testing::dir_names(dir.path()), ["b.txt"]);
}

#[test]
fn bad_videos_are_clear_errors_and_keep_complete_outputs() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("b.txt");
    let run = |video: &Path| {
        ortrack(
            &[
                "--video",
                video.to_str().unwrap(),
                "--init",
                INIT,
                "--output",
                out.to_str().unwrap(),
            ],
            None,
        )
    };
    // Another codec: named, with the Y4M pipe; nothing written.
    let o = run(&data("hevc.mp4"));
    assert!(!o.status.success());
    let e = stderr(&o);
    assert!(e.contains("HEVC") && e.contains("yuv4mpegpipe"), "{e}");
    assert!(!out.exists());
    let o = run(&data("audio_only.m4a"));
    assert!(stderr(&o).contains("no video track"), "{}", stderr(&o));
    // A corrupt NAL unit in sample 12: an error naming the frame; the boxes
    // before it are complete.
    let mut bad = std::fs::read(data("baseline_faststart.mp4")).unwrap();
    let ortrack::data::FrameSource::Mp4(m) =
        ortrack::data::FrameSource::open(&data("baseline_faststart.mp4")).unwrap()
    else {
        panic!()
    };
    let (off, size) = m.sample_range(12).unwrap();
    for (i, b) in bad[off as usize + 4..(off + u64::from(size)) as usize]
        .iter_mut()
        .enumerate()
    {
        *b = if i % 3 == 0 { 0xff } else { 0x00 };
    }
    let p = dir.path().join("corrupt.mp4");
    std::fs::write(&p, &bad).unwrap();
    let o = run(&p);
    assert!(!o.status.success());
    let e = stderr(&o);
    let written = ortrack::eval::results::read_boxes(&out).unwrap().len();
    assert!(
        written > 0 && e.contains(&format!("frame {written}")),
        "{written} boxes: {e}"
    );
    assert!(
        e.contains(&format!("the {written} frame(s) before the failure")),
        "{e}"
    );
    // Truncated (moov at the end, cut): nothing to track, a clear error.
    let full = std::fs::read(data("main_bframes_moov_at_end.mp4")).unwrap();
    std::fs::write(&p, &full[..full.len() / 2]).unwrap();
    let e = stderr(&run(&p));
    assert!(e.contains("truncated"), "{e}");
    // A missing file and a bad --init-frame.
    assert!(stderr(&run(&dir.path().join("nope.mp4"))).contains("nope.mp4"));
    let o = ortrack(
        &[
            "--video",
            data("clip_96x64.y4m").to_str().unwrap(),
            "--init",
            "40,28,9,14",
            "--init-frame",
            "7",
            "--output",
            out.to_str().unwrap(),
        ],
        None,
    );
    assert!(
        stderr(&o).contains("--init-frame 7: the source has only 3 frame(s)"),
        "{}",
        stderr(&o)
    );
    let mut left = ortrack_testing::dir_names(dir.path());
    left.retain(|n| n != "b.txt" && n != "corrupt.mp4");
    assert!(left.is_empty(), "{left:?}");
}

#[test]
fn realtime_drops_what_it_cannot_keep_up_with_and_reports_latency() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("b.txt");
    let times = dir.path().join("t.txt");
    let o = ortrack(
        &[
            "--video",
            data("baseline_faststart.mp4").to_str().unwrap(),
            "--init",
            INIT,
            "--realtime",
            "--output",
            out.to_str().unwrap(),
            "--times",
            times.to_str().unwrap(),
            "--json",
        ],
        None,
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let frames = j["frames"].as_u64().unwrap();
    let dropped = j["dropped_frames"].as_u64().unwrap();
    // Every frame of the file is either tracked or dropped.
    assert_eq!(frames + dropped, 24, "{j}");
    assert!(j["latency_ms_mean"].as_f64().unwrap() > 0.0);
    assert!(j["latency_ms_max"].as_f64().unwrap() >= j["latency_ms_mean"].as_f64().unwrap());
    let idx: Vec<u64> = j["frame_indices"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_u64().unwrap())
        .collect();
    assert_eq!(idx[0], 0);
    assert!(idx.windows(2).all(|w| w[0] < w[1]), "{idx:?}");
    assert_eq!(
        ortrack::eval::results::read_boxes(&out).unwrap().len() as u64,
        frames
    );
    // Times lines carry the latency as a fourth column.
    let first = std::fs::read_to_string(&times).unwrap();
    assert_eq!(first.lines().next().unwrap().split(',').count(), 4);
}
