//! Airborne LIDAR: which points sample a hard surface (and so may be denoised), and the noise tests that decide
//! outliers on an airborne tile in place of the outlier network.
//!
//! The networks learned noisy *surfaces*. An airborne tile is mostly not one: vegetation is volume scatter, and a
//! patch of canopy moved towards a fitted surface loses the canopy. So every point of an airborne tile gets a
//! [`role`] from its own record before binning (the producer's class where the file is classified, else its
//! returns), carried as the spill tag; points whose role leaves it open are judged by their neighbourhood in the
//! tile ([`volumetric`]). Only surface points are denoised, and the denoiser sees only them.
//!
//! Noise on an airborne tile is not a point off a surface either: it is multipath below the ground and birds or
//! haze above everything. [`AlsNoise`] finds exactly that, in metres: a point with almost nothing at or below its
//! height in its vertical column while the column holds the survey above it (low noise), or almost nothing at or
//! above it while the column holds the survey below (high noise). "Almost nothing" allows the small clusters that
//! real noise comes in. The object-trained outlier network flagged up to 17 % of the ground of real forest plots
//! (`docs/MODELS.md`); these tests read no network.

use pointclean_spatial::linalg::{covariance, sym_eigen3};
use pointclean_spatial::{Cloud, KnnGrid, KnnScratch};

use crate::error::Result;
use crate::height_fit::SurfaceFit;
use pointclean_spatial::{par_map, par_map_with};

use crate::settings::{Networks, Settings};
use crate::tile::{Cleaned, TileInput, TileStats};
use crate::Cancel;

/// The role of a point, carried as its spill tag.
pub mod role {
    /// No attribute says (object scans: PLY, XYZ, LAS that is neither classified nor multi-return): every point
    /// may be denoised, as the networks were trained for.
    pub const ANY: u8 = 0;
    /// One of the surface classes of a classified file ([`super::SURFACE_CLASSES`] or `--denoise-classes`).
    pub const SURFACE: u8 = 1;
    /// Another class of a classified file: vegetation, unclassified, wires, noise. Never moved.
    pub const OTHER_CLASS: u8 = 2;
    /// A return of a multi-return pulse that is not its last: the pulse went on through what it hit (foliage).
    /// Never moved.
    pub const PENETRABLE: u8 = 3;
    /// A single or last return of an unclassified file: its neighbourhood decides ([`super::volumetric`]).
    pub const GEOMETRY: u8 = 4;
    /// Set beside the role on points of classes the producer gave (not 0, 1, 7 or 18): the noise tests leave
    /// them alone (a classed wire or roof is the producer's verdict that it is real).
    pub const PRODUCER: u8 = 0x80;
    /// Set on ground (class 2) of a classified file: ground and the other surfaces are fitted apart, and nothing
    /// above the producer's ground is low noise.
    pub const GROUND: u8 = 0x40;

    /// The role without the producer and ground bits.
    pub fn of(tag: u8) -> u8 {
        tag & !(PRODUCER | GROUND)
    }

    /// Which surface group a surface point fits with: 0 ground (and every surface of an unclassified file), 1 the
    /// other surface classes.
    pub fn group(tag: u8) -> usize {
        if of(tag) == SURFACE && tag & GROUND == 0 {
            1
        } else {
            0
        }
    }
}

/// ASPRS classes that sample a hard surface and are denoised by default: ground, building, water, rail, road
/// surface, bridge deck.
pub const SURFACE_CLASSES: [u8; 6] = [2, 6, 9, 10, 11, 17];

/// Classes that say nothing of what a point hit: never classified, unclassified, low and high noise.
pub const OPEN_CLASSES: [u8; 4] = [0, 1, 7, 18];

/// How a file's points get their roles.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RoleRules {
    /// The file is classified (some point has a class outside [`OPEN_CLASSES`]): classes decide.
    pub classified: bool,
    /// Classes denoised where `classified`.
    pub surface_classes: Vec<u8>,
}

impl RoleRules {
    /// The tag of a point with class `class` and `[return number, number of returns]` `returns`.
    pub fn tag(&self, class: u8, returns: [u8; 2]) -> u8 {
        let producer = if self.classified && !OPEN_CLASSES.contains(&class) {
            role::PRODUCER
        } else {
            0
        };
        let role = if self.classified {
            let ground = if class == 2 { role::GROUND } else { 0 };
            if self.surface_classes.contains(&class) {
                role::SURFACE | ground
            } else {
                role::OTHER_CLASS | ground
            }
        } else {
            let [r, n] = returns;
            if n > 1 && r < n {
                role::PENETRABLE
            } else {
                role::GEOMETRY
            }
        };
        role | producer
    }
}

