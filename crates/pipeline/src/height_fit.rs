//! Denoising an airborne tile's surfaces: each surface point's height from a weighted quadric height field
//! z(x, y) through its nearest surface points in XY, at the largest of a few neighbourhood sizes whose residual the
//! file's noise still explains. Only z moves (airborne range noise lies along the beam, near vertical).
//!
//! Why not the denoiser network: on airborne ground, sparse (1 point per m² under canopy) and rough at the metre
//! scale, the object-trained denoiser loses to a plain jet (`docs/MODELS.md`, "Airborne tiles"). Why adaptive:
//! the neighbourhood a smooth forest floor wants (a hundred points) flattens a rough slope, which wants a dozen or
//! none. Why gated: real relief reads as noise in a local fit; a file is denoised only where the median residual of
//! its surfaces says the noise clearly exceeds a survey's ([`SurfaceFit::gate`]).

use pointclean_spatial::linalg::solve;

/// The surface denoiser's parameters (metres where lengths), calibrated on training-side tiles
/// (`docs/MODELS.md`, "Airborne tiles").
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SurfaceFit {
    /// Neighbourhood sizes tried, increasing; the first is the reference whose residual the noise is read from.
    pub sizes: [usize; 4],
    /// Gaussian weight width, a fraction of the distance to the farthest neighbour.
    pub width: f64,
    /// A larger neighbourhood is used where its residual is at most this many times the file's noise.
    pub accept: f64,
    /// A point whose reference residual exceeds this many times the file's noise is left where it is (the fit
    /// does not describe the surface there).
    pub reject: f64,
    /// Median reference residual (metres) from which a file's surfaces are denoised.
    pub gate: f64,
    /// Metres (XY) within which a fit takes its neighbours: a point whose nearest [`sizes`](Self::sizes)`[0]`
    /// surface points lie farther apart is left where it is (at that spacing a residual is relief, not noise).
    pub reach: f64,
}

impl Default for SurfaceFit {
    fn default() -> SurfaceFit {
        SurfaceFit {
            sizes: [12, 24, 48, 96],
            width: 0.5,
            accept: 1.1,
            reject: 2.0,
            gate: SURFACE_NOISE_GATE,
            reach: SURFACE_REACH,
        }
    }
}

/// [`SurfaceFit::gate`] by default, metres: above the 11 cm the clean training tiles' ground reads at most, below
/// the 13.5 cm the least of them reads with 10 cm of noise along z.
pub const SURFACE_NOISE_GATE: f64 = 0.13;

/// [`SurfaceFit::reach`] by default, metres: the training tiles' 12th nearest ground point lies within 1.7–5.6 m
/// (99th percentile), at most 9.9 m, and their 96th within 6.6–16.7 m (99th percentile).
pub const SURFACE_REACH: f64 = 15.0;

/// One weighted quadric height-field fit: the height at the centre and the residual (RMS, corrected for the
/// fit's degrees of freedom).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Fit {
    /// z of the field at the centre point's XY.
    pub z: f64,
    /// Residual, file units.
    pub residual: f64,
}

/// Fits z(x, y) = a + b x + c y + d x² + e xy + f y² by weighted least squares through `near` (XY offsets from
/// the centre and z, sorted by XY distance, the centre itself first or absent), weighted by
/// `exp(−(ρ / (width · ρ_max))²)`. `None` where the system is singular (collinear points).
pub fn fit(near: &[([f64; 2], f64)], width: f64) -> Option<Fit> {
    let far = near.iter().map(|(d, _)| d[0].hypot(d[1])).fold(0.0, f64::max);
    let h = (width * far).max(f64::MIN_POSITIVE);
    let mut a = [[0f64; 6]; 6];
    let mut b = [0f64; 6];
    let z0 = near.first()?.1;
    let row = |d: &[f64; 2]| [1.0, d[0], d[1], d[0] * d[0], d[0] * d[1], d[1] * d[1]];
    let mut weights = Vec::with_capacity(near.len());
    for (d, z) in near {
        let w = (-(d[0].hypot(d[1]) / h).powi(2)).exp();
        weights.push(w);
        let v = row(d);
        for i in 0..6 {
            for j in 0..6 {
                a[i][j] += w * v[i] * v[j];
            }
            b[i] += w * v[i] * (z - z0);
        }
    }
    let c = solve(a, b)?;
    let (mut sw, mut sw2, mut sr) = (0.0, 0.0, 0.0);
    for ((d, z), w) in near.iter().zip(&weights) {
        let v = row(d);
        let r = z - z0 - (0..6).map(|i| c[i] * v[i]).sum::<f64>();
        sw += w;
        sw2 += w * w;
        sr += w * r * r;
    }
    let effective = sw * sw / sw2.max(f64::MIN_POSITIVE);
    let dof = (effective - 6.0).max(1.0);
    Some(Fit {
        z: z0 + c[0],
        residual: (sr / sw.max(f64::MIN_POSITIVE) * effective / dof).sqrt(),
    })
}

