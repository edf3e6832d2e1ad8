//! The results spill: each tile's core results, sorted by original index, in zstd blocks; a k-way merge streams
//! them back in input order for the writer, holding one block per tile.
//!
//! File: blocks of `[u32 records][u32 compressed bytes][zstd(records × (u64 index, f64 x, y, z, f32 score,
//! u32 flags, f32 passes))]`, little-endian.

use std::cmp::Reverse;
use std::collections::BinaryHeap;
use std::fs::File;
use std::io::{BufReader, BufWriter, Read, Write};
use std::path::{Path, PathBuf};

use crate::error::{Error, Result};

const RECORD: usize = 44;

/// How a results directory's name starts: then the owning process's id, `-` and a random part.
pub(crate) const RESULTS_PREFIX: &str = "pointclean-results-";
const BLOCK_RECORDS: usize = 4096;

/// One point's result.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct PointResult {
    pub index: u64,
    pub xyz: [f64; 3],
    pub score: f32,
    pub outlier: bool,
    pub passes: f32,
}

/// Where the tiles' results wait for the merge.
pub(crate) struct ResultStore {
    dir: tempfile::TempDir,
}

fn scratch(path: &Path, source: std::io::Error) -> Error {
    Error::Scratch {
        path: path.to_path_buf(),
        source,
    }
}

impl ResultStore {
    pub fn new(parent: &Path) -> Result<ResultStore> {
        let dir = tempfile::Builder::new()
            .prefix(&format!("{RESULTS_PREFIX}{}-", std::process::id()))
            .tempdir_in(parent)
            .map_err(|e| scratch(parent, e))?;
        Ok(ResultStore { dir })
    }

    fn path(&self, tile: usize) -> PathBuf {
        self.dir.path().join(format!("results-{tile:08}.zst"))
    }

    /// Writes tile `tile`'s results (any order); returns the bytes written.
    pub fn write(&self, tile: usize, results: &mut [PointResult]) -> Result<u64> {
        results.sort_unstable_by_key(|r| r.index);
        let path = self.path(tile);
        let file = File::create(&path).map_err(|e| scratch(&path, e))?;
        let mut w = BufWriter::new(file);
        let mut written = 0u64;
        for block in results.chunks(BLOCK_RECORDS) {
            written += write_block(&mut w, &path, block)?;
        }
        w.flush().map_err(|e| scratch(&path, e))?;
        Ok(written)
    }

    /// Streams the results of `tiles` merged by original index.
    pub fn merge(&self, tiles: &[usize]) -> Result<Merge> {
        let paths: Vec<PathBuf> = tiles.iter().map(|&t| self.path(t)).collect();
        Merge::open(&paths)
    }
}

/// One block: `[u32 records][u32 compressed bytes][zstd(records)]`; the bytes written.
fn write_block(w: &mut impl Write, path: &Path, block: &[PointResult]) -> Result<u64> {
    let mut raw = Vec::with_capacity(block.len() * RECORD);
    for r in block {
        raw.extend_from_slice(&r.index.to_le_bytes());
        for v in r.xyz {
            raw.extend_from_slice(&v.to_le_bytes());
        }
        raw.extend_from_slice(&r.score.to_le_bytes());
        raw.extend_from_slice(&(r.outlier as u32).to_le_bytes());
        raw.extend_from_slice(&r.passes.to_le_bytes());
    }
    let z = zstd::bulk::compress(&raw, 1).map_err(|e| scratch(path, e))?;
    w.write_all(&(block.len() as u32).to_le_bytes())
        .and_then(|_| w.write_all(&(z.len() as u32).to_le_bytes()))
        .and_then(|_| w.write_all(&z))
        .map_err(|e| scratch(path, e))?;
    Ok(8 + z.len() as u64)
}

