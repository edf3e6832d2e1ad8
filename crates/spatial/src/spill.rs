//! Out-of-core binning: a first streaming pass writes every point (original index, `f64` xyz) into its tile's spill
//! file under a scratch directory, in zstd-compressed blocks; loading a tile then returns its core and its halo
//! (from the neighbouring tiles' spills) without the rest of the file ever being in memory.
//!
//! Memory while binning is bounded by the block buffers (`buffer_bytes` in all, at least 256 records per tile);
//! while loading, by the tile being loaded. The scratch directory is removed when the [`Spill`] (or the
//! [`SpillWriter`], on error) is dropped.
//!
//! Halo-only points ([`SpillWriter::push_halo`]: points of a neighbouring file, read only for their neighbourhood)
//! go to a second file per tile and are returned in the halo of every tile whose halo reaches them, their own
//! included, never in a core.
//!
//! Spill file: a sequence of blocks `[u32 records][u32 compressed bytes][zstd(records × (u64 index, f64 x, y, z, u8
//! tag))]`, little-endian. The tag is the caller's byte per point (the pipeline's point role), carried untouched.

use std::fs::{File, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};

use crate::cloud::Cloud;
use crate::error::{Error, Result};
use crate::tiling::{TileId, Tiling};

const RECORD: usize = 33;

/// How a spill directory's name starts: then the owning process's id, `-` and a random part.
pub const SPILL_PREFIX: &str = "pointclean-spill-";
const ZSTD_LEVEL: i32 = 1;

/// Bins points into per-tile spill files.
pub struct SpillWriter {
    tiling: Tiling,
    dir: tempfile::TempDir,
    /// Per slot: tile `t`'s core points at `t`, its halo-only points at `len + t`.
    buffers: Vec<Vec<u8>>,
    cap_records: usize,
    counts: Vec<u64>,
    compressed: Vec<u8>,
    bytes_raw: u64,
    bytes_written: u64,
}

/// The binned points of every tile.
pub struct Spill {
    tiling: Tiling,
    dir: tempfile::TempDir,
    /// Records per slot (as [`SpillWriter`]'s buffers).
    counts: Vec<u64>,
    bytes_raw: u64,
    bytes_written: u64,
}

/// One tile's points: the core first, then the halo; each part in Morton (Z-curve) order of position, ties by
/// original index, so that neighbours sit close in memory (1.5× faster patch extraction than a random order in
/// `benches/spatial.rs`). Results never depend on this order: every tie is broken by original index.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TilePoints {
    /// The tile.
    pub tile: TileId,
    /// Original index of every point.
    pub original: Vec<u64>,
    /// File coordinates.
    pub xyz: Vec<[f64; 3]>,
    /// The tag each point was binned with ([`SpillWriter::push_tagged`]; 0 by default).
    pub tag: Vec<u8>,
    /// `original[..core]` are the core points.
    pub core: usize,
}

impl TilePoints {
    /// Number of points, halo included.
    pub fn len(&self) -> usize {
        self.original.len()
    }

    /// True when the tile has no point, core or halo.
    pub fn is_empty(&self) -> bool {
        self.original.is_empty()
    }

    /// An exact-query [`Cloud`] over the tile's points (positions as in `self`).
    pub fn cloud(&self) -> Cloud {
        Cloud::new(self.xyz.clone(), self.original.clone())
    }
}

/// Z-curve key of `p`, 21 bits per axis over `extent`.
fn morton(extent: &crate::tiling::Bounds, p: &[f64; 3]) -> u64 {
    let spread = |v: u64| {
        let mut x = v & 0x1F_FFFF;
        x = (x | x << 32) & 0x1F_0000_0000_FFFF;
        x = (x | x << 16) & 0x1F_0000_FF00_00FF;
        x = (x | x << 8) & 0x100F_00F0_0F00_F00F;
        x = (x | x << 4) & 0x10C3_0C30_C30C_30C3;
        x = (x | x << 2) & 0x1249_2492_4924_9249;
        x
    };
    let q = |k: usize| {
        let span = extent.max[k] - extent.min[k];
        let f = if span > 0.0 {
            ((p[k] - extent.min[k]) / span).clamp(0.0, 1.0)
        } else {
            0.0
        };
        (f * ((1 << 21) - 1) as f64) as u64
    };
    spread(q(0)) | spread(q(1)) << 1 | spread(q(2)) << 2
}

/// The spill file of `slot` (tile `t`'s core at `t`, its halo-only points at `tiles + t`).
fn slot_path(dir: &Path, slot: usize) -> PathBuf {
    dir.join(format!("slot-{slot:08}.zst"))
}

