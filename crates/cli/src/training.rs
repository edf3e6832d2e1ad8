//! `pointclean train CONFIG.json`: train one network on clean shapes corrupted on the fly (or on the user's own
//! noisy/clean pairs), with a progress bar, validation each epoch, checkpoints and resume.

use std::io::IsTerminal;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use pointclean_eval::corrupt::{self, Normalisation, OutlierKind};
use pointclean_model::train::{train, Event, Example, ExampleSource, TrainOptions};
use pointclean_model::{Config, Head, Stage, TrainingInfo};
use pointclean_spatial::SplitMix64;
use serde::Deserialize;

use crate::evaluate::TEST_SHAPES;

/// A user's paired data: a noisy file with its clean file (denoising) or its labels (outliers).
#[derive(Debug, Clone, Deserialize)]
struct Pair {
    noisy: PathBuf,
    clean: Option<PathBuf>,
    labels: Option<PathBuf>,
}

/// The training configuration file.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct TrainConfig {
    /// `paper`, `fast` or `tiny`.
    preset: String,
    stage: Stage,
    head: Head,
    /// Clean shapes: point clouds or meshes, files or directories.
    #[serde(default)]
    shapes: Vec<PathBuf>,
    /// Held-out clean shapes for the validation loss.
    #[serde(default)]
    validation: Vec<PathBuf>,
    /// The user's own noisy/clean or noisy/labels pairs (used as they are, normalised to a unit diagonal).
    #[serde(default)]
    pairs: Vec<Pair>,
    /// Real scans for the outlier stage (LAS/LAZ/PLY), beside the shapes: their points are inliers except those
    /// already classified noise (7 or 18), with outliers added at `scan_outlier_fractions`; their patch radius comes
    /// from the density, as `clean --radius auto` chooses it.
    #[serde(default)]
    scans: Vec<PathBuf>,
    /// Fractions of a scan's points replaced by outliers, drawn per (epoch, scan).
    #[serde(default = "default_scan_fractions")]
    scan_outlier_fractions: Vec<f64>,
    /// Airborne tiles (LAS/LAZ in metres) for the outlier stage: their points are inliers except those already
    /// classified noise, and airborne noise is planted per (epoch, tile) by `pointclean_eval::als::plant` (low
    /// under the ground, high over the top, singles and clusters) at a rate drawn from `als_rates`.
    #[serde(default)]
    als_scans: Vec<PathBuf>,
    /// Planted airborne noise, a fraction of a tile's points, drawn per (epoch, tile).
    #[serde(default = "default_als_rates")]
    als_rates: Vec<f64>,
    /// Points sampled from each mesh.
    #[serde(default = "default_mesh_points")]
    mesh_points: usize,
    /// Use at most this many points of each cloud.
    max_points: Option<usize>,
    /// Noise levels drawn from (fractions of the diagonal).
    #[serde(default = "default_levels")]
    noise_levels: Vec<f64>,
    /// Outlier fractions drawn from (outlier stage).
    #[serde(default = "default_fractions")]
    outlier_fractions: Vec<f64>,
    /// Also use uniform-in-bbox outliers, half of the time.
    #[serde(default)]
    uniform_outliers: bool,
    /// Patch radius as a fraction of the unit diagonal.
    #[serde(default = "default_radius")]
    radius: f64,
    /// Outlier stage: patches cut at this fraction of the radius (shapes: of `radius`; scans: of their `auto`
    /// radius); recorded in the model, and `clean` cuts the outlier pass's patches at the same fraction.
    #[serde(default = "one_f64")]
    patch_scale: f64,
    /// Denoising stage: corrugate a share of the (epoch, shape) examples' clean shapes with shear waves before the
    /// noise ([`corrupt::ripple`]), so that the denoiser sees relief the smooth training shapes lack.
    #[serde(default)]
    relief: Option<Relief>,
    /// BatchNorm momentum of the running statistics, overriding the preset's (the reference's 0.01 lags far behind
    /// the weights in a short run; inference uses those statistics).
    #[serde(default)]
    bn_momentum: Option<f64>,
    /// Rows of each patch the quaternion STN reads (spread over the patch), overriding the preset's (all).
    #[serde(default)]
    stn_points: Option<usize>,
    /// Training settings.
    #[serde(default)]
    options: Option<TrainOptions>,
    /// Output directory (checkpoint, state, model.safetensors + model.json).
    out: PathBuf,
    /// Train on the paper's test shapes anyway (never for a shipped model).
    #[serde(default)]
    allow_test_shapes: bool,
    /// Corrupted draws of each validation shape (each its own noise level and outlier fraction): one draw makes a
    /// noisy validation loss.
    #[serde(default = "one")]
    validation_draws: usize,
}

