//! The off-surface test of the outlier stage: points standing a little off a surface (too close to it for the
//! isolation test) are flagged, the surface is not, however curved; the bar follows the surface's noise and
//! neither the units nor duplicated returns move it.

use pointclean_pipeline::{isolated_points, off_surface_points, ISOLATION_FACTOR, SURFACE_FACTOR};
use pointclean_spatial::SplitMix64;

/// Grid points of a 120 × 120 grid (spacing 1) on a gently waving surface, with Gaussian noise of `sigma`
/// along z, then `off` (at most 25) strays `height` spacings above it; all scaled by `scale`.
fn waves_with_strays(sigma: f64, off: usize, height: f64, scale: f64, seed: u64) -> Vec<[f64; 3]> {
    let surface = |x: f64, y: f64| 3.0 * (x / 15.0).sin() * (y / 15.0).cos();
    let mut rng = SplitMix64::new(seed);
    let mut gauss = move || {
        // Box–Muller from two uniforms in (0, 1].
        let (u, v) = (1.0 - rng.uniform(), rng.uniform());
        (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
    };
    let mut pts: Vec<[f64; 3]> = (0..120 * 120)
        .map(|i| {
            let (x, y) = ((i % 120) as f64, (i / 120) as f64);
            [x, y, surface(x, y) + sigma * gauss()]
        })
        .collect();
    // Strays 20 spacings apart (so that none is in another's neighbourhood), jittered.
    let mut rng = SplitMix64::new(seed ^ 0x5EED);
    for k in 0..off {
        let x = 15.0 + 20.0 * (k % 5) as f64 + rng.uniform() * 5.0;
        let y = 15.0 + 20.0 * (k / 5 % 5) as f64 + rng.uniform() * 5.0;
        pts.push([x, y, surface(x, y) + height]);
    }
    pts.iter().map(|p| p.map(|c| c * scale)).collect()
}

const GRID: usize = 120 * 120;
const R: f64 = 14.3;

fn count(flags: &[bool]) -> usize {
    flags.iter().filter(|&&f| f).count()
}

#[test]
fn strays_two_spacings_off_a_curved_surface_are_flagged_and_the_surface_is_not() {
    let pts = waves_with_strays(0.0, 25, 2.0, 1.0, 5);
    let flags = off_surface_points(&pts, R, SURFACE_FACTOR, 2);
    assert_eq!(count(&flags[..GRID]), 0, "no surface point flagged");
    assert!(
        flags[GRID..].iter().all(|&f| f),
        "every stray flagged: {:?}",
        &flags[GRID..]
    );
    // The isolation test cannot see them: their 4th neighbour is barely farther than on the surface.
    assert_eq!(count(&isolated_points(&pts, R, ISOLATION_FACTOR, 2)[GRID..]), 0);
}

#[test]
fn a_point_less_than_a_spacing_off_a_clean_surface_is_left_alone() {
    let flags = off_surface_points(&waves_with_strays(0.0, 25, 0.6, 1.0, 6), R, SURFACE_FACTOR, 2);
    assert_eq!(count(&flags), 0);
}

#[test]
fn the_bar_follows_the_noise_of_the_surface() {
    // With noise of half a spacing, strays 3 spacings up are within the surface's own spread × the factor.
    let clean = off_surface_points(&waves_with_strays(0.0, 25, 3.0, 1.0, 7), R, SURFACE_FACTOR, 2);
    let noisy = off_surface_points(&waves_with_strays(0.5, 25, 3.0, 1.0, 7), R, SURFACE_FACTOR, 2);
    assert_eq!(count(&clean[GRID..]), 25);
    assert_eq!(
        count(&noisy),
        0,
        "neither the noisy surface nor the strays within its spread"
    );
    // Far enough off the noisy surface (and within r/2 of it), they stand out again.
    let far = off_surface_points(&waves_with_strays(0.5, 25, 12.0, 1.0, 7), 2.0 * R, SURFACE_FACTOR, 2);
    assert_eq!(count(&far[..GRID]), 0);
    assert_eq!(count(&far[GRID..]), 25);
    // A smaller factor flags more of the noisy surface's own tail.
    let low = off_surface_points(&waves_with_strays(0.5, 0, 0.0, 1.0, 7), R, 2.0, 2);
    assert!(count(&low) > 0);
}

#[test]
fn the_test_follows_the_geometry_not_the_units() {
    let unit = off_surface_points(&waves_with_strays(0.1, 25, 4.0, 1.0, 9), R, SURFACE_FACTOR, 1);
    let scaled = off_surface_points(&waves_with_strays(0.1, 25, 4.0, 40.0, 9), R * 40.0, SURFACE_FACTOR, 2);
    assert_eq!(unit, scaled);
    assert_eq!(count(&unit[GRID..]), 25);
}

#[test]
fn too_few_neighbours_within_half_the_radius_give_no_verdict() {
    // Fewer than 10 others within r/2 = 1.5 spacings: no jet, nothing flagged.
    let flags = off_surface_points(&waves_with_strays(0.0, 25, 2.0, 1.0, 3), 3.0, SURFACE_FACTOR, 2);
    assert_eq!(count(&flags), 0);
}

#[test]
fn duplicated_points_give_no_verdict() {
    // Every grid point stored five times: the typical spacing is 0 there.
    let mut pts: Vec<[f64; 3]> = waves_with_strays(0.0, 0, 0.0, 1.0, 1)
        .into_iter()
        .flat_map(|p| [p; 5])
        .collect();
    pts.push([60.5, 60.5, 5.0]);
    assert_eq!(count(&off_surface_points(&pts, R, SURFACE_FACTOR, 2)), 0);
}

#[test]
fn a_wire_above_the_ground_is_not_off_its_own_line() {
    // A power line (points every 0.3 spacings along x, sagging, jittered by 0.01) 10 spacings above clean ground: its
    // nearest neighbours are collinear, a degenerate jet that must not flag it.
    let mut pts = waves_with_strays(0.0, 0, 0.0, 1.0, 2);
    let mut rng = SplitMix64::new(4);
    let wire: Vec<[f64; 3]> = (0..300)
        .map(|k| {
            let x = 10.0 + 0.3 * k as f64;
            let jitter = 0.02 * (rng.uniform() - 0.5);
            [x, 60.0 + jitter, 13.0 + 0.0005 * (x - 55.0).powi(2) - jitter]
        })
        .collect();
    pts.extend(&wire);
    let flags = off_surface_points(&pts, R, SURFACE_FACTOR, 2);
    assert_eq!(count(&flags[GRID..]), 0, "wire points flagged");
    assert_eq!(count(&flags[..GRID]), 0);
}
