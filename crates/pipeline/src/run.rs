//! `clean_file`: the streaming run over a file, as stages joined by bounded channels.
//!
//! 1. **scan** (reader thread → main): bounds, count and a sample for the radius and for the two cloud-wide
//!    checks ([`Settings::noise_free_check`]: a cloud that reads noise-free is not denoised;
//!    [`Settings::contamination_check`]: one crowded with outliers gets the spacing test); points already
//!    classified as noise are set aside when asked.
//! 2. **bin** (reader thread → main): every point into its tile's spill file ([`SpillWriter`]).
//! 3. **clean** (`workers` threads): each takes the next tile, loads core + halo, runs [`clean_tile`], writes the
//!    core results to the results spill and reports to the main thread over a bounded channel. Planned tiles use
//!    the whole memory budget and one worker with every thread inside the tile (less halo); an explicit tile size
//!    runs one tile per thread.
//! 4. **merge** (reader thread → main): the input is read again and every point written in its input order, with
//!    its result from the k-way merge of the results spill.
//!
//! Memory: at most `workers` tiles (sized by the memory budget), two chunks in flight per channel, one block per
//! tile in the merge. Scratch lives in temporary directories removed on return, error or interrupt.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Arc;
use std::time::Instant;

use crossbeam_channel::bounded;
use pointclean_io::{edit, Dimension, Format, PointChunk, ScalarType, SinkOptions, SourceInfo};
use pointclean_spatial::{Bounds, GridMode, RadiusPolicy, SpillWriter, TileBudget, Tiling};
use serde::Serialize;

use crate::airborne::{self, role, Airborne, AirborneCounts, AlsNoise, RoleRules, OPEN_CLASSES, SURFACE_CLASSES};
use crate::error::{Error, Result};
use crate::height_fit::SurfaceFit;
use crate::results::{PointResult, ResultStore};
use crate::tile::{clean_tile, Networks, Reach, Settings, TileInput, TileStats};
use crate::Cancel;

/// What happens to the points judged outliers.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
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
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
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
    /// Classes denoised on a classified airborne tile; `None`: [`SURFACE_CLASSES`].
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

/// Progress of a run, for bars.
#[derive(Debug, Clone, PartialEq)]
pub enum Event {
    /// A stage starts; `total` units of work (points) if known.
    Stage {
        /// `scan`, `bin`, `clean`, `write`.
        name: &'static str,
        /// Units of work.
        total: Option<u64>,
    },
    /// `done` more units of the current stage.
    Advance(u64),
    /// A sentence worth showing (the radius chosen, the tiling).
    Note(String),
}

/// Counts and timings of a run (`--report`).
#[derive(Debug, Clone, Default, Serialize)]
pub struct Report {
    /// The input.
    pub input: PathBuf,
    /// The output.
    pub output: PathBuf,
    /// Points read.
    pub points_in: u64,
    /// Points written.
    pub points_out: u64,
    /// Points already classified as noise that were passed through (with `skip_classified`).
    pub skipped_classified: u64,
    /// Points judged outliers.
    pub outliers: u64,
    /// Of those, the ones the outlier network flags, and the ones the isolation and the off-surface tests add.
    pub outliers_by: OutlierCounts,
    /// Outliers dropped (remove mode).
    pub removed: u64,
    /// Points written whose position changed.
    pub moved: u64,
    /// Outlier handling used.
    pub outlier_mode: Option<OutlierMode>,
    /// Patch radius in file units.
    pub radius: f64,
    /// How the radius was chosen.
    pub radius_reason: String,
    /// Patch radius of the outlier pass in file units (a fraction of `radius`), 0 without one.
    pub outlier_radius: f64,
    /// Halo width in file units.
    pub halo: f64,
    /// Tiles holding points.
    pub tiles: usize,
    /// Tile side in file units.
    pub tile_size: f64,
    /// Worker threads cleaning tiles.
    pub workers: usize,
    /// Denoising passes: the most a point can get (the halo allows for them).
    pub iterations: usize,
    /// Share of the scan's sample that reads noise-free (`Settings::noise_free_check`); `None` where the check
    /// did not run. At least `PassSchedule::noise_free`: the cloud was not denoised (`iterations` 0).
    pub noise_free_share: Option<f64>,
    /// Share of the scan's sample that the outlier network flags (`Settings::contamination_check`); `None` where
    /// the check did not run.
    pub contaminated_share: Option<f64>,
    /// The cloud's typical spacing, where that share made it contaminated and the spacing test ran
    /// (`Settings::typical_spacing`), in file units.
    pub typical_spacing: Option<f64>,
    /// Denoising passes per written point, on average (the pass schedule gives each point its own count).
    pub mean_passes: f64,
    /// Points loaded into tiles (core + halo) over core points.
    pub halo_overhead: f64,
    /// Patches through each network.
    pub outlier_patches: usize,
    /// Patches through the denoiser.
    pub denoise_patches: usize,
    /// Seconds per stage (wall clock), and inside the clean stage the summed worker seconds per step.
    pub seconds: StageSeconds,
    /// Points in per second, end to end.
    pub points_per_second: f64,
    /// Peak resident memory of the process (VmHWM), bytes, where the OS tells.
    pub peak_rss_bytes: Option<u64>,
    /// How the run treated an airborne tile; `None` for an object scan.
    pub airborne: Option<AirborneReport>,
}

