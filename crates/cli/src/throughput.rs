//! `pointclean bench throughput`: points/s and memory of `clean` per preset on generated scans of given sizes.
//!
//! Each size is a synthetic airborne scan (`tools/synthetic.rs`: rolling ground, a building, 5 cm noise, 2 %
//! outliers 3–30 m off the surface; classified ground and building) written as LAS in a scratch directory and
//! cleaned end to end with each preset: by default on the airborne path (a classified tile), with `--airborne
//! off` as an object scan (outlier network + `--iterations` passes). `fast` is the shipped default model; `paper` is the reference
//! architecture with untrained weights (speed does not depend on the weights), run on `--paper-points` only.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use clap::Args;
use pointclean_model::{Config, Head, Stage};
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
    report: Report,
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
    println!("| preset | points | seconds | points/s | peak RSS (MiB) | outlier / denoise patches | clean-stage split (patches / outlier net / denoise net / neighbours, worker s) |");
    println!("|---|---:|---:|---:|---:|---:|---|");
    for preset in &o.presets {
        let (outliers, denoise, sizes) = match preset.as_str() {
            "fast" => (
                models::default_network(Stage::Outliers)?,
                models::default_network(Stage::Denoise)?,
                o.sizes.clone(),
            ),
            "paper" => (
                untrained(Stage::Outliers)?,
                untrained(Stage::Denoise)?,
                vec![o.paper_points],
            ),
            p => anyhow::bail!("unknown preset {p} (fast, paper)"),
        };
        let nets = Networks {
            outliers: Some(&outliers),
            denoise: Some(&denoise),
        };
        for n in sizes {
            eprintln!("pointclean: bench throughput: generating and cleaning {n} points ({preset})");
            let input = scan(&scans, n)?;
            let output = dir.path().join(format!("out-{preset}-{n}.las"));
            let mut settings = Settings::new(0.0);
            crate::clean::set_iterations(&mut settings, &o.iterations, 1.0)?;
            let options = CleanOptions {
                settings,
                memory_limit: o.memory_limit,
                airborne: o.airborne.mode(),
                threads: o
                    .threads
                    .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get())),
                ..CleanOptions::default()
            };
            let report = clean_file(&input, &output, &nets, &options, &|_| {})?;
            std::fs::remove_file(&output).ok();
            let s = &report.seconds;
            println!(
                "| {preset} | {} | {:.1} | {:.0} | {} | {} / {} | {:.1} / {:.1} / {:.1} / {:.1} |",
                report.points_in,
                s.total,
                report.points_per_second,
                report
                    .peak_rss_bytes
                    .map_or("–".into(), |b| format!("{:.0}", b as f64 / (1 << 20) as f64)),
                report.outlier_patches,
                report.denoise_patches,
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
