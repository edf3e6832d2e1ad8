//! LAS and LAZ through the `las` crate: a chunked reader that keeps every record's bytes, and a writer.
//!
//! Records stay in their on-disk layout ([`las::PointData`]) from reader to writer, so LAS→LAS and LAS↔LAZ are
//! lossless by construction: only the coordinates are decoded for the rest of the program. Other formats see a LAS
//! file through the attribute names its point format gives (`las_dimensions`).

use std::borrow::Cow;
use std::fs::File;
use std::io::{BufReader, BufWriter, Seek};
use std::path::{Path, PathBuf};

use las::point::{Classification, Format as PointFormat, ScanDirection};
use las::raw::point::Waveform;
use las::{Color, Header, PointData, PointDataBuilder, Transform, Vector, Vlr};

use crate::chunk::{Attributes, PointChunk};
use crate::error::{Error, Location, Result};
use crate::format::Format;
use crate::guard::guarded;
use crate::high_returns::HighReturns;
use crate::output::Output;
use crate::schema::{Dimension, ScalarType, Schema};
use crate::sink::PointSink;
use crate::source::{PointSource, SourceInfo};

/// Reads a LAS or LAZ file in chunks of raw records.
pub struct LasSource {
    reader: las::Reader,
    info: SourceInfo,
    next: u64,
    total: u64,
    /// One cache-sized piece of records.
    scratch: PointData,
    /// Why the decoder gave up (a caught panic): the stream is not read further.
    broken: Option<String>,
}

/// Size of the pieces a chunk is read in (fits in L2/L3 alongside its decoded coordinates).
const SUBCHUNK_BYTES: usize = 1 << 20;

impl LasSource {
    /// Opens `path`, checking up front that an uncompressed file really holds the points its header declares.
    pub fn open(path: &Path) -> Result<LasSource> {
        let mut file = File::open(path).map_err(|e| Error::io(path, e))?;
        let file_len = file.metadata().map_err(|e| Error::io(path, e))?.len();
        let raw = las::raw::Header::read_from(&mut file).map_err(|e| las_err(path, Location::Byte(0), e))?;
        let compressed = raw.point_data_record_format & 0xC0 != 0;
        if !compressed && raw.offset_to_end_of_points() > file_len {
            let record_len = u64::from(raw.point_data_record_length).max(1);
            let held = file_len.saturating_sub(u64::from(raw.offset_to_point_data)) / record_len;
            return Err(Error::truncated(
                path,
                Location::Byte(file_len),
                format!(
                    "header declares {} points of {} bytes from byte {}, the file holds {}",
                    (raw.offset_to_end_of_points() - u64::from(raw.offset_to_point_data)) / record_len,
                    raw.point_data_record_length,
                    raw.offset_to_point_data,
                    held
                ),
            ));
        }
        if compressed {
            check_chunk_table(&mut file, path, &raw, file_len)?;
        }
        file.rewind().map_err(|e| Error::io(path, e))?;
        let reader = guarded(|| las::Reader::new(BufReader::with_capacity(1 << 20, file)))
            .map_err(|why| corrupt(path, 0, &why))?
            .map_err(|e| las_err(path, Location::Byte(0), e))?;
        let header = reader.header().clone();
        let extra = extra_dims(&header);
        let schema = Schema {
            xyz: ScalarType::I32,
            dims: las_dimensions(header.point_format(), &extra),
        };
        let total = header.number_of_points();
        let format = if header.point_format().is_compressed {
            Format::Laz
        } else {
            Format::Las
        };
        let info = SourceInfo {
            path: path.to_path_buf(),
            format,
            point_count: Some(total),
            schema,
            las_header: Some(header),
            ply: None,
        };
        let scratch = PointDataBuilder::new().for_header(reader.header()).build();
        Ok(LasSource {
            reader,
            info,
            next: 0,
            total,
            scratch,
            broken: None,
        })
    }
}

impl PointSource for LasSource {
    fn info(&self) -> &SourceInfo {
        &self.info
    }