/// What the airborne rules did in a run ([`Report::airborne`]).
#[derive(Debug, Clone, Default, Serialize)]
pub struct AirborneReport {
    /// The file is classified: classes decided what was denoised (else returns and geometry did).
    pub classified: bool,
    /// Classes denoised where classified.
    pub surface_classes: Vec<u8>,
    /// Metres per file unit, and where that came from (`crs`, `option` or `assumed`).
    pub metres_per_unit: f64,
    /// `crs`, `option` or `assumed` (no CRS unit: metres).
    pub unit_source: String,
    /// Points the noise tests found below the survey of their column (low noise).
    pub low_noise: u64,
    /// Points they found above it (high noise).
    pub high_noise: u64,
    /// Points not denoised because of their class.
    pub left_by_class: u64,
    /// Points not denoised because they are a return of a pulse that went on (multi-return, not the last).
    pub left_by_returns: u64,
    /// Points not denoised because their neighbourhood is volumetric at every scale.
    pub left_by_geometry: u64,
    /// Surface points the height-field fit left where they were (their group reads noise-free, or the fit does
    /// not describe the surface there).
    pub left_by_fit: u64,
    /// The ground's noise (metres: the median residual of its reference fits) where it passes the gate and the
    /// ground is denoised; `None`: it reads noise-free and is left.
    pub ground_noise: Option<f64>,
    /// The same for the other surface classes.
    pub other_surface_noise: Option<f64>,
    /// Points of the full-density windows the noise was read on.
    pub window_points: u64,
}

/// Who flagged a run's outliers ([`Report::outliers_by`]); they sum to [`Report::outliers`].
#[derive(Debug, Clone, Default, Serialize)]
pub struct OutlierCounts {
    /// Flagged by the outlier network.
    pub network: u64,
    /// Added by the isolation test.
    pub isolation: u64,
    /// Added by the off-surface test (not also isolated).
    pub off_surface: u64,
    /// Added by the spacing test (neither isolated nor off the surface).
    pub spacing: u64,
}

/// Wall-clock seconds per stage, and summed worker seconds per step of the clean stage.
#[derive(Debug, Clone, Default, Serialize)]
pub struct StageSeconds {
    /// Bounds and sample.
    pub scan: f64,
    /// The noise-free check on the sample (`Settings::noise_free_check`; 0 where it did not run).
    pub noise_check: f64,
    /// The contamination check on the sample (`Settings::contamination_check`; 0 where it did not run).
    pub contamination_check: f64,
    /// Binning into tiles.
    pub bin: f64,
    /// Cleaning the tiles (wall clock).
    pub clean: f64,
    /// Merging and writing.
    pub write: f64,
    /// The whole run.
    pub total: f64,
    /// Worker seconds loading tiles.
    pub load: f64,
    /// Worker seconds cutting patches.
    pub patches: f64,
    /// Worker seconds in the outlier network.
    pub outlier_network: f64,
    /// Worker seconds in the denoiser.
    pub denoise_network: f64,
    /// Worker seconds building indices and inflation neighbourhoods and inflating.
    pub neighbours: f64,
}

/// Peak resident set size of this process, from `/proc/self/status`.
pub fn peak_rss() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}