impl SurfaceFit {
    /// How far (file units) a fit reads its neighbours: within `radius` and within [`reach`](Self::reach).
    pub fn cap(&self, radius: f64, metres_per_unit: f64) -> f64 {
        radius.min(self.reach / metres_per_unit)
    }

    /// The reference residual at a point (its fit through the first [`sizes`](Self::sizes) neighbours), `None`
    /// where it has too few.
    pub fn reference(&self, near: &[([f64; 2], f64)]) -> Option<f64> {
        let k = self.sizes[0];
        (near.len() >= k)
            .then(|| fit(&near[..k], self.width))
            .flatten()
            .map(|f| f.residual)
    }

    /// The new height of a point with neighbours `near` (see [`fit`]) in a file whose surfaces' noise reads
    /// `noise` (file units): the fit of the largest size whose residual is at most [`accept`](Self::accept) ×
    /// `noise`; else the reference fit, unless its residual exceeds [`reject`](Self::reject) × `noise`; `None`
    /// (leave it) then, or where there are too few neighbours. A point whose own noise is large raises the small
    /// fit's residual but hardly a large one's, so a large fit that the noise explains wins over the reject.
    pub fn height(&self, near: &[([f64; 2], f64)], noise: f64) -> Option<f64> {
        let k0 = self.sizes[0];
        if near.len() < k0 {
            return None;
        }
        let reference = fit(&near[..k0], self.width)?;
        let mut z = (reference.residual <= self.reject * noise).then_some(reference.z);
        for &k in &self.sizes[1..] {
            if near.len() < k {
                break;
            }
            if let Some(f) = fit(&near[..k], self.width) {
                if f.residual <= self.accept * noise {
                    z = Some(f.z);
                }
            }
        }
        z
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid(noise: impl Fn(usize) -> f64) -> Vec<([f64; 2], f64)> {
        let mut v: Vec<([f64; 2], f64)> = (0..121)
            .map(|i| {
                let d = [(i % 11) as f64 - 5.0, (i / 11) as f64 - 5.0];
                (d, 0.3 * d[0] + 0.02 * d[1] * d[1] + noise(i))
            })
            .collect();
        v.sort_by(|a, b| a.0[0].hypot(a.0[1]).total_cmp(&b.0[0].hypot(b.0[1])));
        v
    }

    #[test]
    fn a_quadric_is_fitted_exactly_and_noise_is_read() {
        let exact = grid(|_| 0.0);
        let f = fit(&exact[..24], 0.5).unwrap();
        assert!(f.z.abs() < 1e-9 && f.residual < 1e-9, "{f:?}");
        let noisy = grid(|i| if i % 2 == 0 { 0.1 } else { -0.1 });
        let s = SurfaceFit::default();
        let r = s.reference(&noisy).unwrap();
        // ±0.1 read through a weighted 12-point fit with its degrees of freedom corrected for.
        assert!(r > 0.05 && r < 0.4, "{r}");
        // The centre moves towards the surface.
        let z = s.height(&noisy, r).unwrap();
        assert!((z - 0.0).abs() < (noisy[0].1 - 0.0).abs(), "{z}");
    }

    #[test]
    fn a_point_the_fit_does_not_describe_is_left() {
        let v = grid(|i| {
            if i == 0 {
                0.0
            } else {
                5.0 * ((i * 7919) % 13) as f64 / 13.0
            }
        });
        assert_eq!(SurfaceFit::default().height(&v, 0.01), None);
    }
}
