//! The paper's test protocol (`pointclean bench quality`): noise and outlier sets over test shapes, every method at
//! each of its settings, the oracle-best classic setting per level, CSV / Markdown / SVG output.

use std::path::{Path, PathBuf};
use std::time::Instant;

use pointclean_spatial::SplitMix64;
use serde::Serialize;

use crate::baselines::{edge_aware_bilateral, jet_smooth, radius_outliers, statistical_outliers, EdgeAwareOptions};
use crate::corrupt::{
    add_gaussian_noise, noise_sigma, replace_with_outliers, shuffled_prefix, Normalisation, OutlierKind,
};
use crate::metrics::{cloud_distances, outlier_scores};

/// A cleaner under test besides the classic baselines (the learned pipeline plugs in here).
pub trait Cleaner: Sync {
    /// Name in tables and plots.
    fn name(&self) -> String;
    /// Denoised positions of `points` (unit-diagonal shape), or why they could not be cleaned.
    fn denoise(&self, points: &[[f64; 3]]) -> Result<Vec<[f64; 3]>, String>;
    /// Outlier flags for `points`.
    fn outliers(&self, points: &[[f64; 3]]) -> Result<Vec<bool>, String>;
    /// Outlier flags of the points `which` only (a spot check, [`QualityOptions::spot`]); by default the
    /// whole cloud's flags, picked. A cleaner too slow for whole shapes scores just those points.
    fn outliers_at(&self, points: &[[f64; 3]], which: &[usize]) -> Result<Vec<bool>, String> {
        let all = self.outliers(points)?;
        Ok(which.iter().map(|&i| all[i]).collect())
    }
}

/// Why a run of the protocol stopped.
#[derive(Debug)]
pub enum QualityError {
    /// A shape could not be read.
    Io(pointclean_io::Error),
    /// A cleaner failed on a shape.
    Cleaner {
        /// The cleaner's name.
        cleaner: String,
        /// The shape.
        shape: PathBuf,
        /// What it said.
        what: String,
    },
}

impl std::fmt::Display for QualityError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            QualityError::Io(e) => write!(f, "{e}"),
            QualityError::Cleaner { cleaner, shape, what } => write!(f, "{}: {cleaner}: {what}", shape.display()),
        }
    }
}

impl std::error::Error for QualityError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            QualityError::Io(e) => Some(e),
            QualityError::Cleaner { .. } => None,
        }
    }
}

impl From<pointclean_io::Error> for QualityError {
    fn from(e: pointclean_io::Error) -> QualityError {
        QualityError::Io(e)
    }
}

/// What to run.
#[derive(Debug, Clone)]
pub struct QualityOptions {
    /// Clean shapes (XYZ/PLY/LAS files).
    pub shapes: Vec<PathBuf>,
    /// Noise levels (fractions of the diagonal) for the denoising table.
    pub noise_levels: Vec<f64>,
    /// Fraction of points replaced by outliers in the outlier sets.
    pub outlier_fraction: f64,
    /// Noise levels combined with outliers.
    pub outlier_noise_levels: Vec<f64>,
    /// Use at most this many points of each shape (every ⌈n/m⌉-th), `None` for all.
    pub max_points: Option<usize>,
    /// Subsample the reference to this many points for the Chamfer second term, `None` for all.
    pub reference_sample: Option<usize>,
    /// Threads for the baselines and metrics.
    pub threads: usize,
    /// Seed of every corruption.
    pub seed: u64,
    /// Run the classic baselines (off: only the input and the given cleaners).
    pub baselines: bool,
    /// Score every method's outlier flags on this many points of each outlier set only (the same points for
    /// every method, drawn at random), and leave out the denoising and chamfer-after measurements: a spot check
    /// for networks too slow to run whole shapes. Precision and recall are then estimates (about ±0.02 at 200
    /// points per set and 10 shapes), `None` scores every point.
    pub spot: Option<usize>,
}

