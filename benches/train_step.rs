//! One training step (forward in training mode, backward, AdamW update) per preset and head, through the fused
//! CPU ops ([`pointclean_model::ops`]) and through candle's own composition. `cargo bench -p pointclean-model
//! --bench train_step`; medians of 5 after one warm-up step.

use std::time::Instant;

use candle_core::{Device, Tensor};
use candle_nn::{AdamW, Optimizer, ParamsAdamW};
use pointclean_model::{fresh, Config, Head, Stage};

fn random(shape: &[usize], seed: u64) -> Tensor {
    let mut r = pointclean_spatial::SplitMix64::new(seed);
    let n: usize = shape.iter().product();
    let v: Vec<f32> = (0..n).map(|_| (r.uniform() * 2.0 - 1.0) as f32).collect();
    Tensor::from_vec(v, shape, &Device::Cpu).unwrap()
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    let dev = Device::Cpu;
    println!("| network | batch | candle s/step | fused s/step | speed-up | fused patches/s |");
    println!("|---|---:|---:|---:|---:|---:|");
    let cases = [
        (Config::fast(Stage::Denoise, Head::Dense), 16),
        (Config::fast(Stage::Outliers, Head::Dense), 64),
        (Config::fast(Stage::Denoise, Head::Center), 64),
        (Config::paper(Stage::Outliers, Head::Center), 4),
    ];
    for (config, batch) in cases {
        let x = random(&[batch, config.points, 3], 1);
        let shape: Vec<usize> = match config.head {
            Head::Center => vec![batch, config.outputs()],
            Head::Dense => vec![batch, config.points, config.outputs()],
        };
        let target = random(&shape, 2);
        let mut secs = [0.0; 2];
        for (k, fused) in [false, true].into_iter().enumerate() {
            let (mut net, vars) = fresh(&config, 3, &dev).unwrap();
            net.set_fused_training(fused);
            let mut opt = AdamW::new(vars.all_vars(), ParamsAdamW::default()).unwrap();
            let mut times = Vec::new();
            for i in 0..6 {
                let t = Instant::now();
                let p = net.forward_t(&x, true).unwrap().prediction;
                let loss = (p - &target).unwrap().sqr().unwrap().mean_all().unwrap();
                opt.backward_step(&loss).unwrap();
                if i > 0 {
                    times.push(t.elapsed().as_secs_f64());
                }
            }
            secs[k] = median(times);
        }
        println!(
            "| {} {:?} {:?} | {batch} | {:.4} | {:.4} | {:.2}× | {:.0} |",
            config.preset,
            config.stage,
            config.head,
            secs[0],
            secs[1],
            secs[0] / secs[1],
            batch as f64 / secs[1]
        );
    }
}
