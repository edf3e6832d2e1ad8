//! Weights on disk: `NAME.safetensors` (the variables, keys = module paths) beside `NAME.json` (a [`ModelFile`]:
//! the architecture, how the patches were cut, what it was trained on, the git revision).

use std::path::{Path, PathBuf};

use candle_core::{DType, Device};
use candle_nn::{VarBuilder, VarMap};
use serde::{Deserialize, Serialize};

use crate::pcpnet::{Config, PcpNet};
use crate::{Error, Result};

/// Version of the JSON layout.
pub const FORMAT_VERSION: u32 = 1;

/// How a model was trained, stored with it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainingInfo {
    /// Training shapes / files.
    pub data: Vec<String>,
    /// Validation shapes / files.
    pub validation: Vec<String>,
    /// Patch radius policy used in training (`relative:0.05`, `auto`...).
    pub radius: String,
    /// Patches were cut at this fraction of `radius` (scans: of their `auto` radius); inference does the same.
    #[serde(default = "one")]
    pub patch_scale: f64,
    /// How clouds were normalised (`unit-diagonal`).
    pub normalisation: String,
    /// Noise levels (fractions of the diagonal) trained on.
    pub noise_levels: Vec<f64>,
    /// Outlier fractions trained on.
    pub outlier_fractions: Vec<f64>,
    /// The training options, as JSON.
    pub options: serde_json::Value,
    /// `git rev-parse HEAD` of the tree that trained it, if known.
    pub git_revision: Option<String>,
    /// True for weights that were never trained (tests only; never shipped as a default).
    pub untrained: bool,
}

fn one() -> f64 {
    1.0
}

impl Default for TrainingInfo {
    fn default() -> TrainingInfo {
        TrainingInfo {
            data: vec![],
            validation: vec![],
            radius: String::new(),
            patch_scale: 1.0,
            normalisation: String::new(),
            noise_levels: vec![],
            outlier_fractions: vec![],
            options: serde_json::Value::Null,
            git_revision: None,
            untrained: false,
        }
    }
}

/// The JSON beside the weights.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelFile {
    /// [`FORMAT_VERSION`].
    pub format_version: u32,
    /// Architecture.
    pub config: Config,
    /// Provenance.
    pub training: TrainingInfo,
}

fn json_path(weights: &Path) -> PathBuf {
    weights.with_extension("json")
}

impl ModelFile {
    /// Writes `weights` (a `.safetensors` path) and the JSON beside it.
    pub fn save(vars: &VarMap, config: &Config, training: &TrainingInfo, weights: &Path) -> Result<()> {
        vars.save(weights)?;
        let file = ModelFile {
            format_version: FORMAT_VERSION,
            config: config.clone(),
            training: training.clone(),
        };
        let text = serde_json::to_string_pretty(&file).expect("model file serialises");
        let jp = json_path(weights);
        std::fs::write(&jp, text).map_err(|e| Error::Io { path: jp, source: e })
    }

    /// Reads a model from `path` (its `.safetensors` or its `.json`).
    pub fn load(path: &Path, device: &Device) -> Result<(PcpNet, ModelFile)> {
        let weights = path.with_extension("safetensors");
        let jp = json_path(&weights);
        let json = std::fs::read(&jp).map_err(|e| Error::Io {
            path: jp.clone(),
            source: e,
        })?;
        let bytes = std::fs::read(&weights).map_err(|e| Error::Io {
            path: weights.clone(),
            source: e,
        })?;
        ModelFile::from_bytes(&json, bytes, device).map_err(|e| match e {
            Error::Format { message, .. } => Error::Format { path: jp, message },
            e => e,
        })
    }

    /// Builds a model from its JSON and safetensors bytes (for weights embedded in a binary).
    pub fn from_bytes(json: &[u8], weights: Vec<u8>, device: &Device) -> Result<(PcpNet, ModelFile)> {
        let file: ModelFile = serde_json::from_slice(json).map_err(|e| Error::Format {
            path: PathBuf::from("<model json>"),
            message: e.to_string(),
        })?;
        if file.format_version != FORMAT_VERSION {
            return Err(Error::Format {
                path: PathBuf::from("<model json>"),
                message: format!(
                    "format version {} (this build reads {FORMAT_VERSION})",
                    file.format_version
                ),
            });
        }
        let vb = VarBuilder::from_buffered_safetensors(weights, DType::F32, device)?;
        let net = PcpNet::new(&file.config, vb)?;
        Ok((net, file))
    }
}
