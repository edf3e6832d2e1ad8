//! Point-cloud and mesh files for pointclean: LAS/LAZ, PLY, XYZ/CSV in, the same out, in bounded memory.
//!
//! This crate owns the bytes on disk. It reads files as a stream of [`PointChunk`]s (at most N points each, every
//! point carrying its original index) through one [`PointSource`] interface, and writes them through one
//! [`PointSink`] interface that keeps every attribute the target format can hold. It does **not** know about
//! neighbourhoods, tiles or networks (that is `pointclean-spatial` and above), and it never reorders, drops or
//! invents a point.
//!
//! - [`open`] picks the reader by content (the `LASF` / `ply` signatures) and extension; `-` reads stdin.
//! - [`create`] picks the writer by extension or [`SinkOptions::format`]; output goes to a temporary file renamed
//!   on [`PointSink::finish`], so a failed run leaves no partial file.
//! - LAS/LAZ records travel as raw bytes ([`Attributes::Las`]): LAS→LAS and LAS↔LAZ are lossless.
//!   PLY and XYZ attributes travel as typed columns ([`Attributes::Columns`], [`Schema`]).
//! - [`Mesh`] reads OBJ, OFF, PLY faces and STL for training-data generation.
//! - Every failure is an [`Error`] naming the file and the line, byte or point where it happened.
//!
//! ```
//! use pointclean_io::{create, open, PointChunk, SinkOptions};
//! # fn main() -> pointclean_io::Result<()> {
//! let dir = tempfile::tempdir().unwrap();
//! let xyz = dir.path().join("tiny.xyz");
//! std::fs::write(&xyz, "# x y z intensity\n0 0 0 7\n1 0 0 8\n0 1 0.5 9\n").unwrap();
//!
//! let mut source = open(&xyz)?;
//! let ply = dir.path().join("tiny.ply");
//! let mut sink = create(&ply, source.info(), &SinkOptions::default())?;
//! let mut chunk = PointChunk::default();
//! while source.read_chunk(2, &mut chunk)? > 0 {
//!     sink.write_chunk(&chunk)?;
//! }
//! assert_eq!(sink.finish()?, 3);
//!
//! let (info, all) = pointclean_io::read_all(&ply)?;
//! assert_eq!(info.schema.dims[0].name, "intensity");
//! assert_eq!(all.xyz[2], [0.0, 1.0, 0.5]);
//! # Ok(()) }
//! ```
#![deny(missing_docs)]

mod chunk;
pub mod crs;
mod dispatch;
pub mod edit;
mod error;
mod format;
mod guard;
mod high_returns;
pub mod las;
pub mod memory;
pub mod mesh;
mod output;
pub mod ply;
mod schema;
mod sink;
mod source;
pub mod xyz;

pub use chunk::{Attributes, PointChunk};
pub use dispatch::{create, open, read_all, SinkOptions};
pub use error::{Error, Location, Result};
pub use format::Format;
pub use las::columns;
pub use mesh::{Mesh, MeshFormat};
pub use output::{owner_pid, process_alive, same_file, stale_partials, write_atomically, Output};
pub use schema::{Dimension, ScalarType, Schema};
pub use sink::PointSink;
pub use source::{PointSource, SourceInfo, DEFAULT_CHUNK_POINTS};
