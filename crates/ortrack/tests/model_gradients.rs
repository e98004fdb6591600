//! The candle network is trainable: every trainable parameter receives a non-zero
//! gradient (12- and 6-block configs, the full op set at reduced widths and crop
//! sizes), gradients agree with finite differences, and training mode updates the
//! BatchNorm running statistics.

use candle_core::{DType, Device, Tensor, Var};
use candle_nn::{VarBuilder, VarMap};
use ortrack::model::{OrTrack, OrTrackOutput};
use ortrack::network::{parameter_specs, BackboneFamily, ModelConfig, ParamKind};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// The real op set (patch embedding, pre-norm blocks, 4-stage conv/BN head on a 4x4
/// map) at reduced sizes so that a forward + backward takes milliseconds.
fn tiny(depth: usize) -> ModelConfig {
    tiny_of(BackboneFamily::Vit, depth)
}

/// [`tiny`] of either block family (EVA-02: q/v biases, SwiGLU, no final norm).
fn tiny_of(family: BackboneFamily, depth: usize) -> ModelConfig {
    ModelConfig {
        family,
        embed_dim: 64,
        depth,
        num_heads: 2,
        mlp_ratio: 4,
        patch_size: 16,
        template_size: 32,
        search_size: 64,
        head_channels: 32,
    }
}

/// A loss touching every output with fixed random weights (plain sums would be
/// blind to directions such as LayerNorm's mean).
fn loss(o: &OrTrackOutput, seed: u64) -> Tensor {
    let dev = o.score_map.device();
    let mut terms = Vec::new();
    for (i, t) in [
        o.backbone_feat(),
        &o.score_map,
        &o.size_map,
        &o.offset_map,
        &o.pred_boxes,
    ]
    .into_iter()
    .enumerate()
    {
        let r = rand_tensor(t.dims(), seed + i as u64, dev)
            .to_dtype(t.dtype())
            .unwrap();
        terms.push((t * r).unwrap().sum_all().unwrap());
    }
    let mut l = terms[0].clone();
    for t in &terms[1..] {
        l = (l + t).unwrap();
    }
    l
}

fn rand_tensor(shape: &[usize], seed: u64, dev: &Device) -> Tensor {
    use rand::Rng;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let n: usize = shape.iter().product();
    let v: Vec<f32> = (0..n).map(|_| rng.random_range(-1.0f32..1.0)).collect();
    Tensor::from_vec(v, shape, dev).unwrap()
}

fn inputs(cfg: &ModelConfig, b: usize, dtype: DType) -> (Tensor, Tensor) {
    let dev = Device::Cpu;
    let t = cfg.template_size;
    let s = cfg.search_size;
    (
        rand_tensor(&[b, 3, t, t], 100, &dev)
            .to_dtype(dtype)
            .unwrap(),
        rand_tensor(&[b, 3, s, s], 101, &dev)
            .to_dtype(dtype)
            .unwrap(),
    )
}

/// Overwrites every variable with seeded values (candle's own initialisers draw from an
/// unseeded RNG), so that each test sees the same network on every run.
fn seed_varmap(vm: &VarMap, seed: u64) {
    use rand::Rng;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let data = vm.data().lock().unwrap();
    let mut names: Vec<&String> = data.keys().collect();
    names.sort();
    for name in names {
        let v = &data[name];
        let shape = v.as_tensor().dims().to_vec();
        let n: usize = shape.iter().product();
        let mut u = || rng.random_range(-1.0f64..1.0);
        let vals: Vec<f64> = if name.ends_with("running_var") {
            (0..n).map(|_| 1.0 + 0.5 * u().abs()).collect()
        } else if shape.len() == 1 && name.ends_with(".weight") {
            (0..n).map(|_| 1.0 + 0.1 * u()).collect()
        } else if shape.len() == 1 {
            (0..n).map(|_| 0.1 * u()).collect()
        } else if name.contains("pos_embed") {
            (0..n).map(|_| 0.02 * u()).collect()
        } else {
            // Variance 1 / fan_in: activations keep their scale through the layers.
            let a = (3.0 / (n / shape[0]) as f64).sqrt();
            (0..n).map(|_| a * u()).collect()
        };
        let t = Tensor::from_vec(vals, shape.as_slice(), &Device::Cpu)
            .unwrap()
            .to_dtype(v.dtype())
            .unwrap();
        v.set(&t).unwrap();
    }
}

fn var(vm: &VarMap, name: &str) -> Var {
    vm.data()
        .lock()
        .unwrap()
        .get(name)
        .unwrap_or_else(|| panic!("{name} not in the VarMap"))
        .clone()
}

