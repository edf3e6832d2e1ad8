//! How many denoising passes a point gets, how far each moves it, how large its patches are and how much of the
//! local jet its final position blends in: the [`PassSchedule`] keyed on the noise estimated around it, with its
//! calibrated knots.

use crate::checks::NOISE_FREE_SHARE;
use crate::noise::NoiseEstimate;

/// How many denoising passes a point gets, and how far each moves it, from the noise estimated around it.
///
/// The estimate σ̂ of a point is the median, over its inflation neighbours j, of the RMS residual of the
/// least-squares quadric height field through j's [`NOISE_NEIGHBOURS`](crate::NOISE_NEIGHBOURS) nearest points (in their covariance
/// frame, n − 6 degrees of freedom: a plane fit would count curvature as noise), on the input positions. Sixteen
/// points span less surface where the sampling is denser, and at heavy noise such a fit absorbs more of the
/// noise, so the same noise reads lower on a dense cloud than on a sparse one. The schedule's
/// [`density`](Self::density) table corrects that: the wide estimate (the same median of fits through all of j's
/// inflation neighbours within [`WIDE_NOISE_RADIUS`](crate::WIDE_NOISE_RADIUS) r, a span that does not depend on the sampling) mapped to
/// what a densely sampled surface reads, and σ̂ the lower of the two ([`key`](Self::key)): the wide fit also
/// counts surface detail as noise, which the 16-point one does not. The schedule maps σ̂ / r to a pass count and a step by linear
/// interpolation between its knots (constant beyond the ends). Each pass moves a point by `step` times its
/// inflated displacement; a fractional count ends with a partial pass (1.5 passes: one pass, then half of the
/// second). More and longer passes remove more of heavy noise and roughen light noise (`docs/MODELS.md`), so both
/// follow the noise, and so does the denoiser's patch radius ([`Knot::scale`], interpolated like the rest): the
/// patches centred on a point are cut at its own scale.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PassSchedule {
    /// By increasing σ̂ / r.
    pub knots: Vec<Knot>,
    /// Density correction, `(wide, narrow)` pairs by increasing wide estimate (both in radii): the 16-point
    /// estimate a densely sampled surface gives where the wide one reads `wide`, interpolated linearly (and
    /// extrapolated along the last segment). Empty: σ̂ is the 16-point estimate.
    pub density: Vec<(f64, f64)>,
    /// More of the local jet where the points are sparse; `None`: the knots' weights alone.
    pub sparse_jet: Option<SparseJet>,
    /// Smaller patches, shorter passes and a smaller jet where a point's wide span holds two sheets; `None`:
    /// the knots' alone.
    pub thin_walls: Option<ThinWalls>,
    /// Leave a cloud undenoised when at least this share of its points reads noise-free (a key below
    /// [`NOISE_FREE_KEY`](crate::NOISE_FREE_KEY); [`Settings::noise_free_check`](crate::Settings::noise_free_check)): on such a cloud what reads as noise is detail that
    /// the sampling resolves too coarsely for a local estimate to tell from noise (ornaments, flutes, the
    /// vegetation above an airborne scan's clean ground), which the denoiser would flatten. `None`: never (a
    /// fixed pass count is the user's order).
    pub noise_free: Option<f64>,
}

/// More of the local jet where the sampling is sparse. The denoiser loses detail on sparsely sampled surfaces,
/// where the jet holds up (`docs/MODELS.md`). Sparseness is the ratio of a point's 16-point noise estimate to its
/// key ([`PassSchedule::key`]; 1 where the points are dense): as it goes from `ratio.0` to `ratio.1`, the jet's
/// weight and points go linearly from the knots' towards `weight` and `points` (a weight is never lowered). Only
/// over a band of keys: the share grows from 0 to 1 as the key goes from `keys[0]` to `keys[1]` and falls back to
/// 0 from `keys[2]` to `keys[3]`, so a point the knots give no passes stays where it is, and heavy noise (where
/// the jet rounds edges off) keeps the knots' weights.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SparseJet {
    /// Ratios (16-point estimate / key) where the extra weight starts and where it is whole.
    pub ratio: (f64, f64),
    /// Keys (σ̂ / r, increasing) bounding where it applies: rising over the first two, falling over the last two.
    pub keys: [f64; 4],
    /// Weight of the jet where whole.
    pub weight: f64,
    /// Points of the jet where whole.
    pub points: f64,
}

