//! Catalogues on the command line: `clean a.laz b.laz … -o DIR/` (also a directory or a glob), `pointclean plan`
//! (a manifest of jobs for an engine), `clean --plan P --job N` / `--job-from-env`, `plan --status`.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use clap::Args;
use pointclean_io::Format;
use pointclean_pipeline::catalogue::{self, JobOutcome, JobState, Manifest};

use crate::clean::{self, Bars, CleanArgs, CleanFlags};

/// The variables an engine sets to a job's index: Slurm job arrays, Kubernetes Indexed Jobs.
pub const JOB_INDEX_VARS: [&str; 2] = ["SLURM_ARRAY_TASK_ID", "JOB_COMPLETION_INDEX"];

/// Flags of `pointclean plan`.
#[derive(Args, Debug)]
pub struct PlanArgs {
    /// Input clouds: files, directories or globs, planned as one catalogue.
    #[arg(required_unless_present = "status")]
    pub inputs: Vec<PathBuf>,
    /// The plan to write (JSON).
    #[arg(short, long, required_unless_present = "status")]
    pub output: Option<PathBuf>,
    /// Directory the jobs write their outputs to (one per input, its file name), e.g. on a shared file system.
    #[arg(long, required_unless_present = "status")]
    pub outputs: Option<PathBuf>,
    /// List the jobs of this plan as done, missing or stale (their outputs checked against their records and
    /// the counts against the inputs); exit status 1 unless every job is done.
    #[arg(long, conflicts_with_all = ["inputs", "output", "outputs"])]
    pub status: Option<PathBuf>,
    /// With --status: print the jobs and outputs as JSON.
    #[arg(long, requires = "status")]
    pub json: bool,
    /// Split the files holding more points than this into parts of about this many, one job each (cells of an
    /// XY grid over the file; the last part done writes the file). Default: one job per file.
    #[arg(long, value_name = "POINTS", conflicts_with = "status", value_parser = clap::value_parser!(u64).range(1..))]
    pub job_points: Option<u64>,
    #[command(flatten)]
    pub flags: CleanFlags,
    /// Directory for scratch files.
    #[arg(long)]
    pub scratch: Option<PathBuf>,
}

fn has_glob(p: &Path) -> bool {
    p.to_string_lossy().contains(['*', '?', '['])
}

/// The files `inputs` name: a directory's point clouds (by extension), a glob's matches, a file itself; each
/// directory and glob sorted. An input that names nothing is an error.
pub fn expand_inputs(inputs: &[PathBuf]) -> Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    for p in inputs {
        if p.is_dir() {
            let mut v: Vec<PathBuf> = std::fs::read_dir(p)
                .with_context(|| format!("{}", p.display()))?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|f| f.is_file() && Format::from_extension(f).is_some())
                .collect();
            if v.is_empty() {
                bail!(
                    "{}: the directory holds no point cloud (las, laz, ply, xyz, csv)",
                    p.display()
                );
            }
            v.sort();
            out.extend(v);
        } else if !p.exists() && has_glob(p) {
            let pattern = p.to_string_lossy();
            let mut v: Vec<PathBuf> = glob::glob(&pattern)
                .with_context(|| format!("{pattern}: not a glob pattern"))?
                .filter_map(|e| e.ok())
                .filter(|f| f.is_file())
                .collect();
            if v.is_empty() {
                bail!("{pattern}: no file matches");
            }
            v.sort();
            out.extend(v);
        } else {
            out.push(p.clone());
        }
    }
    Ok(out)
}

/// Is this a catalogue run: several files, a directory or a glob, or an output that is a directory?
pub fn is_catalogue(given: &[PathBuf], inputs: &[PathBuf], output: &Path) -> bool {
    inputs.len() > 1
        || given.iter().any(|p| p.is_dir() || (!p.exists() && has_glob(p)))
        || output.is_dir()
        || output.to_string_lossy().ends_with(std::path::MAIN_SEPARATOR)
}

