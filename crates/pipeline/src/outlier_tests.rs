//! The geometric outlier tests beside the network, run among the points it kept: isolation (a radius filter
//! whose radius follows the local density), off-surface (far from the local jet), spacing (sparser than the
//! cloud's typical spacing, on a cloud crowded with outliers); and the noise band, which keeps the network's
//! flags that lie within the noise of the kept surface (on a cloud not crowded with outliers).

use pointclean_spatial::{par_map_with, Cloud, Jet, KnnGrid, KnnScratch, Near};

use crate::noise::lower_median;
use crate::tile::whole_cloud;

/// The spacing test of the outlier stage ([`Settings::spacing`](crate::Settings::spacing)): in a cloud where the outlier network flags at
/// least `share` of the points (the synthetic outlier sets of the paper's protocol: 22–27 %; real scans: at most
/// 2.6 %, `docs/MODELS.md`), a point the network kept whose [`SPACING_K`]-th nearest kept point lies farther than
/// `factor` times the cloud's typical such distance is an outlier too. It is a radius filter whose radius follows
/// the cloud's own spacing: where outliers crowd a cloud they can also crowd the surface around the ones the
/// network missed, which the isolation test, judging by the spacing around a point, then cannot see.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SpacingTest {
    /// Times the typical spacing beyond which a point is sparse.
    pub factor: f64,
    /// Share of the points the network flags from which a cloud counts as contaminated.
    pub share: f64,
}

impl Default for SpacingTest {
    /// [`SPACING_FACTOR`] from [`CONTAMINATED_SHARE`].
    fn default() -> SpacingTest {
        SpacingTest {
            factor: SPACING_FACTOR,
            share: CONTAMINATED_SHARE,
        }
    }
}

/// Neighbour whose distance the spacing test reads: the 8th.
pub const SPACING_K: usize = 8;

/// The default [`SpacingTest::factor`] (`docs/MODELS.md`: the one of 1.4, 1.5 and 1.6, with the 6th or the 8th
/// neighbour, that gave at least the best radius filter's F1 and F2 on every training outlier set).
pub const SPACING_FACTOR: f64 = 1.5;

/// The default [`SpacingTest::share`]: above the 2.6 % the network flags on any real scan, below the 22 % it
/// flags on any synthetic set with 30 % outliers.
pub const CONTAMINATED_SHARE: f64 = 0.1;

/// Neighbour whose distance measures a point's isolation: the 4th (a radius filter that asks for 4
/// neighbours, the best classic setting on the paper's outlier sets, flags the same points at the right radius).
pub const ISOLATION_K: usize = 4;

/// Points around a point whose isolation distances give the typical one (their median).
pub const ISOLATION_REFERENCE: usize = 32;

/// The default [`Settings::isolation`](crate::Settings::isolation) factor (`docs/MODELS.md`).
pub const ISOLATION_FACTOR: f64 = 3.0;

/// Which points of a whole cloud are isolated at patch radius `radius`: see [`Settings::isolation`](crate::Settings::isolation). A run tests
/// the points its network kept, so its flags are the network's plus this function's on those points.
pub fn isolated_points(xyz: &[[f64; 3]], radius: f64, factor: f64, threads: usize) -> Vec<bool> {
    let (cloud, dist) = whole_cloud(xyz);
    isolation(&cloud, &dist, 0.0, radius, factor, threads, None)
}

/// The distance of the [`ISOLATION_K`]-th nearest other point in `near` (a k-NN list that starts with the point
/// itself), `cap` when the list is shorter.
fn isolation_distance(near: &[Near], cap: f64) -> f64 {
    if near.len() > ISOLATION_K {
        near[ISOLATION_K].dist
    } else {
        cap
    }
}