impl SparseJet {
    /// The share (0–1) of the extra weight a point with key `key` and ratio `ratio` gets.
    fn share(&self, key: f64, ratio: f64) -> f64 {
        let ramp = |x: f64, a: f64, b: f64| {
            if b > a {
                ((x - a) / (b - a)).clamp(0.0, 1.0)
            } else {
                f64::from(u8::from(x >= a))
            }
        };
        let [k0, k1, k2, k3] = self.keys;
        let on_key = ramp(key, k0, k1).min(1.0 - ramp(key, k2, k3));
        let on_ratio = ramp(ratio, self.ratio.0, self.ratio.1);
        if on_key.is_nan() || on_ratio.is_nan() {
            0.0
        } else {
            on_key * on_ratio
        }
    }
}

/// Smaller patches, shorter passes and a smaller jet where a point's wide span holds two sheets a few σ apart
/// (the faces of a thin wall or of a thin fin): patches and jets that span both faces pull them together onto
/// the plane between (`docs/MODELS.md`). The wide and far fits behind the noise estimate pass between the faces,
/// so their residuals split into two groups and the excess kurtosis ([`NoiseEstimate::sheets`]) falls towards
/// −2, where one noisy surface reads about 0. As it falls from `kurtosis.0` to `kurtosis.1`, a point's patch
/// scale, step, passes and jet points go linearly from the knots' down to these caps (never up). One noisy
/// surface reads lower as the noise grows against the fits' span (the nearest points are the ones least far off
/// it), so above the key `drift.0` both ends of the ramp move by `drift.1` per unit of key.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ThinWalls {
    /// Excess kurtosis where the caps start to apply and where they apply whole (decreasing), up to the key
    /// `drift.0`.
    pub kurtosis: (f64, f64),
    /// The key (σ̂ / r) from which the ramp moves, and how far it moves per unit of key (negative: lower).
    pub drift: (f64, f64),
    /// Largest patch scale (fraction of r).
    pub scale: f64,
    /// Largest step.
    pub step: f64,
    /// Most passes.
    pub passes: f64,
    /// Most points of the jet.
    pub jet_points: f64,
}

impl ThinWalls {
    /// The share (0–1) of the caps a point whose sheets reading is `sheets` and key `key` gets (0 where it has
    /// neither).
    pub fn share(&self, sheets: f64, key: f64) -> f64 {
        let shift = self.drift.1 * (key - self.drift.0).max(0.0);
        let (a, b) = (self.kurtosis.0 + shift, self.kurtosis.1 + shift);
        let t = ((sheets - a) / (b - a)).clamp(0.0, 1.0);
        if t.is_nan() {
            0.0
        } else {
            t
        }
    }
}

/// The calibrated [`ThinWalls`], set on the training-side CAD meshes (`docs/bench/cad/`, 50k points, r 0.05,
/// `bench passes`): there the smooth parts (`crank`, `block`, `abc_00000003`, `abc_00000008`) read a median
/// −0.34 to −0.50 at keys 0.045–0.062 and −0.56 to −0.62 at 0.073–0.080, the thin-walled `abc_00000009` −1.23
/// at 0.5 % noise and −0.81 at 1 % (key 0.074); the ramp starts where the smooth parts read. The caps are the
/// fixed setting that does best on `abc_00000009` (1–2 passes of step 1 in 0.4 r patches, a 32-point jet).
pub const THIN_WALLS: ThinWalls = ThinWalls {
    kurtosis: (-0.45, -0.75),
    drift: (0.045, -4.3),
    scale: 0.4,
    step: 1.0,
    passes: 2.0,
    jet_points: 32.0,
};

