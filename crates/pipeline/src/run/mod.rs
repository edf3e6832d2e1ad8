//! `clean_file`: the streaming run over a file, as stages joined by bounded channels, a module per step
//! (`scan`, `plan`, `workers`, `merge`; `report` holds what a run tells).
//!
//! 1. **scan** (reader thread → main): bounds, count and a sample for the radius and for the two cloud-wide
//!    checks ([`Settings::noise_free_check`]: a cloud that reads noise-free is not denoised;
//!    [`Settings::contamination_check`]: one crowded with outliers gets the spacing test); points already
//!    classified as noise are set aside when asked.
//! 2. **bin** (reader thread → main): every point into its tile's spill file ([`SpillWriter`](pointclean_spatial::SpillWriter)).
//! 3. **clean** (`workers` threads): each takes the next tile, loads core + halo, runs [`clean_tile`](crate::clean_tile), writes the
//!    core results to the results spill and reports to the main thread over a bounded channel. Planned tiles use
//!    the whole memory budget and one worker with every thread inside the tile (less halo); an explicit tile size
//!    runs one tile per thread.
//! 4. **merge** (reader thread → main): the input is read again and every point written in its input order, with
//!    its result from the k-way merge of the results spill.
//!
//! Memory: at most `workers` tiles (sized by the memory budget), two chunks in flight per channel, one block per
//! tile in the merge. Scratch lives in temporary directories removed on return, error or interrupt.

use std::path::{Path, PathBuf};
use std::time::Instant;

use pointclean_io::{Format, SinkOptions};
use pointclean_spatial::RadiusPolicy;
use serde::Serialize;

use crate::airborne::AlsNoise;
use crate::error::{Error, Result};
use crate::results::{self, ResultStore};
use crate::settings::{Networks, Settings};
use crate::Cancel;

mod merge;
mod part;
mod plan;
mod report;
mod scan;
mod stale;
mod workers;

pub use merge::CleanedPoints;
pub use part::{Part, PartCells};
pub use plan::Prepared;
pub use report::{peak_rss, AirborneReport, Event, OutlierCounts, Report, StageSeconds};
pub use scan::InputFile;

/// What happens to the points judged outliers.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OutlierMode {
    /// Dropped from the output.
    Remove,
    /// Kept, with the noise class (and the withheld flag if asked).
    Classify,
    /// Kept unchanged (only their score, if asked, is written).
    Keep,
}

/// Classes that mean "noise" in LAS (ASPRS low and high noise).
pub const NOISE_CLASSES: [u8; 2] = [7, 18];

/// Name of the score attribute written with `scores`.
pub const SCORE_ATTRIBUTE: &str = "outlier_score";

/// Whether a run treats its input as an airborne tile ([`crate::airborne`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AirborneMode {
    /// A LAS/LAZ file that is classified or holds multi-return pulses.
    Auto,
    /// Any LAS/LAZ file.
    On,
    /// Never: every point is seen by both networks, as on an object scan.
    Off,
}

/// Options of [`clean_file`].
#[derive(Debug, Clone)]
pub struct CleanOptions {
    /// Airborne handling ([`AirborneMode::Auto`] by default).
    pub airborne: AirborneMode,
    /// Classes denoised on a classified airborne tile; `None`: [`SURFACE_CLASSES`](crate::airborne::SURFACE_CLASSES).
    pub denoise_classes: Option<Vec<u8>>,
    /// The airborne noise tests; their `metres_per_unit` is replaced by the file's CRS unit, or by
    /// `metres_per_unit` below where given.
    pub als: AlsNoise,
    /// Metres per file unit, overriding the CRS (a file without one is taken to be in metres).
    pub metres_per_unit: Option<f64>,
    /// Outlier handling; `None`: `Classify` for LAS/LAZ output, `Remove` otherwise.
    pub outliers: Option<OutlierMode>,
    /// Class given to outliers in `Classify` mode (7: low noise; 18: high noise).
    pub noise_class: u8,
    /// Also set the withheld flag of outliers (`Classify` mode).
    pub withheld: bool,
    /// Write the outlier probability as an attribute ([`SCORE_ATTRIBUTE`]).
    pub scores: bool,
    /// Denoising passes, threshold, coverage, inflation k, seed (the radius is resolved from `radius`).
    pub settings: Settings,
    /// Patch radius policy.
    pub radius: RadiusPolicy,
    /// Tile side in file units, one tile per thread at a time; `None`: the largest tiles `memory_limit` allows,
    /// one at a time with every thread inside it.
    pub tile_size: Option<f64>,
    /// Memory budget in bytes for the tiles being worked on.
    pub memory_limit: u64,
    /// Worker threads.
    pub threads: usize,
    /// Points already classified as noise (class 7 or 18) pass through untouched and are seen by no network.
    pub skip_classified: bool,
    /// Where scratch directories go (default: beside the output).
    pub scratch: Option<PathBuf>,
    /// Points per read chunk.
    pub chunk_points: usize,
    /// Output format options.
    pub sink: SinkOptions,
    /// Interruption.
    pub cancel: Cancel,
}

