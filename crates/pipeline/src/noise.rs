//! The noise estimate of a point: the median, over its inflation neighbours, of the residual of a local quadric
//! fit, and a wide fit that corrects it for the sampling density ([`crate::PassSchedule`] reads them).

use pointclean_spatial::{par_map, par_map_with, Cloud, Coord, Jet, KnnGrid, KnnScratch, SplitMix64};

use crate::inflation::{inflation_neighbours, Lists};
use crate::schedule::JET_MAX_POINTS;
use crate::settings::Settings;
use crate::tile::whole_cloud;

/// The two noise estimates of a point ([`PassSchedule`](crate::PassSchedule) says how), in file units; `NaN` where too few
/// neighbours were found.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NoiseEstimate {
    /// Through the [`NOISE_NEIGHBOURS`] nearest points.
    pub narrow: f64,
    /// Through the points within [`WIDE_NOISE_RADIUS`] r.
    pub wide: f64,
    /// The lower excess kurtosis of the residuals ([`Jet::residual_kurtosis`]) of that wide fit and of a far
    /// one (through up to 128 of a quarter of the points, within [`FAR_SHEETS_RADIUS`] r, the span of the larger
    /// patches): about 0 where the span holds one noisy surface, strongly negative where it holds two sheets a
    /// few σ apart (the faces of a thin wall), which the fit passes between; what
    /// [`ThinWalls`](crate::ThinWalls) reads.
    pub sheets: f64,
}

/// Points of the local quadric fits behind the noise estimate.
pub const NOISE_NEIGHBOURS: usize = 16;

/// Radius of the wide quadric fits behind the noise estimate's density correction, a fraction of r.
pub const WIDE_NOISE_RADIUS: f64 = 0.4;

/// Radius of the far fits behind the sheets reading ([`NoiseEstimate::sheets`]), a fraction of r.
pub const FAR_SHEETS_RADIUS: f64 = 0.8;

/// The far fits read one point in this many (chosen by a hash of the original index, so the same in any tile).
const FAR_SHEETS_STRIDE: u64 = 4;

/// The fewest points a wide fit needs (fewer: no correction).
const WIDE_NOISE_MIN_POINTS: usize = 20;

/// The noise estimates of every point of a whole cloud at patch radius `radius` (file units, `NaN` where a point
/// has too few neighbours within `radius`), as the [`PassSchedule`](crate::PassSchedule) reads them ([`PassSchedule::key`](crate::PassSchedule::key)); their
/// medians over a cloud are what the schedule's calibration (`pointclean bench passes`) records.
pub fn noise_estimate(xyz: &[[f64; 3]], radius: f64, threads: usize) -> Vec<NoiseEstimate> {
    let mut s = Settings::new(radius);
    s.threads = threads;
    whole_cloud_noise(xyz, &s, Fits::ALL)
}

/// Which of the estimate's fits a run reads (what it does not read is `NaN`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Fits {
    /// The wide fits behind the density correction (a schedule with a density table).
    pub wide: bool,
    /// The sheets reading (a schedule with thin-wall caps; only with `wide`).
    pub sheets: bool,
}

impl Fits {
    pub(crate) const ALL: Fits = Fits {
        wide: true,
        sheets: true,
    };

    /// The fits `schedule` reads.
    pub(crate) fn of(schedule: &crate::PassSchedule) -> Fits {
        let wide = !schedule.density.is_empty();
        Fits {
            wide,
            sheets: wide && schedule.thin_walls.is_some(),
        }
    }
}

/// The noise estimates of every point of a whole cloud under `s` (its radius, inflation neighbours and threads),
/// those of `fits`.
pub(crate) fn whole_cloud_noise(xyz: &[[f64; 3]], s: &Settings, fits: Fits) -> Vec<NoiseEstimate> {
    let (cloud, dist) = whole_cloud(xyz);
    let lists = inflation_neighbours(&cloud, &dist, 0.0, s);
    noise_estimates(&cloud, &lists, &dist, 0.0, 0.0, fits, s)
}