impl QualityOptions {
    /// The paper's protocol on `shapes`: noise {0, 0.25, 0.5, 1, 1.5, 2.5}%, outliers 30% with noise {0, 0.5, 1}%.
    pub fn paper(shapes: Vec<PathBuf>) -> QualityOptions {
        QualityOptions {
            shapes,
            noise_levels: vec![0.0, 0.0025, 0.005, 0.01, 0.015, 0.025],
            outlier_fraction: 0.3,
            outlier_noise_levels: vec![0.0, 0.005, 0.01],
            max_points: None,
            reference_sample: None,
            threads: 2,
            seed: 2019,
            baselines: true,
            spot: None,
        }
    }
}

/// One denoising measurement.
#[derive(Debug, Clone, Serialize)]
pub struct DenoiseRow {
    /// Shape file stem.
    pub shape: String,
    /// Noise level.
    pub level: f64,
    /// Method family (`input`, `jet`, `bilateral`, or a cleaner's name).
    pub method: String,
    /// Setting within the family (`k24`, ...).
    pub setting: String,
    /// Chamfer measure (unit diagonal², not rooted).
    pub chamfer: f64,
    /// RMSD (unit diagonal).
    pub rmsd: f64,
    /// Seconds the method took.
    pub seconds: f64,
}

/// One outlier measurement.
#[derive(Debug, Clone, Serialize)]
pub struct OutlierRow {
    /// Shape file stem.
    pub shape: String,
    /// `gaussian` or `uniform`.
    pub kind: String,
    /// Noise level added besides the outliers.
    pub level: f64,
    /// Method family (`sor`, `radius`, or a cleaner's name).
    pub method: String,
    /// Setting.
    pub setting: String,
    /// Precision.
    pub precision: f64,
    /// Recall.
    pub recall: f64,
    /// F1.
    pub f1: f64,
    /// F2.
    pub f2: f64,
    /// Chamfer of the cloud after removing the flagged points and smoothing with the best jet (`sor` +
    /// `jet` rows only, else NaN).
    pub chamfer_after: f64,
}

/// Everything measured.
#[derive(Debug, Clone, Default, Serialize)]
pub struct QualityReport {
    /// Denoising rows.
    pub denoise: Vec<DenoiseRow>,
    /// Outlier rows.
    pub outliers: Vec<OutlierRow>,
}

impl QualityReport {
    /// The (method, setting) pairs measured on outliers of `kind`, sorted.
    pub fn outlier_settings(&self, kind: &str) -> Vec<(String, String)> {
        let mut keys: Vec<(String, String)> = self
            .outliers
            .iter()
            .filter(|r| r.kind == kind)
            .map(|r| (r.method.clone(), r.setting.clone()))
            .collect();
        keys.sort();
        keys.dedup();
        keys
    }

    /// Mean of `metric` over shapes for one outlier kind, method and setting, at one noise `level` (all if `None`).
    pub fn outlier_mean(
        &self,
        kind: &str,
        method: &str,
        setting: &str,
        level: Option<f64>,
        metric: fn(&OutlierRow) -> f64,
    ) -> f64 {
        let v: Vec<f64> = self
            .outliers
            .iter()
            .filter(|r| {
                r.kind == kind && r.method == method && r.setting == setting && level.is_none_or(|l| r.level == l)
            })
            .map(metric)
            .collect();
        v.iter().sum::<f64>() / v.len().max(1) as f64
    }
}

fn stem(p: &Path) -> String {
    p.file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default()
}

fn seed_for(seed: u64, shape: usize, level: f64, salt: u64) -> u64 {
    seed ^ (shape as u64).wrapping_mul(0x9E37_79B9) ^ (level * 1e6) as u64 ^ salt.rotate_left(32)
}

