//! `pointclean`: the command line. Parses flags into validated options, calls the library crates, and reports
//! any error as one line (`pointclean: FILE: where: cause`) with a non-zero exit status.

/// `println!` that ends the process quietly when stdout is closed early (`pointclean info f.las | head`), as a
/// pipeline tool should, instead of panicking.
macro_rules! println {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        if let Err(e) = writeln!(std::io::stdout(), $($arg)*) {
            if e.kind() == std::io::ErrorKind::BrokenPipe {
                std::process::exit(0);
            }
            eprintln!("pointclean: <stdout>: {e}");
            std::process::exit(1);
        }
    }};
}

mod airborne;
mod catalogue;
mod clean;
mod convert;
mod evaluate;
mod info;
mod passes;
mod progress;
mod throughput;
mod training;

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand, ValueEnum};

#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// Clean large 3D scans: outlier removal and denoising with learned networks (PointCleanNet).
#[derive(Parser, Debug)]
#[command(name = "pointclean", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Describe point-cloud files: format, version, counts, bounds, scale/offset, CRS, attributes, classes.
    Info {
        /// Files to describe (LAS, LAZ, PLY, XYZ, CSV; `-` for stdin).
        #[arg(required = true)]
        files: Vec<PathBuf>,
        /// Machine-readable JSON (one array of objects) instead of text.
        #[arg(long)]
        json: bool,
    },
    /// Clean a cloud: outliers classified or removed, noise removed by the networks, every other attribute kept.
    Clean(Box<clean::CleanArgs>),
    /// Plan a catalogue as independent jobs for an engine (GNU parallel, Slurm, Kubernetes), or show their state.
    Plan(Box<catalogue::PlanArgs>),
    /// Convert between formats, keeping every attribute the target can hold (LAS↔LAS/LAZ is lossless).
    Convert {
        /// Input file (`-` for stdin: PLY or XYZ).
        input: PathBuf,
        /// Output file; the format comes from its extension or --format (`-` for stdout: PLY or XYZ).
        output: PathBuf,
        /// Output format, overriding the extension.
        #[arg(long, value_enum)]
        format: Option<FormatArg>,
        /// Encoding of PLY output.
        #[arg(long, value_enum, default_value_t = PlyEncodingArg::Binary)]
        ply_encoding: PlyEncodingArg,
        /// Coordinate scale of LAS output from a non-LAS input (default: ~1e-7 of the extent, a power of ten).
        #[arg(long)]
        scale: Option<f64>,
        /// Points per chunk.
        #[arg(long, default_value_t = pointclean_io::DEFAULT_CHUNK_POINTS)]
        chunk_points: usize,
    },
    /// Make a test cloud: PointCleanNet noise and outliers (with labels), directional noise, mesh sampling.
    Corrupt {
        /// Clean point cloud, or a mesh (OBJ, OFF, STL; PLY with --sample) to sample.
        input: PathBuf,
        /// Output cloud; outliers are labelled (LAS class 7, or an `outlier` PLY/XYZ attribute).
        #[arg(short, long)]
        output: PathBuf,
        /// Gaussian noise level, a fraction of the bbox diagonal (per-axis σ = level·diag/√3), e.g. 0.01.
        #[arg(long, default_value_t = 0.0)]
        noise: f64,
        /// Fraction of points replaced by outliers, e.g. 0.3.
        #[arg(long, default_value_t = 0.0)]
        outliers: f64,
        /// Outlier placement.
        #[arg(long, value_enum, default_value_t = OutlierKindArg::Gaussian)]
        outlier_kind: OutlierKindArg,
        /// Directional noise: the scanning direction `DX,DY,DZ`, with --along and --across.
        #[arg(long, value_delimiter = ',', num_args = 3)]
        direction: Option<Vec<f64>>,
        /// σ along the direction, a fraction of the diagonal.
        #[arg(long, default_value_t = 0.0)]
        along: f64,
        /// σ across the direction, a fraction of the diagonal.
        #[arg(long, default_value_t = 0.0)]
        across: f64,
        /// Scale to a unit bounding-box diagonal first.
        #[arg(long)]
        normalise: bool,
        /// Points to sample from a mesh (default 100000).
        #[arg(long)]
        sample: Option<usize>,
        /// Also write the labels as a text file, one 0/1 per point.
        #[arg(long)]
        labels: Option<PathBuf>,
        /// LAS/LAZ output: the class outliers get (every other point is 1). `1` leaves the labels to --labels
        /// alone, so that a class 7 in `clean`'s output is its own verdict, not the input's kept.
        #[arg(long, default_value_t = 7)]
        outlier_class: u8,
        /// Seed: the same seed gives the same file.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Airborne noise instead, into a real LAS/LAZ tile: this fraction of its points planted (half 1–40 m
        /// under the local ground, half 5–150 m over the local top, a third in clusters of 2–4), as single
        /// returns of the tile's unclassified class; every real record is kept; --labels marks the planted ones.
        #[arg(long)]
        als: Option<f64>,
        /// With --als: metres per file unit [default: the CRS's, else 1].
        #[arg(long)]
        metres_per_unit: Option<f64>,
    },
    /// Compare a cleaned cloud with its clean reference: Chamfer, RMSD, point-to-mesh, outlier precision/recall/F1/F2.
    Eval(evaluate::EvalOptions),
    /// Train one network (outliers or denoising) from a JSON configuration; see docs/TRAINING.md.
    Train {
        /// The configuration file.
        config: PathBuf,
        /// Continue from the checkpoint in the output directory.
        #[arg(long)]
        resume: bool,
        /// Output directory, overriding the configuration's `out`.
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Benchmarks.
    Bench {
        #[command(subcommand)]
        what: BenchCommand,
    },
}

