//! Video sources against FFmpeg's decoder (files and commands in
//! `tests/data/video/README.md`).
//!
//! Contract:
//! - decoded 4:2:0 planes are bit-exact with FFmpeg's (H.264 decoding is
//!   exact by the standard): every frame's CRC-32 matches `NAME.framecrc`,
//!   with one known exception in OpenH264 ([`KNOWN_DEVIATIONS`]);
//! - RGB is within 3 levels of FFmpeg's PNGs in every byte and within 1.5 of
//!   them on average. Both upsample chroma the same way (replication), but
//!   FFmpeg's default `swscale` path (x86 SIMD, unscaled YUV->RGB24) works
//!   in 16-bit intermediates and truncates, while ortrack rounds the exact
//!   matrix (14-bit fixed point, within one level of the real-valued
//!   result): measured on `baseline_faststart.mp4`, ortrack minus FFmpeg is
//!   0 in 7%, +1 in 70%, +2 in 22% and +3 in 0.7% of the bytes, never
//!   negative (mean +1.16);
//! - bad input is an error that names the file and what is wrong.

use std::path::{Path, PathBuf};

use ortrack::data::video::colour::{yuv420_to_rgb, ColourSpec, Matrix, Range, Yuv420};
use ortrack::data::video::{FrameSource, Mp4VideoWriter, VideoError};
use ortrack::data::FrameBuf;

fn data(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/video")
        .join(name)
}

/// CRC-32 (IEEE, as FFmpeg's `framehash -hash crc32`).
fn crc32(bytes: &[u8]) -> u32 {
    let mut crc = !0u32;
    for &b in bytes {
        crc ^= u32::from(b);
        for _ in 0..8 {
            crc = if crc & 1 == 1 {
                (crc >> 1) ^ 0xedb8_8320
            } else {
                crc >> 1
            };
        }
    }
    !crc
}

/// The per-frame CRCs of a `.framecrc` file.
fn framecrcs(name: &str) -> Vec<u32> {
    std::fs::read_to_string(data(name))
        .unwrap()
        .lines()
        .filter(|l| !l.starts_with('#'))
        .map(|l| u32::from_str_radix(l.rsplit(',').next().unwrap().trim(), 16).unwrap())
        .collect()
}

/// Decodes every frame of `name` and returns its planes' CRCs, timestamps and
/// the RGB frames.
fn decode_all(name: &str) -> (Vec<u32>, Vec<Option<f64>>, Vec<FrameBuf>) {
    let mut src = FrameSource::open(&data(name)).unwrap();
    let FrameSource::Mp4(m) = &mut src else {
        panic!("{name} is not read as MP4")
    };
    m.keep_planes(true);
    let (mut crcs, mut times, mut frames) = (Vec::new(), Vec::new(), Vec::new());
    while let Some(f) = src.next_frame().unwrap() {
        assert_eq!(f.index, frames.len());
        times.push(f.timestamp);
        frames.push(f.image.clone());
        let FrameSource::Mp4(m) = &src else {
            unreachable!()
        };
        crcs.push(crc32(m.last_planes()));
    }
    (crcs, times, frames)
}

/// Frames where OpenH264 is known to differ from FFmpeg: `(file, frame)`
/// (measured against FFmpeg's raw output).
/// - Non-reference B-frames of x264's High profile (bi-predicted, 8x8
///   transform): frame 9 of `high_316x188.mp4` has 31 of its 89,064 samples 1
///   or 2 levels off FFmpeg, all in the last six rows (motion vectors reaching
///   below the cropped edge); frame 5 of `high_bt709_full.mov` has 8 samples 1
///   or 2 levels off.
/// - The benchmark's clip `bench_high_640x360.mp4` (3 B-frames with pyramid):
///   B-frames 29, 41, 42, 46 and P-frame 47 (which predicts from a B-pyramid
///   reference), each in 5 to 31 of its 345,600 samples, all by one level.
///
/// Every other frame of every file, the main profile B-frames included, is
/// bit-exact. OpenH264's assembly and C++ paths give the same planes.
const KNOWN_DEVIATIONS: [(&str, usize); 7] = [
    ("high_316x188.mp4", 9),
    ("high_bt709_full.mov", 5),
    ("bench_high_640x360.mp4", 29),
    ("bench_high_640x360.mp4", 41),
    ("bench_high_640x360.mp4", 42),
    ("bench_high_640x360.mp4", 46),
    ("bench_high_640x360.mp4", 47),
];