fn default_mesh_points() -> usize {
    100_000
}
fn default_levels() -> Vec<f64> {
    vec![0.0, 0.0025, 0.005, 0.01, 0.015, 0.025]
}
fn default_fractions() -> Vec<f64> {
    vec![0.1, 0.3, 0.5, 0.7, 0.9]
}
fn default_scan_fractions() -> Vec<f64> {
    vec![0.02, 0.1, 0.3]
}
fn default_als_rates() -> Vec<f64> {
    vec![0.001, 0.002, 0.01]
}
fn one_f64() -> f64 {
    1.0
}
fn default_radius() -> f64 {
    0.05
}

const CLOUD_EXT: [&str; 4] = ["xyz", "ply", "las", "laz"];
const MESH_EXT: [&str; 3] = ["obj", "off", "stl"];

fn expand(paths: &[PathBuf]) -> Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    for p in paths {
        if p.is_dir() {
            let mut entries: Vec<PathBuf> = std::fs::read_dir(p)
                .with_context(|| format!("{}: cannot list", p.display()))?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|f| {
                    f.extension()
                        .and_then(|e| e.to_str())
                        .is_some_and(|e| CLOUD_EXT.contains(&e) || MESH_EXT.contains(&e))
                })
                .collect();
            entries.sort();
            out.extend(entries);
        } else {
            out.push(p.clone());
        }
    }
    Ok(out)
}

pub(crate) fn is_test_shape(p: &Path) -> bool {
    let stem = p
        .file_stem()
        .map(|s| s.to_string_lossy().to_string())
        .unwrap_or_default();
    let stem = stem.trim_end_matches("100k");
    TEST_SHAPES.contains(&stem)
}

fn one() -> usize {
    1
}

fn load(path: &Path, mesh_points: usize, max_points: Option<usize>, seed: u64) -> Result<Vec<[f64; 3]>> {
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase();
    let mut pts = if MESH_EXT.contains(&ext.as_str()) {
        corrupt::sample_mesh(&pointclean_io::Mesh::read(path)?, mesh_points, seed)
    } else {
        pointclean_io::read_all(path)?.1.xyz
    };
    if let Some(m) = max_points {
        let step = pts.len().div_ceil(m.max(1)).max(1);
        pts = pts.into_iter().step_by(step).collect();
    }
    if pts.len() < 100 {
        bail!("{}: only {} points", path.display(), pts.len());
    }
    Normalisation::of(&pts).apply(&mut pts);
    Ok(pts)
}

/// Relief added to clean training shapes ([`TrainConfig::relief`]).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
struct Relief {
    /// Share of the examples corrugated (0–1).
    share: f64,
    /// Wave lengths, fractions of the (unit) diagonal, drawn log-uniformly between the two.
    wavelengths: [f64; 2],
    /// Amplitudes, fractions of the wave length, drawn uniformly between the two.
    amplitude: [f64; 2],
    /// Waves per corrugated example.
    waves: usize,
}

impl Relief {
    /// Refuses values that are not a relief: a share outside 0–1, non-positive wave lengths, negative
    /// amplitudes, or waves whose slopes (2π × amplitude / wave length) sum to 1 or more, which could fold space
    /// between them (one shear wave alone cannot).
    fn check(&self, path: &Path) -> Result<()> {
        let finite = [
            self.share,
            self.wavelengths[0],
            self.wavelengths[1],
            self.amplitude[0],
            self.amplitude[1],
        ]
        .iter()
        .all(|v| v.is_finite());
        let slope = std::f64::consts::TAU * self.amplitude[0].max(self.amplitude[1]) * self.waves as f64;
        if !finite
            || !(0.0..=1.0).contains(&self.share)
            || self.wavelengths.iter().any(|&w| w <= 0.0)
            || self.amplitude.iter().any(|&a| a < 0.0)
            || slope >= 1.0
        {
            bail!(
                "{}: relief needs a share in 0–1, positive wave lengths and amplitudes whose slopes (2π × amplitude × \
                 waves = {slope:.2}) stay below 1",
                path.display()
            );
        }
        Ok(())
    }

