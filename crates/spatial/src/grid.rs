//! A uniform grid over a [`Cloud`] for the many k-nearest queries of one k that a tile makes (its inflation
//! lists, its far noise fits): each query reads the 3 × 3 × 3 cells around it, and where those settle the
//! answer, it is [`Cloud::knn`]'s, bit for bit, at a fraction of a tree search's cost; elsewhere the tree
//! answers. The same cells, as wide as the patch radius, answer a cloud's ball patches ([`Cloud::ball_cells`]);
//! a ball narrower than a cell reads only the cells of the block it reaches.

use std::collections::HashMap;
use std::hash::{BuildHasherDefault, Hasher};

use crate::cloud::{exact_dist2, Cloud, Near};
use crate::neighbours::Neighbour;

/// Cells per axis at most (the packed key's 21 bits, less the block's reach).
const MAX_CELLS: f64 = (1u64 << 20) as f64;

/// Probes [`KnnGrid::new`] reads the typical k-th distance from.
const PROBES: usize = 64;

/// The cell side over the probes' median k-th distance: the block then holds the k nearest of most queries.
const CELL_OVER_KTH: f64 = 1.25;

/// A query first gathers the block's points within this many typical k-th distances (half the block's area on
/// a surface, a quarter of its volume): where those hold its answer, the rest are never selected or sorted.
const GATHER_OVER_KTH: f64 = 1.5;

/// Bits of each of a cell key's three fields (x, y, z from the highest).
const FIELD_BITS: u32 = 21;
const FIELD_MASK: u64 = (1 << FIELD_BITS) - 1;

/// A cell index's field of a key, offset by one so that the block around a cell on the low faces has no
/// negative index.
fn field(v: i64) -> u64 {
    (v + 1) as u64 & FIELD_MASK
}

/// Clouds of fewer points cut their ball patches from the tree alone (a grid would not pay for itself).
const BALL_GRID_POINTS: usize = 4096;

/// The buffers of a k-nearest query ([`Cloud::knn`]'s `scratch` and `out`), kept across a loop's queries.
pub type KnnScratch = (Vec<Neighbour<f32>>, Vec<Near>);

/// A grid over a cloud's points, sized for `k`-nearest queries.
pub struct KnnGrid<'a> {
    cloud: &'a Cloud,
    /// The cells and how far a query first gathers in them ([`GATHER_OVER_KTH`] times the probes' median k-th
    /// distance); `None`: no grid (too few points, a degenerate or too wide extent), every query goes to the tree.
    cells: Option<(Cells, f64)>,
}

pub(crate) struct Cells {
    lo: [f64; 3],
    side: f64,
    /// How far a point's cell can be off its coordinates by rounding, in file units.
    margin: f64,
    /// Column key (a cell key without its z) → range of `layers`: a query looks up each column of its block
    /// once, not each cell.
    columns: HashMap<u64, (u32, u32), BuildHasherDefault<KeyHasher>>,
    /// The occupied cells by key (column, then z): their z field and the start of their points in `order`,
    /// and one more entry whose start is the end of the last cell's. A column's cells, and their points, are
    /// consecutive, so the cells of a z range are one run of `order`.
    layers: Vec<(u32, u32)>,
    /// Point indices by cell, and their coordinates.
    order: Vec<u32>,
    xyz: Vec<[f64; 3]>,
}

impl<'a> KnnGrid<'a> {
    /// A grid over `cloud` for queries of about `k` neighbours.
    pub fn new(cloud: &'a Cloud, k: usize) -> KnnGrid<'a> {
        let cells = Cells::over(cloud, k).map(|(cells, kth)| (cells, GATHER_OVER_KTH * kth));
        KnnGrid { cloud, cells }
    }

    /// The cloud it was built over.
    pub fn cloud(&self) -> &'a Cloud {
        self.cloud
    }

    /// Whether the cells settle the query (else [`knn`](Self::knn) asks the tree).
    pub fn settles(&self, q: &[f64; 3], k: usize, cap: Option<f64>) -> bool {
        self.cells_knn(q, k, cap, &mut Vec::new())
    }