    fn read_chunk(&mut self, max_points: usize, chunk: &mut PointChunk) -> Result<usize> {
        let want = (max_points as u64).min(self.total - self.next);
        let mut data = match std::mem::take(&mut chunk.attributes) {
            Attributes::Las(pd) => pd,
            _ => PointDataBuilder::new().for_header(self.reader.header()).build(),
        };
        chunk.index.clear();
        chunk.xyz.clear();
        if want == 0 {
            data.resize_for(0);
            chunk.attributes = Attributes::Las(data);
            return Ok(0);
        }
        let truncated = |at: u64| {
            Error::truncated(
                &self.info.path,
                Location::Point(at),
                format!("the header declares {} points", self.total),
            )
        };
        // Read in cache-sized pieces and decode each while it is hot, instead of a second pass over the chunk.
        let record_len = data.record_len();
        let bytes = data.resize_for(want as usize);
        let piece = SUBCHUNK_BYTES.div_ceil(record_len).max(1) as u64;
        let mut got = 0u64;
        while got < want {
            let n = piece.min(want - got);
            if let Some(why) = &self.broken {
                return Err(corrupt(&self.info.path, self.next + got, why));
            }
            let filled = guarded(|| self.reader.fill_points(n, &mut self.scratch));
            let filled = filled.map_err(|why| {
                let e = corrupt(&self.info.path, self.next + got, &why);
                self.broken = Some(why);
                e
            })?;
            let read = filled.map_err(|e| match e {
                las::Error::Io(io) if io.kind() == std::io::ErrorKind::UnexpectedEof => truncated(self.next + got),
                e => las_err(&self.info.path, Location::Point(self.next + got), e),
            })?;
            if read < n {
                return Err(truncated(self.next + got + read));
            }
            let at = got as usize * record_len;
            bytes[at..at + self.scratch.raw_bytes().len()].copy_from_slice(self.scratch.raw_bytes());
            decode_xyz(&self.scratch, &mut chunk.xyz);
            got += read;
        }
        chunk.index.extend(self.next..self.next + got);
        self.next += got;
        chunk.attributes = Attributes::Las(data);
        Ok(got as usize)
    }
}

/// A LAZ file's chunk table must fit in what the file holds: the laz reader allocates one entry per chunk it
/// declares before reading any (a few bytes of input declaring 2³² chunks would take 64 GiB). Each chunk holds at
/// least a byte of compressed points, and, where the header counts points, at least one of them.
fn check_chunk_table(file: &mut File, path: &Path, raw: &las::raw::Header, file_len: u64) -> Result<()> {
    use std::io::{Read, SeekFrom};
    let start = u64::from(raw.offset_to_point_data);
    let mut word = [0u8; 8];
    file.seek(SeekFrom::Start(start))
        .and_then(|_| file.read_exact(&mut word))
        .map_err(|e| Error::io(path, e))?;
    let table = i64::from_le_bytes(word);
    // -1: the writer never wrote the table (the reader then scans the chunks instead).
    if table == -1 {
        return Ok(());
    }
    let table = table as u64;
    let mut head = [0u8; 8];
    if table < start + 8 || table > file_len.saturating_sub(8) {
        return Err(Error::truncated(
            path,
            Location::Byte(start),
            format!("the LAZ chunk table is said to lie at byte {table}, outside the file's points"),
        ));
    }
    file.seek(SeekFrom::Start(table))
        .and_then(|_| file.read_exact(&mut head))
        .map_err(|e| Error::io(path, e))?;
    let chunks = u64::from(u32::from_le_bytes([head[4], head[5], head[6], head[7]]));
    let points = raw
        .large_file
        .map_or(u64::from(raw.number_of_point_records), |l| l.number_of_point_records);
    let most = (table - start - 8).min(if points > 0 { points } else { u64::MAX });
    if chunks > most {
        return Err(Error::truncated(
            path,
            Location::Byte(table),
            format!("the LAZ chunk table declares {chunks} chunks, the file holds at most {most}"),
        ));
    }
    Ok(())
}

/// A compressed stream the decoder gave up on (its panic, `why`, caught) at point `at`.
fn corrupt(path: &Path, at: u64, why: &str) -> Error {
    Error::truncated(
        path,
        Location::Point(at),
        format!("corrupt point data: the decoder failed ({why})"),
    )
}

fn las_err(path: &Path, location: Location, source: las::Error) -> Error {
    Error::Las {
        path: path.to_path_buf(),
        location,
        source,
    }
}

