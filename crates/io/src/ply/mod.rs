//! Stanford PLY: ascii, binary_little_endian and binary_big_endian.
//!
//! The vertex element is the point cloud: `x`, `y`, `z` plus any scalar properties, kept through a round trip.
//! Other elements (faces, edges...) are listed in the [`PlyHeader`]; point reading skips them and says so, mesh
//! reading ([`crate::mesh`]) takes the faces. Binary files are read through `memmap2`.

use std::fs::File;
use std::io::{BufRead, BufReader, Cursor, Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use crate::chunk::{Attributes, PointChunk};
use crate::error::{Error, Location, Result};
use crate::format::Format;
use crate::las::columns;
use crate::output::Output;
use crate::schema::{Dimension, ScalarType, Schema};
use crate::sink::PointSink;
use crate::source::{PointSource, SourceInfo};

pub mod header;

pub use header::{read_header, PlyElement, PlyEncoding, PlyHeader, PlyProperty, PropertyKind};

/// Where each vertex field sits in a binary row, and where its value goes.
#[derive(Debug, Clone)]
struct VertexLayout {
    record_len: usize,
    /// (offset, type) of x, y, z.
    xyz: [(usize, ScalarType); 3],
    /// (offset, type) of every other property, in schema order.
    dims: Vec<(usize, ScalarType)>,
    /// For ascii rows: the column of x, y, z, and of each dimension.
    xyz_col: [usize; 3],
    dim_col: Vec<usize>,
    ncols: usize,
}

fn vertex_layout(path: &Path, header: &PlyHeader) -> Result<(usize, VertexLayout, Schema)> {
    let vi = header
        .elements
        .iter()
        .position(|e| e.name == "vertex")
        .ok_or_else(|| Error::malformed(path, Location::Line(1), "no 'vertex' element"))?;
    let vertex = &header.elements[vi];
    let mut offset = 0usize;
    let mut xyz = [None; 3];
    let mut xyz_col = [0usize; 3];
    let mut dims = Vec::new();
    let mut dim_col = Vec::new();
    let mut schema_dims = Vec::new();
    for (col, p) in vertex.properties.iter().enumerate() {
        let PropertyKind::Scalar(ty) = p.kind else {
            return Err(Error::unsupported(
                path,
                format!("list property '{}' in the vertex element", p.name),
            ));
        };
        match p.name.as_str() {
            "x" | "y" | "z" => {
                let k = (p.name.as_bytes()[0] - b'x') as usize;
                xyz[k] = Some((offset, ty));
                xyz_col[k] = col;
            }
            _ => {
                dims.push((offset, ty));
                dim_col.push(col);
                schema_dims.push(Dimension::new(p.name.clone(), ty));
            }
        }
        offset += ty.size();
    }
    let [Some(x), Some(y), Some(z)] = xyz else {
        return Err(Error::malformed(
            path,
            Location::Line(1),
            "the vertex element lacks x, y or z",
        ));
    };
    let xyz_ty = if [x.1, y.1, z.1].contains(&ScalarType::F64) {
        ScalarType::F64
    } else {
        x.1
    };
    let layout = VertexLayout {
        record_len: offset,
        xyz: [x, y, z],
        dims,
        xyz_col,
        dim_col,
        ncols: vertex.properties.len(),
    };
    Ok((
        vi,
        layout,
        Schema {
            xyz: xyz_ty,
            dims: schema_dims,
        },
    ))
}

enum Body {
    /// A whole binary body in memory (memory-mapped file, or bytes), with the read position.
    Slice {
        bytes: Box<dyn AsRef<[u8]> + Send>,
        pos: usize,
    },
    /// A binary stream (stdin).
    Stream {
        input: Box<dyn BufRead + Send>,
        buf: Vec<u8>,
    },
    /// Text rows.
    Ascii {
        input: Box<dyn BufRead + Send>,
        line: u64,
        buf: String,
    },
}

/// Reads the vertices of a PLY file in chunks.
pub struct PlySource {
    info: SourceInfo,
    layout: VertexLayout,
    body: Body,
    big_endian: bool,
    next: u64,
    total: u64,
    /// Whether the vertex element is the last one (so trailing data can be checked).
    vertex_last: bool,
}

impl PlySource {
    /// Opens a PLY file (binary bodies are memory-mapped).
    pub fn open(path: &Path) -> Result<PlySource> {
        let file = File::open(path).map_err(|e| Error::io(path, e))?;
        let mut reader = BufReader::new(file);
        let header = read_header(path, &mut reader)?;
        if header.encoding == PlyEncoding::Ascii {
            reader
                .seek(SeekFrom::Start(header.len))
                .map_err(|e| Error::io(path, e))?;
            return PlySource::with_body(path, header, BodyInput::Stream(Box::new(reader)));
        }
        let file = reader.into_inner();
        // SAFETY: the map is read-only; a file truncated by another process while we read it is the one hazard
        // memmap carries, accepted as every mmap-based reader does.
        let map = unsafe { memmap2::Mmap::map(&file) }.map_err(|e| Error::io(path, e))?;
        PlySource::with_body(path, header, BodyInput::Bytes(Box::new(map)))
    }

    /// Reads PLY from a stream (stdin): ascii, or binary with the vertex element first.
    pub fn from_reader(path: &Path, mut input: Box<dyn BufRead + Send>) -> Result<PlySource> {
        let header = read_header(path, &mut input)?;
        PlySource::with_body(path, header, BodyInput::Stream(input))
    }

    /// Reads PLY held in memory (tests, fuzzing).
    pub fn from_bytes(path: &Path, bytes: Vec<u8>) -> Result<PlySource> {
        let header = read_header(path, &mut Cursor::new(&bytes))?;
        PlySource::with_body(path, header, BodyInput::Bytes(Box::new(bytes)))
    }

    fn with_body(path: &Path, header: PlyHeader, input: BodyInput) -> Result<PlySource> {
        let (vi, layout, schema) = vertex_layout(path, &header)?;
        let total = header.elements[vi].count;
        let big_endian = header.encoding == PlyEncoding::BinaryBigEndian;
        let preceding = &header.elements[..vi];
        let vertex_last = vi + 1 == header.elements.len();
        let body = match (header.encoding, input) {
            (PlyEncoding::Ascii, BodyInput::Stream(mut input)) => {
                let mut line = header.lines;
                skip_ascii_rows(path, &mut *input, preceding, &mut line)?;
                Body::Ascii {
                    input,
                    line,
                    buf: String::new(),
                }
            }
            (PlyEncoding::Ascii, BodyInput::Bytes(bytes)) => {
                let start = header.len as usize;
                let mut input: Box<dyn BufRead + Send> = Box::new(Cursor::new(OwnedSlice { bytes, start }));
                let mut line = header.lines;
                skip_ascii_rows(path, &mut *input, preceding, &mut line)?;
                Body::Ascii {
                    input,
                    line,
                    buf: String::new(),
                }
            }
            (_, BodyInput::Bytes(bytes)) => {
                let mut pos = header.len as usize;
                let all = (*bytes).as_ref();
                for e in preceding {
                    pos = skip_binary_rows(path, all, pos, e, big_endian)?;
                }
                Body::Slice { bytes, pos }
            }
            (_, BodyInput::Stream(input)) => {
                if !preceding.is_empty() {
                    return Err(Error::unsupported(
                        path,
                        "binary PLY on stdin must have the vertex element first",
                    ));
                }
                Body::Stream { input, buf: Vec::new() }
            }
        };
        let info = SourceInfo {
            path: path.to_path_buf(),
            format: Format::Ply,
            point_count: Some(total),
            schema,
            las_header: None,
            ply: Some(header),
        };
        Ok(PlySource {
            info,
            layout,
            body,
            big_endian,
            next: 0,
            total,
            vertex_last,
        })
    }
}

enum BodyInput {
    Bytes(Box<dyn AsRef<[u8]> + Send>),
    Stream(Box<dyn BufRead + Send>),
}

/// The tail of an owned byte buffer, as a `Cursor` target.
struct OwnedSlice {
    bytes: Box<dyn AsRef<[u8]> + Send>,
    start: usize,
}

impl AsRef<[u8]> for OwnedSlice {
    fn as_ref(&self) -> &[u8] {
        &(*self.bytes).as_ref()[self.start..]
    }
}

fn skip_ascii_rows(path: &Path, input: &mut dyn BufRead, elements: &[PlyElement], line: &mut u64) -> Result<()> {
    let mut buf = Vec::new();
    for e in elements {
        for _ in 0..e.count {
            buf.clear();
            *line += 1;
            if input.read_until(b'\n', &mut buf).map_err(|err| Error::io(path, err))? == 0 {
                return Err(Error::truncated(
                    path,
                    Location::Line(*line),
                    format!("expected a '{}' row", e.name),
                ));
            }
        }
    }
    Ok(())
}

/// Returns the position after `e`'s rows starting at `pos`.
pub(crate) fn skip_binary_rows(path: &Path, all: &[u8], pos: usize, e: &PlyElement, be: bool) -> Result<usize> {
    let truncated = |at: usize| {
        Error::truncated(
            path,
            Location::Byte(at as u64),
            format!("expected {} '{}' rows", e.count, e.name),
        )
    };
    if let Some(size) = e.fixed_size() {
        let need = (e.count as u128) * (size as u128);
        if (all.len() - pos) as u128 >= need {
            return Ok(pos + need as usize);
        }
        return Err(truncated(all.len()));
    }
    let mut pos = pos;
    for _ in 0..e.count {
        for p in &e.properties {
            match p.kind {
                PropertyKind::Scalar(t) => pos += t.size(),
                PropertyKind::List { count, item } => {
                    if all.len() < pos + count.size() {
                        return Err(truncated(all.len()));
                    }
                    let n = count.decode(&all[pos..], be);
                    if n < 0.0 {
                        return Err(Error::malformed(
                            path,
                            Location::Byte(pos as u64),
                            "negative list length",
                        ));
                    }
                    pos += count.size() + n as usize * item.size();
                }
            }
            if pos > all.len() {
                return Err(truncated(all.len()));
            }
        }
    }
    Ok(pos)
}

impl PointSource for PlySource {
    fn info(&self) -> &SourceInfo {
        &self.info
    }

    fn read_chunk(&mut self, max_points: usize, chunk: &mut PointChunk) -> Result<usize> {
        let n = (max_points as u64).min(self.total - self.next) as usize;
        chunk.index.clear();
        chunk.xyz.clear();
        let mut cols = match std::mem::take(&mut chunk.attributes) {
            Attributes::Columns(c) if c.len() == self.layout.dims.len() => c,
            _ => vec![Vec::new(); self.layout.dims.len()],
        };
        cols.iter_mut().for_each(Vec::clear);
        let path = self.info.path.clone();
        let first = self.next;
        match &mut self.body {
            Body::Slice { bytes, pos } => {
                let all = (**bytes).as_ref();
                let need = n * self.layout.record_len;
                if all.len() - *pos < need {
                    let whole = (all.len() - *pos) / self.layout.record_len.max(1);
                    return Err(Error::truncated(
                        &path,
                        Location::Byte(all.len() as u64),
                        format!(
                            "the header declares {} vertices, the body holds {}",
                            self.total,
                            first + whole as u64
                        ),
                    ));
                }
                decode_binary(
                    &self.layout,
                    &all[*pos..*pos + need],
                    self.big_endian,
                    first,
                    &path,
                    chunk,
                    &mut cols,
                )?;
                *pos += need;
                if self.vertex_last && first + n as u64 == self.total {
                    let rest = &all[*pos..];
                    if rest.len() >= self.layout.record_len.max(1) && !rest.iter().all(u8::is_ascii_whitespace) {
                        return Err(Error::malformed(
                            &path,
                            Location::Byte(*pos as u64),
                            format!(
                                "{} bytes follow the {} vertices the header declares",
                                rest.len(),
                                self.total
                            ),
                        ));
                    }
                }
            }
            Body::Stream { input, buf } => {
                buf.resize(n * self.layout.record_len, 0);
                let offset = self.info.ply.as_ref().map_or(0, |h| h.len) + first * self.layout.record_len as u64;
                if let Err(e) = input.read_exact(buf) {
                    return Err(if e.kind() == std::io::ErrorKind::UnexpectedEof {
                        Error::truncated(
                            &path,
                            Location::Byte(offset),
                            format!("the header declares {} vertices", self.total),
                        )
                    } else {
                        Error::io(&path, e)
                    });
                }
                decode_binary(&self.layout, buf, self.big_endian, first, &path, chunk, &mut cols)?;
            }
            Body::Ascii { input, line, buf } => {
                for i in 0..n {
                    buf.clear();
                    *line += 1;
                    let got = input.read_line(buf).map_err(|e| match e.kind() {
                        std::io::ErrorKind::InvalidData => Error::malformed(&path, Location::Line(*line), "not UTF-8"),
                        _ => Error::io(&path, e),
                    })?;
                    if got == 0 {
                        return Err(Error::truncated(
                            &path,
                            Location::Line(*line),
                            format!(
                                "the header declares {} vertices, the body holds {}",
                                self.total,
                                first + i as u64
                            ),
                        ));
                    }
                    parse_ascii_row(&self.layout, buf, *line, first + i as u64, &path, chunk, &mut cols)?;
                }
                if self.vertex_last && first + n as u64 == self.total {
                    loop {
                        buf.clear();
                        *line += 1;
                        if input.read_line(buf).map_err(|e| Error::io(&path, e))? == 0 {
                            break;
                        }
                        if !buf.trim().is_empty() {
                            return Err(Error::malformed(
                                &path,
                                Location::Line(*line),
                                format!("data after the {} vertices the header declares", self.total),
                            ));
                        }
                    }
                }
            }
        }
        chunk.index.extend(first..first + n as u64);
        self.next += n as u64;
        chunk.attributes = Attributes::Columns(cols);
        Ok(n)
    }
}

fn decode_binary(
    layout: &VertexLayout,
    body: &[u8],
    be: bool,
    first: u64,
    path: &Path,
    chunk: &mut PointChunk,
    cols: &mut [Vec<f64>],
) -> Result<()> {
    let rl = layout.record_len;
    chunk.xyz.reserve(body.len() / rl.max(1));
    let [(ox, tx), (oy, ty), (oz, tz)] = layout.xyz;
    for (i, rec) in body.chunks_exact(rl).enumerate() {
        let p = [
            tx.decode(&rec[ox..], be),
            ty.decode(&rec[oy..], be),
            tz.decode(&rec[oz..], be),
        ];
        if !(p[0].is_finite() && p[1].is_finite() && p[2].is_finite()) {
            let value = p.into_iter().find(|v| !v.is_finite()).unwrap_or(f64::NAN);
            return Err(Error::NonFinite {
                path: path.to_path_buf(),
                location: Location::Point(first + i as u64),
                index: first + i as u64,
                value,
            });
        }
        chunk.xyz.push(p);
    }
    // Column by column, so that each inner loop is specialised to one type.
    for (c, &(o, t)) in cols.iter_mut().zip(&layout.dims) {
        extend_column(c, body, rl, o, t, be);
    }
    Ok(())
}

fn extend_column(col: &mut Vec<f64>, body: &[u8], rl: usize, o: usize, ty: ScalarType, be: bool) {
    macro_rules! go {
        ($t:ty, $n:expr) => {
            col.extend(body.chunks_exact(rl).map(|r| {
                let mut a = [0u8; $n];
                a.copy_from_slice(&r[o..o + $n]);
                (if be {
                    <$t>::from_be_bytes(a)
                } else {
                    <$t>::from_le_bytes(a)
                }) as f64
            }))
        };
    }
    match ty {
        ScalarType::I8 => go!(i8, 1),
        ScalarType::U8 => go!(u8, 1),
        ScalarType::I16 => go!(i16, 2),
        ScalarType::U16 => go!(u16, 2),
        ScalarType::I32 => go!(i32, 4),
        ScalarType::U32 => go!(u32, 4),
        ScalarType::F32 => go!(f32, 4),
        ScalarType::F64 => go!(f64, 8),
    }
}

fn parse_ascii_row(
    layout: &VertexLayout,
    text: &str,
    line: u64,
    index: u64,
    path: &Path,
    chunk: &mut PointChunk,
    cols: &mut [Vec<f64>],
) -> Result<()> {
    let mut values = [0f64; 64];
    let mut heap = Vec::new();
    let vals: &mut [f64] = if layout.ncols <= 64 {
        &mut values[..layout.ncols]
    } else {
        heap.resize(layout.ncols, 0.0);
        &mut heap
    };
    let mut words = text.split_ascii_whitespace();
    for (k, v) in vals.iter_mut().enumerate() {
        let w = words.next().ok_or_else(|| {
            Error::malformed(
                path,
                Location::Line(line),
                format!("expected {} values, found {k}", layout.ncols),
            )
        })?;
        *v = w
            .parse::<f64>()
            .map_err(|_| Error::malformed(path, Location::Line(line), format!("'{w}' is not a number")))?;
    }
    if words.next().is_some() {
        return Err(Error::malformed(
            path,
            Location::Line(line),
            format!("more than {} values", layout.ncols),
        ));
    }
    // Values typed float are rounded to f32 as a binary file would hold them.
    for (k, &(_, ty)) in layout.xyz.iter().enumerate() {
        if ty == ScalarType::F32 {
            vals[layout.xyz_col[k]] = vals[layout.xyz_col[k]] as f32 as f64;
        }
    }
    for (k, &(_, ty)) in layout.dims.iter().enumerate() {
        if ty == ScalarType::F32 {
            vals[layout.dim_col[k]] = vals[layout.dim_col[k]] as f32 as f64;
        }
    }
    let p = layout.xyz_col.map(|c| vals[c]);
    if let Some(&value) = p.iter().find(|v| !v.is_finite()) {
        return Err(Error::NonFinite {
            path: path.to_path_buf(),
            location: Location::Line(line),
            index,
            value,
        });
    }
    for (k, &(_, ty)) in layout.dims.iter().enumerate() {
        let v = vals[layout.dim_col[k]];
        if !ty.is_float() && !ty.holds(v) {
            return Err(Error::malformed(
                path,
                Location::Line(line),
                format!("{v} does not fit the {ty} property"),
            ));
        }
        cols[k].push(v);
    }
    chunk.xyz.push(p);
    Ok(())
}

/// Writes a PLY point cloud (the vertex element only) through a temporary file renamed on success, or to stdout.
pub struct PlySink {
    out: Box<dyn WriteSeek>,
    output: Option<Output>,
    path: PathBuf,
    encoding: PlyEncoding,
    source: SourceInfo,
    xyz: ScalarType,
    declared: Option<u64>,
    /// Byte position and width of the padded vertex count when the count was not known up front.
    count_field: Option<(u64, usize)>,
    written: u64,
    buf: Vec<u8>,
    text: String,
}

trait WriteSeek: Write + Send {
    fn seek_to(&mut self, pos: u64) -> std::io::Result<()>;
}

impl<W: Write + Seek + Send> WriteSeek for std::io::BufWriter<W> {
    fn seek_to(&mut self, pos: u64) -> std::io::Result<()> {
        self.seek(SeekFrom::Start(pos)).map(|_| ())
    }
}

struct Stdout(std::io::BufWriter<std::io::Stdout>);

impl Write for Stdout {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.0.write(buf)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.0.flush()
    }
}