    /// What [`Cloud::knn`] gives for the same arguments, exactly.
    pub fn knn(
        &self,
        q: &[f64; 3],
        k: usize,
        cap: Option<f64>,
        scratch: &mut Vec<Neighbour<f32>>,
        out: &mut Vec<Near>,
    ) {
        if !self.cells_knn(q, k, cap, out) {
            self.cloud.knn(q, k, cap, scratch, out);
        }
    }

    /// The cells' answer into `out`; `false` where there are none or they do not settle the query.
    fn cells_knn(&self, q: &[f64; 3], k: usize, cap: Option<f64>, out: &mut Vec<Near>) -> bool {
        self.cells
            .as_ref()
            .is_some_and(|(c, first)| c.knn(self.cloud, q, k, cap, *first, out))
    }
}

impl Cells {
    /// Cells for `k`-nearest queries, and the probes' median k-th distance.
    fn over(cloud: &Cloud, k: usize) -> Option<(Cells, f64)> {
        let n = cloud.len();
        if k == 0 || n < 2 * k.max(PROBES) {
            return None;
        }
        let xyz = cloud.xyz();
        let (mut scratch, mut near) = (Vec::new(), Vec::new());
        let mut kth: Vec<f64> = (0..PROBES)
            .map(|i| {
                cloud.knn(&xyz[i * (n / PROBES)], k, None, &mut scratch, &mut near);
                near.last().map_or(0.0, |m| m.dist)
            })
            .collect();
        kth.sort_by(f64::total_cmp);
        let kth = kth[PROBES / 2];
        Cells::with_side(cloud, kth * CELL_OVER_KTH).map(|cells| (cells, kth))
    }

    /// Cells of side `side` over the cloud's points; `None` where the side or the points' extent does not make a
    /// grid.
    fn with_side(cloud: &Cloud, side: f64) -> Option<Cells> {
        let (xyz, n) = (cloud.xyz(), cloud.len());
        let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
        for p in xyz {
            if !p.iter().all(|v| v.is_finite()) {
                return None;
            }
            for a in 0..3 {
                lo[a] = lo[a].min(p[a]);
                hi[a] = hi[a].max(p[a]);
            }
        }
        let fits = (0..3).all(|a| ((hi[a] - lo[a]) / side) < MAX_CELLS);
        if !(n > 0 && side > 0.0 && side.is_finite() && fits) {
            return None;
        }
        let reach = (0..3).fold(0f64, |m, a| m.max(lo[a].abs()).max(hi[a].abs()));
        let mut cells = Cells {
            lo,
            side,
            margin: 1e-9 * (reach + side),
            columns: HashMap::default(),
            layers: Vec::new(),
            order: Vec::new(),
            xyz: Vec::with_capacity(n),
        };
        // Points by (cell key, index), the keys sorted beside them.
        let mut keyed: Vec<(u64, u32)> = (0..n as u32)
            .map(|i| (cells.key(cells.cell(&xyz[i as usize])), i))
            .collect();
        keyed.sort_unstable();
        cells.order = keyed.iter().map(|&(_, i)| i).collect();
        cells.xyz.extend(cells.order.iter().map(|&i| xyz[i as usize]));
        cells.index_columns(&keyed);
        Some(cells)
    }

    /// `columns` and `layers` from the points' (key, index) in `order`.
    fn index_columns(&mut self, keyed: &[(u64, u32)]) {
        let column = |j: usize| keyed[j].0 >> FIELD_BITS;
        let mut first = 0;
        for (j, &(key, _)) in keyed.iter().enumerate() {
            if j > 0 && key == keyed[j - 1].0 {
                continue;
            }
            if j > 0 && column(j) != column(j - 1) {
                self.columns
                    .insert(column(j - 1), (first as u32, self.layers.len() as u32));
                first = self.layers.len();
            }
            self.layers.push(((key & FIELD_MASK) as u32, j as u32));
        }
        if !keyed.is_empty() {
            self.columns
                .insert(column(keyed.len() - 1), (first as u32, self.layers.len() as u32));
        }
        self.layers.push((0, keyed.len() as u32));
    }

