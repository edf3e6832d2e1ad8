//! The tiles' work: every point binned into its tile's spill file, then `workers` threads that each take the next
//! tile, load its core and halo, run [`clean_tile`] and write the core results to the results store, reporting to
//! this thread over a bounded channel.

use std::path::Path;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Arc;
use std::time::Instant;

use crossbeam_channel::bounded;
use pointclean_spatial::{Spill, SpillWriter, Tiling};

use super::part::PartCells;
use super::plan::Plan;
use super::scan::{records, skipped, stream, InputFile};
use super::{CleanOptions, Event, OutlierCounts, Report};
use crate::airborne::{role, RoleRules};
use crate::error::{Error, Result};
use crate::results::{PointResult, ResultStore};
use crate::settings::{Networks, Settings};
use crate::tile::{clean_tile, TileInput, TileStats};

/// Reads file `core` of `files` again and bins every point of it that is cleaned into its tile of `tiling`, with
/// its role tag (on an airborne tile, from `rules`); then the points of the `neighbours` within the halo, as
/// halo-only points. With a `part`, only the file's points in that part are cores, the others halo-only.
/// Indices are the run's (file offset + index in the file).
#[allow(clippy::too_many_arguments)]
pub(super) fn bin(
    files: &[InputFile],
    core: usize,
    part: Option<&PartCells>,
    neighbours: &[usize],
    options: &CleanOptions,
    rules: Option<&RoleRules>,
    tiling: Tiling,
    scratch: &Path,
    progress: &(dyn Fn(Event) + Sync),
    report: &mut Report,
) -> Result<Spill> {
    let t = Instant::now();
    let total = std::iter::once(core)
        .chain(neighbours.iter().copied())
        .map(|k| files[k].points)
        .sum();
    progress(Event::Stage {
        name: "bin",
        total: Some(total),
    });
    let mut writer = SpillWriter::new(tiling, Some(scratch), 64 << 20)?;
    for k in std::iter::once(core).chain(neighbours.iter().copied()) {
        let cores = match (k == core, part) {
            (false, _) => Cores::None,
            (true, None) => Cores::All,
            (true, Some(p)) => Cores::Part(p),
        };
        bin_file(&files[k], cores, options, rules, &mut writer, progress)?;
    }
    let spill = writer.finish()?;
    report.seconds.bin = t.elapsed().as_secs_f64();
    Ok(spill)
}

/// Which of a file's points are cores.
enum Cores<'a> {
    All,
    Part(&'a PartCells),
    None,
}

/// Bins the points of `file` that are cleaned: into their tiles' cores where `cores` says, else as halo-only
/// points.
fn bin_file(
    file: &InputFile,
    cores: Cores,
    options: &CleanOptions,
    rules: Option<&RoleRules>,
    writer: &mut SpillWriter,
    progress: &(dyn Fn(Event) + Sync),
) -> Result<()> {
    stream(file, options.chunk_points, &options.cancel, |info, chunk| {
        let skip = skipped(info, chunk, options.skip_classified);
        let records = rules.and_then(|_| records(info, chunk));
        for i in (0..chunk.len()).filter(|&i| !skip[i]) {
            let tag = match (rules, &records) {
                (Some(rules), Some(r)) => rules.tag(r[i].0, r[i].1),
                _ => role::ANY,
            };
            let index = file.offset + chunk.index[i];
            let core = match cores {
                Cores::All => true,
                Cores::Part(p) => p.holds(&chunk.xyz[i]),
                Cores::None => false,
            };
            if core {
                writer.push_tagged(index, chunk.xyz[i], tag)?;
            } else {
                writer.push_halo(index, chunk.xyz[i], tag)?;
            }
        }
        progress(Event::Advance(chunk.len() as u64));
        Ok(())
    })?;
    Ok(())
}

/// Cleans every tile of `spill` that holds points into `store`; the tiles, for the merge. Fills the report's
/// counts and worker seconds.
pub(super) fn clean_tiles(
    spill: &Spill,
    networks: &Networks,
    options: &CleanOptions,
    plan: &Plan,
    store: &ResultStore,
    progress: &(dyn Fn(Event) + Sync),
    report: &mut Report,
) -> Result<Vec<usize>> {
    let t = Instant::now();
    let counts = spill.core_counts();
    let tiles: Vec<usize> = (0..counts.len()).filter(|&i| counts[i] > 0).collect();
    let count = plan.count;
    report.tiles = tiles.len();
    let threads = options.threads.max(1);
    let workers = if plan.planned {
        1
    } else {
        threads.min(tiles.len()).max(1)
    };
    report.workers = workers;
    let mut settings = plan.settings.clone();
    settings.threads = (threads / workers).max(1);
    progress(Event::Stage {
        name: "clean",
        total: Some(count),
    });
    let (total, load_seconds) = run_workers(spill, &tiles, workers, networks, &settings, options, store, progress)?;
    if total.core as u64 != count {
        return Err(Error::Internal(format!(
            "{} core results for {count} points",
            total.core
        )));
    }
    add_tile_stats(report, &total);
    report.seconds.load = load_seconds;
    report.seconds.clean = t.elapsed().as_secs_f64();
    Ok(tiles)
}