/// Decodes the scaled integer coordinates of every record (appending to `out`).
fn decode_xyz(data: &PointData, out: &mut Vec<[f64; 3]>) {
    let t = data.transforms();
    let (sx, sy, sz) = (t.x.scale, t.y.scale, t.z.scale);
    let (ox, oy, oz) = (t.x.offset, t.y.offset, t.z.offset);
    let rl = data.record_len();
    let start = out.len();
    out.resize(start + data.len(), [0.0; 3]);
    let int = |b: &[u8]| i32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64;
    for (p, rec) in out[start..].iter_mut().zip(data.raw_bytes().chunks_exact(rl)) {
        *p = [
            int(&rec[0..4]) * sx + ox,
            int(&rec[4..8]) * sy + oy,
            int(&rec[8..12]) * sz + oz,
        ];
    }
}

/// An attribute stored in the extra bytes of each record.
#[derive(Debug, Clone)]
pub(crate) struct ExtraDim {
    name: String,
    offset: usize,
    kind: ExtraKind,
}

#[derive(Debug, Clone, Copy)]
enum ExtraKind {
    Scalar(ScalarType),
    U64,
    I64,
}

impl ExtraKind {
    fn size(self) -> usize {
        match self {
            ExtraKind::Scalar(t) => t.size(),
            ExtraKind::U64 | ExtraKind::I64 => 8,
        }
    }
    fn ty(self) -> ScalarType {
        match self {
            ExtraKind::Scalar(t) => t,
            _ => ScalarType::F64,
        }
    }
}

pub(crate) const EXTRA_BYTES_RECORD: u16 = 4;
pub(crate) const DESCRIPTOR_LEN: usize = 192;

/// The extra-bytes attributes of a header: from its Extra Bytes VLR where present and consistent, else one
/// `extra_byte_N` byte per undeclared byte.
pub(crate) fn extra_dims(header: &Header) -> Vec<ExtraDim> {
    let count = header.point_format().extra_bytes as usize;
    let mut dims = Vec::new();
    let mut offset = 0usize;
    let vlr = header
        .all_vlrs()
        .find(|v| v.user_id == "LASF_Spec" && v.record_id == EXTRA_BYTES_RECORD);
    if let Some(vlr) = vlr {
        for d in vlr.data.chunks_exact(DESCRIPTOR_LEN) {
            let data_type = d[2];
            let name_bytes = &d[4..36];
            let end = name_bytes.iter().position(|&b| b == 0).unwrap_or(32);
            let name = String::from_utf8_lossy(&name_bytes[..end]).trim().to_string();
            let kinds: Vec<ExtraKind> = match data_type {
                0 => vec![ExtraKind::Scalar(ScalarType::U8); d[3] as usize],
                1..=10 => vec![scalar_kind(data_type)],
                11..=30 => {
                    let base = (data_type - 11) % 10 + 1;
                    let n = (data_type - 11) / 10 + 2;
                    vec![scalar_kind(base); n as usize]
                }
                _ => break,
            };
            let many = kinds.len() > 1;
            for (i, kind) in kinds.into_iter().enumerate() {
                if offset + kind.size() > count {
                    break;
                }
                let name = match (many, name.is_empty()) {
                    (true, _) => format!("{name}[{i}]"),
                    (false, true) => format!("extra_{offset}"),
                    (false, false) => name.clone(),
                };
                dims.push(ExtraDim { name, offset, kind });
                offset += kind.size();
            }
        }
    }
    while offset < count {
        dims.push(ExtraDim {
            name: format!("extra_byte_{offset}"),
            offset,
            kind: ExtraKind::Scalar(ScalarType::U8),
        });
        offset += 1;
    }
    dims
}

fn scalar_kind(code: u8) -> ExtraKind {
    match code {
        1 => ExtraKind::Scalar(ScalarType::U8),
        2 => ExtraKind::Scalar(ScalarType::I8),
        3 => ExtraKind::Scalar(ScalarType::U16),
        4 => ExtraKind::Scalar(ScalarType::I16),
        5 => ExtraKind::Scalar(ScalarType::U32),
        6 => ExtraKind::Scalar(ScalarType::I32),
        7 => ExtraKind::U64,
        8 => ExtraKind::I64,
        9 => ExtraKind::Scalar(ScalarType::F32),
        _ => ExtraKind::Scalar(ScalarType::F64),
    }
}

