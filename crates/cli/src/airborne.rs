//! Airborne tiles on the command line: `corrupt --als` (real noise planted into a real clean tile, with labels) and
//! `bench als` (what the defaults do to a directory of tiles, beside the classic filters: Markdown, CSV, pictures).

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use pointclean_eval::als::{self, AlsNoiseModel};
use pointclean_eval::{baselines, metrics};
use pointclean_io::{edit, Attributes, PointChunk, SourceInfo};
use pointclean_model::Stage;
use pointclean_pipeline::{models, CleanOptions, Networks, Report, NOISE_CLASSES};
use pointclean_spatial::Coord;
use serde::Serialize;

/// A LAS/LAZ tile read whole: its description, its records, each point's class.
struct Tile {
    info: SourceInfo,
    chunk: PointChunk,
    class: Vec<u8>,
}

/// Reads the LAS/LAZ tile `path` whole, keeping its raw records.
fn read_tile(path: &Path) -> Result<Tile> {
    let mut source = pointclean_io::open(path)?;
    let info = source.info().clone();
    let mut chunk = PointChunk::default();
    let (mut index, mut xyz, mut bytes) = (Vec::new(), Vec::new(), Vec::new());
    let mut like = None;
    while source.read_chunk(pointclean_io::DEFAULT_CHUNK_POINTS, &mut chunk)? > 0 {
        let Attributes::Las(data) = &chunk.attributes else {
            bail!("{}: airborne noise is planted into LAS/LAZ tiles only", path.display());
        };
        bytes.extend_from_slice(data.raw_bytes());
        like = Some((*data.format(), *data.transforms()));
        index.extend_from_slice(&chunk.index);
        xyz.extend_from_slice(&chunk.xyz);
    }
    let Some((format, transforms)) = like else {
        bail!("{}: no points", path.display());
    };
    let data = las::PointDataBuilder::new()
        .with_format(format)
        .with_transforms(transforms)
        .build_from_bytes(bytes)
        .with_context(|| format!("{}", path.display()))?;
    let chunk = PointChunk {
        index,
        xyz,
        attributes: Attributes::Las(data),
    };
    let class = edit::classification(&info, &chunk).unwrap_or_else(|| vec![0; chunk.len()]);
    Ok(Tile { info, chunk, class })
}

fn metres_per_unit(info: &SourceInfo, given: Option<f64>) -> f64 {
    pointclean_io::crs::resolve_metres_per_unit(given, info.las_header.as_ref()).0
}

/// Writes `tile` with `planted` appended (records copied from their anchors, single returns of the tile's
/// unclassified class: 1 where it has class-1 points, else 0) to `output`, and returns the labels (true: planted).
fn write_planted(tile: &Tile, planted: &[als::Planted], output: &Path) -> Result<Vec<bool>> {
    let Attributes::Las(data) = &tile.chunk.attributes else {
        unreachable!("read_tile checked")
    };
    let rl = data.record_len();
    let extended = data.format().is_extended;
    let mut bytes = Vec::with_capacity(planted.len() * rl);
    for p in planted {
        let mut rec = data.raw_bytes()[p.anchor * rl..(p.anchor + 1) * rl].to_vec();
        // Return 1 of 1: noise is a pulse's only return.
        rec[14] = if extended {
            0x11
        } else {
            (rec[14] & 0b1100_0000) | 0b0000_1001
        };
        bytes.extend_from_slice(&rec);
    }
    let records = las::PointDataBuilder::new()
        .with_format(*data.format())
        .with_transforms(*data.transforms())
        .build_from_bytes(bytes)
        .context("planted records")?;
    let n = tile.chunk.len() as u64;
    let mut extra = PointChunk {
        index: (n..n + planted.len() as u64).collect(),
        xyz: planted.iter().map(|p| tile.chunk.xyz[p.anchor]).collect(),
        attributes: Attributes::Las(records),
    };
    let unclassified = if tile.class.contains(&1) { 1 } else { 0 };
    edit::set_xyz(
        &tile.info,
        &mut extra,
        &planted.iter().map(|p| p.xyz).collect::<Vec<_>>(),
    )?;
    let all: Vec<usize> = (0..planted.len()).collect();
    edit::classify(&tile.info, &mut extra, &all, unclassified, false)?;
    let mut info = tile.info.clone();
    info.point_count = Some(n + planted.len() as u64);
    let mut sink = pointclean_io::create(output, &info, &Default::default())?;
    sink.write_chunk(&tile.chunk)?;
    sink.write_chunk(&extra)?;
    sink.finish()?;
    let mut labels = vec![false; n as usize];
    labels.extend(std::iter::repeat_n(true, planted.len()));
    Ok(labels)
}

