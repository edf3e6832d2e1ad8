//! One job of a manifest: run where the files are visible, written atomically, recorded beside its output
//! (`OUTPUT.done.json`: the job's key, the output's digest, its report). A job whose record matches its key and
//! whose output still has the recorded digest is done: running it again does nothing, so a preempted or retried
//! job is safe. The key is the SHA-256 of everything that decides the output (the inputs it reads and their
//! digests, the settings, the output options, the networks): planning the same catalogue again gives the same
//! keys, and a changed input or setting makes the job stale.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::manifest::Manifest;
use crate::digest::{file_digest, sha256_hex};
use crate::error::{Error, Result};
use crate::run::{self, CleanOptions, Event, Report};
use crate::settings::Networks;

/// What a finished job leaves beside its output.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct JobRecord {
    /// The job's number in its plan.
    pub job: usize,
    /// The job's key (see the module doc).
    pub key: String,
    /// The output's size and SHA-256.
    pub output_bytes: u64,
    /// SHA-256 of the output, hex.
    pub output_sha256: String,
    /// The run's report.
    pub report: Report,
}

/// What [`run_job`] did.
#[derive(Debug, Clone)]
pub enum JobOutcome {
    /// The job ran; its record.
    Ran(Box<JobRecord>),
    /// It was done already (same key, same output): nothing was written.
    AlreadyDone(Box<JobRecord>),
}

/// Where a job stands.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum JobState {
    /// Its output and record match the plan.
    Done,
    /// No output or no record.
    Missing,
    /// An output or record that does not match the plan (the reason).
    Stale(String),
}

/// A job's state, for `plan --status`.
#[derive(Debug, Clone, Serialize)]
pub struct JobStatus {
    /// The job's number.
    pub job: usize,
    /// Its input.
    pub input: PathBuf,
    /// Its output.
    pub output: PathBuf,
    /// Where it stands.
    pub state: JobState,
    /// Points in and out, removed, from its record (done jobs).
    pub counts: Option<[u64; 3]>,
}

/// The record's path beside `output`.
pub fn record_path(output: &Path) -> PathBuf {
    let mut name = output.file_name().unwrap_or_default().to_os_string();
    name.push(".done.json");
    output.with_file_name(name)
}

/// The key of job `n` (see the module doc).
fn key(m: &Manifest, n: usize) -> Result<String> {
    let job = m.job(n)?;
    let reads: Vec<usize> = std::iter::once(job.input)
        .chain(job.neighbours.iter().copied())
        .collect();
    let files: Vec<_> = reads.iter().map(|&k| (&m.prepared.files[k], &m.inputs[k])).collect();
    let what = serde_json::json!({
        "format": m.format,
        "job": job,
        "files": files,
        "settings": m.prepared.settings,
        "rules": m.prepared.rules,
        "halo": m.prepared.halo,
        "passed_through": m.prepared.report.passed_through,
        "output": m.output,
        "models": [&m.models.outliers, &m.models.denoise],
    });
    Ok(sha256_hex(what.to_string().as_bytes()))
}

fn read_record(output: &Path) -> Option<JobRecord> {
    serde_json::from_slice(&std::fs::read(record_path(output)).ok()?).ok()
}

/// The state of job `n` on disk, and its record where it is done.
fn state(m: &Manifest, n: usize) -> Result<(JobState, Option<JobRecord>)> {
    let job = m.job(n)?;
    if !job.output.exists() {
        return Ok((JobState::Missing, None));
    }
    let Some(record) = read_record(&job.output) else {
        return Ok((JobState::Missing, None));
    };
    if record.key != key(m, n)? || record.job != n {
        return Ok((JobState::Stale("planned with other inputs or settings".into()), None));
    }
    let (bytes, sha) = file_digest(&job.output)?;
    if bytes != record.output_bytes || sha != record.output_sha256 {
        return Ok((JobState::Stale("the output changed after it was written".into()), None));
    }
    let r = &record.report;
    let input = &m.prepared.files[job.input];
    if r.points_in != input.points || r.points_out + r.removed != r.points_in {
        return Ok((
            JobState::Stale(format!(
                "counts do not add up: {} in (the input has {}), {} out + {} removed",
                r.points_in, input.points, r.points_out, r.removed
            )),
            None,
        ));
    }
    Ok((JobState::Done, Some(record)))
}

/// Runs job `n` of `m` (see the module doc) with `networks`, which must be the planned ones; `options` gives the
/// machine's threads, memory and scratch (the rest comes from the plan).
pub fn run_job(
    m: &Manifest,
    n: usize,
    networks: &Networks,
    options: &CleanOptions,
    progress: &(dyn Fn(Event) + Sync),
) -> Result<JobOutcome> {
    let job = m.job(n)?;
    m.models.check(networks)?;
    if let (JobState::Done, Some(record)) = state(m, n)? {
        return Ok(JobOutcome::AlreadyDone(Box::new(record)));
    }
    for k in std::iter::once(job.input).chain(job.neighbours.iter().copied()) {
        let path = &m.prepared.files[k].path;
        let (bytes, sha256) = file_digest(path)?;
        if bytes != m.inputs[k].bytes || sha256 != m.inputs[k].sha256 {
            return Err(Error::Plan(format!(
                "{}: changed since it was planned ({bytes} bytes, planned {}); plan again",
                path.display(),
                m.inputs[k].bytes
            )));
        }
    }
    if let Some(dir) = job.output.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| Error::File {
            path: dir.to_path_buf(),
            source: e,
        })?;
    }
    let options = m.output.apply(options);
    // A stale record must not outlive the output it described.
    let _ = std::fs::remove_file(record_path(&job.output));
    let report = run::clean_input(
        &m.prepared,
        job.input,
        &job.neighbours,
        &job.output,
        networks,
        &options,
        progress,
    )?;
    let (output_bytes, output_sha256) = file_digest(&job.output)?;
    let record = JobRecord {
        job: n,
        key: key(m, n)?,
        output_bytes,
        output_sha256,
        report,
    };
    let text = serde_json::to_vec_pretty(&record).map_err(|e| Error::Internal(e.to_string()))?;
    pointclean_io::write_atomically(&record_path(&job.output), &text)?;
    Ok(JobOutcome::Ran(Box::new(record)))
}

/// Every job's state (see [`JobState`]).
pub fn status(m: &Manifest) -> Result<Vec<JobStatus>> {
    (0..m.jobs.len())
        .map(|n| {
            let job = &m.jobs[n];
            let (state, record) = state(m, n)?;
            Ok(JobStatus {
                job: n,
                input: m.prepared.files[job.input].path.clone(),
                output: job.output.clone(),
                state,
                counts: record.map(|r| [r.report.points_in, r.report.points_out, r.report.removed]),
            })
        })
        .collect()
}
