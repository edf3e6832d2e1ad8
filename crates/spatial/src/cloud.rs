//! A set of points (a tile's core and halo, or a whole small cloud) ready for exact neighbourhood queries.
//!
//! The search runs on a k-d tree over `f32` coordinates relative to the cloud's centre (so that LAS coordinates in
//! the millions keep their precision), with a slack that covers the `f32` rounding; membership and order are then
//! decided on the original `f64` coordinates, ties broken by *original* point index. A point therefore gets the same
//! neighbours whatever tile it is loaded in and whatever else the tile holds beyond its neighbourhood.

use std::sync::OnceLock;

use crate::grid::Cells;
use crate::neighbours::{Neighbour, PointIndex};

/// Candidates beyond k that [`Cloud::knn`] asks the tree for, so that the exact order rarely needs a second search.
const KNN_EXTRA: usize = 4;

/// Points with their original indices and a local search index.
pub struct Cloud {
    xyz: Vec<[f64; 3]>,
    original: Vec<u64>,
    origin: [f64; 3],
    index: PointIndex<f32>,
    /// Upper bound on the difference between a local `f32` distance and the exact one.
    slack: f64,
    /// The grid ball patches are cut from, sized by the first cut ([`Cloud::ball_cells`]).
    balls: OnceLock<Option<Cells>>,
}

/// The distance every exact query measures, in `f64`.
pub(crate) fn exact_dist(a: &[f64; 3], q: &[f64; 3]) -> f64 {
    exact_dist2(a, q).sqrt()
}

/// The square whose root is [`exact_dist`].
pub(crate) fn exact_dist2(a: &[f64; 3], q: &[f64; 3]) -> f64 {
    (a[0] - q[0]).powi(2) + (a[1] - q[1]).powi(2) + (a[2] - q[2]).powi(2)
}

/// A neighbour found by an exact query: position in the cloud and distance (not squared).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Near {
    /// Position in the cloud.
    pub index: u32,
    /// Euclidean distance in file units, computed in `f64`.
    pub dist: f64,
}