/// The classic denoisers and their settings: CGAL's small / medium / large jets, and its edge-aware bilateral
/// projection (120 neighbours, normals over 60, sharpness 25°) in one, two and three passes.
pub fn denoise_settings() -> Vec<(&'static str, String)> {
    let mut v: Vec<(&'static str, String)> = [24, 64, 128].iter().map(|k| ("jet", format!("k{k}"))).collect();
    for passes in 1..=3 {
        v.push(("bilateral", format!("k120-n60-a25-p{passes}")));
    }
    v
}

fn run_denoiser(method: &str, setting: &str, points: &[[f64; 3]], threads: usize) -> Vec<[f64; 3]> {
    match method {
        "jet" => jet_smooth(points, setting[1..].parse().expect("jet setting kN"), threads),
        "bilateral" => {
            let passes = setting
                .rsplit('p')
                .next()
                .and_then(|p| p.parse().ok())
                .expect("bilateral setting …-pN");
            edge_aware_bilateral(
                points,
                &EdgeAwareOptions {
                    passes,
                    ..Default::default()
                },
                threads,
            )
        }
        _ => points.to_vec(),
    }
}

/// Statistical and radius outlier settings tried (PDAL's defaults k 8, m 2 among them).
pub fn outlier_settings() -> Vec<(&'static str, String)> {
    let mut v = Vec::new();
    for k in [8, 16, 32] {
        for m in [1.0, 2.0, 3.0] {
            v.push(("sor", format!("k{k}-m{m}")));
        }
    }
    for r in [0.01, 0.02, 0.04] {
        for n in [2, 4, 8] {
            v.push(("radius", format!("r{r}-n{n}")));
        }
    }
    v
}

fn run_outliers(method: &str, setting: &str, points: &[[f64; 3]], threads: usize) -> Vec<bool> {
    let parts: Vec<&str> = setting.split('-').collect();
    let num = |s: &str| s[1..].parse::<f64>().expect("numeric setting");
    match method {
        "sor" => statistical_outliers(points, num(parts[0]) as usize, num(parts[1]), threads),
        _ => radius_outliers(points, num(parts[0]), num(parts[1]) as usize, threads),
    }
}

/// Loads a shape as a unit-diagonal cloud (subsampled to `max_points`).
pub fn load_shape(path: &Path, max_points: Option<usize>) -> pointclean_io::Result<Vec<[f64; 3]>> {
    let (_, all) = pointclean_io::read_all(path)?;
    let step = max_points.map_or(1, |m| all.xyz.len().div_ceil(m.max(1)).max(1));
    let mut pts: Vec<[f64; 3]> = all.xyz.into_iter().step_by(step).collect();
    Normalisation::of(&pts).apply(&mut pts);
    Ok(pts)
}

/// Runs the protocol. `progress` is told each finished (shape, set).
pub fn run(
    options: &QualityOptions,
    cleaners: &[&dyn Cleaner],
    mut progress: impl FnMut(&str),
) -> Result<QualityReport, QualityError> {
    let mut report = QualityReport::default();
    let t = options.threads;
    for (si, path) in options.shapes.iter().enumerate() {
        let clean = load_shape(path, options.max_points)?;
        let name = stem(path);
        let failed = |c: &&dyn Cleaner| {
            let cleaner = c.name();
            move |what: String| QualityError::Cleaner {
                cleaner,
                shape: path.clone(),
                what,
            }
        };
        for &level in &options.noise_levels {
            let mut noisy = clean.clone();
            add_gaussian_noise(
                &mut noisy,
                noise_sigma(level, 1.0),
                seed_for(options.seed, si, level, 1),
            );
            let mut push = |method: &str, setting: &str, out: &[[f64; 3]], secs: f64| {
                let d = cloud_distances(out, &clean, options.reference_sample, t);
                report.denoise.push(DenoiseRow {
                    shape: name.clone(),
                    level,
                    method: method.into(),
                    setting: setting.into(),
                    chamfer: d.chamfer,
                    rmsd: d.rmsd,
                    seconds: secs,
                });
            };
            push("input", "-", &noisy, 0.0);
            for (m, s) in denoise_settings().into_iter().filter(|_| options.baselines) {
                let start = Instant::now();
                let out = run_denoiser(m, &s, &noisy, t);
                push(m, &s, &out, start.elapsed().as_secs_f64());
            }
            for c in cleaners {
                let start = Instant::now();
                let out = c.denoise(&noisy).map_err(failed(c))?;
                push(&c.name(), "default", &out, start.elapsed().as_secs_f64());
            }
            progress(&format!("{name} noise {:.2}%", level * 100.0));
        }
        for kind in [OutlierKind::Gaussian, OutlierKind::Uniform] {
            let kind_name = if kind == OutlierKind::Gaussian {
                "gaussian"
            } else {
                "uniform"
            };
            for &level in &options.outlier_noise_levels {
                let mut pts = clean.clone();
                let sigma = noise_sigma(level, 1.0);
                add_gaussian_noise(&mut pts, sigma, seed_for(options.seed, si, level, 2));
                let labels = replace_with_outliers(
                    &mut pts,
                    &clean,
                    options.outlier_fraction,
                    kind,
                    sigma,
                    seed_for(options.seed, si, level, 3 + kind as u64),
                );
                let mut rows: Vec<(String, String, Vec<bool>)> = outlier_settings()
                    .into_iter()
                    .filter(|_| options.baselines)
                    .map(|(m, s)| {
                        let flags = run_outliers(m, &s, &pts, t);
                        (m.to_string(), s, flags)
                    })
                    .collect();
                let spot = options
                    .spot
                    .map(|m| spot_points(pts.len(), m, seed_for(options.seed, si, level, 5 + kind as u64)));
                for c in cleaners {
                    let flags = match &spot {
                        // Only the spot points are flagged; the others count as kept (no chamfer-after).
                        Some(w) => {
                            let mut flags = vec![false; pts.len()];
                            for (&i, f) in w.iter().zip(c.outliers_at(&pts, w).map_err(failed(c))?) {
                                flags[i] = f;
                            }
                            flags
                        }
                        None => c.outliers(&pts).map_err(failed(c))?,
                    };
                    rows.push((c.name(), "default".into(), flags));
                }
                // The paper's last comparison: the best SOR setting, then the best jet, against the clean shape.
                // Score every setting once (on the spot points only, in a spot check); the best SOR setting (by
                // F1) also feeds the paper's last comparison.
                let pick = |v: &[bool], w: &[usize]| -> Vec<bool> { w.iter().map(|&i| v[i]).collect() };
                let scores: Vec<_> = rows
                    .iter()
                    .map(|r| match &spot {
                        Some(w) => outlier_scores(&pick(&labels, w), &pick(&r.2, w)),
                        None => outlier_scores(&labels, &r.2),
                    })
                    .collect();
                let best_sor = (0..rows.len())
                    .filter(|&i| rows[i].0 == "sor")
                    .max_by(|&a, &b| scores[a].f1.total_cmp(&scores[b].f1));
                let kept = |flags: &[bool]| -> Vec<[f64; 3]> {
                    pts.iter().zip(flags).filter(|(_, &f)| !f).map(|(p, _)| *p).collect()
                };
                for (i, (method, setting, flags)) in rows.iter().enumerate() {
                    let s = scores[i];
                    let cleaner = cleaners.iter().find(|c| &c.name() == method);
                    let chamfer_after = if Some(i) == best_sor && spot.is_none() {
                        let kept = kept(flags);
                        [24, 64, 128]
                            .iter()
                            .map(|&k| {
                                cloud_distances(&jet_smooth(&kept, k, t), &clean, options.reference_sample, t).chamfer
                            })
                            .fold(f64::INFINITY, f64::min)
                    } else if let (Some(c), None) = (cleaner, &spot) {
                        let out = c.denoise(&kept(flags)).map_err(failed(c))?;
                        cloud_distances(&out, &clean, options.reference_sample, t).chamfer
                    } else {
                        f64::NAN
                    };
                    report.outliers.push(OutlierRow {
                        shape: name.clone(),
                        kind: kind_name.into(),
                        level,
                        method: method.clone(),
                        setting: setting.clone(),
                        precision: s.precision,
                        recall: s.recall,
                        f1: s.f1,
                        f2: s.f2,
                        chamfer_after,
                    });
                }
                progress(&format!("{name} outliers {kind_name} + noise {:.2}%", level * 100.0));
            }
        }
    }
    Ok(report)
}

/// `m` distinct indices below `n` (all of them if `m >= n`), drawn with `seed`, ascending.
fn spot_points(n: usize, m: usize, seed: u64) -> Vec<usize> {
    let mut rng = SplitMix64::new(seed);
    let mut all = shuffled_prefix(n, m, |k| rng.next_u64() % k);
    all.truncate(m.min(n));
    all.sort_unstable();
    all
}

/// Mean over shapes of each (method, setting) at each level.
pub fn mean_chamfer(report: &QualityReport) -> Vec<(String, String, f64, f64)> {
    let mut keys: Vec<(String, String, u64)> = report
        .denoise
        .iter()
        .map(|r| (r.method.clone(), r.setting.clone(), r.level.to_bits()))
        .collect();
    keys.sort_by(|a, b| {
        (a.0.as_str(), a.1.as_str(), f64::from_bits(a.2))
            .partial_cmp(&(b.0.as_str(), b.1.as_str(), f64::from_bits(b.2)))
            .unwrap_or(std::cmp::Ordering::Equal)
    });
    keys.dedup();
    keys.into_iter()
        .map(|(m, s, l)| {
            let v: Vec<f64> = report
                .denoise
                .iter()
                .filter(|r| r.method == m && r.setting == s && r.level.to_bits() == l)
                .map(|r| r.chamfer)
                .collect();
            (m, s, f64::from_bits(l), v.iter().sum::<f64>() / v.len() as f64)
        })
        .collect()
}

/// Markdown tables: mean Chamfer ×1e4 per method and level (with the per-level oracle-best classic setting), then
/// mean F1 / F2 per outlier kind and method (with the best classic setting per kind).
pub fn markdown(report: &QualityReport, options: &QualityOptions) -> String {
    let means = mean_chamfer(report);
    let levels = &options.noise_levels;
    let mut s = String::new();
    if !levels.is_empty() {
        denoise_markdown(&mut s, &means, levels, options.shapes.len());
        ratio_markdown(&mut s, report, levels);
    }
    outlier_markdown(&mut s, report, options);
    s
}

fn denoise_markdown(s: &mut String, means: &[(String, String, f64, f64)], levels: &[f64], shapes: usize) {
    // Four decimals: the default and the best classic filter can differ in the fourth (1 %: 0.1452 against 0.1454).
    s.push_str(&format!(
        "Mean Chamfer measure ×1e4 over {} shapes (unit diagonal; lower is better)\n\n",
        shapes
    ));
    s.push_str("| method | setting |");
    for l in levels {
        s.push_str(&format!(" {:.2}% |", l * 100.0));
    }
    s.push_str("\n|---|---|");
    for _ in levels {
        s.push_str("---:|");
    }
    s.push('\n');
    let mut methods: Vec<(String, String)> = means.iter().map(|m| (m.0.clone(), m.1.clone())).collect();
    methods.dedup();
    let cell = |m: &str, st: &str, l: f64| means.iter().find(|x| x.0 == m && x.1 == st && x.2 == l).map(|x| x.3);
    for (m, st) in &methods {
        s.push_str(&format!("| {m} | {st} |"));
        for &l in levels {
            s.push_str(&cell(m, st, l).map_or(" – |".into(), |v| format!(" {:.4} |", v * 1e4)));
        }
        s.push('\n');
    }
    s.push_str("| **oracle-best classic** | per level |");
    for &l in levels {
        let best = means
            .iter()
            .filter(|x| x.2 == l && (x.0 == "jet" || x.0 == "bilateral"))
            .min_by(|a, b| a.3.total_cmp(&b.3));
        s.push_str(&best.map_or(" – |".into(), |b| format!(" {:.4} ({} {}) |", b.3 * 1e4, b.0, b.1)));
    }
    s.push_str("\n\n");
}

/// A cleaner's Chamfer on one shape at one level over that of the best classic setting (jet or bilateral) on
/// the same shape and level.
#[derive(Debug, Clone, PartialEq)]
pub struct ShapeRatio {
    /// Shape file stem.
    pub shape: String,
    /// Noise level.
    pub level: f64,
    /// The cleaner's Chamfer over the best classic one.
    pub ratio: f64,
    /// The best classic setting (`jet k64`, ...).
    pub best: String,
}

/// Every shape's [`ShapeRatio`] for the cleaner `method` at the levels the report holds, where the best classic
/// setting's Chamfer is not 0 (at 0 % noise both may leave the shape exactly in place).
pub fn shape_ratios(report: &QualityReport, method: &str) -> Vec<ShapeRatio> {
    let classic = |r: &&DenoiseRow| r.method == "jet" || r.method == "bilateral";
    report
        .denoise
        .iter()
        .filter(|r| r.method == method)
        .filter_map(|ours| {
            let best = report
                .denoise
                .iter()
                .filter(classic)
                .filter(|r| r.shape == ours.shape && r.level == ours.level)
                .min_by(|a, b| a.chamfer.total_cmp(&b.chamfer))?;
            (best.chamfer > 0.0).then(|| ShapeRatio {
                shape: ours.shape.clone(),
                level: ours.level,
                ratio: ours.chamfer / best.chamfer,
                best: format!("{} {}", best.method, best.setting),
            })
        })
        .collect()
}

/// The worst shape of `ratios` at each level: `(level, worst)`, by increasing level.
pub fn worst_shapes(ratios: &[ShapeRatio]) -> Vec<(f64, ShapeRatio)> {
    let mut levels: Vec<f64> = ratios.iter().map(|r| r.level).collect();
    levels.sort_by(f64::total_cmp);
    levels.dedup();
    levels
        .into_iter()
        .filter_map(|l| {
            let worst = ratios
                .iter()
                .filter(|r| r.level == l)
                .max_by(|a, b| a.ratio.total_cmp(&b.ratio))?;
            Some((l, worst.clone()))
        })
        .collect()
}

/// Per shape, each cleaner's Chamfer over the best classic setting's on that shape, and the worst shape.
fn ratio_markdown(s: &mut String, report: &QualityReport, levels: &[f64]) {
    let mut cleaners: Vec<&str> = report
        .denoise
        .iter()
        .map(|r| r.method.as_str())
        .filter(|m| !matches!(*m, "input" | "jet" | "bilateral"))
        .collect();
    cleaners.sort_unstable();
    cleaners.dedup();
    for c in cleaners {
        let ratios = shape_ratios(report, c);
        if ratios.is_empty() {
            continue;
        }
        s.push_str(&format!(
            "{c}: Chamfer over the best classic setting on the same shape (below 1: better)\n\n| shape |"
        ));
        for l in levels {
            s.push_str(&format!(" {:.2}% |", l * 100.0));
        }
        s.push_str("\n|---|");
        s.push_str(&"---:|".repeat(levels.len()));
        s.push('\n');
        let mut shapes: Vec<&str> = ratios.iter().map(|r| r.shape.as_str()).collect();
        shapes.dedup();
        for shape in shapes {
            s.push_str(&format!("| {shape} |"));
            for &l in levels {
                let r = ratios.iter().find(|r| r.shape == shape && r.level == l);
                s.push_str(&r.map_or(" – |".into(), |r| format!(" {:.3} |", r.ratio)));
            }
            s.push('\n');
        }
        let worst = worst_shapes(&ratios);
        s.push_str("| **worst** |");
        for &l in levels {
            let w = worst.iter().find(|(wl, _)| *wl == l);
            s.push_str(&w.map_or(" – |".into(), |(_, r)| {
                format!(" {:.3} ({}, {}) |", r.ratio, r.shape, r.best)
            }));
        }
        s.push_str("\n\n");
    }
}

fn outlier_markdown(s: &mut String, report: &QualityReport, options: &QualityOptions) {
    if options.outlier_noise_levels.is_empty() {
        return;
    }
    for kind in ["gaussian", "uniform"] {
        s.push_str(&format!(
            "Outliers ({:.0}%, {kind}): mean F1 / F2 over shapes, per added noise level\n\n",
            options.outlier_fraction * 100.0
        ));
        if let Some(m) = options.spot {
            s.push_str(&format!(
                "Spot check: every method scored on the same {m} random points of each set, not on all of them.\n\n"
            ));
        }
        s.push_str("| method | setting |");
        for l in &options.outlier_noise_levels {
            s.push_str(&format!(" noise {:.2}% |", l * 100.0));
        }
        s.push_str("\n|---|---|");
        for _ in &options.outlier_noise_levels {
            s.push_str("---:|");
        }
        s.push('\n');
        let keys = report.outlier_settings(kind);
        let avg = |m: &str, st: &str, l: f64, f: fn(&OutlierRow) -> f64| report.outlier_mean(kind, m, st, Some(l), f);
        for (m, st) in &keys {
            s.push_str(&format!("| {m} | {st} |"));
            for &l in &options.outlier_noise_levels {
                s.push_str(&format!(
                    " {:.3} / {:.3} |",
                    avg(m, st, l, |r| r.f1),
                    avg(m, st, l, |r| r.f2)
                ));
            }
            s.push('\n');
        }
        s.push_str("| **best classic (F1)** | per level |");
        for &l in &options.outlier_noise_levels {
            let best = keys
                .iter()
                .filter(|k| k.0 == "sor" || k.0 == "radius")
                .max_by(|a, b| avg(&a.0, &a.1, l, |r| r.f1).total_cmp(&avg(&b.0, &b.1, l, |r| r.f1)));
            s.push_str(&best.map_or(" – |".into(), |b| {
                format!(
                    " {:.3} / {:.3} ({} {}) |",
                    avg(&b.0, &b.1, l, |r| r.f1),
                    avg(&b.0, &b.1, l, |r| r.f2),
                    b.0,
                    b.1
                )
            }));
        }
        s.push_str("\n\n");
        let after: Vec<&OutlierRow> = report
            .outliers
            .iter()
            .filter(|r| r.kind == kind && r.chamfer_after.is_finite())
            .collect();
        if !after.is_empty() {
            s.push_str(
                "Outliers + noise, Chamfer ×1e4 after cleaning (SOR best setting then best jet, or a cleaner):\n\n",
            );
            let mut names: Vec<String> = after
                .iter()
                .map(|r| {
                    if r.method == "sor" {
                        "sor + best jet".to_string()
                    } else {
                        r.method.clone()
                    }
                })
                .collect();
            names.sort();
            names.dedup();
            for n in names {
                s.push_str(&format!("- {n}:"));
                for &l in &options.outlier_noise_levels {
                    let v: Vec<f64> = after
                        .iter()
                        .filter(|r| {
                            r.level == l
                                && (if n == "sor + best jet" {
                                    r.method == "sor"
                                } else {
                                    r.method == n
                                })
                        })
                        .map(|r| r.chamfer_after)
                        .collect();
                    s.push_str(&format!(
                        " {:.2}% → {:.3};",
                        l * 100.0,
                        v.iter().sum::<f64>() / v.len().max(1) as f64 * 1e4
                    ));
                }
                s.push('\n');
            }
            s.push('\n');
        }
    }
}

/// A CSV field: as it is, or in double quotes (inner quotes doubled) where it holds a comma, a quote or a line
/// break (a method name such as `pointcleannet (DIR, auto it, coverage 4)`).
fn quoted(field: &str) -> std::borrow::Cow<'_, str> {
    if field.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", field.replace('"', "\"\"")).into()
    } else {
        field.into()
    }
}

