//! Which format's reader or writer a path gets: [`open`] sniffs the content (then the extension), [`create`]
//! follows the extension or [`SinkOptions::format`]. The only module that knows every format.

use std::fs::File;
use std::io::{BufRead, BufReader, Read};
use std::path::Path;

use crate::chunk::{Attributes, PointChunk};
use crate::error::{Error, Result};
use crate::format::Format;
use crate::las::{columns, LasSink, LasSource, LasWriteOptions};
use crate::ply::{PlyEncoding, PlySink, PlySource};
use crate::sink::PointSink;
use crate::source::{PointSource, SourceInfo, DEFAULT_CHUNK_POINTS};
use crate::xyz::{XyzSink, XyzSource};

/// Opens any supported point cloud: `-` reads stdin (PLY or XYZ), otherwise the format is sniffed from the first
/// bytes and, where they are not conclusive, taken from the extension.
pub fn open(path: &Path) -> Result<Box<dyn PointSource>> {
    if path == Path::new("-") {
        let mut stdin = BufReader::with_capacity(1 << 20, std::io::stdin());
        let head = stdin.fill_buf().map_err(|e| Error::io(path, e))?.to_vec();
        let input: Box<dyn BufRead + Send> = Box::new(stdin);
        return match Format::detect(path, &head)? {
            Format::Ply => Ok(Box::new(PlySource::from_reader(path, input)?)),
            Format::Xyz | Format::Csv => Ok(Box::new(XyzSource::from_reader(path, input)?)),
            Format::Las | Format::Laz => Err(Error::unsupported(
                path,
                "LAS/LAZ cannot be read from stdin (the reader needs to seek)",
            )),
        };
    }
    let mut file = File::open(path).map_err(|e| Error::io(path, e))?;
    let mut head = Vec::with_capacity(512);
    file.by_ref()
        .take(512)
        .read_to_end(&mut head)
        .map_err(|e| Error::io(path, e))?;
    drop(file);
    match Format::detect(path, &head)? {
        Format::Las | Format::Laz => Ok(Box::new(LasSource::open(path)?)),
        Format::Ply => Ok(Box::new(PlySource::open(path)?)),
        Format::Xyz | Format::Csv => Ok(Box::new(XyzSource::open(path)?)),
    }
}

/// Reads every point of `path` (for tests and small files; streaming code uses [`open`] and chunks).
pub fn read_all(path: &Path) -> Result<(SourceInfo, PointChunk)> {
    let mut source = open(path)?;
    let info = source.info().clone();
    let mut all = PointChunk::default();
    let mut chunk = PointChunk::default();
    let mut cols: Vec<Vec<f64>> = vec![Vec::new(); info.schema.dims.len()];
    while source.read_chunk(DEFAULT_CHUNK_POINTS, &mut chunk)? > 0 {
        all.index.extend_from_slice(&chunk.index);
        all.xyz.extend_from_slice(&chunk.xyz);
        for (dst, src) in cols.iter_mut().zip(columns(&info, &chunk)?.iter()) {
            dst.extend_from_slice(src);
        }
    }
    all.attributes = Attributes::Columns(cols);
    Ok((info, all))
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