/// `corrupt --als`: `model.rate` of the points of the tile `input` planted as airborne noise into `output`, the
/// labels (one 0/1 per output point) to `labels` where given.
pub fn corrupt(
    input: &Path,
    output: &Path,
    labels: Option<&Path>,
    model: &AlsNoiseModel,
    units: Option<f64>,
) -> Result<()> {
    if pointclean_io::same_file(input, output) {
        bail!("{}: refusing to overwrite the input", output.display());
    }
    let tile = read_tile(input)?;
    let model = AlsNoiseModel {
        metres_per_unit: metres_per_unit(&tile.info, units),
        ..*model
    };
    let planted = als::plant(&tile.chunk.xyz, &model);
    let l = write_planted(&tile, &planted, output)?;
    if let Some(path) = labels {
        let text: String = l.iter().map(|&b| if b { "1\n" } else { "0\n" }).collect();
        std::fs::write(path, text).with_context(|| format!("{}: cannot write labels", path.display()))?;
    }
    let low = planted.iter().filter(|p| p.low).count();
    eprintln!(
        "pointclean: wrote {} points ({} planted: {low} low, {} high; {} m per unit) to {}",
        l.len(),
        planted.len(),
        planted.len() - low,
        model.metres_per_unit,
        output.display()
    );
    Ok(())
}

/// Options of `bench als`.
#[derive(clap::Args, Debug)]
pub struct BenchAlsOptions {
    /// Directories or files of LAS/LAZ tiles (clean: the noise they hold is counted, not scored).
    #[arg(required = true)]
    pub inputs: Vec<PathBuf>,
    /// Where the Markdown, CSV and pictures go.
    #[arg(long, default_value = "docs/bench")]
    pub out: PathBuf,
    /// Planted noise, a fraction of each tile's points (half low, half high).
    #[arg(long, default_value_t = 0.002)]
    pub rate: f64,
    /// Seed of the planted noise.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Threads.
    #[arg(long, default_value_t = 2)]
    pub threads: usize,
    /// Skip the classic filters' parameter sweeps (faster; their columns stay empty).
    #[arg(long)]
    pub skip_baselines: bool,
    /// The airborne noise tests (to compare settings).
    #[command(flatten)]
    pub als: crate::clean::AlsArgs,
}

/// One tile's row of the table.
#[derive(Debug, Clone, Serialize, Default)]
struct Row {
    file: String,
    points: usize,
    seconds: f64,
    points_per_second: f64,
    peak_rss_mib: f64,
    ground_noise_pct: f64,
    all_noise_pct: f64,
    non_ground_moved_pct: f64,
    chm_rms_m: f64,
    planted: usize,
    recall: f64,
    false_positive_pct: f64,
    f1: f64,
    sor_f1: Option<f64>,
    sor_setting: String,
    radius_f1: Option<f64>,
    radius_setting: String,
    ground_noisy_dz_cm: f64,
    ground_ours_dz_cm: f64,
    ground_best_jet_dz_cm: f64,
    ground_best_jet: String,
}

