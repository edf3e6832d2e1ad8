//! The classic methods a surveyor would otherwise use, for comparison inside the tool.
//!
//! - [`statistical_outliers`]: PDAL/PCL statistical outlier removal (mean distance to the k nearest > mean + m·σ).
//! - [`radius_outliers`]: fewer than `min_neighbours` other points within `radius`.
//! - [`jet_smooth`]: CGAL's `jet_smooth_point_set`: fit a degree-2 jet (height function in the local PCA frame of
//!   the k nearest neighbours, origin at the point) by least squares and move the point onto it.
//! - [`edge_aware_bilateral`]: CGAL's `bilateral_smooth_point_set` (Huang et al. 2013): normals by PCA oriented
//!   along a minimum spanning tree ([`orient_normals`]), each point projected onto its neighbours' tangent planes
//!   weighted by distance and by normal agreement (the sharpness angle), points and normals updated per pass.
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

/// Parameters of [`edge_aware_bilateral`] (CGAL's `bilateral_smooth_point_set` as the paper's comparisons run it).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EdgeAwareOptions {
    /// Neighbours of the projection.
    pub k: usize,
    /// Neighbours of the PCA normals and of their orientation graph.
    pub k_normals: usize,
    /// Sharpness angle, degrees: neighbours whose normals differ by more weigh little (smaller keeps sharper
    /// edges).
    pub sharpness_angle: f64,
    /// Passes (each moves points and normals; the next reads both).
    pub passes: usize,
}

impl Default for EdgeAwareOptions {
    fn default() -> Self {
        EdgeAwareOptions {
            k: 120,
            k_normals: 60,
            sharpness_angle: 25.0,
            passes: 1,
        }
    }
}

/// Huang et al. 2013 ("Edge-aware point set resampling"), §4, the bilateral projection of CGAL's
/// `bilateral_smooth_point_set`: normals by PCA over `k_normals` neighbours, oriented along a minimum spanning
/// tree ([`orient_normals`]); then per pass every point moves along its new normal (the weighted mean of its
/// neighbours' normals) by the weighted mean offset of the neighbours' tangent planes, the weights
/// `exp(−4d²/r²)·exp(−(1 − n·nᵢ)²/(1 − cos θ)²)` over its `k` nearest others within `r`, where `r` is 0.95 of the
/// largest distance any point has to its `k`-th neighbour and θ the sharpness angle. Positions and normals are
/// updated together from the previous pass.
pub fn edge_aware_bilateral(points: &[[f64; 3]], options: &EdgeAwareOptions, threads: usize) -> Vec<[f64; 3]> {
    let index = PointIndex::new(points);
    let normals = par_map(points.len(), threads, |i| {
        let mut near = Vec::new();
        index.knn(&points[i], options.k_normals, None, &mut near);
        pca_frame(near.iter().map(|n| &points[n.index as usize])).2
    });
    let mut normals = orient_normals(points, &index, normals, options.k_normals, threads);
    let mut cur = points.to_vec();
    let cos = (options.sharpness_angle.to_radians()).cos();
    let band = (1.0 - cos).max(1e-8).powi(2);
    for _ in 0..options.passes {
        let index = PointIndex::new(&cur);
        let lists = par_map(cur.len(), threads, |i| {
            let mut near = Vec::new();
            index.knn(&cur[i], options.k + 1, None, &mut near);
            near.retain(|n| n.index as usize != i);
            near.truncate(options.k);
            near
        });
        let r2 = lists
            .iter()
            .filter_map(|l| l.last().map(|n| n.dist2))
            .fold(0.0f64, f64::max)
            * 0.95
            * 0.95;
        let moved = par_map(cur.len(), threads, |i| {
            let (p, n) = (cur[i], normals[i]);
            let (mut offset, mut weight, mut normal) = (0.0, 0.0, [0.0; 3]);
            for m in lists[i].iter().filter(|m| m.dist2 < r2) {
                let (q, nq) = (cur[m.index as usize], normals[m.index as usize]);
                let w = (-4.0 * m.dist2 / r2).exp() * (-(1.0 - dot(&n, &nq)).powi(2) / band).exp();
                offset += dot(&sub(&p, &q), &nq) * w;
                weight += w;
                for k in 0..3 {
                    normal[k] += nq[k] * w;
                }
            }
            let len = dot(&normal, &normal).sqrt();
            if !(weight > 0.0 && len > 0.0) {
                return (p, n);
            }
            let nn = normal.map(|v| v / len);
            let t = offset / weight;
            ([p[0] - nn[0] * t, p[1] - nn[1] * t, p[2] - nn[2] * t], nn)
        });
        for (i, (p, n)) in moved.into_iter().enumerate() {
            cur[i] = p;
            normals[i] = n;
        }
    }
    cur
}

/// Orients `normals` consistently (Hoppe et al. 1992, as CGAL's `mst_orient_normals`): along a minimum spanning
/// tree of the `k`-nearest-neighbour graph weighted by `1 − |nᵢ·nⱼ|`, grown from the highest point (its normal
/// pointing up), each normal flipped to agree with its parent's; every other component from its own highest point.
pub fn orient_normals(
    points: &[[f64; 3]],
    index: &PointIndex<f64>,
    mut normals: Vec<[f64; 3]>,
    k: usize,
    threads: usize,
) -> Vec<[f64; 3]> {
    use std::cmp::Reverse;
    use std::collections::BinaryHeap;
    let n = points.len();
    let knn: Vec<Vec<u32>> = par_map(n, threads, |i| {
        let mut near = Vec::new();
        index.knn(&points[i], k + 1, None, &mut near);
        near.iter()
            .map(|m| m.index)
            .filter(|&j| j as usize != i)
            .take(k)
            .collect()
    });
    let mut adjacent: Vec<Vec<u32>> = knn.clone();
    for (i, list) in knn.iter().enumerate() {
        for &j in list {
            adjacent[j as usize].push(i as u32);
        }
    }
    // Highest first: each unvisited point in that order roots its component.
    let mut order: Vec<u32> = (0..n as u32).collect();
    order.sort_by(|&a, &b| points[b as usize][2].total_cmp(&points[a as usize][2]).then(a.cmp(&b)));
    let mut visited = vec![false; n];
    // (weight bits, node, parent): weights are non-negative, so their bits order as the values do.
    let mut heap: BinaryHeap<Reverse<(u64, u32, u32)>> = BinaryHeap::new();
    for &root in &order {
        if visited[root as usize] {
            continue;
        }
        if normals[root as usize][2] < 0.0 {
            normals[root as usize] = normals[root as usize].map(|v| -v);
        }
        heap.push(Reverse((0, root, root)));
        while let Some(Reverse((_, v, parent))) = heap.pop() {
            let v = v as usize;
            if visited[v] {
                continue;
            }
            visited[v] = true;
            if dot(&normals[v], &normals[parent as usize]) < 0.0 {
                normals[v] = normals[v].map(|x| -x);
            }
            for &j in &adjacent[v] {
                if !visited[j as usize] {
                    let w = (1.0 - dot(&normals[v], &normals[j as usize]).abs()).max(0.0);
                    heap.push(Reverse((w.to_bits(), j, v as u32)));
                }
            }
        }
    }
    normals
}
