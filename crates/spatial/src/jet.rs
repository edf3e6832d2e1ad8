//! The local jet: a degree-2 height field fitted by least squares in the covariance frame of a neighbourhood
//! (CGAL's `jet_smooth_point_set` with degree 2, as PointCleanNet's comparison uses it). The pipeline's noise
//! estimate, off-surface test and jet blend and the jet baseline of `pointclean-eval` all fit it.

use crate::linalg::{covariance, solve, sym_eigen3};

/// The least-squares height field w = a u² + b uv + c v² + d u + e v + f through up to `N` points, in the frame
/// of their covariance (u, v along the two largest eigenvectors, w along the smallest): a local jet of degree 2.
/// Its points live on the stack (it runs once per point of a tile); a fit needs at least 10 of them.
pub struct Jet<const N: usize> {
    centre: [f64; 3],
    /// Eigenvectors by increasing eigenvalue: `frame[0]` is the normal.
    frame: [[f64; 3]; 3],
    /// RMS distance of the points from their plane.
    plane: f64,
    /// The points in the frame (u, v, w), on the stack: this runs once per point of a tile.
    local: [[f64; 3]; N],
    len: usize,
    /// `None`: fewer than 10 points, or a singular fit.
    coef: Option<[f64; 6]>,
}

impl<const N: usize> Jet<N> {
    /// The fit through the first `N` of `points` (the frame from all of them).
    pub fn fit(points: impl Iterator<Item = [f64; 3]> + Clone) -> Self {
        let (cov, centre) = covariance(points.clone());
        let (values, frame) = sym_eigen3(cov);
        let mut f = Jet {
            centre,
            frame,
            plane: values[0].max(0.0).sqrt(),
            local: [[0.0; 3]; N],
            len: 0,
            coef: None,
        };
        for p in points.take(N) {
            f.local[f.len] = f.to_local(p);
            f.len += 1;
        }
        if f.len < 10 {
            return f;
        }
        let mut a = [[0.0; 6]; 6];
        let mut b = [0.0; 6];
        for p in &f.local[..f.len] {
            let x = Self::basis(p);
            for i in 0..6 {
                for j in 0..6 {
                    a[i][j] += x[i] * x[j];
                }
                b[i] += x[i] * p[2];
            }
        }
        f.coef = solve(a, b);
        f
    }

    fn basis(p: &[f64; 3]) -> [f64; 6] {
        [p[0] * p[0], p[0] * p[1], p[1] * p[1], p[0], p[1], 1.0]
    }

    /// `p` in the fit's frame: (u, v, w) about the points' centroid.
    pub fn to_local(&self, p: [f64; 3]) -> [f64; 3] {
        let d = [p[0] - self.centre[0], p[1] - self.centre[1], p[2] - self.centre[2]];
        let along = |v: &[f64; 3]| d[0] * v[0] + d[1] * v[1] + d[2] * v[2];
        [along(&self.frame[2]), along(&self.frame[1]), along(&self.frame[0])]
    }

    /// The fitted height at `p`'s (u, v), `p` in the fit's frame ([`Jet::to_local`]); 0 (the plane) without a fit.
    pub fn height(&self, p: &[f64; 3]) -> f64 {
        self.coef.map_or(0.0, |x| {
            let f = Self::basis(p);
            (0..6).map(|i| f[i] * x[i]).sum()
        })
    }

    /// RMS residual of the fit with n − 6 degrees of freedom; without a fit, the RMS distance from the plane.
    pub fn residual(&self) -> f64 {
        self.residual_and_kurtosis().0
    }

    /// Excess kurtosis of the fit's residuals (`m4 / m2² − 3`): about 0 where the points sample one surface with
    /// Gaussian noise, near −2 where they split between two sheets either side of the fit (a thin wall's two
    /// faces); `NaN` without a fit or without residuals.
    pub fn residual_kurtosis(&self) -> f64 {
        self.residual_and_kurtosis().1
    }

    /// [`residual`](Self::residual) and [`residual_kurtosis`](Self::residual_kurtosis) from one walk over the
    /// residuals.
    pub fn residual_and_kurtosis(&self) -> (f64, f64) {
        if self.coef.is_none() {
            return (self.plane, f64::NAN);
        }
        let local = &self.local[..self.len];
        let (mut ssr, mut s4) = (0.0, 0.0);
        for p in local {
            let e2 = (p[2] - self.height(p)).powi(2);
            ssr += e2;
            s4 += e2 * e2;
        }
        let n = local.len() as f64;
        let (m2, m4) = (ssr / n, s4 / n);
        let kurtosis = if m2 > 0.0 { m4 / (m2 * m2) - 3.0 } else { f64::NAN };
        ((ssr / (n - 6.0)).sqrt(), kurtosis)
    }