/// The fields of one CSV record as [`quoted`] writes them; `None` for an unterminated quote.
fn split_record(line: &str) -> Option<Vec<String>> {
    let mut fields = vec![String::new()];
    let mut chars = line.chars().peekable();
    let mut in_quotes = false;
    while let Some(c) = chars.next() {
        let field = fields.last_mut().expect("never empty");
        match (c, in_quotes) {
            ('"', false) if field.is_empty() => in_quotes = true,
            ('"', true) if chars.peek() == Some(&'"') => {
                field.push('"');
                chars.next();
            }
            ('"', true) => in_quotes = false,
            (',', false) => fields.push(String::new()),
            (c, _) => field.push(c),
        }
    }
    (!in_quotes).then_some(fields)
}

/// CSV of every row (denoising, then outliers).
/// Reads back what [`csv`] wrote (to combine a baselines-only run with a later run of other methods).
pub fn from_csv(text: &str) -> Result<QualityReport, String> {
    let mut report = QualityReport::default();
    for (i, line) in text.lines().enumerate().skip(1) {
        if line.trim().is_empty() {
            continue;
        }
        let bad = |what: &str| format!("line {}: {what}", i + 1);
        let fields = split_record(line).ok_or_else(|| bad("unbalanced quotes"))?;
        let f: Vec<&str> = fields.iter().map(String::as_str).collect();
        if f.len() != 14 {
            return Err(bad("expected 14 fields"));
        }
        let num = |s: &str| -> Result<f64, String> {
            if s.is_empty() {
                Ok(f64::NAN)
            } else {
                s.parse::<f64>().map_err(|e| bad(&format!("{s}: {e}")))
            }
        };
        match f[0] {
            "denoise" => report.denoise.push(DenoiseRow {
                shape: f[1].into(),
                level: num(f[2])?,
                method: f[4].into(),
                setting: f[5].into(),
                chamfer: num(f[6])?,
                rmsd: num(f[7])?,
                seconds: num(f[13])?,
            }),
            "outliers" => report.outliers.push(OutlierRow {
                shape: f[1].into(),
                kind: f[3].into(),
                level: num(f[2])?,
                method: f[4].into(),
                setting: f[5].into(),
                precision: num(f[8])?,
                recall: num(f[9])?,
                f1: num(f[10])?,
                f2: num(f[11])?,
                chamfer_after: num(f[12])?,
            }),
            t => return Err(bad(&format!("unknown table {t}"))),
        }
    }
    Ok(report)
}