    fn describe(&self) -> String {
        format!(
            "relief: share {}, wave lengths {}–{}, amplitude {}–{} of the wave length, {} shear waves",
            self.share, self.wavelengths[0], self.wavelengths[1], self.amplitude[0], self.amplitude[1], self.waves
        )
    }
}

/// The random draws of example `i` in `epoch`.
fn example_rng(seed: u64, epoch: usize, i: usize) -> SplitMix64 {
    SplitMix64::new(seed ^ ((epoch as u64) << 24) ^ (i as u64).wrapping_mul(0x2545_F491))
}

/// An outlier set: a fraction of `fractions`, and the kind (uniform half of the time when `uniform`).
fn draw_outliers(r: &mut SplitMix64, fractions: &[f64], uniform: bool) -> (f64, OutlierKind) {
    let fraction = fractions[r.below(fractions.len() as u64) as usize];
    let kind = if uniform && r.uniform() < 0.5 {
        OutlierKind::Uniform
    } else {
        OutlierKind::Gaussian
    };
    (fraction, kind)
}

/// Clean shapes corrupted on the fly: each (epoch, shape) draws a noise level (and, for outliers, a fraction).
struct Generated {
    shapes: Vec<Vec<[f64; 3]>>,
    stage: Stage,
    levels: Vec<f64>,
    fractions: Vec<f64>,
    uniform: bool,
    radius: f64,
    relief: Option<Relief>,
    seed: u64,
}

impl ExampleSource for Generated {
    fn len(&self) -> usize {
        self.shapes.len()
    }

    fn example(&self, epoch: usize, i: usize) -> Example {
        let mut r = example_rng(self.seed, epoch, i);
        let mut clean = self.shapes[i].clone();
        // The relief's own draws, so that a configuration without it draws what it always did.
        if let Some(relief) = self.relief {
            let mut rr = example_rng(self.seed ^ 0x005E_11EF, epoch, i);
            if rr.uniform() < relief.share {
                let waves: Vec<_> = (0..relief.waves)
                    .map(|_| corrupt::ShearWave::draw(&mut rr, relief.wavelengths, relief.amplitude))
                    .collect();
                corrupt::ripple(&mut clean, &waves);
            }
        }
        let level = self.levels[r.below(self.levels.len() as u64) as usize];
        let sigma = corrupt::noise_sigma(level, 1.0);
        let mut noisy = clean.clone();
        corrupt::add_gaussian_noise(&mut noisy, sigma, r.next_u64());
        let labels = (self.stage == Stage::Outliers).then(|| {
            let (fraction, kind) = draw_outliers(&mut r, &self.fractions, self.uniform);
            corrupt::replace_with_outliers(&mut noisy, &clean, fraction, kind, sigma, r.next_u64())
        });
        Example {
            noisy,
            clean: Some(clean),
            labels,
            radius: self.radius,
        }
    }
}

/// A real scan for the outlier stage: unit diagonal, its own noise labels, its density's radius.
struct Scan {
    points: Vec<[f64; 3]>,
    noise: Vec<bool>,
    radius: f64,
}

/// Loads a scan: points normalised to a unit diagonal, class 7 / 18 as outliers, the `auto` radius for a network
/// of `patch_points` points.
fn load_scan(path: &Path, patch_points: usize, seed: u64) -> Result<Scan> {
    let (_, mut points, noise) = read_scan(path)?;
    Normalisation::of(&points).apply(&mut points);
    let radius = scan_radius(path, &points, patch_points, seed)?;
    Ok(Scan { points, noise, radius })
}

/// A scan's description, its points in file units and its noise labels (class 7 / 18).
fn read_scan(path: &Path) -> Result<(pointclean_io::SourceInfo, Vec<[f64; 3]>, Vec<bool>)> {
    let (info, all) = pointclean_io::read_all(path)?;
    let class = info.schema.find("classification");
    let noise: Vec<bool> = match (&all.attributes, class) {
        (pointclean_io::Attributes::Columns(c), Some(i)) => c[i]
            .iter()
            .map(|&v| pointclean_pipeline::NOISE_CLASSES.iter().any(|&k| v == k as f64))
            .collect(),
        _ => vec![false; all.xyz.len()],
    };
    Ok((info, all.xyz, noise))
}

