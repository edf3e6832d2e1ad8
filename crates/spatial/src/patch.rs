//! Patches: the fixed-size, normalised local neighbourhoods the networks read (PointCleanNet §4).
//!
//! A ball patch around point p holds the points within radius r of p; more than N are subsampled to N without
//! replacement, fewer are zero-padded; coordinates are centred on p and divided by r. The subsample is drawn from a
//! generator seeded by the global seed and p's *original* index, over candidates in original-index order, so the same
//! point gets the same patch in any tile and any run. A k-NN patch holds the k nearest and is scaled by the k-th
//! distance.

use crate::cloud::{Cloud, Near};
use crate::grid::Cells;
use crate::rng::SplitMix64;

/// What region a patch covers.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum PatchShape {
    /// Points within `radius` (file units) of the centre, scaled by the radius.
    Ball {
        /// Radius in file units.
        radius: f64,
    },
    /// The `k` nearest points, scaled by the distance of the k-th.
    Knn {
        /// Neighbours per patch (the centre included).
        k: usize,
    },
}

/// How patches are cut.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PatchOptions {
    /// Points per patch N (the network's input size; the paper uses 500).
    pub points: usize,
    /// Ball or k-NN.
    pub shape: PatchShape,
    /// Global seed of the subsampling.
    pub seed: u64,
}

/// Marks a padding row in [`PatchBatch::members`].
pub const PADDING: u32 = u32::MAX;

/// Patches of one batch in contiguous buffers, ready for a `[B, N, 3]` tensor.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PatchBatch {
    /// N.
    pub points_per_patch: usize,
    /// `[B, N, 3]` normalised coordinates, zero rows for padding.
    pub xyz: Vec<f32>,
    /// `[B, N]` cloud position of each row, [`PADDING`] for padding.
    pub members: Vec<u32>,
    /// Real (non-padding) rows per patch.
    pub counts: Vec<u32>,
    /// The scale each patch was divided by (radius, or k-th distance), in file units.
    pub scale: Vec<f64>,
    /// The centre of each patch, as a cloud position.
    pub centres: Vec<u32>,
}

impl PatchBatch {
    /// Number of patches.
    pub fn len(&self) -> usize {
        self.counts.len()
    }

    /// True when the batch holds no patch.
    pub fn is_empty(&self) -> bool {
        self.counts.is_empty()
    }

    fn reset(&mut self, n: usize, b: usize) {
        self.points_per_patch = n;
        self.xyz.clear();
        self.xyz.resize(b * n * 3, 0.0);
        self.members.clear();
        self.members.resize(b * n, PADDING);
        self.counts.clear();
        self.counts.resize(b, 0);
        self.scale.clear();
        self.scale.resize(b, 0.0);
        self.centres.clear();
    }
}

/// The generator of the patch around the point whose original index is `original`.
pub fn patch_rng(seed: u64, original: u64) -> SplitMix64 {
    SplitMix64::new(seed ^ original.wrapping_mul(0xD1B5_4A32_D192_ED03).rotate_left(17))
}

struct Scratch {
    tree: Vec<crate::neighbours::Neighbour<f32>>,
    near: Vec<Near>,
    /// Candidates as (original index, cloud position): sorted by a key they carry, not one looked up.
    order: Vec<(u64, u32)>,
}

impl Cloud {
    /// Cuts the patches around `centres` (cloud positions) into `batch`, over `threads` threads; the result does
    /// not depend on `threads`. Buffers are reused: no allocation per patch.
    pub fn patches(&self, centres: &[u32], options: &PatchOptions, threads: usize, batch: &mut PatchBatch) {
        self.cut(centres, &|_| options.shape, options, threads, batch);
    }

    /// [`patches`](Self::patches) in balls of their own radii: the patch around `centres[j]` holds the points
    /// within `radii[j]` (file units) and is scaled by it. `options.shape`, a ball, is the widest radius the
    /// caller asks of this cloud: the cells ball queries read are sized to it (a wider one is searched in the
    /// tree, with the same answer).
    ///
    /// # Panics
    /// If `radii` and `centres` differ in length.
    pub fn ball_patches(
        &self,
        centres: &[u32],
        radii: &[f64],
        options: &PatchOptions,
        threads: usize,
        batch: &mut PatchBatch,
    ) {
        assert_eq!(centres.len(), radii.len(), "one radius per centre");
        let shape = |j: usize| PatchShape::Ball { radius: radii[j] };
        self.cut(centres, &shape, options, threads, batch);
    }