fn tiles(inputs: &[PathBuf]) -> Result<Vec<PathBuf>> {
    let mut files = Vec::new();
    for p in inputs {
        if p.is_dir() {
            let mut here: Vec<PathBuf> = std::fs::read_dir(p)
                .with_context(|| format!("{}", p.display()))?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|f| {
                    f.extension()
                        .and_then(|e| e.to_str())
                        .is_some_and(|e| e.eq_ignore_ascii_case("las") || e.eq_ignore_ascii_case("laz"))
                })
                .collect();
            here.sort();
            files.extend(here);
        } else {
            files.push(p.clone());
        }
    }
    if files.is_empty() {
        bail!("no LAS/LAZ file among the inputs");
    }
    Ok(files)
}

/// The defaults of `pointclean clean` on `input` → `output` with `networks` (`o.threads`, the noise tests of
/// `o`'s `--als-*` flags).
fn clean_defaults(input: &Path, output: &Path, o: &BenchAlsOptions, networks: &Networks) -> Result<Report> {
    let options = CleanOptions {
        threads: o.threads,
        als: o.als.noise()?,
        ..CleanOptions::default()
    };
    Ok(pointclean_pipeline::clean_file(
        input,
        output,
        networks,
        &options,
        &|_| {},
    )?)
}

fn noise(class: &[u8]) -> Vec<bool> {
    class.iter().map(|c| NOISE_CLASSES.contains(c)).collect()
}

/// The clean tile's figures: noise classed, points moved, canopy height model change.
fn clean_figures(tile: &Tile, out: &Tile, m: f64, row: &mut Row) {
    let (before, after) = (noise(&tile.class), noise(&out.class));
    let newly = |i: usize| after[i] && !before[i];
    let n = tile.chunk.len();
    let ground: Vec<usize> = (0..n).filter(|&i| tile.class[i] == 2).collect();
    let pct = |a: usize, b: usize| 100.0 * a as f64 / b.max(1) as f64;
    row.ground_noise_pct = pct(ground.iter().filter(|&&i| newly(i)).count(), ground.len());
    row.all_noise_pct = pct(
        (0..n).filter(|&i| newly(i)).count(),
        (0..n).filter(|&i| !before[i]).count(),
    );
    let others: Vec<usize> = (0..n)
        .filter(|&i| tile.class[i] != 2 && !before[i] && !after[i])
        .collect();
    let dist = |i: usize| f64::dist2(&tile.chunk.xyz[i], &out.chunk.xyz[i]).sqrt() * m;
    row.non_ground_moved_pct = pct(others.iter().filter(|&&i| dist(i) > 0.10).count(), others.len());
    let cell = 1.0 / m;
    let (chm_a, chm_b) = (
        als::canopy_heights(&tile.chunk.xyz, &before, cell),
        als::canopy_heights(&out.chunk.xyz, &after, cell),
    );
    row.chm_rms_m = als::canopy_change(&chm_a, &chm_b).0 * m;
}

/// The best F1 of a filter over `settings`, and the setting that gives it.
fn best_f1<S: std::fmt::Debug + Copy>(
    truth: &[bool],
    settings: &[S],
    run: impl Fn(S) -> Vec<bool>,
) -> (Option<f64>, String) {
    let mut best: Option<(f64, S)> = None;
    for &s in settings {
        let f1 = metrics::outlier_scores(truth, &run(s)).f1;
        if best.is_none_or(|(b, _)| f1 > b) {
            best = Some((f1, s));
        }
    }
    (best.map(|b| b.0), best.map_or(String::new(), |b| format!("{:?}", b.1)))
}