/// Conv biases directly followed by BatchNorm: with batch statistics their gradient
/// is exactly zero (BN subtracts the batch mean), so they are checked in eval mode.
fn feeds_batch_norm(name: &str) -> bool {
    name.starts_with("box_head.conv") && name.ends_with(".0.bias") && !name.contains("conv5")
}

fn coverage(family: BackboneFamily, depth: usize) {
    let cfg = tiny_of(family, depth);
    let dev = Device::Cpu;
    let vm = VarMap::new();
    let mut model = OrTrack::new(VarBuilder::from_varmap(&vm, DType::F32, &dev), &cfg).unwrap();
    seed_varmap(&vm, 11);
    model.set_drop_path_rate(0.1);
    let specs = parameter_specs(&cfg);
    // Every tensor of the network is in the VarMap under its PyTorch key, and nothing else.
    assert_eq!(vm.data().lock().unwrap().len(), specs.len());
    let (z, x) = inputs(&cfg, 2, DType::F32);

    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let train = model.forward_train(&z, &x, &mut rng).unwrap();
    let g_train = loss(&train, 1).backward().unwrap();
    let eval = model.forward(&z, &x).unwrap();
    let g_eval = loss(&eval, 1).backward().unwrap();

    let mut checked = 0;
    for s in &specs {
        let v = var(&vm, &s.name);
        let g = if s.kind == ParamKind::RunningStat {
            // Buffers: no gradient in either mode.
            assert!(
                g_train.get(v.as_tensor()).is_none(),
                "{} got a gradient",
                s.name
            );
            assert!(
                g_eval.get(v.as_tensor()).is_none(),
                "{} got a gradient",
                s.name
            );
            continue;
        } else if feeds_batch_norm(&s.name) {
            g_eval.get(v.as_tensor())
        } else {
            g_train.get(v.as_tensor())
        };
        let g = g.unwrap_or_else(|| panic!("depth {depth}: no gradient reaches {}", s.name));
        let n = g
            .abs()
            .unwrap()
            .sum_all()
            .unwrap()
            .to_scalar::<f32>()
            .unwrap();
        assert!(
            n.is_finite() && n > 0.0,
            "depth {depth}: gradient of {} is {n}",
            s.name
        );
        // Every output unit (row of a weight matrix / conv filter) gets a gradient: a
        // cut path through part of a fused tensor (q and k of `qkv`) cannot hide.
        if s.shape.len() >= 2 && s.shape[0] > 1 {
            let rows = g.flatten_from(1).unwrap().abs().unwrap().sum(1).unwrap();
            let rows = rows.to_vec1::<f32>().unwrap();
            let dead = rows.iter().filter(|&&r| r == 0.0).count();
            assert_eq!(
                dead, 0,
                "depth {depth}: {dead} rows of {} get no gradient",
                s.name
            );
        }
        checked += 1;
    }
    let trainable = specs
        .iter()
        .filter(|s| s.kind == ParamKind::Trainable)
        .count();
    assert_eq!(checked, trainable);
}

#[test]
fn every_trainable_parameter_gets_a_gradient_12_blocks() {
    coverage(BackboneFamily::Vit, 12);
}

#[test]
fn every_trainable_parameter_gets_a_gradient_6_blocks() {
    coverage(BackboneFamily::Vit, 6);
}

#[test]
fn every_trainable_eva_parameter_gets_a_gradient_12_blocks() {
    coverage(BackboneFamily::Eva, 12);
}

#[test]
fn every_trainable_eva_parameter_gets_a_gradient_6_blocks() {
    coverage(BackboneFamily::Eva, 6);
}

#[test]
fn gradients_match_finite_differences() {
    finite_differences(
        BackboneFamily::Vit,
        &[
            ("backbone.blocks.1.attn.qkv.weight", 1000),
            ("backbone.blocks.1.mlp.fc1.bias", 11),
            ("backbone.norm.bias", 9),
        ],
    );
}

#[test]
fn eva_gradients_match_finite_differences() {
    finite_differences(
        BackboneFamily::Eva,
        &[
            ("backbone.blocks.1.attn.qkv.weight", 1000),
            ("backbone.blocks.0.attn.q_bias", 7),
            ("backbone.blocks.1.attn.v_bias", 30),
            // Gate half (row 3) and value half (row 170 of 2 x 170) of the packed fc1.
            ("backbone.blocks.0.mlp.fc1.weight", 3 * 64 + 5),
            ("backbone.blocks.1.mlp.fc1.weight", 170 * 64 + 9),
            ("backbone.blocks.1.mlp.fc2.weight", 77),
        ],
    );
}

