//! From the scan to the tiles: the airborne roles and units, the patch radius, the surfaces' noise (airborne) or
//! the cloud-wide checks (object scans) and the halo, for the whole run ([`Prepared`]); then each file's tiling
//! ([`Plan::for_file`]). A cloud with nothing to clean (one point, every point in one place, too few points to
//! read a density from) gets no settings and passes through unchanged.

use std::path::Path;
use std::time::Instant;

use pointclean_spatial::{Bounds, GridMode, RadiusChoice, RadiusPolicy, TileBudget, Tiling};

use super::scan::{InputFile, Record, Scan};
use super::{AirborneReport, CleanOptions, Event, Report, AUTO_BALL_PATCHES, BYTES_PER_POINT};
use crate::airborne::{self, role, Airborne, AlsNoise, RoleRules, SURFACE_CLASSES};
use crate::error::{Error, Result};
use crate::height_fit::SurfaceFit;
use crate::reach::Reach;
use crate::settings::{Networks, Settings};

/// What a run decides from its scan, for every file it cleans: serialised in a catalogue's manifest, so that a
/// job run anywhere cleans its file exactly as the whole run would.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct Prepared {
    /// The inputs, in the run's order.
    pub files: Vec<InputFile>,
    /// The settings every tile runs (radius resolved); `None`: the cloud passes through
    /// ([`Report::passed_through`] says why).
    pub settings: Option<Settings>,
    /// The roles of an airborne tile's points; `None` for an object scan.
    pub rules: Option<RoleRules>,
    /// Halo width, file units.
    pub halo: f64,
    /// The run-wide part of each file's report (radius, checks, scan seconds).
    pub report: Report,
}

/// How one file's tiles are cleaned.
pub(super) struct Plan {
    /// The settings every tile runs (radius resolved; threads per tile set by the workers).
    pub settings: Settings,
    /// The tiles.
    pub tiling: Tiling,
    /// The tiling was planned from the memory budget (one tile at a time, every thread inside it).
    pub planned: bool,
    /// The roles of an airborne tile's points; `None` for an object scan.
    pub rules: Option<RoleRules>,
    /// Points to clean (the scan's count).
    pub count: u64,
}

impl Plan {
    /// The tiles of file `k` of `prepared` (its points cleaned, with `prepared`'s halo); `None` where the run
    /// passes through or the file has no point to clean.
    pub(super) fn for_file(
        prepared: &Prepared,
        k: usize,
        options: &CleanOptions,
        progress: &(dyn Fn(Event) + Sync),
    ) -> Result<Option<Plan>> {
        let file = &prepared.files[k];
        let Some(extent) = file.bounds() else {
            return Ok(None);
        };
        Plan::for_region(prepared, &file.path, extent, file.cleaned, options, progress)
    }

    /// The tiles over `extent`, where `count` points of the run's file `name` are cleaned (an estimate is
    /// enough: it sizes the tiles; [`Plan::count`] is checked against the results); `None` where the run passes
    /// through.
    pub(super) fn for_region(
        prepared: &Prepared,
        name: &Path,
        extent: Bounds,
        count: u64,
        options: &CleanOptions,
        progress: &(dyn Fn(Event) + Sync),
    ) -> Result<Option<Plan>> {
        let Some(settings) = &prepared.settings else {
            return Ok(None);
        };
        let (tiling, planned) = tiling(options, extent, count, prepared.halo)?;
        progress(Event::Note(format!(
            "{}: {} tile(s) of {:.3}",
            name.display(),
            tiling.len(),
            tiling.tile_size()
        )));
        Ok(Some(Plan {
            settings: settings.clone(),
            tiling,
            planned,
            rules: prepared.rules.clone(),
            count,
        }))
    }
}

/// The run's settings from its scan (see [`Prepared`]); where there is nothing to clean (no point, or a radius
/// that cannot be read from the density) `settings` is `None` and [`Report::passed_through`] says why.
pub(super) fn prepare(
    networks: &Networks,
    options: &CleanOptions,
    scan: Scan,
    mut report: Report,
    progress: &(dyn Fn(Event) + Sync),
) -> Result<Prepared> {
    let input = scan.files[0].path.clone();
    let mut prepared = Prepared {
        files: scan.files.clone(),
        settings: None,
        rules: None,
        halo: 0.0,
        report: Report::default(),
    };
    if let Some((settings, rules)) = settings(&input, networks, options, scan, &mut report, progress)? {
        prepared.halo = report.halo;
        prepared.settings = Some(settings);
        prepared.rules = rules;
    }
    prepared.report = report;
    Ok(prepared)
}

