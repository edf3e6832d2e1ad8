//! The cleaning of one tile (or of a whole in-memory cloud): outlier network → decision → denoising passes with
//! inflation, computed only where the core needs it.
//!
//! ## What a result depends on (and hence how wide the halo must be)
//! Neighbourhoods are defined once, on the **input positions**: a patch around centre c holds the points within r
//! of c's input position (subsampled reproducibly), and the inflation step averages over the k = 100 input-position
//! nearest neighbours within r. Each pass then reads those members' *current* positions. Fixing membership is what
//! makes tiles exact without an ever-growing halo (points move between passes), and it saves every later pass its
//! neighbour searches; displacements are small against r, so the members are the ones a fresh search would find.
//!
//! With the `dense` head a point's prediction is the mean over the patches that contain it (the denoiser's
//! weighted towards the patches it lies near the centre of, [`Settings::centre_weight`]), whose centres are a
//! reproducible random subset of the points (about `coverage` patches per point; a point that no patch drew gets
//! its own): it reads points within 2r. The `centre` head reads r. The outlier stage's isolation and off-surface
//! tests run among the points the network kept and read r, so they add r to the outlier reach. Per pass the
//! inflation adds r (and the local jet a knot may blend in reads r, within the last pass's). So with reaches ρ_o
//! (outliers) and ρ_d (denoising, + r for inflation) and T passes, core results are exact when the halo is at
//! least `ρ_o + T·(ρ_d + r)`: [`Reach::halo`]. Each stage is computed only for the points within the margin the
//! later stages need, so the halo costs little beyond loading it.
//!
//! Every sum runs in the order of the patch centres' original indices and every random draw is keyed by original
//! index, so a point's result is the same bits in any tile, with any thread count.

use std::time::Instant;

use pointclean_model::Head;
use pointclean_spatial::linalg::{covariance, solve, sym_eigen3};
use pointclean_spatial::{Cloud, Coord, Near, PatchBatch, PatchOptions, PatchShape, SplitMix64, PADDING};

use crate::airborne::{self, Airborne, AirborneCounts};
use crate::error::{Error, Result};
use crate::network::Network;
use crate::Cancel;

/// The networks a run uses.
#[derive(Clone, Copy)]
pub struct Networks<'a> {
    /// The outlier classifier, when outliers are detected.
    pub outliers: Option<&'a Network>,
    /// The denoiser, when points are denoised.
    pub denoise: Option<&'a Network>,
}

/// The per-point parameters of a run.
#[derive(Debug, Clone, PartialEq)]
pub struct Settings {
    /// Patch radius, in file units.
    pub radius: f64,
    /// Denoising passes T (0: none); with a [`PassSchedule`], the most any point gets.
    pub iterations: usize,
    /// Passes per point from the noise estimated around it; `None`: every point gets all `iterations`.
    pub schedule: Option<PassSchedule>,
    /// Outlier probability above which a point is an outlier.
    pub threshold: f32,
    /// Dense head: the expected number of patches covering a point in each denoising pass.
    pub coverage: f64,
    /// Dense head: the expected number of patches covering a point in the outlier pass.
    pub outlier_coverage: f64,
    /// Dense denoiser: a point's displacement is the mean over the patches holding it weighted by
    /// `(1 − 0.99·ρ²)^centre_weight`, ρ its distance from the patch's centre over the patch radius (a prediction
    /// near a patch's rim sees its surroundings from one side); 0: the plain mean. Default [`CENTRE_WEIGHT`].
    pub centre_weight: f64,
    /// The outlier pass's patch radius, as a fraction of `radius` (its patches can see finer detail than the
    /// denoiser's: an outlier a few spacings off the surface stands out in a small ball, `docs/MODELS.md`);
    /// `None`: the fraction the outlier network was trained at ([`Network::patch_scale`]).
    pub outlier_radius: Option<f64>,
    /// Also flag a point as an outlier when it is isolated among the points the network kept: its
    /// [`ISOLATION_K`]-th nearest neighbour lies more than this many times farther than is typical around it
    /// ([`isolated_points`]); `None`: the network alone.
    pub isolation: Option<f64>,
    /// Also flag a point as an outlier when it lies off the surface of the points the network kept: farther from
    /// the local jet through its [`SURFACE_NEIGHBOURS`] nearest others than this many times the median of that
    /// distance around it, and farther than the typical spacing ([`off_surface_points`]); `None`: not run.
    pub off_surface: Option<f64>,
    /// In a cloud the outlier network finds crowded with outliers, also flag the points it kept that are sparser
    /// than the cloud's typical spacing ([`SpacingTest`], [`Settings::contamination_check`]); `None`: never.
    pub spacing: Option<SpacingTest>,
    /// The cloud's typical spacing (its points' median distance to their [`SPACING_K`]-th nearest kept point),
    /// set by [`Settings::flag_sparse_if_contaminated`] where the cloud is contaminated: the spacing test runs
    /// only with it. `None` until then.
    pub typical_spacing: Option<f64>,
    /// An airborne tile ([`crate::airborne`]): the outlier stage runs its noise tests instead of the outlier
    /// network, and only the points whose role ([`TileInput::tag`]) makes them a surface are denoised, by the
    /// height-field fit. `None`: an object scan, every point seen by both networks.
    pub airborne: Option<Airborne>,
    /// Inflation: neighbours averaged (PointCleanNet's k = 100), capped at the radius.
    pub inflation_k: usize,
    /// Global seed of the patch draws.
    pub seed: u64,
    /// Threads for patch cutting and neighbour search inside one tile.
    pub threads: usize,
}

impl Settings {
    /// The defaults at `radius` (`docs/MODELS.md`): PointCleanNet's outlier threshold 0.5, with 16 patches per
    /// point for the outlier pass and 4 per denoising pass (their predictions weighted by [`CENTRE_WEIGHT`]), the
    /// noise-adaptive [`PassSchedule::calibrated`] passes (at most [`PassSchedule::max`]), PointCleanNet's
    /// inflation k = 100.
    pub fn new(radius: f64) -> Settings {
        let schedule = PassSchedule::calibrated();
        Settings {
            radius,
            iterations: schedule.max(),
            schedule: Some(schedule),
            threshold: 0.5,
            coverage: COVERAGE,
            outlier_coverage: 16.0,
            centre_weight: CENTRE_WEIGHT,
            outlier_radius: None,
            isolation: Some(ISOLATION_FACTOR),
            off_surface: Some(SURFACE_FACTOR),
            spacing: Some(SpacingTest::default()),
            typical_spacing: None,
            airborne: None,
            inflation_k: 100,
            seed: 0,
            threads: 1,
        }
    }

    /// Does the outlier stage run a geometric test (isolation, off-surface, spacing) beside the network?
    pub fn geometric_tests(&self) -> bool {
        self.isolation.is_some() || self.off_surface.is_some() || self.sparse_limit().is_some()
    }

    /// The distance beyond which the spacing test flags a point's [`SPACING_K`]-th nearest kept point, where the
    /// test runs (a spacing test and a contaminated cloud's typical spacing).
    fn sparse_limit(&self) -> Option<f64> {
        Some(self.spacing?.factor * self.typical_spacing?)
    }

