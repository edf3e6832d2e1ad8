//! `pointclean corrupt`, `pointclean eval` and `pointclean bench quality`: the paper's test protocol on the command
//! line.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use pointclean_eval::corrupt::{self, Normalisation, OutlierKind};
use pointclean_eval::{metrics, plot, quality};
use pointclean_io::{
    Attributes, Dimension, Format, Mesh, MeshFormat, PointChunk, ScalarType, Schema, SinkOptions, SourceInfo,
};
use pointclean_spatial::RadiusPolicy;
use serde::Serialize;

pub struct CorruptOptions {
    pub noise: f64,
    pub outliers: f64,
    pub outlier_kind: OutlierKind,
    pub directional: Option<([f64; 3], f64, f64)>,
    pub normalise: bool,
    pub sample: Option<usize>,
    pub labels: Option<PathBuf>,
    /// LAS/LAZ output: the class of the outliers.
    pub outlier_class: u8,
    pub seed: u64,
}

fn read_points(path: &Path, sample: Option<usize>, seed: u64) -> Result<Vec<[f64; 3]>> {
    let mesh_ext = MeshFormat::from_extension(path);
    if matches!(mesh_ext, Some(MeshFormat::Obj | MeshFormat::Off | MeshFormat::Stl))
        || (sample.is_some() && mesh_ext == Some(MeshFormat::Ply))
    {
        let mesh = Mesh::read(path)?;
        let n = sample.unwrap_or(100_000);
        let pts = corrupt::sample_mesh(&mesh, n, seed);
        if pts.is_empty() {
            bail!("{}: the mesh has no area to sample", path.display());
        }
        return Ok(pts);
    }
    Ok(pointclean_io::read_all(path)?.1.xyz)
}

fn write_points(path: &Path, xyz: Vec<[f64; 3]>, labels: Option<&[bool]>, outlier_class: u8) -> Result<()> {
    let format = Format::from_extension(path);
    let las = matches!(format, Some(Format::Las | Format::Laz));
    let (dims, cols) = match labels {
        Some(l) if las => (
            vec![Dimension::new("classification", ScalarType::U8)],
            vec![l.iter().map(|&o| if o { outlier_class as f64 } else { 1.0 }).collect()],
        ),
        Some(l) => (
            vec![Dimension::new("outlier", ScalarType::U8)],
            vec![l.iter().map(|&o| o as u8 as f64).collect()],
        ),
        None => (vec![], vec![]),
    };
    let info = SourceInfo {
        path: path.to_path_buf(),
        format: format.unwrap_or(Format::Xyz),
        point_count: Some(xyz.len() as u64),
        schema: Schema {
            xyz: ScalarType::F64,
            dims,
        },
        las_header: None,
        ply: None,
    };
    let chunk = PointChunk {
        index: (0..xyz.len() as u64).collect(),
        xyz,
        attributes: Attributes::Columns(cols),
    };
    let mut sink = pointclean_io::create(path, &info, &SinkOptions::default())?;
    sink.write_chunk(&chunk)?;
    sink.finish()?;
    Ok(())
}

pub fn corrupt(input: &Path, output: &Path, o: &CorruptOptions) -> Result<()> {
    if pointclean_io::same_file(input, output) {
        bail!("{}: refusing to overwrite the input", output.display());
    }
    let mut clean = read_points(input, o.sample, o.seed)?;
    if o.normalise {
        Normalisation::of(&clean).apply(&mut clean);
    }
    let diag = pointclean_spatial::Bounds::of(clean.iter().copied()).map_or(0.0, |b| b.diagonal());
    let sigma = corrupt::noise_sigma(o.noise, diag);
    let mut pts = clean.clone();
    corrupt::add_gaussian_noise(&mut pts, sigma, o.seed);
    if let Some((dir, along, across)) = o.directional {
        corrupt::add_directional_noise(&mut pts, dir, along * diag, across * diag, o.seed ^ 0xD1);
    }
    let labels = (o.outliers > 0.0)
        .then(|| corrupt::replace_with_outliers(&mut pts, &clean, o.outliers, o.outlier_kind, sigma, o.seed ^ 0x0A));
    if let (Some(path), Some(l)) = (&o.labels, &labels) {
        let text: String = l.iter().map(|&b| if b { "1\n" } else { "0\n" }).collect();
        std::fs::write(path, text).with_context(|| format!("{}: cannot write labels", path.display()))?;
    }
    let n = pts.len();
    let outliers = labels.as_ref().map_or(0, |l| l.iter().filter(|&&b| b).count());
    write_points(output, pts, labels.as_deref(), o.outlier_class)?;
    eprintln!(
        "pointclean: wrote {n} points ({outliers} outliers, noise σ {sigma:.3e} per axis, diagonal {diag:.6}) to {}",
        output.display()
    );
    Ok(())
}

