//! The networks: PointCleanNet's PCPNet-style outlier classifier and denoiser in candle, their presets
//! ([`Config::paper`], [`Config::fast`]), the paper's losses, their training ([`train`]) and weights on disk
//! ([`ModelFile`]: safetensors + JSON).
//!
//! Tensors in, tensors out: patches `[B, N, 3]` (cut by `pointclean-spatial`) go in; probabilities or displacements
//! in patch units come out. This crate does no file I/O beyond weights.
//!
//! ```
//! use candle_core::{Device, Tensor};
//! use pointclean_model::{fresh, Config, Head, Stage};
//! let config = Config::tiny(Stage::Denoise, Head::Center);
//! let (net, _vars) = fresh(&config, 1, &Device::Cpu).unwrap();
//! let patches = Tensor::zeros((2, config.points, 3), candle_core::DType::F32, &Device::Cpu).unwrap();
//! let out = net.forward_t(&patches, false).unwrap();
//! assert_eq!(out.prediction.dims(), &[2, 3]);
//! ```
#![deny(missing_docs)]

mod error;
pub mod infer;
pub mod loss;
pub mod ops;
mod pcpnet;
pub mod train;
mod weights;

pub use error::{Error, Result};
pub use infer::{gemm_gflops, Inference};
pub use pcpnet::{
    fresh, init_weights, parameter_count, quaternion_to_rotation, stn_rows, Config, Head, Output, PcpNet, Pooling,
    Stage,
};
pub use weights::{ModelFile, TrainingInfo, FORMAT_VERSION};