/// The outputs of `inputs` in `dir` (created where missing).
fn outputs(dir: &Path, inputs: &[PathBuf]) -> Result<Vec<PathBuf>> {
    std::fs::create_dir_all(dir).with_context(|| format!("{}: creating the output directory", dir.display()))?;
    Ok(catalogue::outputs_in(dir, inputs)?)
}

/// `clean a b … -o DIR`: the catalogue in this process, file after file.
pub fn run_catalogue(args: &CleanArgs, inputs: &[PathBuf], dir: &Path) -> Result<()> {
    let outs = outputs(dir, inputs)?;
    let built = clean::build(&args.flags, args.scratch.clone(), clean::cancel_on_signal())?;
    let bars = Bars::new();
    let result = catalogue::clean_catalogue(inputs, &outs, &built.networks(), &built.options, &|e| bars.event(e));
    bars.finish();
    let report = result?;
    if let Some(path) = &args.report {
        clean::write_json(path, &report)?;
    }
    eprintln!(
        "pointclean: clean: {} files, {} points in {:.1} s ({:.0} points/s): {} outliers, {} moved, {} written \
         to {}; halo {:.3} points loaded per point cleaned{}",
        report.files.len(),
        report.points_in,
        report.seconds,
        report.points_per_second,
        report.outliers,
        report.moved,
        report.points_out,
        dir.display(),
        report.halo_overhead,
        report.peak_rss_bytes.map_or(String::new(), |b| format!(
            ", peak memory {:.0} MiB",
            b as f64 / (1 << 20) as f64
        )),
    );
    Ok(())
}

/// The job number from the engine's variables.
fn job_from_env() -> Result<usize> {
    for var in JOB_INDEX_VARS {
        if let Ok(v) = std::env::var(var) {
            return v.trim().parse().with_context(|| format!("{var}={v}: not a job number"));
        }
    }
    bail!("--job-from-env: neither {} is set", JOB_INDEX_VARS.join(" nor "))
}

/// `clean --plan P --job N`.
pub fn run_job(args: &CleanArgs) -> Result<()> {
    let path = args.plan.as_ref().expect("--plan");
    let manifest = Manifest::read(path)?;
    let n = match args.job {
        Some(n) => n,
        None => job_from_env()?,
    };
    let (outliers, denoise) = clean::load_planned(&manifest.models.source)?;
    let networks = pointclean_pipeline::Networks {
        outliers: outliers.as_ref(),
        denoise: denoise.as_ref(),
    };
    let mut options = pointclean_pipeline::CleanOptions {
        cancel: clean::cancel_on_signal(),
        scratch: args.scratch.clone(),
        memory_limit: clean::parse_bytes(&args.flags.memory_limit)?,
        tile_size: args.flags.tile_size,
        ..pointclean_pipeline::CleanOptions::default()
    };
    if let Some(t) = args.flags.threads {
        options.threads = t.max(1);
    }
    let bars = Bars::new();
    let result = catalogue::run_job(&manifest, n, &networks, &options, &|e| bars.event(e));
    bars.finish();
    let outcome = result?;
    let (JobOutcome::Ran(record) | JobOutcome::PartDone(record, _) | JobOutcome::AlreadyDone(record)) = &outcome;
    if let Some(p) = &args.report {
        clean::write_json(p, &record.report)?;
    }
    match outcome {
        JobOutcome::Ran(r) => clean::summary(&r.report, manifest.output.noise_class),
        JobOutcome::PartDone(r, waiting) => {
            let r = &r.report;
            eprintln!(
                "pointclean: clean: job {n}: {} points of {} cleaned in {:.1} s ({:.0} points/s; halo {:.3} points \
                 loaded per point cleaned); {waiting} part(s) of it to go, the last one writes {}",
                r.points_in,
                r.input.display(),
                r.seconds.total,
                r.points_per_second,
                r.halo_overhead,
                manifest.job(n)?.output.display()
            );
        }
        JobOutcome::AlreadyDone(r) => eprintln!(
            "pointclean: clean: job {n} is done already ({} matches its record); nothing to do",
            r.report.output.display()
        ),
    }
    Ok(())
}

