//! A trained network ready for inference: batch-norm folded, run by [`pointclean_model::Inference`] (plain
//! matmuls, fixed-size groups, so a patch's prediction is the same bits whichever batch it travels in).

use std::borrow::Cow;

use pointclean_model::{fresh, Config, Head, Inference, ModelFile, PcpNet, Stage, TrainingInfo, FORMAT_VERSION};

use crate::error::Result;

/// One network of the pipeline.
#[derive(Clone)]
pub struct Network {
    net: Inference,
    file: ModelFile,
    digest: String,
}

/// The default [`Settings::outlier_stn_points`](crate::Settings::outlier_stn_points): the outlier pass reads 32 of each patch's
/// rows in its input transform (17.5 instead of 25.6 MFLOP per patch for the shipped classifier, trained reading
/// all 128). Every F1 of the training-side outlier sets moves by at most 0.00015 (`docs/MODELS.md`); the
/// contamination check keeps the model's own reading, which its share was calibrated on.
pub const OUTLIER_STN_POINTS: usize = 32;

/// Patches cut and predicted per call (activations live per group inside [`Inference`], so this only sizes the
/// patch buffer: 512 × N × 3 floats).
const BATCH: usize = 512;

impl Network {
    /// Prepares `net` (as loaded with its `file`) for inference.
    pub fn new(net: &PcpNet, file: ModelFile) -> Result<Network> {
        let digest = crate::digest::sha256_hex(&serde_json::to_vec(&file).unwrap_or_default());
        Ok(Network {
            net: Inference::new(net)?,
            file,
            digest,
        })
    }

    /// The same network, identified by `digest` (the SHA-256 of its files, [`crate::models`]).
    pub fn with_digest(self, digest: String) -> Network {
        Network { digest, ..self }
    }

    /// SHA-256 (hex) of the model's files (JSON and weights) where it was loaded from them; else of its
    /// description and seed. A catalogue's manifest records it, so that every job runs the planned model.
    pub fn digest(&self) -> &str {
        &self.digest
    }

    /// A network of architecture `config` with seeded random weights, labelled untrained: for tests and speed
    /// measurements, never for cleaning.
    pub fn untrained(config: &Config, seed: u64) -> Result<Network> {
        let (net, _vars) = fresh(config, seed, &candle_core::Device::Cpu)?;
        let file = ModelFile {
            format_version: FORMAT_VERSION,
            config: config.clone(),
            training: TrainingInfo {
                untrained: true,
                ..TrainingInfo::default()
            },
        };
        let mut key = serde_json::to_vec(&file).unwrap_or_default();
        key.extend_from_slice(&seed.to_le_bytes());
        Ok(Network::new(&net, file)?.with_digest(crate::digest::sha256_hex(&key)))
    }

    /// The architecture.
    pub fn config(&self) -> &Config {
        &self.file.config
    }

    /// This network with its input transform reading `points` rows of each patch ([`Config::stn_points`]):
    /// itself where it reads as many already (or has no input transform), else a copy of its weights that does,
    /// its configuration saying so.
    pub fn reading_stn(&self, points: usize) -> Cow<'_, Network> {
        let mut file = self.file.clone();
        file.config.stn_points = Some(points);
        if file.config.qstn.is_none() || file.config.stn_reads() == self.config().stn_reads() {
            return Cow::Borrowed(self);
        }
        Cow::Owned(Network {
            net: self.net.reading_stn(Some(points)),
            file,
            digest: self.digest.clone(),
        })
    }

    /// Provenance (training data, untrained flag).
    pub fn file(&self) -> &ModelFile {
        &self.file
    }

    /// Patches per forward call.
    pub fn batch(&self) -> usize {
        BATCH
    }

    /// Which network.
    pub fn stage(&self) -> Stage {
        self.file.config.stage
    }

    /// The fraction of the run's patch radius this network's patches are cut at (1 unless it was trained on
    /// smaller balls, `patch_scale` in the training config).
    pub fn patch_scale(&self) -> f64 {
        self.file.training.patch_scale
    }

    /// Rows predicted per patch: N (dense) or 1 (centre).
    pub fn rows(&self) -> usize {
        match self.file.config.head {
            Head::Dense => self.file.config.points,
            Head::Center => 1,
        }
    }

    /// The matmul FLOPs one patch costs ([`Inference::flops_per_patch`]).
    pub fn flops_per_patch(&self) -> f64 {
        self.net.flops_per_patch()
    }

    /// Runs `patches` (`count` patches, `[count, N, 3]` f32) on `threads` threads; returns
    /// `count × rows() × outputs` values.
    pub fn predict(&self, patches: &[f32], count: usize, threads: usize) -> Vec<f32> {
        self.net.predict(patches, count, threads)
    }
}