#[test]
fn h264_planes_are_bit_exact_with_ffmpeg() {
    // (file, frames, frame rate, size); the reference CRCs are in NAME.framecrc.
    for (name, count, fps, size) in [
        ("baseline_faststart.mp4", 24, 25.0, (320, 192)),
        ("main_bframes_moov_at_end.mp4", 24, 25.0, (320, 192)),
        ("high_316x188.mp4", 24, 30000.0 / 1001.0, (316, 188)),
        ("high_bt709_full.mov", 24, 25.0, (320, 192)),
        ("bench_high_640x360.mp4", 48, 25.0, (640, 360)),
    ] {
        let (mut got, times, frames) = decode_all(name);
        let stem = name.rsplit_once('.').unwrap().0;
        let mut want = framecrcs(&format!("{stem}.framecrc"));
        assert_eq!(got.len(), count, "{name}: frame count");
        for &(_, frame) in KNOWN_DEVIATIONS.iter().filter(|d| d.0 == name) {
            assert_ne!(
                got[frame], want[frame],
                "{name} frame {frame} now matches: drop it from KNOWN_DEVIATIONS"
            );
            got[frame] = 0;
            want[frame] = 0;
        }
        assert_eq!(got, want, "{name}: decoded planes differ from FFmpeg's");
        for (i, t) in times.iter().enumerate() {
            // Container times are integers in the track's timescale: exact to 1 us.
            assert!(
                (t.unwrap() - i as f64 / fps).abs() < 1e-6,
                "{name} frame {i}: {t:?}"
            );
        }
        let (w, h) = size;
        assert_eq!((frames[0].width(), frames[0].height()), (w, h), "{name}");
    }
}

fn assert_close_to_png(frame: &FrameBuf, png: &str) {
    let want = FrameBuf::load(data("ffmpeg_png").join(png)).unwrap();
    assert_eq!(
        (frame.width(), frame.height()),
        (want.width(), want.height())
    );
    let (mut worst, mut sum) = (0u8, 0u64);
    for (a, b) in frame.as_raw().iter().zip(want.as_raw()) {
        worst = worst.max(a.abs_diff(*b));
        sum += u64::from(a.abs_diff(*b));
    }
    let mean = sum as f64 / frame.as_raw().len() as f64;
    assert!(
        worst <= 3 && mean <= 1.5,
        "{png}: max diff {worst}, mean {mean:.3}"
    );
}

#[test]
fn rgb_is_within_the_stated_tolerance_of_ffmpeg_pngs() {
    let (_, _, frames) = decode_all("baseline_faststart.mp4");
    assert_close_to_png(&frames[0], "baseline_faststart_000001.png");
    assert_close_to_png(&frames[23], "baseline_faststart_000024.png");
    // Declared BT.709 full range: converting it as BT.601 limited (the
    // undeclared default) would be off by far more than the tolerance.
    let (_, _, frames) = decode_all("high_bt709_full.mov");
    assert_close_to_png(&frames[11], "high_bt709_full_000012.png");
    let FrameSource::Mp4(m) = FrameSource::open(&data("high_bt709_full.mov")).unwrap() else {
        panic!()
    };
    assert_eq!(
        m.colour(),
        ColourSpec {
            matrix: Matrix::Bt709,
            range: Range::Full
        }
    );
}