    /// Is the cloud that `sample` is drawn from (`fraction` of its points) crowded with outliers? `None` where
    /// the check does not run (no spacing test, or too few points); otherwise the share of the sample that `net`
    /// flags and, where that is at least [`SpacingTest::share`], the cloud's typical spacing: the lower median,
    /// over the sample points the network kept, of the distance to their [`SPACING_K`]-th nearest kept point,
    /// scaled by √`fraction` to the full cloud's density (exact for a whole cloud; for a sparser sample of a
    /// surface, the expected ratio). It runs the outlier network over the whole sample; the same sample gives
    /// the same verdict whatever the threads. `cancel` stops it.
    pub fn contamination_check(
        &self,
        net: &Network,
        sample: &[[f64; 3]],
        fraction: f64,
        cancel: &Cancel,
    ) -> Result<Option<ContaminationCheck>> {
        let Some(test) = self.spacing else {
            return Ok(None);
        };
        if sample.len() <= SPACING_K {
            return Ok(None);
        }
        // As the tiles decide: above the threshold (a NaN score is kept).
        let outlier = |p: f32| p > self.threshold;
        let flagged = |scores: &[f32]| scores.iter().filter(|&&p| outlier(p)).count() as f64;
        // First a few points: a clean cloud stops there, at a fraction of the network's cost.
        let (cloud, dist) = whole_cloud(sample);
        let probed = probe_points(sample.len(), CONTAMINATION_PROBES, self.seed);
        let quick = scores_at(&cloud, &dist, net, self, &probed, cancel)?;
        let share = flagged(&quick) / probed.len().max(1) as f64;
        if share < 0.5 * test.share {
            return Ok(Some(ContaminationCheck {
                share,
                points: probed.len(),
                spacing: None,
            }));
        }
        let scores = if probed.len() == sample.len() {
            quick
        } else {
            let all: Vec<usize> = (0..sample.len()).collect();
            scores_at(&cloud, &dist, net, self, &all, cancel)?
        };
        let kept: Vec<[f64; 3]> = sample
            .iter()
            .zip(&scores)
            .filter(|(_, &p)| !outlier(p))
            .map(|(x, _)| *x)
            .collect();
        let share = 1.0 - kept.len() as f64 / sample.len() as f64;
        let spacing = if share >= test.share && kept.len() > SPACING_K {
            let (kept_cloud, _) = whole_cloud(&kept);
            let gaps = par_map(kept.len(), self.threads, |i| {
                spacing_distance(&kept_cloud, i, None).unwrap_or(f64::NAN)
            });
            Some(lower_median(gaps.into_iter()) * fraction.clamp(0.0, 1.0).sqrt()).filter(|s| *s > 0.0)
        } else {
            None
        };
        Ok(Some(ContaminationCheck {
            share,
            points: sample.len(),
            spacing,
        }))
    }

    /// Where `networks` detect outliers, runs [`contamination_check`](Self::contamination_check) on `sample` and
    /// sets [`typical_spacing`](Self::typical_spacing) from it (so that the spacing test runs on a contaminated
    /// cloud, and not on another); the verdict, where the check ran.
    pub fn flag_sparse_if_contaminated(
        &mut self,
        networks: &Networks,
        sample: &[[f64; 3]],
        fraction: f64,
        cancel: &Cancel,
    ) -> Result<Option<ContaminationCheck>> {
        self.typical_spacing = None;
        let Some(net) = networks.outliers else {
            return Ok(None);
        };
        let check = self.contamination_check(net, sample, fraction, cancel)?;
        self.typical_spacing = check.and_then(|c| c.spacing);
        Ok(check)
    }

    /// The radius the outlier pass of `net` cuts its patches at.
    pub fn outlier_patch_radius(&self, net: &Network) -> f64 {
        self.radius * self.outlier_radius.unwrap_or(net.patch_scale())
    }

    /// Does the cloud that `sample` is drawn from read noise-free ([`PassSchedule::noise_free`])? `None` where
    /// the check does not run (no schedule, no passes, or a schedule without the check); otherwise the share of
    /// the sample's points whose key reads below [`NOISE_FREE_KEY`] and whether that is enough to leave the cloud
    /// undenoised. The same sample gives the same verdict whatever the threads.
    pub fn noise_free_check(&self, sample: &[[f64; 3]]) -> Option<NoiseFreeCheck> {
        let schedule = self.schedule.as_ref()?;
        let least = schedule.noise_free?;
        if self.iterations == 0 {
            return None;
        }
        // The run's own neighbourhoods, and the wide fits only where the key reads them, as in the tiles.
        let keys: Vec<f64> = whole_cloud_noise(sample, self, !schedule.density.is_empty())
            .into_iter()
            .map(|e| schedule.key(e, self.radius))
            .filter(|k| !k.is_nan())
            .collect();
        let clean = keys.iter().filter(|&&k| k < NOISE_FREE_KEY).count();
        let share = if keys.is_empty() {
            0.0
        } else {
            clean as f64 / keys.len() as f64
        };
        Some(NoiseFreeCheck {
            share,
            noise_free: share >= least,
        })
    }

    /// Where `networks` denoise, runs [`noise_free_check`](Self::noise_free_check) on `sample` and gives the
    /// cloud no passes when it reads noise-free; the verdict, where the check ran.
    pub fn skip_denoising_if_noise_free(&mut self, networks: &Networks, sample: &[[f64; 3]]) -> Option<NoiseFreeCheck> {
        networks.denoise?;
        let check = self.noise_free_check(sample)?;
        if check.noise_free {
            self.iterations = 0;
        }
        Some(check)
    }

    /// The settings the outlier pass of `net` cuts its patches with.
    fn outlier_pass(&self, net: &Network) -> Settings {
        Settings {
            radius: self.outlier_patch_radius(net),
            ..self.clone()
        }
    }
}

/// The verdict of [`Settings::noise_free_check`] on a cloud.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NoiseFreeCheck {
    /// Share of the points (those with a noise estimate) whose key reads below [`NOISE_FREE_KEY`].
    pub share: f64,
    /// At least [`PassSchedule::noise_free`]: the cloud is left undenoised.
    pub noise_free: bool,
}

/// The spacing test of the outlier stage ([`Settings::spacing`]): in a cloud where the outlier network flags at
/// least `share` of the points (the synthetic outlier sets of the paper's protocol: 22–27 %; real scans: at most
/// 2.6 %, `docs/MODELS.md`), a point the network kept whose [`SPACING_K`]-th nearest kept point lies farther than
/// `factor` times the cloud's typical such distance is an outlier too. It is a radius filter whose radius follows
/// the cloud's own spacing: where outliers crowd a cloud they can also crowd the surface around the ones the
/// network missed, which the isolation test, judging by the spacing around a point, then cannot see.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SpacingTest {
    /// Times the typical spacing beyond which a point is sparse.
    pub factor: f64,
    /// Share of the points the network flags from which a cloud counts as contaminated.
    pub share: f64,
}

impl Default for SpacingTest {
    /// [`SPACING_FACTOR`] from [`CONTAMINATED_SHARE`].
    fn default() -> SpacingTest {
        SpacingTest {
            factor: SPACING_FACTOR,
            share: CONTAMINATED_SHARE,
        }
    }
}

/// Neighbour whose distance the spacing test reads: the 8th.
pub const SPACING_K: usize = 8;

/// The default [`SpacingTest::factor`] (`docs/MODELS.md`: the one of 1.4, 1.5 and 1.6, with the 6th or the 8th
/// neighbour, that gave at least the best radius filter's F1 and F2 on every training outlier set).
pub const SPACING_FACTOR: f64 = 1.5;

/// The default [`SpacingTest::share`]: above the 2.6 % the network flags on any real scan, below the 22 % it
/// flags on any synthetic set with 30 % outliers.
pub const CONTAMINATED_SHARE: f64 = 0.1;

/// Points of the sample that [`Settings::contamination_check`] scores first (drawn by the seed); the rest only
/// where those give at least half the contaminated share.
pub const CONTAMINATION_PROBES: usize = 256;

/// The verdict of [`Settings::contamination_check`] on a cloud.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ContaminationCheck {
    /// Share of the points the outlier network flags, of those it scored.
    pub share: f64,
    /// Points scored: the probes where they settled it, or the whole sample.
    pub points: usize,
    /// The cloud's typical spacing where the share makes it contaminated ([`Settings::typical_spacing`]).
    pub spacing: Option<f64>,
}

/// Key (σ̂ / r) below which a point reads noise-free for [`PassSchedule::noise_free`]: a third of where the
/// calibrated schedule's passes start (0.015). At 0 % noise the training shapes read below it on 62–100 % of
/// their points (13–92 % at a third of their points), at 0.05 % noise on at most 2.3 %, at 0.1–0.25 % on none
/// (`docs/MODELS.md`).
pub const NOISE_FREE_KEY: f64 = 0.005;

/// The calibrated schedule's [`PassSchedule::noise_free`] share: below the 12.6 % that `column` at a third of its
/// points reads at 0 % noise, the least of any noise-free training cloud, and above the 2.3 % the most of any
/// noisy one (0.05 %; `docs/MODELS.md`).
pub const NOISE_FREE_SHARE: f64 = 0.1;