/// Writes what is left of `merge` to `target` in the results format (a part of a file cleaned by one job, see
/// [`crate::catalogue`]): complete or not at all. Returns the results written.
pub(crate) fn write_merged(merge: &mut Merge, target: &Path) -> Result<u64> {
    let out = pointclean_io::Output::create(target)?;
    let mut w = BufWriter::new(out.file()?);
    let (mut block, mut count) = (Vec::with_capacity(BLOCK_RECORDS), 0u64);
    while let Some(r) = merge.next_result()? {
        block.push(r);
        if block.len() == BLOCK_RECORDS {
            write_block(&mut w, target, &block)?;
            count += block.len() as u64;
            block.clear();
        }
    }
    if !block.is_empty() {
        write_block(&mut w, target, &block)?;
        count += block.len() as u64;
    }
    w.flush().map_err(|e| scratch(target, e))?;
    drop(w);
    out.commit()?;
    Ok(count)
}

struct Stream {
    path: PathBuf,
    file: BufReader<File>,
    block: Vec<PointResult>,
    pos: usize,
}

impl Stream {
    /// Reads the next block; false at the end.
    fn fill(&mut self) -> Result<bool> {
        let mut head = [0u8; 8];
        match self.file.read_exact(&mut head) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::UnexpectedEof => return Ok(false),
            Err(e) => return Err(scratch(&self.path, e)),
        }
        let records = u32::from_le_bytes(head[..4].try_into().expect("4 bytes")) as usize;
        let len = u32::from_le_bytes(head[4..].try_into().expect("4 bytes")) as usize;
        let mut z = vec![0u8; len];
        self.file.read_exact(&mut z).map_err(|e| scratch(&self.path, e))?;
        let raw = zstd::bulk::decompress(&z, records * RECORD).map_err(|e| scratch(&self.path, e))?;
        if raw.len() != records * RECORD {
            return Err(Error::Internal(format!("{}: short block", self.path.display())));
        }
        self.block.clear();
        self.pos = 0;
        for r in raw.chunks_exact(RECORD) {
            let f = |o: usize| f64::from_le_bytes(r[o..o + 8].try_into().expect("8 bytes"));
            self.block.push(PointResult {
                index: u64::from_le_bytes(r[..8].try_into().expect("8 bytes")),
                xyz: [f(8), f(16), f(24)],
                score: f32::from_le_bytes(r[32..36].try_into().expect("4 bytes")),
                outlier: r[36] & 1 != 0,
                passes: f32::from_le_bytes(r[40..44].try_into().expect("4 bytes")),
            });
        }
        Ok(!self.block.is_empty())
    }
}

/// Results in increasing original index.
pub(crate) struct Merge {
    streams: Vec<Stream>,
    heap: BinaryHeap<Reverse<(u64, usize)>>,
}

impl Merge {
    /// The results of the files at `paths` (each sorted by original index) merged by original index.
    pub fn open(paths: &[PathBuf]) -> Result<Merge> {
        let mut streams = Vec::with_capacity(paths.len());
        let mut heap = BinaryHeap::with_capacity(paths.len());
        for path in paths {
            let file = File::open(path).map_err(|e| scratch(path, e))?;
            let mut s = Stream {
                path: path.clone(),
                file: BufReader::with_capacity(64 << 10, file),
                block: Vec::new(),
                pos: 0,
            };
            if s.fill()? {
                heap.push(Reverse((s.block[0].index, streams.len())));
            }
            streams.push(s);
        }
        Ok(Merge { streams, heap })
    }

    /// The next result's original index.
    pub fn peek(&self) -> Option<u64> {
        self.heap.peek().map(|Reverse((i, _))| *i)
    }

    /// The next result.
    pub fn next_result(&mut self) -> Result<Option<PointResult>> {
        let Some(Reverse((_, s))) = self.heap.pop() else {
            return Ok(None);
        };
        let stream = &mut self.streams[s];
        let r = stream.block[stream.pos];
        stream.pos += 1;
        if stream.pos == stream.block.len() && !stream.fill()? {
            return Ok(Some(r));
        }
        self.heap.push(Reverse((stream.block[stream.pos].index, s)));
        Ok(Some(r))
    }
}
