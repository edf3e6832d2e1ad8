//! `pointclean bench passes`: the measurements behind the noise-adaptive pass schedule.
//!
//! For each shape (normalised to a unit diagonal) and noise level: the median noise estimate σ̂ / r the schedule
//! reads, and the Chamfer measure after denoising with the same count of passes for every point, for each count
//! asked (at each denoiser patch radius asked), and with the schedule itself (`auto`, or a candidate given as
//! `--knots`; both keep the calibrated noise-free check, so a shape that reads noise-free at 0 % is not denoised
//! there, while the fixed counts denoise every cloud). The best (passes, step, scale) per level against the median
//! σ̂ / r is what
//! [`pointclean_pipeline::PassSchedule::calibrated`] interpolates. The paper's test shapes are refused: the
//! schedule is chosen on training and validation shapes only.

use std::fmt::Write as _;
use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use pointclean_eval::corrupt::{add_gaussian_noise, noise_sigma};
use pointclean_eval::metrics::cloud_distances;
use pointclean_eval::quality::load_shape;
use pointclean_model::Stage;
use pointclean_pipeline::{
    clean_cloud, models, noise_estimate, Knot, Networks, NoiseEstimate, PassSchedule, Settings, SparseJet, ThinWalls,
    JET_NEIGHBOURS,
};