/// Points of the smallest neighbourhood the geometry rule reads; it reads 2× and 4× as many too.
pub const GEOMETRY_NEIGHBOURS: usize = 16;

/// Sphericity (smallest covariance eigenvalue over their sum) above which a neighbourhood is volumetric (a plane
/// reads 0, a ball of scatter 1/3). On the single and last returns of classified training tiles (bcts_1, 4_6_crop,
/// hexbin-crop, classes hidden) 0.03 leaves 55–77 % of the non-ground points alone and 4–25 % of the ground; 0.06
/// 31–70 % and 1.4–8 % (`docs/MODELS.md`): the lower one, since a point left alone is the safe mistake.
pub const VOLUMETRIC_SPHERICITY: f64 = 0.03;

/// Is point `i` of `grid`'s cloud volume scatter: is its neighbourhood volumetric at every scale
/// ([`GEOMETRY_NEIGHBOURS`] ×1, ×2, ×4 nearest points, all within `cap`)? A point with too few neighbours to tell
/// is not.
pub fn volumetric(grid: &KnnGrid, i: usize, cap: f64, scratch: &mut KnnScratch) -> bool {
    let most = 4 * GEOMETRY_NEIGHBOURS;
    let xyz = grid.cloud().xyz();
    grid.knn(&xyz[i], most + 1, Some(cap), &mut scratch.0, &mut scratch.1);
    let near = &scratch.1;
    for k in [GEOMETRY_NEIGHBOURS, 2 * GEOMETRY_NEIGHBOURS, most] {
        if near.len() < k + 1 {
            return false;
        }
        let (cov, _) = covariance(near[..=k].iter().map(|n| xyz[n.index as usize]));
        let (values, _) = sym_eigen3(cov);
        let sum: f64 = values.iter().sum();
        let least = values.iter().copied().fold(f64::INFINITY, f64::min);
        if sum.is_nan() || sum <= 0.0 || least / sum < VOLUMETRIC_SPHERICITY {
            return false;
        }
    }
    true
}

/// The airborne noise tests ([module doc](self)), in metres.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct AlsNoise {
    /// Radius of the vertical column around a point that the low test reads, in metres (narrow: on a slope a
    /// wider one reaches ground lower than a point just under the surface).
    pub column: f64,
    /// Radius of the column the high test reads, in metres (wide: a conifer's sparse top has company within it).
    pub high_column: f64,
    /// A low point has at most `cluster − 1` others of its column within `low_gap` (metres) of its height, at
    /// most `cluster` (one more cluster) below that, and the survey (`support` points at least) above.
    pub low_gap: f64,
    /// A high point has at most `cluster − 1` others of its column within `high_gap` (metres) of its height, all
    /// within `cluster_radius` of it, at most `cluster` above that band, and the survey below: 5 m, the least
    /// height over the canopy the noise model plants.
    pub high_gap: f64,
    /// The most points one noise cluster holds.
    pub cluster: usize,
    /// A high point is not noise where a point of its band lies within this many metres of it in XY and farther
    /// in 3D, below it, with another such point under that one: the sparse top of a tree runs down its spire,
    /// while a noise cluster is compact and has only the survey, far below, under it.
    pub cluster_radius: f64,
    /// The fewest points of the column on the far side: the survey the point is noise against.
    pub support: usize,
    /// Metres per file unit (1 for metres, 0.3048 for feet).
    pub metres_per_unit: f64,
}

impl Default for AlsNoise {
    /// The calibrated tests (`docs/MODELS.md`, "Airborne tiles"), in a file in metres.
    fn default() -> AlsNoise {
        AlsNoise {
            column: ALS_COLUMN,
            high_column: ALS_HIGH_COLUMN,
            low_gap: ALS_LOW_GAP,
            high_gap: ALS_HIGH_GAP,
            cluster: ALS_CLUSTER,
            cluster_radius: ALS_CLUSTER_RADIUS,
            support: ALS_SUPPORT,
            metres_per_unit: 1.0,
        }
    }
}