pub(crate) fn type_code(ty: ScalarType) -> u8 {
    match ty {
        ScalarType::U8 => 1,
        ScalarType::I8 => 2,
        ScalarType::U16 => 3,
        ScalarType::I16 => 4,
        ScalarType::U32 => 5,
        ScalarType::I32 => 6,
        ScalarType::F32 => 9,
        ScalarType::F64 => 10,
    }
}

/// The attributes of a LAS point format, under the names this crate uses for them in PLY/XYZ files.
pub(crate) fn las_dimensions(format: &PointFormat, extra: &[ExtraDim]) -> Vec<Dimension> {
    use ScalarType::*;
    let mut d = vec![
        Dimension::new("intensity", U16),
        Dimension::new("return_number", U8),
        Dimension::new("number_of_returns", U8),
        Dimension::new("scan_direction_flag", U8),
        Dimension::new("edge_of_flight_line", U8),
        Dimension::new("classification", U8),
        Dimension::new("synthetic", U8),
        Dimension::new("key_point", U8),
        Dimension::new("withheld", U8),
    ];
    if format.is_extended {
        d.push(Dimension::new("overlap", U8));
        d.push(Dimension::new("scanner_channel", U8));
    }
    d.push(Dimension::new("scan_angle", F32));
    d.push(Dimension::new("user_data", U8));
    d.push(Dimension::new("point_source_id", U16));
    if format.has_gps_time {
        d.push(Dimension::new("gps_time", F64));
    }
    if format.has_color {
        d.extend(["red", "green", "blue"].map(|c| Dimension::new(c, U16)));
    }
    if format.has_nir {
        d.push(Dimension::new("nir", U16));
    }
    if format.has_waveform {
        d.push(Dimension::new("wave_packet_descriptor_index", U8));
        d.push(Dimension::new("waveform_data_offset", F64));
        d.push(Dimension::new("waveform_packet_size", U32));
        d.push(Dimension::new("return_point_waveform_location", F32));
        d.extend(["x_t", "y_t", "z_t"].map(|c| Dimension::new(c, F32)));
    }
    d.extend(extra.iter().map(|e| Dimension::new(e.name.clone(), e.kind.ty())));
    d
}

/// Decodes LAS records into one column per dimension of [`las_dimensions`] (for writing to another format).
pub(crate) fn records_to_columns(path: &Path, data: &PointData, extra: &[ExtraDim]) -> Result<Vec<Vec<f64>>> {
    let format = *data.format();
    let ndims = las_dimensions(&format, extra).len();
    let mut cols = vec![Vec::with_capacity(data.len()); ndims];
    for (i, p) in data.points().enumerate() {
        let p = p.map_err(|e| las_err(path, Location::Point(i as u64), e))?;
        let mut v: Vec<f64> = vec![
            p.intensity as f64,
            p.return_number as f64,
            p.number_of_returns as f64,
            (p.scan_direction == ScanDirection::LeftToRight) as u8 as f64,
            p.is_edge_of_flight_line as u8 as f64,
            u8::from(p.classification) as f64,
            p.is_synthetic as u8 as f64,
            p.is_key_point as u8 as f64,
            p.is_withheld as u8 as f64,
        ];
        if format.is_extended {
            v.push(p.is_overlap as u8 as f64);
            v.push(p.scanner_channel as f64);
        }
        v.push(p.scan_angle as f64);
        v.push(p.user_data as f64);
        v.push(p.point_source_id as f64);
        if format.has_gps_time {
            v.push(p.gps_time.unwrap_or(0.0));
        }
        if format.has_color {
            let c = p.color.unwrap_or_default();
            v.extend([c.red as f64, c.green as f64, c.blue as f64]);
        }
        if format.has_nir {
            v.push(p.nir.unwrap_or(0) as f64);
        }
        if format.has_waveform {
            let w = p.waveform.unwrap_or_default();
            v.push(w.wave_packet_descriptor_index as f64);
            v.push(w.byte_offset_to_waveform_data as f64);
            v.push(w.waveform_packet_size_in_bytes as f64);
            v.push(w.return_point_waveform_location as f64);
            v.extend([w.x_t as f64, w.y_t as f64, w.z_t as f64]);
        }
        for e in extra {
            let b = &p.extra_bytes[e.offset..e.offset + e.kind.size()];
            v.push(match e.kind {
                ExtraKind::Scalar(t) => t.decode(b, false),
                ExtraKind::U64 => u64::from_le_bytes(b.try_into().expect("8 bytes")) as f64,
                ExtraKind::I64 => i64::from_le_bytes(b.try_into().expect("8 bytes")) as f64,
            });
        }
        for (c, x) in cols.iter_mut().zip(v) {
            c.push(x);
        }
    }
    Ok(cols)
}

