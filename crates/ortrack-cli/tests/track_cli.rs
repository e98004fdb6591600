//! `ortrack track` end to end on the fixture sequence, and its behaviour on bad
//! input (clear error, non-zero exit, outputs complete up to the failing frame).

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn fixtures() -> PathBuf {
    ortrack_testing::fixtures()
}

fn seq_dir() -> PathBuf {
    fixtures().join("tracking/data_seq/UAV123/synth_public")
}

fn ckpt() -> PathBuf {
    // The 6-block model: the same code path as the 12-block one, half the cost.
    fixtures().join("checkpoints/ortrack_d_deit.pth.tar")
}

fn reference_boxes() -> Vec<[f64; 4]> {
    ortrack_testing::reference_track(&ortrack_testing::fixtures(), "deit6").boxes
}

fn track(frames: &Path, init: &str, out: &Path, extra: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_ortrack"))
        .arg("track")
        .arg("--checkpoint")
        .arg(ckpt())
        .arg("--frames")
        .arg(frames)
        .arg("--init")
        .arg(init)
        .arg("--output")
        .arg(out)
        .args(["--threads", "1"])
        .args(extra)
        .output()
        .unwrap()
}

/// A copy of the first `n` fixture frames in a temporary directory.
fn copy_frames(n: usize) -> tempfile::TempDir {
    let d = tempfile::tempdir().unwrap();
    for i in 1..=n {
        let name = format!("{i:06}.png");
        std::fs::copy(seq_dir().join(&name), d.path().join(&name)).unwrap();
    }
    d
}

const INIT: &str = "237,191,46,31";

#[test]
fn tracks_the_fixture_sequence_like_the_reference() {
    let Some(_) =
        ortrack_testing::full_fixtures("track_cli::tracks_the_fixture_sequence_like_the_reference")
    else {
        return;
    };
    let out = tempfile::tempdir().unwrap();
    let boxes = out.path().join("boxes.txt");
    let times = out.path().join("times.txt");
    let scores = out.path().join("scores.txt");
    let gif = out.path().join("vis.gif");
    let o = track(
        &seq_dir(),
        INIT,
        &boxes,
        &[
            "--times",
            times.to_str().unwrap(),
            "--scores",
            scores.to_str().unwrap(),
            "--visualize",
            gif.to_str().unwrap(),
        ],
    );
    let stderr = String::from_utf8_lossy(&o.stderr);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{stderr}");
    assert!(stdout.contains("tracked 30 frames"), "{stdout}");
    let got = ortrack::eval::results::read_boxes(&boxes).unwrap();
    let want = reference_boxes();
    assert_eq!(got.len(), 30);
    assert_eq!(got[0], want[0]);
    for (i, (g, w)) in got.iter().zip(&want).enumerate() {
        for k in 0..4 {
            // Same tolerance as the library's end-to-end test (float rounding
            // moves the reference by <= 0.0013 px; an argmax flip by > 1 px).
            assert!((g[k] - w[k]).abs() <= 1e-2, "frame {i}: {g:?} vs {w:?}");
        }
    }
    let t = std::fs::read_to_string(&times).unwrap();
    assert_eq!(t.lines().count(), 30);
    assert!(t.lines().all(|l| l.parse::<f64>().unwrap() > 0.0));
    let s: Vec<f32> = std::fs::read_to_string(&scores)
        .unwrap()
        .lines()
        .map(|l| l.parse().unwrap())
        .collect();
    assert_eq!(s.len(), 30);
    assert_eq!(s[0], 1.0);
    assert!(s[1..].iter().all(|&v| v > 0.0 && v < 1.0));
    let decoded = image::codecs::gif::GifDecoder::new(std::io::BufReader::new(
        std::fs::File::open(&gif).unwrap(),
    ))
    .unwrap();
    use image::AnimationDecoder;
    assert_eq!(decoded.into_frames().count(), 30);
}