/// Which attribute of a cloud says "outlier" first: a labelled test cloud's `outlier` for the truth; for a
/// prediction, the `classification` that `pointclean clean` set (a labelled input's `outlier` column passes
/// through cleaning untouched, so reading it would score the truth against itself).
#[derive(Clone, Copy, PartialEq)]
enum Flags {
    Truth,
    Predicted,
}

fn read_flags(path: &Path, which: Flags) -> Result<Vec<bool>> {
    if matches!(
        Format::from_extension(path),
        Some(Format::Las | Format::Laz | Format::Ply)
    ) {
        let (info, all) = pointclean_io::read_all(path)?;
        let cols = pointclean_io::columns(&info, &all)?;
        let outlier: (&str, fn(f64) -> bool) = ("outlier", |v| v != 0.0);
        let class: (&str, fn(f64) -> bool) = ("classification", |v| v == 7.0 || v == 18.0);
        let order = match which {
            Flags::Truth => [outlier, class],
            Flags::Predicted => [class, outlier],
        };
        for (name, flagged) in order {
            if let Some(i) = info.schema.find(name) {
                return Ok(cols[i].iter().map(|&v| flagged(v)).collect());
            }
        }
        bail!(
            "{}: no 'outlier' or 'classification' attribute to read flags from",
            path.display()
        );
    }
    let text = std::fs::read_to_string(path).with_context(|| format!("{}: cannot read", path.display()))?;
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| match l.trim() {
            "0" => Ok(false),
            "1" => Ok(true),
            other => bail!("{}: line {}: expected 0 or 1, found '{other}'", path.display(), i + 1),
        })
        .collect()
}

#[derive(Serialize)]
struct EvalReport {
    reference: PathBuf,
    input: PathBuf,
    points: usize,
    reference_points: usize,
    #[serde(flatten)]
    distances: metrics::CloudDistances,
    #[serde(skip_serializing_if = "Option::is_none")]
    mesh: Option<metrics::MeshDistances>,
    #[serde(skip_serializing_if = "Option::is_none")]
    outliers: Option<metrics::OutlierScores>,
}

/// Flags of `pointclean eval`.
#[derive(Debug, clap::Args)]
pub struct EvalOptions {
    /// The clean reference cloud.
    #[arg(long)]
    pub reference: PathBuf,
    /// The cloud to score.
    #[arg(long)]
    pub input: PathBuf,
    /// True outlier labels (0/1 per line, or a cloud with `outlier` / class 7 points).
    #[arg(long)]
    pub labels: Option<PathBuf>,
    /// Predicted outlier flags, same forms as --labels; a cloud's `classification` (what `clean --outliers
    /// classify` sets) is read before its `outlier` column (which a labelled input carries through cleaning).
    #[arg(long)]
    pub predicted: Option<PathBuf>,
    /// A mesh for point-to-surface distances.
    #[arg(long)]
    pub mesh: Option<PathBuf>,
    /// Use this many reference points for the Chamfer second term.
    #[arg(long)]
    pub reference_sample: Option<usize>,
    /// JSON instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Worker threads.
    #[arg(long, default_value_t = 2)]
    pub threads: usize,
    /// Draw the input coloured by its distance to the reference as a PNG (beside --before, same scale).
    #[arg(long)]
    pub picture: Option<PathBuf>,
    /// The cloud before cleaning, drawn left of the input in --picture.
    #[arg(long)]
    pub before: Option<PathBuf>,
    /// Error at which --picture turns red, in the reference's units [default: the RMSD of the first panel].
    #[arg(long)]
    pub picture_max: Option<f64>,
}

/// Distance of each point to its nearest reference point.
fn point_errors(points: &[[f64; 3]], index: &pointclean_spatial::PointIndex<f64>, threads: usize) -> Vec<f64> {
    let n = index.batch_knn(points, 1, None, threads);
    (0..points.len())
        .map(|i| n.of(i).first().map_or(f64::INFINITY, |m| m.dist2.sqrt()))
        .collect()
}