/// What a [`PassSchedule`] gives one point ([`PassSchedule::plan`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PointPlan {
    /// Passes (a fractional count ends with a partial pass).
    pub passes: f64,
    /// Multiple of the displacement each pass applies.
    pub step: f64,
    /// Patch scale, a fraction of r.
    pub scale: f64,
    /// Weight of the local jet in the final position.
    pub jet: f64,
    /// Points of that jet.
    pub jet_points: usize,
}

/// One point of a [`PassSchedule`].
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Knot {
    /// Noise estimate σ̂, in radii.
    pub noise: f64,
    /// Passes (≥ 0).
    pub passes: f64,
    /// Multiple of the displacement each pass applies (PointCleanNet: 1).
    pub step: f64,
    /// Radius of the denoiser's patches, a fraction of the run's radius (0 < scale ≤ 1; 1: the run's radius).
    /// Light noise is removed best in small patches, heavy noise in large ones (`docs/MODELS.md`).
    pub scale: f64,
    /// Weight (0–1) of the point's projection onto the local jet of the input (a degree-2 height field through
    /// its `jet_points` nearest input points) in its final position, the rest being the network's: the blend is
    /// better than either (`docs/MODELS.md`). 0: the network's alone.
    pub jet: f64,
    /// Points of the jet (rounded; at least 10, at most the inflation neighbourhood, all within the radius):
    /// more for heavier noise.
    pub jet_points: f64,
}

impl Knot {
    /// The knot at `noise` (σ̂ / r): `passes` passes of `step` times the displacement, patches at `scale` r.
    pub const fn new(noise: f64, passes: f64, step: f64, scale: f64) -> Knot {
        Knot {
            noise,
            passes,
            step,
            scale,
            jet: 0.0,
            jet_points: JET_NEIGHBOURS as f64,
        }
    }

    /// The same knot with weight `jet` on the position of the local jet through `points` points.
    pub const fn with_jet(mut self, jet: f64, points: f64) -> Knot {
        self.jet = jet;
        self.jet_points = points;
        self
    }
}

/// The calibrated schedule's [`SparseJet`], set on the training shapes at full density and a third of their
/// points (`docs/MODELS.md`; its upper keys at full, half and a quarter of their points): whole at a ratio
/// of 1.15 (sparse `column` at 1 % reads 1.14), 0.6 of the way to a jet of 64 points, from the knot where the
/// knots' jet starts (faded in over 0.020–0.028) through the band where 1.5 % noise reads on sparse points, past
/// the knots' own jet (faded out over 0.070–0.080).
pub const SPARSE_JET: SparseJet = SparseJet {
    ratio: (1.0, 1.15),
    keys: [0.020, 0.028, 0.070, 0.080],
    weight: 0.6,
    points: 64.0,
};

/// Points of the local jet a [`Knot::jet`] blends in by default (the nearest, within the radius, on input
/// positions).
pub const JET_NEIGHBOURS: usize = 32;

/// The most points a local jet reads (the fit's buffer; the inflation neighbourhood caps it before).
pub(crate) const JET_MAX_POINTS: usize = 128;

impl PassSchedule {
    /// The same passes and step for every point.
    pub fn constant(passes: f64, step: f64) -> PassSchedule {
        PassSchedule::from_knots(vec![Knot::new(0.0, passes, step, 1.0)])
    }

    /// The knots alone: no density correction, no sparse jet, no noise-free check.
    pub fn from_knots(knots: Vec<Knot>) -> PassSchedule {
        PassSchedule {
            knots,
            density: Vec::new(),
            sparse_jet: None,
            thin_walls: None,
            noise_free: None,
        }
    }