/// The settings and roles for the scanned cloud; `None` where there is nothing to clean.
fn settings(
    input: &Path,
    networks: &Networks,
    options: &CleanOptions,
    mut scan: Scan,
    report: &mut Report,
    progress: &(dyn Fn(Event) + Sync),
) -> Result<Option<(Settings, Option<RoleRules>)>> {
    let rules = scan.facts.airborne(options).then(|| RoleRules {
        classified: scan.facts.classified(),
        surface_classes: options
            .denoise_classes
            .clone()
            .unwrap_or_else(|| SURFACE_CLASSES.to_vec()),
    });
    let metres_per_unit = airborne_report(options, &scan, rules.as_ref(), report)?;
    // The sample's share of the points it was drawn from (1 up to 400k points).
    let fraction = scan.sample.len() as f64 / scan.count.max(1) as f64;
    let points = AUTO_BALL_PATCHES
        * networks
            .denoise
            .or(networks.outliers)
            .map_or(128, |n| n.config().points);
    if let Some(rules) = &rules {
        surfaces_only(&mut scan.sample, &scan.sample_records, rules, points as f64 * fraction);
    }
    let Some(extent) = scan.bounds else {
        return Ok(None);
    };
    let Some(choice) = radius(input, options, &extent, &scan.sample, fraction, points, report)? else {
        return Ok(None);
    };
    let mut settings = options.settings.clone();
    settings.radius = choice.radius;
    settings.threads = options.threads.max(1);
    if let Some(rules) = &rules {
        let t = Instant::now();
        settings.airborne = Some(airborne_settings(
            options,
            &scan.window_points,
            rules,
            metres_per_unit,
            &choice,
            report,
        ));
        report.seconds.noise_check = t.elapsed().as_secs_f64();
    } else {
        cloud_checks(networks, options, &scan.sample, fraction, &mut settings, report)?;
    }
    drop(scan);
    report.radius = choice.radius;
    report.radius_reason = choice.reason.clone();
    report.outlier_radius = networks.outliers.map_or(0.0, |n| settings.outlier_patch_radius(n));
    let halo = Reach::of(networks, &settings).halo(choice.radius) * (1.0 + 1e-6) + choice.radius * 1e-6;
    report.halo = halo;
    let outlier_patches = if networks.outliers.is_some() && report.outlier_radius != choice.radius {
        format!(" (outlier patches {:.6})", report.outlier_radius)
    } else {
        String::new()
    };
    progress(Event::Note(format!(
        "radius {:.6} ({}){outlier_patches}, halo {:.6}",
        choice.radius, choice.reason, halo,
    )));
    Ok(Some((settings, rules)))
}

/// Starts the report's airborne block where the file is an airborne tile; the metres per file unit (from the
/// option, else the CRS, else 1), which every file of a catalogue must share.
fn airborne_report(options: &CleanOptions, scan: &Scan, rules: Option<&RoleRules>, report: &mut Report) -> Result<f64> {
    let (metres_per_unit, unit_source) =
        pointclean_io::crs::resolve_metres_per_unit(options.metres_per_unit, scan.infos[0].las_header.as_ref());
    for (file, info) in scan.files.iter().zip(&scan.infos) {
        let path = &file.path;
        let (m, _) = pointclean_io::crs::resolve_metres_per_unit(options.metres_per_unit, info.las_header.as_ref());
        if m != metres_per_unit {
            return Err(Error::Options(format!(
                "{}: its unit is {m} m, the first input's {metres_per_unit} m: a catalogue is one cloud in one unit",
                path.display()
            )));
        }
    }
    if let Some(rules) = rules {
        report.airborne = Some(AirborneReport {
            classified: rules.classified,
            surface_classes: rules.surface_classes.clone(),
            metres_per_unit,
            unit_source: unit_source.into(),
            ..AirborneReport::default()
        });
    }
    Ok(metres_per_unit)
}

