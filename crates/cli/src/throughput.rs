//! `pointclean bench throughput`: points/s and memory of `clean` per preset on generated scans of given sizes.
//!
//! Each size is a synthetic airborne scan (`tools/synthetic.rs`: rolling ground, a building, 5 cm noise, 2 %
//! outliers 3–30 m off the surface; classified ground and building) written as LAS in a scratch directory and
//! cleaned end to end with each preset: by default on the airborne path (a classified tile), with `--airborne
//! off` as an object scan (outlier network + `--iterations` passes). `fast` is the shipped default model; `paper` is the reference
//! architecture with untrained weights (speed does not depend on the weights), run on `--paper-points` only.
//! `--inputs` cleans given clouds instead (e.g. a mesh sampled to 1M points at 1 % noise, every point denoised).
//!
//! Beside points/s it prints each network stage's matmul GFLOP/s ([`Network::flops_per_patch`] times its patches
//! over its seconds) as a share of what gemm reaches on the engine's layer shapes at the same threads.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use clap::Args;
use pointclean_model::{gemm_gflops, Config, Head, Stage};
use pointclean_pipeline::{clean_file, models, CleanOptions, Network, Networks, Report, Settings};
use serde::Serialize;

#[path = "../../../tools/synthetic.rs"]
mod synthetic;

/// Flags of `pointclean bench throughput`.
#[derive(Debug, Args)]
pub struct ThroughputOptions {
    /// Scan sizes in points.
    #[arg(long, value_delimiter = ',', default_value = "100000,1000000,5000000")]
    pub sizes: Vec<usize>,
    /// Presets: `fast` (the default model) and/or `paper`.
    #[arg(long, value_delimiter = ',', default_value = "fast,paper")]
    pub presets: Vec<String>,
    /// Points of the scan the `paper` preset cleans (it costs ~4 GFLOP per patch).
    #[arg(long, default_value_t = 2000)]
    pub paper_points: usize,
    /// Denoising passes: `auto` or a count for every point.
    #[arg(long, default_value = "auto")]
    pub iterations: String,
    /// Worker threads.
    #[arg(long)]
    pub threads: Option<usize>,
    /// Memory budget, bytes.
    #[arg(long, default_value_t = 2 << 30)]
    pub memory_limit: u64,
    /// Scratch directory for the generated scans (default: the system temp dir); they are deleted at the end.
    #[arg(long)]
    pub scratch: Option<PathBuf>,
    /// Keep the generated scans in this directory (`scan-N.las`), reusing any already there, e.g. to time
    /// `pointclean clean` on them alone under `/usr/bin/time -v`.
    #[arg(long, conflicts_with = "scratch")]
    pub scans: Option<PathBuf>,
    /// Only write the scans into `--scans`; clean nothing.
    #[arg(long, requires = "scans")]
    pub generate_only: bool,
    /// Clean these clouds (any format `clean` reads) instead of generated scans, e.g. a shape sampled to 1M points
    /// at 1 % noise where every point is denoised (`fast` only).
    #[arg(long, num_args = 1.., conflicts_with_all = ["scans", "generate_only"])]
    pub inputs: Vec<PathBuf>,
    /// Write the results as JSON here.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// The airborne path, as `clean --airborne` takes it (`off`: the networks on every point).
    #[arg(long, value_enum, default_value_t = crate::clean::AirborneArg::Auto)]
    pub airborne: crate::clean::AirborneArg,
}

#[derive(Debug, Serialize)]
struct Row {
    preset: String,
    points: u64,
    seconds: f64,
    points_per_second: f64,
    peak_rss_bytes: Option<u64>,
    /// The outlier and denoiser stages' matmul GFLOP/s over the machine (their patches' FLOPs over their
    /// seconds, summed over workers and divided by them); `None` where a stage ran no patch.
    network_gflops: [Option<f64>; 2],
    /// The best of [`gemm_gflops`] on the engine's layer shapes at the run's threads: the ceiling.
    gemm_gflops: f64,
    report: Report,
}

/// The best GFLOP/s gemm reaches on the engine's layer shapes over `threads` threads.
fn gemm_ceiling(threads: usize) -> f64 {
    [(32, 64), (64, 128), (128, 128)]
        .into_iter()
        .map(|(k, n)| gemm_gflops(k, n, threads, 50))
        .fold(0.0, f64::max)
}

/// A stage's GFLOP/s: `patches` of `flops` each in `seconds` summed over `workers` workers.
fn stage_gflops(patches: usize, flops: f64, seconds: f64, workers: usize) -> Option<f64> {
    (patches > 0 && seconds > 0.0).then(|| patches as f64 * flops / (seconds / workers.max(1) as f64) / 1e9)
}

/// The share of a network's rows that held points (the rest padding), as a suffix.
fn fill_cell(rows: usize, of: usize) -> String {
    if of == 0 {
        return String::new();
    }
    format!(" ({:.0} % filled)", 100.0 * rows as f64 / of as f64)
}

fn gflops_cell(g: Option<f64>, ceiling: f64) -> String {
    g.map_or("–".into(), |g| format!("{g:.0} ({:.0} %)", 100.0 * g / ceiling))
}

/// What a preset cleans: a generated scan of this many points, or a given cloud.
enum Input {
    Size(usize),
    File(PathBuf),
}

fn untrained(stage: Stage) -> Result<Network> {
    Ok(Network::untrained(&Config::paper(stage, Head::Center), 1)?)
}

