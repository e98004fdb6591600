//! The synthetic occlusion benchmark, end to end on the tiny preset: determinism
//! across runs and thread counts, both layouts read back by a reader that follows
//! docs/spec.md, section 6 / the GOT-10k layout literally, and ground truth against the
//! per-pixel record of what was drawn.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use ortrack::data::synth::{self, Layout, Preset, SynthConfig, Visibility};

fn tiny(layout: Layout) -> SynthConfig {
    SynthConfig {
        layout,
        ..SynthConfig::preset(Preset::Tiny)
    }
}

/// Every file under `root`, by relative path, with its bytes.
fn tree(root: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    fn walk(root: &Path, dir: &Path, out: &mut BTreeMap<PathBuf, Vec<u8>>) {
        for e in std::fs::read_dir(dir).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                walk(root, &p, out);
            } else {
                out.insert(
                    p.strip_prefix(root).unwrap().to_path_buf(),
                    std::fs::read(&p).unwrap(),
                );
            }
        }
    }
    let mut out = BTreeMap::new();
    walk(root, root, &mut out);
    out
}

fn generate_in_pool(cfg: &SynthConfig, out: &Path, threads: usize) {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    pool.install(|| synth::generate(cfg, out)).unwrap();
}

#[test]
fn same_arguments_give_identical_bytes_for_any_thread_count() {
    for layout in [Layout::Uav123, Layout::Got10k] {
        let cfg = tiny(layout);
        let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
        generate_in_pool(&cfg, a.path(), 1);
        generate_in_pool(&cfg, b.path(), 3);
        let (ta, tb) = (tree(a.path()), tree(b.path()));
        assert_eq!(
            ta.keys().collect::<Vec<_>>(),
            tb.keys().collect::<Vec<_>>(),
            "{layout:?}: file lists differ"
        );
        for (k, v) in &ta {
            assert!(
                v == &tb[k],
                "{layout:?}: {} differs between runs",
                k.display()
            );
        }
        // Frames, annotations and the list for 3 sequences of 80 frames.
        let jpgs = ta
            .keys()
            .filter(|p| p.extension().is_some_and(|e| e == "jpg"))
            .count();
        assert_eq!(jpgs, 3 * 80);
        assert!(
            !ta.keys().any(|p| p.to_string_lossy().ends_with(".tmp")),
            "temporary files left"
        );
    }
    // A different seed gives different frames.
    let cfg = tiny(Layout::Uav123);
    let other = SynthConfig {
        seed: cfg.seed + 1,
        sequences: 1,
        ..cfg.clone()
    };
    let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    synth::generate(
        &SynthConfig {
            sequences: 1,
            ..cfg
        },
        a.path(),
    )
    .unwrap();
    synth::generate(&other, b.path()).unwrap();
    let f = Path::new("data_seq/UAV123/synth_0001/000001.jpg");
    assert_ne!(tree(a.path())[f], tree(b.path())[f]);
}

/// A box `x,y,w,h` or `None` for a `NaN` line, read as docs/spec.md, section 6 describes
/// UAV123 annotations (comma-separated, NaN where the target is absent).
type GtLine = Option<[f64; 4]>;

fn read_uav123_anno(path: &Path) -> Vec<GtLine> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .map(|l| {
            let v: Vec<f64> = l
                .split([',', '\t'])
                .map(|t| t.trim().parse::<f64>().unwrap())
                .collect();
            assert_eq!(v.len(), 4, "{}: line {l:?}", path.display());
            if v.iter().any(|x| x.is_nan()) {
                assert!(
                    v.iter().all(|x| x.is_nan()),
                    "{}: partly NaN line {l:?}",
                    path.display()
                );
                None
            } else {
                Some([v[0], v[1], v[2], v[3]])
            }
        })
        .collect()
}