#[test]
fn a_corrupt_frame_stops_with_the_earlier_output_complete() {
    let Some(_) = ortrack_testing::full_fixtures(
        "track_cli::a_corrupt_frame_stops_with_the_earlier_output_complete",
    ) else {
        return;
    };
    let d = copy_frames(8);
    std::fs::write(d.path().join("000006.png"), b"\x89PNG garbage").unwrap();
    let out = tempfile::tempdir().unwrap();
    let boxes = out.path().join("b.txt");
    let vis = out.path().join("vis");
    let o = track(
        d.path(),
        INIT,
        &boxes,
        &["--visualize", vis.to_str().unwrap()],
    );
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(stderr.contains("000006.png"), "{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
    let got = ortrack::eval::results::read_boxes(&boxes).unwrap();
    assert_eq!(got.len(), 5, "frames 1..5 were tracked before the failure");
    for (g, w) in got.iter().zip(reference_boxes()) {
        for k in 0..4 {
            // Float rounding only (see the sequence test above).
            assert!((g[k] - w[k]).abs() <= 1e-2, "{g:?} vs {w:?}");
        }
    }
    assert_eq!(std::fs::read_dir(&vis).unwrap().count(), 5);
}

#[test]
fn frames_of_another_size_stop_with_a_clear_error() {
    let Some(_) =
        ortrack_testing::full_fixtures("track_cli::frames_of_another_size_stop_with_a_clear_error")
    else {
        return;
    };
    let d = copy_frames(4);
    image::RgbImage::new(320, 180)
        .save(d.path().join("000005.png"))
        .unwrap();
    let out = tempfile::tempdir().unwrap();
    let boxes = out.path().join("b.txt");
    let o = track(d.path(), INIT, &boxes, &[]);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(stderr.contains("320x180"), "{stderr}");
    assert_eq!(ortrack::eval::results::read_boxes(&boxes).unwrap().len(), 4);
}

#[test]
fn bad_boxes_and_missing_frames_are_errors() {
    let Some(_) =
        ortrack_testing::full_fixtures("track_cli::bad_boxes_and_missing_frames_are_errors")
    else {
        return;
    };
    let d = copy_frames(2);
    let out = tempfile::tempdir().unwrap();
    let boxes = out.path().join("b.txt");
    for (init, needle) in [
        ("700,10,20,20", "outside"),
        ("10,10,0,20", "zero or negative"),
        ("nan,10,20,20", "non-finite"),
        ("1,2,3", "4 numbers"),
    ] {
        let o = track(d.path(), init, &boxes, &[]);
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{init}");
        assert!(stderr.contains(needle), "{init}: {stderr}");
        assert!(!stderr.contains("panicked"), "{stderr}");
    }
    let o = track(&d.path().join("nope"), INIT, &boxes, &[]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("nope"));
    let empty = tempfile::tempdir().unwrap();
    let o = track(empty.path(), INIT, &boxes, &[]);
    assert!(String::from_utf8_lossy(&o.stderr).contains("no .png/.jpg/.jpeg frames"));
}

/// `--precision int8` tracks like fp32: the bundled model on the demo sequence (which
/// it tracks: AUC 69.5 % in fp32, 69.2 % in int8, measured) scores within 2 AUC points.
/// (Not the fixture sequence: the bundled model's scores there hover around its hold
/// threshold, so any perturbation flips its state updates.) An engine without int8,
/// and an unknown precision, are refused with a clear error.
#[test]
fn int8_tracks_like_fp32_and_candle_refuses_it() {
    let out = tempfile::tempdir().unwrap();
    let auc = |precision: &str| {
        let o = Command::new(env!("CARGO_BIN_EXE_ortrack"))
            .args([
                "demo",
                "--json",
                "--threads",
                "1",
                "--precision",
                precision,
                "--out",
            ])
            .arg(out.path().join(precision))
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        j["auc"].as_f64().unwrap()
    };
    let (fp32, int8) = (auc("fp32"), auc("int8"));
    println!("demo AUC fp32 {fp32:.2} int8 {int8:.2}");
    assert!(
        (fp32 - int8).abs() < 2.0 && int8 > 60.0,
        "fp32 {fp32}, int8 {int8}"
    );

    let o = Command::new(env!("CARGO_BIN_EXE_ortrack"))
        .args(["track", "--frames"])
        .arg(seq_dir())
        .args([
            "--init",
            INIT,
            "--engine",
            "candle",
            "--precision",
            "int8",
            "--output",
        ])
        .arg(out.path().join("c.txt"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("fp32 only"), "{err}");
    assert!(!out.path().join("c.txt").exists());
    let o = Command::new(env!("CARGO_BIN_EXE_ortrack"))
        .args(["track", "--frames"])
        .arg(seq_dir())
        .args(["--init", INIT, "--precision", "int4", "--output"])
        .arg(out.path().join("d.txt"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("fp32, int8"), "{err}");
}

/// `ortrack synth` of one `frames`-frame 160x120 sequence into `root`; returns
/// its frames folder and its ground-truth boxes, one `x,y,w,h` line each.
fn synth_sequence(root: &Path, frames: usize) -> (PathBuf, Vec<String>) {
    let st = Command::new(env!("CARGO_BIN_EXE_ortrack"))
        .args([
            "synth",
            "--size",
            "160x120",
            "--sequences",
            "1",
            "--seed",
            "3",
        ])
        .args(["--frames", &frames.to_string()])
        .arg("--out")
        .arg(root)
        .status()
        .unwrap();
    assert!(st.success(), "ortrack synth");
    let gt = std::fs::read_to_string(root.join("anno/UAV123/synth_0001.txt")).unwrap();
    (
        root.join("data_seq/UAV123/synth_0001"),
        gt.lines().map(String::from).collect(),
    )
}

/// `ortrack track` with the bundled model (no fixtures needed).
fn track_bundled(frames: &Path, init: &str, extra: &[&std::ffi::OsStr]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_ortrack"))
        .arg("track")
        .arg("--frames")
        .arg(frames)
        .args(["--init", init, "--threads", "1"])
        .args(extra)
        .env("RUST_BACKTRACE", "0")
        .output()
        .unwrap()
}

#[test]
fn init_frame_skips_the_earlier_frames_of_a_folder_without_reading_them() {
    let d = tempfile::tempdir().unwrap();
    let (frames, gt) = synth_sequence(&d.path().join("s"), 5);
    // Frames 0 and 1 are unreadable: --init-frame 2 must not open them.
    std::fs::write(frames.join("000001.jpg"), b"").unwrap();
    std::fs::write(frames.join("000002.jpg"), b"not a jpeg").unwrap();
    let out = d.path().join("b.txt");
    let o = track_bundled(
        &frames,
        &gt[2],
        &[
            "--init-frame".as_ref(),
            "2".as_ref(),
            "--output".as_ref(),
            out.as_os_str(),
        ],
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let boxes = ortrack::eval::results::read_boxes(&out).unwrap();
    assert_eq!(boxes.len(), 3, "frames 2, 3 and 4");
    // Past the end: the count of frames the folder has.
    let o = track_bundled(
        &frames,
        &gt[2],
        &[
            "--init-frame".as_ref(),
            "9".as_ref(),
            "--output".as_ref(),
            out.as_os_str(),
        ],
    );
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(
        err.contains("--init-frame 9: the source has only 5 frame(s)"),
        "{err}"
    );
    // Frame 1 (0-based), the initial one, is read: its error names it.
    let o = track_bundled(
        &frames,
        &gt[1],
        &[
            "--init-frame".as_ref(),
            "1".as_ref(),
            "--output".as_ref(),
            out.as_os_str(),
        ],
    );
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(err.contains("000002.jpg"), "{err}");
}

#[test]
fn an_output_path_ending_in_a_slash_is_refused_before_tracking() {
    let d = tempfile::tempdir().unwrap();
    let (frames, gt) = synth_sequence(&d.path().join("s"), 3);
    let newdir = format!("{}/", d.path().join("newdir").display());
    let ok = d.path().join("b.txt");
    for extra in [
        vec!["--output", newdir.as_str()],
        vec!["--output", ok.to_str().unwrap(), "--times", newdir.as_str()],
        vec![
            "--output",
            ok.to_str().unwrap(),
            "--scores",
            newdir.as_str(),
        ],
    ] {
        let args: Vec<&std::ffi::OsStr> = extra.iter().map(|a| a.as_ref()).collect();
        let o = track_bundled(&frames, &gt[0], &args);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{extra:?}");
        assert!(
            err.contains("newdir/ names a folder (it ends in '/'); expected the path of a file"),
            "{extra:?}: {err}"
        );
        assert!(!err.contains("Not a directory"), "{err}");
        assert!(!d.path().join("newdir").exists(), "nothing is created");
        assert!(!ok.exists(), "no output is left");
    }
}