pub fn eval(o: &EvalOptions) -> Result<()> {
    let reference = pointclean_io::read_all(&o.reference)?.1.xyz;
    let input = pointclean_io::read_all(&o.input)?.1.xyz;
    if let Some(pic) = &o.picture {
        let index = pointclean_spatial::PointIndex::new(&reference);
        let after = point_errors(&input, &index, o.threads);
        let before_pts = match &o.before {
            Some(b) => Some(pointclean_io::read_all(b)?.1.xyz),
            None => None,
        };
        let before = before_pts.as_ref().map(|b| point_errors(b, &index, o.threads));
        let first = before.as_ref().unwrap_or(&after);
        let rms = (first.iter().map(|e| e * e).sum::<f64>() / first.len().max(1) as f64).sqrt();
        let mut panels = Vec::new();
        if let (Some(p), Some(e)) = (&before_pts, &before) {
            panels.push(plot::Panel { points: p, errors: e });
        }
        panels.push(plot::Panel {
            points: &input,
            errors: &after,
        });
        plot::error_picture(&panels, o.picture_max.unwrap_or(2.0 * rms), pic)
            .with_context(|| format!("{}", pic.display()))?;
    }
    let distances = metrics::cloud_distances(&input, &reference, o.reference_sample, o.threads);
    let mesh = match &o.mesh {
        Some(m) => Some(metrics::mesh_distances(&input, &Mesh::read(m)?)),
        None => None,
    };
    let outliers = match (&o.labels, &o.predicted) {
        (Some(l), Some(p)) => {
            let (truth, pred) = (read_flags(l, Flags::Truth)?, read_flags(p, Flags::Predicted)?);
            if truth.len() != pred.len() {
                bail!(
                    "{} has {} labels, {} has {} predictions",
                    l.display(),
                    truth.len(),
                    p.display(),
                    pred.len()
                );
            }
            Some(metrics::outlier_scores(&truth, &pred))
        }
        (None, None) => None,
        _ => bail!("--labels and --predicted go together"),
    };
    let r = EvalReport {
        reference: o.reference.clone(),
        input: o.input.clone(),
        points: input.len(),
        reference_points: reference.len(),
        distances,
        mesh,
        outliers,
    };
    if o.json {
        println!("{}", serde_json::to_string_pretty(&r)?);
        return Ok(());
    }
    println!("| metric | value |\n|---|---:|");
    println!("| points (input / reference) | {} / {} |", r.points, r.reference_points);
    println!("| Chamfer (unit diagonal²) | {:.6e} |", distances.chamfer);
    println!("| Chamfer ×1e4 | {:.4} |", distances.chamfer * 1e4);
    println!("| RMSD (unit diagonal) | {:.6e} |", distances.rmsd);
    if let Some(m) = mesh {
        println!(
            "| point-to-mesh mean / RMS / max | {:.3e} / {:.3e} / {:.3e} |",
            m.mean, m.rms, m.max
        );
    }
    if let Some(s) = outliers {
        println!("| outlier precision / recall | {:.4} / {:.4} |", s.precision, s.recall);
        println!("| outlier F1 / F2 | {:.4} / {:.4} |", s.f1, s.f2);
    }
    Ok(())
}

/// The paper's 10 validation/test shapes.
pub const TEST_SHAPES: [&str; 10] = [
    "cylinder",
    "galera",
    "netsuke",
    "boxunion2",
    "box_push",
    "dragon",
    "icosahedron",
    "happy",
    "column_head",
    "star_smooth",
];

