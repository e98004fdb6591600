//! Each benchmark reader on a miniature copy of its real layout, written here.

use std::fs;
use std::path::Path;

use ortrack::eval::datasets::{load, BenchmarkKind, DatasetError, LoadOptions};

fn touch(p: &Path) {
    fs::create_dir_all(p.parent().unwrap()).unwrap();
    fs::write(p, b"x").unwrap();
}

fn write(p: &Path, s: &str) {
    fs::create_dir_all(p.parent().unwrap()).unwrap();
    fs::write(p, s).unwrap();
}

fn gt_lines(n: usize) -> String {
    (0..n).map(|i| format!("{},{},10,20\n", 5 + i, 7)).collect()
}

#[test]
fn uav123_frame_ranges_attributes_and_names() {
    let d = tempfile::tempdir().unwrap();
    let r = d.path();
    // uav_bird1_2 is frames 775..=1477 of video bird1 (from the official table).
    write(
        &r.join("anno/UAV123/bird1_2.txt"),
        &(gt_lines(702) + "NaN,NaN,NaN,NaN\n"),
    );
    write(
        &r.join("anno/UAV123/att/bird1_2.txt"),
        "1,0,0,1,0,0,0,0,0,0,0,1\n",
    );
    for i in 775..=1477 {
        touch(&r.join(format!("data_seq/UAV123/bird1/{i:06}.jpg")));
    }
    let opts = LoadOptions {
        check_frames: true,
        sequences: vec!["bird1_2".into()],
    };
    let b = load(BenchmarkKind::Uav123, r, &opts).unwrap();
    assert_eq!(b.sequences.len(), 1);
    let s = &b.sequences[0];
    assert_eq!(s.name, "uav_bird1_2");
    assert_eq!(s.frames.len(), 703);
    assert!(s.frames[0].ends_with("data_seq/UAV123/bird1/000775.jpg"));
    assert!(s.ground_truth[702][0].is_nan()); // NaN rows are data
    assert_eq!(s.attributes, vec!["SV", "FM", "SOB"]);
    // A missing frame is named.
    fs::remove_file(r.join("data_seq/UAV123/bird1/001000.jpg")).unwrap();
    let e = load(BenchmarkKind::Uav123, r, &opts).unwrap_err();
    assert!(e.to_string().contains("001000.jpg"), "{e}");
    // Without frame checks the annotations alone are enough; the other 122
    // sequences' annotations are absent, so a full read names the first.
    let e = load(BenchmarkKind::Uav123, r, &LoadOptions::annotations_only()).unwrap_err();
    assert!(e.to_string().contains("bike1.txt"), "{e}");
    let e = load(
        BenchmarkKind::Uav123,
        r,
        &LoadOptions {
            check_frames: false,
            sequences: vec!["nope".into()],
        },
    )
    .unwrap_err();
    assert!(matches!(e, DatasetError::UnknownSequence { .. }), "{e}");
}

#[test]
fn uav123_10fps_uses_its_own_table() {
    let d = tempfile::tempdir().unwrap();
    let r = d.path();
    write(&r.join("anno/UAV123_10fps/bike2.txt"), &gt_lines(185));
    for i in 1..=185 {
        touch(&r.join(format!("data_seq/UAV123_10fps/bike2/{i:06}.jpg")));
    }
    let b = load(
        BenchmarkKind::Uav123_10fps,
        r,
        &LoadOptions {
            check_frames: true,
            sequences: vec!["uav_bike2".into()],
        },
    )
    .unwrap();
    assert_eq!(b.sequences[0].frames.len(), 185);
}

#[test]
fn uav123_layout_reads_any_sequences_and_names_strays() {
    let d = tempfile::tempdir().unwrap();
    let r = d.path();
    write(&r.join("anno/UAV123/synth_a.txt"), &gt_lines(3));
    // ortrack synth also writes per-frame occlusion fractions beside the annotations.
    write(&r.join("anno/UAV123/occ/synth_a.txt"), "0,0\n0.5,0\n1,0\n");
    write(
        &r.join("anno/UAV123/att/synth_a.txt"),
        "0 0 0 0 1 1 0 0 0 0 0 0\n",
    );
    for i in 1..=3 {
        touch(&r.join(format!("data_seq/UAV123/synth_a/{i:06}.png")));
    }
    let kind: BenchmarkKind = "synth".parse().unwrap();
    assert_eq!(kind, BenchmarkKind::Uav123Layout);
    let b = load(kind, r, &LoadOptions::with_frames()).unwrap();
    assert_eq!(b.sequences[0].name, "uav_synth_a");
    assert_eq!(b.sequences[0].attributes, vec!["FOC", "POC"]);
    assert_eq!(b.sequences[0].frames.len(), 3);
    fs::create_dir_all(r.join("data_seq/UAV123/stray")).unwrap();
    let e = load(kind, r, &LoadOptions::with_frames()).unwrap_err();
    assert!(e.to_string().contains("stray"), "{e}");
    write(&r.join("anno/UAV123/att/synth_a.txt"), "0 1\n");
    let e = load(kind, r, &LoadOptions::annotations_only()).unwrap_err();
    assert!(e.to_string().contains("expected 12 attribute flags"), "{e}");
}