    /// `p`'s distance from the fitted surface along the normal; `None` without a fit.
    pub fn offset(&self, p: [f64; 3]) -> Option<f64> {
        self.coef?;
        let l = self.to_local(p);
        Some((l[2] - self.height(&l)).abs())
    }

    /// `p` moved along the normal onto the fitted surface.
    pub fn project(&self, p: [f64; 3]) -> [f64; 3] {
        let l = self.to_local(p);
        let t = self.height(&l) - l[2];
        [0, 1, 2].map(|k| p[k] + t * self.frame[0][k])
    }
}

#[cfg(test)]
mod tests {
    use super::Jet;

    #[test]
    fn a_quadric_is_fitted_exactly_and_a_point_off_it_projects_onto_it() {
        // A paraboloid over a square centred on its axis: the covariance frame is the axes, the height field exact.
        let surface = |x: f64, y: f64| 0.2 * x * x + 0.05 * y * y;
        let points: Vec<[f64; 3]> = (0..49)
            .map(|i| {
                let (x, y) = ((i % 7) as f64 * 0.1 - 0.3, (i / 7) as f64 * 0.1 - 0.3);
                [x, y, surface(x, y)]
            })
            .collect();
        let jet = Jet::<64>::fit(points.iter().copied());
        assert!(jet.residual() < 1e-12, "{}", jet.residual());
        let off = [0.05, -0.05, surface(0.05, -0.05) + 0.01];
        assert!((jet.offset(off).unwrap() - 0.01).abs() < 1e-9);
        let on = jet.project(off);
        assert!((on[2] - surface(on[0], on[1])).abs() < 1e-9, "{on:?}");
        assert!(
            Jet::<64>::fit(points[..9].iter().copied()).offset(off).is_none(),
            "9 points: no fit"
        );
    }

    #[test]
    fn a_tilted_plane_reads_no_residual_and_offsets_are_distances() {
        let points: Vec<[f64; 3]> = (0..36)
            .map(|i| {
                let (x, y) = ((i % 6) as f64, (i / 6) as f64);
                [x, y, 0.3 * x + 0.1 * y]
            })
            .collect();
        let jet = Jet::<64>::fit(points.iter().copied());
        assert!(jet.residual() < 1e-9);
        let n = [-0.3, -0.1, 1.0].map(|v: f64| v / (1.0f64 + 0.09 + 0.01).sqrt());
        let off = [2.5 + 0.2 * n[0], 2.5 + 0.2 * n[1], 0.3 * 2.5 + 0.1 * 2.5 + 0.2 * n[2]];
        assert!((jet.offset(off).unwrap() - 0.2).abs() < 1e-9);
    }

    #[test]
    fn residuals_split_between_two_sheets_read_a_low_kurtosis_and_gaussian_ones_about_zero() {
        let mut rng = crate::SplitMix64::new(3);
        let mut gauss = move || {
            let (u, v) = (rng.uniform().max(1e-300), rng.uniform());
            (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
        };
        let grid = |i: usize| ((i % 11) as f64 - 5.0, (i / 11) as f64 - 5.0);
        // One plane with Gaussian noise of σ 0.1 along z.
        let one: Vec<[f64; 3]> = (0..121).map(|i| [grid(i).0, grid(i).1, 0.1 * gauss()]).collect();
        // Two parallel sheets 6σ apart, alternating, the same noise.
        let two: Vec<[f64; 3]> = (0..121)
            .map(|i| {
                [
                    grid(i).0,
                    grid(i).1,
                    if i % 2 == 0 { 0.3 } else { -0.3 } + 0.1 * gauss(),
                ]
            })
            .collect();
        let (k1, k2) = (
            Jet::<128>::fit(one.iter().copied()).residual_kurtosis(),
            Jet::<128>::fit(two.iter().copied()).residual_kurtosis(),
        );
        assert!(k1.abs() < 0.8, "one sheet: {k1}");
        assert!(k2 < -1.2, "two sheets: {k2}");
        let flat: Vec<[f64; 3]> = (0..121).map(|i| [grid(i).0, grid(i).1, 0.0]).collect();
        assert!(
            Jet::<128>::fit(flat.into_iter()).residual_kurtosis().is_nan(),
            "no residuals"
        );
    }
}
