//! Reading: one [`PointSource`] interface over every format, opened by [`crate::open`].

use std::path::PathBuf;

use crate::chunk::PointChunk;
use crate::error::Result;
use crate::format::Format;
use crate::ply::header::PlyHeader;
use crate::schema::Schema;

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
