//! Metrics against brute force and hand examples, corruption statistics, baselines on a noisy sphere.

use pointclean_eval::baselines::{
    edge_aware_bilateral, jet_smooth, orient_normals, radius_outliers, statistical_outliers, EdgeAwareOptions,
};
use pointclean_eval::corrupt::{
    add_directional_noise, add_gaussian_noise, noise_sigma, replace_with_outliers, ripple, sample_mesh, Normalisation,
    OutlierKind, ShearWave,
};
use pointclean_eval::metrics::{closest_on_triangle, cloud_distances, outlier_scores, point_to_mesh};
use pointclean_io::Mesh;
use pointclean_spatial::SplitMix64;

fn sphere(n: usize, seed: u64) -> Vec<[f64; 3]> {
    let mut rng = SplitMix64::new(seed);
    (0..n)
        .map(|_| {
            let (z, t) = (rng.uniform() * 2.0 - 1.0, rng.uniform() * std::f64::consts::TAU);
            let r = (1.0 - z * z).sqrt();
            [r * t.cos(), r * t.sin(), z]
        })
        .collect()
}

fn d2(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    (0..3).map(|k| (a[k] - b[k]).powi(2)).sum()
}

#[test]
fn chamfer_and_rmsd_equal_brute_force_and_a_hand_example() {
    // Hand example: reference {(0,0,0), (1,0,0)} (diagonal 1), output {(0,0.1,0)}.
    // to_ref = 0.01; to_out = mean(0.01, 1.01) = 0.51; chamfer = 0.52; rmsd = 0.1.
    let r = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]];
    let o = [[0.0, 0.1, 0.0]];
    let d = cloud_distances(&o, &r, None, 1);
    assert!(
        (d.chamfer - 0.52).abs() < 1e-12 && (d.rmsd - 0.1).abs() < 1e-12,
        "{d:?}"
    );
    let a = sphere(700, 1);
    let mut b = sphere(500, 2);
    add_gaussian_noise(&mut b, 0.03, 3);
    let diag2 = {
        let bb = pointclean_spatial::Bounds::of(a.iter().copied()).unwrap();
        bb.diagonal().powi(2)
    };
    let brute = |from: &[[f64; 3]], to: &[[f64; 3]]| {
        from.iter()
            .map(|p| to.iter().map(|q| d2(p, q)).fold(f64::INFINITY, f64::min))
            .sum::<f64>()
            / from.len() as f64
    };
    let want = (brute(&b, &a) + brute(&a, &b)) / diag2;
    for t in [1, 2] {
        let d = cloud_distances(&b, &a, None, t);
        assert!(
            (d.chamfer - want).abs() < 1e-12 * want.max(1.0),
            "{} vs {want}",
            d.chamfer
        );
        assert!((d.rmsd - (brute(&b, &a) / diag2).sqrt()).abs() < 1e-12);
    }
}

#[test]
fn outlier_scores_match_a_hand_count() {
    let truth = [true, true, true, false, false, false, false, false];
    let pred = [true, true, false, true, false, false, false, false];
    let s = outlier_scores(&truth, &pred);
    assert_eq!(
        (s.true_positives, s.false_positives, s.false_negatives, s.true_negatives),
        (2, 1, 1, 4)
    );
    assert!((s.precision - 2.0 / 3.0).abs() < 1e-12 && (s.recall - 2.0 / 3.0).abs() < 1e-12);
    assert!((s.f1 - 2.0 / 3.0).abs() < 1e-12);
    assert!((s.f2 - 2.0 / 3.0).abs() < 1e-12);
    let s = outlier_scores(&truth, &[true; 8]);
    assert!((s.f2 - 5.0 * 0.375 / (4.0 * 0.375 + 1.0)).abs() < 1e-12);
}

