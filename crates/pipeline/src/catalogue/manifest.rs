//! The manifest (`plan.json`): what a catalogue run decided from its scan, the inputs' digests, the model's and
//! the jobs, each a file or a part of one ([`Part`]) with the neighbours its halo reads. A job run from it cleans
//! its points exactly as the whole catalogue would ([`super::run_job`]).

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::index::FileIndex;
use crate::digest::file_digest;
use crate::error::{Error, Result};
use crate::run::{CleanOptions, Event, OutlierMode, Part, Prepared};
use crate::settings::Networks;

/// The manifest's format; a manifest of another is refused.
pub const MANIFEST_FORMAT: u32 = 2;

/// A catalogue's plan (see the module doc).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Manifest {
    /// [`MANIFEST_FORMAT`].
    pub format: u32,
    /// The pointclean version that wrote it.
    pub version: String,
    /// Each input's size and digest, as `prepared.files`.
    pub inputs: Vec<InputDigest>,
    /// The run's decisions: files, settings, roles, halo, the run-wide report.
    pub prepared: Prepared,
    /// What the outputs hold.
    pub output: OutputSettings,
    /// The networks the jobs must run.
    pub models: ModelRecord,
    /// The jobs: one per input, or one per part of an input split by the plan's job size.
    pub jobs: Vec<Job>,
}

/// An input's size and SHA-256 when it was planned.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct InputDigest {
    /// Bytes.
    pub bytes: u64,
    /// SHA-256, hex.
    pub sha256: String,
}

/// The options that decide what an output holds (everything else a job needs is in [`Prepared`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OutputSettings {
    /// Outlier handling; `None`: by the output's format.
    pub outliers: Option<OutlierMode>,
    /// Class of outliers in classify mode.
    pub noise_class: u8,
    /// Withheld flag on outliers.
    pub withheld: bool,
    /// The score attribute.
    pub scores: bool,
    /// Points already classified as noise pass through.
    pub skip_classified: bool,
}

impl OutputSettings {
    /// The output settings of `options`.
    pub fn of(options: &CleanOptions) -> OutputSettings {
        OutputSettings {
            outliers: options.outliers,
            noise_class: options.noise_class,
            withheld: options.withheld,
            scores: options.scores,
            skip_classified: options.skip_classified,
        }
    }

    /// `options` with these output settings.
    pub fn apply(&self, options: &CleanOptions) -> CleanOptions {
        CleanOptions {
            outliers: self.outliers,
            noise_class: self.noise_class,
            withheld: self.withheld,
            scores: self.scores,
            skip_classified: self.skip_classified,
            ..options.clone()
        }
    }
}

/// The networks of a plan: how the caller named them (opaque here, e.g. the CLI's `--model` flags) and their
/// digests ([`crate::Network::digest`]); `None` where a stage does not run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelRecord {
    /// How the caller names the model, to load it again.
    pub source: serde_json::Value,
    /// Digest of the outlier network.
    pub outliers: Option<String>,
    /// Digest of the denoiser.
    pub denoise: Option<String>,
}

impl ModelRecord {
    /// The record of `networks`, named by `source`.
    pub fn of(networks: &Networks, source: serde_json::Value) -> ModelRecord {
        ModelRecord {
            source,
            outliers: networks.outliers.map(|n| n.digest().to_string()),
            denoise: networks.denoise.map(|n| n.digest().to_string()),
        }
    }

    /// Refuses `networks` unless they are the planned ones.
    pub fn check(&self, networks: &Networks) -> Result<()> {
        let now = ModelRecord::of(networks, self.source.clone());
        if now != *self {
            return Err(Error::Plan(format!(
                "the networks loaded ({:?} / {:?}) are not the planned ones ({:?} / {:?}); plan again or give the \
                 planned model",
                now.outliers, now.denoise, self.outliers, self.denoise
            )));
        }
        Ok(())
    }
}

/// One job: an input (or a part of it), its output, and the other inputs its halo reads.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Job {
    /// Index into the manifest's inputs.
    pub input: usize,
    /// Where its output goes (a part's job writes its results beside it; the last part done writes it).
    pub output: PathBuf,
    /// The other inputs within the halo of it (indices).
    pub neighbours: Vec<usize>,
    /// The part of the input this job cleans; `None`: the whole file.
    pub part: Option<Part>,
}

