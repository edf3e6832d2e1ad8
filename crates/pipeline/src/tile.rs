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

use pointclean_spatial::Cloud;

use crate::airborne::{self, AirborneCounts};
use crate::denoise;
use crate::error::Result;
use crate::network::Network;
use crate::outlier_tests::{in_noise_band, isolation, off_surface, sparse, SurfaceOffsets};
use crate::predict::predict;
use crate::reach::Reach;
use crate::settings::{Networks, Settings};
use crate::Cancel;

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
    /// Their real (non-padding) rows: what share of the denoiser's work was points.
    pub denoise_rows: usize,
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
    /// Core points the outlier network flags (and the noise band does not keep).
    pub flagged_network: usize,
    /// Core points the outlier network flags that the noise band keeps.
    pub kept_in_noise_band: usize,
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
        self.denoise_rows += o.denoise_rows;
        self.patch_seconds += o.patch_seconds;
        self.outlier_seconds += o.outlier_seconds;
        self.denoise_seconds += o.denoise_seconds;
        self.neighbour_seconds += o.neighbour_seconds;
        self.core_passes += o.core_passes;
        self.flagged_network += o.flagged_network;
        self.kept_in_noise_band += o.kept_in_noise_band;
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
    /// Denoising passes the point was given (fractional where the schedule says; on an airborne tile 1 where the
    /// surface fit set its height); 0 where it was not denoised.
    pub passes: Vec<f32>,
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
/// ([`Settings::contamination_check`]) gets the spacing test, another the noise band.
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
    scores_at(&cloud, &dist, &s.outlier_reading(net), s, which, &Cancel::default())
}

/// [`outlier_scores_at`] on a whole cloud already indexed ([`whole_cloud`]), stopped by `cancel`.
pub(crate) fn scores_at(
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
        None,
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
    let reach = Reach::of(networks, s);
    let mut stats = TileStats {
        points: n,
        core: tile.core,
        ..TileStats::default()
    };
    // Margin (distance to the core) within which the outlier decisions are needed.
    let m1 = reach.passes as f64 * reach.pass * s.radius;
    let (mut score, mut outlier) = (vec![f32::NAN; n], vec![false; n]);
    if let Some(net) = networks.outliers {
        (score, outlier) = outlier_stage(tile, net, s, m1, cancel, &mut stats)?;
    }
    let mut pos = tile.xyz[..tile.core].to_vec();
    let mut passes = vec![0.0; tile.core];
    if let (Some(net), true) = (networks.denoise, reach.passes > 0) {
        let members: Vec<usize> = (0..n)
            .filter(|&i| !outlier[i] && tile.dist[i] <= m1 + 1e-9 * s.radius)
            .collect();
        let out = denoise::Out {
            pos: &mut pos,
            passes: &mut passes,
        };
        denoise::denoise(tile, &members, net, s, &reach, out, cancel, &mut stats)?;
    }
    score.truncate(tile.core);
    outlier.truncate(tile.core);
    Ok((
        Cleaned {
            xyz: pos,
            score,
            outlier,
            passes,
        },
        stats,
    ))
}

/// The outlier network's scores and verdicts on the points within `m1` of the core (and as far beyond as the
/// geometric tests read), then the geometric tests among the points it kept: `(score, outlier)` per tile point.
fn outlier_stage(
    tile: &TileInput,
    net: &Network,
    s: &Settings,
    m1: f64,
    cancel: &Cancel,
    stats: &mut TileStats,
) -> Result<(Vec<f32>, Vec<bool>)> {
    let (n, r, eps) = (tile.xyz.len(), s.radius, 1e-9 * s.radius);
    let mut score = vec![f32::NAN; n];
    let mut outlier = vec![false; n];
    let t = Instant::now();
    let cloud = Cloud::new(tile.xyz.to_vec(), tile.original.to_vec());
    stats.neighbour_seconds += t.elapsed().as_secs_f64();
    // The geometric tests of a point within m1 read the network's verdicts up to r further out.
    let m_net = m1 + if s.geometric_tests() { r } else { 0.0 };
    let need: Vec<bool> = tile.dist.iter().map(|&d| d <= m_net + eps).collect();
    let pass = s.outlier_pass(net);
    let net = s.outlier_reading(net);
    let pred = predict(
        &net, &cloud, tile.xyz, tile.dist, &need, None, m_net, 0, &pass, cancel, stats,
    )?;
    for i in (0..n).filter(|&i| need[i]) {
        score[i] = pred[i];
        outlier[i] = pred[i] > s.threshold;
    }
    if s.geometric_tests() {
        geometric_tests(tile, &need, &mut outlier, s, m1 + eps, stats);
    } else {
        stats.flagged_network = outlier[..tile.core].iter().filter(|&&f| f).count();
    }
    Ok((score, outlier))
}

/// The isolation, off-surface and spacing tests among the points the network kept (its outliers no longer crowd
/// the ones it missed), for the points within `margin` of the core; their flags join `outlier`. Then the noise
/// band: the network's flags within `margin` that lie in the noise of the kept surface are kept.
fn geometric_tests(
    tile: &TileInput,
    need: &[bool],
    outlier: &mut [bool],
    s: &Settings,
    margin: f64,
    stats: &mut TileStats,
) {
    let t = Instant::now();
    let r = s.radius;
    let kept: Vec<usize> = (0..need.len()).filter(|&i| need[i] && !outlier[i]).collect();
    let sub = Cloud::new(
        kept.iter().map(|&i| tile.xyz[i]).collect(),
        kept.iter().map(|&i| tile.original[i]).collect(),
    );
    let sub_dist: Vec<f64> = kept.iter().map(|&i| tile.dist[i]).collect();
    let none = || vec![false; kept.len()];
    let offsets = (s.off_surface.is_some() || s.band_factor().is_some())
        .then(|| SurfaceOffsets::new(&sub, &sub_dist, margin, r, s.threads));
    let isolated = s.isolation.map_or_else(none, |f| {
        isolation(&sub, &sub_dist, margin, r, f, s.threads, offsets.as_ref())
    });
    let off = match (s.off_surface, &offsets) {
        (Some(f), Some(o)) => off_surface(o, &sub_dist, margin, f, s.threads),
        _ => none(),
    };
    let sparse = s
        .sparse_limit()
        .map_or_else(none, |limit| sparse(&sub, &sub_dist, margin, r, limit, s.threads));
    let flagged: Vec<usize> = (0..need.len())
        .filter(|&i| outlier[i] && tile.dist[i] <= margin)
        .collect();
    let band = match (s.band_factor(), &offsets) {
        (Some(f), Some(o)) => {
            let at: Vec<[f64; 3]> = flagged.iter().map(|&i| tile.xyz[i]).collect();
            in_noise_band(o, &at, f, s.threads)
        }
        _ => vec![false; flagged.len()],
    };
    for (&i, &noise) in flagged.iter().zip(&band) {
        outlier[i] = !noise;
        if i < tile.core {
            stats.flagged_network += !noise as usize;
            stats.kept_in_noise_band += noise as usize;
        }
    }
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

/// A bare point list as a cloud (original index = position) and its distances to the core (every point is core):
/// what the whole-cloud entry points (noise estimate, spot scores, geometric tests) run on.
pub(crate) fn whole_cloud(xyz: &[[f64; 3]]) -> (Cloud, Vec<f64>) {
    (
        Cloud::new(xyz.to_vec(), (0..xyz.len() as u64).collect()),
        vec![0.0; xyz.len()],
    )
}