/// Adds `earlier`'s rows for methods `report` does not have. Both runs must have measured the same inputs: the
/// `input` rows must agree (same shapes, levels, seeds), else an error says where they differ.
pub fn merge(report: &mut QualityReport, earlier: QualityReport) -> Result<(), String> {
    for r in earlier.denoise.iter().filter(|r| r.method == "input") {
        if let Some(mine) = report
            .denoise
            .iter()
            .find(|m| m.method == "input" && m.shape == r.shape && m.level == r.level)
        {
            let rel = (mine.chamfer - r.chamfer).abs() / r.chamfer.abs().max(1e-30);
            if rel > 1e-9 && (mine.chamfer - r.chamfer).abs() > 1e-15 {
                return Err(format!(
                    "{} at noise {}: input Chamfer {} here, {} in the earlier run: not the same protocol",
                    r.shape, r.level, mine.chamfer, r.chamfer
                ));
            }
        }
    }
    let shapes: std::collections::HashSet<String> = report.denoise.iter().map(|r| r.shape.clone()).collect();
    let have: std::collections::HashSet<String> = report
        .denoise
        .iter()
        .map(|r| r.method.clone())
        .chain(report.outliers.iter().map(|r| r.method.clone()))
        .collect();
    report.denoise.extend(
        earlier
            .denoise
            .into_iter()
            .filter(|r| !have.contains(&r.method) && shapes.contains(&r.shape)),
    );
    report.outliers.extend(
        earlier
            .outliers
            .into_iter()
            .filter(|r| !have.contains(&r.method) && shapes.contains(&r.shape)),
    );
    Ok(())
}

/// The report as CSV, one row per measurement.
pub fn csv(report: &QualityReport) -> String {
    let mut s = String::from(
        "table,shape,level,kind,method,setting,chamfer,rmsd,precision,recall,f1,f2,chamfer_after,seconds\n",
    );
    for r in &report.denoise {
        s.push_str(&format!(
            "denoise,{},{},,{},{},{:e},{:e},,,,,,{:.3}\n",
            quoted(&r.shape),
            r.level,
            quoted(&r.method),
            quoted(&r.setting),
            r.chamfer,
            r.rmsd,
            r.seconds
        ));
    }
    for r in &report.outliers {
        s.push_str(&format!(
            "outliers,{},{},{},{},{},,,{:.6},{:.6},{:.6},{:.6},{:e},\n",
            quoted(&r.shape),
            r.level,
            quoted(&r.kind),
            quoted(&r.method),
            quoted(&r.setting),
            r.precision,
            r.recall,
            r.f1,
            r.f2,
            r.chamfer_after
        ));
    }
    s
}