impl WriteSeek for Stdout {
    fn seek_to(&mut self, _: u64) -> std::io::Result<()> {
        Err(std::io::Error::new(
            std::io::ErrorKind::Unsupported,
            "stdout cannot seek",
        ))
    }
}

const COUNT_WIDTH: usize = 20;

impl PlySink {
    pub(crate) fn create(path: &Path, source: &SourceInfo, encoding: PlyEncoding) -> Result<PlySink> {
        let (out, output): (Box<dyn WriteSeek>, Option<Output>) = if path == Path::new("-") {
            if source.point_count.is_none() {
                return Err(Error::unsupported(
                    path,
                    "PLY to stdout needs a source that knows its point count",
                ));
            }
            (
                Box::new(Stdout(std::io::BufWriter::with_capacity(1 << 20, std::io::stdout()))),
                None,
            )
        } else {
            let output = Output::create(path)?;
            (
                Box::new(std::io::BufWriter::with_capacity(1 << 20, output.file()?)),
                Some(output),
            )
        };
        let xyz = match source.schema.xyz {
            ScalarType::F32 => ScalarType::F32,
            _ => ScalarType::F64,
        };
        let mut sink = PlySink {
            out,
            output,
            path: path.to_path_buf(),
            encoding,
            source: source.clone(),
            xyz,
            declared: source.point_count,
            count_field: None,
            written: 0,
            buf: Vec::new(),
            text: String::new(),
        };
        sink.write_header()?;
        Ok(sink)
    }