/// The isolation test of the points within `margin` of the core (false elsewhere), on the cloud's positions.
///
/// A point's isolation distance is that of its [`ISOLATION_K`]-th nearest other point, capped at r/2; the
/// typical distance around it is the median of the isolation distances of its [`ISOLATION_REFERENCE`] nearest
/// points within r/2 (itself included). It is isolated when its own is more than `factor` times the typical one:
/// a radius filter whose radius follows the local density, so that it means the same on a dense shape and a
/// sparse LIDAR tile, and that leaves alone a sparse region whose points are all as far apart (they are the
/// network's to judge), and points among duplicates (a typical distance of 0). It reads r from a point, within
/// any head's outlier reach. Where the off-surface test's `offsets` of the same points are given, their
/// spacings are the isolation distances (the same neighbour within the same cap), not searched again.
pub(crate) fn isolation(
    cloud: &Cloud,
    dist: &[f64],
    margin: f64,
    r: f64,
    factor: f64,
    threads: usize,
    offsets: Option<&SurfaceOffsets>,
) -> Vec<bool> {
    let cap = 0.5 * r;
    let gap = isolation_distances(cloud, dist, margin, cap, threads, offsets);
    let reference = KnnGrid::new(cloud, ISOLATION_REFERENCE);
    par_map_with(dist.len(), threads, KnnScratch::default, |(scratch, near), i| {
        if dist[i] > margin {
            return false;
        }
        reference.knn(&cloud.xyz()[i], ISOLATION_REFERENCE, Some(cap), scratch, near);
        let typical = lower_median(near.iter().map(|m| gap[m.index as usize]));
        // Where most neighbours are duplicates the typical distance is 0 and says nothing: no verdict.
        typical > 0.0 && gap[i] > factor * typical
    })
}

/// The isolation distance (capped at `cap`) of each point within `margin` + `cap` of the core (`NaN` elsewhere):
/// the spacings of `offsets` where given.
fn isolation_distances(
    cloud: &Cloud,
    dist: &[f64],
    margin: f64,
    cap: f64,
    threads: usize,
    offsets: Option<&SurfaceOffsets>,
) -> Vec<f64> {
    if let Some(o) = offsets {
        assert!(
            o.local.len() == dist.len() && o.cap == cap,
            "offsets of the same points and cap"
        );
        return o.local.iter().map(|&(_, spacing)| spacing).collect();
    }
    let own = KnnGrid::new(cloud, ISOLATION_K + 1);
    par_map_with(dist.len(), threads, KnnScratch::default, |(scratch, near), j| {
        if dist[j] > margin + cap {
            return f64::NAN;
        }
        own.knn(&cloud.xyz()[j], ISOLATION_K + 1, Some(cap), scratch, near);
        isolation_distance(near, cap)
    })
}

/// The spacing test of the points within `margin` of the core (false elsewhere), on the cloud's positions: a point
/// whose [`SPACING_K`]-th nearest other point lies farther than `limit` ([`Settings::sparse_limit`]), or that has
/// fewer than [`SPACING_K`] others within r/2, where `limit` is below r/2. It reads r/2 from a point.
pub(crate) fn sparse(cloud: &Cloud, dist: &[f64], margin: f64, r: f64, limit: f64, threads: usize) -> Vec<bool> {
    let cap = 0.5 * r;
    let grid = KnnGrid::new(cloud, SPACING_K + 1);
    par_map_with(dist.len(), threads, KnnScratch::default, |scratch, i| {
        if dist[i] > margin {
            return false;
        }
        spacing_distance(&grid, i, Some(cap), scratch).unwrap_or(cap) > limit
    })
}

/// The distance from point `i` of `grid`'s cloud to its [`SPACING_K`]-th nearest other point (within `cap`, if given);
/// `None` where it has fewer others (within `cap`).
pub(crate) fn spacing_distance(
    grid: &KnnGrid,
    i: usize,
    cap: Option<f64>,
    (scratch, near): &mut KnnScratch,
) -> Option<f64> {
    grid.knn(&grid.cloud().xyz()[i], SPACING_K + 1, cap, scratch, near);
    near.get(SPACING_K).map(|m| m.dist)
}

/// Points whose local jet decides the off-surface test, and around a point whose offsets give the typical one.
pub const SURFACE_NEIGHBOURS: usize = 64;

/// The default [`Settings::off_surface`](crate::Settings::off_surface) factor (`docs/MODELS.md`).
pub const SURFACE_FACTOR: f64 = 24.0;