/// The `auto` radius of a unit-diagonal scan for a network of `patch_points` points.
fn scan_radius(path: &Path, points: &[[f64; 3]], patch_points: usize, seed: u64) -> Result<f64> {
    let ball = pointclean_pipeline::run::AUTO_BALL_PATCHES * patch_points;
    pointclean_spatial::auto_radius(points, 1.0, ball, seed)
        .with_context(|| format!("{}: too few points ({}) for a radius", path.display(), points.len()))
}

/// An airborne tile for the outlier stage, in its own units (the noise model plants in metres).
struct AlsScan {
    points: Vec<[f64; 3]>,
    noise: Vec<bool>,
    /// The tile's own unit-diagonal normalisation, applied to it and to what is planted.
    norm: Normalisation,
    radius: f64,
    /// Metres per file unit (from its CRS; 1 without one).
    metres_per_unit: f64,
}

fn load_als_scan(path: &Path, patch_points: usize, seed: u64) -> Result<AlsScan> {
    let (info, points, noise) = read_scan(path)?;
    let norm = Normalisation::of(&points);
    let mut unit = points.clone();
    norm.apply(&mut unit);
    let radius = scan_radius(path, &unit, patch_points, seed)?;
    let metres_per_unit = pointclean_io::crs::resolve_metres_per_unit(None, info.las_header.as_ref()).0;
    Ok(AlsScan {
        points,
        noise,
        norm,
        radius,
        metres_per_unit,
    })
}

/// Airborne tiles with airborne noise planted on the fly (appended, labelled).
struct AlsScans {
    scans: Vec<AlsScan>,
    patch_scale: f64,
    rates: Vec<f64>,
    seed: u64,
}

impl ExampleSource for AlsScans {
    fn len(&self) -> usize {
        self.scans.len()
    }

    fn example(&self, epoch: usize, i: usize) -> Example {
        let mut r = example_rng(self.seed ^ 0xA15A, epoch, i);
        let scan = &self.scans[i];
        let model = pointclean_eval::als::AlsNoiseModel {
            rate: self.rates[r.below(self.rates.len() as u64) as usize],
            seed: r.next_u64(),
            metres_per_unit: scan.metres_per_unit,
            ..Default::default()
        };
        let planted = pointclean_eval::als::plant(&scan.points, &model);
        let mut noisy: Vec<[f64; 3]> = scan
            .points
            .iter()
            .copied()
            .chain(planted.iter().map(|p| p.xyz))
            .collect();
        scan.norm.apply(&mut noisy);
        let labels = scan.noise.iter().copied().chain(planted.iter().map(|_| true)).collect();
        Example {
            noisy,
            clean: None,
            labels: Some(labels),
            radius: scan.radius * self.patch_scale,
        }
    }
}

/// Real scans with outliers added on the fly.
struct Scans {
    scans: Vec<Scan>,
    patch_scale: f64,
    fractions: Vec<f64>,
    uniform: bool,
    seed: u64,
}

impl ExampleSource for Scans {
    fn len(&self) -> usize {
        self.scans.len()
    }

    fn example(&self, epoch: usize, i: usize) -> Example {
        let mut r = example_rng(self.seed ^ 0x5CA5, epoch, i);
        let scan = &self.scans[i];
        let (fraction, kind) = draw_outliers(&mut r, &self.fractions, self.uniform);
        let mut noisy = scan.points.clone();
        // Added outliers stay a fifth of a radius off the scan: nearer, nothing tells them from its points.
        let added = corrupt::replace_with_outliers(
            &mut noisy,
            &scan.points,
            fraction,
            kind,
            0.2 * scan.radius,
            r.next_u64(),
        );
        let labels = added.iter().zip(&scan.noise).map(|(&a, &n)| a || n).collect();
        Example {
            noisy,
            clean: None,
            labels: Some(labels),
            radius: scan.radius * self.patch_scale,
        }
    }
}