/// `pointclean plan`.
pub fn plan(args: &PlanArgs) -> Result<()> {
    if let Some(p) = &args.status {
        return status(p, args.json);
    }
    let inputs = expand_inputs(&args.inputs)?;
    let (Some(out), Some(dir)) = (&args.output, &args.outputs) else {
        bail!("-o PLAN and --outputs DIR are required");
    };
    let outs = outputs(dir, &inputs)?;
    let built = clean::build(&args.flags, args.scratch.clone(), clean::cancel_on_signal())?;
    let source = clean::model_source(&args.flags, &built);
    let bars = Bars::new();
    let result = catalogue::plan(
        &inputs,
        &outs,
        &built.networks(),
        &built.options,
        args.job_points,
        source,
        &|e| bars.event(e),
    );
    bars.finish();
    let manifest = result?;
    manifest.write(out)?;
    let points: u64 = manifest.prepared.files.iter().map(|f| f.points).sum();
    let reads: usize = manifest.jobs.iter().map(|j| j.neighbours.len()).sum();
    let parts = manifest.jobs.iter().filter(|j| j.part.is_some()).count();
    eprintln!(
        "pointclean: plan: {} job(s) ({parts} of them parts of files) over {} points written to {} (radius \
         {:.6}, halo {:.6}; {} neighbour read(s)); run `pointclean clean --plan {} --job N` for N in 0..{}",
        manifest.jobs.len(),
        points,
        out.display(),
        manifest.prepared.report.radius,
        manifest.prepared.halo,
        reads,
        out.display(),
        manifest.jobs.len()
    );
    Ok(())
}

fn state_text(state: &JobState) -> String {
    match state {
        JobState::Done => "done".to_string(),
        JobState::Missing => "missing".to_string(),
        JobState::Stale(why) => format!("stale ({why})"),
    }
}

/// `pointclean plan --status`: every job, then every output of a split file; exit status 1 unless every job is
/// done and every output written.
fn status(path: &Path, json: bool) -> Result<()> {
    let manifest = Manifest::read(path)?;
    let status = catalogue::status(&manifest)?;
    let (jobs, outputs) = (&status.jobs, &status.outputs);
    if json {
        println!("{}", serde_json::to_string_pretty(&status)?);
    } else {
        for j in jobs {
            let part = j.part.map_or(String::new(), |[c, n]| format!(" (part {c} of {n})"));
            println!("{:>5}  {:<8} {}{part}", j.job, state_text(&j.state), j.output.display());
        }
        let split = |o: &&catalogue::OutputStatus| jobs.iter().any(|j| j.part.is_some() && j.output == o.output);
        for o in outputs.iter().filter(split) {
            let all = jobs
                .iter()
                .filter(|j| j.output == o.output)
                .all(|j| j.state == JobState::Done);
            let note = if o.state != JobState::Done && all {
                ": every part is done; run one of its jobs again to write it"
            } else {
                ""
            };
            println!("output {:<8} {}{note}", state_text(&o.state), o.output.display());
        }
    }
    let done = jobs.iter().filter(|j| j.state == JobState::Done).count();
    let stale = jobs.iter().filter(|j| matches!(j.state, JobState::Stale(_))).count();
    let written = outputs.iter().filter(|o| o.state == JobState::Done).count();
    let planned: u64 = manifest.prepared.files.iter().map(|f| f.points).sum();
    let accounted: u64 = outputs.iter().filter_map(|o| o.counts).map(|c| c[1] + c[2]).sum();
    eprintln!(
        "pointclean: plan: {done} done, {} missing, {stale} stale of {} job(s); {written} of {} output(s) \
         written; {accounted} of {planned} points written or removed",
        jobs.len() - done - stale,
        jobs.len(),
        outputs.len()
    );
    if done != jobs.len() || written != outputs.len() {
        std::process::exit(1);
    }
    Ok(())
}
