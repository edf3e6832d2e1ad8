//! Small geometry: 3×3 symmetric eigendecomposition, covariances and small dense solves (the classic baselines
//! and the pipeline's noise estimate).

/// Eigenvalues (ascending) and unit eigenvectors (as columns: `vectors[i]` belongs to `values[i]`) of a symmetric
/// 3×3 matrix, by cyclic Jacobi rotations.
pub fn sym_eigen3(m: [[f64; 3]; 3]) -> ([f64; 3], [[f64; 3]; 3]) {
    let mut a = m;
    let mut v = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]; // rows are basis vectors transposed
    for _ in 0..50 {
        let off = a[0][1].abs() + a[0][2].abs() + a[1][2].abs();
        let scale = a[0][0].abs() + a[1][1].abs() + a[2][2].abs();
        if off <= 1e-15 * scale.max(f64::MIN_POSITIVE) {
            break;
        }
        for (p, q) in [(0usize, 1usize), (0, 2), (1, 2)] {
            if a[p][q].abs() < f64::MIN_POSITIVE {
                continue;
            }
            let theta = (a[q][q] - a[p][p]) / (2.0 * a[p][q]);
            let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
            let t = if theta == 0.0 { 1.0 } else { t };
            let c = 1.0 / (t * t + 1.0).sqrt();
            let s = t * c;
            // a ← Jᵀ a J
            for k in 0..3 {
                let (akp, akq) = (a[k][p], a[k][q]);
                a[k][p] = c * akp - s * akq;
                a[k][q] = s * akp + c * akq;
            }
            for k in 0..3 {
                let (apk, aqk) = (a[p][k], a[q][k]);
                a[p][k] = c * apk - s * aqk;
                a[q][k] = s * apk + c * aqk;
            }
            for row in v.iter_mut() {
                let (vp, vq) = (row[p], row[q]);
                row[p] = c * vp - s * vq;
                row[q] = s * vp + c * vq;
            }
        }
    }
    let mut idx = [0usize, 1, 2];
    idx.sort_by(|&i, &j| a[i][i].total_cmp(&a[j][j]));
    let values = idx.map(|i| a[i][i]);
    let vectors = idx.map(|i| [v[0][i], v[1][i], v[2][i]]);
    (values, vectors)
}

/// Covariance (about the centroid) of `points`, and the centroid.
pub fn covariance(points: impl Iterator<Item = [f64; 3]> + Clone) -> ([[f64; 3]; 3], [f64; 3]) {
    let mut n = 0.0;
    let mut c = [0.0; 3];
    for p in points.clone() {
        n += 1.0;
        for k in 0..3 {
            c[k] += p[k];
        }
    }
    if n == 0.0 {
        return ([[0.0; 3]; 3], c);
    }
    c = c.map(|v| v / n);
    let mut m = [[0.0; 3]; 3];
    for p in points {
        let d = [p[0] - c[0], p[1] - c[1], p[2] - c[2]];
        for i in 0..3 {
            for j in 0..3 {
                m[i][j] += d[i] * d[j];
            }
        }
    }
    (m.map(|r| r.map(|v| v / n)), c)
}

/// Solves the symmetric positive (semi-)definite system `a x = b` of size `N` by Gaussian elimination with partial
/// pivoting; `None` when singular.
pub fn solve<const N: usize>(mut a: [[f64; N]; N], mut b: [f64; N]) -> Option<[f64; N]> {
    for col in 0..N {
        let pivot = (col..N).max_by(|&i, &j| a[i][col].abs().total_cmp(&a[j][col].abs()))?;
        if a[pivot][col].abs() < 1e-12 {
            return None;
        }
        a.swap(col, pivot);
        b.swap(col, pivot);
        for row in col + 1..N {
            let f = a[row][col] / a[col][col];
            for k in col..N {
                a[row][k] -= f * a[col][k];
            }
            b[row] -= f * b[col];
        }
    }
    let mut x = [0.0; N];
    for row in (0..N).rev() {
        let s: f64 = (row + 1..N).map(|k| a[row][k] * x[k]).sum();
        x[row] = (b[row] - s) / a[row][row];
    }
    Some(x)
}

/// Dot product.
pub fn dot(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// `a - b`.
pub fn sub(a: &[f64; 3], b: &[f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn eigen_reconstructs_the_matrix() {
        let m = [[4.0, 1.0, 0.5], [1.0, 3.0, -0.2], [0.5, -0.2, 1.0]];
        let (l, v) = sym_eigen3(m);
        assert!(l[0] <= l[1] && l[1] <= l[2]);
        for i in 0..3 {
            // m v = λ v, |v| = 1
            let mv = [0, 1, 2].map(|r| dot(&m[r], &v[i]));
            for r in 0..3 {
                assert!((mv[r] - l[i] * v[i][r]).abs() < 1e-10);
            }
            assert!((dot(&v[i], &v[i]) - 1.0).abs() < 1e-12);
        }
        assert!(dot(&v[0], &v[1]).abs() < 1e-10);
    }

    #[test]
    fn solve_matches_a_known_solution() {
        let a = [[2.0, 1.0, 0.0], [1.0, 3.0, 1.0], [0.0, 1.0, 4.0]];
        let x = [1.0, -2.0, 0.5];
        let b = [0, 1, 2].map(|r| dot(&a[r], &x));
        let got = solve(a, b).unwrap();
        for k in 0..3 {
            assert!((got[k] - x[k]).abs() < 1e-12);
        }
        assert!(solve([[1.0, 2.0], [2.0, 4.0]], [1.0, 2.0]).is_none());
    }
}
