//! Tiles: a regular grid over the input's extent, each tile a **core** (every point is core in exactly one tile)
//! plus a **halo** (every point within `halo` of the core, in the neighbouring tiles' cores).
//!
//! Halo rule: a neighbourhood query of radius r from a core point only reaches points within r of the core, so a
//! stage reading radius-r neighbourhoods gives exact results on core points when `halo ≥ r`. Stages compose: a
//! stage whose result at p reads points within ρ₁ of p, followed by one reading the first stage's results within
//! ρ₂, is exact on the core when `halo ≥ ρ₁ + ρ₂`. The pipeline adds up its stages' reaches this way.

use crate::error::{Error, Result};

/// Which axes the grid splits.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GridMode {
    /// Columns over x and y (airborne LIDAR): z is never split.
    Xy,
    /// Cells over x, y and z (objects, terrestrial scans).
    Xyz,
}

/// An axis-aligned box.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bounds {
    /// Lower corner.
    pub min: [f64; 3],
    /// Upper corner.
    pub max: [f64; 3],
}

impl Bounds {
    /// The smallest box around `points` (`None` when empty).
    pub fn of(points: impl IntoIterator<Item = [f64; 3]>) -> Option<Bounds> {
        let mut b: Option<Bounds> = None;
        for p in points {
            let bb = b.get_or_insert(Bounds { min: p, max: p });
            bb.extend(p);
        }
        b
    }

    /// Grows the box to hold `p`.
    pub fn extend(&mut self, p: [f64; 3]) {
        for k in 0..3 {
            self.min[k] = self.min[k].min(p[k]);
            self.max[k] = self.max[k].max(p[k]);
        }
    }

    /// Length of the diagonal.
    pub fn diagonal(&self) -> f64 {
        (0..3).map(|k| (self.max[k] - self.min[k]).powi(2)).sum::<f64>().sqrt()
    }

    /// Euclidean distance from `p` to the box (0 inside), over the first `dims` axes.
    pub fn distance(&self, p: &[f64; 3], dims: usize) -> f64 {
        (0..dims)
            .map(|k| {
                let d = (self.min[k] - p[k]).max(p[k] - self.max[k]).max(0.0);
                d * d
            })
            .sum::<f64>()
            .sqrt()
    }
}

/// A tile's number, row-major over (x, y, z).
pub type TileId = usize;

/// How tile sizes are chosen when not given.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TileBudget {
    /// Bytes available for tiles being worked on at once.
    pub memory_bytes: u64,
    /// Bytes a point costs while its tile is worked on (coordinates, index, patches, activations).
    pub bytes_per_point: u64,
    /// Tiles in flight at once (worker threads).
    pub workers: usize,
}

/// The grid.
#[derive(Debug, Clone)]
pub struct Tiling {
    mode: GridMode,
    origin: [f64; 3],
    size: [f64; 3],
    counts: [usize; 3],
    halo: f64,
    extent: Bounds,
}

impl Tiling {
    /// A grid of square (XY) or cubic (XYZ) tiles of side `tile_size` over `extent`, with halos of width `halo`.
    pub fn new(extent: Bounds, tile_size: f64, mode: GridMode, halo: f64) -> Result<Tiling> {
        if !(extent.min.iter().chain(&extent.max).all(|v| v.is_finite())) {
            return Err(Error::Tiling(format!("non-finite extent {extent:?}")));
        }
        if !(tile_size > 0.0 && tile_size.is_finite() && halo >= 0.0 && halo.is_finite()) {
            return Err(Error::Tiling(format!(
                "tile size {tile_size} and halo {halo} must be positive and finite"
            )));
        }
        let dims = if mode == GridMode::Xy { 2 } else { 3 };
        let mut counts = [1usize; 3];
        let mut size = [f64::INFINITY; 3];
        for k in 0..dims {
            let span = extent.max[k] - extent.min[k];
            let n = (span / tile_size).floor() as u64 + 1;
            if n > 1 << 20 {
                return Err(Error::Tiling(format!(
                    "{n} tiles along one axis: the tile size {tile_size} is too small"
                )));
            }
            counts[k] = n as usize;
            size[k] = tile_size;
        }
        if (counts[0] * counts[1]).saturating_mul(counts[2]) > 1 << 24 {
            return Err(Error::Tiling("more than 16M tiles: the tile size is too small".into()));
        }
        Ok(Tiling {
            mode,
            origin: extent.min,
            size,
            counts,
            halo,
            extent,
        })
    }

    /// Tiles sized so that a tile's core plus halo fits the budget at the density of `count` points over `extent`.
    pub fn plan(extent: Bounds, count: u64, budget: TileBudget, mode: GridMode, halo: f64) -> Result<Tiling> {
        let per_tile =
            (budget.memory_bytes / budget.bytes_per_point.max(1) / budget.workers.max(1) as u64).max(1000) as f64;
        let dims = if mode == GridMode::Xy { 2 } else { 3 };
        let spans: Vec<f64> = (0..dims).map(|k| (extent.max[k] - extent.min[k]).max(0.0)).collect();
        let volume: f64 = spans.iter().product();
        let size = if count as f64 <= per_tile || volume <= 0.0 {
            spans.iter().cloned().fold(0.0, f64::max).max(halo).max(1e-9) * 1.0001 + 1e-9
        } else {
            let density = count as f64 / volume;
            // density × (s + 2h)^dims ≤ per_tile
            let side = (per_tile / density).powf(1.0 / dims as f64) - 2.0 * halo;
            side.max(halo)
                .max(spans.iter().cloned().fold(0.0, f64::max) / (1 << 12) as f64)
                .max(1e-9)
        };
        Tiling::new(extent, size, mode, halo)
    }

