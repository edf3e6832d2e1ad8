//! Shapes and values of the networks, invariances, losses, a short training run, save → load.

use candle_core::{DType, Device, Tensor};
use candle_nn::{Optimizer, VarBuilder, VarMap};
use pointclean_model::{fresh, loss, parameter_count, quaternion_to_rotation, Config, Head, PcpNet, Stage};

fn patches(b: usize, n: usize, seed: u64) -> Tensor {
    let mut r = pointclean_spatial::SplitMix64::new(seed);
    let v: Vec<f32> = (0..b * n * 3).map(|_| (r.uniform() * 2.0 - 1.0) as f32).collect();
    Tensor::from_vec(v, (b, n, 3), &Device::Cpu).unwrap()
}

fn values(t: &Tensor) -> Vec<f32> {
    t.flatten_all().unwrap().to_vec1::<f32>().unwrap()
}

#[test]
fn presets_have_the_documented_sizes() {
    let dev = Device::Cpu;
    let (_, vars) = fresh(&Config::paper(Stage::Denoise, Head::Center), 1, &dev).unwrap();
    let n = parameter_count(&vars);
    // Counted independently from the layer list in the issue (ResBlock = two linears + two BatchNorms, plus a
    // linear + BatchNorm shortcut when widths differ; linear last layers).
    let rb = |i: usize, o: usize| i * o + o + 2 * o + o * o + o + 2 * o + if i == o { 0 } else { i * o + o + 2 * o };
    let chain = |c0: usize, ws: &[usize]| ws.iter().fold((c0, 0), |(c, n), &w| (w, n + rb(c, w))).1;
    let lin = |i: usize, o: usize| i * o + o;
    let stn = |c: usize, out: usize| chain(c, &[64, 128, 1024]) + chain(1024, &[512, 256]) + lin(256, out);
    let want = stn(3, 4)
        + chain(3, &[64, 64])
        + stn(64, 64 * 64)
        + chain(64, &[64, 128, 1024])
        + chain(1024, &[512, 256])
        + lin(256, 3);
    assert_eq!(n, want, "paper preset");
    assert!((9_000_000..12_000_000).contains(&n), "paper preset has {n} parameters");
    let (_, vars) = fresh(&Config::fast(Stage::Denoise, Head::Dense), 1, &dev).unwrap();
    let n = parameter_count(&vars);
    assert!(n < 200_000, "fast preset has {n} parameters");
    for stage in [Stage::Outliers, Stage::Denoise] {
        for head in [Head::Center, Head::Dense] {
            let c = Config::tiny(stage, head);
            let (net, _) = fresh(&c, 2, &dev).unwrap();
            let out = net.forward_t(&patches(3, c.points, 1), false).unwrap();
            let want: Vec<usize> = match head {
                Head::Center => vec![3, c.outputs()],
                Head::Dense => vec![3, c.points, c.outputs()],
            };
            assert_eq!(out.prediction.dims(), &want[..]);
            if stage == Stage::Outliers {
                assert!(values(&out.prediction).iter().all(|p| (0.0..=1.0).contains(p)));
            }
        }
    }
}

#[test]
fn quaternions_give_proper_rotations() {
    let q = Tensor::new(
        &[[1f32, 0., 0., 0.], [0.3, -1.2, 0.5, 2.0], [5.0, 0.1, 0.1, -0.1]],
        &Device::Cpu,
    )
    .unwrap();
    let r = quaternion_to_rotation(&q).unwrap();
    let rtr = r.transpose(1, 2).unwrap().matmul(&r).unwrap();
    for (i, m) in rtr.to_vec3::<f32>().unwrap().iter().enumerate() {
        for a in 0..3 {
            for b in 0..3 {
                assert!((m[a][b] - (a == b) as u8 as f32).abs() < 1e-5, "RᵀR of {i}");
            }
        }
    }
    for m in r.to_vec3::<f32>().unwrap() {
        let det = m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1]) - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0]);
        assert!((det - 1.0).abs() < 1e-5, "det {det}");
    }
    // The identity quaternion, and a 90° turn about z: q = (cos 45°, 0, 0, sin 45°).
    let h = std::f32::consts::FRAC_1_SQRT_2;
    let r = quaternion_to_rotation(&Tensor::new(&[[h, 0., 0., h]], &Device::Cpu).unwrap())
        .unwrap()
        .to_vec3::<f32>()
        .unwrap();
    let want = [[0f32, -1., 0.], [1., 0., 0.], [0., 0., 1.]];
    for a in 0..3 {
        for b in 0..3 {
            assert!((r[0][a][b] - want[a][b]).abs() < 1e-6);
        }
    }
}