/// [`AlsNoise::column`] by default, metres.
pub const ALS_COLUMN: f64 = 2.5;
/// [`AlsNoise::high_column`] by default, metres.
pub const ALS_HIGH_COLUMN: f64 = 6.0;
/// [`AlsNoise::low_gap`] by default, metres.
pub const ALS_LOW_GAP: f64 = 1.0;
/// [`AlsNoise::high_gap`] by default, metres.
pub const ALS_HIGH_GAP: f64 = 5.0;
/// [`AlsNoise::cluster`] by default.
pub const ALS_CLUSTER: usize = 4;
/// [`AlsNoise::cluster_radius`] by default, metres.
pub const ALS_CLUSTER_RADIUS: f64 = 2.0;
/// [`AlsNoise::support`] by default.
pub const ALS_SUPPORT: usize = 5;

/// Points and their tags.
type Tagged<'a> = (&'a [[f64; 3]], &'a [u8]);

/// What the airborne noise tests found for one point.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum AlsVerdict {
    /// Not noise.
    #[default]
    Kept,
    /// Below the survey of its column (multipath).
    Low,
    /// Above the survey of its column (birds, haze).
    High,
}

impl AlsNoise {
    /// The wider column radius in file units: how far in XY a verdict reads.
    pub fn column_units(&self) -> f64 {
        self.column.max(self.high_column) / self.metres_per_unit
    }

    /// The verdict on every point of `xyz` for which `need` holds, the others [`AlsVerdict::Kept`]; points whose
    /// tag carries [`role::PRODUCER`] are never noise. Every point counts as a neighbour. A result depends only on
    /// the points within [`column_units`](Self::column_units) of it in XY.
    pub fn verdicts(&self, xyz: &[[f64; 3]], tags: &[u8], need: &[bool], threads: usize) -> Vec<AlsVerdict> {
        let grid = ColumnGrid::new(xyz, self.column_units());
        let (lo, hi) = (
            self.low_gap / self.metres_per_unit,
            self.high_gap / self.metres_per_unit,
        );
        let low_column2 = (self.column / self.metres_per_unit).powi(2);
        let mates2 = (self.cluster_radius / self.metres_per_unit).powi(2);
        par_map(xyz.len(), threads, |i| {
            if !need[i] || tags[i] & role::PRODUCER != 0 {
                return AlsVerdict::Kept;
            }
            self.verdict(&grid, (xyz, tags), i, [lo, hi], [low_column2, mates2])
        })
    }

    #[allow(clippy::too_many_arguments)]
    /// `bands`: the low and high bands; `squares`: the squared low column radius and cluster radius.
    fn verdict(&self, grid: &ColumnGrid, cloud: Tagged, i: usize, bands: [f64; 2], squares: [f64; 2]) -> AlsVerdict {
        let ([lo, hi], [low_column2, mates2]) = (bands, squares);
        let (xyz, tags) = cloud;
        let z = xyz[i][2];
        let c = self.cluster.max(1);
        // Others of the column within `lo` of z in height, below that band, above it; the same for `hi` in the
        // (wider) high column.
        let mut low = Band::default();
        let mut high = Band::default();
        let mut decided = false;
        let mut spire = Vec::new();
        let mut ground_under = false;
        let (x, y) = (xyz[i][0], xyz[i][1]);
        grid.for_each_within(xyz, i, |j| {
            let q = xyz[j];
            let dz = q[2] - z;
            let xy2 = (q[0] - x).powi(2) + (q[1] - y).powi(2);
            if xy2 <= low_column2 {
                low.add(dz, lo);
                ground_under |= dz <= -lo && tags[j] & role::GROUND != 0;
            }
            high.add(dz, hi);
            // Perhaps a spire under the point: in its band, nearly straight below, beyond a cluster's reach.
            if dz < 0.0 && dz > -hi && xy2 <= mates2 && xy2 + dz * dz > mates2 {
                spire.push(j);
            }
            // Neither can be noise any more: company in its band, or more than a cluster beyond it.
            decided = (low.near >= c || low.below > c) && (high.near >= c || high.above > c);
            decided
        });
        if decided {
            AlsVerdict::Kept
        } else if low.near < c && low.below <= c && low.above >= self.support && !ground_under {
            AlsVerdict::Low
        } else if high.near < c
            && high.above <= c
            && high.below >= self.support
            && !spire_under(grid, xyz, i, &spire, hi, mates2)
            && self.apart_above(grid, xyz, i, hi)
        {
            AlsVerdict::High
        } else {
            AlsVerdict::Kept
        }
    }
}