#[test]
fn y4m_files_decode_with_their_declared_range() {
    for (name, w, h, range) in [
        ("clip_96x64.y4m", 96, 64, Range::Limited),
        ("full_95x63.y4m", 95, 63, Range::Full),
    ] {
        let mut src = FrameSource::open(&data(name)).unwrap();
        let FrameSource::Y4m(y) = &src else {
            panic!("{name} is not read as Y4M")
        };
        assert_eq!(y.header().colour.range, range);
        assert_eq!(src.frame_rate(), Some(25.0));
        let raw = std::fs::read(data(name)).unwrap();
        let header_len = raw.iter().position(|&b| b == b'\n').unwrap() + 1 + 6;
        let mut n = 0;
        while let Some(f) = src.next_frame().unwrap() {
            assert_eq!((f.image.width(), f.image.height()), (w, h));
            assert_eq!(f.timestamp, Some(n as f64 / 25.0));
            if n == 0 {
                // The first frame is the planes right after the header: check one
                // pixel against the conversion applied by hand.
                let (cw, ch) = (w.div_ceil(2), h.div_ceil(2));
                let p = &raw[header_len..header_len + w * h + 2 * cw * ch];
                let yuv = Yuv420 {
                    y: &p[..w * h],
                    u: &p[w * h..w * h + cw * ch],
                    v: &p[w * h + cw * ch..],
                    y_stride: w,
                    uv_stride: cw,
                    width: w,
                    height: h,
                };
                let mut rgb = vec![0; 3 * w * h];
                yuv420_to_rgb(
                    &yuv,
                    ColourSpec {
                        matrix: Matrix::Bt601,
                        range,
                    },
                    &mut rgb,
                );
                assert_eq!(f.image.as_raw(), &rgb[..]);
            }
            n += 1;
        }
        assert_eq!(n, 3);
    }
}

fn open_err(path: &Path) -> String {
    match FrameSource::open(path) {
        Ok(_) => panic!("{} opened", path.display()),
        Err(e) => e.to_string(),
    }
}

#[test]
fn other_codecs_are_named_with_the_y4m_pipe() {
    for (name, codec) in [("hevc.mp4", "HEVC"), ("vp9.mp4", "VP9"), ("av1.mp4", "AV1")] {
        let e = open_err(&data(name));
        assert!(e.contains(codec) && e.contains(name), "{e}");
        assert!(
            e.contains("-f yuv4mpegpipe - | ortrack track --video -"),
            "{e}"
        );
    }
    let e = open_err(&data("audio_only.m4a"));
    assert!(e.contains("no video track") && e.contains("soun"), "{e}");
}

/// Decodes `path` until the end or an error; returns the frames and the error.
fn decode_until_error(path: &Path) -> (usize, Option<VideoError>) {
    let mut src = match FrameSource::open(path) {
        Ok(s) => s,
        Err(e) => return (0, Some(e)),
    };
    let mut n = 0;
    loop {
        match src.next_frame() {
            Ok(Some(_)) => n += 1,
            Ok(None) => return (n, None),
            Err(e) => return (n, Some(e)),
        }
    }
}

#[test]
fn truncated_and_corrupt_files_are_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    // moov at the end, cut off: nothing to index.
    let full = std::fs::read(data("main_bframes_moov_at_end.mp4")).unwrap();
    let p = dir.path().join("cut_moov.mp4");
    std::fs::write(&p, &full[..full.len() - 200]).unwrap();
    let (n, e) = decode_until_error(&p);
    let e = e.expect("an error").to_string();
    assert_eq!(n, 0);
    assert!(e.contains("cut_moov.mp4") && e.contains("truncated"), "{e}");
    // moov first, media cut: frames up to the cut, then an error naming the frame.
    let full = std::fs::read(data("baseline_faststart.mp4")).unwrap();
    let p = dir.path().join("cut_media.mp4");
    std::fs::write(&p, &full[..full.len() / 2]).unwrap();
    let (n, e) = decode_until_error(&p);
    let e = e.expect("an error").to_string();
    assert!(n > 0 && n < 24, "{n} frames");
    assert!(
        e.contains("truncated") && e.contains(&format!("frame {n}")),
        "{e}"
    );
    // Not an MP4 at all, and an empty file.
    let p = dir.path().join("notes.mp4");
    std::fs::write(&p, b"hello, this is not a video").unwrap();
    assert!(open_err(&p).contains("not an MP4"), "{}", open_err(&p));
    std::fs::write(&p, b"").unwrap();
    let e = open_err(&p);
    assert!(
        e.contains("notes.mp4") && e.contains("the file is empty"),
        "{e}"
    );
    // A .y4m that is not one is named as such, not as a broken MP4.
    let y = dir.path().join("clip.y4m");
    std::fs::write(&y, b"\x00\x01 random bytes, no signature").unwrap();
    let e = open_err(&y);
    assert!(
        e.contains("clip.y4m") && e.contains("not a Y4M stream"),
        "{e}"
    );
    // A corrupt NAL unit mid-stream: garbage over the slice data of sample 12.
    let mut bad = full.clone();
    let FrameSource::Mp4(m) = FrameSource::open(&data("baseline_faststart.mp4")).unwrap() else {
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
    let (n, e) = decode_until_error(&p);
    let e = e.expect("an error").to_string();
    assert!(
        e.contains("corrupt.mp4") && e.contains(&format!("frame {n}")),
        "{n}: {e}"
    );
    assert!(n <= 12, "{n}");
}

