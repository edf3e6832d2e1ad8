//! Corruption generators: the PointCleanNet dataset's noise and outliers, directional scanner noise, and uniform
//! sampling of meshes. Every generator takes a seed: the same call gives the same points.

use pointclean_io::Mesh;
use pointclean_spatial::{Bounds, PointIndex, SplitMix64};

/// Standard normal deviates (Box–Muller), from a [`SplitMix64`].
pub struct Normal {
    rng: SplitMix64,
    spare: Option<f64>,
}

impl Normal {
    /// A normal generator seeded by `seed`.
    pub fn new(seed: u64) -> Normal {
        Normal {
            rng: SplitMix64::new(seed),
            spare: None,
        }
    }

    /// One N(0, 1) deviate.
    pub fn sample(&mut self) -> f64 {
        if let Some(s) = self.spare.take() {
            return s;
        }
        let u1 = 1.0 - self.rng.uniform(); // (0, 1]
        let u2 = self.rng.uniform();
        let r = (-2.0 * u1.ln()).sqrt();
        let t = std::f64::consts::TAU * u2;
        self.spare = Some(r * t.sin());
        r * t.cos()
    }

    /// The underlying uniform generator.
    pub fn uniform(&mut self) -> &mut SplitMix64 {
        &mut self.rng
    }
}

/// Per-axis σ of the PointCleanNet noise at `level` (a fraction of the diagonal): level·diag/√3, which makes the
/// RMS displacement level·diag.
pub fn noise_sigma(level: f64, diagonal: f64) -> f64 {
    level * diagonal / 3f64.sqrt()
}

/// Scale and translation that map a cloud to a unit bounding-box diagonal centred on the origin.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Normalisation {
    /// Subtracted first.
    pub centre: [f64; 3],
    /// Then multiplied.
    pub scale: f64,
}

impl Normalisation {
    /// The normalisation of `points` (identity for an empty or degenerate cloud).
    pub fn of(points: &[[f64; 3]]) -> Normalisation {
        match Bounds::of(points.iter().copied()) {
            Some(b) if b.diagonal() > 0.0 => Normalisation {
                centre: [0, 1, 2].map(|k| 0.5 * (b.min[k] + b.max[k])),
                scale: 1.0 / b.diagonal(),
            },
            _ => Normalisation {
                centre: [0.0; 3],
                scale: 1.0,
            },
        }
    }

    /// Applies the normalisation in place.
    pub fn apply(&self, points: &mut [[f64; 3]]) {
        for p in points {
            *p = [0, 1, 2].map(|k| (p[k] - self.centre[k]) * self.scale);
        }
    }
}

/// Adds isotropic Gaussian noise of per-axis σ `sigma`.
pub fn add_gaussian_noise(points: &mut [[f64; 3]], sigma: f64, seed: u64) {
    let mut n = Normal::new(seed);
    for p in points {
        for v in p.iter_mut() {
            *v += sigma * n.sample();
        }
    }
}

/// Adds anisotropic Gaussian noise with σ `along` in `direction` (a scanner's line of sight) and `across` in the
/// two perpendicular directions: a constant covariance aligned to the scanning direction.
pub fn add_directional_noise(points: &mut [[f64; 3]], direction: [f64; 3], along: f64, across: f64, seed: u64) {
    let len = (direction.iter().map(|v| v * v).sum::<f64>()).sqrt();
    let d = if len > 0.0 {
        direction.map(|v| v / len)
    } else {
        [0.0, 0.0, 1.0]
    };
    // Two unit vectors perpendicular to d.
    let helper = if d[0].abs() < 0.9 {
        [1.0, 0.0, 0.0]
    } else {
        [0.0, 1.0, 0.0]
    };
    let cross = |a: [f64; 3], b: [f64; 3]| {
        [
            a[1] * b[2] - a[2] * b[1],
            a[2] * b[0] - a[0] * b[2],
            a[0] * b[1] - a[1] * b[0],
        ]
    };
    let u = cross(d, helper);
    let ul = u.iter().map(|v| v * v).sum::<f64>().sqrt();
    let u = u.map(|v| v / ul);
    let w = cross(d, u);
    let mut n = Normal::new(seed);
    for p in points {
        let (a, b, c) = (along * n.sample(), across * n.sample(), across * n.sample());
        for k in 0..3 {
            p[k] += a * d[k] + b * u[k] + c * w[k];
        }
    }
}