/// Two sources, one after the other.
struct Chain(Box<dyn ExampleSource>, Box<dyn ExampleSource>);

impl ExampleSource for Chain {
    fn len(&self) -> usize {
        self.0.len() + self.1.len()
    }
    fn example(&self, epoch: usize, i: usize) -> Example {
        if i < self.0.len() {
            self.0.example(epoch, i)
        } else {
            self.1.example(epoch, i - self.0.len())
        }
    }
}

/// The user's pairs, as they are.
struct Pairs {
    examples: Vec<Example>,
}

impl ExampleSource for Pairs {
    fn len(&self) -> usize {
        self.examples.len()
    }
    fn example(&self, _epoch: usize, i: usize) -> Example {
        self.examples[i].clone()
    }
}

fn load_pairs(pairs: &[Pair], radius: f64) -> Result<Vec<Example>> {
    pairs
        .iter()
        .map(|p| {
            let mut noisy = pointclean_io::read_all(&p.noisy)?.1.xyz;
            let n = Normalisation::of(&noisy);
            n.apply(&mut noisy);
            let clean = match &p.clean {
                Some(c) => {
                    let mut pts = pointclean_io::read_all(c)?.1.xyz;
                    n.apply(&mut pts);
                    Some(pts)
                }
                None => None,
            };
            let labels = match &p.labels {
                Some(l) => {
                    let text = std::fs::read_to_string(l).with_context(|| format!("{}: cannot read", l.display()))?;
                    let v: Vec<bool> = text
                        .lines()
                        .filter(|x| !x.trim().is_empty())
                        .map(|x| x.trim() == "1")
                        .collect();
                    if v.len() != noisy.len() {
                        bail!(
                            "{}: {} labels for {} points in {}",
                            l.display(),
                            v.len(),
                            noisy.len(),
                            p.noisy.display()
                        );
                    }
                    Some(v)
                }
                None => None,
            };
            Ok(Example {
                noisy,
                clean,
                labels,
                radius,
            })
        })
        .collect()
}

fn git_revision() -> Option<String> {
    let o = std::process::Command::new("git")
        .args(["rev-parse", "HEAD"])
        .output()
        .ok()?;
    o.status
        .success()
        .then(|| String::from_utf8_lossy(&o.stdout).trim().to_string())
}