#[test]
fn fuzzed_headers_never_panic() {
    // Every single-byte truncation of the index and a spread of byte flips in it.
    let full = std::fs::read(data("baseline_faststart.mp4")).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("f.mp4");
    let moov_end = 4000.min(full.len());
    for cut in (0..moov_end).step_by(37) {
        std::fs::write(&p, &full[..cut]).unwrap();
        let _ = decode_until_error(&p);
    }
    for at in (0..moov_end).step_by(13) {
        let mut b = full[..moov_end.max(full.len() / 4)].to_vec();
        b[at] ^= 0xa5;
        std::fs::write(&p, &b).unwrap();
        let _ = decode_until_error(&p);
    }
}

/// The frames of `baseline_faststart.mp4`.
fn source_frames() -> Vec<FrameBuf> {
    decode_all("baseline_faststart.mp4").2
}

fn write_video(frames: &[FrameBuf], path: &Path) {
    let file = std::fs::File::create(path).unwrap();
    let mut w = Mp4VideoWriter::new(std::io::BufWriter::new(file), 25.0);
    for f in frames {
        w.write(f).unwrap();
    }
    assert_eq!(w.frames(), frames.len());
    w.finish().unwrap();
}

#[test]
fn our_writer_round_trips_through_our_reader() {
    let frames = source_frames();
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("out.mp4");
    write_video(&frames, &p);
    let mut src = FrameSource::open(&p).unwrap();
    let mut n = 0;
    while let Some(f) = src.next_frame().unwrap() {
        assert_eq!(f.timestamp, Some(n as f64 / 25.0));
        // Lossy H.264 at the writer's quality: the picture survives on average.
        let mean = f
            .image
            .as_raw()
            .iter()
            .zip(frames[n].as_raw())
            .map(|(a, b)| f64::from(a.abs_diff(*b)))
            .sum::<f64>()
            / f.image.as_raw().len() as f64;
        assert!(mean < 6.0, "frame {n}: mean diff {mean}");
        n += 1;
    }
    assert_eq!(n, frames.len());
    // Odd sizes are cropped to even; a size change is an error.
    let odd = FrameBuf::filled(33, 17, [10, 200, 30]).unwrap();
    let mut w = Mp4VideoWriter::new(std::io::Cursor::new(Vec::new()), 10.0);
    w.write(&odd).unwrap();
    assert!(w
        .write(&FrameBuf::filled(40, 40, [0; 3]).unwrap())
        .unwrap_err()
        .to_string()
        .contains("40x40"));
    let bytes = w.finish().unwrap().into_inner();
    let p = dir.path().join("odd.mp4");
    std::fs::write(&p, bytes).unwrap();
    let mut src = FrameSource::open(&p).unwrap();
    let f = src.next_frame().unwrap().unwrap();
    assert_eq!((f.image.width(), f.image.height()), (32, 16));
    let px = f.image.view().pixel(5, 5);
    assert!(
        px.iter()
            .zip([10, 200, 30])
            .all(|(a, b)| a.abs_diff(b) <= 4),
        "{px:?}"
    );
}

#[test]
fn committed_writer_video_is_bit_exact_with_ffmpeg() {
    // Written once by `regenerate_writer_video`; FFmpeg decoded it to the CRCs.
    let mut src = FrameSource::open(&data("ortrack_writer.mp4")).unwrap();
    let FrameSource::Mp4(m) = &mut src else {
        panic!()
    };
    m.keep_planes(true);
    let want = framecrcs("ortrack_writer.framecrc");
    let mut got = Vec::new();
    while src.next_frame().unwrap().is_some() {
        let FrameSource::Mp4(m) = &src else {
            unreachable!()
        };
        got.push(crc32(m.last_planes()));
    }
    assert_eq!(got, want);
}

#[test]
#[ignore = "writes tests/data/video/ortrack_writer.mp4; run by hand, then make its .framecrc with FFmpeg"]
fn regenerate_writer_video() {
    write_video(&source_frames()[..12], &data("ortrack_writer.mp4"));
}