/// The planted copy's figures: ours, and the best SOR and radius filter settings.
fn planted_figures(planted: &Tile, cleaned: &Tile, truth: &[bool], m: f64, o: &BenchAlsOptions, row: &mut Row) {
    // Points the tile already classed noise are real noise, not planted: left out of the scores.
    let scored: Vec<usize> = (0..truth.len())
        .filter(|&i| !NOISE_CLASSES.contains(&planted.class[i]))
        .collect();
    let pick = |v: &[bool]| scored.iter().map(|&i| v[i]).collect::<Vec<bool>>();
    let flagged = pick(&noise(&cleaned.class));
    let truth = &pick(truth)[..];
    let s = metrics::outlier_scores(truth, &flagged);
    row.planted = truth.iter().filter(|&&t| t).count();
    row.recall = s.recall;
    row.f1 = s.f1;
    let real = truth.iter().filter(|&&t| !t).count();
    row.false_positive_pct = 100.0 * s.false_positives as f64 / real.max(1) as f64;
    if o.skip_baselines {
        return;
    }
    let xyz = &planted.chunk.xyz;
    let score = |flags: Vec<bool>| pick(&flags);
    let sor: Vec<(usize, f64)> = [8, 16, 32]
        .iter()
        .flat_map(|&k| [1.0, 2.0, 3.0, 5.0, 8.0].map(|s| (k, s)))
        .collect();
    (row.sor_f1, row.sor_setting) = best_f1(truth, &sor, |(k, s)| {
        score(baselines::statistical_outliers(xyz, k, s, o.threads))
    });
    let radius: Vec<(f64, usize)> = [1.0, 2.0, 4.0, 8.0]
        .iter()
        .flat_map(|&r| [1, 2, 4, 8].map(|n| (r, n)))
        .collect();
    (row.radius_f1, row.radius_setting) = best_f1(truth, &radius, |(r, n)| {
        score(baselines::radius_outliers(xyz, r / m, n, o.threads))
    });
}

/// Ground with 10 cm of Gaussian noise along z: mean |Δz| of the noisy copy, of the defaults' output and of
/// the best of our jets (24, 64, 128 neighbours) fitted to the ground points alone, in cm.
fn ground_figures(
    tile: &Tile,
    scratch: &Path,
    m: f64,
    o: &BenchAlsOptions,
    nets: &Networks,
    row: &mut Row,
) -> Result<()> {
    let ground: Vec<usize> = (0..tile.chunk.len()).filter(|&i| tile.class[i] == 2).collect();
    if ground.len() < 200 {
        return Ok(());
    }
    let mut normal = pointclean_eval::corrupt::Normal::new(o.seed ^ 0x6A0D);
    let mut noisy_xyz = tile.chunk.xyz.clone();
    for &i in &ground {
        noisy_xyz[i][2] += 0.10 / m * normal.sample();
    }
    let mut chunk = tile.chunk.clone();
    edit::set_xyz(&tile.info, &mut chunk, &noisy_xyz)?;
    let noisy = scratch.join("ground-noisy.laz");
    let mut sink = pointclean_io::create(&noisy, &tile.info, &Default::default())?;
    sink.write_chunk(&chunk)?;
    sink.finish()?;
    let out = scratch.join("ground-cleaned.laz");
    clean_defaults(&noisy, &out, o, nets)?;
    let cleaned = read_tile(&out)?;
    let dz = |xyz: &dyn Fn(usize) -> f64| {
        100.0
            * m
            * ground
                .iter()
                .map(|&i| (xyz(i) - tile.chunk.xyz[i][2]).abs())
                .sum::<f64>()
            / ground.len() as f64
    };
    row.ground_noisy_dz_cm = dz(&|i| chunk.xyz[i][2]);
    row.ground_ours_dz_cm = dz(&|i| cleaned.chunk.xyz[i][2]);
    let pts: Vec<[f64; 3]> = ground.iter().map(|&i| chunk.xyz[i]).collect();
    let mut best = (f64::INFINITY, 0);
    for k in [24, 64, 128] {
        // The smoothed ground back in tile order, so that `dz` reads it.
        let mut smoothed = chunk.xyz.clone();
        for (p, &i) in baselines::jet_smooth(&pts, k, o.threads).into_iter().zip(&ground) {
            smoothed[i] = p;
        }
        let e = dz(&|i| smoothed[i][2]);
        if e < best.0 {
            best = (e, k);
        }
    }
    row.ground_best_jet_dz_cm = best.0;
    row.ground_best_jet = format!("jet k{}", best.1);
    Ok(())
}

