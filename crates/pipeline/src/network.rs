//! A trained network ready for inference: batch-norm folded, fixed-size batches (so that a patch's prediction is
//! the same bits whichever batch it travels in), predictions per patch row.

use candle_core::{Device, Tensor};
use pointclean_model::{Config, Head, ModelFile, PcpNet, Stage};

use crate::error::Result;

/// One network of the pipeline.
pub struct Network {
    net: PcpNet,
    file: ModelFile,
    batch: usize,
}

/// Bytes of activations one batch may take (the batch size follows from the widest layer).
const BATCH_BYTES: usize = 48 << 20;

impl Network {
    /// Prepares `net` (as loaded with its `file`) for inference.
    pub fn new(net: &PcpNet, file: ModelFile) -> Result<Network> {
        let c = &file.config;
        let widest = c
            .qstn
            .iter()
            .flat_map(|(a, _)| a.iter())
            .chain(c.fstn.iter().flat_map(|(a, _)| a.iter()))
            .chain(&c.local)
            .chain(&c.global)
            .chain(&c.head_widths)
            .copied()
            .max()
            .unwrap_or(64)
            .max(c.global.last().copied().unwrap_or(0) + c.local.last().copied().unwrap_or(0));
        let batch = (BATCH_BYTES / (c.points * widest * 4 * 4).max(1)).clamp(4, 256);
        Ok(Network {
            net: net.folded()?,
            file,
            batch,
        })
    }

    /// The architecture.
    pub fn config(&self) -> &Config {
        &self.file.config
    }

    /// Provenance (training data, untrained flag).
    pub fn file(&self) -> &ModelFile {
        &self.file
    }

    /// Patches per forward call.
    pub fn batch(&self) -> usize {
        self.batch
    }

    /// Which network.
    pub fn stage(&self) -> Stage {
        self.file.config.stage
    }

    /// Rows predicted per patch: N (dense) or 1 (centre).
    pub fn rows(&self) -> usize {
        match self.file.config.head {
            Head::Dense => self.file.config.points,
            Head::Center => 1,
        }
    }

    /// Runs `patches` (`count` patches, `[count, N, 3]` f32, `count ≤ batch()`), zero-padded to a full batch;
    /// returns `count × rows() × outputs` values.
    pub fn predict(&self, patches: &[f32], count: usize) -> Result<Vec<f32>> {
        let n = self.file.config.points;
        assert!(count <= self.batch && patches.len() == count * n * 3);
        let mut full = patches.to_vec();
        full.resize(self.batch * n * 3, 0.0);
        let x = Tensor::from_vec(full, (self.batch, n, 3), &Device::Cpu)?;
        let y = self
            .net
            .forward_t(&x, false)?
            .prediction
            .flatten_all()?
            .to_vec1::<f32>()?;
        let per = self.rows() * self.file.config.outputs();
        Ok(y[..count * per].to_vec())
    }
}
