//! Reading: one [`PointSource`] interface over every format, opened by [`open`].

use std::borrow::Cow;
use std::fs::File;
use std::io::{BufRead, BufReader, Read};
use std::path::{Path, PathBuf};

use crate::chunk::{Attributes, PointChunk};
use crate::error::{Error, Result};
use crate::format::Format;
use crate::las::LasSource;
use crate::ply::{PlyHeader, PlySource};
use crate::schema::Schema;
use crate::xyz::XyzSource;

/// Points per chunk when the caller does not say.
pub const DEFAULT_CHUNK_POINTS: usize = 1 << 20;

/// What a source knows before its first point: format, count, schema and the format's own header.
#[derive(Debug, Clone)]
pub struct SourceInfo {
    /// The file (`-` for stdin).
    pub path: PathBuf,
    /// Its format.
    pub format: Format,
    /// Number of points, where the header says (LAS, PLY); `None` for text.
    pub point_count: Option<u64>,
    /// Coordinate type and other attributes.
    pub schema: Schema,
    /// The full LAS header (VLRs, EVLRs, scale/offset...) of a LAS/LAZ source.
    pub las_header: Option<las::Header>,
    /// The PLY header (encoding, elements, comments) of a PLY source.
    pub ply: Option<PlyHeader>,
}

/// A reader that yields a file's points in order, in chunks, each point with its original index.
pub trait PointSource {
    /// Format, count, schema, header.
    fn info(&self) -> &SourceInfo;

    /// Replaces `chunk`'s content with the next at most `max_points` points (reusing its buffers) and returns how
    /// many were read; 0 at the end.
    fn read_chunk(&mut self, max_points: usize, chunk: &mut PointChunk) -> Result<usize>;
}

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

/// A chunk's attributes as one column per `info.schema` dimension (decoding LAS records when needed).
pub fn columns<'a>(info: &SourceInfo, chunk: &'a PointChunk) -> Result<Cow<'a, [Vec<f64>]>> {
    match &chunk.attributes {
        Attributes::Columns(c) => Ok(Cow::Borrowed(c)),
        Attributes::Las(data) => {
            let header = info.las_header.as_ref().ok_or_else(|| {
                Error::unsupported(&info.path, "LAS records in a chunk from a source without a LAS header")
            })?;
            let extra = crate::las::extra_dims(header);
            Ok(Cow::Owned(crate::las::records_to_columns(&info.path, data, &extra)?))
        }
        Attributes::None => Ok(Cow::Owned(vec![vec![0.0; chunk.len()]; info.schema.dims.len()])),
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