/// The top-view picture of the planted copy: before (planted points red) and after (flagged red, moved coloured).
fn picture(planted: &Tile, truth: &[bool], cleaned: &Tile, m: f64, path: &Path) -> Result<()> {
    let flagged = noise(&cleaned.class);
    let zero = vec![0.0; truth.len()];
    let moved: Vec<f64> = planted
        .chunk
        .xyz
        .iter()
        .zip(&cleaned.chunk.xyz)
        .map(|(a, b)| f64::dist2(a, b).sqrt())
        .collect();
    let panels = [
        als::TopPanel {
            xyz: &planted.chunk.xyz,
            flagged: truth,
            moved: &zero,
        },
        als::TopPanel {
            xyz: &cleaned.chunk.xyz,
            flagged: &flagged,
            moved: &moved,
        },
    ];
    als::top_view(&panels, 0.5 / m, path).with_context(|| format!("{}", path.display()))
}

fn bench_one(file: &Path, o: &BenchAlsOptions, nets: &Networks, scratch: &Path) -> Result<Row> {
    let name = file
        .file_name()
        .map_or(String::new(), |n| n.to_string_lossy().into_owned());
    eprintln!("pointclean: bench als: {name}");
    let tile = read_tile(file)?;
    let m = metres_per_unit(&tile.info, None);
    let mut row = Row {
        file: name.clone(),
        points: tile.chunk.len(),
        ..Row::default()
    };
    let out = scratch.join("cleaned.laz");
    let t = Instant::now();
    let report = clean_defaults(file, &out, o, nets)?;
    row.seconds = t.elapsed().as_secs_f64();
    row.points_per_second = report.points_per_second;
    row.peak_rss_mib = report.peak_rss_bytes.unwrap_or(0) as f64 / (1 << 20) as f64;
    clean_figures(&tile, &read_tile(&out)?, m, &mut row);
    let model = AlsNoiseModel {
        rate: o.rate,
        seed: o.seed,
        metres_per_unit: m,
        ..AlsNoiseModel::default()
    };
    let planted_path = scratch.join("planted.laz");
    let truth = write_planted(&tile, &als::plant(&tile.chunk.xyz, &model), &planted_path)?;
    let planted = read_tile(&planted_path)?;
    let out = scratch.join("planted-cleaned.laz");
    clean_defaults(&planted_path, &out, o, nets)?;
    let cleaned = read_tile(&out)?;
    planted_figures(&planted, &cleaned, &truth, m, o, &mut row);
    let stem = name.split('.').next().unwrap_or("tile");
    picture(
        &planted,
        &truth,
        &cleaned,
        m,
        &o.out.join("als").join(format!("{stem}.png")),
    )?;
    ground_figures(&tile, scratch, m, o, nets, &mut row)?;
    Ok(row)
}

/// `bench als`: the table for every tile of `o.inputs`, to `o.out/als.md`, `als.csv` and `als/*.png`.
pub fn bench(o: &BenchAlsOptions) -> Result<()> {
    let files = tiles(&o.inputs)?;
    std::fs::create_dir_all(o.out.join("als")).with_context(|| format!("{}", o.out.display()))?;
    let scratch = tempfile::tempdir().context("scratch directory")?;
    // The embedded networks, loaded once (an airborne tile reads neither, but a run names both stages).
    let outliers = models::network("default", Stage::Outliers)?;
    let denoise = models::network("default", Stage::Denoise)?;
    let nets = Networks {
        outliers: Some(&outliers),
        denoise: Some(&denoise),
    };
    let mut rows = Vec::new();
    for f in &files {
        rows.push(bench_one(f, o, &nets, scratch.path()).with_context(|| format!("{}", f.display()))?);
    }
    write_tables(&rows, o)?;
    for r in &rows {
        eprintln!("{}", serde_json::to_string(r).expect("row serialises"));
    }
    Ok(())
}