    /// The patches around `centres`, the j-th of shape `shape(j)`.
    fn cut(
        &self,
        centres: &[u32],
        shape: &(dyn Fn(usize) -> PatchShape + Sync),
        options: &PatchOptions,
        threads: usize,
        batch: &mut PatchBatch,
    ) {
        let n = options.points;
        let cells = match options.shape {
            PatchShape::Ball { radius } => self.ball_cells(radius),
            PatchShape::Knn { .. } => None,
        };
        batch.reset(n, centres.len());
        batch.centres.extend_from_slice(centres);
        let threads = threads.clamp(1, centres.len().max(1));
        let block = centres.len().div_ceil(threads).max(1);
        let work =
            |first: usize, cs: &[u32], xyz: &mut [f32], members: &mut [u32], counts: &mut [u32], scale: &mut [f64]| {
                let mut s = Scratch {
                    tree: Vec::new(),
                    near: Vec::new(),
                    order: Vec::new(),
                };
                for (j, &c) in cs.iter().enumerate() {
                    let o = PatchOptions {
                        shape: shape(first + j),
                        ..*options
                    };
                    let (count, sc) = self.patch(
                        c,
                        &o,
                        cells,
                        &mut s,
                        &mut xyz[j * n * 3..(j + 1) * n * 3],
                        &mut members[j * n..(j + 1) * n],
                    );
                    counts[j] = count;
                    scale[j] = sc;
                }
            };
        if threads == 1 {
            work(
                0,
                centres,
                &mut batch.xyz,
                &mut batch.members,
                &mut batch.counts,
                &mut batch.scale,
            );
            return;
        }
        std::thread::scope(|s| {
            let parts = centres
                .chunks(block)
                .zip(batch.xyz.chunks_mut(block * n * 3))
                .zip(batch.members.chunks_mut(block * n))
                .zip(batch.counts.chunks_mut(block))
                .zip(batch.scale.chunks_mut(block));
            for (b, ((((cs, xyz), members), counts), scale)) in parts.enumerate() {
                s.spawn(move || work(b * block, cs, xyz, members, counts, scale));
            }
        });
    }

    /// One patch into its slices; returns (real rows, scale).
    fn patch(
        &self,
        centre: u32,
        o: &PatchOptions,
        cells: Option<&Cells>,
        s: &mut Scratch,
        xyz: &mut [f32],
        members: &mut [u32],
    ) -> (u32, f64) {
        let n = o.points;
        let c = self.xyz()[centre as usize];
        let scale = match o.shape {
            PatchShape::Ball { radius } => {
                if !cells.is_some_and(|g| g.ball(&c, radius, &mut s.near)) {
                    self.ball_unordered(&c, radius, &mut s.tree, &mut s.near);
                }
                radius
            }
            PatchShape::Knn { k } => {
                self.knn(&c, k, None, &mut s.tree, &mut s.near);
                s.near.last().map_or(0.0, |m| m.dist)
            }
        };
        let original = self.original();
        // Candidates in original-index order, so that the draw does not depend on positions in this cloud.
        s.order.clear();
        s.order
            .extend(s.near.iter().map(|m| (original[m.index as usize], m.index)));
        s.order.sort_unstable_by_key(|&(o, _)| o);
        if s.order.len() > n {
            // Selection sampling (Knuth's algorithm S): a uniform sample of n without replacement, in one pass,
            // keeping the candidates' order.
            let mut rng = patch_rng(o.seed, original[centre as usize]);
            let total = s.order.len();
            let mut kept = 0;
            for i in 0..total {
                if rng.below((total - i) as u64) < (n - kept) as u64 {
                    s.order[kept] = s.order[i];
                    kept += 1;
                    if kept == n {
                        break;
                    }
                }
            }
            s.order.truncate(n);
        }
        let inv = if scale > 0.0 { 1.0 / scale } else { 0.0 };
        for (row, &(_, m)) in s.order.iter().enumerate() {
            let p = self.xyz()[m as usize];
            for k in 0..3 {
                xyz[row * 3 + k] = ((p[k] - c[k]) * inv) as f32;
            }
            members[row] = m;
        }
        (s.order.len() as u32, scale)
    }
}
