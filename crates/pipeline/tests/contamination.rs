//! The contamination check and what follows from its verdict, with the shipped outlier network. On a sample
//! of a larger cloud it reads the sample as it reads the cloud: a noisy surface does not count as crowded with
//! outliers because the run read an eighth of it, and a cloud that is crowded still does. On a cloud that is not
//! crowded the noise band keeps the network's flags that are the tails of the surface's noise.

use pointclean_model::Stage;
use pointclean_pipeline::models::default_network;
use pointclean_pipeline::{
    clean_cloud, Cancel, ContaminationCheck, Networks, Settings, CONTAMINATED_SHARE, CONTAMINATION_PROBES,
};
use pointclean_spatial::{auto_radius, SplitMix64};

/// A standard normal draw (Box–Muller).
fn normal(rng: &mut SplitMix64) -> f64 {
    let u = rng.uniform().max(1e-300);
    (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * rng.uniform()).cos()
}

/// `surface` points of a wavy unit square with Gaussian noise `sigma` per axis, then `outliers` points uniform in
/// the box one unit deep around it, shuffled together.
fn wave(surface: usize, sigma: f64, outliers: usize, seed: u64) -> Vec<[f64; 3]> {
    let mut rng = SplitMix64::new(seed);
    let mut pts: Vec<[f64; 3]> = (0..surface)
        .map(|_| {
            let (x, y) = (rng.uniform(), rng.uniform());
            let z = 0.05 * (6.0 * x).sin() * (5.0 * y).cos();
            [x, y, z].map(|v| v + sigma * normal(&mut rng))
        })
        .collect();
    pts.extend((0..outliers).map(|_| [rng.uniform(), rng.uniform(), rng.uniform() - 0.5]));
    for i in (1..pts.len()).rev() {
        pts.swap(i, rng.below(i as u64 + 1) as usize);
    }
    pts
}

/// The check on every eighth point of `pts`, at the radius a run would choose on the whole of it.
fn check_on_an_eighth(pts: &[[f64; 3]]) -> ContaminationCheck {
    let net = default_network(Stage::Outliers).unwrap();
    let radius = auto_radius(pts, 1.0, 640, 0).unwrap();
    let mut s = Settings::new(radius);
    s.threads = 2;
    let sample: Vec<[f64; 3]> = pts.iter().step_by(8).copied().collect();
    let fraction = sample.len() as f64 / pts.len() as f64;
    s.contamination_check(&net, &sample, fraction, &Cancel::default())
        .unwrap()
        .unwrap()
}

#[test]
fn a_noisy_surface_read_through_an_eighth_of_its_points_is_not_crowded() {
    // Noise 0.27 r: at the run's radius the eighth's patches are under-filled and the network flags 22 % of it.
    let check = check_on_an_eighth(&wave(80_000, 0.015, 0, 1));
    assert_eq!(check.points, CONTAMINATION_PROBES, "the probes settle it: {check:?}");
    assert!(
        check.share < 0.5 * CONTAMINATED_SHARE && check.spacing.is_none(),
        "{check:?}"
    );
}

#[test]
fn a_cloud_crowded_with_outliers_read_through_an_eighth_of_its_points_still_is() {
    // 30 % outliers.
    let check = check_on_an_eighth(&wave(56_000, 0.002, 24_000, 2));
    assert_eq!(check.points, 10_000, "past the probes, the whole sample: {check:?}");
    assert!(
        check.share >= CONTAMINATED_SHARE && check.spacing.is_some(),
        "{check:?}"
    );
}

#[test]
fn on_a_cloud_not_crowded_the_noise_band_keeps_the_tails_of_heavy_noise_and_not_the_strays() {
    // Noise 0.3 r, then 40 strays 20 σ above the surface.
    let mut pts = wave(40_000, 0.02, 0, 3);
    let mut rng = SplitMix64::new(4);
    let strays: Vec<usize> = (0..40).map(|_| rng.below(pts.len() as u64) as usize).collect();
    for &i in &strays {
        pts[i][2] += 0.4;
    }
    let net = default_network(Stage::Outliers).unwrap();
    let networks = Networks {
        outliers: Some(&net),
        denoise: None,
    };
    let mut s = Settings::new(auto_radius(&pts, 1.0, 640, 0).unwrap());
    s.threads = 2;
    s.isolation = None;
    s.off_surface = None;
    let with = clean_cloud(&pts, &networks, &s).unwrap();
    s.noise_band = None;
    let without = clean_cloud(&pts, &networks, &s).unwrap();
    let count = |flags: &[bool]| flags.iter().filter(|&&f| f).count();
    let (kept, network) = (with.1.kept_in_noise_band, count(&without.0.outlier));
    // 296 with the outlier pass reading 32 rows of each patch (OUTLIER_STN_POINTS), 400 and more reading 128.
    assert!(network > 200, "the network flags the tails: {network}");
    assert_eq!(
        count(&with.0.outlier) + kept,
        network,
        "the band only keeps the network's flags"
    );
    assert!(kept > network / 2, "most tails kept: {kept} of {network}");
    assert!(
        strays.iter().all(|&i| with.0.outlier[i] && without.0.outlier[i]),
        "every stray flagged"
    );
    assert_eq!(without.1.kept_in_noise_band, 0);
}

#[test]
fn the_outlier_pass_reads_its_stn_rows_and_the_check_reads_the_models_own() {
    // A crowded cloud, so that the check reads every point of it and the scores matter.
    let pts = wave(3_000, 0.004, 1_000, 5);
    let net = default_network(Stage::Outliers).unwrap();
    assert_eq!(net.config().stn_points, None, "the shipped classifier reads every row");
    let radius = auto_radius(&pts, 1.0, 640, 0).unwrap();
    let nets = Networks {
        outliers: Some(&net),
        denoise: None,
    };
    let run = |stn: Option<usize>| {
        let mut s = Settings::new(radius);
        (s.threads, s.outlier_stn_points) = (2, stn);
        let check = s.contamination_check(&net, &pts, 1.0, &Cancel::default()).unwrap();
        (check, clean_cloud(&pts, &nets, &s).unwrap().0.score)
    };
    let (own_check, own) = run(None);
    assert_eq!(Settings::new(radius).outlier_stn_points, Some(32), "the default");
    let (check, part) = run(Some(32));
    assert_eq!(
        check, own_check,
        "the check reads the model's own rows whatever the pass reads"
    );
    assert!(check.is_some_and(|c| c.crowded && c.points == pts.len()), "{check:?}");
    let moved = own.iter().zip(&part).map(|(a, b)| (a - b).abs()).fold(0f32, f32::max);
    assert!(moved > 1e-4, "reading 32 rows changes the scores: {moved}");
    // The same flags on most points: the reading barely moves a verdict.
    let differ = own
        .iter()
        .zip(&part)
        .filter(|(a, b)| (**a > 0.5) != (**b > 0.5))
        .count();
    assert!(differ * 50 < pts.len(), "{differ} verdicts of {} differ", pts.len());
    // Reading as many rows as the model does is the model's own reading, bit for bit.
    let (_, all) = run(Some(net.config().points));
    assert_eq!(all, own);
}