    /// Number of tiles.
    pub fn len(&self) -> usize {
        self.counts.iter().product()
    }

    /// True when there is no tile (never: an extent always has one).
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Tiles along x, y, z.
    pub fn counts(&self) -> [usize; 3] {
        self.counts
    }

    /// Side of a tile's core (edge tiles' cores also reach out to infinity).
    pub fn tile_size(&self) -> f64 {
        self.size[0]
    }

    /// Halo width.
    pub fn halo(&self) -> f64 {
        self.halo
    }

    /// The grid mode.
    pub fn mode(&self) -> GridMode {
        self.mode
    }

    /// The extent the grid covers.
    pub fn extent(&self) -> Bounds {
        self.extent
    }

    /// Axes the grid cuts (2 for XY, 3 for XYZ).
    pub fn dims(&self) -> usize {
        if self.mode == GridMode::Xy {
            2
        } else {
            3
        }
    }

    /// The tile whose core holds `p` (points outside the extent go to the nearest tile).
    pub fn tile_of(&self, p: &[f64; 3]) -> TileId {
        let mut c = [0usize; 3];
        for k in 0..self.dims() {
            let f = ((p[k] - self.origin[k]) / self.size[k]).floor();
            c[k] = if f.is_nan() || f < 0.0 {
                0
            } else {
                (f as usize).min(self.counts[k] - 1)
            };
        }
        c[0] + self.counts[0] * (c[1] + self.counts[1] * c[2])
    }

    /// The box of a tile's core (unbounded in z for XY grids).
    pub fn core_bounds(&self, t: TileId) -> Bounds {
        let c = [
            t % self.counts[0],
            (t / self.counts[0]) % self.counts[1],
            t / (self.counts[0] * self.counts[1]),
        ];
        let mut b = Bounds {
            min: [f64::NEG_INFINITY; 3],
            max: [f64::INFINITY; 3],
        };
        for k in 0..self.dims() {
            b.min[k] = self.origin[k] + c[k] as f64 * self.size[k];
            b.max[k] = self.origin[k] + (c[k] + 1) as f64 * self.size[k];
        }
        // Edge tiles reach to infinity, so every point (and every halo distance) is well defined.
        for k in 0..self.dims() {
            if c[k] == 0 {
                b.min[k] = f64::NEG_INFINITY;
            }
            if c[k] + 1 == self.counts[k] {
                b.max[k] = f64::INFINITY;
            }
        }
        b
    }

    /// Distance from `p` to the extent (0 inside), over the grid's axes.
    pub fn extent_distance(&self, p: &[f64; 3]) -> f64 {
        self.extent.distance(p, self.dims())
    }

    /// The halo width with the slack covering the rounding of core borders: the distance within which a point
    /// is in a tile's halo.
    pub fn halo_reach(&self) -> f64 {
        let span = self
            .extent
            .diagonal()
            .max(self.origin.iter().fold(0f64, |m, v| m.max(v.abs())));
        self.halo + span * 1e-12
    }

    /// Whether `p` belongs to tile `t`'s halo: not in its core, and within the halo width of it.
    pub fn in_halo(&self, t: TileId, p: &[f64; 3]) -> bool {
        self.tile_of(p) != t && self.core_bounds(t).distance(p, self.dims()) <= self.halo_reach()
    }

    /// The other tiles whose cores come within the halo width of `t`'s core (the only tiles its halo draws from),
    /// in increasing order. A regular grid answers this by index arithmetic; no spatial index is needed.
    pub fn neighbours(&self, t: TileId) -> Vec<TileId> {
        let [nx, ny, _] = self.counts;
        let c = [t % nx, (t / nx) % ny, t / (nx * ny)];
        let h = self.halo_reach();
        let reach = [0, 1, 2].map(|k| {
            if k < self.dims() {
                (h / self.size[k]).ceil() as usize + 1
            } else {
                0
            }
        });
        let b = self.core_bounds(t);
        let range = |k: usize| c[k].saturating_sub(reach[k])..=(c[k] + reach[k]).min(self.counts[k] - 1);
        let mut v = Vec::new();
        for z in range(2) {
            for y in range(1) {
                for x in range(0) {
                    let id = x + nx * (y + ny * z);
                    if id == t {
                        continue;
                    }
                    let o = self.core_bounds(id);
                    let gap2: f64 = (0..self.dims())
                        .map(|k| (b.min[k] - o.max[k]).max(o.min[k] - b.max[k]).max(0.0).powi(2))
                        .sum();
                    if gap2.sqrt() <= h {
                        v.push(id);
                    }
                }
            }
        }
        v
    }
}