    /// The same schedule with the denoiser's patches cut at `scale` times the radius at every knot.
    pub fn with_scale(mut self, scale: f64) -> PassSchedule {
        for k in &mut self.knots {
            k.scale = scale;
        }
        self
    }

    /// The schedule calibrated for the shipped denoiser on training shapes (`docs/MODELS.md`, `pointclean bench
    /// passes`): light noise gets three passes in patches of 0.4 r, its final positions halfway to the local jet
    /// of 32 points; heavier noise four longer passes in patches that grow to the full radius (small patches in
    /// heavy noise lose the surface), 0.3 of the way to a jet of 100 points around 1 %, the network alone from
    /// σ̂ / r 0.07 up. The density correction maps the wide estimate to the 16-point one of `fandisk100k`; where
    /// the points are sparse, more of the jet ([`SPARSE_JET`]).
    pub fn calibrated() -> PassSchedule {
        let knot = Knot::new;
        PassSchedule {
            knots: vec![
                knot(0.015, 0.0, 1.0, 0.4),
                // On the line from the knot before to the next (the same passes): where the jet starts.
                knot(0.020, 15.0 / 13.0, 1.0, 0.4),
                knot(0.028, 3.0, 1.0, 0.4).with_jet(0.5, 32.0),
                knot(0.043, 3.0, 1.5, 0.4).with_jet(0.5, 32.0),
                knot(0.056, 3.0, 1.5, 0.4).with_jet(0.3, 100.0),
                knot(0.061, 4.0, 2.0, 0.55).with_jet(0.3, 100.0),
                knot(0.070, 4.0, 2.5, 0.85).with_jet(0.0, 100.0),
                knot(0.090, 4.0, 2.5, 1.0),
            ],
            // `fandisk100k`, whose 16-point estimate reads highest of the densely sampled training shapes at
            // every level (`docs/MODELS.md`): the correction lowers no dense shape's median key.
            density: vec![
                (0.0, 0.0),
                (0.0296, 0.0269),
                (0.0577, 0.0444),
                (0.1016, 0.0603),
                (0.1295, 0.0694),
                (0.1515, 0.0823),
            ],
            sparse_jet: Some(SPARSE_JET),
            thin_walls: Some(THIN_WALLS),
            noise_free: Some(NOISE_FREE_SHARE),
        }
    }

    /// Everything this schedule gives a point with noise estimates `e` at radius `r`: the knots at its key
    /// ([`key`](Self::key)), the sparse jet, and the caps on thin walls.
    pub fn plan(&self, e: NoiseEstimate, r: f64) -> PointPlan {
        let key = self.key(e, r);
        let (jet, jet_points) = self.jet_with_key(e, key, r);
        let (passes, step) = self.at(key);
        let mut plan = PointPlan {
            passes,
            step,
            scale: self.scale_at(key),
            jet,
            jet_points,
        };
        if let Some(thin) = &self.thin_walls {
            let t = thin.share(e.sheets, key);
            let cap = |v: f64, to: f64| v - t * (v - to).max(0.0);
            plan.passes = cap(plan.passes, thin.passes);
            plan.step = cap(plan.step, thin.step);
            plan.scale = cap(plan.scale, thin.scale);
            plan.jet_points = cap(plan.jet_points as f64, thin.jet_points).round().max(10.0) as usize;
        }
        plan
    }

    /// The weight of the local jet in the final position of a point with noise estimates `e` at radius `r`, and
    /// the jet's points: the knots' at its key ([`jet_at`](Self::jet_at)), raised where the points are sparse
    /// ([`SparseJet`]).
    pub fn jet_for(&self, e: NoiseEstimate, r: f64) -> (f64, usize) {
        self.jet_with_key(e, self.key(e, r), r)
    }