#[derive(Subcommand, Debug)]
enum BenchCommand {
    /// The paper's protocol: every method and setting on the test shapes; CSV, Markdown and SVG plots.
    Quality(evaluate::BenchOptions),
    /// Points/s and peak memory of `clean` per preset on generated scans (100k, 1M, 5M points by default).
    Throughput(throughput::ThroughputOptions),
    /// Chamfer after 0, 0.5, 1, … passes against the median noise estimate: the pass schedule's calibration.
    Passes(passes::PassesOptions),
    /// Airborne tiles: noise classed, points moved and canopy change on clean tiles, recall and false positives on
    /// planted copies beside the classic filters, ground denoising; Markdown, CSV and pictures.
    Als(airborne::BenchAlsOptions),
}

#[derive(Clone, Copy, Debug, ValueEnum)]
enum OutlierKindArg {
    Gaussian,
    Uniform,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
enum FormatArg {
    Las,
    Laz,
    Ply,
    Xyz,
    Csv,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
enum PlyEncodingArg {
    Ascii,
    Binary,
    BinaryBe,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Info { files, json } => info::run(&files, json),
        Command::Clean(args) => clean::run(&args),
        Command::Plan(args) => catalogue::plan(&args),
        Command::Convert {
            input,
            output,
            format,
            ply_encoding,
            scale,
            chunk_points,
        } => {
            let options = convert::Options {
                format: format.map(|f| match f {
                    FormatArg::Las => pointclean_io::Format::Las,
                    FormatArg::Laz => pointclean_io::Format::Laz,
                    FormatArg::Ply => pointclean_io::Format::Ply,
                    FormatArg::Xyz => pointclean_io::Format::Xyz,
                    FormatArg::Csv => pointclean_io::Format::Csv,
                }),
                ply_encoding: match ply_encoding {
                    PlyEncodingArg::Ascii => pointclean_io::ply::PlyEncoding::Ascii,
                    PlyEncodingArg::Binary => pointclean_io::ply::PlyEncoding::BinaryLittleEndian,
                    PlyEncodingArg::BinaryBe => pointclean_io::ply::PlyEncoding::BinaryBigEndian,
                },
                scale,
                chunk_points,
            };
            convert::run(&input, &output, &options)
        }
        Command::Corrupt {
            input,
            output,
            noise,
            outliers,
            outlier_kind,
            direction,
            along,
            across,
            normalise,
            sample,
            labels,
            outlier_class,
            seed,
            als,
            metres_per_unit,
        } => {
            if let Some(rate) = als {
                let model = pointclean_eval::als::AlsNoiseModel {
                    rate,
                    seed,
                    ..Default::default()
                };
                return finish(airborne::corrupt(
                    &input,
                    &output,
                    labels.as_deref(),
                    &model,
                    metres_per_unit,
                ));
            }
            let options = evaluate::CorruptOptions {
                noise,
                outliers,
                outlier_kind: match outlier_kind {
                    OutlierKindArg::Gaussian => pointclean_eval::corrupt::OutlierKind::Gaussian,
                    OutlierKindArg::Uniform => pointclean_eval::corrupt::OutlierKind::Uniform,
                },
                directional: direction.map(|d| ([d[0], d[1], d[2]], along, across)),
                normalise,
                sample,
                labels,
                outlier_class,
                seed,
            };
            evaluate::corrupt(&input, &output, &options)
        }
        Command::Eval(options) => evaluate::eval(&options),
        Command::Train { config, resume, out } => training::run(&config, resume, out),
        Command::Bench {
            what: BenchCommand::Quality(options),
        } => evaluate::bench_quality(&options),
        Command::Bench {
            what: BenchCommand::Throughput(options),
        } => throughput::run(&options),
        Command::Bench {
            what: BenchCommand::Passes(options),
        } => passes::run(&options),
        Command::Bench {
            what: BenchCommand::Als(options),
        } => airborne::bench(&options),
    };
    finish(result)
}

/// The exit status of a command's result; an error is printed as one line.
fn finish(result: anyhow::Result<()>) -> ExitCode {
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e)
            if e.chain().any(|c| {
                c.downcast_ref::<std::io::Error>()
                    .is_some_and(|io| io.kind() == std::io::ErrorKind::BrokenPipe)
            }) =>
        {
            // The reader of our stdout went away (`| head`): not an error of ours.
            ExitCode::SUCCESS
        }
        Err(e) => {
            // One line: the library errors already name the file and the place; add causes not yet said.
            eprintln!("pointclean: {}", pointclean_pipeline::one_line(e.as_ref()));
            ExitCode::FAILURE
        }
    }
}
