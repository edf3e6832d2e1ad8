//! The cleaning pipeline: read → tile → outlier network → decision → denoising passes with inflation → merge, as
//! worker stages joined by bounded channels. The only crate that spawns long-lived threads.
//!
//! - [`clean_file`] streams a file of any size through the stages in bounded memory and writes every point, in
//!   input order, with its new position and classification ([`run`] module doc: stages, memory, scratch).
//! - [`clean_tile`] / [`clean_cloud`] are the per-tile algorithm ([`tile`] module doc: what a result depends on,
//!   the halo that makes tiles exact, determinism).
//! - [`Network`] wraps a trained model for inference; [`models`] finds the embedded default or a model directory.
//!
//! The output does not depend on the tile size or the thread count: neighbourhoods are exact, every random draw is
//! keyed by original index, every sum runs in original-index order.
#![deny(missing_docs)]

pub mod airborne;
mod cancel;
mod error;
pub mod height_fit;
pub mod models;
mod network;
mod results;
pub mod run;
pub mod tile;

pub use cancel::Cancel;
pub use error::{Error, Result};
pub use network::Network;
pub use run::{
    clean_file, peak_rss, AirborneMode, AirborneReport, CleanOptions, Event, OutlierCounts, OutlierMode, Report,
    NOISE_CLASSES, SCORE_ATTRIBUTE,
};
pub use tile::{
    clean_cloud, clean_tile, isolated_points, noise_estimate, off_surface_points, outlier_scores_at, Cleaned,
    ContaminationCheck, Knot, Networks, NoiseEstimate, NoiseFreeCheck, PassSchedule, Reach, Settings, SpacingTest,
    SparseJet, TileInput, TileStats, CENTRE_WEIGHT, CONTAMINATED_SHARE, COVERAGE, ISOLATION_FACTOR, ISOLATION_K,
    ISOLATION_REFERENCE, JET_NEIGHBOURS, NOISE_FREE_KEY, NOISE_FREE_SHARE, NOISE_NEIGHBOURS, SPACING_FACTOR, SPACING_K,
    SPARSE_JET, SURFACE_FACTOR, SURFACE_NEIGHBOURS, WIDE_NOISE_RADIUS,
};