/// A shear wave through space: every point moves by `amplitude · sin(k·x + phase)` along `direction`, which is
/// perpendicular to the wave vector `k` (so the map preserves volume and cannot fold space, whatever the
/// amplitude). A surface facing `direction` gains relief of that amplitude at the wave's length; one parallel to it
/// only slides within itself.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ShearWave {
    /// Unit displacement direction, perpendicular to `k`.
    pub direction: [f64; 3],
    /// Wave vector (2π / wavelength in magnitude).
    pub k: [f64; 3],
    /// Peak displacement.
    pub amplitude: f64,
    /// Phase (radians).
    pub phase: f64,
}

impl ShearWave {
    /// A wave of random orientation and phase, its wavelength log-uniform in `wavelengths` and its amplitude a
    /// uniform fraction in `amplitude` of the wavelength.
    pub fn draw(rng: &mut SplitMix64, wavelengths: [f64; 2], amplitude: [f64; 2]) -> ShearWave {
        let mut n = Normal::new(rng.next_u64());
        let mut unit = || loop {
            let v = [n.sample(), n.sample(), n.sample()];
            let l = v.iter().map(|x| x * x).sum::<f64>().sqrt();
            if l > 1e-9 {
                return v.map(|x| x / l);
            }
        };
        let dir_k = unit();
        // The displacement direction: a random unit vector made perpendicular to the wave vector.
        let direction = loop {
            let v = unit();
            let dot = v.iter().zip(&dir_k).map(|(a, b)| a * b).sum::<f64>();
            let w = [0, 1, 2].map(|i| v[i] - dot * dir_k[i]);
            let l = w.iter().map(|x| x * x).sum::<f64>().sqrt();
            if l > 1e-3 {
                break w.map(|x| x / l);
            }
        };
        let (lo, hi) = (wavelengths[0].min(wavelengths[1]), wavelengths[0].max(wavelengths[1]));
        let wavelength = lo * (hi / lo).powf(rng.uniform());
        let fraction = amplitude[0] + (amplitude[1] - amplitude[0]) * rng.uniform();
        let k = dir_k.map(|x| x * std::f64::consts::TAU / wavelength);
        ShearWave {
            direction,
            k,
            amplitude: fraction * wavelength,
            phase: std::f64::consts::TAU * rng.uniform(),
        }
    }
}

/// Corrugates a clean shape with `waves` ([`ShearWave`]): relief at the waves' lengths on the surfaces they
/// face, for training a denoiser on detail that smooth shapes lack.
pub fn ripple(points: &mut [[f64; 3]], waves: &[ShearWave]) {
    for p in points {
        let x = *p;
        for w in waves {
            let s = w.amplitude * (w.k.iter().zip(&x).map(|(k, v)| k * v).sum::<f64>() + w.phase).sin();
            for i in 0..3 {
                p[i] += s * w.direction[i];
            }
        }
    }
}

/// How outliers are placed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OutlierKind {
    /// The point moved by a Gaussian offset of per-axis σ = 20%·diag/√3 (the noise convention at level 0.2), kept
    /// only if it lands farther from the clean surface than the noise σ (PointCleanNet's outlier sets).
    Gaussian,
    /// Uniform in the bounding box grown by 10% on each side.
    Uniform,
}

