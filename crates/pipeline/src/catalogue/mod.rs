//! Catalogues: adjacent files cleaned as one cloud. The files are scanned one after another as if concatenated
//! (a point's index is its file's offset plus its index in the file, so every random draw is the one the merged
//! cloud gets), one set of settings is decided for all of them ([`run::prepare`]), and each file is then cleaned
//! on its own with its halo read from the files whose bounds its halo reaches ([`index`], an R-tree): its output
//! is, point for point, the merged cloud's cleaned and split again, with its own header, VLRs and order.
//!
//! The same split makes a catalogue a set of independent jobs for an engine that already exists (GNU parallel,
//! Slurm, Kubernetes): [`plan`] writes the decisions and the jobs into a [`Manifest`], [`run_job`] runs one of
//! them anywhere the files are visible, and [`status`] says which are done (`docs/DISTRIBUTED.md`).

use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::Serialize;

use crate::error::{Error, Result};
use crate::run::{self, peak_rss, CleanOptions, Event, Report};
use crate::settings::Networks;

pub mod index;
mod job;
mod manifest;

pub use job::{run_job, status, JobOutcome, JobRecord, JobState, JobStatus, OutputStatus, PlanStatus};
pub use manifest::{plan, InputDigest, Job, Manifest, ModelRecord, OutputSettings, MANIFEST_FORMAT};

/// What a catalogue run did: each file's report, and the totals.
#[derive(Debug, Clone, Default, Serialize)]
pub struct CatalogueReport {
    /// Each file's report, in the run's order.
    pub files: Vec<Report>,
    /// Points read, over every file.
    pub points_in: u64,
    /// Points written.
    pub points_out: u64,
    /// Outliers found.
    pub outliers: u64,
    /// Points moved.
    pub moved: u64,
    /// Points loaded into tiles (cores and halos) per point cleaned, over every file.
    pub halo_overhead: f64,
    /// Seconds of the scan of every file (settings decided once for all).
    pub scan_seconds: f64,
    /// Seconds in all.
    pub seconds: f64,
    /// Points read per second, in all.
    pub points_per_second: f64,
    /// Peak resident memory of the process, bytes (Linux).
    pub peak_rss_bytes: Option<u64>,
}

/// The output of each input in `dir`: its file name there. Two inputs with one name, or an output that is an
/// input, are refused.
pub fn outputs_in(dir: &Path, inputs: &[PathBuf]) -> Result<Vec<PathBuf>> {
    let mut seen = std::collections::BTreeMap::new();
    inputs
        .iter()
        .map(|input| {
            let name = input
                .file_name()
                .ok_or_else(|| Error::Options(format!("{}: not a file name", input.display())))?;
            if let Some(other) = seen.insert(name.to_owned(), input) {
                return Err(Error::Options(format!(
                    "{} and {}: both would be written to {}; give the files distinct names",
                    other.display(),
                    input.display(),
                    dir.join(name).display()
                )));
            }
            let out = dir.join(name);
            if inputs.iter().any(|i| pointclean_io::same_file(i, &out)) {
                return Err(Error::Options(format!(
                    "{}: the output directory holds the inputs; refusing to overwrite them",
                    dir.display()
                )));
            }
            Ok(out)
        })
        .collect()
}

/// The inputs in the order a catalogue takes them (by path, whatever the order given), each with its output.
pub fn ordered(inputs: &[PathBuf], outputs: &[PathBuf]) -> Result<(Vec<PathBuf>, Vec<PathBuf>)> {
    if inputs.len() != outputs.len() || inputs.is_empty() {
        return Err(Error::Options(format!(
            "{} inputs and {} outputs: one output per input",
            inputs.len(),
            outputs.len()
        )));
    }
    let mut pairs: Vec<(PathBuf, PathBuf)> = inputs.iter().cloned().zip(outputs.iter().cloned()).collect();
    pairs.sort();
    if let Some(w) = pairs.windows(2).find(|w| w[0].0 == w[1].0) {
        return Err(Error::Options(format!("{}: given twice", w[0].0.display())));
    }
    Ok(pairs.into_iter().unzip())
}

/// A catalogue ready to clean: the inputs in path order with their outputs, each request checked, the run's
/// decisions, and each file's neighbours.
pub(crate) struct Ready {
    pub inputs: Vec<PathBuf>,
    pub outputs: Vec<PathBuf>,
    pub prepared: run::Prepared,
    pub neighbours: Vec<Vec<usize>>,
}

/// Orders and checks `inputs` / `outputs`, scans them as one cloud and finds each file's neighbours: what a
/// catalogue run and a plan share.
pub(crate) fn ready(
    inputs: &[PathBuf],
    outputs: &[PathBuf],
    networks: &Networks,
    options: &CleanOptions,
    progress: &(dyn Fn(Event) + Sync),
) -> Result<Ready> {
    let (inputs, outputs) = ordered(inputs, outputs)?;
    for (i, o) in inputs.iter().zip(&outputs) {
        run::check_request(i, o, networks, options)?;
    }
    let prepared = run::prepare(&inputs, networks, options, progress)?;
    let neighbours = index::neighbours(&prepared.files, prepared.halo);
    Ok(Ready {
        inputs,
        outputs,
        prepared,
        neighbours,
    })
}

/// Cleans `inputs` as one cloud into `outputs` (one per input; see the module doc). Each output appears only
/// when it is complete; on an error the files finished before it stay, whole.
pub fn clean_catalogue(
    inputs: &[PathBuf],
    outputs: &[PathBuf],
    networks: &Networks,
    options: &CleanOptions,
    progress: &(dyn Fn(Event) + Sync),
) -> Result<CatalogueReport> {
    let start = Instant::now();
    let Ready {
        inputs,
        outputs,
        prepared,
        neighbours,
    } = ready(inputs, outputs, networks, options, progress)?;
    let mut total = CatalogueReport {
        scan_seconds: prepared.report.seconds.scan,
        ..CatalogueReport::default()
    };
    let (mut loaded, mut cleaned) = (0.0, 0u64);
    for k in 0..inputs.len() {
        let report = run::clean_input(&prepared, k, &neighbours[k], &outputs[k], networks, options, progress)?;
        let core = prepared.files[k].cleaned;
        loaded += report.halo_overhead * core as f64;
        cleaned += core;
        total.points_in += report.points_in;
        total.points_out += report.points_out;
        total.outliers += report.outliers;
        total.moved += report.moved;
        progress(Event::FileDone {
            done: k + 1,
            files: inputs.len(),
            report: Box::new(report.clone()),
        });
        total.files.push(report);
    }
    total.halo_overhead = if cleaned > 0 { loaded / cleaned as f64 } else { 1.0 };
    total.seconds = start.elapsed().as_secs_f64();
    total.points_per_second = total.points_in as f64 / total.seconds.max(1e-9);
    total.peak_rss_bytes = peak_rss();
    Ok(total)
}