impl Cloud {
    /// Indexes `xyz` (file coordinates) whose original indices are `original`.
    pub fn new(xyz: Vec<[f64; 3]>, original: Vec<u64>) -> Cloud {
        assert_eq!(xyz.len(), original.len(), "one original index per point");
        assert!(xyz.len() < u32::MAX as usize, "a cloud holds fewer than 2^32 points");
        let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
        for p in &xyz {
            for k in 0..3 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        let origin = if xyz.is_empty() {
            [0.0; 3]
        } else {
            [0, 1, 2].map(|k| 0.5 * (lo[k] + hi[k]))
        };
        let local: Vec<[f32; 3]> = xyz
            .iter()
            .map(|p| [0, 1, 2].map(|k| (p[k] - origin[k]) as f32))
            .collect();
        let reach = local.iter().flatten().fold(0f64, |m, v| m.max(v.abs() as f64));
        // Each local coordinate is off by at most |x|·2⁻²⁴; a distance by at most 2·√3 times that. Be generous.
        let slack = reach * 2f64.powi(-19) + f64::MIN_POSITIVE;
        Cloud {
            index: PointIndex::new(&local),
            xyz,
            original,
            origin,
            slack,
            balls: OnceLock::new(),
        }
    }

    /// The grid of cells as wide as `radius` that ball queries up to it read (built on the first call: a later
    /// call's `radius` does not resize it, and balls wider than its cells go to the tree); `None` for a cloud
    /// too small or too spread for one.
    pub(crate) fn ball_cells(&self, radius: f64) -> Option<&Cells> {
        self.balls.get_or_init(|| Cells::for_balls(self, radius)).as_ref()
    }

    /// Number of points.
    pub fn len(&self) -> usize {
        self.xyz.len()
    }

    /// True when the cloud is empty.
    pub fn is_empty(&self) -> bool {
        self.xyz.is_empty()
    }

    /// File coordinates.
    pub fn xyz(&self) -> &[[f64; 3]] {
        &self.xyz
    }

    /// Original indices.
    pub fn original(&self) -> &[u64] {
        &self.original
    }

    /// The centre the local coordinates are relative to.
    pub fn origin(&self) -> [f64; 3] {
        self.origin
    }

    fn local(&self, p: &[f64; 3]) -> [f32; 3] {
        [0, 1, 2].map(|k| (p[k] - self.origin[k]) as f32)
    }

    fn dist(&self, a: &[f64; 3], b: usize) -> f64 {
        exact_dist(a, &self.xyz[b])
    }

    /// Sorts by (distance, original index): the order of every exact query's answer.
    pub(crate) fn order(&self, v: &mut [Near]) {
        v.sort_unstable_by(|a, b| {
            a.dist
                .total_cmp(&b.dist)
                .then(self.original[a.index as usize].cmp(&self.original[b.index as usize]))
        });
    }

    /// Every point within `radius` of `q` (inclusive, exact in `f64`), sorted by (distance, original index).
    pub fn ball(&self, q: &[f64; 3], radius: f64, scratch: &mut Vec<Neighbour<f32>>, out: &mut Vec<Near>) {
        self.ball_unordered(q, radius, scratch, out);
        self.order(out);
    }

    /// [`ball`](Self::ball) in no particular order (the same set).
    pub fn ball_unordered(&self, q: &[f64; 3], radius: f64, scratch: &mut Vec<Neighbour<f32>>, out: &mut Vec<Near>) {
        out.clear();
        let reach = (radius + self.slack) as f32 * (1.0 + 4.0 * f32::EPSILON);
        self.index.within_unordered(&self.local(q), reach, scratch);
        out.extend(
            scratch
                .iter()
                .map(|n| Near {
                    index: n.index,
                    dist: self.dist(q, n.index as usize),
                })
                .filter(|n| n.dist <= radius),
        );
    }

    /// The `k` nearest points to `q` by exact distance, ties broken by original index, optionally only those within
    /// `cap`. The point itself, if in the cloud, is included (distance 0), as PointCleanNet's inflation step does.
    pub fn knn(
        &self,
        q: &[f64; 3],
        k: usize,
        cap: Option<f64>,
        scratch: &mut Vec<Neighbour<f32>>,
        out: &mut Vec<Near>,
    ) {
        out.clear();
        let k = k.min(self.len());
        if k == 0 {
            return;
        }
        let lq = self.local(q);
        // The local order can differ from the exact one only among points whose distances are within 2·slack of the
        // k-th: every point up to that distance is needed to decide exactly. A few more than k candidates almost
        // always hold them all (the farthest candidate lies beyond that distance); otherwise search the ball.
        let m = (k + KNN_EXTRA).min(self.len());
        self.index.nearest_unordered(&lq, m, scratch);
        let (_, kth, _) = scratch.select_nth_unstable_by(k - 1, |a, b| a.dist2.total_cmp(&b.dist2));
        let dk = (kth.dist2 as f64).sqrt();
        let reach = match cap {
            Some(c) => (dk + 2.0 * self.slack).min(c + self.slack),
            None => dk + 2.0 * self.slack,
        };
        let farthest = scratch.iter().fold(0f32, |m, n| m.max(n.dist2)) as f64;
        let complete = m == self.len() || farthest.sqrt() > reach * (1.0 + 1e-5) + f64::MIN_POSITIVE;
        if !complete {
            self.index
                .within_unordered(&lq, (reach as f32) * (1.0 + 4.0 * f32::EPSILON), scratch);
        }
        out.extend(scratch.iter().map(|n| Near {
            index: n.index,
            dist: self.dist(q, n.index as usize),
        }));
        self.order(out);
        out.truncate(k);
        if let Some(c) = cap {
            out.retain(|n| n.dist <= c);
        }
    }
}