impl AlsNoise {
    /// Is point `i` one of a group of at most [`cluster`](Self::cluster) points that stands apart from the rest of
    /// its high column, a gap of at least `hi` between any two heights of the group and the survey below it? The
    /// band around the point's own height may hold company within `hi` that itself runs on down without such a gap
    /// (the sparse top of a tree: one tip over branches a few metres apart); noise hangs in the air over all of it.
    fn apart_above(&self, grid: &ColumnGrid, xyz: &[[f64; 3]], i: usize, hi: f64) -> bool {
        let z = xyz[i][2];
        let mut heights = vec![z];
        grid.for_each_within(xyz, i, |j| {
            heights.push(xyz[j][2]);
            false
        });
        heights.sort_unstable_by(|a, b| b.total_cmp(a));
        let at = heights.iter().position(|&h| h == z).unwrap_or(0);
        let mut top = at;
        while top > 0 && heights[top - 1] - heights[top] < hi {
            top -= 1;
        }
        let mut bottom = at;
        while bottom + 1 < heights.len() && heights[bottom] - heights[bottom + 1] < hi {
            bottom += 1;
        }
        let c = self.cluster.max(1);
        bottom - top < c && top <= c && heights.len() - 1 - bottom >= self.support
    }
}

/// Counts of a column's other points by height against a band of half-width `w` around a point's.
#[derive(Default)]
struct Band {
    near: usize,
    below: usize,
    above: usize,
}

/// Does one of the points `below` point `i` (in its band, nearly straight under it) run on down: another point
/// within `hi` under it and within `mates2` (squared) of it in XY? Then `i` tops a spire (a tree), not a cluster
/// of noise (whose points have nothing under them but the survey, far below).
fn spire_under(grid: &ColumnGrid, xyz: &[[f64; 3]], i: usize, below: &[usize], hi: f64, mates2: f64) -> bool {
    below.iter().any(|&j| {
        let q = xyz[j];
        let mut found = false;
        grid.for_each_within(xyz, j, |k| {
            let r = xyz[k];
            let dz = r[2] - q[2];
            found = k != i && dz < 0.0 && dz > -hi && (r[0] - q[0]).powi(2) + (r[1] - q[1]).powi(2) <= mates2;
            found
        });
        found
    })
}

impl Band {
    fn add(&mut self, dz: f64, w: f64) {
        if dz <= -w {
            self.below += 1;
        } else if dz >= w {
            self.above += 1;
        } else {
            self.near += 1;
        }
    }
}

/// Points bucketed by XY cell of side `radius`: the points within `radius` of one in XY lie in its 3×3 cells.
struct ColumnGrid {
    radius: f64,
    origin: [f64; 2],
    /// Cell key of each point's cell, sorted, with the point: `(key, point)`.
    sorted: Vec<(u64, u32)>,
}

impl ColumnGrid {
    fn new(xyz: &[[f64; 3]], radius: f64) -> ColumnGrid {
        let origin = xyz
            .iter()
            .fold([f64::INFINITY; 2], |o, p| [o[0].min(p[0]), o[1].min(p[1])]);
        let mut g = ColumnGrid {
            radius,
            origin,
            sorted: Vec::new(),
        };
        let mut sorted: Vec<(u64, u32)> = (0..xyz.len()).map(|i| (g.key_of(&xyz[i]), i as u32)).collect();
        sorted.sort_unstable();
        g.sorted = sorted;
        g
    }

    fn cell(&self, p: &[f64; 3]) -> (i64, i64) {
        let f = |k: usize| ((p[k] - self.origin[k]) / self.radius).floor() as i64;
        (f(0), f(1))
    }

    fn key(cx: i64, cy: i64) -> u64 {
        ((cx as u64 & 0xFFFF_FFFF) << 32) | (cy as u64 & 0xFFFF_FFFF)
    }

    fn key_of(&self, p: &[f64; 3]) -> u64 {
        let (cx, cy) = self.cell(p);
        ColumnGrid::key(cx, cy)
    }

    /// Calls `f(j)` for every other point within `radius` of point `i` in XY, cell by cell, until `f` says stop.
    fn for_each_within(&self, xyz: &[[f64; 3]], i: usize, mut f: impl FnMut(usize) -> bool) {
        let p = xyz[i];
        let (cx, cy) = self.cell(&p);
        let r2 = self.radius * self.radius;
        for dx in -1..=1 {
            for dy in -1..=1 {
                if cx + dx < 0 || cy + dy < 0 {
                    continue;
                }
                let key = ColumnGrid::key(cx + dx, cy + dy);
                let start = self.sorted.partition_point(|e| e.0 < key);
                for &(k, j) in &self.sorted[start..] {
                    if k != key {
                        break;
                    }
                    let j = j as usize;
                    if j == i {
                        continue;
                    }
                    let q = xyz[j];
                    let d2 = (q[0] - p[0]).powi(2) + (q[1] - p[1]).powi(2);
                    if d2 <= r2 && f(j) {
                        return;
                    }
                }
            }
        }
    }
}

