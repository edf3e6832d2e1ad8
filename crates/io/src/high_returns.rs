//! Return numbers 6 and 7 in files older than LAS 1.4.
//!
//! The legacy point formats (0–5) store the return number in 3 bits, so 6 and 7 are valid records, and real
//! producers write them; but a pre-1.4 header counts points by return in five slots only, and the las crate
//! refuses to write a header whose counts hold more. Such records are handed to the writer with return number 0
//! (counted in the total, in no slot: the five slots cannot count them) and put back byte for byte once the file
//! is complete: in place in a LAS file; in a LAZ file by re-encoding its points (the header, VLRs and chunk size
//! are kept).

use std::fs::File;
use std::io::{BufReader, BufWriter, Read, Seek, SeekFrom, Write};
use std::path::Path;

use las::{PointData, PointDataBuilder};

use crate::error::{Error, Location, Result};
use crate::output::Output;

/// Offset of the byte holding return number (bits 0–2) and number of returns (bits 3–5) in a legacy record.
const RETURNS_BYTE: usize = 14;

/// The records of a pre-1.4 file written with their return number masked, and their original byte.
#[derive(Debug, Default)]
pub(crate) struct HighReturns {
    /// `(record index, original byte 14)`, in increasing index.
    patches: Vec<(u64, u8)>,
    record_len: usize,
}

impl HighReturns {
    /// `data` (whose first record is record `first` of the file) with every return number above 5 set to 0,
    /// where it holds one; `None` where it holds none.
    pub(crate) fn mask(&mut self, data: &PointData, first: u64) -> las::Result<Option<PointData>> {
        if data.format().is_extended {
            return Ok(None);
        }
        let rl = data.record_len();
        let high = |r: &[u8]| r[RETURNS_BYTE] & 0b111 > 5;
        if !data.raw_bytes().chunks_exact(rl).any(high) {
            return Ok(None);
        }
        self.record_len = rl;
        let mut bytes = data.raw_bytes().to_vec();
        for (i, r) in bytes.chunks_exact_mut(rl).enumerate() {
            if high(r) {
                self.patches.push((first + i as u64, r[RETURNS_BYTE]));
                r[RETURNS_BYTE] &= !0b111;
            }
        }
        let builder = PointDataBuilder::new()
            .with_format(*data.format())
            .with_transforms(*data.transforms());
        builder.build_from_bytes(bytes).map(Some)
    }

    /// No record was masked.
    pub(crate) fn is_empty(&self) -> bool {
        self.patches.is_empty()
    }

    /// Puts the original bytes back into the complete uncompressed file `file` (`path` names it in errors).
    pub(crate) fn restore_las(&self, file: &mut File, path: &Path) -> Result<()> {
        let start = point_start(file, path)?;
        for &(i, byte) in &self.patches {
            let at = start + i * self.record_len as u64 + RETURNS_BYTE as u64;
            file.seek(SeekFrom::Start(at))
                .and_then(|_| file.write_all(&[byte]))
                .map_err(|e| Error::io(path, e))?;
        }
        file.flush().map_err(|e| Error::io(path, e))
    }

    /// Re-encodes the complete LAZ file `written` into a new output for `target` with the original bytes put
    /// back: its header and VLRs as they are, its points decompressed, restored and compressed again with the
    /// same laszip VLR. A file with EVLRs or bytes after its points is refused (no pre-1.4 writer puts them there).
    pub(crate) fn restore_laz(&self, written: &mut File, target: &Path) -> Result<Output> {
        let bad = |why: String| Error::unsupported(target, &why);
        let laz_err = |e: laz::LasZipError| bad(format!("re-encoding the points with return numbers 6 and 7: {e}"));
        let io = |e: std::io::Error| Error::io(target, e);
        written.seek(SeekFrom::Start(0)).map_err(io)?;
        let reader = las::Reader::new(BufReader::new(written.try_clone().map_err(io)?)).map_err(|e| Error::Las {
            path: target.to_path_buf(),
            location: Location::Byte(0),
            source: e,
        })?;
        let header = reader.header().clone();
        drop(reader);
        if !header.evlrs().is_empty() || !header.point_padding().is_empty() {
            return Err(bad(
                "return numbers 6 and 7 in a LAZ file with EVLRs or point padding".into()
            ));
        }
        let vlr = header
            .vlrs()
            .iter()
            .find(|v| las::laz::is_laszip_vlr(v))
            .ok_or_else(|| bad("the LAZ file has no laszip VLR".into()))?;
        let laz_vlr = laz::LazVlr::read_from(vlr.data.as_slice()).map_err(laz_err)?;
        let start = point_start(written, target)?;
        let mut head = vec![0u8; start as usize];
        written
            .seek(SeekFrom::Start(0))
            .and_then(|_| written.read_exact(&mut head))
            .map_err(io)?;
        let output = Output::create(target)?;
        let mut out = BufWriter::with_capacity(1 << 20, output.file()?);
        out.write_all(&head).map_err(io)?;
        let mut decompressor =
            laz::LasZipDecompressor::new(BufReader::new(written.try_clone().map_err(io)?), laz_vlr.clone())
                .map_err(laz_err)?;
        let mut compressor = laz::LasZipCompressor::new(&mut out, laz_vlr).map_err(laz_err)?;
        let rl = self.record_len;
        let n = header.number_of_points();
        let mut patches = self.patches.iter().peekable();
        let mut buf = vec![0u8; rl * 4096];
        let mut done = 0u64;
        while done < n {
            let k = (n - done).min(4096) as usize;
            let chunk = &mut buf[..k * rl];
            decompressor.decompress_many(chunk).map_err(io)?;
            while let Some(&&(i, byte)) = patches.peek() {
                if i >= done + k as u64 {
                    break;
                }
                chunk[(i - done) as usize * rl + RETURNS_BYTE] = byte;
                patches.next();
            }
            compressor.compress_many(chunk).map_err(io)?;
            done += k as u64;
        }
        compressor.done().map_err(io)?;
        drop(compressor);
        out.flush().map_err(io)?;
        Ok(output)
    }
}

/// Offset to the point records of the LAS/LAZ file `file`, from its header.
fn point_start(file: &mut File, path: &Path) -> Result<u64> {
    file.seek(SeekFrom::Start(0)).map_err(|e| Error::io(path, e))?;
    let raw = las::raw::Header::read_from(&mut *file).map_err(|e| Error::Las {
        path: path.to_path_buf(),
        location: Location::Byte(0),
        source: e,
    })?;
    Ok(u64::from(raw.offset_to_point_data))
}
