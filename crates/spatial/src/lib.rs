//! Where points are: neighbour search, the patches the networks consume, and the tiling with halos that lets a
//! file larger than memory stream through bounded-memory stages.
//!
//! - [`PointIndex`]: k-NN and radius queries (a `kiddo` k-d tree), results sorted by (distance, index) so they equal
//!   brute force, batch queries independent of the thread count.
//! - [`Cloud`]: a tile's (or a small cloud's) points with *exact* `f64` queries over an `f32` tile-local index,
//!   ties broken by original index; [`Cloud::patches`] cuts PointCleanNet patches into a [`PatchBatch`]
//!   (`[B, N, 3]` f32), subsampled reproducibly from the global seed and each centre's original index;
//!   [`KnnGrid`] answers a tile's many k-nearest queries of one k as [`Cloud::knn`] does, from a uniform grid.
//! - [`RadiusPolicy`]: relative to the diagonal, absolute, or `Auto` from the density.
//! - [`Tiling`]: an XY or XYZ grid whose tiles have a core (each point in exactly one) and a halo (the halo rule in
//!   its module doc says how wide a halo makes results exact on core points).
//! - [`SpillWriter`] / [`Spill`]: out-of-core binning into zstd-compressed per-tile files; [`Spill::load`] returns a
//!   tile's core and halo.
//! - [`linalg`]: the little geometry the fits need (3×3 symmetric eigendecomposition, covariance, small solves);
//!   [`Jet`]: the local degree-2 jet they fit.
//! - [`par_map`]: the scoped-thread map every batch call of the workspace runs on ([`par_map_with`]: with a
//!   scratch state per thread).
//!
//! This crate knows coordinates and original indices; it knows nothing of networks or of file attributes. Its
//! parallel batch calls use scoped threads inside the call; long-lived workers belong to the pipeline.
//!
//! ```
//! use pointclean_spatial::{Cloud, PatchOptions, PatchShape, PatchBatch};
//! // A 10 × 10 grid of points, 1 apart.
//! let xyz: Vec<[f64; 3]> = (0..100).map(|i| [(i % 10) as f64, (i / 10) as f64, 0.0]).collect();
//! let cloud = Cloud::new(xyz, (0..100).collect());
//! let options = PatchOptions { points: 8, shape: PatchShape::Ball { radius: 1.5 }, seed: 7 };
//! let mut batch = PatchBatch::default();
//! cloud.patches(&[55], &options, 1, &mut batch);
//! assert_eq!(batch.counts, [8]); // 9 points within 1.5, subsampled to 8
//! assert!(batch.xyz.iter().all(|v| v.abs() <= 1.0)); // centred and scaled by the radius
//! ```
#![deny(missing_docs)]

mod cloud;
mod error;
mod grid;
mod jet;
pub mod linalg;
mod neighbours;
mod par;
mod patch;
mod radius;
mod rng;
mod spill;
mod tiling;

pub use cloud::{Cloud, Near};
pub use error::{Error, Result};
pub use grid::{KnnGrid, KnnScratch};
pub use jet::Jet;
pub use neighbours::{brute, Coord, Neighbour, Neighbourhoods, PointIndex};
pub use par::{par_map, par_map_with};
pub use patch::{patch_rng, PatchBatch, PatchOptions, PatchShape, PADDING};
pub use radius::{auto_radius, RadiusChoice, RadiusPolicy};
pub use rng::SplitMix64;
pub use spill::{Spill, SpillWriter, TilePoints, SPILL_PREFIX};
pub use tiling::{Bounds, GridMode, TileBudget, TileId, Tiling};
