//! `pointclean clean`: flags → [`pointclean_pipeline::CleanOptions`], progress bars, the summary line, `--report`.

use std::path::PathBuf;
use std::sync::Mutex;

use anyhow::{bail, Context, Result};
use clap::{Args, ValueEnum};
use pointclean_model::Stage;
use pointclean_pipeline::{
    models, AirborneMode, CleanOptions, Event, Network, Networks, OutlierMode, Report, Settings, SpacingTest,
};
use pointclean_spatial::RadiusPolicy;

use crate::progress::Progress;

#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum OutlierArg {
    /// Drop outliers (default for PLY/XYZ output).
    Remove,
    /// Keep them with the noise class (default for LAS/LAZ output).
    Classify,
    /// Keep them unchanged (use with --scores).
    Keep,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum AirborneArg {
    /// LAS/LAZ that is classified or multi-return.
    Auto,
    /// Every LAS/LAZ file.
    On,
    /// Never.
    Off,
}

impl AirborneArg {
    /// The pipeline's mode.
    pub fn mode(self) -> AirborneMode {
        match self {
            AirborneArg::Auto => AirborneMode::Auto,
            AirborneArg::On => AirborneMode::On,
            AirborneArg::Off => AirborneMode::Off,
        }
    }
}

/// Flags of `pointclean clean`.
#[derive(Args, Debug)]
pub struct CleanArgs {
    /// Input clouds (LAS, LAZ, PLY, XYZ, CSV), never modified. Several files, a directory or a glob (`'tiles/*.laz'`)
    /// make a catalogue: cleaned as one cloud, each point's halo read from whichever file it is in, one output
    /// per input in the -o directory.
    #[arg(required_unless_present = "plan")]
    pub inputs: Vec<PathBuf>,
    /// Output cloud (its format from the extension), or a directory for a catalogue. Written only when the run
    /// succeeds.
    #[arg(short, long, required_unless_present = "plan")]
    pub output: Option<PathBuf>,
    /// Run one job of a plan written by `pointclean plan`: every setting comes from the plan; --threads,
    /// --memory-limit, --tile-size, --scratch and --report apply. A job already done is not run again.
    #[arg(long, conflicts_with_all = ["inputs", "output"])]
    pub plan: Option<PathBuf>,
    /// With --plan: the job's number (0 to jobs − 1).
    #[arg(long, requires = "plan", required_unless_present_any = ["job_from_env", "inputs", "output"])]
    pub job: Option<usize>,
    /// With --plan: the job's number from SLURM_ARRAY_TASK_ID (Slurm job arrays) or JOB_COMPLETION_INDEX
    /// (Kubernetes Indexed Jobs).
    #[arg(long, requires = "plan", conflicts_with = "job")]
    pub job_from_env: bool,
    #[command(flatten)]
    pub flags: CleanFlags,
    /// Write counts, radius, tiles, per-stage seconds, points/s and peak memory as JSON (a catalogue: the totals
    /// and each file's).
    #[arg(long)]
    pub report: Option<PathBuf>,
    /// Directory for scratch files [default: beside the output].
    #[arg(long)]
    pub scratch: Option<PathBuf>,
}