impl Default for CleanOptions {
    fn default() -> CleanOptions {
        CleanOptions {
            airborne: AirborneMode::Auto,
            denoise_classes: None,
            als: AlsNoise::default(),
            metres_per_unit: None,
            outliers: None,
            noise_class: 7,
            withheld: false,
            scores: false,
            settings: Settings::new(0.0),
            radius: RadiusPolicy::Auto,
            tile_size: None,
            memory_limit: 2 << 30,
            threads: std::thread::available_parallelism().map_or(1, |n| n.get()),
            skip_classified: false,
            scratch: None,
            chunk_points: 1 << 18,
            sink: SinkOptions::default(),
            cancel: Cancel::default(),
        }
    }
}

/// `auto` radius: the median ball holds this many patches' worth of points (5 × 128 = 640 for the fast preset).
/// That is the density the networks were trained at: the 100k-point training shapes hold ~600 points within
/// r = 5% of their diagonal, so a patch is a random fifth of its ball and is zero-padded only where points are
/// sparse — which is itself a cue the outlier network learned.
pub const AUTO_BALL_PATCHES: usize = 5;

/// Bytes a point costs while its tile is cleaned (positions, two indices, inflation lists, sums), with margin:
/// `pointclean clean` peaked at 1,270 MiB on one 2M-point tile and 1,115 MiB on four ~2M-point tiles (5M points),
/// binary, networks and buffers included — 560–640 bytes per point.
pub const BYTES_PER_POINT: u64 = 700;

/// Cleans `input` into `output`: the whole run (see the module doc). The output appears only on success.
pub fn clean_file(
    input: &Path,
    output: &Path,
    networks: &Networks,
    options: &CleanOptions,
    progress: &(dyn Fn(Event) + Sync),
) -> Result<Report> {
    let start = Instant::now();
    check_request(input, output, networks, options)?;
    let prepared = prepare(&[input.to_path_buf()], networks, options, progress)?;
    let report = clean_input(&prepared, 0, &[], output, networks, options, progress)?;
    Ok(finish(report, start))
}

/// Scans `inputs` as one cloud (in this order) and decides the run's settings: the first half of a run, shared
/// by every file of a catalogue ([`crate::catalogue`]).
pub fn prepare(
    inputs: &[PathBuf],
    networks: &Networks,
    options: &CleanOptions,
    progress: &(dyn Fn(Event) + Sync),
) -> Result<Prepared> {
    let files = inputs.iter().cloned().map(InputFile::file).collect();
    prepare_inputs(files, networks, options, progress)
}

fn prepare_inputs(
    inputs: Vec<InputFile>,
    networks: &Networks,
    options: &CleanOptions,
    progress: &(dyn Fn(Event) + Sync),
) -> Result<Prepared> {
    let mut report = Report {
        iterations: if networks.denoise.is_some() {
            options.settings.iterations
        } else {
            0
        },
        ..Report::default()
    };
    let scan = scan::scan(inputs, options, progress, &mut report)?;
    plan::prepare(networks, options, scan, report, progress)
}

/// Cleans file `k` of `prepared` into `output`, its halo read from the files `neighbours` (those within the halo
/// of it): the second half of a run. The output appears only on success; its report counts this file alone.
pub fn clean_input(
    prepared: &Prepared,
    k: usize,
    neighbours: &[usize],
    output: &Path,
    networks: &Networks,
    options: &CleanOptions,
    progress: &(dyn Fn(Event) + Sync),
) -> Result<Report> {
    let mode = outlier_mode(&prepared.files[k].path, output, networks, options)?;
    let to = merge::Dest::File(output);
    clean_input_to(prepared, k, neighbours, to, mode, networks, options, progress)
}

