//! `sample_target` and normalisation against the PyTorch/OpenCV reference
//! (`fixtures/preprocess`, fixtures README section 7): crops and masks
//! identical, geometry and `resize_factor` exact, normalised values bit-exact.

use ortrack::data::FrameBuf;
use ortrack::preprocess::{sample_target, Normalizer};
use ortrack_testing::le_f32s as f32s;
use safetensors::SafeTensors;

struct Fixture {
    frame: FrameBuf,
    json: serde_json::Value,
    tensors: Vec<u8>,
}

fn load() -> Fixture {
    let dir = ortrack_testing::fixtures().join("preprocess");
    let frame = FrameBuf::load(dir.join("frame.png")).unwrap();
    let json: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("preprocess.json")).unwrap()).unwrap();
    let tensors = std::fs::read(dir.join("preprocess.safetensors")).unwrap();
    Fixture {
        frame,
        json,
        tensors,
    }
}

fn tensor<'a>(st: &'a SafeTensors<'a>, name: &str) -> &'a [u8] {
    st.tensor(name)
        .unwrap_or_else(|e| panic!("{name}: {e}"))
        .data()
}

#[test]
fn crops_masks_and_geometry_are_identical_to_the_reference() {
    let Some(_) = ortrack_testing::full_fixtures(
        "preprocess_fixtures::crops_masks_and_geometry_are_identical_to_the_reference",
    ) else {
        return;
    };
    let fx = load();
    let st = SafeTensors::deserialize(&fx.tensors).unwrap();
    let frame = fx.frame.view();
    assert_eq!(
        (frame.width(), frame.height()),
        (
            fx.json["frame"]["W"].as_u64().unwrap() as usize,
            fx.json["frame"]["H"].as_u64().unwrap() as usize
        )
    );
    let norm = Normalizer::imagenet();
    let boxes = fx.json["boxes"].as_object().unwrap();
    assert_eq!(boxes.len(), 4);
    for (name, b) in boxes {
        let i = b["index"].as_u64().unwrap();
        let bbox: Vec<f64> = b["box_xywh"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect();
        let bbox = [bbox[0], bbox[1], bbox[2], bbox[3]];
        for kind in ["template", "search"] {
            let e = &b[kind];
            let what = format!("box{i} {name} {kind}");
            let factor = e["search_area_factor"].as_f64().unwrap();
            let out = e["output_sz"].as_u64().unwrap() as usize;
            let crop = sample_target(&frame, bbox, factor, out).unwrap();
            let g = crop.geometry;
            let int = |k: &str| e[k].as_i64().unwrap();
            assert_eq!(g.crop_size as i64, int("crop_sz"), "{what}");
            assert_eq!(
                (g.x1, g.y1, g.x2, g.y2),
                (int("x1"), int("y1"), int("x2"), int("y2")),
                "{what}"
            );
            assert_eq!(
                (g.pad_top, g.pad_bottom, g.pad_left, g.pad_right),
                (
                    int("pad_top") as usize,
                    int("pad_bottom") as usize,
                    int("pad_left") as usize,
                    int("pad_right") as usize
                ),
                "{what}"
            );
            let rows = g.image_rows();
            let cols = g.image_cols();
            assert_eq!(
                [rows.start as i64, rows.end as i64],
                [
                    e["image_slice_rows"][0].as_i64().unwrap(),
                    e["image_slice_rows"][1].as_i64().unwrap()
                ],
                "{what}"
            );
            assert_eq!(
                [cols.start as i64, cols.end as i64],
                [
                    e["image_slice_cols"][0].as_i64().unwrap(),
                    e["image_slice_cols"][1].as_i64().unwrap()
                ],
                "{what}"
            );
            // Exact: the same float64 division.
            assert_eq!(
                crop.resize_factor,
                e["resize_factor"].as_f64().unwrap(),
                "{what}"
            );

            let want_crop = tensor(&st, &format!("box{i}.{kind}.crop"));
            assert_eq!(crop.image.len(), want_crop.len(), "{what}");
            let diff = crop
                .image
                .iter()
                .zip(want_crop)
                .filter(|(a, b)| a != b)
                .count();
            assert_eq!(diff, 0, "{what}: {diff} crop bytes differ");

            let want_mask = tensor(&st, &format!("box{i}.{kind}.mask"));
            assert_eq!(crop.mask, want_mask, "{what}: mask");
            assert_eq!(
                crop.mask.iter().filter(|&&m| m == 1).count() as u64,
                e["mask_true_count"].as_u64().unwrap(),
                "{what}"
            );

            // Normalised tensor: first values bit-exact, and the float64 sum
            // (accumulated in the reference's CHW order) equal to rounding of a
            // 200k-term sum (1e-9 relative).
            let x = norm.normalize(&crop.image);
            let first: Vec<f32> = e["norm_first_values"]
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_f64().unwrap() as f32)
                .collect();
            assert_eq!(&x[..first.len()], &first[..], "{what}");
            let sum: f64 = x.iter().map(|&v| v as f64).sum();
            let want_sum = e["norm_sum_f64"].as_f64().unwrap();
            assert!(
                (sum - want_sum).abs() <= 1e-9 * want_sum.abs().max(1.0),
                "{what}: {sum} vs {want_sum}"
            );
        }
    }
}

#[test]
fn normalisation_is_bit_exact_on_every_level() {
    let Some(_) = ortrack_testing::full_fixtures(
        "preprocess_fixtures::normalisation_is_bit_exact_on_every_level",
    ) else {
        return;
    };
    let fx = load();
    let st = SafeTensors::deserialize(&fx.tensors).unwrap();
    let lut_crop = tensor(&st, "lut.crop");
    assert_eq!(lut_crop.len(), 16 * 16 * 3);
    let want = f32s(tensor(&st, "lut.norm"));
    let got = Normalizer::imagenet().normalize(lut_crop);
    // Every channel sees every level 0..=255 once.
    for c in 0..3 {
        let mut seen = [false; 256];
        for p in lut_crop.chunks_exact(3) {
            seen[p[c] as usize] = true;
        }
        assert!(seen.iter().all(|&s| s), "channel {c}");
    }
    for (i, (g, w)) in got.iter().zip(&want).enumerate() {
        assert_eq!(g.to_bits(), w.to_bits(), "element {i}: {g} vs {w}");
    }
}