    /// [`jet_for`](Self::jet_for) for a point whose key ([`key`](Self::key)) the caller already has.
    pub(crate) fn jet_with_key(&self, e: NoiseEstimate, key: f64, r: f64) -> (f64, usize) {
        let (w, points) = self.jet_at(key);
        let Some(sj) = self.sparse_jet else {
            return (w, points);
        };
        let t = sj.share(key, e.narrow / r / key);
        if t <= 0.0 || sj.weight <= w {
            return (w, points);
        }
        let p = (points as f64 + t * (sj.points - points as f64)).round();
        (
            (w + t * (sj.weight - w)).clamp(0.0, 1.0),
            p.clamp(10.0, JET_MAX_POINTS as f64) as usize,
        )
    }

    /// The key σ̂ / r this schedule reads for a point with estimates `e` at radius `r`: the 16-point estimate,
    /// or the density-corrected wide one where that is lower.
    pub fn key(&self, e: NoiseEstimate, r: f64) -> f64 {
        let (narrow, wide, d) = (e.narrow / r, e.wide / r, &self.density);
        if narrow.is_nan() || !wide.is_finite() || d.len() < 2 {
            return narrow;
        }
        let i = d.windows(2).position(|p| wide <= p[1].0).unwrap_or(d.len() - 2);
        let (a, b) = (d[i], d[i + 1]);
        let t = if b.0 > a.0 { (wide - a.0) / (b.0 - a.0) } else { 1.0 };
        narrow.min(a.1 + t.max(0.0) * (b.1 - a.1))
    }

    /// `(passes, step)` for a point whose noise estimate is `noise` radii (no passes where it has none).
    pub fn at(&self, noise: f64) -> (f64, f64) {
        if !noise.is_finite() || self.knots.is_empty() {
            return (0.0, 1.0);
        }
        let (p, s) = (
            self.interpolate(noise, |k| k.passes),
            self.interpolate(noise, |k| k.step),
        );
        (p.max(0.0), s.max(0.0))
    }

    /// The weight of the local jet in the final position of a point whose noise estimate is `noise` radii, and
    /// the jet's points (weight 0 where it has none).
    pub fn jet_at(&self, noise: f64) -> (f64, usize) {
        if !noise.is_finite() || self.knots.is_empty() {
            return (0.0, JET_NEIGHBOURS);
        }
        let points = self.interpolate(noise, |k| k.jet_points).round();
        (
            self.interpolate(noise, |k| k.jet).clamp(0.0, 1.0),
            points.clamp(10.0, JET_MAX_POINTS as f64) as usize,
        )
    }

    /// The denoiser's patch radius, a fraction of the run's radius, for a point whose noise estimate is `noise`
    /// radii (1 where it has none: such a point gets no passes).
    pub fn scale_at(&self, noise: f64) -> f64 {
        if !noise.is_finite() || self.knots.is_empty() {
            return 1.0;
        }
        self.interpolate(noise, |k| k.scale).clamp(f64::MIN_POSITIVE, 1.0)
    }

    /// Linear interpolation of `field` between the knots around `noise` (constant past the ends).
    fn interpolate(&self, noise: f64, field: impl Fn(&Knot) -> f64) -> f64 {
        let k = &self.knots;
        if noise <= k[0].noise {
            return field(&k[0]);
        }
        for w in k.windows(2) {
            let (a, b) = (&w[0], &w[1]);
            if noise <= b.noise {
                let t = if b.noise > a.noise {
                    (noise - a.noise) / (b.noise - a.noise)
                } else {
                    1.0
                };
                return field(a) + t * (field(b) - field(a));
            }
        }
        field(&k[k.len() - 1])
    }

    /// The most passes any point gets (rounded up), at least 1 where a knot blends in the jet (which reads r, as
    /// a pass does): what the halo must allow for.
    pub fn max(&self) -> usize {
        let passes = self.knots.iter().map(|k| k.passes).fold(0.0, f64::max).ceil() as usize;
        let jet = self.knots.iter().any(|k| k.jet > 0.0);
        passes.max(jet as usize)
    }
}