/// Replaces `fraction` of the points by outliers; returns one label per point (true = outlier).
///
/// `clean` is the clean surface the Gaussian kind keeps its distance from (the points before noise), and
/// `min_distance` that distance (the per-axis noise σ). Points chosen to become outliers are drawn uniformly without
/// replacement.
pub fn replace_with_outliers(
    points: &mut [[f64; 3]],
    clean: &[[f64; 3]],
    fraction: f64,
    kind: OutlierKind,
    min_distance: f64,
    seed: u64,
) -> Vec<bool> {
    let n = points.len();
    let count = ((fraction.clamp(0.0, 1.0) * n as f64).round() as usize).min(n);
    let mut labels = vec![false; n];
    let Some(bounds) = Bounds::of(clean.iter().copied()) else {
        return labels;
    };
    let diag = bounds.diagonal();
    let mut g = Normal::new(seed ^ 0x0071_11E5);
    // Which points: the first `count` of a seeded shuffle.
    let order = shuffled_prefix(n, count, |m| g.uniform().below(m));
    let surface = PointIndex::new(clean);
    let sigma = noise_sigma(0.2, diag);
    let threshold = min_distance.max(diag * 1e-9);
    let mut near = Vec::new();
    for &i in &order[..count] {
        labels[i] = true;
        points[i] = match kind {
            OutlierKind::Gaussian => {
                let base = clean.get(i).copied().unwrap_or(points[i]);
                // Redraw until off the surface; after 1,000 draws (a cloud that fills its own box) keep the farthest.
                let mut best = (f64::NEG_INFINITY, base);
                for _ in 0..1000 {
                    let q = [0, 1, 2].map(|k| base[k] + sigma * g.sample());
                    surface.knn(&q, 1, None, &mut near);
                    let d = near.first().map_or(f64::INFINITY, |m| m.dist2.sqrt());
                    if d > best.0 {
                        best = (d, q);
                    }
                    if d > threshold {
                        break;
                    }
                }
                best.1
            }
            OutlierKind::Uniform => [0, 1, 2].map(|k| {
                let span = bounds.max[k] - bounds.min[k];
                bounds.min[k] - 0.1 * span + g.uniform().uniform() * 1.2 * span
            }),
        };
    }
    labels
}

/// `0..n` with its first `count` entries a uniform random choice (a partial Fisher–Yates shuffle); `below(m)`
/// draws an index below `m`.
pub(crate) fn shuffled_prefix(n: usize, count: usize, mut below: impl FnMut(u64) -> u64) -> Vec<usize> {
    let mut order: Vec<usize> = (0..n).collect();
    for i in 0..count.min(n) {
        let j = i + below((n - i) as u64) as usize;
        order.swap(i, j);
    }
    order
}

/// `n` points uniformly distributed by area over the mesh's triangles (barycentric sampling).
pub fn sample_mesh(mesh: &Mesh, n: usize, seed: u64) -> Vec<[f64; 3]> {
    let tri: Vec<[[f64; 3]; 3]> = mesh
        .triangles
        .iter()
        .map(|t| t.map(|i| mesh.vertices[i as usize]))
        .collect();
    let mut cdf = Vec::with_capacity(tri.len());
    let mut total = 0.0;
    for t in &tri {
        total += pointclean_io::mesh::triangle_area(t[0], t[1], t[2]);
        cdf.push(total);
    }
    if tri.is_empty() || total <= 0.0 {
        return Vec::new();
    }
    let mut rng = SplitMix64::new(seed);
    (0..n)
        .map(|_| {
            let x = rng.uniform() * total;
            let t = &tri[cdf.partition_point(|&c| c <= x).min(tri.len() - 1)];
            let (mut u, mut v) = (rng.uniform(), rng.uniform());
            if u + v > 1.0 {
                u = 1.0 - u;
                v = 1.0 - v;
            }
            [0, 1, 2].map(|k| t[0][k] + u * (t[1][k] - t[0][k]) + v * (t[2][k] - t[0][k]))
        })
        .collect()
}
