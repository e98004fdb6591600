//! Parity of the candle network with the PyTorch reference (fixtures README sections 5
//! and 6): both checkpoints, batch 1 and batch 3, every stored intermediate.

use candle_core::{Device, Tensor};
use ortrack::checkpoint::Weights;
use ortrack::model::OrTrack;
use ortrack::network::argmax_first;
use ortrack::network::{HeadMaps, TrackingNetwork};

struct Fixture {
    weights: Weights,
    raw: Vec<u8>,
}

impl Fixture {
    fn load() -> Self {
        let dir = ortrack_testing::fixtures().join("forward");
        let path = dir.join("forward.safetensors");
        Self {
            weights: Weights::load(&path).unwrap(),
            raw: std::fs::read(&path).unwrap(),
        }
    }

    fn get(&self, name: &str) -> (Vec<usize>, Vec<f32>) {
        let t = self
            .weights
            .get(name)
            .unwrap_or_else(|| panic!("fixture tensor {name}"));
        (t.shape.clone(), t.data.clone())
    }

    fn tensor(&self, name: &str) -> Tensor {
        let (s, d) = self.get(name);
        Tensor::from_vec(d, s, &Device::Cpu).unwrap()
    }

    /// `[B,H,W,3]` uint8 crops -> normalised `[B,3,H,W]` f32, `((x/255) - mean) / std`
    /// in float32 like the reference `Preprocessor`.
    fn normalised_u8(&self, name: &str) -> Tensor {
        let st = safetensors::SafeTensors::deserialize(&self.raw).unwrap();
        let v = st.tensor(name).unwrap();
        let &[b, h, w, c] = v.shape() else { panic!() };
        assert_eq!(c, 3);
        let mean = [0.485f32, 0.456, 0.406];
        let std = [0.229f32, 0.224, 0.225];
        let d = v.data();
        let mut out = vec![0f32; b * 3 * h * w];
        for bi in 0..b {
            for y in 0..h {
                for x in 0..w {
                    for ch in 0..3 {
                        let u = d[((bi * h + y) * w + x) * 3 + ch] as f32;
                        out[((bi * 3 + ch) * h + y) * w + x] = (u / 255.0 - mean[ch]) / std[ch];
                    }
                }
            }
        }
        Tensor::from_vec(out, (b, 3, h, w), &Device::Cpu).unwrap()
    }
}

fn max_abs_diff(ours: &Tensor, expected: &[f32], what: &str) -> f32 {
    let o = ours.flatten_all().unwrap().to_vec1::<f32>().unwrap();
    assert_eq!(o.len(), expected.len(), "{what}: element count");
    ortrack_testing::max_abs_diff(&o, expected)
}

fn check(ours: &Tensor, fx: &Fixture, name: &str, tol: f32) {
    let (shape, data) = fx.get(name);
    let mut ours_shape = ours.dims().to_vec();
    if name.ends_with("pred_boxes") {
        ours_shape.insert(1, 1); // reference [B, 1, 4] (one query), ours [B, 4]
    }
    assert_eq!(ours_shape, shape, "{name}: shape");
    let d = max_abs_diff(ours, &data, name);
    eprintln!("{name}: max |ours - reference| = {d:.3e} (tolerance {tol:.0e})");
    assert!(d <= tol, "{name}: max abs diff {d:e} > {tol:e}");
}

// Tolerances. The reference's own f32-vs-f64 differences (README section 6) are
// 4.9e-6 (backbone_feat), 2.5e-6 (score), 7.3e-7 (size), 8.3e-6 (offset), 3.6e-7
// (boxes); a correct f32 implementation with another summation order lands at the
// same level, so we allow about 10x that and stay within the bounds.
/// Token features (patch embedding, block outputs): |values| up to ~10, f32 sums over 768 terms.
const TOL_TOKENS: f32 = 1e-4;
/// backbone_feat after the final LayerNorm: reference f32 noise is 4.9e-6 (issue bound 1e-3).
const TOL_FEAT: f32 = 5e-5;
/// Sigmoid maps: reference f32 noise ≤ 2.5e-6 (issue bound 1e-4).
const TOL_SIGMOID_MAPS: f32 = 2.5e-5;
/// Raw offset map: reference f32 noise 8.3e-6; the bound for maps is 1e-4.
const TOL_OFFSET: f32 = 1e-4;
/// Boxes: reference f32 noise 3.6e-7, the bound 1e-5.
const TOL_BOXES: f32 = 1e-5;

