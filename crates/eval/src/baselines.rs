//! The classic methods a surveyor would otherwise use, for comparison inside the tool.
//!
//! - [`statistical_outliers`]: PDAL/PCL statistical outlier removal (mean distance to the k nearest > mean + m·σ).
//! - [`radius_outliers`]: fewer than `min_neighbours` other points within `radius`.
//! - [`jet_smooth`]: CGAL's `jet_smooth_point_set`: fit a degree-2 jet (height function in the local PCA frame of
//!   the k nearest neighbours, origin at the point) by least squares and move the point onto it.
//! - [`bilateral_smooth`]: Digne & de Franchis 2017, "The Bilateral Filter for Point Clouds" (IPOL): normals by PCA,
//!   displacement along the normal weighted by a Gaussian in distance and a Gaussian in normal offset, iterated.
//!
//! All run over `threads` scoped threads in contiguous blocks; results do not depend on the thread count.

use pointclean_spatial::{par_map, Jet, PointIndex};

use crate::linalg::{covariance, dot, sub, sym_eigen3};

/// Statistical outlier removal: a point is an outlier when its mean distance to its `k` nearest neighbours exceeds
/// the global mean of that quantity by more than `multiplier` standard deviations. Returns true for outliers.
pub fn statistical_outliers(points: &[[f64; 3]], k: usize, multiplier: f64, threads: usize) -> Vec<bool> {
    let index = PointIndex::new(points);
    let means = par_map(points.len(), threads, |i| {
        let mut near = Vec::new();
        index.knn(&points[i], k + 1, None, &mut near);
        let d: Vec<f64> = near
            .iter()
            .filter(|n| n.index as usize != i)
            .take(k)
            .map(|n| n.dist2.sqrt())
            .collect();
        if d.is_empty() {
            0.0
        } else {
            d.iter().sum::<f64>() / d.len() as f64
        }
    });
    let n = means.len().max(1) as f64;
    let mu = means.iter().sum::<f64>() / n;
    let sd = (means.iter().map(|m| (m - mu).powi(2)).sum::<f64>() / n).sqrt();
    means.iter().map(|&m| m > mu + multiplier * sd).collect()
}

/// Radius outlier removal: a point is an outlier when fewer than `min_neighbours` other points lie within `radius`.
pub fn radius_outliers(points: &[[f64; 3]], radius: f64, min_neighbours: usize, threads: usize) -> Vec<bool> {
    let index = PointIndex::new(points);
    par_map(points.len(), threads, |i| {
        let mut near = Vec::new();
        index.within(&points[i], radius, &mut near);
        near.len().saturating_sub(1) < min_neighbours
    })
}

/// PCA frame of a neighbourhood: (two tangent directions, normal = smallest-variance direction).
fn pca_frame<'a>(points: impl Iterator<Item = &'a [f64; 3]> + Clone) -> ([f64; 3], [f64; 3], [f64; 3]) {
    let (cov, _) = covariance(points.cloned());
    let (_, v) = sym_eigen3(cov);
    (v[2], v[1], v[0])
}

/// The most neighbours [`jet_smooth`] fits (a larger `k` reads its frame from all of them, its fit from these).
pub const JET_SMOOTH_MAX_K: usize = 256;

/// Projects each point along the normal onto the degree-2 jet ([`Jet`]) fitted to its `k` nearest neighbours
/// (itself included), as CGAL's `jet_smooth_point_set` with `degree_fitting = 2` and `degree_monge = 2`; a point
/// with fewer than 10 neighbours stays.
pub fn jet_smooth(points: &[[f64; 3]], k: usize, threads: usize) -> Vec<[f64; 3]> {
    let index = PointIndex::new(points);
    par_map(points.len(), threads, |i| {
        let mut near = Vec::new();
        let p = points[i];
        index.knn(&p, k, None, &mut near);
        let jet = Jet::<JET_SMOOTH_MAX_K>::fit(near.iter().map(|n| points[n.index as usize]));
        if jet.offset(p).is_some() {
            jet.project(p)
        } else {
            p
        }
    })
}

/// Parameters of [`bilateral_smooth`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BilateralOptions {
    /// Neighbours of the filter (spatial support).
    pub k: usize,
    /// Neighbours of the PCA normal estimate.
    pub k_normals: usize,
    /// σ of the normal-offset Gaussian, as a fraction of the neighbourhood radius (the paper's σ_n; small keeps
    /// sharp features).
    pub sigma_normal: f64,
    /// Passes.
    pub iterations: usize,
}

impl Default for BilateralOptions {
    fn default() -> Self {
        BilateralOptions {
            k: 120,
            k_normals: 60,
            sigma_normal: 0.25,
            iterations: 2,
        }
    }
}

/// Digne & de Franchis' bilateral filter: each pass estimates normals by PCA, then moves every point along its normal
/// by the weighted mean normal offset of its neighbours, weights exp(−d²/2σ_d²)·exp(−⟨n, q−p⟩²/2σ_n²), with σ_d the
/// neighbourhood radius (distance of the k-th neighbour) and σ_n = `sigma_normal`·σ_d.
pub fn bilateral_smooth(points: &[[f64; 3]], options: &BilateralOptions, threads: usize) -> Vec<[f64; 3]> {
    let mut cur = points.to_vec();
    for _ in 0..options.iterations {
        let index = PointIndex::new(&cur);
        let normals = par_map(cur.len(), threads, |i| {
            let mut near = Vec::new();
            index.knn(&cur[i], options.k_normals, None, &mut near);
            pca_frame(near.iter().map(|n| &cur[n.index as usize])).2
        });
        cur = par_map(cur.len(), threads, |i| {
            let mut near = Vec::new();
            let p = cur[i];
            index.knn(&p, options.k, None, &mut near);
            let sd = near.last().map_or(0.0, |n| n.dist2.sqrt()).max(f64::MIN_POSITIVE);
            let sn = options.sigma_normal * sd;
            let n = normals[i];
            let (mut num, mut den) = (0.0, 0.0);
            for m in &near {
                let d = sub(&cur[m.index as usize], &p);
                let h = dot(&d, &n);
                let w = (-m.dist2 / (2.0 * sd * sd)).exp() * (-(h * h) / (2.0 * sn * sn)).exp();
                num += w * h;
                den += w;
            }
            if den > 0.0 {
                let t = num / den;
                [p[0] + t * n[0], p[1] + t * n[1], p[2] + t * n[2]]
            } else {
                p
            }
        });
    }
    cur
}