fn finite_differences(family: BackboneFamily, backbone: &[(&str, usize)]) {
    // float64 so that central differences are accurate to ~1e-8 relative.
    let cfg = tiny_of(family, 2);
    let dev = Device::Cpu;
    let vm = VarMap::new();
    let model = OrTrack::new(VarBuilder::from_varmap(&vm, DType::F64, &dev), &cfg).unwrap();
    seed_varmap(&vm, 12);
    let (z, x) = inputs(&cfg, 2, DType::F64);
    for train in [true, false] {
        let run = |seed: u64| -> f64 {
            let o = if train {
                model
                    .forward_train(&z, &x, &mut ChaCha8Rng::seed_from_u64(seed))
                    .unwrap()
            } else {
                model.forward(&z, &x).unwrap()
            };
            loss(&o, 1).to_scalar::<f64>().unwrap()
        };
        let o = if train {
            model
                .forward_train(&z, &x, &mut ChaCha8Rng::seed_from_u64(0))
                .unwrap()
        } else {
            model.forward(&z, &x).unwrap()
        };
        let grads = loss(&o, 1).backward().unwrap();
        for &(name, idx) in [
            ("backbone.patch_embed.proj.weight", 77),
            ("backbone.pos_embed_z", 5),
            ("backbone.blocks.0.norm1.weight", 3),
            ("box_head.conv1_ctr.0.weight", 123),
            ("box_head.conv2_size.1.weight", 4),
            ("box_head.conv4_offset.1.bias", 2),
            ("box_head.conv5_size.bias", 1),
            ("box_head.conv5_offset.weight", 7),
        ]
        .iter()
        .chain(backbone)
        {
            let v = var(&vm, name);
            let analytic = grads
                .get(v.as_tensor())
                .unwrap()
                .flatten_all()
                .unwrap()
                .to_vec1::<f64>()
                .unwrap()[idx];
            let orig = v
                .as_tensor()
                .flatten_all()
                .unwrap()
                .to_vec1::<f64>()
                .unwrap();
            let shape = v.as_tensor().dims().to_vec();
            let eps = 1e-5;
            let at = |delta: f64| {
                let mut w = orig.clone();
                w[idx] += delta;
                v.set(&Tensor::from_vec(w, shape.as_slice(), &dev).unwrap())
                    .unwrap();
                run(0)
            };
            let numeric = (at(eps) - at(-eps)) / (2.0 * eps);
            v.set(&Tensor::from_vec(orig, shape.as_slice(), &dev).unwrap())
                .unwrap();
            let err = (analytic - numeric).abs() / numeric.abs().max(1e-3);
            // f64 central differences with eps 1e-5: truncation error ~eps^2, far below 1e-5.
            assert!(
                err < 1e-5,
                "train={train} {name}[{idx}]: analytic {analytic} vs numeric {numeric}"
            );
        }
    }
}

#[test]
fn training_mode_updates_running_stats_and_drop_path_is_seeded() {
    let cfg = tiny(2);
    let dev = Device::Cpu;
    let vm = VarMap::new();
    let mut model = OrTrack::new(VarBuilder::from_varmap(&vm, DType::F32, &dev), &cfg).unwrap();
    let (z, x) = inputs(&cfg, 2, DType::F32);
    let rm = var(&vm, "box_head.conv1_ctr.1.running_mean");
    let before = rm.as_tensor().to_vec1::<f32>().unwrap();
    assert!(before.iter().all(|&v| v == 0.0));
    let e1 = model.forward(&z, &x).unwrap();
    assert_eq!(
        rm.as_tensor().to_vec1::<f32>().unwrap(),
        before,
        "eval mode changed running stats"
    );
    model
        .forward_train(&z, &x, &mut ChaCha8Rng::seed_from_u64(1))
        .unwrap();
    assert_ne!(
        rm.as_tensor().to_vec1::<f32>().unwrap(),
        before,
        "train mode left running stats"
    );
    // Eval output changes with the running statistics.
    let e2 = model.forward(&z, &x).unwrap();
    let d = (e1.score_map - e2.score_map)
        .unwrap()
        .abs()
        .unwrap()
        .sum_all()
        .unwrap()
        .to_scalar::<f32>()
        .unwrap();
    assert!(d > 0.0);

    // Stochastic depth: the same seed gives the same output, another seed (rate 0.5)
    // drops other branches.
    model.set_drop_path_rate(0.5);
    let feat = |seed: u64| {
        model
            .forward_train(&z, &x, &mut ChaCha8Rng::seed_from_u64(seed))
            .unwrap()
            .backbone
            .feat
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap()
    };
    assert_eq!(feat(3), feat(3));
    let base = feat(3);
    assert!(
        (4..40).any(|s| feat(s) != base),
        "drop path never changed the output"
    );
}