/// What the airborne rules decided on a tile's core points.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct AirborneCounts {
    /// Core points the noise tests found below the survey of their column.
    pub low: usize,
    /// Core points they found above it.
    pub high: usize,
    /// Core points not denoised because of their class.
    pub left_by_class: usize,
    /// Core points not denoised because they are a return of a pulse that went on.
    pub left_by_returns: usize,
    /// Core points not denoised because their neighbourhood is volumetric at every scale.
    pub left_by_geometry: usize,
    /// Core surface points the height-field fit left where they were (a fit that does not describe the surface
    /// there, too few neighbours, or a surface group that reads noise-free).
    pub left_by_fit: usize,
}

impl AirborneCounts {
    /// Adds `o`'s counts.
    pub fn add(&mut self, o: &AirborneCounts) {
        self.low += o.low;
        self.high += o.high;
        self.left_by_class += o.left_by_class;
        self.left_by_returns += o.left_by_returns;
        self.left_by_geometry += o.left_by_geometry;
        self.left_by_fit += o.left_by_fit;
    }
}

/// How a run treats an airborne tile ([`Settings::airborne`]).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Airborne {
    /// The noise tests.
    pub noise: AlsNoise,
    /// The surface denoiser.
    pub fit: SurfaceFit,
    /// The noise (file units) of the ground and of the other surfaces ([`role::group`]) where it passes the gate
    /// ([`surface_noise`]): those groups are denoised; `None`: left as they are.
    pub surface_noise: [Option<f64>; 2],
    /// Some points' roles are read from their neighbourhood within r ([`role::GEOMETRY`]: an unclassified file).
    pub geometry: bool,
}

impl Airborne {
    /// The halo an airborne tile needs, in radii of `radius`: a surface point's fit reads out to its cap
    /// ([`fit_reach`](Self::fit_reach), at most r), and the points there need their verdicts (the noise tests'
    /// column) and, on an unclassified file, their roles (the geometry rule reads r).
    pub fn reach(&self, networks: &Networks, radius: f64) -> f64 {
        if radius.is_nan() || radius <= 0.0 {
            return 0.0;
        }
        let column = if networks.outliers.is_some() {
            self.noise.column_units() / radius
        } else {
            0.0
        };
        if networks.denoise.is_some() {
            let roles = if self.geometry { 1.0 } else { 0.0 };
            self.fit_reach(radius) / radius + column.max(roles)
        } else {
            column
        }
    }

    /// How far a surface point's fit reads, file units: the fit's cap at `radius` ([`SurfaceFit::cap`]).
    pub fn fit_reach(&self, radius: f64) -> f64 {
        self.fit.cap(radius, self.noise.metres_per_unit)
    }
}

/// The noise of each surface group of `points` (positions and tags at full density, e.g. windows of a file): the
/// median of their reference residuals ([`SurfaceFit::reference`], neighbours within `cap` and within
/// [`SurfaceFit::reach`]), in file units, where
/// it reaches `fit.gate` metres; else `None`. The same points give the same answer whatever the threads.
pub fn surface_noise(
    points: &[([f64; 3], u8)],
    fit: &SurfaceFit,
    metres_per_unit: f64,
    cap: f64,
    threads: usize,
) -> [Option<f64>; 2] {
    [0, 1].map(|g| {
        let mine: Vec<[f64; 3]> = points
            .iter()
            .filter(|(_, t)| matches!(role::of(*t), role::SURFACE | role::GEOMETRY | role::ANY) && role::group(*t) == g)
            .map(|(p, _)| *p)
            .collect();
        if mine.len() <= fit.sizes[0] {
            return None;
        }
        let flat = FlatCloud::new(&mine, &(0..mine.len() as u64).collect::<Vec<_>>());
        let cap = fit.cap(cap, metres_per_unit);
        let grid = flat.grid(fit.sizes[0]);
        let mut residuals: Vec<f64> = par_map_with(mine.len(), threads, KnnScratch::default, |scratch, i| {
            let near = flat.near(&grid, i, fit.sizes[0], cap, scratch);
            fit.reference(&near).unwrap_or(f64::NAN)
        })
        .into_iter()
        .filter(|r| r.is_finite())
        .collect();
        if residuals.is_empty() {
            return None;
        }
        residuals.sort_by(f64::total_cmp);
        let median = residuals[(residuals.len() - 1) / 2];
        (median * metres_per_unit >= fit.gate).then_some(median)
    })
}

