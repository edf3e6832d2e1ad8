//! Writing: one [`PointSink`] interface over every format, created by [`create`].

use std::path::Path;

use crate::chunk::PointChunk;
use crate::error::{Error, Result};
use crate::format::Format;
use crate::las::{LasSink, LasWriteOptions};
use crate::ply::{PlyEncoding, PlySink};
use crate::source::SourceInfo;
use crate::xyz::XyzSink;

/// A writer that takes chunks in order and produces the file only when [`finish`](PointSink::finish) succeeds.
///
/// Files are written to a temporary beside the target and renamed at the end, so an error or a crash never leaves
/// a partial output; dropping a sink without finishing it discards what it wrote.
pub trait PointSink: Send {
    /// Appends a chunk read from the source this sink was created for.
    fn write_chunk(&mut self, chunk: &PointChunk) -> Result<()>;

    /// Completes the file (counts, bounds) and moves it into place; returns the number of points written.
    fn finish(self: Box<Self>) -> Result<u64>;
}

/// How to write.
#[derive(Debug, Clone, Default)]
pub struct SinkOptions {
    /// The format; default: from the extension.
    pub format: Option<Format>,
    /// Encoding of PLY output.
    pub ply_encoding: PlyEncoding,
    /// Scale and offset of LAS output from non-LAS sources.
    pub las: LasWriteOptions,
}

/// Creates a sink at `path` (`-` for stdout where the format allows) for points read from `source`: every
/// attribute of the source that the target format can hold is written.
pub fn create(path: &Path, source: &SourceInfo, options: &SinkOptions) -> Result<Box<dyn PointSink>> {
    let format = match options.format.or_else(|| Format::from_extension(path)) {
        Some(f) => f,
        None => {
            return Err(Error::UnknownFormat {
                path: path.to_path_buf(),
                reason: "the output's extension names no format (las, laz, ply, xyz, csv); pass one".into(),
            })
        }
    };
    Ok(match format {
        Format::Las => Box::new(LasSink::create(path, source, false, options.las.clone())?),
        Format::Laz => Box::new(LasSink::create(path, source, true, options.las.clone())?),
        Format::Ply => Box::new(PlySink::create(path, source, options.ply_encoding)?),
        Format::Xyz => Box::new(XyzSink::create(path, source, false)?),
        Format::Csv => Box::new(XyzSink::create(path, source, true)?),
    })
}
