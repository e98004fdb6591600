//! Writing sequences to disk in the UAV123 and GOT-10k layouts (every file is
//! written to a temporary name and renamed into place).

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use rayon::prelude::*;
use serde::Serialize;

use super::render::Visibility;
use super::{
    AttributeTracker, Attributes, Layout, OcclusionLevel, SequenceRenderer, SynthAssets,
    SynthConfig, SynthError,
};
use crate::cancel::StopFlag;

/// What was generated for one sequence.
#[derive(Clone, Debug, Serialize)]
pub struct SequenceSummary {
    /// Sequence name.
    pub name: String,
    /// Object class of the target.
    pub object_class: &'static str,
    /// Occlusion level.
    pub occlusion: OcclusionLevel,
    /// Number of frames.
    pub frames: usize,
    /// Frames without ground truth (target fully occluded or out of view).
    pub absent_frames: usize,
    /// Frames where an occluder hides part (not all) of the target.
    pub partially_occluded_frames: usize,
    /// Planned occluder crossings.
    pub planned_occlusions: usize,
    /// Measured UAV123 attributes.
    pub attributes: Attributes,
}

/// What [`generate`] wrote.
#[derive(Clone, Debug, Serialize)]
pub struct SynthSummary {
    /// The configuration.
    pub config: SynthConfig,
    /// One entry per sequence, in order.
    pub sequences: Vec<SequenceSummary>,
}

impl SynthSummary {
    /// Frames written in all.
    pub fn total_frames(&self) -> usize {
        self.sequences.iter().map(|s| s.frames).sum()
    }
}

/// Writes `bytes` to `path` atomically ([`crate::files::write_atomic`]).
pub(crate) fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), SynthError> {
    crate::files::write_atomic(path, bytes).map_err(|source| SynthError::Io {
        action: "cannot write",
        path: path.into(),
        source,
    })
}

fn mkdir(p: &Path) -> Result<(), SynthError> {
    crate::files::create_dir_all(p).map_err(|source| SynthError::Io {
        action: "cannot create directory",
        path: p.into(),
        source,
    })
}

/// Encodes an RGB image as baseline JPEG with the `jpeg-encoder` crate, the
/// generator's encoder (integer-only: the bytes do not depend on the CPU), with
/// 4:2:0 chroma subsampling at every quality, as libjpeg's defaults (and so
/// OpenCV's `imwrite` and most camera pipelines) give; it also halves the chroma
/// blocks to transform and code (the encoder's own default keeps full-resolution
/// chroma from quality 90 up).
pub fn encode_jpeg(
    image: &image::RgbImage,
    quality: u8,
) -> Result<Vec<u8>, Box<dyn std::error::Error + Send + Sync>> {
    let mut out = Vec::with_capacity((image.width() * image.height() / 4) as usize);
    let mut enc = jpeg_encoder::Encoder::new(&mut out, quality);
    enc.set_sampling_factor(jpeg_encoder::SamplingFactor::R_4_2_0);
    let (w, h) = (
        u16::try_from(image.width())?,
        u16::try_from(image.height())?,
    );
    enc.encode(image.as_raw(), w, h, jpeg_encoder::ColorType::Rgb)?;
    Ok(out)
}

/// GOT-10k cover level (0..=8) of a visible ratio: 0 for 0 %, 1..=7 for
/// (0,15], (15,30], ..., (75,90], (90,100) percent, 8 for fully visible.
pub fn cover_level(v: &Visibility) -> u8 {
    if v.visible == 0 {
        0
    } else if v.visible == v.footprint {
        8
    } else {
        // ceil(ratio / 0.15) in integers, at most 7.
        let num = v.visible as u64 * 100;
        let den = v.footprint as u64 * 15;
        num.div_ceil(den).clamp(1, 7) as u8
    }
}

/// `hidden,outside`: fractions of the whole target hidden by occluders and
/// outside the image (4 decimals).
fn occlusion_line(v: &Visibility) -> String {
    if v.footprint == 0 {
        return "0.0000,1.0000".into();
    }
    let fp = v.footprint as f64;
    format!(
        "{:.4},{:.4}",
        (v.in_view - v.visible) as f64 / fp,
        (v.footprint - v.in_view) as f64 / fp
    )
}

/// Refuses an empty `out` path (the current directory, which `read_dir`
/// cannot open under that name), and an `out` folder that exists and holds
/// anything: frames of an earlier run left beside the new ones would corrupt the
/// benchmark.
fn require_empty(out: &Path) -> Result<(), SynthError> {
    require_out_path(out)?;
    match std::fs::read_dir(out) {
        Ok(mut entries) => match entries.next() {
            Some(_) => Err(SynthError::NotEmpty(out.into())),
            None => Ok(()),
        },
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
        Err(source) => Err(SynthError::Io {
            action: "cannot read directory",
            path: out.into(),
            source,
        }),
    }
}