    /// Cells as wide as `radius` for the ball queries of radius up to it ([`Cloud::ball_patches`]).
    pub(crate) fn for_balls(cloud: &Cloud, radius: f64) -> Option<Cells> {
        if cloud.len() < BALL_GRID_POINTS {
            return None;
        }
        Cells::with_side(cloud, radius)
    }

    /// Every point within `radius` of `q` (exact, in no particular order) into `out`, where the block around
    /// `q`'s cell holds the whole ball; `false` otherwise (the tree answers).
    pub(crate) fn ball(&self, q: &[f64; 3], radius: f64, out: &mut Vec<Near>) -> bool {
        let Some(c) = self.block_cell(q) else {
            return false;
        };
        // NaN radii included: only a ball the block holds is answered here.
        let held = radius < self.covered(c, q);
        if !held {
            return false;
        }
        self.gather(c, q, radius, out);
        true
    }

    /// How far from `q` (in cell `c`) every point outside the block around `c` lies, at least.
    fn covered(&self, c: [i64; 3], q: &[f64; 3]) -> f64 {
        (0..3)
            .map(|a| {
                let low = self.lo[a] + (c[a] - 1) as f64 * self.side;
                let high = self.lo[a] + (c[a] + 2) as f64 * self.side;
                (q[a] - low).min(high - q[a])
            })
            .fold(f64::INFINITY, f64::min)
            - self.margin
    }

    /// `q`'s cell, where it lies within the grid's key range.
    fn block_cell(&self, q: &[f64; 3]) -> Option<[i64; 3]> {
        let c = self.cell(q);
        c.iter().all(|&v| (0..MAX_CELLS as i64).contains(&v)).then_some(c)
    }

    fn cell(&self, p: &[f64; 3]) -> [i64; 3] {
        [0, 1, 2].map(|a| ((p[a] - self.lo[a]) / self.side).floor() as i64)
    }

    fn key(&self, c: [i64; 3]) -> u64 {
        c.iter().fold(0u64, |key, &v| (key << FIELD_BITS) | field(v))
    }

    /// The answer from the block of cells around `q`, into `out`; `false` where the block does not settle it.
    /// The block's points within `first` (the grid's typical first gather) are tried first, then all of them
    /// (within the cap): the answer is the same.
    fn knn(&self, cloud: &Cloud, q: &[f64; 3], k: usize, cap: Option<f64>, first: f64, out: &mut Vec<Near>) -> bool {
        let Some(c) = self.block_cell(q).filter(|_| k > 0) else {
            return false;
        };
        // Every point outside the block is at least this far from `q`.
        let covered = self.covered(c, q);
        let all = cap.unwrap_or(f64::INFINITY);
        if first < all {
            if let Some(settled) = self.answer(cloud, c, q, k, cap, covered, first, out) {
                return settled;
            }
        }
        self.answer(cloud, c, q, k, cap, covered, all, out) == Some(true)
    }

    /// The answer from the block's points within `limit` (at most the cap): `Some(true)` with it in `out`,
    /// `Some(false)` where the block cannot settle the query, `None` where points beyond `limit` may decide it.
    #[allow(clippy::too_many_arguments)]
    fn answer(
        &self,
        cloud: &Cloud,
        c: [i64; 3],
        q: &[f64; 3],
        k: usize,
        cap: Option<f64>,
        covered: f64,
        limit: f64,
        out: &mut Vec<Near>,
    ) -> Option<bool> {
        self.gather(c, q, limit, out);
        let partial = limit < cap.unwrap_or(f64::INFINITY);
        let bound = match cap {
            // Every point within the cap is in the block: the k nearest of those are the answer (of those
            // within `limit`, where at least k are).
            Some(cap) if cap < covered => {
                if partial && out.len() < k {
                    return None;
                }
                cap
            }
            _ => {
                let inside = out.iter().filter(|m| m.dist < covered).count();
                if inside < k {
                    return if partial { None } else { Some(false) };
                }
                let (_, kth, _) = out.select_nth_unstable_by(k - 1, |a, b| a.dist.total_cmp(&b.dist));
                // Every point as near as the k-th is in the block (ties with it included), and within `limit`.
                let dk = kth.dist;
                cap.map_or(dk, |c| c.min(dk))
            }
        };
        out.retain(|m| m.dist <= bound);
        cloud.order(out);
        out.truncate(k);
        Some(true)
    }