/// Flags of `pointclean bench passes`.
#[derive(Debug, clap::Args)]
pub struct PassesOptions {
    /// Shapes (training or validation shapes; the paper's test shapes are refused).
    #[arg(long, num_args = 1.., required = true)]
    pub shapes: Vec<PathBuf>,
    /// Noise levels, fractions of the diagonal.
    #[arg(long, num_args = 1.., default_values_t = [0.0, 0.0025, 0.005, 0.01, 0.015, 0.025])]
    pub levels: Vec<f64>,
    /// Pass counts to try on every point (fractions allowed).
    #[arg(long, num_args = 1.., default_values_t = [0.0, 0.5, 1.0, 2.0, 3.0, 4.0])]
    pub passes: Vec<f64>,
    /// Steps (multiples of the displacement per pass) to try with each count.
    #[arg(long, num_args = 1.., default_values_t = [1.0, 1.5, 2.0, 2.5])]
    pub steps: Vec<f64>,
    /// Denoiser patch radii to try with each count, fractions of --radius.
    #[arg(long, num_args = 1.., default_values_t = [1.0])]
    pub scales: Vec<f64>,
    /// The schedule the `auto` column runs, as knots `σ̂/r:passes:step:scale[:jet[:points]]` by increasing σ̂/r
    /// (default: the calibrated one; jet: the weight of the local jet in the final position, default 0; points:
    /// the jet's, default 32): how a candidate schedule is checked before it is built in. Without the calibrated
    /// extra jet where the points are sparse (its keys are the calibrated knots'; `--sparse-jet` puts one back);
    /// the density correction stays.
    #[arg(long, num_args = 1..)]
    pub knots: Vec<String>,
    /// The `auto` column's density correction of the noise estimate, as pairs `wide:narrow` (σ̂/r) by
    /// increasing wide estimate (default: the calibrated one): the 16-point estimate a densely sampled surface
    /// reads where the wide one reads `wide`.
    #[arg(long, num_args = 1.., conflicts_with = "no_density")]
    pub density: Vec<String>,
    /// The `auto` column without the noise estimate's density correction (σ̂ the 16-point estimate).
    #[arg(long)]
    pub no_density: bool,
    /// The `auto` column without the extra jet where the points are sparse (the calibrated knots' jet weights
    /// alone; `--knots` leaves it out anyway).
    #[arg(long, conflicts_with = "sparse_jet")]
    pub no_sparse_jet: bool,
    /// The `auto` column's extra jet where the points are sparse, as
    /// `ratio0:ratio1:key0:key1:key2:key3:weight:points` (default: the calibrated one,
    /// `pointclean_pipeline::SPARSE_JET`): none below a ratio (16-point estimate / key) of `ratio0`, whole from
    /// `ratio1`, faded in over keys `key0`–`key1` and out over `key2`–`key3`, `weight` of the way to a jet of
    /// `points` points. Kept with `--knots`.
    #[arg(long)]
    pub sparse_jet: Option<String>,
    /// The `auto` column without the caps on thin walls (the knots' patches, passes and jets everywhere).
    #[arg(long, conflicts_with = "thin_walls")]
    pub no_thin_walls: bool,
    /// The `auto` column's caps on thin walls, as `kurtosis0:kurtosis1:key:drift:scale:step:passes:points`
    /// (default: the calibrated one, `pointclean_pipeline::THIN_WALLS`): none above a sheets reading (excess
    /// kurtosis of the wide and far fits' residuals) of `kurtosis0`, whole from `kurtosis1` down, both moved by
    /// `drift` per unit of key above the key `key`, capping the patch scale, step, passes and jet points. Kept
    /// with `--knots`.
    #[arg(long, allow_hyphen_values = true)]
    pub thin_walls: Option<String>,
    /// Denoiser: `default` (embedded) or a model directory, or a `.json` network file.
    #[arg(long, default_value = "default")]
    pub model: String,
    /// Patch radius, a fraction of the (unit) diagonal.
    #[arg(long, default_value_t = 0.05)]
    pub radius: f64,
    /// Use at most this many points of each shape (every k-th point): the same surface sampled more sparsely,
    /// as a scan whose patch radius is large against its spacing is (the noise estimate reads sparser points as
    /// noisier, `docs/MODELS.md`).
    #[arg(long)]
    pub max_points: Option<usize>,
    /// Seed of the noise.
    #[arg(long, default_value_t = 7)]
    pub seed: u64,
    /// Threads.
    #[arg(long, default_value_t = 2)]
    pub threads: usize,
    /// Weight a denoiser patch's predictions by their distance from its centre: `(1 − 0.99·ρ²)^P` (0: the plain
    /// mean over the patches holding a point).
    #[arg(long, default_value_t = pointclean_pipeline::CENTRE_WEIGHT)]
    pub centre_weight: f64,
    /// CSV of every measurement.
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// The `:`-separated numbers of a flag's value (`None` where one is not a number).
fn numbers(v: &str) -> Option<Vec<f64>> {
    v.split(':').map(|x| x.trim().parse::<f64>().ok()).collect()
}

/// One `--density` value: `wide:narrow`, both σ̂/r ≥ 0.
fn parse_density(v: &str) -> Result<(f64, f64)> {
    let pair = numbers(v).ok_or_else(|| anyhow::anyhow!("--density {v}: expected wide:narrow, two numbers"))?;
    match pair[..] {
        [w, n] if w.is_finite() && n.is_finite() && w >= 0.0 && n >= 0.0 => Ok((w, n)),
        _ => bail!("--density {v}: expected wide:narrow, two numbers ≥ 0"),
    }
}

/// The `--sparse-jet` value: `ratio0:ratio1:key0:key1:key2:key3:weight:points`.
fn parse_sparse_jet(v: &str) -> Result<SparseJet> {
    let form = "ratio0:ratio1:key0:key1:key2:key3:weight:points";
    let n = numbers(v).ok_or_else(|| anyhow::anyhow!("--sparse-jet {v}: expected {form}, eight numbers"))?;
    let [r0, r1, k0, k1, k2, k3, weight, points] = n[..] else {
        bail!("--sparse-jet {v}: expected {form}, eight numbers");
    };
    let ordered = |xs: &[f64]| xs.iter().all(|x| x.is_finite() && *x >= 0.0) && xs.windows(2).all(|w| w[0] <= w[1]);
    if !ordered(&[r0, r1])
        || !ordered(&[k0, k1, k2, k3])
        || !(0.0..=1.0).contains(&weight)
        || !(10.0..=128.0).contains(&points)
    {
        bail!(
            "--sparse-jet {v}: expected {form} with 0 ≤ ratio0 ≤ ratio1, 0 ≤ key0 ≤ key1 ≤ key2 ≤ key3, weight 0–1, \
             points 10–128"
        );
    }
    Ok(SparseJet {
        ratio: (r0, r1),
        keys: [k0, k1, k2, k3],
        weight,
        points,
    })
}

/// The `--thin-walls` value: `kurtosis0:kurtosis1:key:drift:scale:step:passes:points`.
fn parse_thin_walls(v: &str) -> Result<ThinWalls> {
    let form = "kurtosis0:kurtosis1:key:drift:scale:step:passes:points";
    let n = numbers(v).ok_or_else(|| anyhow::anyhow!("--thin-walls {v}: expected {form}, eight numbers"))?;
    match n[..] {
        [k0, k1, key, drift, scale, step, passes, points]
            if n.iter().all(|x| x.is_finite())
                && k0 > k1
                && key >= 0.0
                && scale > 0.0
                && scale <= 1.0
                && step > 0.0
                && passes >= 0.0
                && (10.0..=128.0).contains(&points) =>
        {
            Ok(ThinWalls {
                kurtosis: (k0, k1),
                drift: (key, drift),
                scale,
                step,
                passes,
                jet_points: points,
            })
        }
        _ => bail!(
            "--thin-walls {v}: expected {form} with kurtosis0 > kurtosis1, key ≥ 0, 0 < scale ≤ 1, \
             step > 0, passes ≥ 0, points 10–128"
        ),
    }
}

/// One `--knots` value: `σ̂/r:passes:step:scale[:jet[:points]]`.
fn parse_knot(v: &str) -> Result<Knot> {
    let f = numbers(v).ok_or_else(|| {
        anyhow::anyhow!("--knots {v}: expected σ̂/r:passes:step:scale[:jet[:points]], four to six numbers")
    })?;
    // The jet's weight and points are optional: 0 (none) and the default jet's.
    let (jet, points) = (
        f.get(4).copied().unwrap_or(0.0),
        f.get(5).copied().unwrap_or(JET_NEIGHBOURS as f64),
    );
    match f[..f.len().min(4)] {
        [noise, passes, step, scale]
            if f.len() <= 6
                && f.iter().all(|x| x.is_finite())
                && noise >= 0.0
                && (0.0..=100.0).contains(&passes)
                && step > 0.0
                && scale > 0.0
                && scale <= 1.0
                && (0.0..=1.0).contains(&jet)
                && (10.0..=128.0).contains(&points) =>
        {
            Ok(Knot::new(noise, passes, step, scale).with_jet(jet, points))
        }
        _ => bail!(
            "--knots {v}: expected σ̂/r:passes:step:scale[:jet[:points]] with σ̂/r ≥ 0, passes 0–100, step > 0, 0 < scale ≤ 1, \
             0 ≤ jet ≤ 1, 10 ≤ points ≤ 128"
        ),
    }
}

pub fn run(o: &PassesOptions) -> Result<()> {
    let centre_weight = crate::clean::check_centre_weight(o.centre_weight)?;
    let knots = o.knots.iter().map(|k| parse_knot(k)).collect::<Result<Vec<Knot>>>()?;
    if knots.windows(2).any(|w| w[1].noise < w[0].noise) {
        bail!("--knots: σ̂/r must increase from knot to knot");
    }
    let mut schedule = PassSchedule::calibrated();
    if !knots.is_empty() {
        // The calibrated sparse jet's keys are the calibrated knots' (where their jet starts and ends).
        schedule.knots = knots;
        schedule.sparse_jet = None;
    }
    if o.no_density {
        schedule.density.clear();
    }
    if o.no_sparse_jet {
        schedule.sparse_jet = None;
    }
    if let Some(v) = &o.sparse_jet {
        schedule.sparse_jet = Some(parse_sparse_jet(v)?);
    }
    if o.no_thin_walls {
        schedule.thin_walls = None;
    }
    if let Some(v) = &o.thin_walls {
        schedule.thin_walls = Some(parse_thin_walls(v)?);
    }
    if !o.density.is_empty() {
        schedule.density = o.density.iter().map(|v| parse_density(v)).collect::<Result<_>>()?;
        if schedule.density.len() < 2 || schedule.density.windows(2).any(|w| w[1].0 <= w[0].0) {
            bail!("--density: at least two pairs, the wide estimate increasing from pair to pair");
        }
    }
    for s in &o.shapes {
        if crate::training::is_test_shape(s) {
            bail!(
                "{}: one of the paper's test shapes; calibrate on training or validation shapes",
                s.display()
            );
        }
    }
    let net = if o.model.ends_with(".json") {
        models::network_from_file(std::path::Path::new(&o.model), Stage::Denoise)?
    } else {
        models::network(&o.model, Stage::Denoise)?
    };
    let networks = Networks {
        outliers: None,
        denoise: Some(&net),
    };
    for &s in &o.scales {
        crate::clean::check_fraction("--scales", s)?;
    }
    let grid: Vec<(f64, f64, f64)> = o
        .scales
        .iter()
        .flat_map(|&c| {
            o.passes
                .iter()
                .flat_map(move |&p| o.steps.iter().map(move |&s| (p, s, c)))
        })
        .filter(|&(p, s, c)| p > 0.0 || (s == o.steps[0] && c == o.scales[0]))
        .collect();
    let mut csv = String::from(
        "shape,level,noise_median,noise_p99,narrow_median,wide_median,sheets_median,thin_share,passes,step,scale,\
         mean_passes,chamfer\n",
    );
    let heads: Vec<String> = grid
        .iter()
        .map(|&(p, s, c)| {
            if c == 1.0 {
                format!("{p} × {s}")
            } else {
                format!("{p} × {s} at {c} r")
            }
        })
        .collect();
    println!(
        "| shape | level % | median (99th pct) σ̂/r | 16-point σ̂/r | wide σ̂/r | sheets (thin share) | input | {} | auto \
         (mean passes) |",
        heads.join(" | ")
    );
    println!("|---|---:|---:|---:|---:|---:|---:|{}---:|", "---:|".repeat(grid.len()));
    for (si, path) in o.shapes.iter().enumerate() {
        let clean = load_shape(path, o.max_points).with_context(|| format!("{}", path.display()))?;
        let mut name = path
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        if o.max_points.is_some() {
            name = format!("{name} ({} points)", clean.len());
        }
        for (li, &level) in o.levels.iter().enumerate() {
            let mut noisy = clean.clone();
            add_gaussian_noise(
                &mut noisy,
                noise_sigma(level, 1.0),
                o.seed ^ ((si as u64) << 32) ^ li as u64,
            );
            let estimates = noise_estimate(&noisy, o.radius, o.threads);
            let sorted = |f: &dyn Fn(&NoiseEstimate) -> f64| {
                let mut v: Vec<f64> = estimates.iter().map(f).filter(|v| !v.is_nan()).collect();
                v.sort_by(f64::total_cmp);
                v
            };
            let quantile = |v: &[f64], q: f64| {
                v.get(((v.len() as f64 - 1.0) * q).round() as usize)
                    .copied()
                    .unwrap_or(f64::NAN)
            };
            let est = sorted(&|e| schedule.key(*e, o.radius));
            let (median, p99) = (quantile(&est, 0.5), quantile(&est, 0.99));
            let narrow = quantile(&sorted(&|e| e.narrow / o.radius), 0.5);
            let wide = quantile(&sorted(&|e| e.wide / o.radius), 0.5);
            let sheets = quantile(&sorted(&|e| e.sheets), 0.5);
            // The mean share of the thin-wall caps the `auto` column's points get.
            let thin = schedule.thin_walls.map_or(0.0, |t| {
                estimates
                    .iter()
                    .map(|e| t.share(e.sheets, schedule.key(*e, o.radius)))
                    .sum::<f64>()
                    / estimates.len().max(1) as f64
            });
            let chamfer = |xyz: &[[f64; 3]]| cloud_distances(xyz, &clean, None, o.threads).chamfer * 1e4;
            let mut line = format!(
                "| {name} | {} | {median:.4} ({p99:.4}) | {narrow:.4} | {wide:.4} | {sheets:.2} ({thin:.2}) | {:.4} |",
                level * 100.0,
                chamfer(&noisy)
            );
            let mut run = |label: &str, step: f64, scale: f64, settings: Settings| -> Result<()> {
                let (out, stats) = clean_cloud(&noisy, &networks, &settings)?;
                let c = chamfer(&out.xyz);
                let mean = stats.core_passes / noisy.len().max(1) as f64;
                writeln!(
                    csv,
                    "{name},{level},{median},{p99},{narrow},{wide},{sheets},{thin},{label},{step},{scale},{mean},{c}"
                )
                .unwrap();
                if label == "auto" {
                    write!(line, " {c:.4} ({mean:.2}) |").unwrap();
                } else {
                    write!(line, " {c:.4} |").unwrap();
                }
                Ok(())
            };
            let defaults = || {
                let mut s = Settings::new(o.radius);
                s.threads = o.threads;
                s.centre_weight = centre_weight;
                s
            };
            for &(p, step, scale) in &grid {
                let mut s = defaults();
                crate::clean::set_iterations(&mut s, &p.to_string(), step)?;
                if scale != 1.0 {
                    s.set_denoise_scale(scale);
                }
                run(&p.to_string(), step, scale, s)?;
            }
            let mut auto = defaults();
            auto.set_schedule(schedule.clone());
            run("auto", f64::NAN, f64::NAN, auto)?;
            println!("{line}");
            if let Some(out) = &o.out {
                std::fs::write(out, &csv).with_context(|| format!("{}", out.display()))?;
            }
        }
    }
    Ok(())
}