#[test]
fn uav123_layout_reads_back() {
    let cfg = tiny(Layout::Uav123);
    let dir = tempfile::tempdir().unwrap();
    let summary = synth::generate(&cfg, dir.path()).unwrap();
    let root = dir.path();
    // The sequence list, in the format of shared/benchmarks/uav123.json.
    let list: serde_json::Value =
        serde_json::from_slice(&std::fs::read(root.join("synth.json")).unwrap()).unwrap();
    let list = list.as_array().unwrap();
    assert_eq!(list.len(), cfg.sequences);
    let (mut absent, mut present) = (0, 0);
    for (entry, s) in list.iter().zip(&summary.sequences) {
        let name = entry["name"].as_str().unwrap();
        assert_eq!(name, s.name);
        let (start, end) = (
            entry["startFrame"].as_u64().unwrap(),
            entry["endFrame"].as_u64().unwrap(),
        );
        let nz = entry["nz"].as_u64().unwrap() as usize;
        assert_eq!(
            (start, end, nz, entry["ext"].as_str().unwrap()),
            (1, cfg.frames as u64, 6, "jpg")
        );
        let gt = read_uav123_anno(&root.join(entry["anno_path"].as_str().unwrap()));
        assert_eq!(gt.len(), (end - start + 1) as usize);
        assert!(gt[0].is_some(), "{name}: the first frame must have a box");
        for (k, frame) in (start..=end).enumerate() {
            let img = root
                .join(entry["path"].as_str().unwrap())
                .join(format!("{frame:0nz$}.jpg"));
            if k % 20 == 0 || gt[k].is_none() {
                let im = image::open(&img).unwrap_or_else(|e| panic!("{}: {e}", img.display()));
                assert_eq!((im.width(), im.height()), (cfg.width, cfg.height));
            } else {
                assert!(img.is_file(), "{} missing", img.display());
            }
            match gt[k] {
                Some([x, y, w, h]) => {
                    present += 1;
                    assert!(w >= 1.0 && h >= 1.0 && x >= 0.0 && y >= 0.0);
                    assert!(
                        x + w <= cfg.width as f64 && y + h <= cfg.height as f64,
                        "{name} frame {frame}: box leaves the image"
                    );
                }
                None => absent += 1,
            }
        }
        assert!(!root
            .join(entry["path"].as_str().unwrap())
            .join(format!("{:0nz$}.jpg", end + 1))
            .exists());
        // Attributes: 12 comma-separated 0/1 flags on one line, as UAV123's att files.
        let att =
            std::fs::read_to_string(root.join(format!("anno/UAV123/att/{name}.txt"))).unwrap();
        let flags: Vec<&str> = att.trim_end().split(',').collect();
        assert_eq!(flags.len(), 12);
        assert!(flags.iter().all(|f| *f == "0" || *f == "1"));
        let want: Vec<&str> = s
            .attributes
            .flags()
            .iter()
            .map(|&b| if b { "1" } else { "0" })
            .collect();
        assert_eq!(flags, want);
        // Occlusion file: one `hidden,outside` pair per frame, consistent with NaN lines.
        let occ =
            std::fs::read_to_string(root.join(format!("anno/UAV123/occ/{name}.txt"))).unwrap();
        let occ: Vec<(f64, f64)> = occ
            .lines()
            .map(|l| {
                let (a, b) = l.split_once(',').unwrap();
                (a.parse().unwrap(), b.parse().unwrap())
            })
            .collect();
        assert_eq!(occ.len(), gt.len());
        for (k, &(hidden, outside)) in occ.iter().enumerate() {
            assert!((0.0..=1.0).contains(&hidden) && (0.0..=1.0).contains(&outside));
            // Both are rounded to 4 decimals (error <= 5e-5 each): a frame with a
            // box shows some of the target (hidden + outside < 1), a NaN frame none.
            if gt[k].is_some() {
                assert!(hidden + outside < 1.0 + 1e-4, "{name} frame {k}");
            } else {
                assert!(
                    hidden + outside > 1.0 - 1e-4,
                    "{name} frame {k}: NaN but {hidden},{outside}"
                );
            }
        }
        assert_eq!(s.absent_frames, gt.iter().filter(|g| g.is_none()).count());
    }
    // The tiny preset exercises both absent and present frames.
    assert!(
        absent > 0 && present > absent,
        "absent {absent}, present {present}"
    );
}