/// Where the fields of a LAS point come from in a column schema (`None`: absent, written as 0).
struct ColumnMap {
    intensity: Option<usize>,
    return_number: Option<usize>,
    number_of_returns: Option<usize>,
    scan_direction_flag: Option<usize>,
    edge_of_flight_line: Option<usize>,
    classification: Option<usize>,
    synthetic: Option<usize>,
    key_point: Option<usize>,
    withheld: Option<usize>,
    overlap: Option<usize>,
    scanner_channel: Option<usize>,
    scan_angle: Option<usize>,
    user_data: Option<usize>,
    point_source_id: Option<usize>,
    gps_time: Option<usize>,
    rgb: Option<[usize; 3]>,
    /// Colours stored as 8-bit (PLY `uchar`) are widened to LAS's 16 bits by ×257.
    rgb_8bit: bool,
    nir: Option<usize>,
    waveform: Option<[usize; 7]>,
    /// Columns written as extra bytes, with their type.
    extra: Vec<(usize, ScalarType)>,
    /// The point format these columns are written as.
    format: PointFormat,
}

impl ColumnMap {
    fn new(schema: &Schema) -> ColumnMap {
        let f = |n: &str| schema.find(n);
        let rgb = match (f("red"), f("green"), f("blue")) {
            (Some(r), Some(g), Some(b)) => Some([r, g, b]),
            _ => None,
        };
        let rgb_8bit = rgb.is_some_and(|c| c.iter().all(|&i| schema.dims[i].ty == ScalarType::U8));
        let waveform = [
            "wave_packet_descriptor_index",
            "waveform_data_offset",
            "waveform_packet_size",
            "return_point_waveform_location",
            "x_t",
            "y_t",
            "z_t",
        ]
        .map(f);
        let waveform = waveform
            .iter()
            .all(Option::is_some)
            .then(|| waveform.map(|i| i.unwrap_or(0)));
        let mut m = ColumnMap {
            intensity: f("intensity"),
            return_number: f("return_number"),
            number_of_returns: f("number_of_returns"),
            scan_direction_flag: f("scan_direction_flag"),
            edge_of_flight_line: f("edge_of_flight_line"),
            classification: f("classification"),
            synthetic: f("synthetic"),
            key_point: f("key_point"),
            withheld: f("withheld"),
            overlap: f("overlap"),
            scanner_channel: f("scanner_channel"),
            scan_angle: f("scan_angle"),
            user_data: f("user_data"),
            point_source_id: f("point_source_id"),
            gps_time: f("gps_time"),
            rgb,
            rgb_8bit,
            nir: f("nir"),
            waveform,
            extra: Vec::new(),
            format: PointFormat::default(),
        };
        let mut used: Vec<usize> = [
            m.intensity,
            m.return_number,
            m.number_of_returns,
            m.scan_direction_flag,
            m.edge_of_flight_line,
            m.classification,
            m.synthetic,
            m.key_point,
            m.withheld,
            m.overlap,
            m.scanner_channel,
            m.scan_angle,
            m.user_data,
            m.point_source_id,
            m.gps_time,
            m.nir,
        ]
        .into_iter()
        .flatten()
        .collect();
        used.extend(m.rgb.into_iter().flatten());
        used.extend(m.waveform.into_iter().flatten());
        m.extra = (0..schema.dims.len())
            .filter(|i| !used.contains(i))
            .map(|i| (i, schema.dims[i].ty))
            .collect();
        m.format = m.choose_format();
        m
    }

    fn choose_format(&self) -> PointFormat {
        let extended = self.overlap.is_some() || self.scanner_channel.is_some() || self.nir.is_some();
        let gps = self.gps_time.is_some() || extended || self.waveform.is_some();
        let n = match (
            extended,
            self.nir.is_some(),
            self.rgb.is_some(),
            gps,
            self.waveform.is_some(),
        ) {
            (true, true, _, _, true) => 10,
            (true, _, true, _, true) => 10,
            (true, _, _, _, true) => 9,
            (true, true, _, _, false) => 8,
            (true, false, true, _, false) => 7,
            (true, false, false, _, false) => 6,
            (false, _, true, _, true) => 5,
            (false, _, false, _, true) => 4,
            (false, _, true, true, false) => 3,
            (false, _, true, false, false) => 2,
            (false, _, false, true, false) => 1,
            (false, _, false, false, false) => 0,
        };
        let mut f = PointFormat::new(n).expect("0..=10 is a valid point format");
        f.extra_bytes = self.extra.iter().map(|(_, t)| t.size() as u16).sum();
        f
    }

