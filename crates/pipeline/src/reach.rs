//! How far each stage reads, in radii, and the halo that makes a tile's core results exact (the [`crate::tile`]
//! module doc says why).

use pointclean_model::Head;

use crate::settings::{Networks, Settings};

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