#[test]
fn got10k_layout_reads_back() {
    let cfg = tiny(Layout::Got10k);
    let dir = tempfile::tempdir().unwrap();
    synth::generate(&cfg, dir.path()).unwrap();
    let train = dir.path().join("train");
    let names: Vec<String> = std::fs::read_to_string(train.join("list.txt"))
        .unwrap()
        .lines()
        .map(String::from)
        .collect();
    assert_eq!(
        names,
        (0..cfg.sequences)
            .map(|i| cfg.sequence_name(i))
            .collect::<Vec<_>>()
    );
    let mut saw_partial_cover = false;
    for name in &names {
        let seq = train.join(name);
        let read = |f: &str| std::fs::read_to_string(seq.join(f)).unwrap();
        let gt: Vec<Vec<f64>> = read("groundtruth.txt")
            .lines()
            .map(|l| l.split(',').map(|t| t.parse::<f64>().unwrap()).collect())
            .collect();
        let absence: Vec<u8> = read("absence.label")
            .lines()
            .map(|l| l.parse().unwrap())
            .collect();
        let cover: Vec<u8> = read("cover.label")
            .lines()
            .map(|l| l.parse().unwrap())
            .collect();
        assert_eq!(
            (gt.len(), absence.len(), cover.len()),
            (cfg.frames, cfg.frames, cfg.frames)
        );
        for k in 0..cfg.frames {
            assert_eq!(gt[k].len(), 4);
            let valid = gt[k][2] > 0.0 && gt[k][3] > 0.0;
            // pytracking's GOT-10k loader: visible = !absence & cover > 0 & valid box.
            assert_eq!(absence[k] == 1, !valid, "{name} frame {k}");
            assert_eq!(cover[k] == 0, !valid, "{name} frame {k}");
            assert!(cover[k] <= 8);
            saw_partial_cover |= (1..8).contains(&cover[k]);
            assert!(seq.join(format!("{:08}.jpg", k + 1)).is_file());
        }
        assert!(!seq.join(format!("{:08}.jpg", cfg.frames + 1)).exists());
        let meta = read("meta_info.ini");
        let lines: Vec<&str> = meta.lines().collect();
        // pytracking reads the object class from line 5 of meta_info.ini.
        assert_eq!(lines[0], "[METAINFO]");
        assert!(lines[5].starts_with("object_class: "), "{meta}");
    }
    assert!(saw_partial_cover);
}

#[test]
fn ground_truth_matches_what_was_drawn() {
    let cfg = tiny(Layout::Uav123);
    let dir = tempfile::tempdir().unwrap();
    synth::generate(&cfg, dir.path()).unwrap();
    let (mut full_occlusion, mut partial, mut truncated) = (0, 0, 0);
    for i in 0..cfg.sequences {
        let seq = synth::render_sequence(&cfg, i).unwrap();
        let on_disk = read_uav123_anno(&dir.path().join(format!("anno/UAV123/{}.txt", seq.name)));
        assert_eq!(on_disk.len(), seq.frames.len());
        for (f, disk) in seq.frames.iter().zip(&on_disk) {
            let v: &Visibility = &f.visibility;
            let visible: Vec<(u32, u32)> = v.visible_pixels().collect();
            assert_eq!(visible.len() as u32, v.visible);
            assert!(v.visible <= v.in_view && v.in_view <= v.footprint);
            // NaN exactly when no target pixel is seen.
            assert_eq!(
                f.gt.is_none(),
                visible.is_empty(),
                "{} frame {}",
                seq.name,
                f.index
            );
            match f.gt {
                Some(b) => {
                    for &(x, y) in &visible {
                        assert!(
                            b.contains(x, y),
                            "{} frame {}: visible pixel ({x},{y}) outside {b:?}",
                            seq.name,
                            f.index
                        );
                    }
                    // The box is tight around the target's in-image extent
                    // (occluded parts included): each edge touches a target pixel.
                    let target: Vec<(u32, u32)> = (0..v.mask.len())
                        .filter(|&k| v.mask[k] != Visibility::BACKGROUND)
                        .map(|k| (v.x0 + k as u32 % v.w, v.y0 + k as u32 / v.w))
                        .collect();
                    assert_eq!(target.iter().map(|p| p.0).min(), Some(b.x));
                    assert_eq!(target.iter().map(|p| p.1).min(), Some(b.y));
                    assert_eq!(target.iter().map(|p| p.0).max(), Some(b.x + b.w - 1));
                    assert_eq!(target.iter().map(|p| p.1).max(), Some(b.y + b.h - 1));
                    assert_eq!(
                        *disk,
                        Some([b.x as f64, b.y as f64, b.w as f64, b.h as f64])
                    );
                    partial += usize::from(v.visible < v.in_view);
                    truncated += usize::from(v.in_view < v.footprint);
                }
                None => {
                    assert_eq!(*disk, None);
                    full_occlusion += usize::from(v.in_view > 0);
                }
            }
        }
        // The first frame shows the whole target, so a tracker can start.
        let f0 = &seq.frames[0].visibility;
        assert!(
            f0.visible == f0.footprint && f0.footprint > 0,
            "{}: frame 1 not fully visible",
            seq.name
        );
    }
    // The preset is not vacuous: it has fully and partly occluded frames and a
    // target partly out of view.
    assert!(
        full_occlusion > 0 && partial > 0 && truncated > 0,
        "full {full_occlusion}, partial {partial}, truncated {truncated}"
    );
}