/// Which points of a whole cloud lie off its surface at patch radius `radius`: see [`Settings::off_surface`](crate::Settings::off_surface). A
/// run tests the points its network kept, so its flags are the network's plus this function's on those points.
pub fn off_surface_points(xyz: &[[f64; 3]], radius: f64, factor: f64, threads: usize) -> Vec<bool> {
    let (cloud, dist) = whole_cloud(xyz);
    let offsets = SurfaceOffsets::new(&cloud, &dist, 0.0, radius, threads);
    off_surface(&offsets, &dist, 0.0, factor, threads)
}

/// Each point's offset from the jet through its [`SURFACE_NEIGHBOURS`] nearest other points within r/2, and its
/// spacing ([`surface_offset`]), for the points within `margin` + r/2 of the core (`NaN` elsewhere): what the
/// off-surface test and the noise band read, computed once for both.
pub(crate) struct SurfaceOffsets<'a> {
    grid: KnnGrid<'a>,
    cap: f64,
    local: Vec<(f64, f64)>,
}

impl<'a> SurfaceOffsets<'a> {
    pub(crate) fn new(cloud: &'a Cloud, dist: &[f64], margin: f64, r: f64, threads: usize) -> SurfaceOffsets<'a> {
        let cap = 0.5 * r;
        let grid = KnnGrid::new(cloud, SURFACE_NEIGHBOURS + 1);
        let local = par_map_with(dist.len(), threads, KnnScratch::default, |scratch, j| {
            if dist[j] > margin + cap {
                return (f64::NAN, f64::NAN);
            }
            surface_offset(&grid, j, cap, scratch)
        });
        SurfaceOffsets { grid, cap, local }
    }
}

/// The off-surface test of the points within `margin` of the core (false elsewhere), on the cloud's positions.
///
/// A point's offset is its distance from the degree-2 jet ([`Jet`]) through its [`SURFACE_NEIGHBOURS`]
/// nearest other points within r/2; its spacing is the distance of its [`ISOLATION_K`]-th nearest. Around a point
/// the typical offset and spacing are their medians over its [`SURFACE_NEIGHBOURS`] nearest points within r/2
/// (itself included). It lies off the surface when its offset is more than `factor` times the typical one (the
/// noise of the surface, whatever its level) and more than the typical spacing (on a noise-free surface, whose
/// typical offset is about 0, a point less than a spacing off it is left alone; one less than half its own
/// spacing off it is not looked at further, which saves nearly every point the medians). A point with fewer than 10
/// others within r/2 has no jet and gets no verdict (it is the isolation test's and the network's to judge), nor
/// does one among duplicates (a typical spacing of 0). It reads r from a point, as the isolation test does.
pub(crate) fn off_surface(
    offsets: &SurfaceOffsets,
    dist: &[f64],
    margin: f64,
    factor: f64,
    threads: usize,
) -> Vec<bool> {
    let SurfaceOffsets { grid, cap, local } = offsets;
    let xyz = grid.cloud().xyz();
    par_map_with(dist.len(), threads, KnnScratch::default, |(scratch, near), i| {
        let (offset, own) = local[i];
        // A point h ≥ a spacing s off the surface has its 4th neighbour about √(h² + s²) away, so its offset is
        // over half its own spacing: the rest, nearly every point, need no neighbours' medians.
        if dist[i] > margin || offset.is_nan() || offset <= 0.5 * own {
            return false;
        }
        grid.knn(&xyz[i], SURFACE_NEIGHBOURS, Some(*cap), scratch, near);
        let typical = lower_median(near.iter().map(|m| local[m.index as usize].0));
        let spacing = lower_median(near.iter().map(|m| local[m.index as usize].1));
        spacing > 0.0 && offset > spacing && offset > factor * typical
    })
}

/// Point `j`'s offset from the jet through its [`SURFACE_NEIGHBOURS`] nearest other points of `grid`'s cloud
/// within `cap` (`NaN` with fewer than 10), and its spacing (the distance of its [`ISOLATION_K`]-th nearest).
fn surface_offset(grid: &KnnGrid, j: usize, cap: f64, (scratch, near): &mut KnnScratch) -> (f64, f64) {
    let xyz = grid.cloud().xyz();
    grid.knn(&xyz[j], SURFACE_NEIGHBOURS + 1, Some(cap), scratch, near);
    let spacing = isolation_distance(near, cap);
    let others = near
        .iter()
        .filter(|m| m.index as usize != j)
        .take(SURFACE_NEIGHBOURS)
        .map(|m| xyz[m.index as usize]);
    let offset = Jet::<SURFACE_NEIGHBOURS>::fit(others).offset(xyz[j]);
    (offset.unwrap_or(f64::NAN), spacing)
}

/// The default [`Settings::noise_band`](crate::Settings::noise_band) factor (`docs/MODELS.md`).
pub const NOISE_BAND_FACTOR: f64 = 3.0;

/// Which of the points `queries` (the network's flags, within `offsets`' margin) lie in the noise band of the
/// surface of the points it kept (`offsets`' cloud): no farther from the jet through their [`SURFACE_NEIGHBOURS`] nearest kept points within r/2
/// than `factor` times the typical offset there (the median of those kept points' own offsets, as the
/// off-surface test reads them). Such a point is a tail of the surface's noise, not an outlier: where the noise
/// is heavy against the radius the network flags them (the training shapes at 2.5 % noise and their `auto`
/// radius, 0.5–5.3 % of their points). A point with fewer than 10 kept points within r/2 is not in the band. It
/// reads r from a query, as the off-surface test does.
pub(crate) fn in_noise_band(offsets: &SurfaceOffsets, queries: &[[f64; 3]], factor: f64, threads: usize) -> Vec<bool> {
    let SurfaceOffsets { grid, cap, local } = offsets;
    let xyz = grid.cloud().xyz();
    par_map_with(queries.len(), threads, KnnScratch::default, |(scratch, near), q| {
        grid.knn(&queries[q], SURFACE_NEIGHBOURS, Some(*cap), scratch, near);
        let Some(offset) =
            Jet::<SURFACE_NEIGHBOURS>::fit(near.iter().map(|m| xyz[m.index as usize])).offset(queries[q])
        else {
            return false;
        };
        let typical = lower_median(near.iter().map(|m| local[m.index as usize].0));
        typical > 0.0 && offset <= factor * typical
    })
}

#[cfg(test)]
mod tests {
    use pointclean_spatial::{Cloud, SplitMix64};