pub fn run(config_path: &Path, resume: bool, out_override: Option<PathBuf>) -> Result<()> {
    let text =
        std::fs::read_to_string(config_path).with_context(|| format!("{}: cannot read", config_path.display()))?;
    let mut tc: TrainConfig = serde_json::from_str(&text)
        .with_context(|| format!("{}: not a training configuration", config_path.display()))?;
    if let Some(o) = out_override {
        tc.out = o;
    }
    let mut config = match tc.preset.as_str() {
        "paper" => Config::paper(tc.stage, tc.head),
        "fast" => Config::fast(tc.stage, tc.head),
        "tiny" => Config::tiny(tc.stage, tc.head),
        other => bail!(
            "{}: unknown preset '{other}' (paper, fast, tiny)",
            config_path.display()
        ),
    };
    if let Some(m) = tc.bn_momentum {
        config.bn_momentum = m;
    }
    if let Some(m) = tc.stn_points {
        if config.qstn.is_none() || !(2..=config.points).contains(&m) {
            bail!(
                "{}: stn_points {m} (the preset's STN reads 2 to {} rows of a patch)",
                config_path.display(),
                config.points
            );
        }
        config.stn_points = Some(m);
    }
    let opts = tc.options.clone().unwrap_or_default();
    if config.stage == Stage::Denoise
        && config.head == Head::Dense
        && opts.denoise_loss == pointclean_model::train::DenoiseLoss::NearestFarthest
    {
        // Measured (docs/MODELS.md): every point's targets are the clean points around the *centre*, so the farthest
        // term pulls the whole patch onto it; L_a is then lower than the identity's while clean input moves by 0.7 r.
        eprintln!(
            "pointclean: train: warning: L_a (nearest_farthest) with the dense head learns to shrink patches onto their \
             centre; use \"denoise_loss\": \"nearest_clean\" (L_b) for dense networks"
        );
    }
    if opts.denoise_loss == pointclean_model::train::DenoiseLoss::Chamfer
        && (config.stage != Stage::Denoise || config.head != Head::Dense)
    {
        bail!(
            "{}: \"denoise_loss\": \"chamfer\" scores a patch's predictions as a set: it needs a dense denoiser",
            config_path.display()
        );
    }
    if let Some(relief) = &tc.relief {
        relief.check(config_path)?;
        if tc.stage != Stage::Denoise {
            bail!("{}: relief goes with the denoising stage", config_path.display());
        }
        if !tc.pairs.is_empty() {
            bail!("{}: relief corrugates shapes, not pairs", config_path.display());
        }
    }
    let shapes = expand(&tc.shapes)?;
    let validation = expand(&tc.validation)?;
    let scans = expand(&tc.scans)?;
    let als_scans = expand(&tc.als_scans)?;
    if !als_scans.is_empty() && (tc.stage != Stage::Outliers || !tc.pairs.is_empty() || tc.als_rates.is_empty()) {
        bail!(
            "{}: als_scans train the outlier stage beside shapes, with at least one of als_rates",
            config_path.display()
        );
    }
    if !scans.is_empty() && !tc.pairs.is_empty() {
        bail!("{}: scans go with shapes, not with pairs", config_path.display());
    }
    if !scans.is_empty() && tc.stage != Stage::Outliers {
        bail!(
            "{}: scans train the outlier stage only (they have no clean twin)",
            config_path.display()
        );
    }
    if !(tc.patch_scale > 0.0 && tc.patch_scale <= 1.0) || (tc.patch_scale != 1.0 && tc.stage != Stage::Outliers) {
        bail!(
            "{}: patch_scale {} (a fraction in (0, 1], for the outlier stage only: the denoiser's patches are the \
             run's radius)",
            config_path.display(),
            tc.patch_scale
        );
    }
    if !tc.allow_test_shapes {
        if let Some(bad) = shapes.iter().chain(&validation).find(|p| is_test_shape(p)) {
            bail!("{}: one of the paper's test shapes; quality figures are reported on these, so they are never trained on", bad.display());
        }
    }
    let options = tc.options.clone().unwrap_or_default();
    let load_all = |paths: &[PathBuf]| -> Result<Vec<Vec<[f64; 3]>>> {
        paths
            .iter()
            .enumerate()
            .map(|(i, p)| load(p, tc.mesh_points, tc.max_points, options.seed ^ i as u64))
            .collect()
    };
    let validation_set = || -> Result<Vec<Vec<[f64; 3]>>> {
        let v = load_all(&validation)?;
        Ok((0..tc.validation_draws.max(1))
            .flat_map(|_| v.iter().cloned())
            .collect())
    };
    // The relief goes on the training shapes only: validation scores the shapes as they are.
    let gen = |shapes: Vec<Vec<[f64; 3]>>, salt: u64, relief: Option<Relief>| Generated {
        shapes,
        stage: tc.stage,
        levels: tc.noise_levels.clone(),
        fractions: tc.outlier_fractions.clone(),
        uniform: tc.uniform_outliers,
        radius: tc.radius * tc.patch_scale,
        relief,
        seed: options.seed ^ salt,
    };
    let (training, val): (Box<dyn ExampleSource>, Box<dyn ExampleSource>) = if !tc.pairs.is_empty() {
        let ex = load_pairs(&tc.pairs, tc.radius * tc.patch_scale)?;
        let need_clean = tc.stage == Stage::Denoise;
        if ex.iter().any(|e| {
            if need_clean {
                e.clean.is_none()
            } else {
                e.labels.is_none()
            }
        }) {
            bail!(
                "{}: every pair needs a {} for the {:?} stage",
                config_path.display(),
                if need_clean { "clean file" } else { "labels file" },
                tc.stage
            );
        }
        (
            Box::new(Pairs { examples: ex }),
            Box::new(gen(validation_set()?, 0xBEEF, None)),
        )
    } else {
        if shapes.is_empty() {
            bail!("{}: no training shapes", config_path.display());
        }
        eprintln!(
            "pointclean: train: loading {} shapes, {} validation shapes × {} draws",
            shapes.len(),
            validation.len(),
            tc.validation_draws.max(1)
        );
        let generated: Box<dyn ExampleSource> = Box::new(gen(load_all(&shapes)?, 0, tc.relief));
        let generated: Box<dyn ExampleSource> = if als_scans.is_empty() {
            generated
        } else {
            let loaded = als_scans
                .iter()
                .enumerate()
                .map(|(i, p)| load_als_scan(p, config.points, options.seed ^ (0xA1 + i as u64)))
                .collect::<Result<Vec<_>>>()?;
            eprintln!(
                "pointclean: train: {} airborne tiles with planted airborne noise",
                loaded.len()
            );
            Box::new(Chain(
                generated,
                Box::new(AlsScans {
                    scans: loaded,
                    patch_scale: tc.patch_scale,
                    rates: tc.als_rates.clone(),
                    seed: options.seed,
                }),
            ))
        };
        let training: Box<dyn ExampleSource> = if scans.is_empty() {
            generated
        } else {
            let loaded = scans
                .iter()
                .enumerate()
                .map(|(i, p)| load_scan(p, config.points, options.seed ^ i as u64))
                .collect::<Result<Vec<_>>>()?;
            eprintln!(
                "pointclean: train: {} scans (radius {} of the diagonal)",
                loaded.len(),
                loaded
                    .iter()
                    .map(|s| format!("{:.4}", s.radius))
                    .collect::<Vec<_>>()
                    .join(", ")
            );
            Box::new(Chain(
                generated,
                Box::new(Scans {
                    scans: loaded,
                    patch_scale: tc.patch_scale,
                    fractions: tc.scan_outlier_fractions.clone(),
                    uniform: tc.uniform_outliers,
                    seed: options.seed,
                }),
            ))
        };
        (training, Box::new(gen(validation_set()?, 0xBEEF, None)))
    };
    let info = TrainingInfo {
        data: shapes
            .iter()
            .map(|p| p.display().to_string())
            .chain(tc.pairs.iter().map(|p| p.noisy.display().to_string()))
            .chain(scans.iter().map(|p| format!("scan:{}", p.display())))
            .chain(als_scans.iter().map(|p| format!("als:{}", p.display())))
            .chain(tc.relief.map(|r| r.describe()))
            .collect(),
        validation: validation.iter().map(|p| p.display().to_string()).collect(),
        radius: format!("relative:{}", tc.radius),
        patch_scale: tc.patch_scale,
        normalisation: "unit-diagonal".into(),
        noise_levels: tc.noise_levels.clone(),
        outlier_fractions: if tc.stage == Stage::Outliers {
            tc.outlier_fractions.clone()
        } else {
            vec![]
        },
        options: serde_json::to_value(&options)?,
        git_revision: git_revision(),
        untrained: false,
    };
    let bar = if std::io::stderr().is_terminal() {
        ProgressBar::new(0)
    } else {
        ProgressBar::hidden()
    };
    if let Ok(style) =
        ProgressStyle::with_template("epoch {prefix} [{bar:30}] {pos}/{len} steps, loss {msg} ({per_sec}, eta {eta})")
    {
        bar.set_style(style.progress_chars("=> "));
    }
    let summary = train(
        &config,
        training.as_ref(),
        val.as_ref(),
        &options,
        info,
        &tc.out,
        resume,
        &mut |e| match e {
            Event::Step {
                epoch,
                step,
                steps,
                loss,
            } => {
                bar.set_length(steps as u64);
                bar.set_prefix((epoch + 1).to_string());
                bar.set_position(step as u64 + 1);
                bar.set_message(format!("{loss:.5}"));
            }
            Event::Epoch {
                epoch,
                train_loss,
                validation_loss,
                seconds,
                best,
            } => {
                bar.suspend(|| {
                eprintln!(
                    "pointclean: train: epoch {} train loss {train_loss:.6} validation {validation_loss:.6} ({seconds:.1} s){}",
                    epoch + 1,
                    if best { ", best so far: saved" } else { "" }
                )
            });
                bar.reset();
            }
        },
    )?;
    bar.finish_and_clear();
    eprintln!(
        "pointclean: train: {} epochs in {:.0} s, best validation loss {:.6}; weights {} (+ .json)",
        summary.epochs,
        summary.seconds,
        summary.best_validation,
        summary.model.display()
    );
    Ok(())
}
