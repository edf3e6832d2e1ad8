//! The per-point parameters of a run ([`Settings`]) and the networks it uses ([`Networks`]): their defaults and
//! how the CLI's options set them.

use std::borrow::Cow;

use crate::airborne::Airborne;
use crate::network::{Network, OUTLIER_STN_POINTS};
use crate::outlier_tests::{SpacingTest, CONTAMINATED_SHARE, ISOLATION_FACTOR, NOISE_BAND_FACTOR, SURFACE_FACTOR};
use crate::predict::{CENTRE_WEIGHT, COVERAGE};
use crate::schedule::PassSchedule;

/// The networks a run uses.
#[derive(Clone, Copy)]
pub struct Networks<'a> {
    /// The outlier classifier, when outliers are detected.
    pub outliers: Option<&'a Network>,
    /// The denoiser, when points are denoised.
    pub denoise: Option<&'a Network>,
}

/// The per-point parameters of a run.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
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
    /// Rows of each patch the outlier network's input transform reads in the outlier pass
    /// ([`Config::stn_points`](pointclean_model::Config::stn_points)): [`OUTLIER_STN_POINTS`] by default; `None`
    /// (and in a plan written before it existed): the model's own. The contamination check reads the model's own
    /// whatever this says: its share was calibrated so.
    #[serde(default)]
    pub outlier_stn_points: Option<usize>,
    /// The outlier pass's patch radius, as a fraction of `radius` (its patches can see finer detail than the
    /// denoiser's: an outlier a few spacings off the surface stands out in a small ball, `docs/MODELS.md`);
    /// `None`: the fraction the outlier network was trained at ([`Network::patch_scale`]).
    pub outlier_radius: Option<f64>,
    /// Also flag a point as an outlier when it is isolated among the points the network kept: its
    /// [`ISOLATION_K`](crate::ISOLATION_K)-th nearest neighbour lies more than this many times farther than is typical around it
    /// ([`isolated_points`](crate::isolated_points)); `None`: the network alone.
    pub isolation: Option<f64>,
    /// Also flag a point as an outlier when it lies off the surface of the points the network kept: farther from
    /// the local jet through its [`SURFACE_NEIGHBOURS`](crate::SURFACE_NEIGHBOURS) nearest others than this many times the median of that
    /// distance around it, and farther than the typical spacing ([`off_surface_points`](crate::off_surface_points)); `None`: not run.
    pub off_surface: Option<f64>,
    /// In a cloud the outlier network finds crowded with outliers, also flag the points it kept that are sparser
    /// than the cloud's typical spacing ([`SpacingTest`], [`Settings::contamination_check`]); `None`: never.
    pub spacing: Option<SpacingTest>,
    /// On a cloud the outlier network does not find crowded with outliers ([`Settings::crowded`]), keep the
    /// points it flags that lie no farther from the surface of the points it kept than this many times the
    /// typical offset there: the tails of the noise ([`NOISE_BAND_FACTOR`]); `None` (and in a plan written
    /// before it existed): the network's flags stand.
    #[serde(default)]
    pub noise_band: Option<f64>,
    /// Whether the outlier network flags at least the contaminated share ([`SpacingTest::share`]) of the cloud,
    /// set by [`Settings::flag_sparse_if_contaminated`]; `None` until then, or where the check did not run (the
    /// noise band then does not run either).
    #[serde(default)]
    pub crowded: Option<bool>,
    /// The cloud's typical spacing (its points' median distance to their [`SPACING_K`](crate::SPACING_K)-th nearest kept point),
    /// set by [`Settings::flag_sparse_if_contaminated`] where the cloud is contaminated: the spacing test runs
    /// only with it. `None` until then.
    pub typical_spacing: Option<f64>,
    /// An airborne tile ([`crate::airborne`]): the outlier stage runs its noise tests instead of the outlier
    /// network, and only the points whose role ([`TileInput::tag`](crate::TileInput::tag)) makes them a surface are denoised, by the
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
            outlier_stn_points: Some(OUTLIER_STN_POINTS),
            centre_weight: CENTRE_WEIGHT,
            outlier_radius: None,
            isolation: Some(ISOLATION_FACTOR),
            off_surface: Some(SURFACE_FACTOR),
            spacing: Some(SpacingTest::default()),
            noise_band: Some(NOISE_BAND_FACTOR),
            crowded: None,
            typical_spacing: None,
            airborne: None,
            inflation_k: 100,
            seed: 0,
            threads: 1,
        }
    }

    /// Does the outlier stage run a geometric test (isolation, off-surface, spacing, noise band) beside the
    /// network?
    pub fn geometric_tests(&self) -> bool {
        self.isolation.is_some()
            || self.off_surface.is_some()
            || self.sparse_limit().is_some()
            || self.band_factor().is_some()
    }

    /// The noise band's factor, where it runs (a factor and a cloud the check found not crowded).
    pub(crate) fn band_factor(&self) -> Option<f64> {
        self.noise_band.filter(|_| self.crowded == Some(false))
    }

    /// The share of the points the network must flag for the cloud to count as crowded with outliers: the
    /// spacing test's, or [`CONTAMINATED_SHARE`] without it.
    pub fn contaminated_share(&self) -> f64 {
        self.spacing.map_or(CONTAMINATED_SHARE, |t| t.share)
    }

    /// The distance beyond which the spacing test flags a point's [`SPACING_K`](crate::SPACING_K)-th nearest kept point, where the
    /// test runs (a spacing test and a contaminated cloud's typical spacing).
    pub(crate) fn sparse_limit(&self) -> Option<f64> {
        Some(self.spacing?.factor * self.typical_spacing?)
    }

    /// `net` as the outlier pass runs it: its input transform reading
    /// [`outlier_stn_points`](Self::outlier_stn_points) rows of each patch where that is set.
    pub fn outlier_reading<'n>(&self, net: &'n Network) -> Cow<'n, Network> {
        self.outlier_stn_points
            .map_or(Cow::Borrowed(net), |points| net.reading_stn(points))
    }

    /// The settings the outlier pass of `net` cuts its patches with.
    pub(crate) fn outlier_pass(&self, net: &Network) -> Settings {
        Settings {
            radius: self.outlier_patch_radius(net),
            ..self.clone()
        }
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

    /// Final positions from the denoiser alone: no knot blends in the local jet ([`Knot::jet`](crate::Knot::jet)).
    pub fn drop_jet(&mut self) {
        if let Some(schedule) = &mut self.schedule {
            for k in &mut schedule.knots {
                k.jet = 0.0;
            }
            schedule.sparse_jet = None;
        }
    }

    /// The knots' patches, passes and jets everywhere: no caps on thin walls ([`ThinWalls`](crate::ThinWalls)).
    pub fn drop_thin_walls(&mut self) {
        if let Some(schedule) = &mut self.schedule {
            schedule.thin_walls = None;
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