/// Refuses an empty output path.
fn require_out_path(out: &Path) -> Result<(), SynthError> {
    if out.as_os_str().is_empty() {
        return Err(SynthError::EmptyOutPath);
    }
    Ok(())
}

/// Refuses to clear `out` when `config`'s backgrounds or targets folder lies
/// inside it (clearing would delete the images the run is about to read).
/// Paths are compared canonicalized; a folder that does not exist holds nothing
/// to lose.
fn require_inputs_outside(config: &SynthConfig, out: &Path) -> Result<(), SynthError> {
    let Ok(out_canon) = std::fs::canonicalize(out) else {
        return Ok(());
    };
    for (what, dir) in [
        ("backgrounds", &config.backgrounds),
        ("targets", &config.targets),
    ] {
        let Some(dir) = dir else { continue };
        let Ok(canon) = std::fs::canonicalize(dir) else {
            continue;
        };
        if canon.starts_with(&out_canon) {
            return Err(SynthError::InputInsideOutput {
                what,
                input: dir.clone(),
                out: out.into(),
            });
        }
    }
    Ok(())
}

/// Removes everything inside `out` (the folder itself stays), for
/// `ortrack synth --force`. A missing folder is fine; an empty path, and an
/// `out` holding `config`'s backgrounds or targets folder, are refused before
/// anything is removed.
pub fn clear_output_dir(config: &SynthConfig, out: &Path) -> Result<(), SynthError> {
    require_out_path(out)?;
    require_inputs_outside(config, out)?;
    let Ok(entries) = std::fs::read_dir(out) else {
        return Ok(());
    };
    for e in entries {
        let e = e.map_err(|source| SynthError::Io {
            action: "cannot read directory",
            path: out.into(),
            source,
        })?;
        let p = e.path();
        let is_dir = e.file_type().is_ok_and(|t| t.is_dir());
        let r = if is_dir {
            std::fs::remove_dir_all(&p)
        } else {
            std::fs::remove_file(&p)
        };
        r.map_err(|source| SynthError::Io {
            action: "cannot remove",
            path: p,
            source,
        })?;
    }
    Ok(())
}

/// Generates `config` under `out` (see [`Layout`]) and returns what was written.
/// `out` must be empty or absent ([`clear_output_dir`] empties it).
pub fn generate(config: &SynthConfig, out: &Path) -> Result<SynthSummary, SynthError> {
    generate_with_progress(config, out, &|_| {}, &StopFlag::new())
}

/// [`generate`], calling `progress(1)` after each frame is written (from worker
/// threads; sequences are generated in parallel, each from its own stream, so
/// the files do not depend on the thread count). Before each frame it polls
/// `stop` ([`StopFlag::check`]: a signal, or [`StopFlag::request`]) and returns
/// [`SynthError::Interrupted`] once it is set; the frames written stay whole.
pub fn generate_with_progress(
    config: &SynthConfig,
    out: &Path,
    progress: &(dyn Fn(u64) + Sync),
    stop: &StopFlag,
) -> Result<SynthSummary, SynthError> {
    config.validate()?;
    require_empty(out)?;
    let assets = SynthAssets::load(config)?;
    mkdir(out)?;
    let sequences: Vec<SequenceSummary> = (0..config.sequences)
        .into_par_iter()
        .map(|i| write_sequence(config, &assets, i, out, progress, stop))
        .collect::<Result<_, _>>()?;
    match config.layout {
        Layout::Uav123 => {
            let list: Vec<serde_json::Value> = sequences
                .iter()
                .map(|s| {
                    serde_json::json!({
                        "name": s.name,
                        "path": format!("data_seq/UAV123/{}", s.name),
                        "startFrame": 1,
                        "endFrame": s.frames,
                        "nz": 6,
                        "ext": "jpg",
                        "anno_path": format!("anno/UAV123/{}.txt", s.name),
                        "object_class": s.object_class,
                    })
                })
                .collect();
            let json = serde_json::to_string_pretty(&list).expect("plain JSON values");
            write_atomic(&out.join("synth.json"), format!("{json}\n").as_bytes())?;
        }
        Layout::Got10k => {
            let mut list = String::new();
            for s in &sequences {
                writeln!(list, "{}", s.name).expect("write to String");
            }
            write_atomic(&out.join("train").join("list.txt"), list.as_bytes())?;
        }
    }
    Ok(SynthSummary {
        config: config.clone(),
        sequences,
    })
}