/// Cleans `cloud` (named `name` in messages) in memory: the run [`clean_file`] makes on a file holding the same
/// points (a LAS file where classes or returns are given), its results as arrays. Outliers are classified by
/// default; in remove mode they are marked, not dropped (every array has one entry per point).
pub fn clean_points(
    name: &str,
    cloud: std::sync::Arc<pointclean_io::memory::MemoryCloud>,
    networks: &Networks,
    options: &CleanOptions,
    progress: &(dyn Fn(Event) + Sync),
) -> Result<(CleanedPoints, Report)> {
    let start = Instant::now();
    if networks.outliers.is_none() && networks.denoise.is_none() {
        return Err(Error::Options(
            "nothing to do: both the outlier and the denoising stage are off".into(),
        ));
    }
    let mode = networks
        .outliers
        .map(|_| options.outliers.unwrap_or(OutlierMode::Classify));
    let prepared = prepare_inputs(vec![InputFile::memory(name, cloud)], networks, options, progress)?;
    let mut points = CleanedPoints::default();
    let to = merge::Dest::Memory(&mut points);
    let report = clean_input_to(&prepared, 0, &[], to, mode, networks, options, progress)?;
    Ok((points, finish(report, start)))
}

#[allow(clippy::too_many_arguments)]
fn clean_input_to(
    prepared: &Prepared,
    k: usize,
    neighbours: &[usize],
    dest: merge::Dest,
    mode: Option<OutlierMode>,
    networks: &Networks,
    options: &CleanOptions,
    progress: &(dyn Fn(Event) + Sync),
) -> Result<Report> {
    let start = Instant::now();
    let output = dest.path();
    let mut report = file_report(prepared, k, &output, mode);
    let target = target(prepared, k, mode, options)?;
    let scratch = scratch_parent(options, &output);
    if !output.as_os_str().is_empty() {
        report.stale_removed = stale::remove_stale(&scratch, &output);
    }
    let file = &prepared.files[k];
    let (store, tiles) = bin_and_clean(
        prepared,
        k,
        None,
        neighbours,
        networks,
        options,
        &scratch,
        progress,
        &mut report,
    )?;
    // A cloud that passed through has no results: every point is written as it was read.
    let results = prepared.settings.is_some().then_some(file.cleaned);
    merge::write(
        file,
        dest,
        options,
        &target,
        store.merge(&tiles)?,
        results,
        progress,
        &mut report,
    )?;
    Ok(finish(report, start))
}

/// Cleans the points of file `k` of `prepared` in `part` (a cell of the file's part grid, see [`part`]) with
/// their halo read from the file's other points and from the files `neighbours`, and writes their results to
/// `results` (complete or not at all) for [`assemble`]. The report counts the part's points (`points_in`) and
/// its tiles' work; nothing is written for its points yet.
#[allow(clippy::too_many_arguments)]
pub fn clean_part(
    prepared: &Prepared,
    k: usize,
    part: &Part,
    neighbours: &[usize],
    results: &Path,
    networks: &Networks,
    options: &CleanOptions,
    progress: &(dyn Fn(Event) + Sync),
) -> Result<Report> {
    let start = Instant::now();
    let mut report = file_report(prepared, k, results, None);
    let scratch = scratch_parent(options, results);
    report.stale_removed = stale::remove_stale(&scratch, results);
    let cells = part.cells()?;
    let (store, tiles) = bin_and_clean(
        prepared,
        k,
        Some(&cells),
        neighbours,
        networks,
        options,
        &scratch,
        progress,
        &mut report,
    )?;
    report.points_in = results::write_merged(&mut store.merge(&tiles)?, results)?;
    report.points_out = 0;
    report.skipped_classified = 0;
    Ok(finish(report, start))
}

/// Writes file `k` of `prepared` to `output` from the results of its parts (the files [`clean_part`] wrote, every
/// part's): the file read again, each point with its result, in input order. The report counts the file's
/// points; the tiles' work is the parts' (their reports, summed in by the caller).
pub fn assemble(
    prepared: &Prepared,
    k: usize,
    parts: &[PathBuf],
    output: &Path,
    networks: &Networks,
    options: &CleanOptions,
    progress: &(dyn Fn(Event) + Sync),
) -> Result<Report> {
    let start = Instant::now();
    let file = &prepared.files[k];
    let mode = outlier_mode(&file.path, output, networks, options)?;
    let mut report = file_report(prepared, k, output, mode);
    let target = target(prepared, k, mode, options)?;
    report.stale_removed = stale::remove_stale(&scratch_parent(options, output), output);
    let results = prepared.settings.is_some().then_some(file.cleaned);
    let merge = results::Merge::open(parts)?;
    merge::write(
        file,
        merge::Dest::File(output),
        options,
        &target,
        merge,
        results,
        progress,
        &mut report,
    )?;
    Ok(finish(report, start))
}

