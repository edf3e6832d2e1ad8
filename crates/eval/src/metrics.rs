//! The paper's metrics: Chamfer measure, RMSD, point-to-mesh distance, outlier precision / recall / F1 / F2.
//!
//! Distances are reported in units of the reference's bounding-box diagonal (the paper's shapes are normalised to a
//! unit diagonal), so figures compare across shapes of any size.

use pointclean_io::Mesh;
use pointclean_spatial::{Bounds, PointIndex};
use serde::Serialize;

fn nearest_sq(index: &PointIndex<f64>, queries: &[[f64; 3]], threads: usize) -> Vec<f64> {
    let n = index.batch_knn(queries, 1, None, threads);
    (0..n.len())
        .map(|i| n.of(i).first().map_or(f64::INFINITY, |m| m.dist2))
        .collect()
}

/// Point-cloud distances between a cleaned cloud and its clean reference.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct CloudDistances {
    /// Mean over the output of the squared distance to the nearest reference point, plus the mean over the
    /// reference of the squared distance to the nearest output point (not rooted), in diagonal² units.
    pub chamfer: f64,
    /// The first (output → reference) term alone.
    pub chamfer_to_reference: f64,
    /// The second (reference → output) term alone.
    pub chamfer_to_output: f64,
    /// Root mean square of the output points' distances to the nearest reference point, in diagonal units.
    pub rmsd: f64,
    /// The diagonal used as unit.
    pub diagonal: f64,
    /// Reference points the second term was measured on (all of them, unless subsampled).
    pub reference_sampled: usize,
}

/// Chamfer measure and RMSD of `output` against `reference`. `reference_sample` subsamples the reference for the
/// second term (every ⌈n/s⌉-th point); `None` uses every point.
pub fn cloud_distances(
    output: &[[f64; 3]],
    reference: &[[f64; 3]],
    reference_sample: Option<usize>,
    threads: usize,
) -> CloudDistances {
    let diagonal = Bounds::of(reference.iter().copied())
        .map_or(1.0, |b| b.diagonal())
        .max(f64::MIN_POSITIVE);
    let d2 = diagonal * diagonal;
    let ref_index = PointIndex::new(reference);
    let to_ref = nearest_sq(&ref_index, output, threads);
    let step = reference_sample.map_or(1, |s| reference.len().div_ceil(s.max(1)).max(1));
    let ref_sample: Vec<[f64; 3]> = reference.iter().step_by(step).copied().collect();
    let out_index = PointIndex::new(output);
    let to_out = nearest_sq(&out_index, &ref_sample, threads);
    let mean = |v: &[f64]| {
        if v.is_empty() {
            0.0
        } else {
            v.iter().sum::<f64>() / v.len() as f64
        }
    };
    let a = mean(&to_ref) / d2;
    let b = mean(&to_out) / d2;
    CloudDistances {
        chamfer: a + b,
        chamfer_to_reference: a,
        chamfer_to_output: b,
        rmsd: a.sqrt(),
        diagonal,
        reference_sampled: ref_sample.len(),
    }
}

/// Distances from points to a mesh surface.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct MeshDistances {
    /// Mean distance, in units of the mesh's diagonal.
    pub mean: f64,
    /// Root mean square distance, in units of the mesh's diagonal.
    pub rms: f64,
    /// Largest distance, in units of the mesh's diagonal.
    pub max: f64,
}

/// Closest point on triangle `abc` to `p` (Ericson, Real-Time Collision Detection §5.1.5).
pub fn closest_on_triangle(p: [f64; 3], a: [f64; 3], b: [f64; 3], c: [f64; 3]) -> [f64; 3] {
    use crate::linalg::{dot, sub};
    let add = |x: [f64; 3], y: [f64; 3], s: f64| [x[0] + y[0] * s, x[1] + y[1] * s, x[2] + y[2] * s];
    let (ab, ac, ap) = (sub(&b, &a), sub(&c, &a), sub(&p, &a));
    let (d1, d2) = (dot(&ab, &ap), dot(&ac, &ap));
    if d1 <= 0.0 && d2 <= 0.0 {
        return a;
    }
    let bp = sub(&p, &b);
    let (d3, d4) = (dot(&ab, &bp), dot(&ac, &bp));
    if d3 >= 0.0 && d4 <= d3 {
        return b;
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        return add(a, ab, d1 / (d1 - d3));
    }
    let cp = sub(&p, &c);
    let (d5, d6) = (dot(&ab, &cp), dot(&ac, &cp));
    if d6 >= 0.0 && d5 <= d6 {
        return c;
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        return add(a, ac, d2 / (d2 - d6));
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        return add(b, sub(&c, &b), (d4 - d3) / ((d4 - d3) + (d5 - d6)));
    }
    let denom = 1.0 / (va + vb + vc);
    let (v, w) = (vb * denom, vc * denom);
    add(add(a, ab, v), ac, w)
}

