//! One job of a manifest: run where the files are visible, written atomically, recorded beside its output
//! (`OUTPUT.done.json`: the job's key, the output's digest, its report). A job whose record matches its key and
//! whose output still has the recorded digest is done: running it again does nothing, so a preempted or retried
//! job is safe. The key is the SHA-256 of everything that decides the output (the inputs it reads and their
//! digests, the settings, the output options, the networks): planning the same catalogue again gives the same
//! keys, and a changed input or setting makes the job stale.
//!
//! A part's job ([`Part`](crate::run::Part)) writes its points' results beside the output
//! (`OUTPUT.part-C-of-N.results`, with its own record); the job that finds every part of its file done writes
//! the output from them (its record's key: the SHA-256 of the parts' keys) and removes them. Two jobs that finish
//! together may both write it: the same bytes, renamed into place.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::manifest::{Job, Manifest};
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
    /// The job ran and wrote its file's output (a whole file, or the last part of one); the output's record.
    Ran(Box<JobRecord>),
    /// A part's job ran; its part's record, and how many of the file's parts are still to run.
    PartDone(Box<JobRecord>, usize),
    /// It was done already (same key, same output): nothing was written.
    AlreadyDone(Box<JobRecord>),
}

/// Where a job, or an output, stands.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum JobState {
    /// Its output (a part's: its results, or the file's output) and record match the plan.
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
    /// Its part of the input, `[cell, cells]`; `None`: the whole file.
    pub part: Option<[usize; 2]>,
    /// Where it stands.
    pub state: JobState,
}

/// An output's state, for `plan --status`.
#[derive(Debug, Clone, Serialize)]
pub struct OutputStatus {
    /// The input.
    pub input: PathBuf,
    /// The output.
    pub output: PathBuf,
    /// Where it stands (a split file's output is missing until its last part is done).
    pub state: JobState,
    /// Points in and out, removed, from its record (done outputs).
    pub counts: Option<[u64; 3]>,
}

/// Every job's and every output's state (`plan --status`).
#[derive(Debug, Clone, Serialize)]
pub struct PlanStatus {
    /// The jobs, in the plan's order.
    pub jobs: Vec<JobStatus>,
    /// The outputs, in the inputs' order.
    pub outputs: Vec<OutputStatus>,
}

/// The record's path beside `output`.
pub fn record_path(output: &Path) -> PathBuf {
    let mut name = output.file_name().unwrap_or_default().to_os_string();
    name.push(".done.json");
    output.with_file_name(name)
}

