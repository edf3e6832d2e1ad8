//! The isolation test of the outlier stage: points standing off a surface are flagged whatever the cloud's
//! density, the surface is not, and a region whose points are all far apart is left to the network.

use pointclean_model::{Config, Head, Stage};
use pointclean_pipeline::{
    clean_cloud, isolated_points, Cancel, Cleaned, Network, Networks, Settings, ISOLATION_FACTOR,
};
use pointclean_spatial::SplitMix64;

/// A 120 × 120 grid on z = 0 with spacing `spacing`, then `off` points 4–6 spacings above random grid points.
fn grid_with_strays(spacing: f64, off: usize, seed: u64) -> Vec<[f64; 3]> {
    let mut pts: Vec<[f64; 3]> = (0..120 * 120)
        .map(|i| [(i % 120) as f64 * spacing, (i / 120) as f64 * spacing, 0.0])
        .collect();
    let mut rng = SplitMix64::new(seed);
    for _ in 0..off {
        let (x, y) = (10.0 + rng.uniform() * 100.0, 10.0 + rng.uniform() * 100.0);
        let h = 4.0 + 2.0 * rng.uniform();
        pts.push([x * spacing, y * spacing, h * spacing]);
    }
    pts
}

#[test]
fn strays_off_a_surface_are_isolated_and_the_surface_is_not() {
    let pts = grid_with_strays(1.0, 20, 5);
    let flags = isolated_points(&pts, 14.3, ISOLATION_FACTOR, 2);
    let grid = 120 * 120;
    assert_eq!(flags[..grid].iter().filter(|&&f| f).count(), 0, "no grid point flagged");
    assert!(
        flags[grid..].iter().all(|&f| f),
        "every stray flagged: {:?}",
        &flags[grid..]
    );
}

#[test]
fn the_test_follows_the_density_not_the_units() {
    let dense = isolated_points(&grid_with_strays(1.0, 20, 9), 14.3, ISOLATION_FACTOR, 1);
    let sparse = isolated_points(&grid_with_strays(40.0, 20, 9), 14.3 * 40.0, ISOLATION_FACTOR, 2);
    assert_eq!(dense, sparse);
}

#[test]
fn a_region_sparser_than_half_the_radius_is_left_alone() {
    // Fewer than 4 neighbours within r/2 everywhere: every isolation distance is capped, nothing stands out.
    let pts = grid_with_strays(1.0, 20, 3);
    let flags = isolated_points(&pts, 1.5, ISOLATION_FACTOR, 2);
    assert!(flags.iter().all(|&f| !f));
}

#[test]
fn a_larger_factor_flags_fewer_points() {
    let pts = grid_with_strays(1.0, 40, 4);
    let count = |f: f64| isolated_points(&pts, 14.3, f, 2).iter().filter(|&&x| x).count();
    let (low, high) = (count(2.0), count(8.0));
    assert!(high < low, "factor 8 flags {high}, factor 2 flags {low}");
}

#[test]
fn duplicated_points_do_not_make_their_neighbours_isolated() {
    // Every grid point stored five times (as some scans repeat returns): the typical distance is 0 there.
    let mut pts: Vec<[f64; 3]> = grid_with_strays(1.0, 0, 1).into_iter().flat_map(|p| [p; 5]).collect();
    pts.push([60.5, 60.5, 0.0]);
    let flags = isolated_points(&pts, 14.3, ISOLATION_FACTOR, 2);
    assert!(
        flags.iter().all(|&f| !f),
        "{} flagged",
        flags.iter().filter(|&&f| f).count()
    );
}

/// An untrained outlier network.
fn untrained() -> Network {
    Network::untrained(&Config::tiny(Stage::Outliers, Head::Dense), 4).unwrap()
}

/// Settings for `nets` with the geometric tests off and the threshold at the score that `below` / `of` of the
/// points of `pts` reach (an untrained network's verdicts: the rest are flagged), and that run's result.
fn network_alone(pts: &[[f64; 3]], nets: &Networks, below: usize, of: usize) -> (Settings, Cleaned) {
    let mut s = Settings::new(14.3);
    s.isolation = None;
    s.off_surface = None;
    s.spacing = None;
    let (alone, _) = clean_cloud(pts, nets, &s).unwrap();
    let mut scores = alone.score.clone();
    scores.sort_by(f32::total_cmp);
    s.threshold = scores[scores.len() * below / of];
    let alone = clean_cloud(pts, nets, &s).unwrap().0;
    (s, alone)
}