/// The report of a run on file `k` before its work: the run-wide part, the file's counts.
fn file_report(prepared: &Prepared, k: usize, output: &Path, mode: Option<OutlierMode>) -> Report {
    let file = &prepared.files[k];
    Report {
        input: file.path.clone(),
        output: output.to_path_buf(),
        outlier_mode: mode,
        points_in: file.points,
        skipped_classified: file.points - file.cleaned,
        ..prepared.report.clone()
    }
}

/// What file `k`'s output holds in outlier `mode`.
fn target(prepared: &Prepared, k: usize, mode: Option<OutlierMode>, options: &CleanOptions) -> Result<merge::Target> {
    let info = prepared.files[k].open()?.info().clone();
    merge::Target::of(&info, mode, options.scores)
}

/// Bins file `k` (its points in `part`, or all) and its `neighbours`' halo points into tiles and cleans them into a
/// results store in `scratch`: the store and the tiles holding results (none where the run passes through).
#[allow(clippy::too_many_arguments)]
fn bin_and_clean(
    prepared: &Prepared,
    k: usize,
    part: Option<&PartCells>,
    neighbours: &[usize],
    networks: &Networks,
    options: &CleanOptions,
    scratch: &Path,
    progress: &(dyn Fn(Event) + Sync),
    report: &mut Report,
) -> Result<(ResultStore, Vec<usize>)> {
    let store = ResultStore::new(scratch)?;
    let file = &prepared.files[k];
    let plan = match part {
        None => plan::Plan::for_file(prepared, k, options, progress)?,
        Some(cells) => {
            let estimate = (file.cleaned as f64 * cells.share()).ceil() as u64;
            plan::Plan::for_region(prepared, &file.path, cells.bounds(), estimate, options, progress)?
        }
    };
    let Some(mut plan) = plan else {
        return Ok((store, Vec::new()));
    };
    report.tile_size = plan.tiling.tile_size();
    let spill = workers::bin(
        &prepared.files,
        k,
        part,
        neighbours,
        options,
        plan.rules.as_ref(),
        plan.tiling.clone(),
        scratch,
        progress,
        report,
    )?;
    if part.is_some() {
        plan.count = spill.core_counts().iter().sum();
    }
    let tiles = workers::clean_tiles(&spill, networks, options, &plan, &store, progress, report)?;
    Ok((store, tiles))
}

/// The report with its total time, rate and peak memory.
fn finish(mut report: Report, start: Instant) -> Report {
    report.seconds.total = start.elapsed().as_secs_f64();
    report.points_per_second = report.points_in as f64 / report.seconds.total.max(1e-9);
    report.peak_rss_bytes = peak_rss();
    report
}

/// Checks a request before any work: an output that is not the input, in a format its extension names, a stage
/// to run, scores only with the outlier stage.
pub fn check_request(input: &Path, output: &Path, networks: &Networks, options: &CleanOptions) -> Result<()> {
    outlier_mode(input, output, networks, options).map(|_| ())
}

/// What the run does with outliers (`None`: no outlier stage), once the request is checked
/// ([`check_request`]).
fn outlier_mode(
    input: &Path,
    output: &Path,
    networks: &Networks,
    options: &CleanOptions,
) -> Result<Option<OutlierMode>> {
    if pointclean_io::same_file(input, output) {
        return Err(Error::Options(format!(
            "{}: the output is the input; refusing to overwrite it",
            output.display()
        )));
    }
    let out_format = options
        .sink
        .format
        .or_else(|| Format::from_extension(output))
        .ok_or_else(|| {
            Error::Options(format!(
                "{}: the output's extension names no format (las, laz, ply, xyz, csv)",
                output.display()
            ))
        })?;
    let las_out = matches!(out_format, Format::Las | Format::Laz);
    if options.scores && networks.outliers.is_none() {
        return Err(Error::Options("scores need the outlier stage".into()));
    }
    if networks.outliers.is_none() && networks.denoise.is_none() {
        return Err(Error::Options(
            "nothing to do: both the outlier and the denoising stage are off".into(),
        ));
    }
    Ok(networks.outliers.map(|_| {
        options.outliers.unwrap_or(if las_out {
            OutlierMode::Classify
        } else {
            OutlierMode::Remove
        })
    }))
}

/// Where the run's scratch goes: `options.scratch`, else beside the output (the system's temporary directory for
/// a run in memory).
fn scratch_parent(options: &CleanOptions, output: &Path) -> PathBuf {
    if output.as_os_str().is_empty() {
        return options.scratch.clone().unwrap_or_else(std::env::temp_dir);
    }
    options
        .scratch
        .clone()
        .or_else(|| {
            output
                .parent()
                .filter(|p| !p.as_os_str().is_empty())
                .map(Path::to_path_buf)
        })
        .unwrap_or_else(|| PathBuf::from("."))
}
