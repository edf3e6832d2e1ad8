//! Whole-cloud checks a run makes on a sample before its tiles: does the cloud read noise-free (then it is not
//! denoised), is it crowded with outliers (then the spacing test runs)?

use pointclean_spatial::{par_map_with, KnnGrid, KnnScratch, SplitMix64};

use crate::error::Result;
use crate::network::Network;
use crate::noise::{lower_median, whole_cloud_noise, Fits};
use crate::outlier_tests::{spacing_distance, SPACING_K};
use crate::settings::{Networks, Settings};
use crate::tile::{scores_at, whole_cloud};
use crate::Cancel;

/// The verdict of [`Settings::noise_free_check`] on a cloud.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NoiseFreeCheck {
    /// Share of the points (those with a noise estimate) whose key reads below [`NOISE_FREE_KEY`].
    pub share: f64,
    /// At least [`PassSchedule::noise_free`](crate::PassSchedule::noise_free): the cloud is left undenoised.
    pub noise_free: bool,
}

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
    /// The share is at least the contaminated one ([`Settings::contaminated_share`]).
    pub crowded: bool,
    /// The cloud's typical spacing where the share makes it contaminated ([`Settings::typical_spacing`]).
    pub spacing: Option<f64>,
}

/// Key (σ̂ / r) below which a point reads noise-free for [`PassSchedule::noise_free`](crate::PassSchedule::noise_free): a third of where the
/// calibrated schedule's passes start (0.015). At 0 % noise the training shapes read below it on 62–100 % of
/// their points (13–92 % at a third of their points), at 0.05 % noise on at most 2.3 %, at 0.1–0.25 % on none
/// (`docs/MODELS.md`).
pub const NOISE_FREE_KEY: f64 = 0.005;

/// The calibrated schedule's [`PassSchedule::noise_free`](crate::PassSchedule::noise_free) share: below the 12.6 % that `column` at a third of its
/// points reads at 0 % noise, the least of any noise-free training cloud, and above the 2.3 % the most of any
/// noisy one (0.05 %; `docs/MODELS.md`).
pub const NOISE_FREE_SHARE: f64 = 0.1;

impl Settings {
    /// Is the cloud that `sample` is drawn from (`fraction` of its points) crowded with outliers? `None` where
    /// the check does not run (neither the spacing test nor the noise band, or too few points); otherwise the
    /// share of the sample that `net` flags, whether that is at least the contaminated share
    /// ([`SpacingTest::share`](crate::SpacingTest::share)) and, where it is and the spacing test runs, the cloud's typical spacing: the lower median,
    /// over the sample points the network kept, of the distance to their [`SPACING_K`]-th nearest kept point,
    /// scaled by √`fraction` to the full cloud's density (exact for a whole cloud; for a sparser sample of a
    /// surface, the expected ratio). It runs the outlier network over the whole sample, its patches cut at the
    /// radius whose balls hold as many sample points as the run's hold of the cloud's
    /// ([`at_sample_density`](Self::at_sample_density)); the same sample gives the same verdict whatever the
    /// threads. `cancel` stops it.
    pub fn contamination_check(
        &self,
        net: &Network,
        sample: &[[f64; 3]],
        fraction: f64,
        cancel: &Cancel,
    ) -> Result<Option<ContaminationCheck>> {
        if self.spacing.is_none() && self.noise_band.is_none() {
            return Ok(None);
        }
        let crowded_share = self.contaminated_share();
        if sample.len() <= SPACING_K {
            return Ok(None);
        }
        // As the tiles decide: above the threshold (a NaN score is kept).
        let outlier = |p: f32| p > self.threshold;
        let flagged = |scores: &[f32]| scores.iter().filter(|&&p| outlier(p)).count() as f64;
        // First a few points: a clean cloud stops there, at a fraction of the network's cost.
        let (cloud, dist) = whole_cloud(sample);
        let at = self.at_sample_density(fraction);
        let probed = probe_points(sample.len(), CONTAMINATION_PROBES, self.seed);
        let quick = scores_at(&cloud, &dist, net, &at, &probed, cancel)?;
        let share = flagged(&quick) / probed.len().max(1) as f64;
        if share < 0.5 * crowded_share {
            return Ok(Some(ContaminationCheck {
                share,
                points: probed.len(),
                crowded: false,
                spacing: None,
            }));
        }
        let scores = if probed.len() == sample.len() {
            quick
        } else {
            let all: Vec<usize> = (0..sample.len()).collect();
            scores_at(&cloud, &dist, net, &at, &all, cancel)?
        };
        let kept: Vec<[f64; 3]> = sample
            .iter()
            .zip(&scores)
            .filter(|(_, &p)| !outlier(p))
            .map(|(x, _)| *x)
            .collect();
        let share = 1.0 - kept.len() as f64 / sample.len() as f64;
        let crowded = share >= crowded_share;
        let spacing = if crowded && self.spacing.is_some() && kept.len() > SPACING_K {
            let (kept_cloud, _) = whole_cloud(&kept);
            let grid = KnnGrid::new(&kept_cloud, SPACING_K + 1);
            let gaps = par_map_with(kept.len(), self.threads, KnnScratch::default, |scratch, i| {
                spacing_distance(&grid, i, None, scratch).unwrap_or(f64::NAN)
            });
            Some(lower_median(gaps.into_iter()) * fraction.clamp(0.0, 1.0).sqrt()).filter(|s| *s > 0.0)
        } else {
            None
        };
        Ok(Some(ContaminationCheck {
            share,
            points: sample.len(),
            crowded,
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
        self.crowded = None;
        let Some(net) = networks.outliers else {
            return Ok(None);
        };
        let check = self.contamination_check(net, sample, fraction, cancel)?;
        self.typical_spacing = check.and_then(|c| c.spacing);
        self.crowded = check.map(|c| c.crowded);
        Ok(check)
    }

    /// These settings for a sample holding `fraction` of a surface's points: the radius grown by 1/√`fraction`,
    /// so that its balls hold as many sample points as the run's balls hold of the cloud's. At the run's radius a
    /// sparse sample's patches are under-filled, and the network flags what stands in them as outliers: an
    /// eighth of a 2M-point scan with light noise, 3.9 % of its probes against 0.03 % of the cloud
    /// (`docs/MODELS.md`).
    pub fn at_sample_density(&self, fraction: f64) -> Settings {
        Settings {
            radius: self.radius / fraction.clamp(f64::MIN_POSITIVE, 1.0).sqrt(),
            ..self.clone()
        }
    }

    /// The radius the outlier pass of `net` cuts its patches at.
    pub fn outlier_patch_radius(&self, net: &Network) -> f64 {
        self.radius * self.outlier_radius.unwrap_or(net.patch_scale())
    }

    /// Does the cloud that `sample` is drawn from read noise-free ([`PassSchedule::noise_free`](crate::PassSchedule::noise_free))? `None` where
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
        let keys: Vec<f64> = whole_cloud_noise(
            sample,
            self,
            Fits {
                sheets: false,
                ..Fits::of(schedule)
            },
        )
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