    fn write_header(&mut self) -> Result<()> {
        let mut h = String::new();
        h.push_str("ply\n");
        h.push_str(&format!("format {} 1.0\n", self.encoding.name()));
        h.push_str("comment written by pointclean\n");
        if let Some(ply) = &self.source.ply {
            for c in &ply.comments {
                if c != "written by pointclean" {
                    h.push_str(&format!("comment {c}\n"));
                }
            }
            for o in &ply.obj_info {
                h.push_str(&format!("obj_info {o}\n"));
            }
        }
        match self.declared {
            Some(n) => h.push_str(&format!("element vertex {n}\n")),
            None => {
                h.push_str("element vertex ");
                self.count_field = Some((h.len() as u64, COUNT_WIDTH));
                h.push_str(&format!("{:>COUNT_WIDTH$}\n", 0));
            }
        }
        for axis in ["x", "y", "z"] {
            h.push_str(&format!("property {} {axis}\n", self.xyz.ply_name()));
        }
        for d in &self.source.schema.dims {
            h.push_str(&format!("property {} {}\n", d.ty.ply_name(), d.name));
        }
        h.push_str("end_header\n");
        self.out.write_all(h.as_bytes()).map_err(|e| Error::io(&self.path, e))
    }
}

impl PointSink for PlySink {
    fn write_chunk(&mut self, chunk: &PointChunk) -> Result<()> {
        let cols = columns(&self.source, chunk)?;
        let dims = &self.source.schema.dims;
        self.buf.clear();
        match self.encoding {
            PlyEncoding::Ascii => {
                self.text.clear();
                for (i, p) in chunk.xyz.iter().enumerate() {
                    for (k, v) in p.iter().enumerate() {
                        if k > 0 {
                            self.text.push(' ');
                        }
                        self.xyz.write_text(*v, &mut self.text);
                    }
                    for (d, c) in dims.iter().zip(cols.iter()) {
                        self.text.push(' ');
                        d.ty.write_text(c[i], &mut self.text);
                    }
                    self.text.push('\n');
                }
                self.buf.extend_from_slice(self.text.as_bytes());
            }
            enc => {
                let be = enc == PlyEncoding::BinaryBigEndian;
                for (i, p) in chunk.xyz.iter().enumerate() {
                    for v in p {
                        self.xyz.encode(*v, be, &mut self.buf);
                    }
                    for (d, c) in dims.iter().zip(cols.iter()) {
                        d.ty.encode(c[i], be, &mut self.buf);
                    }
                }
            }
        }
        self.out.write_all(&self.buf).map_err(|e| Error::io(&self.path, e))?;
        self.written += chunk.len() as u64;
        Ok(())
    }

    fn finish(mut self: Box<Self>) -> Result<u64> {
        if let Some(n) = self.declared {
            if n != self.written {
                return Err(Error::malformed(
                    &self.path,
                    Location::Point(self.written),
                    format!("{} points written, the header declares {n}", self.written),
                ));
            }
        }
        if let Some((pos, width)) = self.count_field {
            self.out.seek_to(pos).map_err(|e| Error::io(&self.path, e))?;
            let field = format!("{:>width$}", self.written);
            self.out
                .write_all(field.as_bytes())
                .map_err(|e| Error::io(&self.path, e))?;
        }
        self.out.flush().map_err(|e| Error::io(&self.path, e))?;
        drop(self.out);
        if let Some(output) = self.output.take() {
            output.commit()?;
        }
        Ok(self.written)
    }
}