/// Points indexed in XY (z set to 0 in the index), with their heights.
struct FlatCloud {
    cloud: Cloud,
    z: Vec<f64>,
}

impl FlatCloud {
    fn new(xyz: &[[f64; 3]], original: &[u64]) -> FlatCloud {
        FlatCloud {
            cloud: Cloud::new(xyz.iter().map(|p| [p[0], p[1], 0.0]).collect(), original.to_vec()),
            z: xyz.iter().map(|p| p[2]).collect(),
        }
    }

    /// A grid over the XY positions for queries of `k` points.
    fn grid(&self, k: usize) -> KnnGrid<'_> {
        KnnGrid::new(&self.cloud, k)
    }

    /// The `k` nearest points to point `i` in XY within `cap` (itself first), as XY offsets and heights; `grid`
    /// is [`grid`](Self::grid)'s.
    fn near(&self, grid: &KnnGrid, i: usize, k: usize, cap: f64, scratch: &mut KnnScratch) -> Vec<([f64; 2], f64)> {
        let xy = self.cloud.xyz();
        let q = xy[i];
        grid.knn(&q, k, Some(cap), &mut scratch.0, &mut scratch.1);
        scratch
            .1
            .iter()
            .map(|n| {
                let j = n.index as usize;
                ([xy[j][0] - q[0], xy[j][1] - q[1]], self.z[j])
            })
            .collect()
    }
}