    fn extra_bytes_vlr(&self, schema: &Schema) -> Option<Vlr> {
        if self.extra.is_empty() {
            return None;
        }
        let mut data = Vec::with_capacity(self.extra.len() * DESCRIPTOR_LEN);
        for &(i, ty) in &self.extra {
            let mut d = [0u8; DESCRIPTOR_LEN];
            d[2] = type_code(ty);
            let name = schema.dims[i].name.as_bytes();
            let n = name.len().min(31);
            d[4..4 + n].copy_from_slice(&name[..n]);
            data.extend_from_slice(&d);
        }
        Some(Vlr {
            user_id: "LASF_Spec".into(),
            record_id: EXTRA_BYTES_RECORD,
            description: "Extra Bytes".into(),
            data,
        })
    }

    fn point(&self, xyz: [f64; 3], cols: &[Vec<f64>], i: usize, path: &Path) -> Result<las::Point> {
        let get = |c: Option<usize>| c.map_or(0.0, |c| cols[c][i]);
        let flag = |c: Option<usize>| get(c) != 0.0;
        let class = get(self.classification);
        let classification =
            Classification::new(class as u8).map_err(|e| las_err(path, Location::Point(i as u64), e))?;
        let mut extra_bytes = Vec::new();
        for &(c, ty) in &self.extra {
            ty.encode(cols[c][i], false, &mut extra_bytes);
        }
        let widen = |v: f64| if self.rgb_8bit { v * 257.0 } else { v };
        Ok(las::Point {
            x: xyz[0],
            y: xyz[1],
            z: xyz[2],
            intensity: get(self.intensity) as u16,
            return_number: get(self.return_number) as u8,
            number_of_returns: get(self.number_of_returns) as u8,
            scan_direction: if flag(self.scan_direction_flag) {
                ScanDirection::LeftToRight
            } else {
                ScanDirection::RightToLeft
            },
            is_edge_of_flight_line: flag(self.edge_of_flight_line),
            classification,
            is_synthetic: flag(self.synthetic),
            is_key_point: flag(self.key_point),
            is_withheld: flag(self.withheld),
            is_overlap: flag(self.overlap),
            scanner_channel: get(self.scanner_channel) as u8,
            scan_angle: scan_angle_for_las(get(self.scan_angle) as f32, self.format.is_extended),
            user_data: get(self.user_data) as u8,
            point_source_id: get(self.point_source_id) as u16,
            gps_time: self.format.has_gps_time.then(|| get(self.gps_time)),
            color: self.rgb.map(|[r, g, b]| Color {
                red: widen(cols[r][i]) as u16,
                green: widen(cols[g][i]) as u16,
                blue: widen(cols[b][i]) as u16,
            }),
            waveform: self.waveform.map(|w| Waveform {
                wave_packet_descriptor_index: cols[w[0]][i] as u8,
                byte_offset_to_waveform_data: cols[w[1]][i] as u64,
                waveform_packet_size_in_bytes: cols[w[2]][i] as u32,
                return_point_waveform_location: cols[w[3]][i] as f32,
                x_t: cols[w[4]][i] as f32,
                y_t: cols[w[5]][i] as f32,
                z_t: cols[w[6]][i] as f32,
            }),
            nir: self.nir.map(|c| cols[c][i] as u16),
            extra_bytes,
        })
    }
}

/// The `las` crate stores an extended scan angle as `(degrees / 0.006) as i16`, truncating: an angle read as
/// `n × 0.006` in f32 can come back as n − 1. Hand it a value a quarter step away from zero so the truncation lands
/// on the nearest step.
fn scan_angle_for_las(degrees: f32, extended: bool) -> f32 {
    if !extended {
        return degrees;
    }
    let steps = (degrees as f64 / 0.006).round();
    ((steps + 0.25 * steps.signum()) * 0.006) as f32
}