/// An airborne tile's radius is its surfaces': the sample keeps the points that may move, where they are at least
/// `ball` (the sample's share of one ball); a tile with fewer keeps every point.
fn surfaces_only(sample: &mut Vec<[f64; 3]>, records: &[Record], rules: &RoleRules, ball: f64) {
    let may_move =
        |&(class, returns): &Record| matches!(role::of(rules.tag(class, returns)), role::SURFACE | role::GEOMETRY);
    let keep: Vec<bool> = records.iter().map(may_move).collect();
    if keep.len() == sample.len() && keep.iter().filter(|&&k| k).count() as f64 >= ball.max(2.0) {
        let mut it = keep.iter();
        sample.retain(|_| *it.next().unwrap_or(&true));
    }
}

/// The patch radius; `None` where the cloud has nothing to clean (all its points in one place, or too few to read
/// a density from when the radius is `auto`), said in [`Report::passed_through`].
fn radius(
    input: &Path,
    options: &CleanOptions,
    extent: &Bounds,
    sample: &[[f64; 3]],
    fraction: f64,
    points: usize,
    report: &mut Report,
) -> Result<Option<RadiusChoice>> {
    let pass = |report: &mut Report, why: String| {
        report.passed_through = Some(why);
        Ok(None)
    };
    if extent.diagonal() == 0.0 {
        return pass(report, "every point is in one place".into());
    }
    let choice = options
        .radius
        .resolve(extent.diagonal(), sample, fraction, points, options.settings.seed);
    let choice = match choice {
        Some(c) => c,
        None => {
            let why = format!("too few points to read a density from (a ball holds {points}); pass --radius");
            return pass(report, why);
        }
    };
    if options.radius == RadiusPolicy::Auto && choice.radius == 0.0 {
        return pass(report, "most points are duplicates of others (a density of 0)".into());
    }
    if !(choice.radius > 0.0 && choice.radius.is_finite()) {
        return Err(Error::Options(format!(
            "{}: the patch radius came out as {} ({}); pass --radius",
            input.display(),
            choice.radius,
            choice.reason
        )));
    }
    Ok(Some(choice))
}

/// The airborne settings: the noise tests in the file's unit, and the surfaces' noise read on the full-density
/// windows, which gates their fit.
fn airborne_settings(
    options: &CleanOptions,
    window_points: &[([f64; 3], Record)],
    rules: &RoleRules,
    metres_per_unit: f64,
    choice: &RadiusChoice,
    report: &mut Report,
) -> Airborne {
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
    Airborne {
        noise: AlsNoise {
            metres_per_unit,
            ..options.als
        },
        fit,
        surface_noise,
        geometry: !rules.classified,
    }
}

/// The cloud-wide checks of an object scan, judged on the sample: a cloud that reads noise-free is not denoised
/// (`PassSchedule::noise_free`), one crowded with outliers gets the spacing test (`SpacingTest`). Their memory is
/// the sample's (up to 400k points, whatever the file's size).
fn cloud_checks(
    networks: &Networks,
    options: &CleanOptions,
    sample: &[[f64; 3]],
    fraction: f64,
    settings: &mut Settings,
    report: &mut Report,
) -> Result<()> {
    let t = Instant::now();
    if let Some(check) = settings.skip_denoising_if_noise_free(networks, sample) {
        report.noise_free_share = Some(check.share);
        report.iterations = settings.iterations;
    }
    report.seconds.noise_check = t.elapsed().as_secs_f64();
    let t = Instant::now();
    if let Some(check) = settings.flag_sparse_if_contaminated(networks, sample, fraction, &options.cancel)? {
        report.contaminated_share = Some(check.share);
        report.typical_spacing = check.spacing;
    }
    report.seconds.contamination_check = t.elapsed().as_secs_f64();
    Ok(())
}

/// The tiles over `extent` for `count` points and whether they were planned from the memory budget. Planned tiles
/// take the whole budget and are cleaned one at a time, all threads inside the tile: the halo (11 r for dense
/// heads) costs far more on the smaller tiles that parallel workers would need (2M-point scan: 9 half-budget
/// tiles load 1.84× the points, 20.3k vs 16.9k points/s). A given tile size runs one tile per thread.
fn tiling(options: &CleanOptions, extent: Bounds, count: u64, halo: f64) -> Result<(Tiling, bool)> {
    let budget_bytes = options.memory_limit.saturating_sub(options.memory_limit / 4);
    Ok(match options.tile_size {
        Some(size) => (Tiling::new(extent, size, GridMode::Xy, halo)?, false),
        None => (
            Tiling::plan(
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
            true,
        ),
    })
}