/// Cleans one airborne tile: the noise tests, the surface roles, the height-field fit of the core surface points
/// (see the module doc). Outputs depend only on the points within the halo ([`Airborne::reach`]).
pub(crate) fn clean_tile(
    tile: &TileInput,
    networks: &Networks,
    s: &Settings,
    a: &Airborne,
    cancel: &Cancel,
) -> Result<(Cleaned, TileStats)> {
    let n = tile.xyz.len();
    let r = s.radius;
    let eps = 1e-9 * r;
    let t = std::time::Instant::now();
    let mut stats = TileStats {
        points: n,
        core: tile.core,
        ..TileStats::default()
    };
    let all_any;
    let tags: &[u8] = if tile.tag.is_empty() {
        all_any = vec![role::ANY; n];
        &all_any
    } else {
        tile.tag
    };
    let denoise = networks.denoise.is_some();
    // Verdicts and roles are needed out to where the core's fits read.
    let margin = if denoise { a.fit_reach(r) + eps } else { eps };
    let mut score = vec![f32::NAN; tile.core];
    let mut outlier = vec![false; n];
    if networks.outliers.is_some() {
        let need: Vec<bool> = tile.dist.iter().map(|&d| d <= margin).collect();
        let verdicts = a.noise.verdicts(tile.xyz, tags, &need, s.threads);
        for i in (0..n).filter(|&i| need[i]) {
            outlier[i] = verdicts[i] != AlsVerdict::Kept;
        }
        for (i, v) in verdicts[..tile.core].iter().enumerate() {
            score[i] = f32::from(u8::from(outlier[i]));
            match v {
                AlsVerdict::Low => stats.airborne.low += 1,
                AlsVerdict::High => stats.airborne.high += 1,
                AlsVerdict::Kept => {}
            }
        }
    }
    let mut pos = tile.xyz[..tile.core].to_vec();
    let mut passes = vec![0.0; tile.core];
    cancel.check()?;
    if denoise {
        let surface = surface_points(tile, tags, margin, r, s.threads, &mut stats.airborne);
        for g in 0..2 {
            let Some(noise) = a.surface_noise[g] else {
                stats.airborne.left_by_fit += (0..tile.core)
                    .filter(|&i| surface[i] && !outlier[i] && role::group(tags[i]) == g)
                    .count();
                continue;
            };
            let members: Vec<usize> = (0..n)
                .filter(|&i| surface[i] && !outlier[i] && role::group(tags[i]) == g)
                .collect();
            let xyz: Vec<[f64; 3]> = members.iter().map(|&i| tile.xyz[i]).collect();
            let orig: Vec<u64> = members.iter().map(|&i| tile.original[i]).collect();
            let flat = FlatCloud::new(&xyz, &orig);
            let core: Vec<usize> = (0..members.len()).filter(|&j| members[j] < tile.core).collect();
            let most = *a.fit.sizes.last().expect("sizes");
            let cap = a.fit.cap(r, a.noise.metres_per_unit);
            let grid = flat.grid(most);
            let heights = par_map_with(core.len(), s.threads, KnnScratch::default, |scratch, c| {
                let near = flat.near(&grid, core[c], most, cap, scratch);
                a.fit.height(&near, noise)
            });
            for (c, h) in core.iter().zip(heights) {
                let i = members[*c];
                match h {
                    Some(z) => {
                        pos[i][2] = z;
                        passes[i] = 1.0;
                    }
                    None => stats.airborne.left_by_fit += 1,
                }
            }
        }
    }
    stats.neighbour_seconds += t.elapsed().as_secs_f64();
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

/// The points of a tile that may be denoised: those within `margin` of the core whose role allows it, a
/// [`role::GEOMETRY`] point where it is not [`volumetric`] among all the tile's points within `radius`; the core
/// points (the first `core`) each rule left alone are added to `counts`.
fn surface_points(
    tile: &TileInput,
    tags: &[u8],
    margin: f64,
    radius: f64,
    threads: usize,
    counts: &mut AirborneCounts,
) -> Vec<bool> {
    let (xyz, dist) = (tile.xyz, tile.dist);
    let geometry = (0..xyz.len()).any(|i| dist[i] <= margin && role::of(tags[i]) == role::GEOMETRY);
    let cloud = geometry.then(|| Cloud::new(xyz.to_vec(), tile.original.to_vec()));
    let grid = cloud.as_ref().map(|c| KnnGrid::new(c, 4 * GEOMETRY_NEIGHBOURS + 1));
    let surface = par_map_with(xyz.len(), threads, KnnScratch::default, |scratch, i| {
        if dist[i] > margin {
            return false;
        }
        match role::of(tags[i]) {
            role::ANY | role::SURFACE => true,
            role::GEOMETRY => !volumetric(grid.as_ref().expect("built for geometry points"), i, radius, scratch),
            _ => false,
        }
    });
    for i in 0..tile.core {
        if !surface[i] {
            match role::of(tags[i]) {
                role::OTHER_CLASS => counts.left_by_class += 1,
                role::PENETRABLE => counts.left_by_returns += 1,
                role::GEOMETRY => counts.left_by_geometry += 1,
                _ => {}
            }
        }
    }
    surface
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A flat 20 m square of ground at 4 points per m², a low point 5 m under it and a pair 30 m over it.
    fn ground_with_noise() -> Vec<[f64; 3]> {
        let mut v = Vec::new();
        for i in 0..40 {
            for j in 0..40 {
                v.push([
                    i as f64 * 0.5,
                    j as f64 * 0.5,
                    100.0 + 0.01 * ((i * 7 + j * 3) % 5) as f64,
                ]);
            }
        }
        v.push([10.2, 10.2, 95.0]);
        v.push([5.1, 5.1, 130.0]);
        v.push([5.6, 5.3, 130.4]);
        v
    }

    #[test]
    fn low_and_high_points_are_found_and_the_ground_is_not() {
        let xyz = ground_with_noise();
        let n = xyz.len();
        let v = AlsNoise::default().verdicts(&xyz, &vec![0; n], &vec![true; n], 2);
        assert_eq!(v[n - 3], AlsVerdict::Low);
        assert_eq!(v[n - 2], AlsVerdict::High);
        assert_eq!(v[n - 1], AlsVerdict::High);
        assert!(v[..n - 3].iter().all(|&x| x == AlsVerdict::Kept));
    }

    #[test]
    fn producer_classes_and_feet_are_respected() {
        let xyz = ground_with_noise();
        let n = xyz.len();
        let mut tags = vec![0; n];
        tags[n - 3] = role::SURFACE | role::PRODUCER;
        let v = AlsNoise::default().verdicts(&xyz, &tags, &vec![true; n], 1);
        assert_eq!(v[n - 3], AlsVerdict::Kept);
        // The same cloud read as feet: 5 ft under the ground is still more than the 1 m band, the columns 2.5 m
        // wide.
        let feet = AlsNoise {
            metres_per_unit: 0.3048,
            ..AlsNoise::default()
        };
        assert_eq!(
            feet.verdicts(&xyz, &vec![0; n], &vec![true; n], 1)[n - 3],
            AlsVerdict::Low
        );
        // 2 units under: 2 m is beyond the band, 2 ft (0.61 m) within it.
        let mut shallow = xyz.clone();
        shallow[n - 3][2] = 98.0;
        let (all, none) = (vec![true; n], vec![0; n]);
        assert_eq!(
            AlsNoise::default().verdicts(&shallow, &none, &all, 1)[n - 3],
            AlsVerdict::Low
        );
        assert_eq!(feet.verdicts(&shallow, &none, &all, 1)[n - 3], AlsVerdict::Kept);
    }

    #[test]
    fn a_sparse_tree_top_is_not_high_noise_and_a_cluster_over_it_is() {
        let mut xyz = ground_with_noise();
        xyz.truncate(xyz.len() - 3);
        // A crown: a tip at 130 m, then a point every 3.5 m down, each 3 m aside of the one above (beyond a
        // cluster's reach, so no spire straight under the tip): no 5 m gap from the tip to the ground.
        let tip = xyz.len();
        for k in 0..9 {
            let a = k as f64 * 2.1;
            xyz.push([10.0 + 3.0 * a.cos(), 10.0 + 3.0 * a.sin(), 130.0 - 3.5 * k as f64]);
        }
        xyz[tip] = [10.0, 10.0, 130.0];
        let n = xyz.len();
        let v = AlsNoise::default().verdicts(&xyz, &vec![0; n], &vec![true; n], 1);
        assert!(v[tip..].iter().all(|&x| x == AlsVerdict::Kept), "{:?}", &v[tip..]);
        // A pair 6 m over the tip stands apart from all of it.
        xyz.push([10.2, 10.1, 136.0]);
        xyz.push([10.6, 10.3, 136.5]);
        let n = xyz.len();
        let v = AlsNoise::default().verdicts(&xyz, &vec![0; n], &vec![true; n], 1);
        assert_eq!(&v[n - 2..], &[AlsVerdict::High; 2]);
        assert!(v[tip..n - 2].iter().all(|&x| x == AlsVerdict::Kept));
    }

    #[test]
    fn nothing_over_the_producers_ground_is_low_noise() {
        // Under a closed canopy 20 m up, a column holds one ground point and an understory point 8 m over it.
        let mut xyz = Vec::new();
        for i in 0..12 {
            for j in 0..12 {
                xyz.push([i as f64 * 0.5, j as f64 * 0.5, 120.0 + 0.1 * ((i + j) % 3) as f64]);
            }
        }
        xyz.push([3.0, 3.0, 100.0]);
        xyz.push([3.2, 3.1, 108.0]);
        let n = xyz.len();
        let mut tags = vec![role::OTHER_CLASS | role::PRODUCER; n];
        tags[n - 1] = role::OTHER_CLASS;
        let v = AlsNoise::default().verdicts(&xyz, &tags, &vec![true; n], 1);
        assert_eq!(
            v[n - 1],
            AlsVerdict::Low,
            "unclassified ground under it: alone, the survey above"
        );
        tags[n - 2] = role::OTHER_CLASS | role::GROUND | role::PRODUCER;
        let v = AlsNoise::default().verdicts(&xyz, &tags, &vec![true; n], 1);
        assert_eq!(v[n - 1], AlsVerdict::Kept);
    }

    #[test]
    fn roles_follow_classes_then_returns() {
        let classified = RoleRules {
            classified: true,
            surface_classes: SURFACE_CLASSES.to_vec(),
        };
        assert_eq!(classified.tag(2, [1, 3]), role::SURFACE | role::GROUND | role::PRODUCER);
        assert_eq!(role::group(classified.tag(2, [1, 1])), 0);
        assert_eq!(role::group(classified.tag(6, [1, 1])), 1);
        assert_eq!(classified.tag(5, [3, 3]), role::OTHER_CLASS | role::PRODUCER);
        let no_ground = RoleRules {
            classified: true,
            surface_classes: vec![6],
        };
        assert_eq!(
            no_ground.tag(2, [1, 1]),
            role::OTHER_CLASS | role::GROUND | role::PRODUCER
        );
        assert_eq!(classified.tag(1, [1, 1]), role::OTHER_CLASS);
        let open = RoleRules {
            classified: false,
            ..classified
        };
        assert_eq!(open.tag(1, [1, 3]), role::PENETRABLE);
        assert_eq!(open.tag(1, [3, 3]), role::GEOMETRY);
        assert_eq!(open.tag(0, [1, 0]), role::GEOMETRY);
    }
}