/// The flags that decide how clouds are cleaned (`clean` and `plan`).
#[derive(Args, Debug, Clone)]
pub struct CleanFlags {
    /// What to do with outliers [default: classify for LAS/LAZ, remove otherwise].
    #[arg(long, value_enum)]
    pub outliers: Option<OutlierArg>,
    /// Class given to outliers in classify mode (7 low noise, 18 high noise).
    #[arg(long, default_value_t = 7)]
    pub noise_class: u8,
    /// Also set the withheld flag of outliers (classify mode).
    #[arg(long)]
    pub withheld: bool,
    /// Write each point's outlier probability as an attribute `outlier_score` (PLY property, LAS extra bytes).
    #[arg(long)]
    pub scores: bool,
    /// Denoising passes: `auto` (from the noise around each point, 0–4 with the shipped schedule) or a count for
    /// every point (`3`, `1.5`).
    #[arg(long, default_value = "auto")]
    pub iterations: String,
    /// With a count of --iterations: each pass moves points by this multiple of their displacement.
    #[arg(long, default_value_t = 1.0)]
    pub step: f64,
    /// Do not denoise (outliers only).
    #[arg(long)]
    pub no_denoise: bool,
    /// Do not look for outliers (denoise only).
    #[arg(long)]
    pub no_outliers: bool,
    /// Model: `default` (embedded) or a directory with outliers.json / denoise.json (+ .safetensors).
    #[arg(long, default_value = "default")]
    pub model: String,
    /// Outlier network file (a `.json` beside its `.safetensors`), overriding --model.
    #[arg(long)]
    pub outlier_model: Option<PathBuf>,
    /// Denoising network file, overriding --model.
    #[arg(long)]
    pub denoise_model: Option<PathBuf>,
    /// Patch radius: `auto` (from the density), `N%` of the bounding-box diagonal, or a length in file units.
    #[arg(long, default_value = "auto")]
    pub radius: String,
    /// Tile side in file units [default: planned from --memory-limit].
    #[arg(long)]
    pub tile_size: Option<f64>,
    /// Memory budget for tiles in flight: bytes, or with KiB/MiB/GiB.
    #[arg(long, default_value = "2GiB")]
    pub memory_limit: String,
    /// Worker threads [default: all cores].
    #[arg(long)]
    pub threads: Option<usize>,
    /// Seed of the patch draws: the same seed, input and model give the same output.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Outlier probability above which a point is an outlier.
    #[arg(long, default_value_t = 0.5)]
    pub threshold: f32,
    /// Dense denoiser: patches per point and pass (more is slower and smoother: 4 takes about a sixth less time
    /// on a noisy cloud and leaves it 1–3 % rougher).
    #[arg(long, default_value_t = pointclean_pipeline::COVERAGE)]
    pub coverage: f64,
    /// Dense denoiser: weight each patch's predictions by their distance from its centre, `(1 − 0.99·ρ²)^P` with
    /// ρ the distance over the patch radius (0: the plain mean over the patches holding a point).
    #[arg(long, default_value_t = pointclean_pipeline::CENTRE_WEIGHT)]
    pub centre_weight: f64,
    /// Dense outlier network: patches per point (more is slower and surer).
    #[arg(long, default_value_t = 16.0)]
    pub outlier_coverage: f64,
    /// Outlier network: rows of each patch its input transform reads in the outlier pass, or `model` for the
    /// model's own reading (the contamination check always reads the model's own)
    #[arg(long, default_value_t = pointclean_pipeline::OUTLIER_STN_POINTS.to_string())]
    pub outlier_stn_points: String,
    /// Outlier network: patch radius as a fraction of --radius [default: the fraction it was trained at]
    #[arg(long)]
    pub outlier_radius: Option<String>,
    /// Denoiser: patch radius as a fraction of --radius at every noise level [default: the schedule's, which
    /// grows with the noise around each point]
    #[arg(long)]
    pub denoise_radius: Option<String>,
    #[command(flatten)]
    pub tests: OutlierTestArgs,
    /// Denoiser: leave the cloud undenoised when at least this share of its points reads noise-free (a noise
    /// estimate below 0.005 r), or `off` to denoise whatever it reads. What reads as noise on such a cloud
    /// is detail (vegetation over clean ground, ornaments). Only with `--iterations auto` [default: 0.1]
    #[arg(long)]
    pub noise_free: Option<String>,
    /// Denoiser: final positions from the network alone, without the local jet blended in at light noise.
    #[arg(long)]
    pub no_jet: bool,
    /// Denoiser: no caps on thin walls (smaller patches, fewer passes and a smaller jet where a point's wide
    /// neighbourhood reads as two sheets, `docs/MODELS.md`).
    #[arg(long)]
    pub no_thin_walls: bool,
    /// Pass points already classified as noise (class 7 or 18) through untouched and unseen by the networks.
    #[arg(long)]
    pub skip_noise: bool,
    /// Airborne tiles: `auto` (a LAS/LAZ file that is classified or holds multi-return pulses), `on` (any LAS/LAZ)
    /// or `off`. On an airborne tile outliers are found by the airborne noise tests (points under the ground or
    /// over everything in their column), and only surfaces are denoised: the --denoise-classes where the file is
    /// classified, else single and last returns whose neighbourhood is not volumetric. Every other point keeps
    /// its coordinates bit for bit.
    #[arg(long, value_enum, default_value_t = AirborneArg::Auto)]
    pub airborne: AirborneArg,
    /// Airborne tiles: the classes denoised where the file is classified [default: 2,6,9,10,11,17: ground,
    /// building, water, rail, road, bridge deck]
    #[arg(long, value_delimiter = ',')]
    pub denoise_classes: Option<Vec<u8>>,
    /// Airborne tiles: metres per file unit, where the CRS does not say (0.3048 for feet) [default: the CRS's,
    /// else 1]
    #[arg(long)]
    pub metres_per_unit: Option<f64>,
    #[command(flatten)]
    pub als: AlsArgs,
}

