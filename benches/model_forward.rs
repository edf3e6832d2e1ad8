//! Forward throughput of each preset and head in inference mode — candle's forward and the candle-free
//! [`Inference`] engine the pipeline uses — the FLOPs each does, and what the matmul itself reaches on the layer
//! shapes. `cargo bench -p pointclean-model --bench model_forward`; medians of 5.

use std::time::Instant;

use candle_core::{DType, Device, Tensor};
use pointclean_model::{fresh, gemm_gflops, Config, Head, Inference, Stage};

/// Multiply-adds ×2 of the linear layers for one patch (BatchNorm, ReLU and pooling not counted).
fn flops_per_patch(c: &Config) -> f64 {
    let n = c.points as f64;
    let rb = |i: usize, o: usize| ((i * o + o * o + if i == o { 0 } else { i * o }) as f64) * 2.0;
    let chain =
        |c0: usize, ws: &[usize], rows: f64| ws.iter().fold((c0, 0.0), |(ci, f), &w| (w, f + rb(ci, w) * rows)).1;
    let stn = |c0: usize, w: &(Vec<usize>, Vec<usize>), out: usize, reads: f64| {
        let pw = *w.0.last().unwrap();
        let fw = *w.1.last().unwrap_or(&pw);
        chain(c0, &w.0, reads) + chain(pw, &w.1, 1.0) + (2 * fw * out) as f64
    };
    let lw = *c.local.last().unwrap();
    let gw = *c.global.last().unwrap();
    let mut f = chain(3, &c.local, n) + chain(lw, &c.global, n);
    if let Some(w) = &c.qstn {
        f += stn(3, w, 4, c.stn_reads() as f64) + 2.0 * 9.0 * n;
    }
    if let Some(w) = &c.fstn {
        f += stn(lw, w, lw * lw, n) + 2.0 * (lw * lw) as f64 * n;
    }
    let hw = *c.head_widths.last().unwrap();
    f += match c.head {
        Head::Center => chain(gw, &c.head_widths, 1.0) + (2 * hw * c.outputs()) as f64,
        Head::Dense => (chain(gw + lw, &c.head_widths, 1.0) + (2 * hw * c.outputs()) as f64) * n,
    };
    f
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// The engine's patches/s on `batch` patches over every thread, median of 5 after a warm-up.
fn engine_patches_per_second(engine: &Inference, xs: &[f32], batch: usize) -> f64 {
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    engine.predict(xs, batch, threads);
    let secs = median(
        (0..5)
            .map(|_| {
                let t = Instant::now();
                std::hint::black_box(engine.predict(xs, batch, threads));
                t.elapsed().as_secs_f64()
            })
            .collect(),
    );
    batch as f64 / secs
}

fn main() {
    let dev = Device::Cpu;
    println!(
        "forward, inference mode, {} threads (candle CPU), medians of 5:",
        std::thread::available_parallelism().map_or(1, |n| n.get())
    );
    for (config, batch) in [
        (Config::paper(Stage::Denoise, Head::Center), 32),
        (Config::fast(Stage::Denoise, Head::Center), 256),
        (Config::fast(Stage::Denoise, Head::Dense), 256),
        // The shipped denoiser's: its input transform reads 32 of the 128 points.
        (
            Config {
                stn_points: Some(32),
                ..Config::fast(Stage::Denoise, Head::Dense)
            },
            256,
        ),
        (Config::fast(Stage::Outliers, Head::Dense), 256),
    ] {
        let (net, _) = fresh(&config, 1, &dev).unwrap();
        let net = if std::env::args().any(|a| a == "--unfolded") {
            net
        } else {
            net.folded().unwrap()
        };
        let x = Tensor::randn(0f32, 0.5, (batch, config.points, 3), &dev).unwrap();
        net.forward_t(&x, false).unwrap();
        let secs = median(
            (0..5)
                .map(|_| {
                    let t = Instant::now();
                    let y = net.forward_t(&x, false).unwrap();
                    y.prediction.flatten_all().unwrap().to_vec1::<f32>().unwrap();
                    t.elapsed().as_secs_f64()
                })
                .collect(),
        );
        let pps = batch as f64 / secs;
        let gflops = flops_per_patch(&config) * pps / 1e9;
        let per_point = match config.head {
            Head::Center => "1 prediction/patch".to_string(),
            Head::Dense => format!("{} predictions/patch", config.points),
        };
        println!(
            "  candle  {:<6} {:?} {:?} N={:<3} STN reads {:<3} B={batch:<4} {:>9.0} patches/s  {:>6.1} GFLOP/s  ({per_point}, {:.2} MFLOP/patch)",
            config.preset, config.stage, config.head, config.points, config.stn_reads(), pps, gflops, flops_per_patch(&config) / 1e6
        );
        let engine = Inference::new(&net).unwrap();
        let xs = x.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let epps = engine_patches_per_second(&engine, &xs, batch);
        println!(
            "  engine  {:<6} {:?} {:?} N={:<3} STN reads {:<3} B={batch:<4} {:>9.0} patches/s  {:>6.1} GFLOP/s  ({:.1}× candle, {:.2} MFLOP/patch done)",
            config.preset,
            config.stage,
            config.head,
            config.points,
            config.stn_reads(),
            epps,
            engine.flops_per_patch() * epps / 1e9,
            epps / pps,
            engine.flops_per_patch() / 1e6
        );
    }
    // Candidates for the CPU preset: what one pass of a dense denoiser costs per point at the pipeline's 4 patches
    // per point (a point's cost barely depends on N: patches per point fall as 4/N while a patch's cost grows as N).
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    println!("\npreset candidates, dense denoiser, engine, {threads} threads, 4 patches per point, medians of 5:");
    let fast = Config::fast(Stage::Denoise, Head::Dense);
    let variant = |name: &str,
                   points: usize,
                   qstn: (Vec<usize>, Vec<usize>),
                   local: Vec<usize>,
                   global: Vec<usize>,
                   head: Vec<usize>| Config {
        preset: name.into(),
        points,
        qstn: Some(qstn),
        local,
        global,
        head_widths: head,
        ..fast.clone()
    };
    for config in [
        variant(
            "narrow",
            64,
            (vec![16, 32, 64], vec![32]),
            vec![16, 16],
            vec![32, 64],
            vec![32, 16],
        ),
        variant(
            "narrow-128",
            128,
            (vec![16, 32, 64], vec![32]),
            vec![16, 16],
            vec![32, 64],
            vec![32, 16],
        ),
        Config {
            preset: "fast-64".into(),
            points: 64,
            ..fast.clone()
        },
        fast.clone(),
        Config {
            preset: "fast-256".into(),
            points: 256,
            ..fast.clone()
        },
        Config {
            preset: "fast+fstn".into(),
            fstn: Some((vec![32, 64], vec![64])),
            ..fast.clone()
        },
        variant(
            "wide",
            128,
            (vec![64, 128, 256], vec![128]),
            vec![64, 64],
            vec![64, 128, 256],
            vec![128, 64],
        ),
    ] {
        let (net, vars) = fresh(&config, 1, &dev).unwrap();
        let params = pointclean_model::parameter_count(&vars);
        let engine = Inference::new(&net.folded().unwrap()).unwrap();
        let batch = 256;
        let x = Tensor::randn(0f32, 0.5, (batch, config.points, 3), &dev).unwrap();
        let xs = x.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let pps = engine_patches_per_second(&engine, &xs, batch);
        let points_per_s = pps * config.points as f64 / 4.0;
        println!(
            "  {:<10} N={:<3} {:>8} params {:>9.0} patches/s {:>10.0} points/s per pass  {:>6.1} GFLOP/s",
            config.preset,
            config.points,
            params,
            pps,
            points_per_s,
            engine.flops_per_patch() * pps / 1e9
        );
    }
    // What gemm reaches on the engine's own shapes: groups of 2048 rows, one single-threaded gemm per thread.
    for (k, n) in [(32usize, 64usize), (64, 128), (128, 128)] {
        let r = gemm_gflops(k, n, threads, 50);
        println!("  gemm [2048×{k}]·[{k}×{n}], {threads} threads × 1: {r:.1} GFLOP/s");
    }
    // What the matmul itself reaches on shapes the networks use.
    for (m, k, n) in [
        (16_000usize, 1024usize, 1024usize),
        (32_768, 64, 128),
        (32_768, 128, 128),
    ] {
        let a = Tensor::randn(0f32, 1.0, (m, k), &dev).unwrap();
        let b = Tensor::randn(0f32, 1.0, (k, n), &dev).unwrap();
        a.matmul(&b).unwrap();
        let secs = median(
            (0..5)
                .map(|_| {
                    let t = Instant::now();
                    let c = a.matmul(&b).unwrap();
                    let _ = c
                        .sum_all()
                        .unwrap()
                        .to_dtype(DType::F32)
                        .unwrap()
                        .to_scalar::<f32>()
                        .unwrap();
                    t.elapsed().as_secs_f64()
                })
                .collect(),
        );
        println!(
            "  matmul [{m}×{k}]·[{k}×{n}]: {:.1} GFLOP/s",
            2.0 * (m * k * n) as f64 / secs / 1e9
        );
    }
}