/// Flags of `pointclean bench quality`.
#[derive(Debug, clap::Args)]
pub struct BenchOptions {
    /// Shapes (default: the paper's 10 test shapes in ../shared/data/shapes).
    #[arg(long, num_args = 1..)]
    pub shapes: Vec<PathBuf>,
    /// Output directory.
    #[arg(long, default_value = "bench-quality")]
    pub out: PathBuf,
    /// Use at most this many points of each shape.
    #[arg(long)]
    pub max_points: Option<usize>,
    /// Reference points for the Chamfer second term (default: all).
    #[arg(long)]
    pub reference_sample: Option<usize>,
    /// Worker threads.
    #[arg(long, default_value_t = 2)]
    pub threads: usize,
    /// Two noise levels and one outlier set only.
    #[arg(long)]
    pub quick: bool,
    /// Our model: `default` (embedded) or a model directory (outliers.json / denoise.json).
    #[arg(long, default_value = "default")]
    pub model: String,
    /// Leave out our networks (classic baselines only).
    #[arg(long)]
    pub skip_ours: bool,
    /// Leave out the classic baselines (our networks and the input only).
    #[arg(long)]
    pub skip_baselines: bool,
    /// Add the baseline rows of an earlier run's quality.csv (same protocol; checked on the input rows).
    #[arg(long)]
    pub baselines_from: Option<PathBuf>,
    /// Our networks' patch radius: a fraction of the shapes' unit diagonal as `N%` (default: the paper's
    /// protocol, at the training density of the 100k-point shapes), or `auto` (as `clean`: the ball of
    /// 5 × 128 points on each noisy cloud).
    #[arg(long, default_value = "5%")]
    pub radius: String,
    /// Denoising passes of our networks: `auto` or a count for every point.
    #[arg(long, default_value = "auto")]
    pub iterations: String,
    /// Our dense denoiser: patches per point and pass, as `clean --coverage`.
    #[arg(long, default_value_t = pointclean_pipeline::COVERAGE)]
    pub coverage: f64,
    /// Our dense denoiser: weight of a patch's predictions by distance from its centre, as `clean
    /// --centre-weight`.
    #[arg(long, default_value_t = pointclean_pipeline::CENTRE_WEIGHT)]
    pub centre_weight: f64,
    /// Score the outlier sets on this many random points each (every method on the same points) and leave out
    /// denoising: a spot check for networks too slow to run whole shapes, such as the `paper` preset. The model
    /// directory then needs no denoiser.
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..))]
    pub spot: Option<u64>,
    /// Noise levels of the denoising table, fractions of the diagonal (default: the paper's six; each level's
    /// noise is drawn as in the full run, so a subset reproduces its rows).
    #[arg(long, num_args = 0.., value_parser = parse_level)]
    pub levels: Option<Vec<f64>>,
    /// Noise levels of the outlier sets (default 0 0.005 0.01); `--outlier-levels` alone leaves the outlier
    /// sets out.
    #[arg(long, num_args = 0.., value_parser = parse_level)]
    pub outlier_levels: Option<Vec<f64>>,
    /// Our outlier stage's tests (as `clean` takes them).
    #[command(flatten)]
    pub tests: crate::clean::OutlierTestArgs,
    /// Our denoiser's noise-free share, or `off` (as `clean --noise-free`) [default: 0.1]
    #[arg(long)]
    pub noise_free: Option<String>,
    /// Our denoiser without the local jet blended in at light noise (as `clean --no-jet`).
    #[arg(long)]
    pub no_jet: bool,
    /// Our denoiser without the caps on thin walls (as `clean --no-thin-walls`).
    #[arg(long)]
    pub no_thin_walls: bool,
}

/// A noise level, a fraction of the diagonal in [0, 0.5].
fn parse_level(v: &str) -> std::result::Result<f64, String> {
    match v.parse::<f64>() {
        Ok(l) if (0.0..=0.5).contains(&l) => Ok(l),
        _ => Err(format!(
            "expected a noise level, a fraction of the diagonal in [0, 0.5], got {v}"
        )),
    }
}

/// Our networks as a quality-bench method, at a fixed fraction of the (unit) diagonal (the paper's protocol: 5 %,
/// the training density on the 100k-point shapes) or at the patch radius `clean` picks (`--radius auto`: the
/// ball of 5 × 128 points, read on the cloud the method is given).
struct Ours {
    name: String,
    outliers: pointclean_pipeline::Network,
    /// `None` in a spot check (outliers only).
    denoise: Option<pointclean_pipeline::Network>,
    settings: pointclean_pipeline::Settings,
    radius: RadiusPolicy,
}