fn write_sequence(
    config: &SynthConfig,
    assets: &SynthAssets,
    index: usize,
    out: &Path,
    progress: &(dyn Fn(u64) + Sync),
    stop: &StopFlag,
) -> Result<SequenceSummary, SynthError> {
    let r = SequenceRenderer::new(config, assets, index)?;
    let name = r.name().to_string();
    let (class, level, planned) = (r.class(), r.level(), r.planned_occlusions());
    let (frame_dir, frame_name): (PathBuf, fn(usize) -> String) = match config.layout {
        Layout::Uav123 => (out.join("data_seq").join("UAV123").join(&name), |i| {
            format!("{:06}.jpg", i + 1)
        }),
        Layout::Got10k => (out.join("train").join(&name), |i| {
            format!("{:08}.jpg", i + 1)
        }),
    };
    mkdir(&frame_dir)?;
    let mut att = AttributeTracker::default();
    let (mut gt, mut occ, mut absence, mut cover) =
        (String::new(), String::new(), String::new(), String::new());
    let (mut absent, mut partial, mut frames) = (0, 0, 0);
    for f in r {
        // On SIGINT / SIGTERM or a stop request: stop before the next frame
        // (the frames written stay whole; the folder is then partial, and a
        // rerun needs --force).
        stop.check()?;
        att.observe(&f);
        let jpg =
            encode_jpeg(&f.image, config.jpeg_quality).map_err(|source| SynthError::Encode {
                sequence: name.clone(),
                frame: f.index + 1,
                source,
            })?;
        write_atomic(&frame_dir.join(frame_name(f.index)), &jpg)?;
        let v = &f.visibility;
        match (f.gt, config.layout) {
            (Some(b), Layout::Uav123) => writeln!(gt, "{},{},{},{}", b.x, b.y, b.w, b.h),
            (None, Layout::Uav123) => writeln!(gt, "NaN,NaN,NaN,NaN"),
            (Some(b), Layout::Got10k) => {
                writeln!(gt, "{}.0000,{}.0000,{}.0000,{}.0000", b.x, b.y, b.w, b.h)
            }
            (None, Layout::Got10k) => writeln!(gt, "0.0000,0.0000,0.0000,0.0000"),
        }
        .expect("write to String");
        writeln!(occ, "{}", occlusion_line(v)).expect("write to String");
        writeln!(absence, "{}", u8::from(f.gt.is_none())).expect("write to String");
        writeln!(cover, "{}", cover_level(v)).expect("write to String");
        absent += usize::from(f.gt.is_none());
        partial += usize::from(v.visible > 0 && v.visible < v.in_view);
        frames += 1;
        progress(1);
    }
    let attributes = att.finish();
    let flags: Vec<&str> = attributes
        .flags()
        .iter()
        .map(|&b| if b { "1" } else { "0" })
        .collect();
    match config.layout {
        Layout::Uav123 => {
            let anno = out.join("anno").join("UAV123");
            mkdir(&anno.join("att"))?;
            mkdir(&anno.join("occ"))?;
            write_atomic(&anno.join(format!("{name}.txt")), gt.as_bytes())?;
            write_atomic(
                &anno.join("att").join(format!("{name}.txt")),
                format!("{}\n", flags.join(",")).as_bytes(),
            )?;
            write_atomic(
                &anno.join("occ").join(format!("{name}.txt")),
                occ.as_bytes(),
            )?;
        }
        Layout::Got10k => {
            write_atomic(&frame_dir.join("groundtruth.txt"), gt.as_bytes())?;
            write_atomic(&frame_dir.join("absence.label"), absence.as_bytes())?;
            write_atomic(&frame_dir.join("cover.label"), cover.as_bytes())?;
            write_atomic(&frame_dir.join("occlusion.txt"), occ.as_bytes())?;
            let meta = format!(
                "[METAINFO]\nurl: synthetic\nbegin_time: 0\nend_time: {frames}\nanno_fps: 30Hz\nobject_class: {class}\n\
                 motion_class: moving\nmajor_class: {class}\nroot_class: object\nmotion_adverb: {}\nresolution: ({}, {})\n",
                level.name(),
                config.width,
                config.height
            );
            write_atomic(&frame_dir.join("meta_info.ini"), meta.as_bytes())?;
        }
    }
    Ok(SequenceSummary {
        name,
        object_class: class,
        occlusion: level,
        frames,
        absent_frames: absent,
        partially_occluded_frames: partial,
        planned_occlusions: planned,
        attributes,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn vis(footprint: u32, in_view: u32, visible: u32) -> Visibility {
        Visibility {
            x0: 0,
            y0: 0,
            w: 0,
            h: 0,
            mask: Vec::new(),
            footprint,
            in_view,
            visible,
        }
    }

    #[test]
    fn cover_levels_follow_got10k_bins() {
        assert_eq!(cover_level(&vis(100, 100, 0)), 0);
        assert_eq!(cover_level(&vis(100, 100, 1)), 1);
        assert_eq!(cover_level(&vis(100, 100, 15)), 1);
        assert_eq!(cover_level(&vis(100, 100, 16)), 2);
        assert_eq!(cover_level(&vis(100, 100, 90)), 6);
        assert_eq!(cover_level(&vis(100, 100, 91)), 7);
        assert_eq!(cover_level(&vis(100, 100, 99)), 7);
        assert_eq!(cover_level(&vis(100, 100, 100)), 8);
        assert_eq!(cover_level(&vis(100, 50, 50)), 4); // truncation counts too
    }

    #[test]
    fn occlusion_line_splits_hidden_and_outside() {
        assert_eq!(occlusion_line(&vis(200, 100, 50)), "0.2500,0.5000");
        assert_eq!(occlusion_line(&vis(0, 0, 0)), "0.0000,1.0000");
    }

    fn tiny(frames: usize) -> SynthConfig {
        SynthConfig {
            sequences: 1,
            frames,
            ..SynthConfig::preset(super::super::Preset::Tiny)
        }
    }

    #[test]
    fn an_empty_output_path_is_refused() {
        let cfg = tiny(2);
        assert!(matches!(
            generate(&cfg, Path::new("")),
            Err(SynthError::EmptyOutPath)
        ));
        assert!(matches!(
            clear_output_dir(&cfg, Path::new("")),
            Err(SynthError::EmptyOutPath)
        ));
        let msg = SynthError::EmptyOutPath.to_string();
        assert!(msg.contains("output folder path is empty"), "{msg}");
    }

    #[test]
    fn clearing_refuses_input_folders_inside_the_output() {
        let d = tempfile::tempdir().unwrap();
        let out = d.path().join("out");
        let bg = out.join("bg");
        std::fs::create_dir_all(&bg).unwrap();
        image::RgbImage::new(8, 8).save(bg.join("a.png")).unwrap();
        for (backgrounds, targets, what) in [
            (Some(bg.clone()), None, "backgrounds"),
            (None, Some(bg.clone()), "targets"),
            // Spelled another way: still the same folder.
            (Some(out.join(".").join("bg")), None, "backgrounds"),
        ] {
            let cfg = SynthConfig {
                backgrounds,
                targets,
                ..tiny(2)
            };
            match clear_output_dir(&cfg, &out) {
                Err(e @ SynthError::InputInsideOutput { .. }) => {
                    let msg = e.to_string();
                    assert!(msg.contains(what) && msg.contains("inside"), "{msg}");
                }
                other => panic!("expected InputInsideOutput, got {other:?}"),
            }
            assert!(bg.join("a.png").is_file(), "nothing removed");
        }
        // A folder outside the output is fine, and the output is cleared.
        let cfg = SynthConfig {
            backgrounds: Some(d.path().into()),
            ..tiny(2)
        };
        clear_output_dir(&cfg, &out).unwrap();
        assert_eq!(std::fs::read_dir(&out).unwrap().count(), 0);
    }

    #[test]
    fn a_stop_request_ends_the_generation_with_whole_frames() {
        let d = tempfile::tempdir().unwrap();
        let stop = StopFlag::new();
        let written = std::sync::atomic::AtomicU64::new(0);
        let progress = |n: u64| {
            if written.fetch_add(n, std::sync::atomic::Ordering::SeqCst) + n == 3 {
                stop.request();
            }
        };
        let e = generate_with_progress(&tiny(50), d.path(), &progress, &stop).unwrap_err();
        assert!(
            matches!(e, SynthError::Interrupted(i) if i.signal == 2),
            "{e:?}"
        );
        let frames = d.path().join("data_seq").join("UAV123").join("synth_0001");
        let jpgs: Vec<_> = std::fs::read_dir(&frames)
            .unwrap()
            .map(|e| e.unwrap().path())
            .collect();
        assert_eq!(jpgs.len(), 3, "{jpgs:?}");
        for p in jpgs {
            assert!(image::open(&p).is_ok(), "{} is whole", p.display());
        }
        // The process-wide flag is untouched: the next call runs.
        let d2 = tempfile::tempdir().unwrap();
        generate(&tiny(2), d2.path()).unwrap();
    }
}