/// How many denoising passes a point gets, and how far each moves it, from the noise estimated around it.
///
/// The estimate σ̂ of a point is the median, over its inflation neighbours j, of the RMS residual of the
/// least-squares quadric height field through j's [`NOISE_NEIGHBOURS`] nearest points (in their covariance
/// frame, n − 6 degrees of freedom: a plane fit would count curvature as noise), on the input positions. Sixteen
/// points span less surface where the sampling is denser, and at heavy noise such a fit absorbs more of the
/// noise, so the same noise reads lower on a dense cloud than on a sparse one. The schedule's
/// [`density`](Self::density) table corrects that: the wide estimate (the same median of fits through all of j's
/// inflation neighbours within [`WIDE_NOISE_RADIUS`] r, a span that does not depend on the sampling) mapped to
/// what a densely sampled surface reads, and σ̂ the lower of the two ([`key`](Self::key)): the wide fit also
/// counts surface detail as noise, which the 16-point one does not. The schedule maps σ̂ / r to a pass count and a step by linear
/// interpolation between its knots (constant beyond the ends). Each pass moves a point by `step` times its
/// inflated displacement; a fractional count ends with a partial pass (1.5 passes: one pass, then half of the
/// second). More and longer passes remove more of heavy noise and roughen light noise (`docs/MODELS.md`), so both
/// follow the noise, and so does the denoiser's patch radius ([`Knot::scale`]): a point whose scale lies between
/// two of the knots' scales gets the blend of the two networks' displacements, weighted linearly.
#[derive(Debug, Clone, PartialEq)]
pub struct PassSchedule {
    /// By increasing σ̂ / r.
    pub knots: Vec<Knot>,
    /// Density correction, `(wide, narrow)` pairs by increasing wide estimate (both in radii): the 16-point
    /// estimate a densely sampled surface gives where the wide one reads `wide`, interpolated linearly (and
    /// extrapolated along the last segment). Empty: σ̂ is the 16-point estimate.
    pub density: Vec<(f64, f64)>,
    /// More of the local jet where the points are sparse; `None`: the knots' weights alone.
    pub sparse_jet: Option<SparseJet>,
    /// Leave a cloud undenoised when at least this share of its points reads noise-free (a key below
    /// [`NOISE_FREE_KEY`]; [`Settings::noise_free_check`]): on such a cloud what reads as noise is detail that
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
#[derive(Debug, Clone, Copy, PartialEq)]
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

/// The two noise estimates of a point ([`PassSchedule`] says how), in file units; `NaN` where too few
/// neighbours were found.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NoiseEstimate {
    /// Through the [`NOISE_NEIGHBOURS`] nearest points.
    pub narrow: f64,
    /// Through the points within [`WIDE_NOISE_RADIUS`] r.
    pub wide: f64,
}

/// One point of a [`PassSchedule`].
#[derive(Debug, Clone, Copy, PartialEq)]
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

/// Points of the local quadric fits behind the noise estimate.
pub const NOISE_NEIGHBOURS: usize = 16;

/// Radius of the wide quadric fits behind the noise estimate's density correction, a fraction of r.
pub const WIDE_NOISE_RADIUS: f64 = 0.4;

/// The fewest points a wide fit needs (fewer: no correction).
const WIDE_NOISE_MIN_POINTS: usize = 20;

/// The calibrated schedule's [`SparseJet`], set on the training shapes at full density and a third of their
/// points (`docs/MODELS.md`, session 13; its upper keys at full, half and a quarter, session 18): whole at a ratio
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
const JET_MAX_POINTS: usize = 128;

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
            noise_free: Some(NOISE_FREE_SHARE),
        }
    }

    /// The weight of the local jet in the final position of a point with noise estimates `e` at radius `r`, and
    /// the jet's points: the knots' at its key ([`jet_at`](Self::jet_at)), raised where the points are sparse
    /// ([`SparseJet`]).
    pub fn jet_for(&self, e: NoiseEstimate, r: f64) -> (f64, usize) {
        self.jet_with_key(e, self.key(e, r), r)
    }

    /// [`jet_for`](Self::jet_for) for a point whose key ([`key`](Self::key)) the caller already has.
    fn jet_with_key(&self, e: NoiseEstimate, key: f64, r: f64) -> (f64, usize) {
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

    /// The patch radii (fractions of the run's radius) the knots name, increasing, without repeats: every
    /// point's [`scale_at`](Self::scale_at) lies between two neighbours of this list.
    pub fn scales(&self) -> Vec<f64> {
        let mut v: Vec<f64> = self
            .knots
            .iter()
            .map(|k| k.scale.clamp(f64::MIN_POSITIVE, 1.0))
            .collect();
        if v.is_empty() {
            v.push(1.0);
        }
        v.sort_by(f64::total_cmp);
        v.dedup();
        v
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

impl Settings {
    /// Sets the passes from a `--iterations` value: `auto` (the calibrated schedule) or a count for every point,
    /// possibly fractional (`1.5`), each pass moving points by `step` times their displacement. `Err` says what
    /// was wrong.
    pub fn set_passes(&mut self, value: &str, step: f64) -> std::result::Result<(), String> {
        let v = value.trim();
        if v.eq_ignore_ascii_case("auto") {
            self.set_schedule(PassSchedule::calibrated());
            return Ok(());
        }
        let n: f64 = v
            .parse()
            .map_err(|_| format!("{value}: expected auto or a number of passes"))?;
        if !(n.is_finite() && (0.0..=100.0).contains(&n)) {
            return Err(format!("{value}: passes must be between 0 and 100"));
        }
        if !(step.is_finite() && step > 0.0) {
            return Err(format!("step {step}: must be positive"));
        }
        self.iterations = n.ceil() as usize;
        self.schedule = (n.fract() != 0.0 || step != 1.0).then(|| PassSchedule::constant(n, step));
        Ok(())
    }

    /// Runs `schedule`, with as many passes as it can give ([`PassSchedule::max`]).
    pub fn set_schedule(&mut self, schedule: PassSchedule) {
        self.iterations = schedule.max();
        self.schedule = Some(schedule);
    }

    /// Final positions from the denoiser alone: no knot blends in the local jet ([`Knot::jet`]).
    pub fn drop_jet(&mut self) {
        if let Some(schedule) = &mut self.schedule {
            for k in &mut schedule.knots {
                k.jet = 0.0;
            }
            schedule.sparse_jet = None;
        }
    }

    /// Cuts the denoiser's patches at `scale` (in (0, 1]) times the radius at every noise level, keeping the
    /// passes and steps (fixed passes become a constant schedule).
    pub fn set_denoise_scale(&mut self, scale: f64) {
        let schedule = self
            .schedule
            .take()
            .unwrap_or_else(|| PassSchedule::constant(self.iterations as f64, 1.0));
        self.schedule = Some(schedule.with_scale(scale));
    }
}

/// How far each stage reads, in radii (see the module doc).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Reach {
    /// Outlier stage (0 when it does not run).
    pub outliers: f64,
    /// One denoising pass, inflation included (0 when none runs).
    pub pass: f64,
    /// Passes.
    pub passes: usize,
}

fn head_reach(head: Head) -> f64 {
    match head {
        Head::Center => 1.0,
        Head::Dense => 2.0,
    }
}

impl Reach {
    /// The reach of `networks` run with settings `s` (its passes and whether the geometric tests run).
    pub fn of(networks: &Networks, s: &Settings) -> Reach {
        let passes = if networks.denoise.is_some() { s.iterations } else { 0 };
        // The isolation and off-surface tests read the network's verdicts up to r out, each of which reads the
        // head's reach.
        let tests = if s.geometric_tests() { 1.0 } else { 0.0 };
        if let Some(a) = &s.airborne {
            return Reach {
                outliers: a.reach(networks, s.radius),
                pass: 0.0,
                passes: 0,
            };
        }
        Reach {
            outliers: networks.outliers.map_or(0.0, |n| head_reach(n.config().head) + tests),
            pass: networks.denoise.map_or(0.0, |n| head_reach(n.config().head) + 1.0),
            passes,
        }
    }

    /// Halo width making core results exact, in file units for patch radius `radius`.
    pub fn halo(&self, radius: f64) -> f64 {
        (self.outliers + self.passes as f64 * self.pass) * radius
    }
}

/// Per-stage seconds and counts of one tile.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TileStats {
    /// Points loaded (core and halo).
    pub points: usize,
    /// Core points.
    pub core: usize,
    /// Patches through the outlier network.
    pub outlier_patches: usize,
    /// Patches through the denoiser (all passes).
    pub denoise_patches: usize,
    /// Seconds cutting patches.
    pub patch_seconds: f64,
    /// Seconds in the outlier network.
    pub outlier_seconds: f64,
    /// Seconds in the denoiser.
    pub denoise_seconds: f64,
    /// Seconds building indices and inflation neighbourhoods, estimating noise, and inflating.
    pub neighbour_seconds: f64,
    /// Denoising passes summed over the core points (fractional passes count their fraction; outliers 0).
    pub core_passes: f64,
    /// Core points the outlier network flags.
    pub flagged_network: usize,
    /// Core points the isolation test adds to the network's.
    pub flagged_isolation: usize,
    /// Core points the off-surface test adds to those two.
    pub flagged_off_surface: usize,
    /// Core points the spacing test adds to those three.
    pub flagged_spacing: usize,
    /// What the airborne rules decided on the core points.
    pub airborne: AirborneCounts,
}