/// Reads `path` on a reader thread, handing each chunk to `f` on this thread (two chunks in flight at most).
fn stream(
    path: &Path,
    chunk_points: usize,
    cancel: &Cancel,
    mut f: impl FnMut(&SourceInfo, &mut PointChunk) -> Result<()>,
) -> Result<SourceInfo> {
    let (info_tx, info_rx) = bounded::<Result<SourceInfo>>(1);
    let (tx, rx) = bounded::<Result<PointChunk>>(2);
    let (back_tx, back_rx) = bounded::<PointChunk>(3);
    let stop = AtomicBool::new(false);
    std::thread::scope(|scope| {
        let stop = &stop;
        scope.spawn(move || {
            let mut source = match pointclean_io::open(path) {
                Ok(s) => s,
                Err(e) => {
                    let _ = info_tx.send(Err(e.into()));
                    return;
                }
            };
            if info_tx.send(Ok(source.info().clone())).is_err() {
                return;
            }
            while !stop.load(Ordering::Relaxed) {
                let mut chunk = back_rx.try_recv().unwrap_or_default();
                match source.read_chunk(chunk_points, &mut chunk) {
                    Ok(0) => break,
                    Ok(_) => {
                        if tx.send(Ok(chunk)).is_err() {
                            break;
                        }
                    }
                    Err(e) => {
                        let _ = tx.send(Err(e.into()));
                        break;
                    }
                }
            }
        });
        let info = info_rx.recv().map_err(|_| Error::Internal("reader ended".into()))??;
        let result = (|| {
            for chunk in rx.iter() {
                cancel.check()?;
                let mut chunk = chunk?;
                f(&info, &mut chunk)?;
                let _ = back_tx.try_send(chunk);
            }
            Ok(())
        })();
        stop.store(true, Ordering::Relaxed);
        drop(rx);
        result.map(|_| info)
    })
}

/// A point's class and `[return number, number of returns]`.
type Record = (u8, [u8; 2]);

/// The most points the full-density windows hold ([`Windows`]).
const WINDOW_POINTS: usize = 200_000;

/// Full-density windows of a LAS file: cells of a 32 × 32 grid over its header's bounds, drawn (by a fixed hash)
/// so that they hold about [`WINDOW_POINTS`] of its points; every cell where it has fewer points.
struct Windows {
    min: [f64; 2],
    cell: [f64; 2],
    share: f64,
}

impl Windows {
    const GRID: usize = 32;

    fn of(info: &SourceInfo, wanted: bool) -> Option<Windows> {
        let header = info.las_header.as_ref().filter(|_| wanted)?;
        let b = header.bounds();
        let span = [b.max.x - b.min.x, b.max.y - b.min.y];
        if !(span[0] >= 0.0 && span[1] >= 0.0 && span.iter().all(|s| s.is_finite())) {
            return None;
        }
        let n = header.number_of_points().max(1) as f64;
        Some(Windows {
            min: [b.min.x, b.min.y],
            cell: span.map(|s| (s / Self::GRID as f64).max(f64::MIN_POSITIVE)),
            share: (WINDOW_POINTS as f64 / n).min(1.0),
        })
    }

    fn holds(&self, p: &[f64; 3]) -> bool {
        if self.share >= 1.0 {
            return true;
        }
        let c = |k: usize| (((p[k] - self.min[k]) / self.cell[k]).floor().max(0.0) as u64).min(Self::GRID as u64 - 1);
        let h = pointclean_spatial::SplitMix64::new(c(0) * Self::GRID as u64 + c(1)).next_u64();
        (h >> 11) as f64 / (1u64 << 53) as f64 <= self.share
    }
}

/// The class and returns of each point of `chunk`; `None` for a source that is not LAS.
fn records(info: &SourceInfo, chunk: &PointChunk) -> Option<Vec<Record>> {
    let returns = edit::returns(chunk)?;
    let classes = edit::classification(info, chunk)?;
    Some(classes.into_iter().zip(returns).collect())
}

/// What the records of a file say about it, gathered while scanning: the classes seen, whether any pulse has
/// several returns, whether it is LAS.
struct RecordFacts {
    classes: [bool; 256],
    multi_return: bool,
    las: bool,
}

impl Default for RecordFacts {
    fn default() -> RecordFacts {
        RecordFacts {
            classes: [false; 256],
            multi_return: false,
            las: false,
        }
    }
}