#[test]
fn bad_arguments_are_errors_not_panics() {
    let bad = SynthConfig {
        width: 10,
        ..SynthConfig::preset(Preset::Tiny)
    };
    assert!(matches!(
        synth::generate(&bad, Path::new("/nonexistent/never")),
        Err(synth::SynthError::Config(_))
    ));
    assert!(synth::parse_size("640by360").is_err());
    assert_eq!(synth::parse_size("640x360").unwrap(), (640, 360));
    assert!("uav124".parse::<Layout>().is_err());
    let empty = tempfile::tempdir().unwrap();
    let cfg = SynthConfig {
        backgrounds: Some(empty.path().into()),
        ..SynthConfig::preset(Preset::Tiny)
    };
    assert!(matches!(
        synth::SynthAssets::load(&cfg),
        Err(synth::SynthError::NoImages(_))
    ));
}

#[test]
fn user_backgrounds_and_targets_are_used() {
    let assets = tempfile::tempdir().unwrap();
    let (bg, tg) = (assets.path().join("bg"), assets.path().join("tg"));
    std::fs::create_dir_all(&bg).unwrap();
    std::fs::create_dir_all(&tg).unwrap();
    // A striped ground and a magenta rectangle target with a transparent border.
    let ground = image::RgbImage::from_fn(300, 200, |x, y| {
        image::Rgb([(x % 50 * 5) as u8, 120, (y % 40 * 6) as u8])
    });
    ground.save(bg.join("g.png")).unwrap();
    let target = image::RgbaImage::from_fn(40, 30, |x, y| {
        let inside = (5..35).contains(&x) && (5..25).contains(&y);
        image::Rgba([255, 0, 255, if inside { 255 } else { 0 }])
    });
    target.save(tg.join("t.png")).unwrap();
    let cfg = SynthConfig {
        sequences: 1,
        frames: 12,
        backgrounds: Some(bg),
        targets: Some(tg),
        ..SynthConfig::preset(Preset::Tiny)
    };
    let seq = synth::render_sequence(&cfg, 0).unwrap();
    let f = &seq.frames[0];
    let b = f.gt.expect("first frame has a box");
    // A central target pixel is magenta (the user image), up to the frame's gain
    // (0.92..1.08 without a cloud event) and the dark outline at the edge.
    let (x, y) = (b.x + b.w / 2, b.y + b.h / 2);
    let p = f.image.get_pixel(x, y).0;
    assert!(
        p[0] > 180 && p[1] < 40 && p[2] > 180,
        "target pixel {p:?} at ({x},{y})"
    );
}

#[test]
fn every_bench_sequence_starts_with_the_whole_target_in_view() {
    // A tracker is initialised on frame 1: it must show the whole, unoccluded target.
    let cfg = SynthConfig::preset(Preset::Bench);
    let assets = synth::SynthAssets::default();
    for i in 0..cfg.sequences {
        let seq = synth::SequenceRenderer::new(&cfg, &assets, i).unwrap();
        let v = seq.render(0).visibility;
        assert!(
            v.footprint > 0 && v.visible == v.footprint,
            "{}: {v:?}",
            seq.name()
        );
    }
}