#[test]
fn dtb70_and_otb() {
    let d = tempfile::tempdir().unwrap();
    let r = d.path();
    write(&r.join("Animal1/groundtruth_rect.txt"), &gt_lines(2));
    write(&r.join("Animal1/attributes.txt"), "1,0,1,0,0,0,0,0,0,0,1\n");
    touch(&r.join("Animal1/img/00001.jpg"));
    touch(&r.join("Animal1/img/00002.jpg"));
    let b = load(BenchmarkKind::Dtb70, r, &LoadOptions::with_frames()).unwrap();
    assert_eq!(b.sequences[0].attributes, vec!["SV", "OCC", "MB"]);
    let o = load(BenchmarkKind::Otb, r, &LoadOptions::with_frames()).unwrap();
    assert_eq!(o.sequences[0].frames.len(), 2);
    fs::remove_file(r.join("Animal1/img/00002.jpg")).unwrap();
    let e = load(BenchmarkKind::Dtb70, r, &LoadOptions::with_frames()).unwrap_err();
    assert!(e.to_string().contains("00002.jpg"), "{e}");
    let e = load(BenchmarkKind::Otb, r, &LoadOptions::with_frames()).unwrap_err();
    let msg = e.to_string();
    assert!(
        msg.contains("1 frames but 2 ground-truth boxes in ")
            && msg.contains("Animal1/groundtruth_rect.txt"),
        "{msg}"
    );
    fs::create_dir_all(r.join("notes")).unwrap();
    let e = load(BenchmarkKind::Dtb70, r, &LoadOptions::annotations_only()).unwrap_err();
    assert!(e.to_string().contains("notes"), "{e}");
}

#[test]
fn uavdt_and_visdrone() {
    let d = tempfile::tempdir().unwrap();
    let r = d.path();
    write(&r.join("anno/S0101_gt.txt"), &gt_lines(2));
    touch(&r.join("sequences/S0101/img000001.jpg"));
    touch(&r.join("sequences/S0101/img000002.jpg"));
    let b = load(BenchmarkKind::Uavdt, r, &LoadOptions::with_frames()).unwrap();
    assert_eq!(b.sequences[0].name, "S0101");
    let v = tempfile::tempdir().unwrap();
    let r = v.path();
    write(&r.join("annotations/uav0000014_00667_s.txt"), &gt_lines(1));
    write(
        &r.join("attributes/uav0000014_00667_s_attr.txt"),
        "0,0,0,0,1,0,0,0,1,0,0,0\n",
    );
    touch(&r.join("sequences/uav0000014_00667_s/img0000001.jpg"));
    let b = load(BenchmarkKind::VisDrone2018, r, &LoadOptions::with_frames()).unwrap();
    assert_eq!(b.sequences[0].attributes, vec!["FOC", "POC"]);
    fs::create_dir_all(r.join("sequences/extra")).unwrap();
    let e = load(
        BenchmarkKind::VisDrone2018,
        r,
        &LoadOptions::annotations_only(),
    )
    .unwrap_err();
    assert!(e.to_string().contains("extra"), "{e}");
}

#[test]
fn lasot_and_got10k_visibility() {
    let d = tempfile::tempdir().unwrap();
    let r = d.path();
    write(&r.join("airplane/airplane-1/groundtruth.txt"), &gt_lines(3));
    write(&r.join("airplane/airplane-1/full_occlusion.txt"), "0,1,0");
    write(&r.join("airplane/airplane-1/out_of_view.txt"), "0,0,1");
    let b = load(BenchmarkKind::Lasot, r, &LoadOptions::annotations_only()).unwrap();
    assert_eq!(
        b.sequences[0].target_visible,
        Some(vec![true, false, false])
    );
    let g = tempfile::tempdir().unwrap();
    let r = g.path();
    write(
        &r.join("val/GOT-10k_Val_000001/groundtruth.txt"),
        &gt_lines(2),
    );
    write(&r.join("val/GOT-10k_Val_000001/absence.label"), "0\n1\n");
    touch(&r.join("val/GOT-10k_Val_000001/00000001.jpg"));
    touch(&r.join("val/GOT-10k_Val_000001/00000002.jpg"));
    let b = load(BenchmarkKind::Got10kVal, r, &LoadOptions::with_frames()).unwrap();
    assert_eq!(b.sequences[0].target_visible, Some(vec![true, false]));
}