impl TileStats {
    /// Adds `other`'s counts and times.
    pub fn add(&mut self, o: &TileStats) {
        self.points += o.points;
        self.core += o.core;
        self.outlier_patches += o.outlier_patches;
        self.denoise_patches += o.denoise_patches;
        self.patch_seconds += o.patch_seconds;
        self.outlier_seconds += o.outlier_seconds;
        self.denoise_seconds += o.denoise_seconds;
        self.neighbour_seconds += o.neighbour_seconds;
        self.core_passes += o.core_passes;
        self.flagged_network += o.flagged_network;
        self.flagged_isolation += o.flagged_isolation;
        self.flagged_off_surface += o.flagged_off_surface;
        self.flagged_spacing += o.flagged_spacing;
        self.airborne.add(&o.airborne);
    }
}

/// What cleaning decided for each core point.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Cleaned {
    /// New position (the input position for outliers and when nothing moved it).
    pub xyz: Vec<[f64; 3]>,
    /// Outlier probability (`NaN` without an outlier stage).
    pub score: Vec<f32>,
    /// Outlier decision.
    pub outlier: Vec<bool>,
}

/// Points of one tile: the first `core` are its core; `dist[i]` is point i's distance to the core box (0 inside).
pub struct TileInput<'a> {
    /// Original indices.
    pub original: &'a [u64],
    /// Input positions.
    pub xyz: &'a [[f64; 3]],
    /// Distance to the core.
    pub dist: &'a [f64],
    /// Each point's role on an airborne tile ([`crate::airborne::role`], [`Settings::airborne`]); empty: every
    /// point `role::ANY`.
    pub tag: &'a [u8],
    /// Core points come first.
    pub core: usize,
}

/// Cleans a whole in-memory cloud (every point is core), e.g. for the quality benchmark. A cloud that reads
/// noise-free ([`Settings::noise_free_check`] on the whole cloud) is not denoised; one crowded with outliers
/// ([`Settings::contamination_check`]) gets the spacing test.
pub fn clean_cloud(xyz: &[[f64; 3]], networks: &Networks, settings: &Settings) -> Result<(Cleaned, TileStats)> {
    let mut settings = settings.clone();
    settings.skip_denoising_if_noise_free(networks, xyz);
    settings.flag_sparse_if_contaminated(networks, xyz, 1.0, &Cancel::default())?;
    let original: Vec<u64> = (0..xyz.len() as u64).collect();
    let dist = vec![0.0; xyz.len()];
    clean_tile(
        &TileInput {
            original: &original,
            xyz,
            dist: &dist,
            tag: &[],
            core: xyz.len(),
        },
        networks,
        &settings,
        &Cancel::default(),
    )
}

/// The outlier probabilities of the points `which` of a whole cloud, and nothing else: a spot check for networks
/// too slow to score every point (the `paper` preset's centre head needs one patch per point). Each probability is
/// the one [`clean_cloud`] gives that point (the same patches, seeded by the point's index), at the cost of the
/// patches that cover the chosen points only.
///
/// # Panics
/// If an index of `which` is not below `xyz.len()`.
pub fn outlier_scores_at(xyz: &[[f64; 3]], net: &Network, s: &Settings, which: &[usize]) -> Result<Vec<f32>> {
    let (cloud, dist) = whole_cloud(xyz);
    scores_at(&cloud, &dist, net, s, which, &Cancel::default())
}

/// [`outlier_scores_at`] on a whole cloud already indexed ([`whole_cloud`]), stopped by `cancel`.
fn scores_at(
    cloud: &Cloud,
    dist: &[f64],
    net: &Network,
    s: &Settings,
    which: &[usize],
    cancel: &Cancel,
) -> Result<Vec<f32>> {
    let mut need = vec![false; cloud.len()];
    for &i in which {
        need[i] = true;
    }
    let mut stats = TileStats::default();
    let pred = predict(
        net,
        cloud,
        cloud.xyz(),
        dist,
        &need,
        0.0,
        0,
        &s.outlier_pass(net),
        cancel,
        &mut stats,
    )?;
    Ok(which.iter().map(|&i| pred[i]).collect())
}