/// Options for writing LAS/LAZ from a non-LAS source (a LAS source keeps its own header).
#[derive(Debug, Clone, Default)]
pub struct LasWriteOptions {
    /// Coordinate scale; default: a power of ten giving 1e-8 to 1e-7 of the first chunk's extent.
    pub scale: Option<f64>,
    /// Coordinate offset; default: the first chunk's centre, rounded.
    pub offset: Option<[f64; 3]>,
}

/// Writes LAS or LAZ (chosen by `compress`) through a temporary file renamed on [`PointSink::finish`].
pub struct LasSink {
    state: SinkState,
    path: PathBuf,
    compress: bool,
    written: u64,
}

enum SinkState {
    /// Waiting for the first chunk to choose scale and offset.
    Pending {
        output: Output,
        options: LasWriteOptions,
        schema: Schema,
    },
    Open {
        writer: Box<las::Writer<BufWriter<File>>>,
        output: Output,
        map: Option<Box<ColumnMap>>,
        /// Records of a pre-1.4 file whose return number the header cannot count ([`HighReturns`]).
        high: Option<HighReturns>,
    },
    Done,
}

impl LasSink {
    pub(crate) fn create(
        path: &Path,
        source: &SourceInfo,
        compress: bool,
        options: LasWriteOptions,
    ) -> Result<LasSink> {
        if path == Path::new("-") {
            return Err(Error::unsupported(
                path,
                "LAS/LAZ cannot be written to stdout (the header is completed last)",
            ));
        }
        let output = Output::create(path)?;
        let state = match &source.las_header {
            Some(header) => {
                let legacy = header.version() < las::Version::new(1, 4);
                let mut header = header.clone();
                let mut builder = las::Builder::from(header.clone());
                builder.point_format.is_compressed = compress;
                // The las crate adds its own laszip VLR when compressing; drop the source's.
                builder.vlrs.retain(|v| !las::laz::is_laszip_vlr(v));
                header = builder.into_header().map_err(|e| las_err(path, Location::Byte(0), e))?;
                let writer = open_writer(&output, path, header)?;
                SinkState::Open {
                    writer,
                    output,
                    map: None,
                    high: legacy.then(HighReturns::default),
                }
            }
            None => SinkState::Pending {
                output,
                options,
                schema: source.schema.clone(),
            },
        };
        Ok(LasSink {
            state,
            path: path.to_path_buf(),
            compress,
            written: 0,
        })
    }

    fn open_for_columns(&mut self, chunk: &PointChunk) -> Result<()> {
        let SinkState::Pending {
            output,
            options,
            schema,
        } = std::mem::replace(&mut self.state, SinkState::Done)
        else {
            return Ok(());
        };
        let map = ColumnMap::new(&schema);
        let mut format = map.format;
        format.is_compressed = self.compress;
        let (lo, hi) = bounds(&chunk.xyz);
        let extent = (0..3).map(|k| hi[k] - lo[k]).fold(0.0f64, f64::max).max(1e-3);
        let scale = options
            .scale
            .unwrap_or_else(|| 10f64.powi(extent.log10().ceil() as i32 - 8));
        let offset = options.offset.unwrap_or_else(|| {
            let step = scale * 1e3;
            [0, 1, 2].map(|k| ((lo[k] + hi[k]) * 0.5 / step).round() * step)
        });
        let t = |k: usize| Transform {
            scale,
            offset: offset[k],
        };
        let mut builder = las::Builder::from((
            1,
            if format.is_extended || format.extra_bytes > 0 {
                4
            } else {
                2
            },
        ));
        builder.point_format = format;
        builder.transforms = Vector {
            x: t(0),
            y: t(1),
            z: t(2),
        };
        builder.generating_software = "pointclean".into();
        builder.system_identifier = "pointclean convert".into();
        builder.vlrs.extend(map.extra_bytes_vlr(&schema));
        let header = builder
            .into_header()
            .map_err(|e| las_err(&self.path, Location::Byte(0), e))?;
        let writer = open_writer(&output, &self.path, header)?;
        self.state = SinkState::Open {
            writer,
            output,
            map: Some(Box::new(map)),
            high: None,
        };
        Ok(())
    }
}