#[test]
fn flag_files_hold_only_0_and_1() {
    // A UAV123 attribute line of values that are no flags set nothing silently.
    let d = tempfile::tempdir().unwrap();
    let r = d.path();
    write(&r.join("anno/UAV123/synth_a.txt"), &gt_lines(3));
    let att = r.join("anno/UAV123/att/synth_a.txt");
    let kind = BenchmarkKind::Uav123Layout;
    for (line, want) in [
        ("nan,inf,-1,0.5,0,0,0,0,0,0,0,0\n", "\"nan\""),
        ("0,0,-1,0,0,0,0,0,0,0,0,0\n", "\"-1\""),
        ("0,0,0,0.5,0,0,0,0,0,0,0,0\n", "\"0.5\""),
        ("0,0,0,0,2,0,0,0,0,0,0,0\n", "\"2\""),
    ] {
        write(&att, line);
        let e = load(kind, r, &LoadOptions::annotations_only())
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("att/synth_a.txt:1: expected a flag, 0 or 1, found ") && e.contains(want),
            "{line}: {e}"
        );
    }
    write(&att, "0,0,0,0,1,1.0,0,0,0,0,0,0\n");
    let b = load(kind, r, &LoadOptions::annotations_only()).unwrap();
    assert_eq!(b.sequences[0].attributes, vec!["FOC", "POC"]);

    // GOT-10k: absence.label is 0/1; cover.label holds eighths, 0 to 8.
    let g = tempfile::tempdir().unwrap();
    let r = g.path();
    let seq = r.join("val/GOT-10k_Val_000001");
    write(&seq.join("groundtruth.txt"), &gt_lines(3));
    for (bad, line) in [("0\n2\n0\n", 2), ("0\n0\n-1\n", 3)] {
        write(&seq.join("absence.label"), bad);
        let e = load(
            BenchmarkKind::Got10kVal,
            r,
            &LoadOptions::annotations_only(),
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.contains(&format!("absence.label:{line}: expected a flag, 0 or 1")),
            "{bad:?}: {e}"
        );
    }
    write(&seq.join("absence.label"), "0\n1\n0\n");
    write(&seq.join("cover.label"), "8\n0\n5\n");
    let b = load(
        BenchmarkKind::Got10kVal,
        r,
        &LoadOptions::annotations_only(),
    )
    .unwrap();
    assert_eq!(b.sequences[0].target_visible, Some(vec![true, false, true]));
    write(&seq.join("cover.label"), "8\n0\n9\n");
    let e = load(
        BenchmarkKind::Got10kVal,
        r,
        &LoadOptions::annotations_only(),
    )
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("cover.label:3: expected an integer from 0 to 8"),
        "{e}"
    );
}

#[test]
fn a_listed_sequence_without_its_folder_is_named_as_missing() {
    let g = tempfile::tempdir().unwrap();
    let r = g.path();
    write(
        &r.join("val/GOT-10k_Val_000001/groundtruth.txt"),
        &gt_lines(2),
    );
    write(
        &r.join("val/list.txt"),
        "GOT-10k_Val_000001\nGOT-10k_Val_000002\n",
    );
    let e = load(
        BenchmarkKind::Got10kVal,
        r,
        &LoadOptions::annotations_only(),
    )
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("list.txt:2: sequence 'GOT-10k_Val_000002' is listed but its folder")
            && e.contains("does not exist"),
        "{e}"
    );
    assert!(!e.contains("stray"), "{e}");
    // LaSOT's testing_set.txt likewise.
    let d = tempfile::tempdir().unwrap();
    let r = d.path();
    write(&r.join("airplane/airplane-1/groundtruth.txt"), &gt_lines(3));
    write(&r.join("airplane/airplane-1/full_occlusion.txt"), "0,1,0");
    write(&r.join("airplane/airplane-1/out_of_view.txt"), "0,0,1");
    write(&r.join("testing_set.txt"), "airplane-1\nbear-4\n");
    let e = load(BenchmarkKind::Lasot, r, &LoadOptions::annotations_only())
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("testing_set.txt:2: sequence 'bear-4' is listed but its folder"),
        "{e}"
    );
}

#[test]
fn a_file_where_a_folder_is_expected_says_so() {
    let d = tempfile::tempdir().unwrap();
    let f = d.path().join("s1.txt");
    write(&f, "1,2,3,4\n");
    let e = ortrack::eval::datasets::read_anno_dir(&f)
        .unwrap_err()
        .to_string();
    assert!(e.contains("s1.txt is a file; expected a folder"), "{e}");
}