impl RecordFacts {
    /// Notes `chunk`'s classes and returns (when `wanted`) and returns them per point; `None` for non-LAS.
    fn read(&mut self, info: &SourceInfo, chunk: &PointChunk, wanted: bool) -> Option<Vec<Record>> {
        if !wanted {
            return None;
        }
        let records = records(info, chunk)?;
        self.las = true;
        for &(c, r) in &records {
            self.classes[c as usize] = true;
            self.multi_return |= r[1] > 1;
        }
        Some(records)
    }

    /// Some point has a class that says what it hit.
    fn classified(&self) -> bool {
        (0..256).any(|c| self.classes[c] && !OPEN_CLASSES.contains(&(c as u8)))
    }

    /// Is the file an airborne tile under `options`?
    fn airborne(&self, options: &CleanOptions) -> bool {
        match options.airborne {
            AirborneMode::Off => false,
            AirborneMode::On => self.las,
            AirborneMode::Auto => self.las && (self.classified() || self.multi_return),
        }
    }
}

/// Which points of a chunk are skipped (already noise), when asked.
fn skipped(info: &SourceInfo, chunk: &PointChunk, skip: bool) -> Vec<bool> {
    // Decoding the classes costs a pass over the records: only when asked.
    match skip.then(|| edit::classification(info, chunk)).flatten() {
        Some(c) => c.iter().map(|c| NOISE_CLASSES.contains(c)).collect(),
        None => vec![false; chunk.len()],
    }
}