fn open_writer(output: &Output, path: &Path, header: Header) -> Result<Box<las::Writer<BufWriter<File>>>> {
    let file = output.file()?;
    las::Writer::new(BufWriter::with_capacity(1 << 20, file), header)
        .map(Box::new)
        .map_err(|e| las_err(path, Location::Byte(0), e))
}

fn bounds(xyz: &[[f64; 3]]) -> ([f64; 3], [f64; 3]) {
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for p in xyz {
        for k in 0..3 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    if xyz.is_empty() {
        return ([0.0; 3], [0.0; 3]);
    }
    (lo, hi)
}

impl PointSink for LasSink {
    fn write_chunk(&mut self, chunk: &PointChunk) -> Result<()> {
        if matches!(self.state, SinkState::Pending { .. }) {
            if chunk.is_empty() {
                return Ok(());
            }
            self.open_for_columns(chunk)?;
        }
        let SinkState::Open { writer, map, high, .. } = &mut self.state else {
            return Err(Error::unsupported(&self.path, "write after finish"));
        };
        let path = &self.path;
        let werr = |e| las_err(path, Location::Point(self.written), e);
        match (&chunk.attributes, map) {
            (Attributes::Las(data), None) => {
                let masked = match high {
                    Some(h) => h.mask(data, self.written).map_err(werr)?,
                    None => None,
                };
                writer.write_points(masked.as_ref().unwrap_or(data)).map_err(werr)?
            }
            (Attributes::Columns(cols), Some(map)) => {
                let points = (0..chunk.len())
                    .map(|i| map.point(chunk.xyz[i], cols, i, path))
                    .collect::<Result<Vec<_>>>()?;
                let data = PointDataBuilder::new()
                    .for_header(writer.header())
                    .build_from_points(points)
                    .map_err(werr)?;
                writer.write_points(&data).map_err(werr)?;
            }
            _ => {
                return Err(Error::unsupported(
                    path,
                    "chunk does not match the schema this LAS writer was opened for",
                ))
            }
        }
        self.written += chunk.len() as u64;
        Ok(())
    }

    fn finish(mut self: Box<Self>) -> Result<u64> {
        if matches!(self.state, SinkState::Pending { .. }) {
            // No point at all: still write a valid, empty file.
            let empty = PointChunk::default();
            let mut dummy = empty.clone();
            dummy.xyz.push([0.0; 3]);
            self.open_for_columns(&dummy)?;
        }
        match std::mem::replace(&mut self.state, SinkState::Done) {
            SinkState::Open {
                mut writer,
                output,
                high,
                ..
            } => {
                if let Err(e) = writer.close() {
                    // The writer would try again when dropped, and panic: it is left (its temporary goes with
                    // `output`).
                    std::mem::forget(writer);
                    return Err(las_err(&self.path, Location::Point(self.written), e));
                }
                let inner = writer
                    .into_inner()
                    .map_err(|e| las_err(&self.path, Location::Point(self.written), e))?;
                let mut file = inner.into_inner().map_err(|e| Error::io(&self.path, e.into_error()))?;
                match high.filter(|h| !h.is_empty()) {
                    None => output.commit()?,
                    Some(h) if !self.compress => {
                        h.restore_las(&mut file, &self.path)?;
                        output.commit()?;
                    }
                    Some(h) => h.restore_laz(&mut file, &self.path)?.commit()?,
                }
                Ok(self.written)
            }
            _ => Err(Error::unsupported(&self.path, "finish called twice")),
        }
    }
}

/// True when `bytes` start like a LAS/LAZ file.
pub(crate) fn sniff(bytes: &[u8]) -> bool {
    bytes.starts_with(b"LASF")
}

/// A chunk's attributes as one column per `info.schema` dimension (decoding LAS records when needed).
pub fn columns<'a>(info: &SourceInfo, chunk: &'a PointChunk) -> Result<Cow<'a, [Vec<f64>]>> {
    match &chunk.attributes {
        Attributes::Columns(c) => Ok(Cow::Borrowed(c)),
        Attributes::Las(data) => {
            let header = info.las_header.as_ref().ok_or_else(|| {
                Error::unsupported(&info.path, "LAS records in a chunk from a source without a LAS header")
            })?;
            let extra = extra_dims(header);
            Ok(Cow::Owned(records_to_columns(&info.path, data, &extra)?))
        }
        Attributes::None => Ok(Cow::Owned(vec![vec![0.0; chunk.len()]; info.schema.dims.len()])),
    }
}