#[test]
fn pooled_features_are_permutation_invariant() {
    let c = Config::tiny(Stage::Denoise, Head::Center);
    let (net, _) = fresh(&c, 3, &Device::Cpu).unwrap();
    let x = patches(2, c.points, 4);
    let perm: Vec<u32> = (0..c.points as u32).rev().collect();
    let idx = Tensor::new(perm.as_slice(), &Device::Cpu).unwrap();
    let y = x.index_select(&idx, 1).unwrap();
    let a = net.forward_t(&x, false).unwrap();
    let b = net.forward_t(&y, false).unwrap();
    for (p, q) in values(&a.pooled).iter().zip(values(&b.pooled)) {
        assert!((p - q).abs() < 1e-5);
    }
    for (p, q) in values(&a.prediction).iter().zip(values(&b.prediction)) {
        assert!((p - q).abs() < 1e-5);
    }
}

#[test]
fn a_tiny_net_matches_a_hand_computation() {
    // No STN, one ResBlock 3→2 (with a shortcut), max pooling, no head block, linear 2→3; inference BatchNorm with
    // the initial statistics (mean 0, var 1, γ 1, β 0) is x / √(1 + ε).
    let c = Config {
        qstn: None,
        fstn: None,
        local: vec![2],
        global: vec![],
        head_widths: vec![],
        ..Config::tiny(Stage::Denoise, Head::Center)
    };
    let vars = VarMap::new();
    let net = PcpNet::new(&c, VarBuilder::from_varmap(&vars, DType::F32, &Device::Cpu)).unwrap();
    let set = |name: &str, v: Vec<f32>, shape: &[usize]| {
        let data = vars.data().lock().unwrap();
        data[name]
            .set(&Tensor::from_vec(v, shape, &Device::Cpu).unwrap())
            .unwrap();
    };
    set("local.0.l1.weight", vec![1., 0., -1., 0.5, 2., 0.], &[2, 3]);
    set("local.0.l1.bias", vec![0.1, -0.2], &[2]);
    set("local.0.l2.weight", vec![1., -1., 0.5, 1.], &[2, 2]);
    set("local.0.l2.bias", vec![0., 0.3], &[2]);
    set("local.0.ls.weight", vec![0., 1., 0., 1., 0., 1.], &[2, 3]);
    set("local.0.ls.bias", vec![0., 0.], &[2]);
    set("out.weight", vec![1., 0., 0., 1., 1., -1.], &[3, 2]);
    set("out.bias", vec![0.5, 0., -0.5], &[3]);
    let pts = [[0.2f32, -0.4, 0.6], [-1.0, 0.5, 0.25], [0.0, 0.0, 0.0]];
    let mut input = vec![0f32; c.points * 3];
    for (i, p) in pts.iter().enumerate() {
        input[i * 3..i * 3 + 3].copy_from_slice(p);
    }
    // The padding rows are zeros, like pts[2]: they produce the same row as pts[2].
    let got = values(
        &net.forward_t(&Tensor::from_vec(input, (1, c.points, 3), &Device::Cpu).unwrap(), false)
            .unwrap()
            .prediction,
    );
    let s = 1.0 / (1.0f64 + 1e-5).sqrt();
    let relu = |v: f64| v.max(0.0);
    let row = |p: &[f32; 3]| -> [f64; 2] {
        let p = p.map(|v| v as f64);
        let h1 = [relu((p[0] - p[2] + 0.1) * s), relu((0.5 * p[0] + 2.0 * p[1] - 0.2) * s)];
        let h2 = [(h1[0] - h1[1]) * s, (0.5 * h1[0] + h1[1] + 0.3) * s];
        let sc = [p[1] * s, (p[0] + p[2]) * s];
        [relu(h2[0] + sc[0]), relu(h2[1] + sc[1])]
    };
    let rows: Vec<[f64; 2]> = pts.iter().map(row).collect();
    let pooled = [0, 1].map(|k| rows.iter().map(|r| r[k]).fold(f64::NEG_INFINITY, f64::max));
    let want = [pooled[0] + 0.5, pooled[1], pooled[0] - pooled[1] - 0.5];
    for k in 0..3 {
        assert!((got[k] as f64 - want[k]).abs() < 1e-5, "{got:?} vs {want:?}");
    }
}

