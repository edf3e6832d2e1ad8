//! Text point clouds: `x y z [more columns]`, separated by whitespace or commas, `#` starting a comment.
//!
//! Extra columns are kept as `f64` attributes. Their names come from a header line (`x y z nx ny nz`, or
//! `# x y z ...` as this crate writes it); without one they are called `field4`, `field5`... (1-based columns).

use std::fs::File;
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};

use crate::chunk::{Attributes, PointChunk};
use crate::error::{Error, Location, Result};
use crate::format::Format;
use crate::las::columns;
use crate::output::Output;
use crate::schema::{Dimension, ScalarType, Schema};
use crate::sink::PointSink;
use crate::source::{PointSource, SourceInfo};

/// Reads a text point cloud line by line.
pub struct XyzSource {
    input: Box<dyn BufRead + Send>,
    info: SourceInfo,
    ncols: usize,
    line: u64,
    next: u64,
    /// The first data row, read while detecting the columns.
    pending: Option<(u64, String)>,
    buf: String,
}

fn split(line: &str) -> impl Iterator<Item = &str> {
    line.split(|c: char| c.is_ascii_whitespace() || c == ',' || c == ';')
        .filter(|w| !w.is_empty())
}

fn strip_comment(line: &str) -> &str {
    line.split('#').next().unwrap_or("")
}

impl XyzSource {
    /// Opens a text file.
    pub fn open(path: &Path) -> Result<XyzSource> {
        let file = File::open(path).map_err(|e| Error::io(path, e))?;
        XyzSource::from_reader(path, Box::new(BufReader::with_capacity(1 << 20, file)))
    }

    /// Reads text from any stream (stdin, bytes in memory).
    pub fn from_reader(path: &Path, mut input: Box<dyn BufRead + Send>) -> Result<XyzSource> {
        let mut line = 0u64;
        let mut names: Option<Vec<String>> = None;
        let mut buf = String::new();
        let pending = loop {
            buf.clear();
            line += 1;
            if read_line(path, &mut *input, &mut buf, line)? == 0 {
                break None;
            }
            let trimmed = buf.trim();
            if let Some(comment) = trimmed.strip_prefix('#').or_else(|| trimmed.strip_prefix("//")) {
                let words: Vec<String> = split(comment).map(str::to_string).collect();
                if words.len() >= 3 && words[..3].iter().map(|w| w.to_ascii_lowercase()).eq(["x", "y", "z"]) {
                    names = Some(words);
                }
                continue;
            }
            let data = strip_comment(trimmed);
            let words: Vec<&str> = split(data).collect();
            if words.is_empty() {
                continue;
            }
            if words.iter().any(|w| w.parse::<f64>().is_err()) {
                if words.len() >= 3
                    && words[..3].iter().map(|w| w.to_ascii_lowercase()).eq(["x", "y", "z"])
                    && names.is_none()
                    && line == 1
                {
                    names = Some(words.iter().map(|w| w.to_string()).collect());
                    continue;
                }
                let bad = words.iter().find(|w| w.parse::<f64>().is_err()).unwrap_or(&"");
                return Err(Error::malformed(
                    path,
                    Location::Line(line),
                    format!("'{bad}' is not a number"),
                ));
            }
            break Some((line, buf.clone()));
        };
        let ncols = match (&pending, &names) {
            (Some((_, row)), _) => split(strip_comment(row)).count(),
            (None, Some(n)) => n.len(),
            (None, None) => 3,
        };
        if ncols < 3 {
            let l = pending.as_ref().map_or(line, |p| p.0);
            return Err(Error::malformed(
                path,
                Location::Line(l),
                format!("{ncols} columns; x y z needs at least 3"),
            ));
        }
        let names = match names {
            Some(n) if n.len() == ncols => n[3..].to_vec(),
            _ => (4..=ncols).map(|c| format!("field{c}")).collect(),
        };
        let schema = Schema {
            xyz: ScalarType::F64,
            dims: names.into_iter().map(|n| Dimension::new(n, ScalarType::F64)).collect(),
        };
        let format = if Format::from_extension(path) == Some(Format::Csv) {
            Format::Csv
        } else {
            Format::Xyz
        };
        let info = SourceInfo {
            path: path.to_path_buf(),
            format,
            point_count: None,
            schema,
            las_header: None,
            ply: None,
        };
        Ok(XyzSource {
            input,
            info,
            ncols,
            line,
            next: 0,
            pending,
            buf,
        })
    }