    use super::{isolation, isolation_distances, SurfaceOffsets};

    #[test]
    fn the_off_surface_spacings_are_the_isolation_distances() {
        // A noisy wavy sheet with duplicates, a sparse corner and strays, its core a band of it: every point's
        // isolation distance, searched on its own or read from the offsets, is the same to the bit (NaN beyond
        // the margin).
        let mut rng = SplitMix64::new(11);
        let mut xyz: Vec<[f64; 3]> = (0..20_000)
            .map(|_| {
                let (x, y) = (rng.uniform(), rng.uniform());
                let sparse = x > 0.8 && y > 0.8;
                if sparse && rng.uniform() < 0.9 {
                    return [x * 0.8, y, 0.0];
                }
                [x, y, 0.05 * (6.0 * x).sin() + 0.002 * (rng.uniform() - 0.5)]
            })
            .collect();
        xyz.extend_from_within(0..500);
        xyz.extend((0..50).map(|_| {
            let (x, y) = (0.3 + 0.4 * rng.uniform(), rng.uniform());
            [x, y, 0.05 * (6.0 * x).sin() + 0.03]
        }));
        let cloud = Cloud::new(xyz.clone(), (0..xyz.len() as u64).collect());
        let dist: Vec<f64> = xyz.iter().map(|p| ((p[0] - 0.5).abs() - 0.2).max(0.0)).collect();
        let (margin, r) = (0.05, 0.1);
        let offsets = SurfaceOffsets::new(&cloud, &dist, margin, r, 2);
        let searched = isolation_distances(&cloud, &dist, margin, 0.5 * r, 2, None);
        let read = isolation_distances(&cloud, &dist, margin, 0.5 * r, 2, Some(&offsets));
        let bits = |v: &[f64]| v.iter().map(|d| d.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&searched), bits(&read));
        assert!(
            searched.iter().filter(|d| d.is_nan()).count() > 1000,
            "some points lie beyond the margin"
        );
        let flags = isolation(&cloud, &dist, margin, r, 3.0, 2, None);
        assert_eq!(flags, isolation(&cloud, &dist, margin, r, 3.0, 2, Some(&offsets)));
        assert!(flags.iter().any(|&f| f), "the strays are isolated");
    }
}