/// Applies an `--iterations` value (`auto` or a count) with `--step`.
pub fn set_iterations(settings: &mut Settings, value: &str, step: f64) -> Result<()> {
    settings
        .set_passes(value, step)
        .map_err(|e| anyhow::anyhow!("--iterations {e}"))
}

/// Parses `auto`, `5%`, `0.5`.
pub fn parse_radius(s: &str) -> Result<RadiusPolicy> {
    RadiusPolicy::parse(s).map_err(|e| anyhow::anyhow!("--radius {e}"))
}

/// Parses `2GiB`, `512MiB`, `100000`.
pub fn parse_bytes(s: &str) -> Result<u64> {
    let t = s.trim();
    let split = t.find(|c: char| c.is_ascii_alphabetic()).unwrap_or(t.len());
    let (num, unit) = t.split_at(split);
    let v: f64 = num
        .trim()
        .parse()
        .with_context(|| format!("--memory-limit {s}: expected a number of bytes, KiB, MiB or GiB"))?;
    let mult = match unit.trim().to_ascii_lowercase().as_str() {
        "" | "b" => 1u64,
        "k" | "kb" | "kib" => 1 << 10,
        "m" | "mb" | "mib" => 1 << 20,
        "g" | "gb" | "gib" => 1 << 30,
        u => bail!("--memory-limit {s}: unknown unit {u}"),
    };
    if !(v > 0.0 && v.is_finite()) {
        bail!("--memory-limit {s}: must be positive");
    }
    Ok((v * mult as f64) as u64)
}

fn load(flags: &CleanFlags, stage: Stage, file: &Option<PathBuf>) -> Result<Network> {
    Ok(match file {
        Some(p) => models::network_from_file(p, stage)?,
        None => models::network(&flags.model, stage)?,
    })
}

/// The networks and options the flags describe.
pub struct Built {
    pub outliers: Option<Network>,
    pub denoise: Option<Network>,
    pub options: CleanOptions,
}

impl Built {
    pub fn networks(&self) -> Networks<'_> {
        Networks {
            outliers: self.outliers.as_ref(),
            denoise: self.denoise.as_ref(),
        }
    }
}

/// How the flags name the model, as a plan records it to load it again ([`load_planned`]).
pub fn model_source(flags: &CleanFlags, built: &Built) -> serde_json::Value {
    serde_json::json!({
        "model": flags.model,
        "outlier_model": flags.outlier_model,
        "denoise_model": flags.denoise_model,
        "outliers": built.outliers.is_some(),
        "denoise": built.denoise.is_some(),
    })
}

/// The networks a plan names ([`model_source`]).
pub fn load_planned(source: &serde_json::Value) -> Result<(Option<Network>, Option<Network>)> {
    let model = source["model"].as_str().unwrap_or("default");
    let file = |k: &str| source[k].as_str().map(PathBuf::from);
    let get = |stage: Stage, on: &str, file: Option<PathBuf>| -> Result<Option<Network>> {
        if !source[on].as_bool().unwrap_or(false) {
            return Ok(None);
        }
        Ok(Some(match file {
            Some(p) => models::network_from_file(&p, stage)?,
            None => models::network(model, stage)?,
        }))
    };
    Ok((
        get(Stage::Outliers, "outliers", file("outlier_model"))?,
        get(Stage::Denoise, "denoise", file("denoise_model"))?,
    ))
}

/// A Ctrl-C / SIGTERM handler that stops the run at its next piece of work (temporary files and the partial
/// output are removed).
pub fn cancel_on_signal() -> pointclean_pipeline::Cancel {
    let (cancel, flag) = pointclean_pipeline::Cancel::new();
    let _ = ctrlc::set_handler(move || flag.store(true, std::sync::atomic::Ordering::Relaxed));
    cancel
}