    fn parse_row(&self, text: &str, line: u64, chunk: &mut PointChunk, cols: &mut [Vec<f64>]) -> Result<bool> {
        let path = &self.info.path;
        let mut n = 0usize;
        let mut xyz = [0f64; 3];
        for w in split(strip_comment(text)) {
            if n == self.ncols {
                return Err(Error::malformed(
                    path,
                    Location::Line(line),
                    format!("more than {} columns", self.ncols),
                ));
            }
            let v = w
                .parse::<f64>()
                .map_err(|_| Error::malformed(path, Location::Line(line), format!("'{w}' is not a number")))?;
            if n < 3 {
                if !v.is_finite() {
                    return Err(Error::NonFinite {
                        path: path.clone(),
                        location: Location::Line(line),
                        index: self.next + chunk.len() as u64,
                        value: v,
                    });
                }
                xyz[n] = v;
            } else {
                cols[n - 3].push(v);
            }
            n += 1;
        }
        if n == 0 {
            return Ok(false);
        }
        if n != self.ncols {
            for c in cols[..n.saturating_sub(3)].iter_mut() {
                c.pop();
            }
            return Err(Error::malformed(
                path,
                Location::Line(line),
                format!("{n} columns, expected {}", self.ncols),
            ));
        }
        chunk.xyz.push(xyz);
        Ok(true)
    }
}

fn read_line(path: &Path, input: &mut dyn BufRead, buf: &mut String, line: u64) -> Result<usize> {
    input.read_line(buf).map_err(|e| match e.kind() {
        std::io::ErrorKind::InvalidData => Error::malformed(path, Location::Line(line), "not UTF-8 text"),
        _ => Error::io(path, e),
    })
}

impl PointSource for XyzSource {
    fn info(&self) -> &SourceInfo {
        &self.info
    }

    fn read_chunk(&mut self, max_points: usize, chunk: &mut PointChunk) -> Result<usize> {
        chunk.index.clear();
        chunk.xyz.clear();
        let ndims = self.ncols - 3;
        let mut cols = match std::mem::take(&mut chunk.attributes) {
            Attributes::Columns(c) if c.len() == ndims => c,
            _ => vec![Vec::new(); ndims],
        };
        cols.iter_mut().for_each(Vec::clear);
        if let Some((line, row)) = self.pending.take() {
            self.parse_row(&row, line, chunk, &mut cols)?;
        }
        let mut buf = std::mem::take(&mut self.buf);
        while chunk.len() < max_points {
            buf.clear();
            self.line += 1;
            if read_line(&self.info.path, &mut *self.input, &mut buf, self.line)? == 0 {
                break;
            }
            if buf.trim_start().starts_with("//") {
                continue;
            }
            self.parse_row(&buf, self.line, chunk, &mut cols)?;
        }
        self.buf = buf;
        let n = chunk.len();
        chunk.index.extend(self.next..self.next + n as u64);
        self.next += n as u64;
        chunk.attributes = Attributes::Columns(cols);
        Ok(n)
    }
}

/// Writes text points: space-separated (`.xyz`) or comma-separated with a header row (`.csv`).
pub struct XyzSink {
    out: Box<dyn Write + Send>,
    output: Option<Output>,
    path: PathBuf,
    source: SourceInfo,
    sep: char,
    written: u64,
    text: String,
}

impl XyzSink {
    pub(crate) fn create(path: &Path, source: &SourceInfo, csv: bool) -> Result<XyzSink> {
        let (out, output): (Box<dyn Write + Send>, Option<Output>) = if path == Path::new("-") {
            (
                Box::new(std::io::BufWriter::with_capacity(1 << 20, std::io::stdout())),
                None,
            )
        } else {
            let output = Output::create(path)?;
            (
                Box::new(std::io::BufWriter::with_capacity(1 << 20, output.file()?)),
                Some(output),
            )
        };
        let sep = if csv { ',' } else { ' ' };
        let mut sink = XyzSink {
            out,
            output,
            path: path.to_path_buf(),
            source: source.clone(),
            sep,
            written: 0,
            text: String::new(),
        };
        let dims = &sink.source.schema.dims;
        if csv || !dims.is_empty() {
            let mut h = String::from(if csv { "" } else { "# " });
            h.push_str(&["x", "y", "z"].join(&sep.to_string()));
            for d in dims {
                h.push(sep);
                h.push_str(&d.name);
            }
            h.push('\n');
            sink.out.write_all(h.as_bytes()).map_err(|e| Error::io(path, e))?;
        }
        Ok(sink)
    }
}

impl PointSink for XyzSink {
    fn write_chunk(&mut self, chunk: &PointChunk) -> Result<()> {
        let cols = columns(&self.source, chunk)?;
        self.text.clear();
        for (i, p) in chunk.xyz.iter().enumerate() {
            for (k, v) in p.iter().enumerate() {
                if k > 0 {
                    self.text.push(self.sep);
                }
                ScalarType::F64.write_text(*v, &mut self.text);
            }
            for (d, c) in self.source.schema.dims.iter().zip(cols.iter()) {
                self.text.push(self.sep);
                d.ty.write_text(c[i], &mut self.text);
            }
            self.text.push('\n');
        }
        self.out
            .write_all(self.text.as_bytes())
            .map_err(|e| Error::io(&self.path, e))?;
        self.written += chunk.len() as u64;
        Ok(())
    }

    fn finish(mut self: Box<Self>) -> Result<u64> {
        self.out.flush().map_err(|e| Error::io(&self.path, e))?;
        drop(self.out);
        if let Some(output) = self.output.take() {
            output.commit()?;
        }
        Ok(self.written)
    }
}