/// Cleans `input` into `output`: the whole run (see the module doc). The output appears only on success.
pub fn clean_file(
    input: &Path,
    output: &Path,
    networks: &Networks,
    options: &CleanOptions,
    progress: &(dyn Fn(Event) + Sync),
) -> Result<Report> {
    let start = Instant::now();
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
    let mode = networks.outliers.map(|_| {
        options.outliers.unwrap_or(if las_out {
            OutlierMode::Classify
        } else {
            OutlierMode::Remove
        })
    });
    if options.scores && networks.outliers.is_none() {
        return Err(Error::Options("scores need the outlier stage".into()));
    }
    if networks.outliers.is_none() && networks.denoise.is_none() {
        return Err(Error::Options(
            "nothing to do: both the outlier and the denoising stage are off".into(),
        ));
    }
    let mut report = Report {
        input: input.to_path_buf(),
        output: output.to_path_buf(),
        outlier_mode: mode,
        iterations: if networks.denoise.is_some() {
            options.settings.iterations
        } else {
            0
        },
        ..Report::default()
    };
    let cancel = &options.cancel;

    // 1. Scan: bounds, count, sample.
    let t = Instant::now();
    let mut bounds: Option<Bounds> = None;
    let mut count = 0u64;
    let mut skipped_count = 0u64;
    let mut sample: Vec<[f64; 3]> = Vec::new();
    // The class and returns of each sample point, for the airborne roles (decided once the whole file is read).
    let mut sample_records: Vec<Record> = Vec::new();
    let mut facts = RecordFacts::default();
    // Full-density windows of the file, where the surfaces' noise is read (a thinned sample reads sparser ones).
    let mut windows: Option<Option<Windows>> = None;
    let mut window_points: Vec<([f64; 3], Record)> = Vec::new();
    let mut stride = 1u64;
    const SAMPLE: usize = 200_000;
    progress(Event::Stage {
        name: "scan",
        total: None,
    });
    let info = stream(input, options.chunk_points, cancel, |info, chunk| {
        let skip = skipped(info, chunk, options.skip_classified);
        let records = facts.read(info, chunk, options.airborne != AirborneMode::Off);
        let windows = windows.get_or_insert_with(|| Windows::of(info, options.airborne != AirborneMode::Off));
        for (i, p) in chunk.xyz.iter().enumerate() {
            if skip[i] {
                skipped_count += 1;
                continue;
            }
            match &mut bounds {
                Some(b) => b.extend(*p),
                None => bounds = Bounds::of([*p]),
            }
            if let (Some(w), Some(r)) = (&*windows, &records) {
                if w.holds(p) && window_points.len() < WINDOW_POINTS {
                    window_points.push((*p, r[i]));
                }
            }
            if count.is_multiple_of(stride) {
                sample.push(*p);
                if let Some(r) = &records {
                    sample_records.push(r[i]);
                }
                if sample.len() >= 2 * SAMPLE {
                    stride *= 2;
                    let mut k = 0;
                    sample.retain(|_| {
                        k += 1;
                        (k - 1) % 2 == 0
                    });
                    let mut k = 0;
                    sample_records.retain(|_| {
                        k += 1;
                        (k - 1) % 2 == 0
                    });
                }
            }
            count += 1;
        }
        report.points_in += chunk.len() as u64;
        progress(Event::Advance(chunk.len() as u64));
        Ok(())
    })?;
    report.skipped_classified = skipped_count;
    report.seconds.scan = t.elapsed().as_secs_f64();
    // The sample's share of the points it was drawn from (1 up to 400k points).
    let mut sampled_share = sample.len() as f64 / count.max(1) as f64;
    // An airborne tile: the roles of its points, and the noise tests in its units.
    let rules = facts.airborne(options).then(|| RoleRules {
        classified: facts.classified(),
        surface_classes: options
            .denoise_classes
            .clone()
            .unwrap_or_else(|| SURFACE_CLASSES.to_vec()),
    });
    let (metres_per_unit, unit_source) = match (options.metres_per_unit, info.las_header.as_ref()) {
        (Some(m), _) => (m, "option"),
        (None, Some(h)) => pointclean_io::crs::metres_per_unit(h).map_or((1.0, "assumed"), |m| (m, "crs")),
        (None, None) => (1.0, "assumed"),
    };
    if let Some(rules) = &rules {
        report.airborne = Some(AirborneReport {
            classified: rules.classified,
            surface_classes: rules.surface_classes.clone(),
            metres_per_unit,
            unit_source: unit_source.into(),
            ..AirborneReport::default()
        });
        // The radius is the surfaces': judged on the points that may move.
        let may_move =
            |&(class, returns): &Record| matches!(role::of(rules.tag(class, returns)), role::SURFACE | role::GEOMETRY);
        let keep: Vec<bool> = sample_records.iter().map(may_move).collect();
        sampled_share = sample.len() as f64 / count.max(1) as f64;
        if keep.iter().filter(|&&k| k).count() > 1 {
            let mut it = keep.iter();
            sample.retain(|_| *it.next().expect("one record per sample point"));
        }
    }

    // The target description: scores and (for column formats) a classification attribute.
    let mut classify_info = info.clone();
    let needs_class_dim = mode == Some(OutlierMode::Classify)
        && info.las_header.is_none()
        && info.schema.find(edit::CLASSIFICATION).is_none();
    if needs_class_dim {
        classify_info = edit::with_dimension(&info, Dimension::new(edit::CLASSIFICATION, ScalarType::U8))?;
    }
    let mut target = if options.scores {
        edit::with_dimension(&classify_info, edit::float_dimension(SCORE_ATTRIBUTE))?
    } else {
        classify_info.clone()
    };
    if mode == Some(OutlierMode::Remove) {
        // The count is known only at the end (the PLY writer then fills it in; LAS headers always are).
        target.point_count = None;
    }

    let scratch_parent = options
        .scratch
        .clone()
        .or_else(|| {
            output
                .parent()
                .filter(|p| !p.as_os_str().is_empty())
                .map(Path::to_path_buf)
        })
        .unwrap_or_else(|| PathBuf::from("."));
    let store = ResultStore::new(&scratch_parent)?;
    let mut tiles_with_points = Vec::new();

    if let Some(extent) = bounds {
        // The sample's share of the points it stands for (on an airborne tile: of those the denoiser may move).
        let fraction = sampled_share;
        // 2. Radius and tiling.
        // `auto`: the median ball holds AUTO_BALL_PATCHES patches' worth of points, the density the networks were
        // trained at (see AUTO_BALL_PATCHES).
        let points = AUTO_BALL_PATCHES
            * networks
                .denoise
                .or(networks.outliers)
                .map_or(128, |n| n.config().points);
        let choice = options
            .radius
            .resolve(extent.diagonal(), &sample, fraction, points, options.settings.seed)
            .ok_or_else(|| {
                Error::Options(format!(
                    "{}: too few points ({count}) to choose a radius from the density; pass --radius",
                    input.display()
                ))
            })?;
        if !(choice.radius > 0.0 && choice.radius.is_finite()) {
            return Err(Error::Options(format!(
                "{}: the patch radius came out as {} ({}); pass --radius",
                input.display(),
                choice.radius,
                choice.reason
            )));
        }
        let mut settings = options.settings.clone();
        settings.radius = choice.radius;
        if let Some(rules) = &rules {
            let t = Instant::now();
            let fit = SurfaceFit::default();
            let points: Vec<([f64; 3], u8)> = window_points
                .iter()
                .map(|&(p, (c, ret))| (p, rules.tag(c, ret)))
                .collect();
            let threads = options.threads.max(1);
            let surface_noise = airborne::surface_noise(&points, &fit, metres_per_unit, choice.radius, threads);
            if let Some(a) = &mut report.airborne {
                a.ground_noise = surface_noise[0].map(|v| v * metres_per_unit);
                a.other_surface_noise = surface_noise[1].map(|v| v * metres_per_unit);
                a.window_points = points.len() as u64;
            }
            settings.airborne = Some(Airborne {
                noise: AlsNoise {
                    metres_per_unit,
                    ..options.als
                },
                fit,
                surface_noise,
            });
            report.seconds.noise_check = t.elapsed().as_secs_f64();
        }
        drop(window_points);
        // A cloud that reads noise-free is not denoised (`PassSchedule::noise_free`), judged on the sample: its
        // memory is the sample's noise estimate (up to 400k points, whatever the file's size).
        let t = Instant::now();
        // Every thread (the verdict does not depend on them); the tiles' share is set below.
        settings.threads = options.threads.max(1);
        if rules.is_none() {
            if let Some(check) = settings.skip_denoising_if_noise_free(networks, &sample) {
                report.noise_free_share = Some(check.share);
                report.iterations = settings.iterations;
            }
            report.seconds.noise_check = t.elapsed().as_secs_f64();
        }
        // A cloud crowded with outliers gets the spacing test (`SpacingTest`), judged on the sample too.
        let t = Instant::now();
        let contamination = if rules.is_some() {
            // The noise tests of an airborne tile read no network and need no spacing test.
            None
        } else {
            settings.flag_sparse_if_contaminated(networks, &sample, fraction, cancel)?
        };
        if let Some(check) = contamination {
            report.contaminated_share = Some(check.share);
            report.typical_spacing = check.spacing;
        }
        report.seconds.contamination_check = t.elapsed().as_secs_f64();
        drop(sample);
        report.radius = choice.radius;
        report.radius_reason = choice.reason.clone();
        report.outlier_radius = networks.outliers.map_or(0.0, |n| settings.outlier_patch_radius(n));
        let reach = Reach::of(networks, &settings);
        let halo = reach.halo(choice.radius) * (1.0 + 1e-6) + choice.radius * 1e-6;
        report.halo = halo;
        let threads = options.threads.max(1);
        let budget_bytes = options.memory_limit.saturating_sub(options.memory_limit / 4);
        // Planned tiles take the whole budget and are cleaned one at a time, all threads inside the tile: the
        // halo (11 r for dense heads) costs far more on the smaller tiles that parallel workers would need (2M-point
        // scan: 9 half-budget tiles load 1.84× the points, 20.3k vs 16.9k points/s). A given `tile_size` runs
        // `threads` tiles at once, one thread each.
        let planned = options.tile_size.is_none();
        let tiling = match options.tile_size {
            Some(size) => Tiling::new(extent, size, GridMode::Xy, halo)?,
            None => Tiling::plan(
                extent,
                count,
                TileBudget {
                    memory_bytes: budget_bytes,
                    bytes_per_point: BYTES_PER_POINT,
                    workers: 1,
                },
                GridMode::Xy,
                halo,
            )?,
        };
        report.tile_size = tiling.tile_size();
        let outlier_patches = if networks.outliers.is_some() && report.outlier_radius != choice.radius {
            format!(" (outlier patches {:.6})", report.outlier_radius)
        } else {
            String::new()
        };
        progress(Event::Note(format!(
            "radius {:.6} ({}){outlier_patches}, halo {:.6}, {} tile(s) of {:.3}",
            choice.radius,
            choice.reason,
            halo,
            tiling.len(),
            report.tile_size
        )));

        // 3. Bin.
        let t = Instant::now();
        progress(Event::Stage {
            name: "bin",
            total: Some(report.points_in),
        });
        let mut writer = SpillWriter::new(tiling, Some(&scratch_parent), 64 << 20)?;
        let mut idx = Vec::new();
        let mut pts = Vec::new();
        let mut tags = Vec::new();
        stream(input, options.chunk_points, cancel, |info, chunk| {
            let skip = skipped(info, chunk, options.skip_classified);
            let records = rules.as_ref().and_then(|_| records(info, chunk));
            idx.clear();
            pts.clear();
            tags.clear();
            for i in 0..chunk.len() {
                if !skip[i] {
                    idx.push(chunk.index[i]);
                    pts.push(chunk.xyz[i]);
                    let tag = match (&rules, &records) {
                        (Some(rules), Some(r)) => rules.tag(r[i].0, r[i].1),
                        _ => role::ANY,
                    };
                    tags.push(tag);
                }
            }
            writer.extend_tagged(&idx, &pts, &tags)?;
            progress(Event::Advance(chunk.len() as u64));
            Ok(())
        })?;
        let spill = writer.finish()?;
        report.seconds.bin = t.elapsed().as_secs_f64();

        // 4. Clean tiles.
        let t = Instant::now();
        let counts = spill.core_counts().to_vec();
        tiles_with_points = (0..counts.len()).filter(|&i| counts[i] > 0).collect::<Vec<_>>();
        report.tiles = tiles_with_points.len();
        let workers = if planned {
            1
        } else {
            threads.min(tiles_with_points.len()).max(1)
        };
        report.workers = workers;
        settings.threads = (threads / workers).max(1);
        progress(Event::Stage {
            name: "clean",
            total: Some(count),
        });
        let next = AtomicUsize::new(0);
        let failed = Arc::new(AtomicBool::new(false));
        let (done_tx, done_rx) = bounded::<Result<(TileStats, f64)>>(workers);
        let mut total = TileStats::default();
        let mut load_seconds = 0.0;
        let mut first_error: Option<Error> = None;
        std::thread::scope(|scope| {
            for _ in 0..workers {
                let done_tx = done_tx.clone();
                let (spill, tiles, next, failed, store, settings) =
                    (&spill, &tiles_with_points, &next, &failed, &store, &settings);
                scope.spawn(move || loop {
                    if failed.load(Ordering::Relaxed) {
                        break;
                    }
                    let k = next.fetch_add(1, Ordering::Relaxed);
                    let Some(&t) = tiles.get(k) else { break };
                    let r = (|| -> Result<(TileStats, f64)> {
                        cancel.check()?;
                        let lt = Instant::now();
                        let tile = spill.load(t)?;
                        let core = spill.tiling().core_bounds(t);
                        let dims = 2;
                        let dist: Vec<f64> = tile
                            .xyz
                            .iter()
                            .enumerate()
                            .map(|(i, p)| if i < tile.core { 0.0 } else { core.distance(p, dims) })
                            .collect();
                        let load = lt.elapsed().as_secs_f64();
                        let (cleaned, stats) = clean_tile(
                            &TileInput {
                                original: &tile.original,
                                xyz: &tile.xyz,
                                dist: &dist,
                                tag: if settings.airborne.is_some() { &tile.tag } else { &[] },
                                core: tile.core,
                            },
                            networks,
                            settings,
                            cancel,
                        )?;
                        let mut results: Vec<PointResult> = (0..tile.core)
                            .map(|i| PointResult {
                                index: tile.original[i],
                                xyz: cleaned.xyz[i],
                                score: cleaned.score[i],
                                outlier: cleaned.outlier[i],
                            })
                            .collect();
                        store.write(t, &mut results)?;
                        Ok((stats, load))
                    })();
                    let bad = r.is_err();
                    if done_tx.send(r).is_err() || bad {
                        failed.store(true, Ordering::Relaxed);
                        break;
                    }
                });
            }
            drop(done_tx);
            for r in done_rx.iter() {
                match r {
                    Ok((stats, load)) => {
                        progress(Event::Advance(stats.core as u64));
                        total.add(&stats);
                        load_seconds += load;
                    }
                    Err(e) => {
                        failed.store(true, Ordering::Relaxed);
                        first_error.get_or_insert(e);
                    }
                }
            }
        });
        if let Some(e) = first_error {
            return Err(e);
        }
        if total.core as u64 != count {
            return Err(Error::Internal(format!(
                "{} core results for {count} points",
                total.core
            )));
        }
        report.halo_overhead = total.points as f64 / total.core.max(1) as f64;
        report.outlier_patches = total.outlier_patches;
        report.outliers_by = OutlierCounts {
            network: total.flagged_network as u64,
            isolation: total.flagged_isolation as u64,
            off_surface: total.flagged_off_surface as u64,
            spacing: total.flagged_spacing as u64,
        };
        if let Some(a) = &mut report.airborne {
            let c: AirborneCounts = total.airborne;
            a.low_noise = c.low as u64;
            a.high_noise = c.high as u64;
            a.left_by_class = c.left_by_class as u64;
            a.left_by_returns = c.left_by_returns as u64;
            a.left_by_geometry = c.left_by_geometry as u64;
            a.left_by_fit = c.left_by_fit as u64;
        }
        report.denoise_patches = total.denoise_patches;
        report.mean_passes = total.core_passes / total.core.max(1) as f64;
        report.seconds.load = load_seconds;
        report.seconds.patches = total.patch_seconds;
        report.seconds.outlier_network = total.outlier_seconds;
        report.seconds.denoise_network = total.denoise_seconds;
        report.seconds.neighbours = total.neighbour_seconds;
        report.seconds.clean = t.elapsed().as_secs_f64();
    }

    // 5. Merge and write.
    let t = Instant::now();
    progress(Event::Stage {
        name: "write",
        total: Some(report.points_in),
    });
    let mut merge = store.merge(&tiles_with_points)?;
    let mut sink = pointclean_io::create(output, &target, &options.sink)?;
    let mut read_again = 0u64;
    let mut consumed = 0u64;
    let mut kept = 0u64;
    let mut xyz = Vec::new();
    let mut scores = Vec::new();
    let mut keep = Vec::new();
    let mut noise = Vec::new();
    stream(input, options.chunk_points, cancel, |info, chunk| {
        let n = chunk.len();
        read_again += n as u64;
        xyz.clear();
        scores.clear();
        keep.clear();
        noise.clear();
        let skip = skipped(info, chunk, options.skip_classified);
        for i in 0..n {
            let index = chunk.index[i];
            let mut p = chunk.xyz[i];
            let mut score = if skip[i] { 1.0 } else { 0.0 };
            let mut out = false;
            if merge.peek() == Some(index) {
                let r = merge.next_result()?.expect("peeked");
                consumed += 1;
                out = r.outlier;
                score = r.score;
                if !out {
                    p = r.xyz;
                }
            } else if !skip[i] {
                return Err(Error::Internal(format!("no result for point {index}")));
            }
            xyz.push(p);
            scores.push(score as f64);
            keep.push(!(out && mode == Some(OutlierMode::Remove)));
            if out {
                report.outliers += 1;
                if mode == Some(OutlierMode::Classify) {
                    noise.push(i);
                }
            }
        }
        let before: Vec<[f64; 3]> = chunk.xyz.clone();
        edit::set_xyz(info, chunk, &xyz)?;
        for i in 0..n {
            if keep[i] && chunk.xyz[i] != before[i] {
                report.moved += 1;
            }
        }
        if needs_class_dim {
            edit::push_attribute(&classify_info, chunk, &vec![0.0; n])?;
        }
        if !noise.is_empty() {
            edit::classify(&classify_info, chunk, &noise, options.noise_class, options.withheld)?;
        }
        if options.scores {
            edit::push_attribute(&target, chunk, &scores)?;
        }
        if keep.iter().any(|k| !k) {
            let removed = keep.iter().filter(|k| !**k).count() as u64;
            report.removed += removed;
            edit::retain(chunk, &keep)?;
        }
        kept += chunk.len() as u64;
        sink.write_chunk(chunk)?;
        progress(Event::Advance(n as u64));
        Ok(())
    })?;
    if merge.peek().is_some() || consumed != count {
        return Err(Error::Internal(format!(
            "{consumed} of {count} results were written; the input changed while it was being cleaned?"
        )));
    }
    if read_again != report.points_in {
        return Err(Error::Internal(format!(
            "the input held {} points on the first read and {read_again} on the last",
            report.points_in
        )));
    }
    // Checked before the output is moved into place: a failed check leaves no output.
    if kept + report.removed != report.points_in {
        return Err(Error::Internal(format!(
            "{} points in, {kept} written + {} removed",
            report.points_in, report.removed
        )));
    }
    let written = sink.finish()?;
    report.points_out = written;
    report.seconds.write = t.elapsed().as_secs_f64();
    report.seconds.total = start.elapsed().as_secs_f64();
    report.points_per_second = report.points_in as f64 / report.seconds.total.max(1e-9);
    report.peak_rss_bytes = peak_rss();
    Ok(report)
}
