//! The cleaning pipeline: read → tile → outlier network → decision → denoising passes with inflation → merge, as
//! worker stages joined by bounded channels. The only crate that spawns long-lived threads.
//!
//! - [`clean_points`] runs the same on points in memory (the Python package), returning arrays.
//! - [`catalogue`] cleans many adjacent files as one cloud, in one process or as planned jobs.
//! - [`clean_file`] streams a file of any size through the stages in bounded memory and writes every point, in
//!   input order, with its new position and classification ([`run`] module doc: stages, memory, scratch).
//! - [`clean_tile`] / [`clean_cloud`] are the per-tile algorithm ([`tile`] module doc: what a result depends on,
//!   the halo that makes tiles exact, determinism). Its rules live a module each: `settings` (the parameters and
//!   their defaults), `checks` (whole-cloud checks before the tiles: noise-free, contaminated), `schedule` (passes,
//!   steps, patch scales and jet weights keyed on the noise), `noise` (the noise estimate), `outlier_tests`
//!   (isolation, off-surface, spacing), `predict` (one network over a tile: patch centres, coverage, centre
//!   weights), `inflation` (the k = 100 neighbourhoods), `reach` (the halo), [`airborne`] and [`height_fit`] (the
//!   airborne path: roles, noise columns, the surface fit).
//! - [`Network`] wraps a trained model for inference; [`models`] finds the embedded default or a model directory.
//!
//! The output does not depend on the tile size or the thread count: neighbourhoods are exact, every random draw is
//! keyed by original index, every sum runs in original-index order.
#![deny(missing_docs)]

pub mod airborne;
mod cancel;
pub mod catalogue;
mod checks;
mod denoise;
pub mod digest;
mod error;
pub mod height_fit;
mod inflation;
pub mod models;
mod network;
mod noise;
mod outlier_tests;
mod predict;
mod reach;
mod results;
pub mod run;
mod schedule;
mod settings;
pub mod tile;

pub use cancel::Cancel;
pub use checks::{ContaminationCheck, NoiseFreeCheck, CONTAMINATION_PROBES, NOISE_FREE_KEY, NOISE_FREE_SHARE};
pub use error::{one_line, Error, Result};
pub use network::{Network, OUTLIER_STN_POINTS};
pub use noise::{noise_estimate, NoiseEstimate, NOISE_NEIGHBOURS, WIDE_NOISE_RADIUS};
pub use outlier_tests::{
    isolated_points, off_surface_points, SpacingTest, CONTAMINATED_SHARE, ISOLATION_FACTOR, ISOLATION_K,
    ISOLATION_REFERENCE, SPACING_FACTOR, SPACING_K, SURFACE_FACTOR, SURFACE_NEIGHBOURS,
};
pub use pointclean_io::memory::MemoryCloud;
pub use predict::{CENTRE_WEIGHT, COVERAGE};
pub use reach::Reach;
pub use run::{
    clean_file, clean_points, peak_rss, AirborneMode, AirborneReport, CleanOptions, CleanedPoints, Event,
    OutlierCounts, OutlierMode, Report, NOISE_CLASSES, SCORE_ATTRIBUTE,
};
pub use schedule::{Knot, PassSchedule, PointPlan, SparseJet, ThinWalls, JET_NEIGHBOURS, SPARSE_JET, THIN_WALLS};
pub use settings::{Networks, Settings};
pub use tile::{clean_cloud, clean_tile, outlier_scores_at, Cleaned, TileInput, TileStats};
