//! Where networks come from: the default models embedded in the binary, or model files named by path.
//!
//! A model directory holds `outliers.json` + `outliers.safetensors` and/or `denoise.json` +
//! `denoise.safetensors` (the files `pointclean train` writes as `model.*`, renamed). `default` names the embedded
//! pair (`crates/pipeline/models/default`, trained as `docs/MODELS.md` records).

use std::path::{Path, PathBuf};

use candle_core::Device;
use pointclean_model::{ModelFile, Stage};

use crate::error::{Error, Result};
use crate::network::Network;

const DEFAULT_OUTLIERS_JSON: &[u8] = include_bytes!("../models/default/outliers.json");
const DEFAULT_OUTLIERS_WEIGHTS: &[u8] = include_bytes!("../models/default/outliers.safetensors");
const DEFAULT_DENOISE_JSON: &[u8] = include_bytes!("../models/default/denoise.json");
const DEFAULT_DENOISE_WEIGHTS: &[u8] = include_bytes!("../models/default/denoise.safetensors");

/// Which file a stage's network is read from.
fn stage_name(stage: Stage) -> &'static str {
    match stage {
        Stage::Outliers => "outliers",
        Stage::Denoise => "denoise",
    }
}

/// The embedded default network of `stage`.
pub fn default_network(stage: Stage) -> Result<Network> {
    let (json, weights) = match stage {
        Stage::Outliers => (DEFAULT_OUTLIERS_JSON, DEFAULT_OUTLIERS_WEIGHTS),
        Stage::Denoise => (DEFAULT_DENOISE_JSON, DEFAULT_DENOISE_WEIGHTS),
    };
    let (net, file) = ModelFile::from_bytes(json, weights.to_vec(), &Device::Cpu)?;
    check_stage(&file, stage, Path::new("default"))?;
    Ok(Network::new(&net, file)?.with_digest(crate::digest::model_digest(json, weights)))
}

fn check_stage(file: &ModelFile, stage: Stage, path: &Path) -> Result<()> {
    if file.config.stage != stage {
        return Err(Error::Options(format!(
            "{}: this is a {:?} network, not a {:?} one",
            path.display(),
            file.config.stage,
            stage
        )));
    }
    Ok(())
}

/// A network from a model file (its `.json` or `.safetensors`).
pub fn network_from_file(path: &Path, stage: Stage) -> Result<Network> {
    let (net, file) = ModelFile::load(path, &Device::Cpu)?;
    check_stage(&file, stage, path)?;
    let weights = path.with_extension("safetensors");
    let read = |p: &Path| {
        std::fs::read(p).map_err(|e| Error::File {
            path: p.to_path_buf(),
            source: e,
        })
    };
    let digest = crate::digest::model_digest(&read(&weights.with_extension("json"))?, &read(&weights)?);
    Ok(Network::new(&net, file)?.with_digest(digest))
}

/// The network of `stage` from a model name or directory: `default` (embedded), or a directory holding
/// `outliers.*` / `denoise.*`.
pub fn network(model: &str, stage: Stage) -> Result<Network> {
    if model == "default" {
        return default_network(stage);
    }
    let dir = PathBuf::from(model);
    if !dir.is_dir() {
        return Err(Error::Options(format!(
            "{model}: no such model (give `default` or a directory holding outliers.json / denoise.json)"
        )));
    }
    let path = dir.join(format!("{}.json", stage_name(stage)));
    if !path.exists() {
        return Err(Error::Options(format!(
            "{}: the model directory has no {} network",
            dir.display(),
            stage_name(stage)
        )));
    }
    network_from_file(&path, stage)
}
