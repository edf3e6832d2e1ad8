//! Proof that cleaning helps: the paper's corruptions, its metrics, the classic methods a surveyor would otherwise
//! use, and the test protocol that compares them.
//!
//! - [`corrupt`]: PointCleanNet's Gaussian noise (per-axis σ = level·diag/√3), outliers (Gaussian offsets kept off
//!   the surface, or uniform in the grown box) with labels, directional scanner noise, area-uniform mesh sampling.
//! - [`metrics`]: Chamfer measure (squared, unit diagonal), RMSD, point-to-mesh distance, precision / recall / F1 / F2.
//! - [`baselines`]: statistical and radius outlier removal, CGAL-style jet smoothing, Digne & de Franchis' bilateral
//!   filter.
//! - [`quality`]: the protocol of `pointclean bench quality`, with Markdown, CSV and SVG ([`plot`]) output; learned
//!   cleaners plug in through [`quality::Cleaner`].
//!
//! This crate reads files through `pointclean-io` and searches through `pointclean-spatial`; the pipeline never
//! depends on it.
//!
//! ```
//! use pointclean_eval::{corrupt, metrics};
//! // A unit sphere, noisy: the Chamfer measure sees the noise.
//! let mut rng = pointclean_spatial::SplitMix64::new(1);
//! let sphere: Vec<[f64; 3]> = (0..2000)
//!     .map(|_| {
//!         let (z, t) = (rng.uniform() * 2.0 - 1.0, rng.uniform() * std::f64::consts::TAU);
//!         let r = (1.0 - z * z).sqrt();
//!         [r * t.cos(), r * t.sin(), z]
//!     })
//!     .collect();
//! let mut noisy = sphere.clone();
//! corrupt::add_gaussian_noise(&mut noisy, 0.01, 7);
//! let d = metrics::cloud_distances(&noisy, &sphere, None, 1);
//! assert!(d.chamfer > 0.0 && d.rmsd < 0.02);
//! ```
#![deny(missing_docs)]

pub mod als;
pub mod baselines;
pub mod corrupt;
use pointclean_spatial::linalg;
pub mod metrics;
pub mod plot;
pub mod quality;