/// Cleans one tile; returns the results of its core points.
pub fn clean_tile(
    tile: &TileInput,
    networks: &Networks,
    s: &Settings,
    cancel: &Cancel,
) -> Result<(Cleaned, TileStats)> {
    if let Some(a) = &s.airborne {
        return airborne::clean_tile(tile, networks, s, a, cancel);
    }
    let n = tile.xyz.len();
    let r = s.radius;
    let reach = Reach::of(networks, s);
    let eps = 1e-9 * r;
    let mut stats = TileStats {
        points: n,
        core: tile.core,
        ..TileStats::default()
    };
    // Margin (distance to the core) within which the outlier decisions are needed.
    let m1 = reach.passes as f64 * reach.pass * r;
    let mut score = vec![f32::NAN; n];
    let mut outlier = vec![false; n];
    if let Some(net) = networks.outliers {
        let t = Instant::now();
        let cloud = Cloud::new(tile.xyz.to_vec(), tile.original.to_vec());
        stats.neighbour_seconds += t.elapsed().as_secs_f64();
        // The geometric tests of a point within m1 read the network's verdicts up to r further out.
        let m_net = m1 + if s.geometric_tests() { r } else { 0.0 };
        let need: Vec<bool> = tile.dist.iter().map(|&d| d <= m_net + eps).collect();
        let pred = predict(
            net,
            &cloud,
            tile.xyz,
            tile.dist,
            &need,
            m_net,
            0,
            &s.outlier_pass(net),
            cancel,
            &mut stats,
        )?;
        for i in 0..n {
            if need[i] {
                score[i] = pred[i];
                outlier[i] = pred[i] > s.threshold;
            }
        }
        stats.flagged_network = outlier[..tile.core].iter().filter(|&&f| f).count();
        if s.geometric_tests() {
            let t = Instant::now();
            // Among the points the network kept: the outliers it found no longer crowd the ones it missed.
            let kept: Vec<usize> = (0..n).filter(|&i| need[i] && !outlier[i]).collect();
            let sub = Cloud::new(
                kept.iter().map(|&i| tile.xyz[i]).collect(),
                kept.iter().map(|&i| tile.original[i]).collect(),
            );
            let sub_dist: Vec<f64> = kept.iter().map(|&i| tile.dist[i]).collect();
            let none = || vec![false; kept.len()];
            let isolated = s
                .isolation
                .map_or_else(none, |f| isolation(&sub, &sub_dist, m1 + eps, r, f, s.threads));
            let off = s
                .off_surface
                .map_or_else(none, |f| off_surface(&sub, &sub_dist, m1 + eps, r, f, s.threads));
            let sparse = s
                .sparse_limit()
                .map_or_else(none, |limit| sparse(&sub, &sub_dist, m1 + eps, r, limit, s.threads));
            for (k, &i) in kept.iter().enumerate() {
                outlier[i] |= isolated[k] || off[k] || sparse[k];
                if i < tile.core {
                    stats.flagged_isolation += isolated[k] as usize;
                    stats.flagged_off_surface += (off[k] && !isolated[k]) as usize;
                    stats.flagged_spacing += (sparse[k] && !isolated[k] && !off[k]) as usize;
                }
            }
            stats.neighbour_seconds += t.elapsed().as_secs_f64();
        }
    }
    let mut pos = tile.xyz[..tile.core].to_vec();
    if let (Some(net), true) = (networks.denoise, reach.passes > 0) {
        let members: Vec<usize> = (0..n).filter(|&i| !outlier[i] && tile.dist[i] <= m1 + eps).collect();
        let sub_xyz: Vec<[f64; 3]> = members.iter().map(|&i| tile.xyz[i]).collect();
        let sub_orig: Vec<u64> = members.iter().map(|&i| tile.original[i]).collect();
        let sub_dist: Vec<f64> = members.iter().map(|&i| tile.dist[i]).collect();
        let t = Instant::now();
        let cloud = Cloud::new(sub_xyz.clone(), sub_orig);
        let knn_margin = (reach.passes - 1) as f64 * reach.pass * r;
        // The noise estimate of a point that moves reads the lists of its neighbours, up to r further out.
        let list_margin = knn_margin + if s.schedule.is_some() { r } else { 0.0 };
        let neighbours = inflation_neighbours(&cloud, &sub_dist, list_margin + eps, s);
        // Each point's passes, step and patch scale; the scale as weights over the schedule's distinct scales
        // (a point between two of them blends the displacements of both).
        let scales = s.schedule.as_ref().map_or_else(|| vec![1.0], PassSchedule::scales);
        let m = members.len();
        let mut jets = vec![(0.0, JET_NEIGHBOURS); m];
        let (passes, steps, weights): (Vec<f64>, Vec<f64>, Vec<(usize, f64)>) = match &s.schedule {
            None => (vec![reach.passes as f64; m], vec![1.0; m], vec![(0, 1.0); m]),
            Some(schedule) => {
                let (fit_margin, margin) = (list_margin + eps, knn_margin + eps);
                let wide = !schedule.density.is_empty();
                let noise = noise_estimates(&cloud, &neighbours, &sub_dist, fit_margin, margin, wide, s);
                let mut passes = Vec::with_capacity(m);
                let mut steps = Vec::with_capacity(m);
                let mut weights = Vec::with_capacity(m);
                for (j, &e) in noise.iter().enumerate() {
                    let v = schedule.key(e, r);
                    jets[j] = schedule.jet_with_key(e, v, r);
                    let (p, step) = schedule.at(v);
                    passes.push(p.min(reach.passes as f64));
                    steps.push(step);
                    weights.push(scale_weights(&scales, schedule.scale_at(v)));
                }
                (passes, steps, weights)
            }
        };
        // Weight of scale index `k` for point `i`.
        let weight = |i: usize, k: usize| -> f64 {
            let (lo, w) = weights[i];
            if k == lo {
                w
            } else if k == lo + 1 {
                1.0 - w
            } else {
                0.0
            }
        };
        stats.neighbour_seconds += t.elapsed().as_secs_f64();
        let mut cur = sub_xyz;
        for pass in 1..=reach.passes {
            cancel.check()?;
            let m_out = (reach.passes - pass) as f64 * reach.pass * r;
            let done = (pass - 1) as f64;
            let moving: Vec<bool> = (0..cur.len())
                .map(|i| sub_dist[i] <= m_out + eps && passes[i] > done)
                .collect();
            if !moving.contains(&true) {
                break;
            }
            // Displacements of the moving points, in file units, each scale's inflated displacement weighted.
            let mut shift = vec![[0f64; 3]; cur.len()];
            for (k, &scale) in scales.iter().enumerate() {
                let uses = |i: usize| moving[i] && weight(i, k) > 0.0;
                if !(0..cur.len()).any(uses) {
                    continue;
                }
                // The displacements this scale needs: those of its moving points' inflation neighbours
                // (themselves included); without a schedule, everything within r of the points that move.
                let need: Vec<bool> = if s.schedule.is_some() {
                    let mut need = vec![false; cur.len()];
                    for i in (0..cur.len()).filter(|&i| uses(i)) {
                        need[i] = true;
                        for &j in neighbours.of(i) {
                            need[j as usize] = true;
                        }
                    }
                    need
                } else {
                    sub_dist.iter().map(|&d| d <= m_out + r + eps).collect()
                };
                let at_scale = Settings {
                    radius: r * scale,
                    ..s.clone()
                };
                let d = predict(
                    net,
                    &cloud,
                    &cur,
                    &sub_dist,
                    &need,
                    m_out + r,
                    pass as u64,
                    &at_scale,
                    cancel,
                    &mut stats,
                )?;
                let t = Instant::now();
                for i in (0..cur.len()).filter(|&i| uses(i)) {
                    let list = neighbours.of(i);
                    let mut mean = [0f64; 3];
                    for &j in list {
                        for k in 0..3 {
                            mean[k] += d[j as usize * 3 + k] as f64;
                        }
                    }
                    let inv = 1.0 / list.len().max(1) as f64;
                    let w = weight(i, k) * r * scale;
                    for k in 0..3 {
                        shift[i][k] += (d[i * 3 + k] as f64 - mean[k] * inv) * w;
                    }
                }
                stats.neighbour_seconds += t.elapsed().as_secs_f64();
            }
            // In place: a point's new position reads only the displacements, never another point's position.
            for i in (0..cur.len()).filter(|&i| moving[i]) {
                let step = (passes[i] - done).min(1.0) * steps[i];
                for k in 0..3 {
                    cur[i][k] += shift[i][k] * step;
                }
            }
        }
        // The local jet of the input positions around each core point that blends one in, within r: exact in
        // any tile.
        let t = Instant::now();
        let xyz = cloud.xyz();
        let jet = par_map(m, s.threads, |j| {
            let (w, points) = jets[j];
            (w > 0.0 && members[j] < tile.core).then(|| {
                let list = neighbours.of(j);
                let near = &list[..list.len().min(points)];
                HeightField::<JET_MAX_POINTS>::fit(near.iter().map(|&m| xyz[m as usize])).project(xyz[j])
            })
        });
        stats.neighbour_seconds += t.elapsed().as_secs_f64();
        for (j, &i) in members.iter().enumerate() {
            if i < tile.core {
                stats.core_passes += passes[j];
                let w = jets[j].0;
                pos[i] = match jet[j] {
                    Some(p) => [0, 1, 2].map(|k| (1.0 - w) * cur[j][k] + w * p[k]),
                    None => cur[j],
                };
            }
        }
    }
    score.truncate(tile.core);
    outlier.truncate(tile.core);
    Ok((
        Cleaned {
            xyz: pos,
            score,
            outlier,
        },
        stats,
    ))
}

/// Inflation neighbourhoods (cloud positions) of the points within `margin` of the core, kept in the blocks the
/// threads built them in (no copy into one list: at k = 100 they are the largest thing a tile holds).
struct Lists {
    block: usize,
    parts: Vec<Part>,
}

struct Part {
    /// `len + 1` offsets into `items`.
    offsets: Vec<usize>,
    items: Vec<u32>,
}

impl Lists {
    fn of(&self, i: usize) -> &[u32] {
        let part = &self.parts[i / self.block];
        let j = i % self.block;
        &part.items[part.offsets[j]..part.offsets[j + 1]]
    }
}

