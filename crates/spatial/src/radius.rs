//! Choosing the patch radius: a fraction of the diagonal (objects), a length (file units), or from the density.

use crate::cloud::Cloud;
use crate::rng::SplitMix64;

/// How the patch radius is chosen.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum RadiusPolicy {
    /// A fraction of the bounding-box diagonal (PointCleanNet uses 0.05 on unit-diagonal shapes).
    Relative(f64),
    /// A length in file units.
    Absolute(f64),
    /// The radius at which the median ball holds about as many points as a patch: for scenes, where 5% of a
    /// kilometre tile's diagonal means nothing.
    Auto,
}

impl RadiusPolicy {
    /// `auto`, `5%` (of the bounding-box diagonal) or a positive length; `Err` says what was wrong.
    pub fn parse(s: &str) -> std::result::Result<RadiusPolicy, String> {
        let s = s.trim();
        if s.eq_ignore_ascii_case("auto") {
            return Ok(RadiusPolicy::Auto);
        }
        let (num, rel) = match s.strip_suffix('%') {
            Some(n) => (n, true),
            None => (s, false),
        };
        let v: f64 = num
            .trim()
            .parse()
            .map_err(|_| format!("{s}: expected auto, N% or a length"))?;
        if !(v > 0.0 && v.is_finite()) {
            return Err(format!("{s}: must be positive"));
        }
        Ok(if rel {
            RadiusPolicy::Relative(v / 100.0)
        } else {
            RadiusPolicy::Absolute(v)
        })
    }
}

/// The radius a policy settled on, and how.
#[derive(Debug, Clone, PartialEq)]
pub struct RadiusChoice {
    /// Radius in file units.
    pub radius: f64,
    /// A sentence for reports: which policy and which figures gave it.
    pub reason: String,
}

impl RadiusPolicy {
    /// Resolves the policy for a cloud of bounding-box diagonal `diagonal`. `Auto` needs `sample` (a uniform random
    /// sample of the cloud, `fraction` of its points) and the patch size `points`; it returns `None` when the
    /// sample is too small to say.
    pub fn resolve(
        &self,
        diagonal: f64,
        sample: &[[f64; 3]],
        fraction: f64,
        points: usize,
        seed: u64,
    ) -> Option<RadiusChoice> {
        match *self {
            RadiusPolicy::Relative(f) => Some(RadiusChoice {
                radius: f * diagonal,
                reason: format!("{}% of the {diagonal:.6} diagonal", f * 100.0),
            }),
            RadiusPolicy::Absolute(r) => Some(RadiusChoice {
                radius: r,
                reason: "given".into(),
            }),
            RadiusPolicy::Auto => {
                let r = auto_radius(sample, fraction, points, seed)?;
                Some(RadiusChoice {
                    radius: r,
                    reason: format!(
                        "median ball of {points} points, estimated on {} sampled points",
                        sample.len()
                    ),
                })
            }
        }
    }
}

/// Median, over up to 2,000 probe points of `sample`, of the radius whose ball holds `points` points of the full
/// cloud, i.e. `points × fraction` points of the sample (itself included). `None` if the sample has fewer than
/// that many points.
pub fn auto_radius(sample: &[[f64; 3]], fraction: f64, points: usize, seed: u64) -> Option<f64> {
    let k = ((points as f64 * fraction).round() as usize).max(2);
    if sample.len() < k || !(fraction > 0.0 && fraction <= 1.0) {
        return None;
    }
    let cloud = Cloud::new(sample.to_vec(), (0..sample.len() as u64).collect());
    let mut rng = SplitMix64::new(seed ^ 0xA070);
    let probes = sample.len().min(2000);
    let mut scratch = Vec::new();
    let mut near = Vec::new();
    let mut radii: Vec<f64> = (0..probes)
        .map(|_| {
            let i = rng.below(sample.len() as u64) as usize;
            cloud.knn(&sample[i], k, None, &mut scratch, &mut near);
            near.last().map_or(0.0, |n| n.dist)
        })
        .collect();
    radii.sort_by(f64::total_cmp);
    Some(radii[radii.len() / 2])
}
