//! Writing: one [`PointSink`] interface over every format, created by [`crate::create`].

use crate::chunk::PointChunk;
use crate::error::Result;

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