fn scan(dir: &Path, n: usize) -> Result<PathBuf> {
    let path = dir.join(format!("scan-{n}.las"));
    if !path.exists() {
        // Streamed: a 20M-point scan never sits in memory before it is cleaned.
        let part = dir.join(format!("scan-{n}.partial.las"));
        synthetic::try_write_points(&part, synthetic::noisy_scan_iter(n, 2026, 0.02))
            .with_context(|| format!("{}: writing the generated scan", part.display()))?;
        std::fs::rename(&part, &path)
            .with_context(|| format!("{}: renaming the generated scan into place", part.display()))?;
    }
    Ok(path)
}

pub fn run(o: &ThroughputOptions) -> Result<()> {
    let parent = o.scratch.clone().unwrap_or_else(std::env::temp_dir);
    let dir = tempfile::Builder::new()
        .prefix("pointclean-throughput-")
        .tempdir_in(&parent)
        .with_context(|| format!("{}", parent.display()))?;
    let scans = match &o.scans {
        Some(d) => {
            std::fs::create_dir_all(d).with_context(|| format!("{}", d.display()))?;
            d.clone()
        }
        None => dir.path().to_path_buf(),
    };
    if o.generate_only {
        for &n in &o.sizes {
            eprintln!("pointclean: bench throughput: writing {}", scan(&scans, n)?.display());
        }
        return Ok(());
    }
    let mut rows = Vec::new();
    let threads = o
        .threads
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    let ceiling = gemm_ceiling(threads);
    println!("gemm on the engine's layer shapes, threads {threads}: {ceiling:.1} GFLOP/s (the ceiling of the GFLOP/s columns)\n");
    println!("| preset | points | seconds | points/s | peak RSS (MiB) | outlier / denoise patches (denoiser rows holding points) | outlier / denoise net GFLOP/s (of gemm) | clean-stage split (patches / outlier net / denoise net / neighbours, worker s) |");
    println!("|---|---:|---:|---:|---:|---:|---:|---|");
    for preset in &o.presets {
        let (outliers, denoise, inputs) = match preset.as_str() {
            "fast" => (
                models::default_network(Stage::Outliers)?,
                models::default_network(Stage::Denoise)?,
                if o.inputs.is_empty() {
                    o.sizes.iter().map(|&n| Input::Size(n)).collect()
                } else {
                    o.inputs.iter().cloned().map(Input::File).collect()
                },
            ),
            "paper" if !o.inputs.is_empty() => anyhow::bail!("--inputs: the paper preset runs on generated scans only"),
            "paper" => (
                untrained(Stage::Outliers)?,
                untrained(Stage::Denoise)?,
                vec![Input::Size(o.paper_points)],
            ),
            p => anyhow::bail!("unknown preset {p} (fast, paper)"),
        };
        let nets = Networks {
            outliers: Some(&outliers),
            denoise: Some(&denoise),
        };
        for (k, source) in inputs.into_iter().enumerate() {
            let input = match source {
                Input::Size(n) => {
                    eprintln!("pointclean: bench throughput: generating and cleaning {n} points ({preset})");
                    scan(&scans, n)?
                }
                Input::File(path) => {
                    eprintln!("pointclean: bench throughput: cleaning {} ({preset})", path.display());
                    path
                }
            };
            let ext = input.extension().and_then(|e| e.to_str()).unwrap_or("las");
            let output = dir.path().join(format!("out-{preset}-{k}.{ext}"));
            let mut settings = Settings::new(0.0);
            crate::clean::set_iterations(&mut settings, &o.iterations, 1.0)?;
            // The outlier pass's FLOPs are those of the reading it runs.
            let outlier_flops = settings.outlier_reading(&outliers).flops_per_patch();
            let options = CleanOptions {
                settings,
                memory_limit: o.memory_limit,
                airborne: o.airborne.mode(),
                threads,
                ..CleanOptions::default()
            };
            let report = clean_file(&input, &output, &nets, &options, &|_| {})?;
            std::fs::remove_file(&output).ok();
            let s = &report.seconds;
            let gflops = [
                stage_gflops(report.outlier_patches, outlier_flops, s.outlier_network, report.workers),
                stage_gflops(
                    report.denoise_patches,
                    denoise.flops_per_patch(),
                    s.denoise_network,
                    report.workers,
                ),
            ];
            println!(
                "| {preset} | {} | {:.1} | {:.0} | {} | {} / {}{} | {} / {} | {:.1} / {:.1} / {:.1} / {:.1} |",
                report.points_in,
                s.total,
                report.points_per_second,
                report
                    .peak_rss_bytes
                    .map_or("–".into(), |b| format!("{:.0}", b as f64 / (1 << 20) as f64)),
                report.outlier_patches,
                report.denoise_patches,
                fill_cell(report.denoise_rows, report.denoise_patches * denoise.config().points),
                gflops_cell(gflops[0], ceiling),
                gflops_cell(gflops[1], ceiling),
                s.patches,
                s.outlier_network,
                s.denoise_network,
                s.neighbours
            );
            rows.push(Row {
                preset: preset.clone(),
                points: report.points_in,
                seconds: s.total,
                points_per_second: report.points_per_second,
                peak_rss_bytes: report.peak_rss_bytes,
                network_gflops: gflops,
                gemm_gflops: ceiling,
                report,
            });
        }
    }
    println!("\nPeak RSS is the process's high-water mark so far (sizes run in increasing order).");
    if let Some(p) = &o.json {
        std::fs::write(p, serde_json::to_string_pretty(&rows)? + "\n").with_context(|| format!("{}", p.display()))?;
    }
    Ok(())
}
