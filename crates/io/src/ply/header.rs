//! The PLY header: encoding, elements and their properties, comments; parsed once, shared by the point reader
//! ([`super::PlySource`]) and the mesh reader ([`crate::mesh`]).

use std::io::{BufRead, Read};
use std::path::Path;

use crate::error::{Error, Location, Result};
use crate::schema::ScalarType;

/// How the body of a PLY file is encoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum PlyEncoding {
    /// Text, one element row per line.
    Ascii,
    /// Binary, little-endian (the default for writing).
    #[default]
    BinaryLittleEndian,
    /// Binary, big-endian.
    BinaryBigEndian,
}

impl PlyEncoding {
    pub(crate) fn name(self) -> &'static str {
        match self {
            PlyEncoding::Ascii => "ascii",
            PlyEncoding::BinaryLittleEndian => "binary_little_endian",
            PlyEncoding::BinaryBigEndian => "binary_big_endian",
        }
    }
}

/// A property's type: one scalar, or a list with a count type and an item type.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PropertyKind {
    /// One value.
    Scalar(ScalarType),
    /// `property list COUNT ITEM name`.
    List {
        /// Type of the leading count.
        count: ScalarType,
        /// Type of each item.
        item: ScalarType,
    },
}

/// One `property` line.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PlyProperty {
    /// Name.
    pub name: String,
    /// Type.
    pub kind: PropertyKind,
}

/// One `element` with its properties.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PlyElement {
    /// Name (`vertex`, `face`, ...).
    pub name: String,
    /// Declared number of rows.
    pub count: u64,
    /// Properties in row order.
    pub properties: Vec<PlyProperty>,
}

impl PlyElement {
    /// Bytes per row in binary encodings, when every property is a scalar.
    pub(crate) fn fixed_size(&self) -> Option<usize> {
        self.properties
            .iter()
            .map(|p| match p.kind {
                PropertyKind::Scalar(t) => Some(t.size()),
                PropertyKind::List { .. } => None,
            })
            .sum()
    }
}

/// Everything before `end_header`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PlyHeader {
    /// Body encoding.
    pub encoding: PlyEncoding,
    /// Elements in file order.
    pub elements: Vec<PlyElement>,
    /// `comment` lines (without the keyword).
    pub comments: Vec<String>,
    /// `obj_info` lines (without the keyword).
    pub obj_info: Vec<String>,
    /// Length of the header in bytes, `end_header` line included.
    pub len: u64,
    /// Number of header lines, `end_header` included.
    pub lines: u64,
}

impl PlyHeader {
    /// The elements other than `vertex`, which point reading leaves out.
    pub fn dropped_elements(&self) -> impl Iterator<Item = &PlyElement> {
        self.elements.iter().filter(|e| e.name != "vertex")
    }
}

const MAX_HEADER: u64 = 1 << 20;

/// Parses a PLY header from `input`, leaving it positioned at the first body byte.
pub fn read_header(path: &Path, input: &mut dyn BufRead) -> Result<PlyHeader> {
    let mut line = Vec::new();
    let mut len = 0u64;
    let mut lineno = 0u64;
    let mut encoding = None;
    let mut elements: Vec<PlyElement> = Vec::new();
    let mut comments = Vec::new();
    let mut obj_info = Vec::new();
    loop {
        line.clear();
        let n = (&mut *input)
            .take(MAX_HEADER - len + 1)
            .read_until(b'\n', &mut line)
            .map_err(|e| Error::io(path, e))?;
        lineno += 1;
        len += n as u64;
        if n == 0 {
            return Err(Error::truncated(
                path,
                Location::Line(lineno),
                "the header has no end_header line",
            ));
        }
        if len > MAX_HEADER {
            return Err(Error::malformed(
                path,
                Location::Line(lineno),
                "header longer than 1 MiB",
            ));
        }
        let text = std::str::from_utf8(&line)
            .map_err(|_| Error::malformed(path, Location::Line(lineno), "header line is not UTF-8"))?
            .trim_end_matches(['\n', '\r']);
        let mut words = text.split_ascii_whitespace();
        let keyword = words.next().unwrap_or("");
        if lineno == 1 {
            if text.trim() != "ply" {
                return Err(Error::malformed(path, Location::Line(1), "does not start with 'ply'"));
            }
            continue;
        }
        let bad = |msg: &str| Error::malformed(path, Location::Line(lineno), format!("{msg}: '{text}'"));
        match keyword {
            "format" => {
                encoding = Some(match (words.next(), words.next()) {
                    (Some("ascii"), Some("1.0")) => PlyEncoding::Ascii,
                    (Some("binary_little_endian"), Some("1.0")) => PlyEncoding::BinaryLittleEndian,
                    (Some("binary_big_endian"), Some("1.0")) => PlyEncoding::BinaryBigEndian,
                    _ => return Err(bad("unknown format line")),
                });
            }
            "comment" => comments.push(text.get(8..).unwrap_or("").to_string()),
            "obj_info" => obj_info.push(text.get(9..).unwrap_or("").to_string()),
            "element" => {
                let (Some(name), Some(count), None) = (words.next(), words.next(), words.next()) else {
                    return Err(bad("expected 'element NAME COUNT'"));
                };
                let count = count.parse::<u64>().map_err(|_| bad("element count is not a number"))?;
                elements.push(PlyElement {
                    name: name.to_string(),
                    count,
                    properties: Vec::new(),
                });
            }
            "property" => {
                let Some(element) = elements.last_mut() else {
                    return Err(bad("property before any element"));
                };
                let ty = |w: Option<&str>| -> Result<ScalarType> {
                    let w = w.ok_or_else(|| bad("property without a type"))?;
                    ScalarType::from_ply(w).ok_or_else(|| Error::UnknownPlyType {
                        path: path.to_path_buf(),
                        location: Location::Line(lineno),
                        ty: w.to_string(),
                    })
                };
                let first = words.next();
                let kind = if first == Some("list") {
                    let count = ty(words.next())?;
                    let item = ty(words.next())?;
                    if count.is_float() {
                        return Err(bad("list count type must be an integer"));
                    }
                    PropertyKind::List { count, item }
                } else {
                    PropertyKind::Scalar(ty(first)?)
                };
                let (Some(name), None) = (words.next(), words.next()) else {
                    return Err(bad("expected 'property TYPE NAME'"));
                };
                if element.properties.iter().any(|p| p.name == name) {
                    return Err(bad("duplicate property"));
                }
                element.properties.push(PlyProperty {
                    name: name.to_string(),
                    kind,
                });
            }
            "end_header" => break,
            "" => {}
            _ => return Err(bad("unknown header keyword")),
        }
    }
    let encoding = encoding.ok_or_else(|| Error::malformed(path, Location::Line(2), "no format line"))?;
    Ok(PlyHeader {
        encoding,
        elements,
        comments,
        obj_info,
        len,
        lines: lineno,
    })
}