/// Networks and options from the flags.
pub fn build(args: &CleanFlags, scratch: Option<PathBuf>, cancel: pointclean_pipeline::Cancel) -> Result<Built> {
    let radius = parse_radius(&args.radius)?;
    let memory_limit = parse_bytes(&args.memory_limit)?;
    let outliers = if args.no_outliers {
        None
    } else {
        Some(load(args, Stage::Outliers, &args.outlier_model)?)
    };
    let mut settings = Settings::new(0.0);
    set_iterations(&mut settings, &args.iterations, args.step)?;
    let denoise = if args.no_denoise || settings.iterations == 0 {
        None
    } else {
        Some(load(args, Stage::Denoise, &args.denoise_model)?)
    };
    for n in outliers.iter().chain(&denoise) {
        if n.file().training.untrained {
            eprintln!(
                "pointclean: warning: the {:?} network was never trained (test weights); results are meaningless",
                n.stage()
            );
        }
    }
    settings.seed = args.seed;
    settings.threshold = args.threshold;
    settings.coverage = args.coverage;
    settings.centre_weight = check_centre_weight(args.centre_weight)?;
    settings.outlier_coverage = args.outlier_coverage;
    settings.outlier_stn_points = parse_stn_points(&args.outlier_stn_points)?;
    settings.outlier_radius = args
        .outlier_radius
        .as_deref()
        .map(|v| parse_fraction("--outlier-radius", v))
        .transpose()?;
    args.tests.apply(&mut settings)?;
    set_noise_free(&mut settings, args.noise_free.as_deref())?;
    if let Some(v) = &args.denoise_radius {
        settings.set_denoise_scale(parse_fraction("--denoise-radius", v)?);
    }
    if args.no_jet {
        settings.drop_jet();
    }
    if args.no_thin_walls {
        settings.drop_thin_walls();
    }
    let options = CleanOptions {
        outliers: args.outliers.map(|o| match o {
            OutlierArg::Remove => OutlierMode::Remove,
            OutlierArg::Classify => OutlierMode::Classify,
            OutlierArg::Keep => OutlierMode::Keep,
        }),
        noise_class: args.noise_class,
        withheld: args.withheld,
        scores: args.scores,
        settings,
        radius,
        tile_size: args.tile_size,
        memory_limit,
        threads: args
            .threads
            .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
            .max(1),
        skip_classified: args.skip_noise,
        scratch,
        cancel,
        airborne: args.airborne.mode(),
        denoise_classes: args.denoise_classes.clone(),
        metres_per_unit: check_metres_per_unit(args.metres_per_unit)?,
        als: args.als.noise()?,
        ..CleanOptions::default()
    };
    Ok(Built {
        outliers,
        denoise,
        options,
    })
}

/// Progress bars for the pipeline's events; notes are kept, a catalogue's finished files printed as they come.
pub struct Bars {
    bar: Mutex<Option<Progress>>,
    notes: Mutex<Vec<String>>,
}

impl Bars {
    pub fn new() -> Bars {
        Bars {
            bar: Mutex::new(None),
            notes: Mutex::new(Vec::new()),
        }
    }

    pub fn event(&self, e: Event) {
        let mut b = self.bar.lock().expect("progress lock");
        match e {
            Event::Stage { name, total } => {
                if let Some(p) = b.take() {
                    p.finish();
                }
                *b = Some(Progress::new(name, total));
            }
            Event::Advance(n) => {
                if let Some(p) = b.as_ref() {
                    p.inc(n);
                }
            }
            Event::Note(s) => self.notes.lock().expect("notes lock").push(s),
            Event::FileDone { done, files, report } => {
                if let Some(p) = b.take() {
                    p.finish();
                }
                eprintln!(
                    "pointclean: clean: [{done}/{files}] {}: {} points in {:.1} s ({:.0} points/s), {} outliers, {} \
                     moved, halo {:.3}",
                    report.output.display(),
                    report.points_in,
                    report.seconds.total,
                    report.points_per_second,
                    report.outliers,
                    report.moved,
                    report.halo_overhead
                );
            }
        }
    }

    pub fn finish(&self) {
        if let Some(p) = self.bar.lock().expect("progress lock").take() {
            p.finish();
        }
    }
}

pub fn run(args: &CleanArgs) -> Result<()> {
    if args.plan.is_some() {
        return crate::catalogue::run_job(args);
    }
    let inputs = crate::catalogue::expand_inputs(&args.inputs)?;
    let output = args.output.clone().context("-o is required")?;
    if crate::catalogue::is_catalogue(&args.inputs, &inputs, &output) {
        return crate::catalogue::run_catalogue(args, &inputs, &output);
    }
    let input = &inputs[0];
    let built = build(&args.flags, args.scratch.clone(), cancel_on_signal())?;
    let networks = built.networks();
    let options = &built.options;
    let bars = Bars::new();
    let result = pointclean_pipeline::clean_file(input, &output, &networks, options, &|e| bars.event(e));
    bars.finish();
    let report = result?;
    if let Some(path) = &args.report {
        write_json(path, &report)?;
    }
    summary(&report, args.flags.noise_class);
    Ok(())
}