impl Ours {
    /// The settings at the radius for `points`.
    fn settings_for(&self, points: &[[f64; 3]]) -> Result<pointclean_pipeline::Settings, String> {
        let ball = pointclean_pipeline::run::AUTO_BALL_PATCHES * self.outliers.config().points;
        // The bench's shapes are unit-diagonal: a relative radius is of the reference's diagonal, not of the
        // noisy cloud's, which outliers and noise widen.
        let diagonal = 1.0;
        let choice = self
            .radius
            .resolve(diagonal, points, 1.0, ball, self.settings.seed)
            .filter(|c| c.radius > 0.0 && c.radius.is_finite())
            .ok_or_else(|| format!("no patch radius for {} points (a ball holds {ball})", points.len()))?;
        Ok(pointclean_pipeline::Settings {
            radius: choice.radius,
            ..self.settings.clone()
        })
    }
}

impl quality::Cleaner for Ours {
    fn name(&self) -> String {
        self.name.clone()
    }

    fn denoise(&self, points: &[[f64; 3]]) -> Result<Vec<[f64; 3]>, String> {
        let Some(denoise) = self.denoise.as_ref() else {
            return Err("a spot check runs no denoiser".into());
        };
        let nets = pointclean_pipeline::Networks {
            outliers: None,
            denoise: Some(denoise),
        };
        let settings = self.settings_for(points)?;
        let (cleaned, _) = pointclean_pipeline::clean_cloud(points, &nets, &settings).map_err(|e| e.to_string())?;
        Ok(cleaned.xyz)
    }

    fn outliers(&self, points: &[[f64; 3]]) -> Result<Vec<bool>, String> {
        let nets = pointclean_pipeline::Networks {
            outliers: Some(&self.outliers),
            denoise: None,
        };
        let settings = self.settings_for(points)?;
        let (cleaned, _) = pointclean_pipeline::clean_cloud(points, &nets, &settings).map_err(|e| e.to_string())?;
        Ok(cleaned.outlier)
    }

    fn outliers_at(&self, points: &[[f64; 3]], which: &[usize]) -> Result<Vec<bool>, String> {
        // The geometric tests are cheap: run on the whole cloud. A whole run tests only the points its network
        // kept, verdicts a spot check does not have away from its spot points, so this may flag a few fewer.
        let s = &self.settings_for(points)?;
        let isolated = s
            .isolation
            .map(|f| pointclean_pipeline::isolated_points(points, s.radius, f, s.threads));
        let off = s
            .off_surface
            .map(|f| pointclean_pipeline::off_surface_points(points, s.radius, f, s.threads));
        let flagged = |v: &Option<Vec<bool>>, i: usize| v.as_ref().is_some_and(|v| v[i]);
        let scores =
            pointclean_pipeline::outlier_scores_at(points, &self.outliers, s, which).map_err(|e| e.to_string())?;
        Ok(scores
            .into_iter()
            .zip(which)
            .map(|(p, &i)| p > s.threshold || flagged(&isolated, i) || flagged(&off, i))
            .collect())
    }
}

