//! The candle-free inference engine against candle's own forward pass.

use candle_core::{Device, Tensor};
use pointclean_model::{fresh, Config, Head, Inference, Stage};

fn patches(b: usize, n: usize, seed: u64) -> Vec<f32> {
    let mut s = seed;
    let mut v: Vec<f32> = (0..b * n * 3)
        .map(|_| {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((s >> 33) as f32 / (1u64 << 31) as f32) * 2.0 - 1.0
        })
        .collect();
    // Zero padding rows, as short patches have.
    for p in 0..b {
        for r in n - n / 4..n {
            v[(p * n + r) * 3..(p * n + r + 1) * 3].fill(0.0);
        }
    }
    v
}

/// Largest difference between candle's folded forward and the engine on `x` (`b` patches), and candle's largest
/// output magnitude (at least 1).
fn difference(net: &pointclean_model::PcpNet, x: &[f32], b: usize, threads: usize) -> (f32, f32) {
    let n = net.config().points;
    let t = Tensor::from_vec(x.to_vec(), (b, n, 3), &Device::Cpu).unwrap();
    let want = net.folded().unwrap().forward_t(&t, false).unwrap().prediction;
    let want = want.flatten_all().unwrap().to_vec1::<f32>().unwrap();
    let got = Inference::new(net).unwrap().predict(x, b, threads);
    assert_eq!(got.len(), want.len());
    let worst = got.iter().zip(&want).map(|(a, b)| (a - b).abs()).fold(0f32, f32::max);
    (worst, want.iter().fold(0f32, |m, v| m.max(v.abs())).max(1.0))
}

#[test]
fn inference_matches_candle_for_every_preset_head_and_stage() {
    for preset in ["tiny", "fast"] {
        for stage in [Stage::Outliers, Stage::Denoise] {
            for head in [Head::Center, Head::Dense] {
                let config = match preset {
                    "tiny" => Config::tiny(stage, head),
                    _ => Config::fast(stage, head),
                };
                let (net, _vars) = fresh(&config, 7, &Device::Cpu).unwrap();
                let b = 37;
                let n = config.points;
                let x = patches(b, n, 3);
                for threads in [1, 3] {
                    let (worst, scale) = difference(&net, &x, b, threads);
                    assert!(
                        worst <= 1e-4 * scale,
                        "{preset} {stage:?} {head:?} threads {threads}: differs by {worst} (scale {scale})"
                    );
                }
                let inf = Inference::new(&net).unwrap();
                // A patch's prediction does not depend on its batch.
                let one = inf.predict(&x[..n * 3], 1, 1);
                let all = inf.predict(&x, b, 2);
                assert_eq!(
                    one[..],
                    all[..one.len()],
                    "{preset} {stage:?} {head:?}: batch-independent"
                );
            }
        }
    }
}

#[test]
fn the_paper_preset_matches_too() {
    let config = Config::paper(Stage::Denoise, Head::Center);
    let (net, _vars) = fresh(&config, 9, &Device::Cpu).unwrap();
    let b = 3;
    let x = patches(b, config.points, 5);
    let (worst, scale) = difference(&net, &x, b, 2);
    assert!(worst <= 1e-4 * scale, "paper: differs by {worst}");
}

#[test]
fn a_trained_network_with_real_rotations_matches_too() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../pipeline/models/default/denoise.json");
    let (net, file) = pointclean_model::ModelFile::load(&path, &Device::Cpu).unwrap();
    let b = 20;
    let n = file.config.points;
    let x = patches(b, n, 11);
    let t = Tensor::from_vec(x.clone(), (b, n, 3), &Device::Cpu).unwrap();
    let out = net.folded().unwrap().forward_t(&t, false).unwrap();
    let r = out.rotation.flatten_all().unwrap().to_vec1::<f32>().unwrap();
    assert!(r[1].abs() > 1e-3 || r[2].abs() > 1e-3, "the trained QSTN rotates");
    let want = out.prediction.flatten_all().unwrap().to_vec1::<f32>().unwrap();
    let got = Inference::new(&net).unwrap().predict(&x, b, 2);
    let worst = got.iter().zip(&want).map(|(a, b)| (a - b).abs()).fold(0f32, f32::max);
    assert!(worst <= 1e-4, "trained denoiser: differs by {worst}");
}

