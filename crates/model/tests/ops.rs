//! The fused training ops against candle's own compositions: forward values and every gradient within 1e-4, op by
//! op and through whole networks (both stages, both heads), including the BatchNorm running statistics.

use candle_core::{backprop::GradStore, Device, Tensor, Var};
use pointclean_model::{fresh, ops, Config, Head, Stage};

fn random(shape: &[usize], seed: u64, scale: f64, shift: f64) -> Tensor {
    let mut r = pointclean_spatial::SplitMix64::new(seed);
    let n: usize = shape.iter().product();
    let v: Vec<f32> = (0..n)
        .map(|_| ((r.uniform() * 2.0 - 1.0) * scale + shift) as f32)
        .collect();
    Tensor::from_vec(v, shape, &Device::Cpu).unwrap()
}

fn values(t: &Tensor) -> Vec<f32> {
    t.flatten_all().unwrap().to_vec1::<f32>().unwrap()
}

/// Max |a − b| ≤ tol · (1 + max |b|).
fn assert_close(a: &Tensor, b: &Tensor, tol: f32, what: &str) {
    assert_eq!(a.dims(), b.dims(), "{what}: shapes");
    let (a, b) = (values(a), values(b));
    let scale = 1.0 + b.iter().fold(0f32, |m, v| m.max(v.abs()));
    let diff = a.iter().zip(&b).fold(0f32, |m, (x, y)| m.max((x - y).abs()));
    assert!(diff <= tol * scale, "{what}: max difference {diff} (scale {scale})");
}

fn grad(g: &GradStore, v: &Var) -> Tensor {
    g.get(v).cloned().unwrap_or_else(|| v.zeros_like().unwrap())
}

#[test]
fn batch_norm_matches_candles_composition_forward_and_backward() {
    // 300 rows: not a multiple of the op's row block; an offset mean, as a linear layer's output has.
    for relu in [false, true] {
        let x = Var::from_tensor(&random(&[300, 7], 1, 2.0, 3.0)).unwrap();
        let gamma = Var::from_tensor(&random(&[7], 2, 0.5, 1.0)).unwrap();
        let beta = Var::from_tensor(&random(&[7], 3, 0.5, 0.0)).unwrap();
        let w = random(&[300, 7], 4, 1.0, 0.0);
        let eps = 1e-5;

        let mean = x.mean_keepdim(0).unwrap();
        let xc = x.broadcast_sub(&mean).unwrap();
        let var = xc.sqr().unwrap().mean_keepdim(0).unwrap();
        let mut want = xc
            .broadcast_div(&(var + eps).unwrap().sqrt().unwrap())
            .unwrap()
            .broadcast_mul(&gamma)
            .unwrap()
            .broadcast_add(&beta)
            .unwrap();
        if relu {
            want = want.relu().unwrap();
        }
        let gw = (&want * &w).unwrap().sum_all().unwrap().backward().unwrap();

        let (m, v) = ops::batch_stats(&x).unwrap();
        let op = ops::BatchNorm {
            mean: m.iter().map(|&v| v as f32).collect(),
            inv_std: v.iter().map(|&v| (1.0 / (v + eps).sqrt()) as f32).collect(),
            relu,
        };
        let got = x.apply_op3(&gamma, &beta, op).unwrap();
        let gg = (&got * &w).unwrap().sum_all().unwrap().backward().unwrap();

        assert_close(&got, &want, 1e-5, "batch norm forward");
        for (name, v) in [("x", &x), ("γ", &gamma), ("β", &beta)] {
            assert_close(
                &grad(&gg, v),
                &grad(&gw, v),
                1e-4,
                &format!("batch norm ∂{name} (relu {relu})"),
            );
        }
    }
}

#[test]
fn add_relu_max_pool_and_spread_match_candle() {
    let a = Var::from_tensor(&random(&[5, 9, 6], 5, 1.0, 0.0)).unwrap();
    let b = Var::from_tensor(&random(&[5, 9, 6], 6, 1.0, 0.0)).unwrap();
    let w = random(&[5, 6], 7, 1.0, 0.0);

    // relu(a + b), then max over the 9 points: random data, so no ties.
    let want = (a.as_tensor() + b.as_tensor()).unwrap().relu().unwrap().max(1).unwrap();
    let gw = (&want * &w).unwrap().sum_all().unwrap().backward().unwrap();
    let got = a.apply_op2(&b, ops::AddRelu).unwrap().apply_op1(ops::MaxPool).unwrap();
    let gg = (&got * &w).unwrap().sum_all().unwrap().backward().unwrap();
    assert_close(&got, &want, 1e-6, "add-relu + max pool forward");
    assert_close(&grad(&gg, &a), &grad(&gw, &a), 1e-6, "∂a");
    assert_close(&grad(&gg, &b), &grad(&gw, &b), 1e-6, "∂b");

    let p = Var::from_tensor(&random(&[4, 3], 8, 1.0, 0.0)).unwrap();
    let w = random(&[4 * 10, 3], 9, 1.0, 0.0);
    let want = p
        .unsqueeze(1)
        .unwrap()
        .broadcast_as((4, 10, 3))
        .unwrap()
        .reshape((40, 3))
        .unwrap();
    let gw = (&want * &w).unwrap().sum_all().unwrap().backward().unwrap();
    let got = p.apply_op1(ops::Spread { points: 10 }).unwrap();
    let gg = (&got * &w).unwrap().sum_all().unwrap().backward().unwrap();
    assert_close(&got, &want, 0.0, "spread forward");
    assert_close(&grad(&gg, &p), &grad(&gw, &p), 1e-6, "∂spread");
}

