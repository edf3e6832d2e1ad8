//! The noise-adaptive pass schedule: the estimate follows the noise, clean input is left exactly where it is (and
//! costs no denoiser work), noisy input moves, the local jet blends in where the schedule asks, the denoiser's
//! predictions weigh towards patch centres, and `--iterations` values parse.

use pointclean_model::{Config, Head, Stage};
use pointclean_pipeline::{
    clean_cloud, noise_estimate, outlier_scores_at, Knot, Network, Networks, NoiseEstimate, PassSchedule, Settings,
    SparseJet, CENTRE_WEIGHT, THIN_WALLS,
};
use pointclean_spatial::SplitMix64;

/// A 120 × 120 grid, spacing 1, on the plane z = 0, with Gaussian noise of σ along z.
fn plane(sigma: f64, seed: u64) -> Vec<[f64; 3]> {
    let mut rng = SplitMix64::new(seed);
    let mut gauss = move || {
        let (u, v) = (rng.uniform().max(1e-300), rng.uniform());
        (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
    };
    (0..120 * 120)
        .map(|i| [(i % 120) as f64, (i / 120) as f64, sigma * gauss()])
        .collect()
}

/// About 640 grid points in a ball, the training density.
const RADIUS: f64 = 14.3;

fn untrained_denoiser() -> Network {
    Network::untrained(&Config::tiny(Stage::Denoise, Head::Dense), 3).unwrap()
}

fn denoise_only(net: &Network) -> Networks<'_> {
    Networks {
        outliers: None,
        denoise: Some(net),
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.retain(|x| !x.is_nan());
    let mid = (v.len() - 1) / 2;
    *v.select_nth_unstable_by(mid, f64::total_cmp).1
}

#[test]
fn the_schedule_interpolates_between_knots_and_holds_past_the_ends() {
    let knot = Knot::new;
    let s = PassSchedule::from_knots(vec![
        knot(1.0, 0.0, 1.0, 0.4),
        knot(3.0, 2.0, 1.0, 0.4),
        knot(5.0, 4.0, 2.0, 1.0),
    ]);
    assert_eq!(s.at(0.0), (0.0, 1.0));
    assert_eq!(s.at(2.0), (1.0, 1.0));
    assert_eq!(s.at(4.0), (3.0, 1.5));
    assert_eq!(s.at(50.0), (4.0, 2.0));
    assert_eq!(s.at(f64::NAN), (0.0, 1.0), "no estimate, no passes");
    assert_eq!(s.max(), 4);
    assert_eq!((s.scale_at(0.0), s.scale_at(3.0), s.scale_at(9.0)), (0.4, 0.4, 1.0));
    assert!((s.scale_at(4.0) - 0.7).abs() < 1e-12, "halfway: {}", s.scale_at(4.0));
    assert_eq!(s.scale_at(f64::NAN), 1.0);
    assert_eq!(PassSchedule::constant(1.5, 2.0).at(0.3), (1.5, 2.0));
    assert_eq!(PassSchedule::constant(1.0, 1.0).with_scale(0.5).scale_at(0.2), 0.5);
    assert_eq!(PassSchedule::constant(1.5, 2.0).max(), 2);
}

#[test]
fn the_noise_estimate_follows_the_noise_of_a_plane() {
    let narrow = |e: Vec<NoiseEstimate>| median(e.into_iter().map(|e| e.narrow).collect());
    let wide = |e: Vec<NoiseEstimate>| median(e.into_iter().map(|e| e.wide).collect());
    let flat = noise_estimate(&plane(0.0, 1), RADIUS, 2);
    assert!(narrow(flat.clone()) < 1e-6, "a flat grid: {}", narrow(flat.clone()));
    assert!(wide(flat.clone()) < 1e-6, "a flat grid, wide: {}", wide(flat));
    let (mut last, mut last_wide) = (0.0, 0.0);
    for sigma in [0.1, 0.3, 0.6] {
        let e = noise_estimate(&plane(sigma, 2), RADIUS, 2);
        let (est, w) = (narrow(e.clone()), wide(e));
        assert!(est > 0.6 * sigma && est < 1.1 * sigma, "σ {sigma}: estimate {est}");
        assert!(w > 0.8 * sigma && w < 1.1 * sigma, "σ {sigma}: wide estimate {w}");
        assert!(est > last && w > last_wide, "grows with the noise");
        (last, last_wide) = (est, w);
    }
}

#[test]
fn the_density_correction_lowers_the_key_to_the_wide_estimate_and_never_raises_it() {
    let s = PassSchedule {
        density: vec![(0.0, 0.0), (0.1, 0.05), (0.2, 0.07)],
        ..PassSchedule::from_knots(vec![Knot::new(0.0, 1.0, 1.0, 1.0)])
    };
    let e = |narrow: f64, wide: f64| NoiseEstimate {
        narrow,
        wide,
        sheets: f64::NAN,
    };
    let close = |a: f64, b: f64| (a - b).abs() < 1e-12;
    // Wide 0.15 r maps to 0.06 r: below the narrow 0.08 r (a sparse cloud), the key.
    assert!(close(s.key(e(0.8, 1.5), 10.0), 0.06), "{}", s.key(e(0.8, 1.5), 10.0));
    // Above the narrow 0.03 r (surface detail in the wide fit): the narrow estimate stands.
    assert!(close(s.key(e(0.3, 1.5), 10.0), 0.03));
    // Past the table's end, along its last segment.
    assert!(close(s.key(e(0.9, 3.0), 10.0), 0.09));
    assert!(
        close(s.key(e(0.3, f64::NAN), 10.0), 0.03),
        "no wide estimate: the narrow one"
    );
    assert!(s.key(e(f64::NAN, 1.0), 10.0).is_nan(), "no estimate: no key");
    let plain = PassSchedule {
        density: Vec::new(),
        ..s
    };
    assert!(
        close(plain.key(e(0.8, 1.5), 10.0), 0.08),
        "no table: the narrow estimate"
    );
}

#[test]
fn the_sparse_jet_raises_the_jet_only_where_the_knots_blend_it_in() {
    let knot = Knot::new;
    // The jet from key 0.02 (weight 0 there) to 0.03 (0.5), none again from 0.07.
    let s = PassSchedule {
        sparse_jet: Some(SparseJet {
            ratio: (1.0, 1.2),
            keys: [0.02, 0.03, 0.06, 0.07],
            weight: 0.6,
            points: 64.0,
        }),
        ..PassSchedule::from_knots(vec![
            knot(0.02, 1.0, 1.0, 0.4),
            knot(0.03, 3.0, 1.0, 0.4).with_jet(0.5, 32.0),
            knot(0.06, 4.0, 2.0, 0.6).with_jet(0.2, 100.0),
            knot(0.07, 4.0, 2.0, 1.0).with_jet(0.0, 100.0),
        ])
    };
    let r = 10.0;
    // Without a density table the key is the 16-point estimate itself (ratio 1): the knots' weights.
    let e = |key: f64| NoiseEstimate {
        narrow: key * r,
        wide: f64::NAN,
        sheets: f64::NAN,
    };
    for key in [0.01, 0.025, 0.045, 0.065, 0.09] {
        assert_eq!(s.jet_for(e(key), r), s.jet_at(key), "dense, key {key}");
    }
    // A sparse point: its 16-point estimate 1.2× its (density-corrected) key.
    let sparse = |key: f64| {
        let corrected = PassSchedule {
            density: vec![(0.0, 0.0), (1.0, key)],
            ..s.clone()
        };
        corrected.jet_for(
            NoiseEstimate {
                narrow: 1.2 * key * r,
                wide: r,
                sheets: f64::NAN,
            },
            r,
        )
    };
    // (key, weight and points expected): whole between the ramps; no passes, no jet; none where the jet starts;
    // heavy noise keeps the knots'; halfway up the first ramp (knots' 0.25 with 32 points, half of the way to 0.6
    // with 64) and halfway down the last (knots' 0.1 with 100 points, half of the way).
    for (key, (weight, points)) in [
        (0.045, (0.6, 64)),
        (0.015, (0.0, 32)),
        (0.02, (0.0, 32)),
        (0.09, (0.0, 100)),
        (0.025, (0.425, 48)),
        (0.065, (0.35, 82)),
    ] {
        let (w, p) = sparse(key);
        assert!((w - weight).abs() < 1e-12 && p == points, "key {key}: {:?}", (w, p));
    }
    // A weight is never lowered, and a schedule without it is the knots' alone.
    let at_045 = NoiseEstimate {
        narrow: 1.2 * 0.045 * r,
        wide: r,
        sheets: f64::NAN,
    };
    let heavy = PassSchedule {
        knots: vec![knot(0.0, 3.0, 1.0, 0.4).with_jet(0.8, 32.0)],
        density: vec![(0.0, 0.0), (1.0, 0.045)],
        ..s.clone()
    };
    assert_eq!(heavy.jet_for(at_045, r), (0.8, 32));
    let plain = PassSchedule {
        sparse_jet: None,
        density: vec![(0.0, 0.0), (1.0, 0.045)],
        ..s.clone()
    };
    assert_eq!(plain.jet_for(at_045, r), s.jet_at(0.045));
    assert!(PassSchedule::calibrated().sparse_jet.is_some());
    let mut settings = Settings::new(1.0);
    settings.drop_jet();
    assert_eq!(settings.schedule.unwrap().sparse_jet, None, "--no-jet drops it too");
}

#[test]
fn the_faces_of_a_thin_wall_read_as_two_sheets_and_one_noisy_plane_does_not() {
    let sigma = 0.3;
    let one = plane(sigma, 5);
    // A wall 4σ thick, both faces sampled (the second grid offset by half a spacing).
    let mut wall = plane(sigma, 6);
    wall.extend(
        plane(sigma, 7)
            .into_iter()
            .map(|p| [p[0] + 0.5, p[1] + 0.5, p[2] + 4.0 * sigma]),
    );
    let sheets = |xyz: &[[f64; 3]]| median(noise_estimate(xyz, RADIUS, 2).iter().map(|e| e.sheets).collect());
    let (s1, s2) = (sheets(&one), sheets(&wall));
    assert!(s1 > THIN_WALLS.kurtosis.0, "one plane: {s1}");
    assert!(s2 < THIN_WALLS.kurtosis.1, "two faces: {s2}");
}

#[test]
fn thin_walls_cap_the_patch_scale_step_passes_and_jet_and_nothing_else() {
    let s = PassSchedule::calibrated();
    let without = PassSchedule {
        thin_walls: None,
        ..s.clone()
    };
    let r = 10.0;
    // Heavy noise: the knots give 4 long passes in large patches and a jet of 100 points.
    let at = |sheets: f64| NoiseEstimate {
        narrow: 0.065 * r,
        wide: f64::NAN,
        sheets,
    };
    let knots = without.plan(at(-1.5), r);
    assert!(knots.passes > 3.0 && knots.step > 1.5 && knots.scale > 0.5 && knots.jet_points > 90);
    for sheets in [0.0, THIN_WALLS.kurtosis.0, f64::NAN] {
        assert_eq!(s.plan(at(sheets), r), knots, "one sheet ({sheets}): the knots'");
    }
    let two = s.plan(at(THIN_WALLS.kurtosis.1 - 0.5), r);
    assert_eq!(
        (two.passes, two.step, two.scale, two.jet_points as f64, two.jet),
        (
            THIN_WALLS.passes,
            THIN_WALLS.step,
            THIN_WALLS.scale,
            THIN_WALLS.jet_points,
            knots.jet
        )
    );
    // Halfway down the ramp, which has moved down with the key (0.065), halfway to the caps.
    let shift = THIN_WALLS.drift.1 * (0.065 - THIN_WALLS.drift.0);
    let half = s.plan(at(0.5 * (THIN_WALLS.kurtosis.0 + THIN_WALLS.kurtosis.1) + shift), r);
    assert!(
        (half.scale - 0.5 * (knots.scale + THIN_WALLS.scale)).abs() < 1e-9,
        "{half:?}"
    );
    // One reading gets less of the caps at a heavier key, and where the ramp has moved past it none.
    let mid = 0.5 * (THIN_WALLS.kurtosis.0 + THIN_WALLS.kurtosis.1);
    let light_key = THIN_WALLS.drift.0;
    assert!((THIN_WALLS.share(mid, light_key) - 0.5).abs() < 1e-12);
    assert!(THIN_WALLS.share(mid, light_key + 0.02) < 0.5);
    let past = light_key + (mid - THIN_WALLS.kurtosis.0) / THIN_WALLS.drift.1;
    assert_eq!(THIN_WALLS.share(mid, past + 1e-3), 0.0);
    let heavy = NoiseEstimate {
        narrow: (past + 1e-3) * r,
        ..at(mid)
    };
    assert_eq!(s.plan(heavy, r), without.plan(heavy, r));
    // Light noise: its patches already under the cap keep their scale.
    let light = NoiseEstimate {
        narrow: 0.03 * r,
        ..at(-1.5)
    };
    let (capped, knots) = (s.plan(light, r), without.plan(light, r));
    assert_eq!(capped.scale, knots.scale);
    assert_eq!((knots.passes, capped.passes), (3.0, THIN_WALLS.passes));
}

#[test]
fn clean_input_stays_exactly_where_it_is_and_noisy_input_moves() {
    let net = untrained_denoiser();
    let networks = denoise_only(&net);
    let settings = Settings::new(RADIUS);
    assert!(settings.schedule.is_some(), "the default adapts the passes");
    let clean = plane(0.0, 1);
    let (out, stats) = clean_cloud(&clean, &networks, &settings).unwrap();
    assert_eq!(out.xyz, clean, "not one coordinate changed");
    assert_eq!(stats.core_passes, 0.0);
    assert_eq!(stats.denoise_patches, 0, "no denoiser work on clean input");
    // Noise of a tenth of the radius: the schedule gives passes, so points move (the untrained network's
    // displacements are not meant to help).
    let noisy = plane(0.1 * RADIUS, 4);
    let (out, stats) = clean_cloud(&noisy, &networks, &settings).unwrap();
    assert!(stats.core_passes > noisy.len() as f64, "{} passes", stats.core_passes);
    assert!(stats.denoise_patches > 0);
    let moved = out.xyz.iter().zip(&noisy).filter(|(a, b)| a != b).count();
    assert!(moved > noisy.len() * 9 / 10, "{moved} moved");
}

#[test]
fn the_local_jet_blends_into_the_networks_positions_by_its_weight() {
    let net = untrained_denoiser();
    let networks = denoise_only(&net);
    let noisy = plane(0.05 * RADIUS, 6);
    let run = |passes: f64, jet: f64| {
        let mut s = Settings::new(RADIUS);
        s.set_schedule(PassSchedule::from_knots(vec![
            Knot::new(0.0, passes, 1.0, 1.0).with_jet(jet, 32.0)
        ]));
        clean_cloud(&noisy, &networks, &s).unwrap().0.xyz
    };
    let rms = |xyz: &[[f64; 3]]| (xyz.iter().map(|p| p[2] * p[2]).sum::<f64>() / xyz.len() as f64).sqrt();
    // The jet alone: every point on a quadric through its 32 nearest, nearly the plane itself.
    let jet = run(0.0, 1.0);
    assert!(rms(&jet) < 0.4 * rms(&noisy), "{} against {}", rms(&jet), rms(&noisy));
    let mut s = Settings::new(RADIUS);
    let light = |s: &Settings| s.schedule.as_ref().unwrap().jet_at(0.035).0;
    assert!(light(&s) > 0.0, "the default blends the jet in at light noise");
    s.drop_jet();
    assert_eq!(light(&s), 0.0, "--no-jet");
    // Half of each: the midpoint of the network's positions and the jet's.
    let (network, half) = (run(2.0, 0.0), run(2.0, 0.5));
    assert_eq!(run(0.0, 0.0), noisy, "no passes, no jet: nothing moves");
    for ((h, n), j) in half.iter().zip(&network).zip(&jet) {
        for k in 0..3 {
            assert!((h[k] - 0.5 * (n[k] + j[k])).abs() < 1e-9, "{h:?} from {n:?} and {j:?}");
        }
    }
}

/// `noisy` after two denoising passes of the untrained denoiser, with `tweak` applied to the default settings.
fn two_passes(noisy: &[[f64; 3]], tweak: impl Fn(&mut Settings)) -> Vec<[f64; 3]> {
    let net = untrained_denoiser();
    let mut s = Settings::new(RADIUS);
    s.set_passes("2", 1.0).unwrap();
    tweak(&mut s);
    clean_cloud(noisy, &denoise_only(&net), &s).unwrap().0.xyz
}

/// How many points `a` and `b` hold in different places.
fn differ(a: &[[f64; 3]], b: &[[f64; 3]]) -> usize {
    a.iter().zip(b).filter(|(a, b)| a != b).count()
}

#[test]
fn the_denoisers_patches_follow_the_scale() {
    let noisy = plane(0.1 * RADIUS, 4);
    let run = |scale: Option<f64>| {
        two_passes(&noisy, |s| {
            if let Some(scale) = scale {
                s.set_denoise_scale(scale);
            }
        })
    };
    let (full, same, half) = (run(None), run(Some(1.0)), run(Some(0.5)));
    assert_eq!(full, same, "scale 1 is the run's radius");
    let moved = differ(&half, &noisy);
    assert!(moved > noisy.len() * 9 / 10, "{moved} moved at half the radius");
    let differ = differ(&half, &full);
    assert!(
        differ > noisy.len() * 9 / 10,
        "{differ} differ: smaller patches, other displacements"
    );
}

#[test]
fn the_denoisers_predictions_are_weighted_towards_patch_centres_by_default() {
    let noisy = plane(0.1 * RADIUS, 4);
    let run = |power: f64| two_passes(&noisy, |s| s.centre_weight = power);
    const { assert!(CENTRE_WEIGHT > 0.0) };
    let weighted = run(CENTRE_WEIGHT);
    assert_eq!(
        two_passes(&noisy, |_| ()),
        weighted,
        "the default weighs by CENTRE_WEIGHT"
    );
    for (p, other) in [(0.0, run(0.0)), (3.0, run(3.0))] {
        let differ = differ(&weighted, &other);
        assert!(differ > noisy.len() * 9 / 10, "power {p}: {differ} differ");
    }
}

#[test]
fn iterations_values_parse() {
    let mut s = Settings::new(1.0);
    s.set_passes("3", 1.0).unwrap();
    assert_eq!(
        (s.iterations, s.schedule.is_none()),
        (3, true),
        "a count: PointCleanNet's fixed passes"
    );
    s.set_passes("1.5", 1.0).unwrap();
    assert_eq!(s.iterations, 2);
    assert_eq!(s.schedule, Some(PassSchedule::constant(1.5, 1.0)));
    s.set_passes("2", 1.5).unwrap();
    assert_eq!(s.schedule, Some(PassSchedule::constant(2.0, 1.5)));
    s.set_passes("AUTO", 1.0).unwrap();
    assert_eq!(s.schedule, Some(PassSchedule::calibrated()));
    assert_eq!(s.iterations, PassSchedule::calibrated().max());
    for bad in ["", "x", "-1", "inf", "1e9"] {
        assert!(s.set_passes(bad, 1.0).is_err(), "{bad:?}");
    }
    assert!(s.set_passes("2", 0.0).is_err(), "step 0");
}

#[test]
fn spot_scores_are_the_whole_clouds_scores_of_those_points() {
    let cloud = plane(0.3, 7);
    let mut settings = Settings::new(RADIUS);
    settings.seed = 9;
    let which: Vec<usize> = (0..cloud.len()).step_by(97).collect();
    for head in [Head::Dense, Head::Center] {
        let net = Network::untrained(&Config::tiny(Stage::Outliers, head), 4).unwrap();
        let nets = Networks {
            outliers: Some(&net),
            denoise: None,
        };
        let (whole, _) = clean_cloud(&cloud, &nets, &settings).unwrap();
        let spot = outlier_scores_at(&cloud, &net, &settings, &which).unwrap();
        assert_eq!(spot.len(), which.len());
        for (&i, &p) in which.iter().zip(&spot) {
            assert!(
                (p - whole.score[i]).abs() < 1e-5,
                "{head:?} point {i}: {p} vs {}",
                whole.score[i]
            );
        }
        let spread = spot.iter().fold(f32::INFINITY, |a, &b| a.min(b)) < spot.iter().fold(0f32, |a, &b| a.max(b));
        assert!(spread, "{head:?}: untrained scores still differ between points");
        // Smaller outlier balls are other patches: other scores, and a whole run agrees with the spot check.
        let mut small = settings.clone();
        small.outlier_radius = Some(0.5);
        let (whole_small, _) = clean_cloud(&cloud, &nets, &small).unwrap();
        let spot_small = outlier_scores_at(&cloud, &net, &small, &which).unwrap();
        assert_ne!(spot_small, spot, "{head:?}: --outlier-radius is used");
        for (&i, &p) in which.iter().zip(&spot_small) {
            assert!((p - whole_small.score[i]).abs() < 1e-5);
        }
    }
}

/// [`plane`] with ripples of amplitude `amp` and a wavelength of 2.5 spacings where x ≥ 60: detail at the
/// sampling scale, which the local noise estimate cannot tell from noise.
fn rippled(sigma: f64, amp: f64, seed: u64) -> Vec<[f64; 3]> {
    let k = std::f64::consts::TAU / 2.5;
    let mut cloud = plane(sigma, seed);
    for p in cloud.iter_mut().filter(|p| p[0] >= 60.0) {
        p[2] += amp * (k * p[0]).sin() * (k * p[1]).sin();
    }
    cloud
}

#[test]
fn a_cloud_that_reads_noise_free_is_not_denoised_though_its_detail_reads_as_noise() {
    let net = untrained_denoiser();
    let nets = denoise_only(&net);
    let settings = Settings::new(RADIUS);
    let schedule = settings.schedule.clone().unwrap();
    let moved = |a: &[[f64; 3]], b: &[[f64; 3]]| a.iter().zip(b).filter(|(p, q)| p != q).count();

    let detailed = rippled(0.0, 0.5, 1);
    let keys: Vec<f64> = noise_estimate(&detailed, RADIUS, 2)
        .into_iter()
        .map(|e| schedule.key(e, RADIUS))
        .collect();
    let noisy_reading = keys.iter().filter(|&&k| k > 0.015).count();
    assert!(
        noisy_reading > 4000,
        "{noisy_reading} points: the ripples must read as noise to the schedule"
    );
    let check = settings.noise_free_check(&detailed).unwrap();
    assert!(check.noise_free && check.share > 0.3 && check.share < 0.7, "{check:?}");
    let (out, stats) = clean_cloud(&detailed, &nets, &settings).unwrap();
    assert_eq!(
        moved(&out.xyz, &detailed),
        0,
        "a noise-free cloud stays exactly in place"
    );
    assert_eq!((stats.denoise_patches, stats.core_passes), (0, 0.0));

    // Without the check the ripples are denoised (flattened, with a trained network).
    let mut unchecked = settings.clone();
    unchecked.schedule.as_mut().unwrap().noise_free = None;
    assert_eq!(unchecked.noise_free_check(&detailed), None);
    let (out, _) = clean_cloud(&detailed, &nets, &unchecked).unwrap();
    assert!(moved(&out.xyz, &detailed) > 4000);

    // Noise over the whole cloud: no point reads noise-free, and the check changes nothing.
    let noisy = rippled(0.3, 0.5, 2);
    let check = settings.noise_free_check(&noisy).unwrap();
    assert_eq!((check.share, check.noise_free), (0.0, false));
    let (a, _) = clean_cloud(&noisy, &nets, &settings).unwrap();
    let (b, _) = clean_cloud(&noisy, &nets, &unchecked).unwrap();
    assert!(moved(&a.xyz, &noisy) > 10_000);
    assert_eq!(a.xyz, b.xyz);

    // A share above what the cloud reads denoises it; a fixed pass count never checks.
    let mut strict = settings.clone();
    strict.schedule.as_mut().unwrap().noise_free = Some(0.9);
    assert!(!strict.noise_free_check(&detailed).unwrap().noise_free);
    let mut fixed = settings.clone();
    fixed.set_passes("1.5", 1.0).unwrap();
    assert_eq!(fixed.noise_free_check(&detailed), None);
    fixed.set_passes("2", 1.0).unwrap();
    assert_eq!(fixed.noise_free_check(&detailed), None);
}
