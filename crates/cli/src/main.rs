//! `pointclean`: the command line. Parses flags into validated options, calls the library crates, and reports
//! any error as one line (`pointclean: FILE: where: cause`) with a non-zero exit status.

mod convert;
mod info;
mod progress;

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand, ValueEnum};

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
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            // One line: the library errors already name the file and the place; add causes not yet said.
            let mut msg = e.to_string();
            for cause in e.chain().skip(1) {
                let s = cause.to_string();
                if !msg.contains(&s) {
                    msg.push_str(": ");
                    msg.push_str(&s);
                }
            }
            eprintln!("pointclean: {}", msg.replace('\n', " "));
            ExitCode::FAILURE
        }
    }
}