/// `workers` threads over `tiles`: the summed tile statistics and load seconds, or the first error (which stops
/// every worker at its next tile).
#[allow(clippy::too_many_arguments)]
fn run_workers(
    spill: &Spill,
    tiles: &[usize],
    workers: usize,
    networks: &Networks,
    settings: &Settings,
    options: &CleanOptions,
    store: &ResultStore,
    progress: &(dyn Fn(Event) + Sync),
) -> Result<(TileStats, f64)> {
    let next = AtomicUsize::new(0);
    let failed = Arc::new(AtomicBool::new(false));
    let (done_tx, done_rx) = bounded::<Result<(TileStats, f64)>>(workers);
    let mut total = TileStats::default();
    let mut load_seconds = 0.0;
    let mut first_error: Option<Error> = None;
    std::thread::scope(|scope| {
        for _ in 0..workers {
            let done_tx = done_tx.clone();
            let (next, failed) = (&next, &failed);
            scope.spawn(move || loop {
                if failed.load(Ordering::Relaxed) {
                    break;
                }
                let Some(&t) = tiles.get(next.fetch_add(1, Ordering::Relaxed)) else {
                    break;
                };
                let r = clean_one(spill, t, networks, settings, options, store);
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
    match first_error {
        Some(e) => Err(e),
        None => Ok((total, load_seconds)),
    }
}

/// Loads tile `t`, cleans it and stores its core results; its statistics and load seconds.
fn clean_one(
    spill: &Spill,
    t: usize,
    networks: &Networks,
    settings: &Settings,
    options: &CleanOptions,
    store: &ResultStore,
) -> Result<(TileStats, f64)> {
    options.cancel.check()?;
    let lt = Instant::now();
    let tile = spill.load(t)?;
    let core = spill.tiling().core_bounds(t);
    let dist: Vec<f64> = tile
        .xyz
        .iter()
        .enumerate()
        .map(|(i, p)| if i < tile.core { 0.0 } else { core.distance(p, 2) })
        .collect();
    let load = lt.elapsed().as_secs_f64();
    let input = TileInput {
        original: &tile.original,
        xyz: &tile.xyz,
        dist: &dist,
        tag: if settings.airborne.is_some() { &tile.tag } else { &[] },
        core: tile.core,
    };
    let (cleaned, stats) = clean_tile(&input, networks, settings, &options.cancel)?;
    let mut results: Vec<PointResult> = (0..tile.core)
        .map(|i| PointResult {
            index: tile.original[i],
            xyz: cleaned.xyz[i],
            score: cleaned.score[i],
            outlier: cleaned.outlier[i],
            passes: cleaned.passes[i],
        })
        .collect();
    store.write(t, &mut results)?;
    Ok((stats, load))
}

/// The tiles' summed counts and worker seconds into the report.
fn add_tile_stats(report: &mut Report, total: &TileStats) {
    report.halo_overhead = total.points as f64 / total.core.max(1) as f64;
    report.outlier_patches = total.outlier_patches;
    report.outliers_by = OutlierCounts {
        network: total.flagged_network as u64,
        isolation: total.flagged_isolation as u64,
        off_surface: total.flagged_off_surface as u64,
        spacing: total.flagged_spacing as u64,
        noise_band: total.kept_in_noise_band as u64,
    };
    if let Some(a) = &mut report.airborne {
        let c = total.airborne;
        a.low_noise = c.low as u64;
        a.high_noise = c.high as u64;
        a.left_by_class = c.left_by_class as u64;
        a.left_by_returns = c.left_by_returns as u64;
        a.left_by_geometry = c.left_by_geometry as u64;
        a.left_by_fit = c.left_by_fit as u64;
    }
    report.denoise_patches = total.denoise_patches;
    report.denoise_rows = total.denoise_rows;
    report.mean_passes = total.core_passes / total.core.max(1) as f64;
    report.seconds.patches = total.patch_seconds;
    report.seconds.outlier_network = total.outlier_seconds;
    report.seconds.denoise_network = total.denoise_seconds;
    report.seconds.neighbours = total.neighbour_seconds;
}