/// Where a part's job writes its results: beside the output.
fn part_path(job: &Job) -> Option<PathBuf> {
    let part = job.part.as_ref()?;
    let mut name = job.output.file_name().unwrap_or_default().to_os_string();
    name.push(format!(".part-{}-of-{}.results", part.cell, part.cells));
    Some(job.output.with_file_name(name))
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

/// The jobs of input `input`.
fn jobs_of(m: &Manifest, input: usize) -> Vec<usize> {
    (0..m.jobs.len()).filter(|&n| m.jobs[n].input == input).collect()
}

/// The key an output's record holds: its job's, or for a split file the SHA-256 of its parts' keys.
fn output_key(m: &Manifest, input: usize) -> Result<String> {
    let jobs = jobs_of(m, input);
    match jobs[..] {
        [n] if m.jobs[n].part.is_none() => key(m, n),
        _ => {
            let keys = jobs.iter().map(|&n| key(m, n)).collect::<Result<Vec<_>>>()?;
            Ok(sha256_hex(keys.join("\n").as_bytes()))
        }
    }
}

fn read_record(output: &Path) -> Option<JobRecord> {
    serde_json::from_slice(&std::fs::read(record_path(output)).ok()?).ok()
}

/// Whether `path` and its record hold what `key` asks: its state, and the record where it is done.
fn file_state(path: &Path, key: &str) -> Result<(JobState, Option<JobRecord>)> {
    if !path.exists() {
        return Ok((JobState::Missing, None));
    }
    let Some(record) = read_record(path) else {
        return Ok((JobState::Missing, None));
    };
    if record.key != key {
        return Ok((JobState::Stale("planned with other inputs or settings".into()), None));
    }
    let (bytes, sha) = file_digest(path)?;
    if bytes != record.output_bytes || sha != record.output_sha256 {
        return Ok((JobState::Stale("the output changed after it was written".into()), None));
    }
    Ok((JobState::Done, Some(record)))
}

/// The state of input `input`'s output, and its record where it is done.
fn output_state(m: &Manifest, input: usize) -> Result<(JobState, Option<JobRecord>)> {
    let output = &m.jobs[jobs_of(m, input)[0]].output;
    let (state, record) = file_state(output, &output_key(m, input)?)?;
    let Some(record) = record else {
        return Ok((state, None));
    };
    let r = &record.report;
    let file = &m.prepared.files[input];
    if r.points_in != file.points || r.points_out + r.removed != r.points_in {
        return Ok((
            JobState::Stale(format!(
                "counts do not add up: {} in (the input has {}), {} out + {} removed",
                r.points_in, file.points, r.points_out, r.removed
            )),
            None,
        ));
    }
    Ok((JobState::Done, Some(record)))
}

/// The state of job `n` given its file's output's (`output`): done where the output is; else a part's results'.
fn state(m: &Manifest, n: usize, output: &JobState) -> Result<JobState> {
    let job = m.job(n)?;
    match (output, part_path(job)) {
        (JobState::Done, _) => Ok(JobState::Done),
        (_, Some(results)) => Ok(file_state(&results, &key(m, n)?)?.0),
        (state, None) => Ok(state.clone()),
    }
}

/// Refuses to go on if one of the inputs `files` changed since the plan.
fn check_inputs(m: &Manifest, files: impl IntoIterator<Item = usize>) -> Result<()> {
    for k in files {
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
    Ok(())
}

/// The files job `n` reads: its input, then its neighbours.
fn reads(job: &Job) -> impl Iterator<Item = usize> + '_ {
    std::iter::once(job.input).chain(job.neighbours.iter().copied())
}

/// Records `written` (the output or a part's results) as job `n`'s with `key` and `report`.
fn record(n: usize, key: String, written: &Path, report: Report) -> Result<JobRecord> {
    let (output_bytes, output_sha256) = file_digest(written)?;
    let record = JobRecord {
        job: n,
        key,
        output_bytes,
        output_sha256,
        report,
    };
    let text = serde_json::to_vec_pretty(&record).map_err(|e| Error::Internal(e.to_string()))?;
    pointclean_io::write_atomically(&record_path(written), &text)?;
    Ok(record)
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
    if let (JobState::Done, Some(record)) = output_state(m, job.input)? {
        return Ok(JobOutcome::AlreadyDone(Box::new(record)));
    }
    if let Some(dir) = job.output.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| Error::File {
            path: dir.to_path_buf(),
            source: e,
        })?;
    }
    let options = m.output.apply(options);
    let (Some(part), Some(results)) = (&job.part, part_path(job)) else {
        check_inputs(m, reads(job))?;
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
        let record = record(n, key(m, n)?, &job.output, report)?;
        return Ok(JobOutcome::Ran(Box::new(record)));
    };
    // Whether this run has checked the input (a part done earlier has not).
    let mut checked = false;
    let mine = match file_state(&results, &key(m, n)?)? {
        (JobState::Done, Some(r)) => r,
        _ => {
            check_inputs(m, reads(job))?;
            checked = true;
            let _ = std::fs::remove_file(record_path(&results));
            let report = run::clean_part(
                &m.prepared,
                job.input,
                part,
                &job.neighbours,
                &results,
                networks,
                &options,
                progress,
            )?;
            record(n, key(m, n)?, &results, report)?
        }
    };
    let siblings = jobs_of(m, job.input);
    let mut parts = Vec::new();
    for &s in &siblings {
        let path = part_path(&m.jobs[s]).ok_or_else(|| Error::Internal("a split file's job is no part".into()))?;
        if let (JobState::Done, Some(r)) = file_state(&path, &key(m, s)?)? {
            parts.push((path, r));
        }
    }
    if parts.len() < siblings.len() {
        return Ok(JobOutcome::PartDone(Box::new(mine), siblings.len() - parts.len()));
    }
    if !checked {
        check_inputs(m, [job.input])?;
    }
    match assemble(m, n, &parts, networks, &options, progress) {
        Ok(record) => Ok(JobOutcome::Ran(Box::new(record))),
        // Another job that finished at the same time wrote it (and removed the parts first).
        Err(e) => match output_state(m, job.input)? {
            (JobState::Done, Some(record)) => Ok(JobOutcome::AlreadyDone(Box::new(record))),
            _ => Err(e),
        },
    }
}

/// Writes the output of job `n`'s file from its parts' results (every part's path and record), records it and
/// removes the parts.
fn assemble(
    m: &Manifest,
    n: usize,
    parts: &[(PathBuf, JobRecord)],
    networks: &Networks,
    options: &CleanOptions,
    progress: &(dyn Fn(Event) + Sync),
) -> Result<JobRecord> {
    let job = m.job(n)?;
    let paths: Vec<PathBuf> = parts.iter().map(|(p, _)| p.clone()).collect();
    let _ = std::fs::remove_file(record_path(&job.output));
    let mut report = run::assemble(&m.prepared, job.input, &paths, &job.output, networks, options, progress)?;
    report.add_parts_work(parts.iter().map(|(_, r)| &r.report));
    let record = record(n, output_key(m, job.input)?, &job.output, report)?;
    for p in &paths {
        let _ = std::fs::remove_file(record_path(p));
        let _ = std::fs::remove_file(p);
    }
    Ok(record)
}

/// Every job's and output's state (see [`JobState`]); each output read once, however many parts it has.
pub fn status(m: &Manifest) -> Result<PlanStatus> {
    let mut outputs = Vec::new();
    let mut states = vec![JobState::Missing; m.inputs.len()];
    for k in (0..m.inputs.len()).filter(|&k| !jobs_of(m, k).is_empty()) {
        let (state, record) = output_state(m, k)?;
        states[k] = state.clone();
        outputs.push(OutputStatus {
            input: m.prepared.files[k].path.clone(),
            output: m.jobs[jobs_of(m, k)[0]].output.clone(),
            state,
            counts: record.map(|r| [r.report.points_in, r.report.points_out, r.report.removed]),
        });
    }
    let jobs = (0..m.jobs.len())
        .map(|n| {
            let job = &m.jobs[n];
            Ok(JobStatus {
                job: n,
                input: m.prepared.files[job.input].path.clone(),
                output: job.output.clone(),
                part: job.part.as_ref().map(|p| [p.cell, p.cells]),
                state: state(m, n, &states[job.input])?,
            })
        })
        .collect::<Result<Vec<_>>>()?;
    Ok(PlanStatus { jobs, outputs })
}