fn opt(v: Option<f64>) -> String {
    v.map_or("–".into(), |f| format!("{f:.3}"))
}

fn write_tables(rows: &[Row], o: &BenchAlsOptions) -> Result<()> {
    let mut csv = String::from(
        "file,points,seconds,points_per_second,peak_rss_mib,ground_noise_pct,all_noise_pct,non_ground_moved_pct,\
         chm_rms_m,planted,recall,false_positive_pct,f1,sor_f1,sor_setting,radius_f1,radius_setting,\
         ground_noisy_dz_cm,ground_ours_dz_cm,ground_best_jet_dz_cm,ground_best_jet\n",
    );
    let mut md = format!(
        "# Airborne tiles: the defaults of `pointclean clean`\n\n`pointclean bench als {} --rate {} --seed {} \
         --threads {}`. Clean tiles: what the defaults class as noise (of points not already 7/18), non-ground \
         points moved more than 10 cm, canopy height model (max z per 1 m cell, noise excluded) RMS change. \
         Planted copies ({} % of the points planted: half 1–40 m under the local ground, half 5–150 m over the \
         local top; a third in clusters of 2–4): recall, false positives as a share of the real points, F1, \
         beside the best F1 of the SOR (k, multiplier) and radius (radius m, minimum neighbours) filters over \
         their sweeps. Ground with 10 cm Gaussian noise along z: mean |Δz| from the original, in cm.\n\n\
         | file | points | points/s | ground → noise % | all → noise % | non-ground moved > 10 cm % | CHM RMS m \
         | planted | recall | FP % | F1 | best SOR F1 | best radius F1 | ground noisy cm | ours cm | best jet cm |\n\
         |---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n",
        o.inputs
            .iter()
            .map(|p| p.display().to_string())
            .collect::<Vec<_>>()
            .join(" "),
        o.rate,
        o.seed,
        o.threads,
        100.0 * o.rate
    );
    for r in rows {
        csv += &format!(
            "{},{},{:.3},{:.0},{:.0},{:.4},{:.4},{:.4},{:.4},{},{:.4},{:.4},{:.4},{},{},{},{},{:.3},{:.3},{:.3},{}\n",
            r.file,
            r.points,
            r.seconds,
            r.points_per_second,
            r.peak_rss_mib,
            r.ground_noise_pct,
            r.all_noise_pct,
            r.non_ground_moved_pct,
            r.chm_rms_m,
            r.planted,
            r.recall,
            r.false_positive_pct,
            r.f1,
            r.sor_f1.map_or(String::new(), |f| format!("{f:.4}")),
            r.sor_setting.replace(',', ";"),
            r.radius_f1.map_or(String::new(), |f| format!("{f:.4}")),
            r.radius_setting.replace(',', ";"),
            r.ground_noisy_dz_cm,
            r.ground_ours_dz_cm,
            r.ground_best_jet_dz_cm,
            r.ground_best_jet
        );
        md += &format!(
            "| {} | {} | {:.0} | {:.3} | {:.3} | {:.3} | {:.3} | {} | {:.3} | {:.4} | {:.3} | {} | {} | {:.2} | {:.2} | {:.2} |\n",
            r.file,
            r.points,
            r.points_per_second,
            r.ground_noise_pct,
            r.all_noise_pct,
            r.non_ground_moved_pct,
            r.chm_rms_m,
            r.planted,
            r.recall,
            r.false_positive_pct,
            r.f1,
            opt(r.sor_f1),
            opt(r.radius_f1),
            r.ground_noisy_dz_cm,
            r.ground_ours_dz_cm,
            r.ground_best_jet_dz_cm
        );
    }
    md += "\nPictures (`als/<tile>.png`): the planted copy from above, left with the planted points in red, right \
           after cleaning with the flagged points in red and moved points yellow → magenta up to 0.5 m.\n";
    std::fs::write(o.out.join("als.csv"), csv).context("als.csv")?;
    std::fs::write(o.out.join("als.md"), md).context("als.md")?;
    Ok(())
}