    /// The points of the block around cell `c` within `limit` of `q`, with their exact distances, into `out`.
    fn gather(&self, c: [i64; 3], q: &[f64; 3], limit: f64, out: &mut Vec<Near>) {
        // A squared distance above this has a root above `limit` (the root is computed only below it).
        let limit2 = limit * limit * (1.0 + 1e-12);
        out.clear();
        let [(x0, x1), (y0, y1), (z0, z1)] = [0, 1, 2].map(|a| self.reach(c, q, limit, a));
        let (z_low, z_high) = (field(c[2] + z0) as u32, field(c[2] + z1) as u32);
        for dy in y0..=y1 {
            for dx in x0..=x1 {
                let column = self.key([c[0] + dx, c[1] + dy, c[2]]) >> FIELD_BITS;
                let Some(&(f, e)) = self.columns.get(&column) else {
                    continue;
                };
                let (f, e) = (f as usize, e as usize);
                let layers = &self.layers[f..e];
                let a = f + layers.partition_point(|l| l.0 < z_low);
                let b = f + layers.partition_point(|l| l.0 <= z_high);
                if a < b {
                    let range = self.layers[a].1 as usize..self.layers[b].1 as usize;
                    self.gather_range(range, q, limit, limit2, out);
                }
            }
        }
    }

    /// The points of `range` (of `order`) within `limit` of `q` (`limit2` its square, rounded up), appended to
    /// `out` in order. Without a branch per point: about half of a block's points are within the limit, in no
    /// pattern a branch predictor could follow. Every point is written and the length moves past the kept ones.
    fn gather_range(&self, range: std::ops::Range<usize>, q: &[f64; 3], limit: f64, limit2: f64, out: &mut Vec<Near>) {
        let mut len = out.len();
        out.resize(len + range.len(), Near { index: 0, dist: 0.0 });
        for (&p, &index) in self.xyz[range.clone()].iter().zip(&self.order[range]) {
            let d2 = exact_dist2(q, &p);
            let dist = d2.sqrt();
            out[len] = Near { index, dist };
            len += usize::from((d2 <= limit2) & (dist <= limit));
        }
        out.truncate(len);
    }

    /// The offsets along axis `a`, among −1, 0 and 1 from `q`'s cell `c`, of the cells that can hold a point
    /// within `limit` of `q`: a cell lying wholly farther holds none, so skipping it leaves the gathered points
    /// and their order as they were (one margin for the rounding of a point's cell, one more for its distance's).
    fn reach(&self, c: [i64; 3], q: &[f64; 3], limit: f64, a: usize) -> (i64, i64) {
        let low = self.lo[a] + c[a] as f64 * self.side;
        let reach = limit + 2.0 * self.margin;
        let below = if q[a] - reach < low { -1 } else { 0 };
        let above = if q[a] + reach >= low + self.side { 1 } else { 0 };
        (below, above)
    }
}

/// The hash of a packed cell key, looked up at most 27 times a query: one multiply and a fold (the standard SipHash is
/// made to resist crafted keys, which cell keys are not).
#[derive(Default)]
struct KeyHasher(u64);

impl Hasher for KeyHasher {
    fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.write_u64(self.0 ^ u64::from(b));
        }
    }

    fn write_u64(&mut self, key: u64) {
        let h = (self.0 ^ key).wrapping_mul(0x9E37_79B9_7F4A_7C15);
        self.0 = h ^ (h >> 32);
    }

    fn finish(&self) -> u64 {
        self.0
    }
}