#[test]
fn losses_follow_the_paper() {
    let dev = Device::Cpu;
    // Centre head: prediction (0,0,0); targets at distances² 1 and 4 and a padding row at 0 that must not count.
    let pred = Tensor::new(&[[0f32, 0., 0.]], &dev).unwrap();
    let targets = Tensor::new(&[[[1f32, 0., 0.], [0., 2., 0.], [0., 0., 0.]]], &dev).unwrap();
    let mask = Tensor::new(&[[1f32, 1., 0.]], &dev).unwrap();
    let l = loss::nearest_farthest(&pred, &targets, &mask, None, 0.99)
        .unwrap()
        .to_scalar::<f32>()
        .unwrap();
    assert!((l - (0.99 * 1.0 + 0.01 * 4.0)).abs() < 1e-6, "{l}");
    // Dense head: two points, the second a padding row that is left out.
    let pred = Tensor::new(&[[[1f32, 0., 0.], [9., 9., 9.]]], &dev).unwrap();
    let pmask = Tensor::new(&[[1f32, 0.]], &dev).unwrap();
    let l = loss::nearest_farthest(&pred, &targets, &mask, Some(&pmask), 0.99)
        .unwrap()
        .to_scalar::<f32>()
        .unwrap();
    assert!((l - (0.99 * 0.0 + 0.01 * 5.0)).abs() < 1e-6, "{l}");
    let o = loss::outlier_l1(
        &Tensor::new(&[0.25f32, 0.9], &dev).unwrap(),
        &Tensor::new(&[0f32, 1.], &dev).unwrap(),
    )
    .unwrap();
    assert!((o.to_scalar::<f32>().unwrap() - 0.175).abs() < 1e-6);
    let b = loss::squared_distance(
        &Tensor::new(&[[1f32, 2., 2.]], &dev).unwrap(),
        &Tensor::new(&[[0f32, 0., 0.]], &dev).unwrap(),
        None,
    )
    .unwrap();
    assert!((b.to_scalar::<f32>().unwrap() - 9.0).abs() < 1e-6);
}

#[test]
fn the_chamfer_loss_scores_predictions_as_a_set() {
    let dev = Device::Cpu;
    // Two real rows and a padding row (far away; it must count neither as a prediction nor as a target). Targets
    // on a ridge and in the valley beside it.
    let targets = Tensor::new(&[[[0f32, 0., 1.], [0., 0., -1.], [0., 0., 0.]]], &dev).unwrap();
    let mask = Tensor::new(&[[1f32, 1., 0.]], &dev).unwrap();
    let value = |p: &[[f32; 3]; 3]| {
        let p = Tensor::new(&[*p], &dev).unwrap();
        loss::chamfer(&p, &targets, &mask).unwrap().to_scalar::<f32>().unwrap()
    };
    // Both at the mean: each is 1 from its nearest target, each target 1 from its nearest prediction.
    let mean = [[0f32, 0., 0.], [0., 0., 0.], [5., 5., 5.]];
    assert!((value(&mean) - 2.0).abs() < 1e-6, "{}", value(&mean));
    // Spread over both, in the wrong order: L_b would be 4 per row, the set is exact.
    let swapped = [[0f32, 0., -1.], [0., 0., 1.], [5., 5., 5.]];
    assert!(value(&swapped).abs() < 1e-6, "{}", value(&swapped));
    let l_b = loss::squared_distance(&Tensor::new(&[swapped], &dev).unwrap(), &targets, Some(&mask)).unwrap();
    assert!((l_b.to_scalar::<f32>().unwrap() - 4.0).abs() < 1e-6);
    // Its gradient is the finite difference's.
    let start = [[0.1f32, 0.2, 0.3], [-0.2, 0.1, -0.4], [5., 5., 5.]];
    let var = candle_core::Var::from_tensor(&Tensor::new(&[start], &dev).unwrap()).unwrap();
    let grads = loss::chamfer(var.as_tensor(), &targets, &mask)
        .unwrap()
        .backward()
        .unwrap();
    let g = grads
        .get(var.as_tensor())
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1::<f32>()
        .unwrap();
    let h = 1e-3f32;
    for i in 0..9 {
        let (mut up, mut down) = (start, start);
        up[i / 3][i % 3] += h;
        down[i / 3][i % 3] -= h;
        let fd = (value(&up) - value(&down)) / (2.0 * h);
        assert!(
            (g[i] - fd).abs() < 1e-2,
            "component {i}: gradient {} against {fd}",
            g[i]
        );
    }
    assert!(
        g[6..].iter().all(|&x| x == 0.0),
        "the padding row has no gradient: {g:?}"
    );
}