pub fn bench_quality(o: &BenchOptions) -> Result<()> {
    let shapes: Vec<PathBuf> = if o.shapes.is_empty() {
        let dir = Path::new("../shared/data/shapes");
        TEST_SHAPES.iter().map(|s| dir.join(format!("{s}100k.xyz"))).collect()
    } else {
        o.shapes.clone()
    };
    for s in &shapes {
        if !s.exists() {
            bail!("{}: shape not found (pass --shapes)", s.display());
        }
    }
    let mut options = quality::QualityOptions::paper(shapes);
    options.baselines = !o.skip_baselines;
    let ours = if o.skip_ours {
        None
    } else {
        let mut settings = pointclean_pipeline::Settings::new(0.05);
        crate::clean::set_iterations(&mut settings, &o.iterations, 1.0)?;
        settings.coverage = o.coverage;
        settings.centre_weight = crate::clean::check_centre_weight(o.centre_weight)?;
        settings.threads = o.threads;
        o.tests.apply(&mut settings)?;
        crate::clean::set_noise_free(&mut settings, o.noise_free.as_deref())?;
        if o.no_jet {
            settings.drop_jet();
        }
        if o.no_thin_walls {
            settings.drop_thin_walls();
        }
        let radius = crate::clean::parse_radius(&o.radius)?;
        let default = o.model == "default"
            && radius == RadiusPolicy::Relative(0.05)
            && o.iterations == "auto"
            && o.coverage == pointclean_pipeline::COVERAGE
            && o.centre_weight == pointclean_pipeline::CENTRE_WEIGHT
            && o.tests.is_default()
            && o.noise_free.is_none()
            && !o.no_jet
            && !o.no_thin_walls;
        Some(Ours {
            name: if default {
                "pointcleannet".into()
            } else {
                format!(
                    "pointcleannet ({}, radius {}, {} it, coverage {}, centre weight {}, isolation {}, off-surface {}, spacing {}, noise band {}{}{}{})",
                    o.model,
                    o.radius,
                    o.iterations,
                    o.coverage,
                    o.centre_weight,
                    settings.isolation.map_or("off".into(), |f| f.to_string()),
                    settings.off_surface.map_or("off".into(), |f| f.to_string()),
                    settings
                        .spacing
                        .map_or("off".into(), |t| format!("{} from {}", t.factor, t.share)),
                    settings.noise_band.map_or("off".into(), |f| f.to_string()),
                    o.noise_free
                        .as_ref()
                        .map_or(String::new(), |v| format!(", noise-free {v}")),
                    if o.no_jet { ", no jet" } else { "" },
                    if o.no_thin_walls { ", no thin walls" } else { "" }
                )
            },
            outliers: pointclean_pipeline::models::network(&o.model, pointclean_model::Stage::Outliers)?,
            denoise: match o.spot {
                Some(_) => None,
                None => Some(pointclean_pipeline::models::network(
                    &o.model,
                    pointclean_model::Stage::Denoise,
                )?),
            },
            settings,
            radius,
        })
    };
    let cleaners: Vec<&dyn quality::Cleaner> = ours.iter().map(|c| c as &dyn quality::Cleaner).collect();
    options.max_points = o.max_points;
    options.reference_sample = o.reference_sample;
    options.threads = o.threads;
    if o.quick {
        options.noise_levels = vec![0.0, 0.01];
        options.outlier_noise_levels = vec![0.0];
    }
    if let Some(l) = &o.levels {
        options.noise_levels = l.clone();
    }
    if let Some(l) = &o.outlier_levels {
        options.outlier_noise_levels = l.clone();
    }
    if let Some(m) = o.spot {
        options.spot = Some(m as usize);
        options.noise_levels.clear();
    }
    std::fs::create_dir_all(&o.out).with_context(|| format!("{}: cannot create", o.out.display()))?;
    let start = std::time::Instant::now();
    let mut report = quality::run(&options, &cleaners, |what| {
        eprintln!(
            "pointclean: bench quality: {what} ({:.0} s)",
            start.elapsed().as_secs_f64()
        )
    })?;
    if let Some(path) = &o.baselines_from {
        let text = std::fs::read_to_string(path).with_context(|| format!("{}", path.display()))?;
        let earlier = quality::from_csv(&text).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        quality::merge(&mut report, earlier).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    }
    let write = |name: &str, text: String| -> Result<()> {
        let p = o.out.join(name);
        std::fs::write(&p, text).with_context(|| format!("{}: cannot write", p.display()))
    };
    let md = quality::markdown(&report, &options);
    write("quality.csv", quality::csv(&report))?;
    write("quality.md", md.clone())?;
    write("quality.json", serde_json::to_string_pretty(&report)?)?;
    let mut plots = vec!["outliers_f1_f2.svg"];
    if !report.denoise.is_empty() {
        plot::chamfer_vs_noise(&report, &o.out.join("chamfer_vs_noise.svg")).context("chamfer plot")?;
        plots.push("chamfer_vs_noise.svg");
    }
    plot::outlier_scores(&report, &o.out.join("outliers_f1_f2.svg")).context("outlier plot")?;
    println!("{md}");
    for c in &cleaners {
        let worst = quality::worst_shapes(&quality::shape_ratios(&report, &c.name()));
        if !worst.is_empty() {
            let text: Vec<String> = worst
                .iter()
                .map(|(l, r)| format!("{:.2}% {:.3} ({})", l * 100.0, r.ratio, r.shape))
                .collect();
            eprintln!(
                "pointclean: bench quality: {}: worst shape against its best classic setting: {}",
                c.name(),
                text.join(", ")
            );
        }
    }
    eprintln!(
        "pointclean: bench quality: {} shapes in {:.0} s; wrote {}/quality.{{csv,md,json}} and {}",
        options.shapes.len(),
        start.elapsed().as_secs_f64(),
        o.out.display(),
        plots.join(", ")
    );
    Ok(())
}