#[test]
fn max_pool_sends_a_tie_to_every_tied_point_as_candle_does() {
    // Tied maxima in both channels (like zero padding): every tied point gets the gradient, as in candle.
    let x = Var::from_tensor(&Tensor::new(&[[[1f32, 5.], [3., 5.], [3., 2.]]], &Device::Cpu).unwrap()).unwrap();
    let y = x.apply_op1(ops::MaxPool).unwrap();
    assert_eq!(values(&y), [3.0, 5.0]);
    let g = y.sum_all().unwrap().backward().unwrap();
    assert_eq!(values(&grad(&g, &x)), [0., 1., 1., 1., 1., 0.]);
    let want = x.max(1).unwrap().sum_all().unwrap().backward().unwrap();
    assert_eq!(values(&grad(&g, &x)), values(&grad(&want, &x)));
}

#[test]
fn fused_training_step_equals_candles_for_whole_networks() {
    let dev = Device::Cpu;
    for config in [
        Config::tiny(Stage::Denoise, Head::Dense),
        Config::tiny(Stage::Outliers, Head::Center),
        Config::fast(Stage::Denoise, Head::Dense),
        Config::fast(Stage::Outliers, Head::Dense),
        Config::fast(Stage::Denoise, Head::Center),
    ] {
        let what = format!("{} {:?} {:?}", config.preset, config.stage, config.head);
        let (fused, fused_vars) = fresh(&config, 11, &dev).unwrap();
        let (mut reference, ref_vars) = fresh(&config, 11, &dev).unwrap();
        reference.set_fused_training(false);
        // The last quarter of each patch is zero padding: tied rows through every max pooling.
        let n = config.points;
        let mut v = values(&random(&[6, n, 3], 12, 1.0, 0.0));
        for p in 0..6 {
            v[(p * n + n - n / 4) * 3..(p + 1) * n * 3].fill(0.0);
        }
        let x = Tensor::from_vec(v, (6, n, 3), &Device::Cpu).unwrap();
        let outs = config.outputs();
        let shape: Vec<usize> = match config.head {
            Head::Center => vec![6, outs],
            Head::Dense => vec![6, config.points, outs],
        };
        let w = random(&shape, 13, 1.0, 0.0);
        let step = |net: &pointclean_model::PcpNet| {
            let out = net.forward_t(&x, true).unwrap();
            let g = (&out.prediction * &w).unwrap().sum_all().unwrap().backward().unwrap();
            (out.prediction, g)
        };
        let (pf, gf) = step(&fused);
        let (pr, gr) = step(&reference);
        assert_close(&pf, &pr, 1e-4, &format!("{what}: prediction"));
        let (fv, rv) = (fused_vars.data().lock().unwrap(), ref_vars.data().lock().unwrap());
        let mut names: Vec<&String> = rv.keys().collect();
        names.sort();
        for name in names {
            let (a, b) = (&fv[name], &rv[name]);
            let before_bn = [".l1.bias", ".l2.bias", ".ls.bias"].iter().any(|e| name.ends_with(e));
            if before_bn {
                // A bias before a training-mode BatchNorm cancels: its gradient is exactly zero. The fused path
                // leaves it out of the graph; candle's is that zero plus rounding, small beside the weight's.
                assert!(
                    gf.get(a).is_none(),
                    "{what}: ∂{name} should not exist on the fused path"
                );
                let wname = name.trim_end_matches("bias").to_string() + "weight";
                let scale = values(&grad(&gr, &rv[&wname])).iter().fold(1f32, |m, v| m.max(v.abs()));
                let noise = values(&grad(&gr, b)).iter().fold(0f32, |m, v| m.max(v.abs()));
                assert!(
                    noise <= 1e-3 * scale,
                    "{what}: candle's ∂{name} = {noise} beside ∂weight {scale}"
                );
            } else if name.contains("running_") {
                // Updated by the forward pass: the fused path must do what candle's BatchNorm does.
                assert_close(a.as_tensor(), b.as_tensor(), 1e-4, &format!("{what}: {name}"));
            } else {
                assert_close(&grad(&gf, a), &grad(&gr, b), 1e-4, &format!("{what}: ∂{name}"));
            }
        }
        // And inference mode is untouched by the switch.
        let (a, b) = (
            fused.forward_t(&x, false).unwrap(),
            reference.forward_t(&x, false).unwrap(),
        );
        assert_close(
            &a.prediction,
            &b.prediction,
            1e-5,
            &format!("{what}: inference (running statistics from either path)"),
        );
    }
}