fn run_model(tag: &str, ckpt: &str, fx: &Fixture) {
    let path = ortrack_testing::fixtures().join("checkpoints").join(ckpt);
    let mut model = OrTrack::load(&path, &Device::Cpu).unwrap();

    // Our normalisation of the uint8 crops reproduces the stored inputs bit for bit.
    let t3 = fx.normalised_u8("input.template_u8");
    let s3 = fx.normalised_u8("input.search_u8");
    let z = fx.tensor("input.template");
    let x = fx.tensor("input.search");
    assert_eq!(
        max_abs_diff(
            &t3.narrow(0, 0, 1).unwrap(),
            &fx.get("input.template").1,
            "t"
        ),
        0.0
    );
    assert_eq!(
        max_abs_diff(&s3.narrow(0, 0, 1).unwrap(), &fx.get("input.search").1, "s"),
        0.0
    );

    // Batch 1.
    let o = model.forward(&z, &x).unwrap();
    let p = format!("{tag}.b1");
    if fx.weights.get(&format!("{p}.patch_embed_x")).is_some() {
        check(
            &o.backbone.patch_embed_x,
            fx,
            &format!("{p}.patch_embed_x"),
            TOL_TOKENS,
        );
        check(
            &o.backbone.patch_embed_z,
            fx,
            &format!("{p}.patch_embed_z"),
            TOL_TOKENS,
        );
        check(
            &o.backbone.block_outputs[0],
            fx,
            &format!("{p}.block0_out"),
            TOL_TOKENS,
        );
        check(
            o.backbone.block_outputs.last().unwrap(),
            fx,
            &format!("{p}.block_last_out"),
            TOL_TOKENS,
        );
    }
    check(
        o.backbone_feat(),
        fx,
        &format!("{p}.backbone_feat"),
        TOL_FEAT,
    );
    check(
        &o.score_map,
        fx,
        &format!("{p}.score_map"),
        TOL_SIGMOID_MAPS,
    );
    check(&o.size_map, fx, &format!("{p}.size_map"), TOL_SIGMOID_MAPS);
    check(&o.offset_map, fx, &format!("{p}.offset_map"), TOL_OFFSET);
    check(&o.pred_boxes, fx, &format!("{p}.pred_boxes"), TOL_BOXES);

    // The TrackingNetwork interface gives the same maps; the box at the Hann-windowed
    // score reproduces the tracker's box.
    let mut maps = HeadMaps::default();
    TrackingNetwork::forward(
        &mut model,
        &z.flatten_all().unwrap().to_vec1::<f32>().unwrap(),
        &x.flatten_all().unwrap().to_vec1::<f32>().unwrap(),
        &mut maps,
    )
    .unwrap();
    assert_eq!(
        maps.score,
        o.score_map.flatten_all().unwrap().to_vec1::<f32>().unwrap()
    );
    let hann = fx.get("hann").1;
    let windowed: Vec<f32> = maps.score.iter().zip(&hann).map(|(s, h)| s * h).collect();
    let b = maps.box_at(argmax_first(&windowed));
    let expected = fx.get(&format!("{p}.pred_boxes_hann")).1;
    for (ours, exp) in b.iter().zip(&expected) {
        assert!(
            (ours - exp).abs() <= TOL_BOXES,
            "{p}.pred_boxes_hann: {ours} vs {exp}"
        );
    }

    // Batch 3.
    let o3 = model.forward(&t3, &s3).unwrap();
    let p = format!("{tag}.b3");
    check(
        &o3.score_map,
        fx,
        &format!("{p}.score_map"),
        TOL_SIGMOID_MAPS,
    );
    check(&o3.size_map, fx, &format!("{p}.size_map"), TOL_SIGMOID_MAPS);
    check(&o3.offset_map, fx, &format!("{p}.offset_map"), TOL_OFFSET);
    check(&o3.pred_boxes, fx, &format!("{p}.pred_boxes"), TOL_BOXES);
}

#[test]
fn ortrack_deit_matches_the_reference() {
    let Some(_) =
        ortrack_testing::full_fixtures("model_parity::ortrack_deit_matches_the_reference")
    else {
        return;
    };
    run_model("deit12", "ortrack_deit.pth.tar", &Fixture::load());
}

#[test]
fn ortrack_d_deit_matches_the_reference() {
    let Some(_) =
        ortrack_testing::full_fixtures("model_parity::ortrack_d_deit_matches_the_reference")
    else {
        return;
    };
    run_model("deit6", "ortrack_d_deit.pth.tar", &Fixture::load());
}