#[test]
fn point_to_mesh_equals_brute_force() {
    let side = 12;
    let mut mesh = Mesh::default();
    for j in 0..=side {
        for i in 0..=side {
            let (x, y) = (i as f64 / side as f64, j as f64 / side as f64);
            mesh.vertices.push([x, y, 0.1 * (6.0 * x).sin() * (5.0 * y).cos()]);
        }
    }
    for j in 0..side as u32 {
        for i in 0..side as u32 {
            let v = |a: u32, b: u32| b * (side as u32 + 1) + a;
            mesh.triangles.push([v(i, j), v(i + 1, j), v(i + 1, j + 1)]);
            mesh.triangles.push([v(i, j), v(i + 1, j + 1), v(i, j + 1)]);
        }
    }
    let mut rng = SplitMix64::new(4);
    let pts: Vec<[f64; 3]> = (0..300)
        .map(|_| {
            [
                rng.uniform() * 1.4 - 0.2,
                rng.uniform() * 1.4 - 0.2,
                rng.uniform() * 0.6 - 0.3,
            ]
        })
        .collect();
    let got = point_to_mesh(&pts, &mesh);
    for (p, g) in pts.iter().zip(&got) {
        let want = mesh
            .triangles
            .iter()
            .map(|t| {
                let q = closest_on_triangle(
                    *p,
                    mesh.vertices[t[0] as usize],
                    mesh.vertices[t[1] as usize],
                    mesh.vertices[t[2] as usize],
                );
                d2(p, &q).sqrt()
            })
            .fold(f64::INFINITY, f64::min);
        assert!((g - want).abs() < 1e-12, "{g} vs {want}");
    }
    // Points sampled on the mesh are on it.
    let on = sample_mesh(&mesh, 500, 1);
    assert!(point_to_mesh(&on, &mesh).iter().all(|d| *d < 1e-12));
}

#[test]
fn corruption_statistics_match_their_parameters() {
    let mut clean = sphere(40_000, 5);
    Normalisation::of(&clean).apply(&mut clean);
    let b = pointclean_spatial::Bounds::of(clean.iter().copied()).unwrap();
    assert!((b.diagonal() - 1.0).abs() < 1e-12);
    for level in [0.0025, 0.01, 0.025] {
        let sigma = noise_sigma(level, 1.0);
        let mut noisy = clean.clone();
        add_gaussian_noise(&mut noisy, sigma, 9);
        let n = (noisy.len() * 3) as f64;
        let d: Vec<f64> = noisy
            .iter()
            .zip(&clean)
            .flat_map(|(a, b)| (0..3).map(move |k| a[k] - b[k]))
            .collect();
        let mean = d.iter().sum::<f64>() / n;
        let sd = (d.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n).sqrt();
        assert!((sd - sigma).abs() / sigma < 0.01, "σ {sd} for {sigma}");
        assert!(mean.abs() < 0.02 * sigma);
        let rms = (noisy.iter().zip(&clean).map(|(a, b)| d2(a, b)).sum::<f64>() / noisy.len() as f64).sqrt();
        assert!(
            (rms - level).abs() / level < 0.01,
            "RMS displacement {rms} for level {level}"
        );
        for kind in [OutlierKind::Gaussian, OutlierKind::Uniform] {
            let mut pts = noisy.clone();
            let labels = replace_with_outliers(&mut pts, &clean, 0.3, kind, sigma, 11);
            assert_eq!(labels.iter().filter(|&&l| l).count(), 12_000);
            let index = pointclean_spatial::PointIndex::new(&clean);
            let mut near = Vec::new();
            for (p, &l) in pts.iter().zip(&labels) {
                if l && kind == OutlierKind::Gaussian {
                    index.knn(p, 1, None, &mut near);
                    assert!(near[0].dist2.sqrt() > sigma, "an outlier closer than σ to the surface");
                }
                if l && kind == OutlierKind::Uniform {
                    assert!((0..3).all(|k| p[k] >= b.min[k] - 0.1 * (b.max[k] - b.min[k]) - 1e-12
                        && p[k] <= b.max[k] + 0.1 * (b.max[k] - b.min[k]) + 1e-12));
                }
            }
            // Unlabelled points are untouched.
            assert!(pts.iter().zip(&noisy).zip(&labels).all(|((a, b), &l)| l || a == b));
            // Same seed, same file.
            let mut again = noisy.clone();
            assert_eq!(replace_with_outliers(&mut again, &clean, 0.3, kind, sigma, 11), labels);
            assert!(again == pts);
        }
    }
    // Directional noise: σ along the direction and across it.
    let mut pts = vec![[0.0; 3]; 50_000];
    add_directional_noise(&mut pts, [0.0, 0.0, 2.0], 0.02, 0.005, 3);
    let sd = |k: usize| (pts.iter().map(|p| p[k] * p[k]).sum::<f64>() / pts.len() as f64).sqrt();
    assert!((sd(2) - 0.02).abs() < 0.0005 && (sd(0) - 0.005).abs() < 0.0002 && (sd(1) - 0.005).abs() < 0.0002);
}