/// The indices of the points not in `flagged`, and those points.
fn kept(pts: &[[f64; 3]], flagged: &[bool]) -> (Vec<usize>, Vec<[f64; 3]>) {
    let kept: Vec<usize> = (0..pts.len()).filter(|&i| !flagged[i]).collect();
    let sub = kept.iter().map(|&i| pts[i]).collect();
    (kept, sub)
}

#[test]
fn a_run_tests_isolation_among_the_points_its_network_kept() {
    // Strays, and a clump of them close together: among all points the clump's members have near neighbours.
    let mut pts = grid_with_strays(1.0, 30, 8);
    let mut rng = SplitMix64::new(2);
    for _ in 0..12 {
        pts.push([60.0 + rng.uniform(), 60.0 + rng.uniform(), 5.0 + rng.uniform()]);
    }
    let net = untrained();
    let nets = Networks {
        outliers: Some(&net),
        denoise: None,
    };
    // An untrained network's verdicts: the fifth of the points it scores highest.
    let (mut s, alone) = network_alone(&pts, &nets, 4, 5);
    let found = alone.outlier.iter().filter(|&&f| f).count();
    assert!(found > 0 && found < pts.len(), "the network flags some points: {found}");
    s.isolation = Some(ISOLATION_FACTOR);
    let (run, _) = clean_cloud(&pts, &nets, &s).unwrap();
    let (kept, sub) = kept(&pts, &alone.outlier);
    let mut expected = alone.outlier.clone();
    for (k, f) in isolated_points(&sub, 14.3, ISOLATION_FACTOR, 2).into_iter().enumerate() {
        expected[kept[k]] |= f;
    }
    assert_eq!(run.outlier, expected);
    assert_eq!(run.score, alone.score, "the score stays the network's");
}

#[test]
fn a_run_flags_the_union_of_the_network_and_both_tests_among_the_points_it_kept() {
    use pointclean_pipeline::{off_surface_points, SURFACE_FACTOR};
    // Strays far off the grid (isolated) and a few just above it (off the surface only).
    let mut pts = grid_with_strays(1.0, 30, 8);
    let mut rng = SplitMix64::new(3);
    for _ in 0..15 {
        pts.push([
            10.0 + rng.uniform() * 100.0,
            10.0 + rng.uniform() * 100.0,
            1.5 + rng.uniform(),
        ]);
    }
    let net = untrained();
    let nets = Networks {
        outliers: Some(&net),
        denoise: None,
    };
    let defaults = Settings::new(14.3);
    assert_eq!(
        (defaults.isolation, defaults.off_surface),
        (Some(ISOLATION_FACTOR), Some(SURFACE_FACTOR)),
        "both by default"
    );
    let (mut s, alone) = network_alone(&pts, &nets, 9, 10);
    let (kept, sub) = kept(&pts, &alone.outlier);
    let isolated = isolated_points(&sub, 14.3, ISOLATION_FACTOR, 2);
    let off = off_surface_points(&sub, 14.3, SURFACE_FACTOR, 2);
    assert!(
        off.iter().zip(&isolated).any(|(&o, &i)| o && !i),
        "the off-surface test adds flags"
    );
    let mut expected = alone.outlier.clone();
    for k in 0..kept.len() {
        expected[kept[k]] |= isolated[k] || off[k];
    }
    s.isolation = Some(ISOLATION_FACTOR);
    s.off_surface = Some(SURFACE_FACTOR);
    let (run, _) = clean_cloud(&pts, &nets, &s).unwrap();
    assert_eq!(run.outlier, expected);
    assert_eq!(run.score, alone.score, "the score stays the network's");
}

/// A 50 × 50 grid on z = 0 (spacing 1) and 600 strays uniform in the box 10 spacings above it.
fn grid_under_a_cloud_of_strays() -> Vec<[f64; 3]> {
    let mut pts: Vec<[f64; 3]> = (0..50 * 50).map(|i| [(i % 50) as f64, (i / 50) as f64, 0.0]).collect();
    let mut rng = SplitMix64::new(21);
    for _ in 0..600 {
        pts.push([rng.uniform() * 50.0, rng.uniform() * 50.0, rng.uniform() * 10.0]);
    }
    pts
}