#[test]
fn the_engine_counts_the_multiply_adds_of_its_layers() {
    // tiny, N = 16: a ResBlock i → o costs 2(i·o + o·o + i·o where i ≠ o) per row. Input transform: point
    // blocks 3 → 8 → 16 per point, fc 16 → 8 and out 8 → 4 per patch, rotation 2·9 per point; local 3 → 8;
    // feature transform: 8 → 8 per point, fc 8 → 8, out 8 → 64, the 8 × 8 product per point; global 8 → 16.
    let trunk = (224 + 1024) * 16 + 640 + 64 + 288 + 224 * 16 + 256 * 16 + 256 + 1024 + 2048 + 1024 * 16;
    // Dense head: the first block's [local 8 | pooled 16] → 8 split, the pooled halves once per patch, then out
    // 8 → 3 per point; centre head: 16 → 8 and 8 → 3 once.
    let dense = 256 + 2048 + 2048 + 256 + 2048 + 768;
    let centre = 640 + 48;
    for (head, want) in [(Head::Dense, trunk + dense), (Head::Center, trunk + centre)] {
        let (net, _vars) = fresh(&Config::tiny(Stage::Denoise, head), 1, &Device::Cpu).unwrap();
        assert_eq!(Inference::new(&net).unwrap().flops_per_patch(), want as f64, "{head:?}");
    }
}

#[test]
fn gemm_reports_a_finite_positive_rate() {
    let r = pointclean_model::gemm_gflops(32, 64, 1, 2);
    assert!(r.is_finite() && r > 0.0, "{r}");
}

#[test]
fn the_stn_reads_rows_spread_over_the_real_ones_and_one_padding_row() {
    let (n, m) = (8, 4);
    // Patch 0 full, patch 1 with 6 real rows (2 padding), patch 2 with 3 real rows.
    let mut xyz = vec![0.5f32; 3 * n * 3];
    for p in [(1, 6), (2, 3)] {
        xyz[(p.0 * n + p.1) * 3..(p.0 + 1) * n * 3].fill(0.0);
    }
    let mut picks = Vec::new();
    pointclean_model::stn_rows(&xyz, 3, n, m, &mut picks);
    assert_eq!(picks[..4], [0, 2, 4, 6], "full: every other row");
    assert_eq!(
        picks[4..8],
        [8, 10, 12, 15],
        "3 spread over 6 real rows, then a padding row"
    );
    assert_eq!(
        picks[8..],
        [16, 17, 18, 19],
        "few real rows: the first m (a padding row among them)"
    );
}

/// The shipped denoiser, its STN reading `stn_points` rows.
fn shipped_denoiser(stn_points: Option<usize>) -> pointclean_model::PcpNet {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../pipeline/models/default");
    let mut json: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("denoise.json")).unwrap()).unwrap();
    json["config"]["stn_points"] = serde_json::json!(stn_points);
    let weights = std::fs::read(dir.join("denoise.safetensors")).unwrap();
    let bytes = serde_json::to_vec(&json).unwrap();
    pointclean_model::ModelFile::from_bytes(&bytes, weights, &Device::Cpu)
        .unwrap()
        .0
}

#[test]
fn an_stn_reading_part_of_the_patch_matches_candle_and_changes_the_prediction() {
    let (b, n) = (40, 128);
    let x = patches(b, n, 13);
    let part = shipped_denoiser(Some(32));
    let (worst, scale) = difference(&part, &x, b, 2);
    assert!(worst <= 1e-4 * scale, "STN on 32 rows: differs by {worst}");
    let all = Inference::new(&shipped_denoiser(None)).unwrap().predict(&x, b, 2);
    let some = Inference::new(&part).unwrap().predict(&x, b, 2);
    let moved = all.iter().zip(&some).map(|(a, b)| (a - b).abs()).fold(0f32, f32::max);
    assert!(moved > 1e-3, "reading 32 rows changes the rotation: {moved}");
    // The engine of every row told to read 32 is the engine of the model that says so, bit for bit.
    let told = Inference::new(&shipped_denoiser(None)).unwrap().reading_stn(Some(32));
    assert_eq!(told.predict(&x, b, 2), some);
    assert_eq!(told.flops_per_patch(), Inference::new(&part).unwrap().flops_per_patch());
    let flops = |net: &pointclean_model::PcpNet| Inference::new(net).unwrap().flops_per_patch();
    // The STN's point blocks 3 → 32 → 64 → 128 cost 2 × 42,176 per row read.
    assert_eq!(flops(&shipped_denoiser(None)) - flops(&part), 2.0 * 42_176.0 * 96.0);
}