#[test]
fn ripples_are_shear_waves_of_the_drawn_length_and_amplitude() {
    // A wave across the plane z = 0, displacing along z: the plane becomes z = a·sin(kx + φ), exactly.
    let wave = ShearWave {
        direction: [0.0, 0.0, 1.0],
        k: [std::f64::consts::TAU / 0.04, 0.0, 0.0],
        amplitude: 0.003,
        phase: 0.5,
    };
    let mut plane: Vec<[f64; 3]> = (0..400)
        .map(|i| [i as f64 * 0.001, (i % 7) as f64 * 0.01, 0.0])
        .collect();
    let before = plane.clone();
    ripple(&mut plane, &[wave]);
    for (p, q) in plane.iter().zip(&before) {
        let want = 0.003 * (q[0] * std::f64::consts::TAU / 0.04 + 0.5).sin();
        assert!(
            (p[2] - want).abs() < 1e-12 && p[0] == q[0] && p[1] == q[1],
            "{p:?} from {q:?}"
        );
    }
    // Drawn waves: displacement perpendicular to the wave vector, length and amplitude within their ranges.
    let mut rng = SplitMix64::new(11);
    for _ in 0..200 {
        let w = ShearWave::draw(&mut rng, [0.015, 0.06], [0.02, 0.08]);
        let norm = |v: [f64; 3]| v.iter().map(|x| x * x).sum::<f64>().sqrt();
        let dot: f64 = w.k.iter().zip(&w.direction).map(|(a, b)| a * b).sum();
        let length = std::f64::consts::TAU / norm(w.k);
        assert!(
            (norm(w.direction) - 1.0).abs() < 1e-12 && dot.abs() < 1e-9 * norm(w.k),
            "{w:?}"
        );
        assert!((0.015..=0.06).contains(&length), "{length}");
        let fraction = w.amplitude / length;
        assert!((0.02 - 1e-12..=0.08 + 1e-12).contains(&fraction), "{fraction}");
        assert!((0.0..std::f64::consts::TAU).contains(&w.phase));
    }
}

