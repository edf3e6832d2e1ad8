//! `pointclean convert`: any supported format to any other, streamed chunk by chunk.

use std::path::Path;

use anyhow::{bail, Result};
use pointclean_io::{ply::PlyEncoding, Format, PointChunk, SinkOptions};

use crate::progress::Progress;

pub struct Options {
    pub format: Option<Format>,
    pub ply_encoding: PlyEncoding,
    pub scale: Option<f64>,
    pub chunk_points: usize,
}

pub fn run(input: &Path, output: &Path, options: &Options) -> Result<()> {
    if input != Path::new("-") && (input == output || pointclean_io::same_file(input, output)) {
        bail!("{}: refusing to overwrite the input", output.display());
    }
    if options.chunk_points == 0 {
        bail!("--chunk-points must be at least 1");
    }
    let mut source = pointclean_io::open(input)?;
    let info = source.info().clone();
    if let Some(ply) = &info.ply {
        for e in ply.dropped_elements() {
            eprintln!(
                "pointclean: {}: dropping element '{}' ({} rows): only vertices are converted",
                input.display(),
                e.name,
                e.count
            );
        }
    }
    let sink_options = SinkOptions {
        format: options.format,
        ply_encoding: options.ply_encoding,
        las: pointclean_io::las::LasWriteOptions {
            scale: options.scale,
            offset: None,
        },
    };
    let mut sink = pointclean_io::create(output, &info, &sink_options)?;
    let progress = Progress::new("converting", info.point_count);
    let mut chunk = PointChunk::default();
    while source.read_chunk(options.chunk_points, &mut chunk)? > 0 {
        sink.write_chunk(&chunk)?;
        progress.inc(chunk.len() as u64);
    }
    let written = sink.finish()?;
    let secs = progress.finish().as_secs_f64();
    if output != Path::new("-") {
        eprintln!(
            "pointclean: converted {written} points {} → {} in {secs:.2} s ({:.0} points/s)",
            input.display(),
            output.display(),
            written as f64 / secs.max(1e-9)
        );
    }
    Ok(())
}