/// Scans `inputs` as one catalogue (in path order; each with its output in `outputs`) and plans one job per
/// file, or, with `job_points`, one per part of about that many points for the files holding more.
/// `model_source` is how the caller names the model ([`ModelRecord::source`]).
#[allow(clippy::too_many_arguments)]
pub fn plan(
    inputs: &[PathBuf],
    outputs: &[PathBuf],
    networks: &Networks,
    options: &CleanOptions,
    job_points: Option<u64>,
    model_source: serde_json::Value,
    progress: &(dyn Fn(Event) + Sync),
) -> Result<Manifest> {
    let super::Ready {
        inputs,
        outputs,
        prepared,
        neighbours,
    } = super::ready(inputs, outputs, networks, options, progress)?;
    let digests = inputs
        .iter()
        .map(|p| file_digest(p).map(|(bytes, sha256)| InputDigest { bytes, sha256 }))
        .collect::<Result<Vec<_>>>()?;
    let index = FileIndex::new(&prepared.files, prepared.halo);
    let mut jobs = Vec::new();
    for (input, (output, neighbours)) in outputs.into_iter().zip(neighbours).enumerate() {
        let file = &prepared.files[input];
        let parts = match (job_points, file.bounds(), &prepared.settings) {
            (Some(n), Some(b), Some(_)) if file.cleaned > n => Part::split(b, file.cleaned, n)?,
            _ => Vec::new(),
        };
        if parts.len() < 2 {
            jobs.push(Job {
                input,
                output,
                neighbours,
                part: None,
            });
            continue;
        }
        for part in parts {
            jobs.push(Job {
                input,
                output: output.clone(),
                neighbours: index.near(part.cells()?.bounds(), input),
                part: Some(part),
            });
        }
    }
    Ok(Manifest {
        format: MANIFEST_FORMAT,
        version: env!("CARGO_PKG_VERSION").to_string(),
        inputs: digests,
        prepared,
        output: OutputSettings::of(options),
        models: ModelRecord::of(networks, model_source),
        jobs,
    })
}

impl Manifest {
    /// Writes the manifest to `path` (complete or not at all).
    pub fn write(&self, path: &Path) -> Result<()> {
        let text = serde_json::to_string_pretty(self).map_err(|e| Error::Internal(e.to_string()))? + "\n";
        Ok(pointclean_io::write_atomically(path, text.as_bytes())?)
    }

    /// Reads a manifest.
    pub fn read(path: &Path) -> Result<Manifest> {
        let text = std::fs::read(path).map_err(|e| Error::File {
            path: path.to_path_buf(),
            source: e,
        })?;
        let m: Manifest = serde_json::from_slice(&text)
            .map_err(|e| Error::Plan(format!("{}: not a pointclean plan ({e})", path.display())))?;
        if m.format != MANIFEST_FORMAT {
            return Err(Error::Plan(format!(
                "{}: plan format {} (this build reads {MANIFEST_FORMAT}); plan again",
                path.display(),
                m.format
            )));
        }
        // Each input: one job for the whole file, or jobs that are all parts of it.
        let mixed = |k: usize| {
            let jobs: Vec<&Job> = m.jobs.iter().filter(|j| j.input == k).collect();
            jobs.len() > 1 && jobs.iter().any(|j| j.part.is_none())
        };
        if m.inputs.len() != m.prepared.files.len()
            || m.jobs.iter().any(|j| j.input >= m.inputs.len())
            || (0..m.inputs.len()).any(mixed)
        {
            return Err(Error::Plan(format!(
                "{}: the plan's inputs and jobs disagree",
                path.display()
            )));
        }
        Ok(m)
    }

    /// Job `n`, or an error naming the range.
    pub fn job(&self, n: usize) -> Result<&Job> {
        self.jobs.get(n).ok_or_else(|| {
            Error::Plan(format!(
                "job {n}: the plan has {} job(s), numbered 0 to {}",
                self.jobs.len(),
                self.jobs.len().saturating_sub(1)
            ))
        })
    }
}
