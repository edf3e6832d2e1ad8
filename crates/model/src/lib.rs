//! The networks: PCPNet-style outlier classifier and denoiser (PointCleanNet), their presets, weights and
//! training. Tensors in, tensors out: this crate does no file I/O beyond loading and saving weights.
//!
//! Its contents arrive with the model issue (#4); until then it holds no code.