#[test]
fn mesh_sampling_is_uniform_by_area() {
    // Two triangles, areas 1/2 and 3/2 (ratio 3).
    let mesh = Mesh {
        vertices: vec![
            [0.0, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [0.0, 1.0, 0.0],
            [5.0, 0.0, 0.0],
            [8.0, 0.0, 0.0],
            [5.0, 1.0, 0.0],
        ],
        triangles: vec![[0, 1, 2], [3, 4, 5]],
    };
    let pts = sample_mesh(&mesh, 40_000, 2);
    let big = pts.iter().filter(|p| p[0] >= 4.0).count() as f64;
    assert!((big / 40_000.0 - 0.75).abs() < 0.01, "{big}");
    assert!(pts
        .iter()
        .all(|p| (p[0] <= 1.0 && p[0] + p[1] <= 1.0 + 1e-12)
            || (p[0] >= 5.0 && (p[0] - 5.0) / 3.0 + p[1] <= 1.0 + 1e-12)));
    assert_eq!(sample_mesh(&mesh, 100, 9), sample_mesh(&mesh, 100, 9));
}

#[test]
fn baselines_improve_a_noisy_sphere() {
    let clean = sphere(20_000, 6);
    let mut noisy = clean.clone();
    add_gaussian_noise(&mut noisy, noise_sigma(0.01, 2.0 * 3f64.sqrt()), 7);
    let before = cloud_distances(&noisy, &clean, None, 2).chamfer;
    for k in [24, 64] {
        let after = cloud_distances(&jet_smooth(&noisy, k, 2), &clean, None, 2).chamfer;
        assert!(after < 0.6 * before, "jet k{k}: {after:e} vs {before:e}");
    }
    let two = EdgeAwareOptions {
        passes: 2,
        ..Default::default()
    };
    let after = cloud_distances(&edge_aware_bilateral(&noisy, &two, 2), &clean, None, 2).chamfer;
    assert!(after < 0.6 * before, "bilateral: {after:e} vs {before:e}");
    // Thread count does not change results.
    assert!(jet_smooth(&noisy, 24, 1) == jet_smooth(&noisy, 24, 3));
    assert!(edge_aware_bilateral(&noisy, &two, 1) == edge_aware_bilateral(&noisy, &two, 3));
    // Outliers: uniform in the box, 10%.
    let mut pts = noisy.clone();
    let labels = replace_with_outliers(&mut pts, &clean, 0.1, OutlierKind::Uniform, 0.0, 8);
    let sor = outlier_scores(&labels, &statistical_outliers(&pts, 8, 1.0, 2));
    assert!(sor.f1 > 0.6, "SOR {sor:?}");
    let ror = outlier_scores(&labels, &radius_outliers(&pts, 0.08, 4, 2));
    assert!(ror.f1 > 0.6, "radius {ror:?}");
}

/// Flags the points far from the unit-diagonal sphere's surface, and records the spot checks it was asked for.
struct FarFromSphere {
    asked: std::sync::Mutex<Vec<(usize, Vec<usize>)>>,
    whole: std::sync::atomic::AtomicUsize,
}

impl FarFromSphere {
    fn flag(p: &[f64; 3]) -> bool {
        // The sphere of radius 1 scaled to a unit diagonal (2√3) has radius 1/(2√3) ≈ 0.289.
        ((p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt() - 0.2887).abs() > 0.02
    }
}

impl pointclean_eval::quality::Cleaner for FarFromSphere {
    fn name(&self) -> String {
        "far".into()
    }
    fn denoise(&self, points: &[[f64; 3]]) -> Result<Vec<[f64; 3]>, String> {
        Ok(points.to_vec())
    }
    fn outliers(&self, points: &[[f64; 3]]) -> Result<Vec<bool>, String> {
        self.whole.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        Ok(points.iter().map(FarFromSphere::flag).collect())
    }
    fn outliers_at(&self, points: &[[f64; 3]], which: &[usize]) -> Result<Vec<bool>, String> {
        self.asked.lock().unwrap().push((points.len(), which.to_vec()));
        Ok(which.iter().map(|&i| FarFromSphere::flag(&points[i])).collect())
    }
}

#[test]
fn a_spot_check_scores_the_same_few_points_of_every_method() {
    use pointclean_eval::quality::{run, QualityOptions};
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("sphere.xyz");
    let text: String = sphere(3000, 12)
        .iter()
        .map(|p| format!("{} {} {}\n", p[0], p[1], p[2]))
        .collect();
    std::fs::write(&path, text).unwrap();
    let mut options = QualityOptions::paper(vec![path]);
    options.noise_levels.clear();
    options.outlier_noise_levels = vec![0.0];
    let cleaner = FarFromSphere {
        asked: Default::default(),
        whole: Default::default(),
    };
    let whole = run(&options, &[&cleaner], |_| {}).unwrap();
    assert_eq!(
        cleaner.whole.load(std::sync::atomic::Ordering::Relaxed),
        2,
        "one whole run per outlier kind"
    );
    // Spot points covering the whole cloud: the same scores as no spot check.
    options.spot = Some(10_000);
    let all = run(&options, &[&cleaner], |_| {}).unwrap();
    for (a, b) in whole.outliers.iter().zip(&all.outliers) {
        assert_eq!((&a.method, &a.setting, a.f1, a.f2), (&b.method, &b.setting, b.f1, b.f2));
    }
    // 200 points: the cleaner scores just those (distinct, ascending, fresh per set), never the whole cloud.
    options.spot = Some(200);
    cleaner.asked.lock().unwrap().clear();
    let spot = run(&options, &[&cleaner], |_| {}).unwrap();
    assert_eq!(
        cleaner.whole.load(std::sync::atomic::Ordering::Relaxed),
        2,
        "spot checks never ask for all"
    );
    let asked = cleaner.asked.lock().unwrap();
    assert_eq!(asked.len(), 2);
    for (n, which) in asked.iter() {
        assert_eq!(which.len(), 200);
        assert!(which.windows(2).all(|w| w[0] < w[1]) && which.iter().all(|&i| i < *n));
    }
    assert_ne!(asked[0].1, asked[1].1, "each set draws its own points");
    assert!(
        spot.outliers.iter().all(|r| r.chamfer_after.is_nan()),
        "no chamfer-after in a spot check"
    );
    assert!(spot.denoise.is_empty());
    // Its plots: the outlier bars, and a refusal (not a hang) for a Chamfer plot with nothing to draw.
    let svg = dir.path().join("plot.svg");
    pointclean_eval::plot::outlier_scores(&spot, &svg).unwrap();
    assert!(std::fs::read_to_string(&svg).unwrap().contains("<svg"));
    assert!(pointclean_eval::plot::chamfer_vs_noise(&spot, &svg).is_err());
    // An estimate of the whole-cloud figure, not a different measure.
    for (a, b) in whole.outliers.iter().zip(&spot.outliers).filter(|(a, _)| a.f1 > 0.5) {
        assert!(
            (a.f1 - b.f1).abs() < 0.12,
            "{} {}: {} vs {}",
            a.method,
            a.setting,
            a.f1,
            b.f1
        );
    }
}

#[test]
fn the_quality_csv_reads_back_names_with_commas_and_quotes() {
    use pointclean_eval::quality::{csv, from_csv, DenoiseRow, OutlierRow, QualityReport};
    let method = "pointcleannet (runs/a, \"b\", auto it, coverage 4)";
    let report = QualityReport {
        denoise: vec![DenoiseRow {
            shape: "ball".into(),
            level: 0.01,
            method: method.into(),
            setting: "default".into(),
            chamfer: 1.5e-5,
            rmsd: 2e-3,
            seconds: 1.25,
        }],
        outliers: vec![OutlierRow {
            shape: "ball".into(),
            kind: "uniform".into(),
            level: 0.0,
            method: method.into(),
            setting: "r0.01-n4".into(),
            precision: 0.5,
            recall: 0.25,
            f1: 0.333333,
            f2: 0.277778,
            chamfer_after: f64::NAN,
        }],
    };
    let back = from_csv(&csv(&report)).unwrap();
    assert_eq!(back.denoise[0].method, method);
    assert_eq!(back.outliers[0].method, method);
    assert_eq!((back.denoise[0].chamfer, back.outliers[0].recall), (1.5e-5, 0.25));
    assert!(back.outliers[0].chamfer_after.is_nan());
    assert!(
        from_csv("header\noutliers,\"open,1").is_err(),
        "an unterminated quote is an error"
    );
}

/// A cleaner that cannot clean.
struct Refuses;

impl pointclean_eval::quality::Cleaner for Refuses {
    fn name(&self) -> String {
        "refuses".into()
    }
    fn denoise(&self, _: &[[f64; 3]]) -> Result<Vec<[f64; 3]>, String> {
        Err("no radius fits this shape".into())
    }
    fn outliers(&self, _: &[[f64; 3]]) -> Result<Vec<bool>, String> {
        Err("no radius fits this shape".into())
    }
}

#[test]
fn a_cleaner_that_fails_on_a_shape_is_an_error_naming_it() {
    use pointclean_eval::quality::{run, QualityOptions};
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("sphere.xyz");
    let text: String = sphere(500, 3)
        .iter()
        .map(|p| format!("{} {} {}\n", p[0], p[1], p[2]))
        .collect();
    std::fs::write(&path, text).unwrap();
    let mut options = QualityOptions::paper(vec![path.clone()]);
    options.noise_levels = vec![0.01];
    options.outlier_noise_levels.clear();
    options.baselines = false;
    let err = run(&options, &[&Refuses], |_| {}).unwrap_err().to_string();
    assert!(
        err.contains("sphere.xyz") && err.contains("refuses") && err.contains("no radius"),
        "{err}"
    );
}

#[test]
fn each_shapes_ratio_to_its_best_classic_setting_and_the_worst_shape() {
    use pointclean_eval::quality::{shape_ratios, worst_shapes, DenoiseRow, QualityReport};
    let row = |shape: &str, level: f64, method: &str, setting: &str, chamfer: f64| DenoiseRow {
        shape: shape.into(),
        level,
        method: method.into(),
        setting: setting.into(),
        chamfer,
        rmsd: 0.0,
        seconds: 0.0,
    };
    let report = QualityReport {
        denoise: vec![
            row("a", 0.01, "input", "-", 9.0),
            row("a", 0.01, "jet", "k24", 2.0),
            row("a", 0.01, "bilateral", "it1", 4.0),
            row("a", 0.01, "ours", "default", 1.0),
            row("b", 0.01, "jet", "k24", 3.0),
            row("b", 0.01, "bilateral", "it1", 2.0),
            row("b", 0.01, "ours", "default", 5.0),
            row("b", 0.0, "jet", "k24", 0.0),
            row("b", 0.0, "ours", "default", 0.0),
        ],
        ..QualityReport::default()
    };
    let ratios = shape_ratios(&report, "ours");
    assert_eq!(ratios.len(), 2, "no ratio where the best classic is exact: {ratios:?}");
    assert_eq!((ratios[0].ratio, ratios[0].best.as_str()), (0.5, "jet k24"));
    assert_eq!((ratios[1].ratio, ratios[1].best.as_str()), (2.5, "bilateral it1"));
    let worst = worst_shapes(&ratios);
    assert_eq!(worst.len(), 1);
    assert_eq!(
        (worst[0].0, worst[0].1.shape.as_str(), worst[0].1.ratio),
        (0.01, "b", 2.5)
    );
}

/// The edge-aware bilateral keeps a sharp edge: near a right-angled crease, a small sharpness angle leaves the
/// points closer to the two faces than a wide one (which rounds the crease off); and the spanning tree orients a
/// sphere's normals all outwards.
#[test]
fn the_edge_aware_bilateral_keeps_a_crease_and_orients_normals_outwards() {
    let mut rng = SplitMix64::new(5);
    let crease: Vec<[f64; 3]> = (0..20_000)
        .map(|i| {
            let (u, y) = (rng.uniform() * 0.5, rng.uniform());
            if i % 2 == 0 {
                [-u, y, 0.0]
            } else {
                [0.0, y, u]
            }
        })
        .collect();
    let mut noisy = crease.clone();
    add_gaussian_noise(&mut noisy, 0.003, 3);
    let error_near_edge = |pts: &[[f64; 3]]| {
        let near: Vec<f64> = pts
            .iter()
            .zip(&crease)
            .filter(|(_, c)| c[0].abs().max(c[2].abs()) < 0.05 && c[1] > 0.1 && c[1] < 0.9)
            .map(|(p, _)| {
                let to_floor = (p[2].powi(2) + p[0].max(0.0).powi(2)).sqrt();
                let to_wall = (p[0].powi(2) + (-p[2]).max(0.0).powi(2)).sqrt();
                to_floor.min(to_wall)
            })
            .collect();
        near.iter().sum::<f64>() / near.len() as f64
    };
    let with = |angle: f64| {
        let o = EdgeAwareOptions {
            sharpness_angle: angle,
            ..Default::default()
        };
        error_near_edge(&edge_aware_bilateral(&noisy, &o, 2))
    };
    let (sharp, wide, before) = (with(25.0), with(80.0), error_near_edge(&noisy));
    assert!(
        sharp < 0.8 * wide && sharp < before,
        "25°: {sharp:e}, 80°: {wide:e}, noisy: {before:e}"
    );
    let ball = sphere(5_000, 4);
    let index = pointclean_spatial::PointIndex::new(&ball);
    let unoriented: Vec<[f64; 3]> = ball
        .iter()
        .enumerate()
        .map(|(i, p)| if i % 2 == 0 { *p } else { p.map(|v| -v) })
        .collect();
    let centre = ball
        .iter()
        .fold([0.0; 3], |c, p| [c[0] + p[0], c[1] + p[1], c[2] + p[2]])
        .map(|v| v / 5000.0);
    let oriented = orient_normals(&ball, &index, unoriented, 12, 2);
    assert!(ball
        .iter()
        .zip(&oriented)
        .all(|(p, n)| (0..3).map(|k| (p[k] - centre[k]) * n[k]).sum::<f64>() > 0.0));
}