/// Writes `value` as pretty JSON to `path`.
pub fn write_json(path: &std::path::Path, value: &impl serde::Serialize) -> Result<()> {
    let text = serde_json::to_string_pretty(value).expect("report serialises");
    std::fs::write(path, text + "\n").with_context(|| format!("{}", path.display()))
}

/// The summary line of one file's run.
pub fn summary(report: &Report, noise_class: u8) {
    let mode = match report.outlier_mode {
        Some(OutlierMode::Remove) => "removed".to_string(),
        Some(OutlierMode::Classify) => format!("classified {noise_class}"),
        Some(OutlierMode::Keep) => "kept".to_string(),
        None => "not looked for".to_string(),
    };
    let by = &report.outliers_by;
    let mode = if let Some(a) = &report.airborne {
        format!("airborne: {} low, {} high; {mode}", a.low_noise, a.high_noise)
    } else if report.outliers > 0 || by.noise_band > 0 {
        format!(
            "network {}, isolation {}, off-surface {}{}{}; {mode}",
            by.network,
            by.isolation,
            by.off_surface,
            match report.typical_spacing {
                Some(_) => format!(
                    ", spacing {} (the network flags {:.0} % of the sample)",
                    by.spacing,
                    100.0 * report.contaminated_share.unwrap_or(0.0)
                ),
                None => String::new(),
            },
            noise_band_kept(by.noise_band)
        )
    } else {
        mode
    };
    let passes = match (&report.airborne, report.noise_free_share) {
        (Some(_), _) => String::new(),
        (None, share) => match share {
            Some(share) if report.iterations == 0 => format!(
                "not denoised: {:.0} % of the sample reads noise-free; --noise-free off denoises it",
                100.0 * share
            ),
            _ => format!("{:.2} passes per point", report.mean_passes),
        },
    };
    let passes = passes + &left_alone(report);
    if !report.stale_removed.is_empty() {
        eprintln!(
            "pointclean: clean: removed {} leftover(s) of an interrupted run: {}",
            report.stale_removed.len(),
            report
                .stale_removed
                .iter()
                .map(|p| p.display().to_string())
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    if let Some(why) = &report.passed_through {
        eprintln!(
            "pointclean: clean: {} points in {:.1} s: nothing to clean ({why}), {} written unchanged",
            report.points_in, report.seconds.total, report.points_out
        );
        return;
    }
    eprintln!(
        "pointclean: clean: {} points in {:.1} s ({:.0} points/s): {} outliers ({mode}), {} moved \
         ({passes}), {} written; radius {:.6} ({}), {} tile(s), {} worker(s){}",
        report.points_in,
        report.seconds.total,
        report.points_per_second,
        report.outliers,
        report.moved,
        report.points_out,
        report.radius,
        report.radius_reason,
        report.tiles,
        report.workers,
        report.peak_rss_bytes.map_or(String::new(), |b| format!(
            ", peak memory {:.0} MiB",
            b as f64 / (1 << 20) as f64
        )),
    );
}

/// The summary's note of the network's flags the noise band kept, where it kept any.
fn noise_band_kept(kept: u64) -> String {
    if kept == 0 {
        String::new()
    } else {
        format!(", {kept} more kept in the noise band")
    }
}

/// What the airborne rules left undenoised, for the summary line (empty for an object scan or where nothing was
/// denoised).
fn left_alone(report: &Report) -> String {
    let noise = |v: Option<f64>| v.map_or("reads noise-free".to_string(), |m| format!("noise {:.0} cm", 100.0 * m));
    match &report.airborne {
        Some(a) if report.iterations > 0 => format!(
            "surfaces: ground {}, others {}; not denoised: {} by class, {} by returns, {} by geometry \
             (vegetation), {} by the fit{}",
            noise(a.ground_noise),
            noise(a.other_surface_noise),
            a.left_by_class,
            a.left_by_returns,
            a.left_by_geometry,
            a.left_by_fit,
            if a.classified { "" } else { "; the file is unclassified" }
        ),
        Some(_) => "airborne tile, not denoised".into(),
        None => String::new(),
    }
}

/// The airborne noise tests' flags, as `clean` and `bench als` take them.
#[derive(Args, Debug, Clone)]
pub struct AlsArgs {
    /// Airborne noise tests: radius of a point's vertical column for the low test, metres.
    #[arg(long, default_value_t = pointclean_pipeline::airborne::ALS_COLUMN)]
    pub als_column: f64,
    /// Airborne noise tests: radius of a point's vertical column for the high test, metres.
    #[arg(long, default_value_t = pointclean_pipeline::airborne::ALS_HIGH_COLUMN)]
    pub als_high_column: f64,
    /// Airborne noise tests: a low point is alone (but for its cluster) within this many metres of its height,
    /// with the survey above.
    #[arg(long, default_value_t = pointclean_pipeline::airborne::ALS_LOW_GAP)]
    pub als_low_gap: f64,
    /// Airborne noise tests: a high point is alone within this many metres of its height, with the survey below.
    #[arg(long, default_value_t = pointclean_pipeline::airborne::ALS_HIGH_GAP)]
    pub als_high_gap: f64,
    /// Airborne noise tests: the most points one cluster of noise holds.
    #[arg(long, default_value_t = pointclean_pipeline::airborne::ALS_CLUSTER)]
    pub als_cluster: usize,
    /// Airborne noise tests: metres within which a high point's company in its band must lie (a cluster; beyond
    /// it, structure such as a tree's spire).
    #[arg(long, default_value_t = pointclean_pipeline::airborne::ALS_CLUSTER_RADIUS)]
    pub als_cluster_radius: f64,
}

impl AlsArgs {
    /// The noise tests these flags describe (the file's unit is set by the run).
    pub fn noise(&self) -> Result<pointclean_pipeline::airborne::AlsNoise> {
        for (flag, v) in [
            ("--als-column", self.als_column),
            ("--als-high-column", self.als_high_column),
            ("--als-low-gap", self.als_low_gap),
            ("--als-high-gap", self.als_high_gap),
            ("--als-cluster-radius", self.als_cluster_radius),
        ] {
            if !(v.is_finite() && v > 0.0) {
                bail!("{flag} {v}: must be a positive length in metres");
            }
        }
        if self.als_cluster == 0 {
            bail!("--als-cluster 0: a cluster holds at least one point");
        }
        Ok(pointclean_pipeline::airborne::AlsNoise {
            column: self.als_column,
            high_column: self.als_high_column,
            low_gap: self.als_low_gap,
            high_gap: self.als_high_gap,
            cluster: self.als_cluster,
            cluster_radius: self.als_cluster_radius,
            ..Default::default()
        })
    }
}

/// `--metres-per-unit`: positive and finite.
fn check_metres_per_unit(v: Option<f64>) -> Result<Option<f64>> {
    match v {
        Some(m) if !(m.is_finite() && m > 0.0) => bail!("--metres-per-unit {m}: must be a positive length"),
        _ => Ok(v),
    }
}

/// The outlier stage's geometric tests, as `clean` and `bench quality` take them; `None`: the default.
#[derive(Args, Debug, Default, Clone)]
pub struct OutlierTestArgs {
    /// Outlier stage: also flag points whose 4th neighbour is more than this many times farther than is typical
    /// around them, or `off` for the network alone [default: 3]
    #[arg(long)]
    pub isolation: Option<String>,
    /// Outlier stage: also flag points farther from the local surface than this many times the typical distance
    /// around them (and than the spacing), or `off` [default: 24]
    #[arg(long)]
    pub off_surface: Option<String>,
    /// Outlier stage, in a cloud the network finds crowded with outliers (see --contaminated): also flag points
    /// whose 8th nearest kept point is more than this many times the cloud's typical such distance away, or
    /// `off` [default: 1.5]
    #[arg(long)]
    pub spacing: Option<String>,
    /// Outlier stage: the share of the points the network must flag for the cloud to count as crowded with
    /// outliers and get the --spacing test (and not the --noise-band); 0 runs it on any cloud [default: 0.1]
    #[arg(long)]
    pub contaminated: Option<String>,
    /// Outlier stage, in a cloud the network does not find crowded with outliers (see --contaminated): keep the
    /// points it flags that lie no farther from the surface of the points it kept than this many times the
    /// typical offset there (the tails of heavy noise), or `off` [default: 3]
    #[arg(long)]
    pub noise_band: Option<String>,
}

impl OutlierTestArgs {
    /// Were they all left at their defaults?
    pub fn is_default(&self) -> bool {
        self.isolation.is_none()
            && self.off_surface.is_none()
            && self.spacing.is_none()
            && self.contaminated.is_none()
            && self.noise_band.is_none()
    }

    /// The tests given, into `settings`.
    pub fn apply(&self, settings: &mut Settings) -> Result<()> {
        if let Some(v) = &self.isolation {
            settings.isolation = parse_test_factor("--isolation", v)?;
        }
        if let Some(v) = &self.off_surface {
            settings.off_surface = parse_test_factor("--off-surface", v)?;
        }
        if let Some(v) = &self.noise_band {
            settings.noise_band = parse_test_factor("--noise-band", v)?;
        }
        if let Some(v) = &self.spacing {
            settings.spacing = parse_test_factor("--spacing", v)?.map(|factor| SpacingTest {
                factor,
                ..settings.spacing.unwrap_or_default()
            });
        }
        if let Some(v) = &self.contaminated {
            let share = match v.parse::<f64>() {
                Ok(f) if (0.0..=1.0).contains(&f) => f,
                _ => anyhow::bail!("--contaminated {v}: expected a share of the points in [0, 1]"),
            };
            match &mut settings.spacing {
                Some(t) => t.share = share,
                None => anyhow::bail!("--contaminated {v}: the spacing test is off (--spacing off)"),
            }
        }
        Ok(())
    }
}

/// `--noise-free`, where given, into `settings` (as `clean` and `bench quality` take it): a share in (0, 1], or
/// `off`.
pub fn set_noise_free(settings: &mut Settings, value: Option<&str>) -> Result<()> {
    let Some(v) = value else {
        return Ok(());
    };
    let share = match v.parse::<f64>() {
        _ if v == "off" => None,
        Ok(f) if f > 0.0 && f <= 1.0 => Some(f),
        _ => anyhow::bail!("--noise-free {v}: expected a share of the points in (0, 1] or `off`"),
    };
    match &mut settings.schedule {
        Some(schedule) if schedule.noise_free.is_some() => schedule.noise_free = share,
        _ => anyhow::bail!("--noise-free {v}: only with --iterations auto (a fixed count denoises every cloud)"),
    }
    Ok(())
}

/// `--centre-weight`: a power of 0 or more.
pub fn check_centre_weight(p: f64) -> Result<f64> {
    if p >= 0.0 && p.is_finite() {
        Ok(p)
    } else {
        anyhow::bail!("--centre-weight {p}: expected a power of 0 or more (0: the plain mean)")
    }
}

/// `--isolation`, `--off-surface`, `--spacing`, `--noise-band`: a factor above 1, or `off`.
fn parse_test_factor(flag: &str, v: &str) -> Result<Option<f64>> {
    if v == "off" {
        return Ok(None);
    }
    match v.parse::<f64>() {
        Ok(f) if f > 1.0 && f.is_finite() => Ok(Some(f)),
        _ => anyhow::bail!("{flag} {v}: expected a factor above 1 or `off`"),
    }
}

/// `--outlier-stn-points`: a count of rows (at least 2), or `model`.
fn parse_stn_points(v: &str) -> Result<Option<usize>> {
    if v.eq_ignore_ascii_case("model") {
        return Ok(None);
    }
    match v.parse::<usize>() {
        Ok(n) if n >= 2 => Ok(Some(n)),
        _ => anyhow::bail!("--outlier-stn-points {v}: expected a count of rows (at least 2) or `model`"),
    }
}

/// `--outlier-radius`, `--denoise-radius`: a fraction in (0, 1].
pub fn parse_fraction(flag: &str, v: &str) -> Result<f64> {
    v.parse::<f64>()
        .map_err(anyhow::Error::from)
        .and_then(|f| check_fraction(flag, f))
        .map_err(|_| anyhow::anyhow!("{flag} {v}: expected a fraction of the radius in (0, 1]"))
}

/// A patch radius as a fraction of the run's: in (0, 1].
pub fn check_fraction(flag: &str, f: f64) -> Result<f64> {
    if f > 0.0 && f <= 1.0 {
        Ok(f)
    } else {
        anyhow::bail!("{flag} {f}: expected a fraction of the radius in (0, 1]")
    }
}