fn inflation_neighbours(cloud: &Cloud, dist: &[f64], margin: f64, s: &Settings) -> Lists {
    let n = cloud.len();
    let threads = s.threads.clamp(1, n.max(1));
    let block = n.div_ceil(threads).max(1);
    let parts: Vec<Part> = std::thread::scope(|scope| {
        let handles: Vec<_> = (0..n)
            .step_by(block)
            .map(|start| {
                scope.spawn(move || {
                    let end = (start + block).min(n);
                    let mut offsets = Vec::with_capacity(end - start + 1);
                    offsets.push(0);
                    let needed = (start..end).filter(|&i| dist[i] <= margin).count();
                    let mut items = Vec::with_capacity(needed * s.inflation_k);
                    let mut scratch = Vec::new();
                    let mut near: Vec<Near> = Vec::new();
                    for i in start..end {
                        if dist[i] <= margin {
                            cloud.knn(&cloud.xyz()[i], s.inflation_k, Some(s.radius), &mut scratch, &mut near);
                            items.extend(near.iter().map(|m| m.index));
                        }
                        offsets.push(items.len());
                    }
                    Part { offsets, items }
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join().expect("no panic")).collect()
    });
    Lists { block, parts }
}

/// The noise estimates of every point of a whole cloud at patch radius `radius` (file units, `NaN` where a point
/// has too few neighbours within `radius`), as the [`PassSchedule`] reads them ([`PassSchedule::key`]); their
/// medians over a cloud are what the schedule's calibration (`pointclean bench passes`) records.
pub fn noise_estimate(xyz: &[[f64; 3]], radius: f64, threads: usize) -> Vec<NoiseEstimate> {
    let mut s = Settings::new(radius);
    s.threads = threads;
    whole_cloud_noise(xyz, &s, true)
}

/// The noise estimates of every point of a whole cloud under `s` (its radius, inflation neighbours and threads),
/// the wide one only where `with_wide`.
fn whole_cloud_noise(xyz: &[[f64; 3]], s: &Settings, with_wide: bool) -> Vec<NoiseEstimate> {
    let (cloud, dist) = whole_cloud(xyz);
    let lists = inflation_neighbours(&cloud, &dist, 0.0, s);
    noise_estimates(&cloud, &lists, &dist, 0.0, 0.0, with_wide, s)
}

/// Noise estimates (file units; `NaN` where a point has too few neighbours) of the points within `margin` of
/// the core, from the quadric fits of the points within `fit_margin` ([`PassSchedule`] says how); the wide one
/// only where `with_wide` (a schedule without a density table never reads it: `NaN` otherwise).
fn noise_estimates(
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
                HeightField::<JET_MAX_POINTS>::fit(list[..within].iter().map(|&m| xyz[m as usize])).residual()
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
fn lower_median(values: impl Iterator<Item = f64>) -> f64 {
    let mut v: Vec<f64> = values.filter(|v| !v.is_nan()).collect();
    if v.is_empty() {
        return f64::NAN;
    }
    let mid = (v.len() - 1) / 2;
    *v.select_nth_unstable_by(mid, f64::total_cmp).1
}

/// RMS residual of the least-squares height field through `points` ([`HeightField`]), with n − 6 degrees of
/// freedom: noise, without the curvature a plane fit would also count. Falls back to the plane's RMS residual
/// when the fit is singular or the points too few.
fn quadric_residual(points: impl Iterator<Item = [f64; 3]> + Clone) -> f64 {
    HeightField::<NOISE_NEIGHBOURS>::fit(points).residual()
}

/// The least-squares height field w = a u² + b uv + c v² + d u + e v + f through up to `N` points, in the frame
/// of their covariance (u, v along the two largest eigenvectors, w along the smallest): a local jet of degree 2.
struct HeightField<const N: usize> {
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

impl<const N: usize> HeightField<N> {
    fn fit(points: impl Iterator<Item = [f64; 3]> + Clone) -> Self {
        let (cov, centre) = covariance(points.clone());
        let (values, frame) = sym_eigen3(cov);
        let mut f = HeightField {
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

    fn to_local(&self, p: [f64; 3]) -> [f64; 3] {
        let d = [p[0] - self.centre[0], p[1] - self.centre[1], p[2] - self.centre[2]];
        let along = |v: &[f64; 3]| d[0] * v[0] + d[1] * v[1] + d[2] * v[2];
        [along(&self.frame[2]), along(&self.frame[1]), along(&self.frame[0])]
    }

    /// The fitted height at `p`'s (u, v) (0, the plane, without a fit).
    fn height(&self, p: &[f64; 3]) -> f64 {
        self.coef.map_or(0.0, |x| {
            let f = Self::basis(p);
            (0..6).map(|i| f[i] * x[i]).sum()
        })
    }

    fn residual(&self) -> f64 {
        if self.coef.is_none() {
            return self.plane;
        }
        let local = &self.local[..self.len];
        let ssr: f64 = local.iter().map(|p| (p[2] - self.height(p)).powi(2)).sum();
        (ssr / (local.len() - 6) as f64).sqrt()
    }

    /// `p`'s distance from the fitted surface along the normal; `None` without a fit.
    fn offset(&self, p: [f64; 3]) -> Option<f64> {
        self.coef?;
        let l = self.to_local(p);
        Some((l[2] - self.height(&l)).abs())
    }

    /// `p` moved along the normal onto the fitted surface.
    fn project(&self, p: [f64; 3]) -> [f64; 3] {
        let l = self.to_local(p);
        let t = self.height(&l) - l[2];
        [0, 1, 2].map(|k| p[k] + t * self.frame[0][k])
    }
}

/// Neighbour whose distance measures a point's isolation: the 4th (a radius filter that asks for 4
/// neighbours, the best classic setting on the paper's outlier sets, flags the same points at the right radius).
pub const ISOLATION_K: usize = 4;

/// Points around a point whose isolation distances give the typical one (their median).
pub const ISOLATION_REFERENCE: usize = 32;

/// The default [`Settings::coverage`]: 8 denoiser patches per point and pass, 1–3 % less error than 4 on every
/// training shape for about a fifth more denoising time (`docs/MODELS.md`, sessions 8, 14 and 18).
pub const COVERAGE: f64 = 8.0;

/// The default [`Settings::centre_weight`]: a dense denoiser prediction weighs `1 − 0.99·ρ²` in a point's mean
/// (`docs/MODELS.md`, Session 16).
pub const CENTRE_WEIGHT: f64 = 1.0;

/// The default [`Settings::isolation`] factor (`docs/MODELS.md`).
pub const ISOLATION_FACTOR: f64 = 3.0;

/// Which points of a whole cloud are isolated at patch radius `radius`: see [`Settings::isolation`]. A run tests
/// the points its network kept, so its flags are the network's plus this function's on those points.
pub fn isolated_points(xyz: &[[f64; 3]], radius: f64, factor: f64, threads: usize) -> Vec<bool> {
    let (cloud, dist) = whole_cloud(xyz);
    isolation(&cloud, &dist, 0.0, radius, factor, threads)
}

/// A bare point list as a cloud (original index = position) and its distances to the core (every point is core):
/// what the whole-cloud entry points (noise estimate, spot scores, geometric tests) run on.
fn whole_cloud(xyz: &[[f64; 3]]) -> (Cloud, Vec<f64>) {
    (
        Cloud::new(xyz.to_vec(), (0..xyz.len() as u64).collect()),
        vec![0.0; xyz.len()],
    )
}

/// The distance of the [`ISOLATION_K`]-th nearest other point in `near` (a k-NN list that starts with the point
/// itself), `cap` when the list is shorter.
fn isolation_distance(near: &[Near], cap: f64) -> f64 {
    if near.len() > ISOLATION_K {
        near[ISOLATION_K].dist
    } else {
        cap
    }
}

/// The isolation test of the points within `margin` of the core (false elsewhere), on the cloud's positions.
///
/// A point's isolation distance is that of its [`ISOLATION_K`]-th nearest other point, capped at r/2; the
/// typical distance around it is the median of the isolation distances of its [`ISOLATION_REFERENCE`] nearest
/// points within r/2 (itself included). It is isolated when its own is more than `factor` times the typical one:
/// a radius filter whose radius follows the local density, so that it means the same on a dense shape and a
/// sparse LIDAR tile, and that leaves alone a sparse region whose points are all as far apart (they are the
/// network's to judge), and points among duplicates (a typical distance of 0). It reads r from a point, within
/// any head's outlier reach.
fn isolation(cloud: &Cloud, dist: &[f64], margin: f64, r: f64, factor: f64, threads: usize) -> Vec<bool> {
    let cap = 0.5 * r;
    let gap = par_map(dist.len(), threads, |j| {
        if dist[j] > margin + cap {
            return f64::NAN;
        }
        let (mut scratch, mut near) = (Vec::new(), Vec::new());
        cloud.knn(&cloud.xyz()[j], ISOLATION_K + 1, Some(cap), &mut scratch, &mut near);
        isolation_distance(&near, cap)
    });
    par_map(dist.len(), threads, |i| {
        if dist[i] > margin {
            return false;
        }
        let (mut scratch, mut near) = (Vec::new(), Vec::new());
        cloud.knn(&cloud.xyz()[i], ISOLATION_REFERENCE, Some(cap), &mut scratch, &mut near);
        let typical = lower_median(near.iter().map(|m| gap[m.index as usize]));
        // Where most neighbours are duplicates the typical distance is 0 and says nothing: no verdict.
        typical > 0.0 && gap[i] > factor * typical
    })
}

/// `probes` distinct indices below `n` drawn by `seed`, increasing (all of them when `probes` ≥ `n`).
fn probe_points(n: usize, probes: usize, seed: u64) -> Vec<usize> {
    if probes >= n {
        return (0..n).collect();
    }
    let mut rng = SplitMix64::new(seed ^ 0xC0_47A3);
    let mut chosen = std::collections::BTreeSet::new();
    while chosen.len() < probes {
        chosen.insert(rng.below(n as u64) as usize);
    }
    chosen.into_iter().collect()
}

/// The spacing test of the points within `margin` of the core (false elsewhere), on the cloud's positions: a point
/// whose [`SPACING_K`]-th nearest other point lies farther than `limit` ([`Settings::sparse_limit`]), or that has
/// fewer than [`SPACING_K`] others within r/2, where `limit` is below r/2. It reads r/2 from a point.
fn sparse(cloud: &Cloud, dist: &[f64], margin: f64, r: f64, limit: f64, threads: usize) -> Vec<bool> {
    let cap = 0.5 * r;
    par_map(dist.len(), threads, |i| {
        if dist[i] > margin {
            return false;
        }
        spacing_distance(cloud, i, Some(cap)).unwrap_or(cap) > limit
    })
}

/// The distance from point `i` of `cloud` to its [`SPACING_K`]-th nearest other point (within `cap`, if given);
/// `None` where it has fewer others (within `cap`).
fn spacing_distance(cloud: &Cloud, i: usize, cap: Option<f64>) -> Option<f64> {
    let (mut scratch, mut near) = (Vec::new(), Vec::new());
    cloud.knn(&cloud.xyz()[i], SPACING_K + 1, cap, &mut scratch, &mut near);
    near.get(SPACING_K).map(|m| m.dist)
}

/// Points whose local jet decides the off-surface test, and around a point whose offsets give the typical one.
pub const SURFACE_NEIGHBOURS: usize = 64;

/// The default [`Settings::off_surface`] factor (`docs/MODELS.md`).
pub const SURFACE_FACTOR: f64 = 24.0;

/// Which points of a whole cloud lie off its surface at patch radius `radius`: see [`Settings::off_surface`]. A
/// run tests the points its network kept, so its flags are the network's plus this function's on those points.
pub fn off_surface_points(xyz: &[[f64; 3]], radius: f64, factor: f64, threads: usize) -> Vec<bool> {
    let (cloud, dist) = whole_cloud(xyz);
    off_surface(&cloud, &dist, 0.0, radius, factor, threads)
}

/// The off-surface test of the points within `margin` of the core (false elsewhere), on the cloud's positions.
///
/// A point's offset is its distance from the degree-2 jet ([`HeightField`]) through its [`SURFACE_NEIGHBOURS`]
/// nearest other points within r/2; its spacing is the distance of its [`ISOLATION_K`]-th nearest. Around a point
/// the typical offset and spacing are their medians over its [`SURFACE_NEIGHBOURS`] nearest points within r/2
/// (itself included). It lies off the surface when its offset is more than `factor` times the typical one (the
/// noise of the surface, whatever its level) and more than the typical spacing (on a noise-free surface, whose
/// typical offset is about 0, a point less than a spacing off it is left alone; one less than half its own
/// spacing off it is not looked at further, which saves nearly every point the medians). A point with fewer than 10
/// others within r/2 has no jet and gets no verdict (it is the isolation test's and the network's to judge), nor
/// does one among duplicates (a typical spacing of 0). It reads r from a point, as the isolation test does.
fn off_surface(cloud: &Cloud, dist: &[f64], margin: f64, r: f64, factor: f64, threads: usize) -> Vec<bool> {
    let cap = 0.5 * r;
    let xyz = cloud.xyz();
    let local = par_map(dist.len(), threads, |j| {
        if dist[j] > margin + cap {
            return (f64::NAN, f64::NAN);
        }
        let (mut scratch, mut near) = (Vec::new(), Vec::new());
        cloud.knn(&xyz[j], SURFACE_NEIGHBOURS + 1, Some(cap), &mut scratch, &mut near);
        let spacing = isolation_distance(&near, cap);
        let others = near
            .iter()
            .filter(|m| m.index as usize != j)
            .take(SURFACE_NEIGHBOURS)
            .map(|m| xyz[m.index as usize]);
        let offset = HeightField::<SURFACE_NEIGHBOURS>::fit(others).offset(xyz[j]);
        (offset.unwrap_or(f64::NAN), spacing)
    });
    par_map(dist.len(), threads, |i| {
        let (offset, own) = local[i];
        // A point h ≥ a spacing s off the surface has its 4th neighbour about √(h² + s²) away, so its offset is
        // over half its own spacing: the rest, nearly every point, need no neighbours' medians.
        if dist[i] > margin || offset.is_nan() || offset <= 0.5 * own {
            return false;
        }
        let (mut scratch, mut near) = (Vec::new(), Vec::new());
        cloud.knn(&xyz[i], SURFACE_NEIGHBOURS, Some(cap), &mut scratch, &mut near);
        let typical = lower_median(near.iter().map(|m| local[m.index as usize].0));
        let spacing = lower_median(near.iter().map(|m| local[m.index as usize].1));
        spacing > 0.0 && offset > spacing && offset > factor * typical
    })
}

/// `f(i)` for `i` in `0..n`, on up to `threads` scoped threads in contiguous blocks.
pub(crate) fn par_map<T: Send>(n: usize, threads: usize, f: impl Fn(usize) -> T + Sync) -> Vec<T> {
    let block = n.div_ceil(threads.clamp(1, n.max(1))).max(1);
    let f = &f;
    std::thread::scope(|scope| {
        let handles: Vec<_> = (0..n)
            .step_by(block)
            .map(|start| scope.spawn(move || (start..(start + block).min(n)).map(f).collect::<Vec<T>>()))
            .collect();
        handles.into_iter().flat_map(|h| h.join().expect("no panic")).collect()
    })
}

/// A patch scale as `(index, weight)` over the increasing `scales`: `weight` on `scales[index]`, the rest on
/// `scales[index + 1]` (linear between the two around it, all on an end past it).
fn scale_weights(scales: &[f64], scale: f64) -> (usize, f64) {
    let last = scales.len() - 1;
    if scale <= scales[0] {
        return (0, 1.0);
    }
    for lo in 0..last {
        let (a, b) = (scales[lo], scales[lo + 1]);
        if scale <= b {
            return (lo, (b - scale) / (b - a));
        }
    }
    (last, 1.0)
}

/// The weight of a dense prediction at `q` (patch coordinates: offset from the centre over the patch radius) in
/// a point's mean over its patches: `(1 − 0.99·ρ²)^power`, ρ = |q| capped at 1 (a member's current position can
/// have drifted past the ball its membership was drawn in); exactly 1 for `power` 0, 0.01^power at the rim.
fn centre_weight(q: &[f32], power: f64) -> f64 {
    if power == 0.0 {
        return 1.0;
    }
    let rho2 = q.iter().map(|&x| f64::from(x) * f64::from(x)).sum::<f64>().min(1.0);
    let w = 1.0 - 0.99 * rho2;
    if power == 1.0 {
        w
    } else {
        w.powf(power)
    }
}

/// Is the point with original index `original` a patch centre of `pass` (probability `fraction`)?
fn is_center(seed: u64, pass: u64, original: u64, fraction: f64) -> bool {
    let mut rng =
        SplitMix64::new(seed ^ pass.wrapping_mul(0xA24B_AED4_963E_E407) ^ original.wrapping_mul(0x9FB2_1C65_1E98_DF25));
    rng.uniform() < fraction
}

/// One network over the cloud: returns `outputs` values per cloud point, meaningful where `need`.
///
/// Patch members are found on the cloud's (input) positions, their coordinates read from `cur`.
#[allow(clippy::too_many_arguments)]
fn predict(
    net: &Network,
    cloud: &Cloud,
    cur: &[[f64; 3]],
    dist: &[f64],
    need: &[bool],
    margin: f64,
    pass: u64,
    s: &Settings,
    cancel: &Cancel,
    stats: &mut TileStats,
) -> Result<Vec<f32>> {
    let n = cloud.len();
    let config = net.config();
    let outs = config.outputs();
    let np = config.points;
    let r = s.radius;
    let eps = 1e-9 * r;
    let original = cloud.original();
    let options = PatchOptions {
        points: np,
        shape: PatchShape::Ball { radius: r },
        seed: s.seed ^ pass.wrapping_mul(0x6A09_E667_F3BC_C909),
    };
    let by_original = |mut v: Vec<u32>| {
        v.sort_unstable_by_key(|&i| original[i as usize]);
        v
    };
    // Per point: the weighted sum of its predictions and the sum of their weights.
    let mut sum = vec![0f64; n * outs];
    let mut weight = vec![0f64; n];
    let mut batch = PatchBatch::default();
    // Dense heads: patches per point, and the power of the centre weight (the denoiser's alone).
    let (coverage, power) = match net.stage() {
        pointclean_model::Stage::Outliers => (s.outlier_coverage, 0.0),
        pointclean_model::Stage::Denoise => (s.coverage, s.centre_weight),
    };
    let run = |centers: &[u32],
               own: bool,
               sum: &mut [f64],
               weight: &mut [f64],
               stats: &mut TileStats,
               batch: &mut PatchBatch|
     -> Result<()> {
        for chunk in centers.chunks(net.batch()) {
            cancel.check()?;
            let t = Instant::now();
            cloud.patches(chunk, &options, s.threads, batch);
            for (p, &c) in chunk.iter().enumerate() {
                let rows = &mut batch.members[p * np..(p + 1) * np];
                if own && !rows.contains(&c) {
                    // A point's own patch always holds it (the subsample may have drawn it out).
                    rows[np - 1] = c;
                    batch.counts[p] = batch.counts[p].max(np as u32);
                }
                let cc = cur[c as usize];
                for row in 0..np {
                    let m = batch.members[p * np + row];
                    let o = (p * np + row) * 3;
                    if m == PADDING {
                        batch.xyz[o..o + 3].fill(0.0);
                        continue;
                    }
                    let q = cur[m as usize];
                    for k in 0..3 {
                        batch.xyz[o + k] = ((q[k] - cc[k]) / r) as f32;
                    }
                }
            }
            // A dense patch holding no point whose prediction is needed is not worth a forward pass: compact
            // the batch to the patches that are (the others' rows would be thrown away).
            let rows = net.rows();
            let mut kept = Vec::with_capacity(chunk.len());
            for p in 0..chunk.len() {
                let members = &batch.members[p * np..(p + 1) * np];
                if own || rows == 1 || members.iter().any(|&m| m != PADDING && need[m as usize]) {
                    let q = kept.len();
                    if q != p {
                        batch.members.copy_within(p * np..(p + 1) * np, q * np);
                        batch.xyz.copy_within(p * np * 3..(p + 1) * np * 3, q * np * 3);
                    }
                    kept.push(chunk[p]);
                }
            }
            stats.patch_seconds += t.elapsed().as_secs_f64();
            if kept.is_empty() {
                continue;
            }
            let t = Instant::now();
            let y = net.predict(&batch.xyz[..kept.len() * np * 3], kept.len(), s.threads);
            let secs = t.elapsed().as_secs_f64();
            if net.stage() == pointclean_model::Stage::Outliers {
                stats.outlier_seconds += secs;
                stats.outlier_patches += kept.len();
            } else {
                stats.denoise_seconds += secs;
                stats.denoise_patches += kept.len();
            }
            for (p, &c) in kept.iter().enumerate() {
                if rows == 1 || own {
                    let row = if rows == 1 {
                        0
                    } else {
                        batch.members[p * np..(p + 1) * np]
                            .iter()
                            .position(|&m| m == c)
                            .expect("own patch holds its centre")
                    };
                    let v = &y[(p * rows + row) * outs..(p * rows + row + 1) * outs];
                    let ci = c as usize;
                    for k in 0..outs {
                        sum[ci * outs + k] += v[k] as f64;
                    }
                    weight[ci] += 1.0;
                    continue;
                }
                for row in 0..np {
                    let m = batch.members[p * np + row];
                    if m == PADDING || !need[m as usize] {
                        continue;
                    }
                    let v = &y[(p * rows + row) * outs..(p * rows + row + 1) * outs];
                    let w = centre_weight(&batch.xyz[(p * np + row) * 3..(p * np + row + 1) * 3], power);
                    let mi = m as usize;
                    for k in 0..outs {
                        sum[mi * outs + k] += w * v[k] as f64;
                    }
                    weight[mi] += w;
                }
            }
        }
        Ok(())
    };
    match config.head {
        Head::Center => {
            let centers = by_original((0..n as u32).filter(|&i| need[i as usize]).collect());
            run(&centers, false, &mut sum, &mut weight, stats, &mut batch)?;
        }
        Head::Dense => {
            let fraction = (coverage / np as f64).min(1.0);
            let centers = by_original(
                (0..n as u32)
                    .filter(|&i| {
                        dist[i as usize] <= margin + r + eps && is_center(s.seed, pass, original[i as usize], fraction)
                    })
                    .collect(),
            );
            run(&centers, false, &mut sum, &mut weight, stats, &mut batch)?;
            let lonely = by_original(
                (0..n as u32)
                    .filter(|&i| need[i as usize] && weight[i as usize] == 0.0)
                    .collect(),
            );
            run(&lonely, true, &mut sum, &mut weight, stats, &mut batch)?;
        }
    }
    let mut out = vec![f32::NAN; n * outs];
    for i in 0..n {
        if need[i] {
            if weight[i] == 0.0 {
                return Err(Error::Internal(format!("point {} got no prediction", original[i])));
            }
            for k in 0..outs {
                out[i * outs + k] = (sum[i * outs + k] / weight[i]) as f32;
            }
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::centre_weight;

    #[test]
    fn centre_weights_fall_from_the_centre_to_the_rim_and_power_0_is_the_plain_mean() {
        for q in [[0.0f32, 0.0, 0.0], [0.3, -0.2, 0.1], [1.0, 0.0, 0.0], [0.9, 0.9, 0.9]] {
            assert_eq!(centre_weight(&q, 0.0), 1.0, "{q:?}");
        }
        assert_eq!(centre_weight(&[0.0, 0.0, 0.0], 1.0), 1.0);
        assert!((centre_weight(&[0.0, 0.6, 0.8], 1.0) - 0.01).abs() < 1e-6, "the rim");
        assert!((centre_weight(&[0.5, 0.0, 0.0], 2.0) - (1.0 - 0.99 * 0.25f64).powi(2)).abs() < 1e-12);
        // Past the rim (a member that drifted out of its ball): the rim's weight, never 0 or negative.
        assert_eq!(
            centre_weight(&[2.0, 0.0, 0.0], 1.0),
            centre_weight(&[1.0, 0.0, 0.0], 1.0)
        );
        let mut last = f64::INFINITY;
        for i in 0..=20 {
            let w = centre_weight(&[i as f32 / 20.0, 0.0, 0.0], 1.0);
            assert!(w > 0.0 && w < last, "{i}: {w}");
            last = w;
        }
    }
}