/// Noise estimates (file units; `NaN` where a point has too few neighbours) of the points within `margin` of
/// the core, from the quadric fits of the points within `fit_margin` ([`PassSchedule`](crate::PassSchedule) says how); the wide one
/// and the sheets reading only as `fits` says (`NaN` otherwise).
pub(crate) fn noise_estimates(
    cloud: &Cloud,
    lists: &Lists,
    dist: &[f64],
    fit_margin: f64,
    margin: f64,
    fits: Fits,
    s: &Settings,
) -> Vec<NoiseEstimate> {
    let xyz = cloud.xyz();
    let wide2 = (WIDE_NOISE_RADIUS * s.radius).powi(2);
    let far_cloud = fits.sheets.then(|| far_points(cloud));
    let far = far_cloud.as_ref().map(|c| KnnGrid::new(c, JET_MAX_POINTS));
    let none = NoiseEstimate {
        narrow: f64::NAN,
        wide: f64::NAN,
        sheets: f64::NAN,
    };
    let fit = par_map_with(dist.len(), s.threads, KnnScratch::default, |scratch, j| {
        let list = lists.of(j);
        if dist[j] > fit_margin || list.len() < 4 {
            return none;
        }
        let near = &list[..list.len().min(NOISE_NEIGHBOURS)];
        let within = if fits.wide {
            list.iter()
                .take_while(|&&m| f64::dist2(&xyz[j], &xyz[m as usize]) <= wide2)
                .count()
        } else {
            0
        };
        let (wide, sheets) = if within >= WIDE_NOISE_MIN_POINTS {
            Jet::<JET_MAX_POINTS>::fit(list[..within].iter().map(|&m| xyz[m as usize])).residual_and_kurtosis()
        } else {
            (f64::NAN, f64::NAN)
        };
        let sheets = match &far {
            Some(far) => sheets.min(far_kurtosis(far, &xyz[j], FAR_SHEETS_RADIUS * s.radius, scratch)),
            None => f64::NAN,
        };
        NoiseEstimate {
            narrow: quadric_residual(near.iter().map(|&m| xyz[m as usize])),
            wide,
            sheets,
        }
    });
    par_map(dist.len(), s.threads, |i| {
        if dist[i] > margin {
            return none;
        }
        let of = lists.of(i);
        NoiseEstimate {
            narrow: lower_median(of.iter().map(|&j| fit[j as usize].narrow)),
            wide: if fits.wide {
                lower_median(of.iter().map(|&j| fit[j as usize].wide))
            } else {
                f64::NAN
            },
            sheets: if fits.sheets {
                lower_median(of.iter().map(|&j| fit[j as usize].sheets))
            } else {
                f64::NAN
            },
        }
    })
}

/// The points the far fits read: one in [`FAR_SHEETS_STRIDE`], by a hash of the original index.
fn far_points(cloud: &Cloud) -> Cloud {
    let keep = |o: u64| {
        SplitMix64::new(o ^ 0x05EE_DF17_5EED)
            .next_u64()
            .is_multiple_of(FAR_SHEETS_STRIDE)
    };
    let (xyz, original): (Vec<[f64; 3]>, Vec<u64>) = cloud
        .xyz()
        .iter()
        .zip(cloud.original())
        .filter(|&(_, &o)| keep(o))
        .map(|(p, &o)| (*p, o))
        .unzip();
    Cloud::new(xyz, original)
}

/// Excess kurtosis of the residuals of the jet through the nearest (up to 128) of `far`'s points within `radius`
/// of `q` (`NaN` with fewer than [`WIDE_NOISE_MIN_POINTS`]).
fn far_kurtosis(far: &KnnGrid, q: &[f64; 3], radius: f64, (scratch, near): &mut KnnScratch) -> f64 {
    far.knn(q, JET_MAX_POINTS, Some(radius), scratch, near);
    if near.len() < WIDE_NOISE_MIN_POINTS {
        return f64::NAN;
    }
    Jet::<JET_MAX_POINTS>::fit(near.iter().map(|n| far.cloud().xyz()[n.index as usize])).residual_kurtosis()
}

/// The lower median of the values that are not `NaN` (`NaN` when none is): a point's typical neighbour.
pub(crate) fn lower_median(values: impl Iterator<Item = f64>) -> f64 {
    let mut v: Vec<f64> = values.filter(|v| !v.is_nan()).collect();
    if v.is_empty() {
        return f64::NAN;
    }
    let mid = (v.len() - 1) / 2;
    *v.select_nth_unstable_by(mid, f64::total_cmp).1
}

/// RMS residual of the least-squares height field through `points` ([`Jet`]), with n − 6 degrees of
/// freedom: noise, without the curvature a plane fit would also count. Falls back to the plane's RMS residual
/// when the fit is singular or the points too few.
fn quadric_residual(points: impl Iterator<Item = [f64; 3]> + Clone) -> f64 {
    Jet::<NOISE_NEIGHBOURS>::fit(points).residual()
}