/// By brute force: which of `pts` have their 8th nearest other point (capped at `cap`) farther than `limit`.
fn sparser_than(pts: &[[f64; 3]], limit: f64, cap: f64) -> Vec<bool> {
    eighth_distances(pts).into_iter().map(|d| d.min(cap) > limit).collect()
}

/// By brute force: each point's distance to its 8th nearest other point.
fn eighth_distances(pts: &[[f64; 3]]) -> Vec<f64> {
    pts.iter()
        .enumerate()
        .map(|(i, p)| {
            let mut d: Vec<f64> = (0..pts.len())
                .filter(|&j| j != i)
                .map(|j| (0..3).map(|k| (pts[j][k] - p[k]).powi(2)).sum::<f64>().sqrt())
                .collect();
            d.sort_by(f64::total_cmp);
            d[7]
        })
        .collect()
}

#[test]
fn a_cloud_the_network_finds_crowded_gets_the_spacing_test_among_the_points_it_kept() {
    use pointclean_pipeline::{SpacingTest, CONTAMINATED_SHARE, SPACING_FACTOR};
    let pts = grid_under_a_cloud_of_strays();
    let net = untrained();
    let nets = Networks {
        outliers: Some(&net),
        denoise: None,
    };
    assert_eq!(
        Settings::new(14.3).spacing,
        Some(SpacingTest::default()),
        "on by default"
    );
    assert_eq!(
        SpacingTest::default(),
        SpacingTest {
            factor: SPACING_FACTOR,
            share: CONTAMINATED_SHARE
        }
    );
    // An untrained network flagging a quarter of the points: a crowded cloud.
    let (mut s, alone) = network_alone(&pts, &nets, 3, 4);
    let flagged = alone.outlier.iter().filter(|&&f| f).count();
    s.spacing = Some(SpacingTest::default());
    let check = s
        .contamination_check(&net, &pts, 1.0, &Cancel::default())
        .unwrap()
        .unwrap();
    assert_eq!(check.points, pts.len(), "past the probes, the whole cloud is scored");
    assert!(
        (check.share - flagged as f64 / pts.len() as f64).abs() < 1e-12,
        "{check:?}"
    );
    let (kept, sub) = kept(&pts, &alone.outlier);
    let mut gaps = eighth_distances(&sub);
    gaps.sort_by(f64::total_cmp);
    let typical = gaps[(gaps.len() - 1) / 2];
    let spacing = check.spacing.unwrap();
    assert!(
        (spacing - typical).abs() <= 1e-12 * typical,
        "{spacing} against {typical}"
    );
    let sparse = sparser_than(&sub, SPACING_FACTOR * spacing, 0.5 * 14.3);
    assert!(sparse.iter().any(|&f| f), "the test flags some strays");
    let mut expected = alone.outlier.clone();
    for k in 0..kept.len() {
        expected[kept[k]] |= sparse[k];
    }
    let (run, _) = clean_cloud(&pts, &nets, &s).unwrap();
    assert_eq!(run.outlier, expected);
    let strays = (50 * 50..pts.len())
        .filter(|&i| run.outlier[i] && !alone.outlier[i])
        .count();
    assert!(strays > 0, "the test adds strays the network kept");

    // The same network flagging a twentieth: not crowded, no test, the network's flags.
    let (mut s, alone) = network_alone(&pts, &nets, 19, 20);
    s.spacing = Some(SpacingTest::default());
    let check = s
        .contamination_check(&net, &pts, 1.0, &Cancel::default())
        .unwrap()
        .unwrap();
    assert!(check.share < CONTAMINATED_SHARE && check.spacing.is_none(), "{check:?}");
    assert_eq!(clean_cloud(&pts, &nets, &s).unwrap().0.outlier, alone.outlier);
    // A set flag stops the check.
    let (cancel, flag) = Cancel::new();
    flag.store(true, std::sync::atomic::Ordering::Relaxed);
    assert!(matches!(
        s.contamination_check(&net, &pts, 1.0, &cancel),
        Err(pointclean_pipeline::Error::Cancelled)
    ));
    // A share of 0 makes any cloud crowded.
    s.spacing = Some(SpacingTest {
        share: 0.0,
        ..SpacingTest::default()
    });
    assert!(s
        .contamination_check(&net, &pts, 1.0, &Cancel::default())
        .unwrap()
        .unwrap()
        .spacing
        .is_some());
}