/// Exact distance from each point to the nearest triangle of `mesh`.
///
/// Triangles are indexed by centroid; a triangle can be closer than its centroid by at most its radius (the
/// largest centroid–vertex distance), so every triangle whose centroid lies within (best distance so far + largest
/// radius) is checked.
pub fn point_to_mesh(points: &[[f64; 3]], mesh: &Mesh) -> Vec<f64> {
    let tri: Vec<[[f64; 3]; 3]> = mesh
        .triangles
        .iter()
        .map(|t| t.map(|i| mesh.vertices[i as usize]))
        .collect();
    let centroids: Vec<[f64; 3]> = tri
        .iter()
        .map(|t| [0, 1, 2].map(|k| (t[0][k] + t[1][k] + t[2][k]) / 3.0))
        .collect();
    let radius = tri
        .iter()
        .zip(&centroids)
        .map(|(t, c)| {
            t.iter()
                .map(|v| crate::linalg::dot(&crate::linalg::sub(v, c), &crate::linalg::sub(v, c)).sqrt())
                .fold(0.0, f64::max)
        })
        .fold(0.0, f64::max);
    let index = PointIndex::new(&centroids);
    let dist = |p: &[f64; 3], t: &[[f64; 3]; 3]| {
        let q = closest_on_triangle(*p, t[0], t[1], t[2]);
        crate::linalg::dot(&crate::linalg::sub(p, &q), &crate::linalg::sub(p, &q)).sqrt()
    };
    let mut near = Vec::new();
    points
        .iter()
        .map(|p| {
            index.knn(p, 8, None, &mut near);
            let best = near
                .iter()
                .map(|n| dist(p, &tri[n.index as usize]))
                .fold(f64::INFINITY, f64::min);
            index.within(p, best + radius, &mut near);
            near.iter()
                .map(|n| dist(p, &tri[n.index as usize]))
                .fold(best, f64::min)
        })
        .collect()
}

/// Summary of [`point_to_mesh`] in units of the mesh's diagonal.
pub fn mesh_distances(points: &[[f64; 3]], mesh: &Mesh) -> MeshDistances {
    let diag = Bounds::of(mesh.vertices.iter().copied())
        .map_or(1.0, |b| b.diagonal())
        .max(f64::MIN_POSITIVE);
    let d = point_to_mesh(points, mesh);
    let n = d.len().max(1) as f64;
    MeshDistances {
        mean: d.iter().sum::<f64>() / n / diag,
        rms: (d.iter().map(|v| v * v).sum::<f64>() / n).sqrt() / diag,
        max: d.iter().cloned().fold(0.0, f64::max) / diag,
    }
}

/// Outlier detection scores against ground-truth labels (true = outlier).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct OutlierScores {
    /// Outliers flagged.
    pub true_positives: u64,
    /// Clean points flagged.
    pub false_positives: u64,
    /// Outliers missed.
    pub false_negatives: u64,
    /// Clean points kept.
    pub true_negatives: u64,
    /// tp / (tp + fp) (1 when nothing was flagged).
    pub precision: f64,
    /// tp / (tp + fn) (1 when there is no outlier).
    pub recall: f64,
    /// Harmonic mean of precision and recall.
    pub f1: f64,
    /// F-beta with beta = 2 (recall weighted higher).
    pub f2: f64,
}

/// Precision, recall, F1 and F2 of `predicted` against `truth`.
pub fn outlier_scores(truth: &[bool], predicted: &[bool]) -> OutlierScores {
    assert_eq!(truth.len(), predicted.len(), "one prediction per label");
    let (mut tp, mut fp, mut fn_, mut tn) = (0u64, 0u64, 0u64, 0u64);
    for (&t, &p) in truth.iter().zip(predicted) {
        match (t, p) {
            (true, true) => tp += 1,
            (false, true) => fp += 1,
            (true, false) => fn_ += 1,
            (false, false) => tn += 1,
        }
    }
    let precision = if tp + fp == 0 {
        1.0
    } else {
        tp as f64 / (tp + fp) as f64
    };
    let recall = if tp + fn_ == 0 {
        1.0
    } else {
        tp as f64 / (tp + fn_) as f64
    };
    let f = |beta: f64| {
        let b2 = beta * beta;
        let d = b2 * precision + recall;
        if d == 0.0 {
            0.0
        } else {
            (1.0 + b2) * precision * recall / d
        }
    };
    OutlierScores {
        true_positives: tp,
        false_positives: fp,
        false_negatives: fn_,
        true_negatives: tn,
        precision,
        recall,
        f1: f(1.0),
        f2: f(2.0),
    }
}