impl SpillWriter {
    /// Starts binning into a new scratch directory under `scratch_parent` (the system temp dir when `None`).
    pub fn new(tiling: Tiling, scratch_parent: Option<&Path>, buffer_bytes: usize) -> Result<SpillWriter> {
        let parent = scratch_parent.map(Path::to_path_buf).unwrap_or_else(std::env::temp_dir);
        let dir = tempfile::Builder::new()
            .prefix(&format!("{SPILL_PREFIX}{}-", std::process::id()))
            .tempdir_in(&parent)
            .map_err(|e| Error::Io {
                path: parent.clone(),
                source: e,
            })?;
        let n = tiling.len();
        let cap_records = (buffer_bytes / RECORD / n.max(1)).max(256);
        Ok(SpillWriter {
            tiling,
            dir,
            buffers: vec![Vec::new(); 2 * n],
            cap_records,
            counts: vec![0; 2 * n],
            compressed: Vec::new(),
            bytes_raw: 0,
            bytes_written: 0,
        })
    }

    /// Bins one point (tag 0).
    pub fn push(&mut self, original: u64, xyz: [f64; 3]) -> Result<()> {
        self.push_tagged(original, xyz, 0)
    }

    /// Bins one point with the caller's `tag` (returned with it by [`Spill::load`]).
    pub fn push_tagged(&mut self, original: u64, xyz: [f64; 3], tag: u8) -> Result<()> {
        let t = self.tiling.tile_of(&xyz);
        self.push_slot(t, original, xyz, tag)
    }

    /// Bins a halo-only point: it is in the halo of every tile whose halo width reaches it (the tile whose box
    /// holds it included) and in no core. Points beyond every halo are dropped.
    pub fn push_halo(&mut self, original: u64, xyz: [f64; 3], tag: u8) -> Result<()> {
        if self.tiling.extent_distance(&xyz) > self.tiling.halo_reach() {
            return Ok(());
        }
        // Edge tiles reach to infinity: the tile whose box holds the point.
        let t = self.tiling.tile_of(&xyz);
        self.push_slot(self.tiling.len() + t, original, xyz, tag)
    }

    fn push_slot(&mut self, t: usize, original: u64, xyz: [f64; 3], tag: u8) -> Result<()> {
        let b = &mut self.buffers[t];
        if b.capacity() == 0 {
            b.reserve_exact(self.cap_records * RECORD);
        }
        b.extend_from_slice(&original.to_le_bytes());
        for v in xyz {
            b.extend_from_slice(&v.to_le_bytes());
        }
        b.push(tag);
        self.counts[t] += 1;
        if b.len() >= self.cap_records * RECORD {
            self.flush(t)?;
        }
        Ok(())
    }

    /// Bins a run of points.
    pub fn extend(&mut self, original: &[u64], xyz: &[[f64; 3]]) -> Result<()> {
        for (&i, &p) in original.iter().zip(xyz) {
            self.push(i, p)?;
        }
        Ok(())
    }

    /// Bins a run of points with their tags.
    pub fn extend_tagged(&mut self, original: &[u64], xyz: &[[f64; 3]], tags: &[u8]) -> Result<()> {
        for ((&i, &p), &t) in original.iter().zip(xyz).zip(tags) {
            self.push_tagged(i, p, t)?;
        }
        Ok(())
    }

    /// Bins every point of a chunk read by `pointclean-io`.
    pub fn push_chunk(&mut self, chunk: &pointclean_io::PointChunk) -> Result<()> {
        self.extend(&chunk.index, &chunk.xyz)
    }

    fn flush(&mut self, t: TileId) -> Result<()> {
        let raw = std::mem::take(&mut self.buffers[t]);
        if raw.is_empty() {
            return Ok(());
        }
        let path = slot_path(self.dir.path(), t);
        let io = |e| Error::Io {
            path: path.clone(),
            source: e,
        };
        self.compressed.clear();
        let bound = zstd::zstd_safe::compress_bound(raw.len());
        self.compressed.resize(bound, 0);
        let n = zstd::bulk::compress_to_buffer(&raw, &mut self.compressed, ZSTD_LEVEL).map_err(io)?;
        let mut f = OpenOptions::new().create(true).append(true).open(&path).map_err(io)?;
        let mut header = [0u8; 8];
        header[..4].copy_from_slice(&((raw.len() / RECORD) as u32).to_le_bytes());
        header[4..].copy_from_slice(&(n as u32).to_le_bytes());
        f.write_all(&header).map_err(io)?;
        f.write_all(&self.compressed[..n]).map_err(io)?;
        self.bytes_raw += raw.len() as u64;
        self.bytes_written += 8 + n as u64;
        // Keep the allocation for the next block of this tile.
        let mut raw = raw;
        raw.clear();
        self.buffers[t] = raw;
        Ok(())
    }

    /// Writes the remaining blocks.
    pub fn finish(mut self) -> Result<Spill> {
        for t in 0..self.buffers.len() {
            self.flush(t)?;
            self.buffers[t] = Vec::new();
        }
        Ok(Spill {
            tiling: self.tiling,
            dir: self.dir,
            counts: self.counts,
            bytes_raw: self.bytes_raw,
            bytes_written: self.bytes_written,
        })
    }
}

impl Spill {
    /// The tiling the points were binned by.
    pub fn tiling(&self) -> &Tiling {
        &self.tiling
    }

