//! The noise estimate of a point: the median, over its inflation neighbours, of the residual of a local quadric
//! fit, and a wide fit that corrects it for the sampling density ([`crate::PassSchedule`] reads them).

use pointclean_spatial::{par_map, Cloud, Coord, Jet};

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
}

/// Points of the local quadric fits behind the noise estimate.
pub const NOISE_NEIGHBOURS: usize = 16;

/// Radius of the wide quadric fits behind the noise estimate's density correction, a fraction of r.
pub const WIDE_NOISE_RADIUS: f64 = 0.4;

/// The fewest points a wide fit needs (fewer: no correction).
const WIDE_NOISE_MIN_POINTS: usize = 20;

/// The noise estimates of every point of a whole cloud at patch radius `radius` (file units, `NaN` where a point
/// has too few neighbours within `radius`), as the [`PassSchedule`](crate::PassSchedule) reads them ([`PassSchedule::key`](crate::PassSchedule::key)); their
/// medians over a cloud are what the schedule's calibration (`pointclean bench passes`) records.
pub fn noise_estimate(xyz: &[[f64; 3]], radius: f64, threads: usize) -> Vec<NoiseEstimate> {
    let mut s = Settings::new(radius);
    s.threads = threads;
    whole_cloud_noise(xyz, &s, true)
}

/// The noise estimates of every point of a whole cloud under `s` (its radius, inflation neighbours and threads),
/// the wide one only where `with_wide`.
pub(crate) fn whole_cloud_noise(xyz: &[[f64; 3]], s: &Settings, with_wide: bool) -> Vec<NoiseEstimate> {
    let (cloud, dist) = whole_cloud(xyz);
    let lists = inflation_neighbours(&cloud, &dist, 0.0, s);
    noise_estimates(&cloud, &lists, &dist, 0.0, 0.0, with_wide, s)
}

/// Noise estimates (file units; `NaN` where a point has too few neighbours) of the points within `margin` of
/// the core, from the quadric fits of the points within `fit_margin` ([`PassSchedule`](crate::PassSchedule) says how); the wide one
/// only where `with_wide` (a schedule without a density table never reads it: `NaN` otherwise).
pub(crate) fn noise_estimates(
    cloud: &Cloud,
    lists: &Lists,
    dist: &[f64],
    fit_margin: f64,
    margin: f64,
    with_wide: bool,
    s: &Settings,
) -> Vec<NoiseEstimate> {
    let xyz = cloud.xyz();
    let wide2 = (WIDE_NOISE_RADIUS * s.radius).powi(2);
    let none = NoiseEstimate {
        narrow: f64::NAN,
        wide: f64::NAN,
    };
    let fit = par_map(dist.len(), s.threads, |j| {
        let list = lists.of(j);
        if dist[j] > fit_margin || list.len() < 4 {
            return none;
        }
        let near = &list[..list.len().min(NOISE_NEIGHBOURS)];
        let within = if with_wide {
            list.iter()
                .take_while(|&&m| f64::dist2(&xyz[j], &xyz[m as usize]) <= wide2)
                .count()
        } else {
            0
        };
        NoiseEstimate {
            narrow: quadric_residual(near.iter().map(|&m| xyz[m as usize])),
            wide: if within >= WIDE_NOISE_MIN_POINTS {
                Jet::<JET_MAX_POINTS>::fit(list[..within].iter().map(|&m| xyz[m as usize])).residual()
            } else {
                f64::NAN
            },
        }
    });
    par_map(dist.len(), s.threads, |i| {
        if dist[i] > margin {
            return none;
        }
        let of = lists.of(i);
        NoiseEstimate {
            narrow: lower_median(of.iter().map(|&j| fit[j as usize].narrow)),
            wide: if with_wide {
                lower_median(of.iter().map(|&j| fit[j as usize].wide))
            } else {
                f64::NAN
            },
        }
    })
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