/// A toy denoising task: patches of points on a plane z = 0 with the centre lifted by h; the target is the plane.
fn toy_batch(b: usize, n: usize, seed: u64) -> (Tensor, Tensor, Tensor) {
    let mut r = pointclean_spatial::SplitMix64::new(seed);
    let mut x = vec![0f32; b * n * 3];
    let mut t = vec![0f32; b * n * 3];
    for i in 0..b {
        let h = (r.uniform() * 0.6 - 0.3) as f32;
        for j in 0..n {
            let (u, v) = (
                (r.uniform() * 2.0 - 1.0) as f32 * 0.7,
                (r.uniform() * 2.0 - 1.0) as f32 * 0.7,
            );
            let o = (i * n + j) * 3;
            // Patch centred on the lifted centre: neighbours sit at -h.
            x[o..o + 3].copy_from_slice(&[u, v, if j == 0 { 0.0 } else { -h }]);
            t[o..o + 3].copy_from_slice(&[u, v, -h]);
        }
        x[i * n * 3..i * n * 3 + 2].copy_from_slice(&[0.0, 0.0]);
    }
    let dev = Device::Cpu;
    (
        Tensor::from_vec(x, (b, n, 3), &dev).unwrap(),
        Tensor::from_vec(t, (b, n, 3), &dev).unwrap(),
        Tensor::ones((b, n), DType::F32, &dev).unwrap(),
    )
}

#[test]
fn a_few_hundred_steps_reduce_the_loss() {
    let c = Config::tiny(Stage::Denoise, Head::Center);
    let (net, vars) = fresh(&c, 5, &Device::Cpu).unwrap();
    let mut opt = candle_nn::AdamW::new(
        vars.all_vars(),
        candle_nn::ParamsAdamW {
            lr: 3e-3,
            weight_decay: 0.0,
            ..Default::default()
        },
    )
    .unwrap();
    let (vx, vt, vm) = toy_batch(64, c.points, 999);
    let eval = |net: &PcpNet| {
        let p = net.forward_t(&vx, false).unwrap().prediction;
        loss::nearest_farthest(&p, &vt, &vm, None, 0.99)
            .unwrap()
            .to_scalar::<f32>()
            .unwrap()
    };
    let before = eval(&net);
    for step in 0..300 {
        let (x, t, m) = toy_batch(32, c.points, step);
        let p = net.forward_t(&x, true).unwrap().prediction;
        let l = loss::nearest_farthest(&p, &t, &m, None, 0.99).unwrap();
        opt.backward_step(&l).unwrap();
    }
    let after = eval(&net);
    assert!(after < before / 3.0, "validation loss {before} → {after}");
}

#[test]
fn save_then_load_gives_bit_identical_outputs() {
    let tmp = tempfile::tempdir().unwrap();
    for head in [Head::Center, Head::Dense] {
        let c = Config::tiny(Stage::Outliers, head);
        let (net, vars) = fresh(&c, 6, &Device::Cpu).unwrap();
        // Make the BatchNorm statistics non-trivial first.
        for _ in 0..3 {
            net.forward_t(&patches(8, c.points, 7), true).unwrap();
        }
        let path = tmp.path().join("w.safetensors");
        vars.save(&path).unwrap();
        let vb = unsafe { VarBuilder::from_mmaped_safetensors(&[&path], DType::F32, &Device::Cpu).unwrap() };
        let loaded = PcpNet::new(&c, vb).unwrap();
        let x = patches(4, c.points, 8);
        let a = values(&net.forward_t(&x, false).unwrap().prediction);
        let b = values(&loaded.forward_t(&x, false).unwrap().prediction);
        assert_eq!(a, b);
    }
    // The same seed gives the same weights.
    let c = Config::tiny(Stage::Denoise, Head::Dense);
    let x = patches(2, c.points, 9);
    let (a, _) = fresh(&c, 11, &Device::Cpu).unwrap();
    let (b, _) = fresh(&c, 11, &Device::Cpu).unwrap();
    assert_eq!(
        values(&a.forward_t(&x, false).unwrap().prediction),
        values(&b.forward_t(&x, false).unwrap().prediction)
    );
}

#[test]
fn folded_batch_norm_gives_the_same_outputs() {
    for (stage, head) in [
        (Stage::Denoise, Head::Center),
        (Stage::Outliers, Head::Dense),
        (Stage::Denoise, Head::Dense),
    ] {
        let c = Config::tiny(stage, head);
        let (net, _) = fresh(&c, 12, &Device::Cpu).unwrap();
        // Non-trivial running statistics.
        for i in 0..5 {
            net.forward_t(&patches(16, c.points, 20 + i), true).unwrap();
        }
        let folded = net.folded().unwrap();
        let x = patches(4, c.points, 30);
        let a = values(&net.forward_t(&x, false).unwrap().prediction);
        let b = values(&folded.forward_t(&x, false).unwrap().prediction);
        for (p, q) in a.iter().zip(&b) {
            assert!((p - q).abs() < 1e-4 * p.abs().max(1.0), "{p} vs {q}");
        }
    }
}