    /// Core points of each tile.
    pub fn core_counts(&self) -> &[u64] {
        &self.counts[..self.tiling.len()]
    }

    /// Bytes of records binned, and bytes on disk after compression.
    pub fn bytes(&self) -> (u64, u64) {
        (self.bytes_raw, self.bytes_written)
    }

    /// The scratch directory (removed when the spill is dropped).
    pub fn dir(&self) -> &Path {
        self.dir.path()
    }

    /// Decodes every record of `slot`'s spill into `f` (in binning order).
    fn scan(&self, t: usize, mut f: impl FnMut(u64, [f64; 3], u8)) -> Result<()> {
        if self.counts[t] == 0 {
            return Ok(());
        }
        let path = slot_path(self.dir.path(), t);
        let file = File::open(&path).map_err(|e| Error::Io {
            path: path.clone(),
            source: e,
        })?;
        // SAFETY: the spill file is private to this process (its scratch directory) and no longer written.
        let map = unsafe { memmap2::Mmap::map(&file) }.map_err(|e| Error::Io {
            path: path.clone(),
            source: e,
        })?;
        let corrupt = |offset: usize, message: &str| Error::Corrupt {
            path: path.clone(),
            offset: offset as u64,
            message: message.into(),
        };
        let mut pos = 0usize;
        let mut raw = Vec::new();
        let mut seen = 0u64;
        while pos < map.len() {
            let head = map
                .get(pos..pos + 8)
                .ok_or_else(|| corrupt(pos, "block header cut short"))?;
            let records = u32::from_le_bytes(head[..4].try_into().expect("4 bytes")) as usize;
            let len = u32::from_le_bytes(head[4..].try_into().expect("4 bytes")) as usize;
            let body = map
                .get(pos + 8..pos + 8 + len)
                .ok_or_else(|| corrupt(pos, "block cut short"))?;
            raw.resize(records * RECORD, 0);
            let n = zstd::bulk::decompress_to_buffer(body, &mut raw[..]).map_err(|e| corrupt(pos, &e.to_string()))?;
            if n != records * RECORD {
                return Err(corrupt(pos, "block holds the wrong number of records"));
            }
            for r in raw.chunks_exact(RECORD) {
                let v = |o: usize| f64::from_le_bytes(r[o..o + 8].try_into().expect("8 bytes"));
                f(
                    u64::from_le_bytes(r[..8].try_into().expect("8 bytes")),
                    [v(8), v(16), v(24)],
                    r[32],
                );
            }
            seen += records as u64;
            pos += 8 + len;
        }
        if seen != self.counts[t] {
            return Err(corrupt(pos, &format!("{seen} records, {} were binned", self.counts[t])));
        }
        Ok(())
    }

    /// Tile `t`'s core points.
    pub fn load_core(&self, t: TileId) -> Result<TilePoints> {
        let extent = self.tiling.extent();
        let mut pts: Vec<Binned> = Vec::with_capacity(self.counts[t] as usize);
        self.scan(t, |i, p, g| pts.push((morton(&extent, &p), i, p, g)))?;
        Ok(TilePoints {
            tile: t,
            core: pts.len(),
            ..ordered(pts)
        })
    }

    /// Tile `t`'s core and halo: every point within the tiling's halo width of the core, and the halo-only
    /// points within it.
    pub fn load(&self, t: TileId) -> Result<TilePoints> {
        let mut tile = self.load_core(t)?;
        let extent = self.tiling.extent();
        let mut halo: Vec<Binned> = Vec::new();
        let halo_only = self.tiling.len();
        self.scan(halo_only + t, |i, p, g| halo.push((morton(&extent, &p), i, p, g)))?;
        let core = self.tiling.core_bounds(t);
        for n in self.tiling.neighbours(t) {
            self.scan(n, |i, p, g| {
                if self.tiling.in_halo(t, &p) {
                    halo.push((morton(&extent, &p), i, p, g));
                }
            })?;
            self.scan(halo_only + n, |i, p, g| {
                if core.distance(&p, self.tiling.dims()) <= self.tiling.halo_reach() {
                    halo.push((morton(&extent, &p), i, p, g));
                }
            })?;
        }
        let halo = ordered(halo);
        tile.original.extend(halo.original);
        tile.xyz.extend(halo.xyz);
        tile.tag.extend(halo.tag);
        Ok(tile)
    }
}

/// A binned point: Morton key, original index, position, tag.
type Binned = (u64, u64, [f64; 3], u8);

/// Points sorted by (Morton key, original index).
fn ordered(mut pts: Vec<Binned>) -> TilePoints {
    pts.sort_unstable_by_key(|p| (p.0, p.1));
    TilePoints {
        tile: 0,
        core: 0,
        original: pts.iter().map(|p| p.1).collect(),
        xyz: pts.iter().map(|p| p.2).collect(),
        tag: pts.iter().map(|p| p.3).collect(),
    }
}
