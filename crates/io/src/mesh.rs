//! Triangle meshes (training data is sampled from them): OBJ, OFF, PLY with faces, binary and ascii STL.

use std::collections::HashMap;
use std::path::Path;

use crate::error::{Error, Location, Result};
use crate::ply::header::{read_header, PlyEncoding, PropertyKind};
use crate::ply::skip_binary_rows;

/// Vertices and triangles (polygons are split into fans).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Mesh {
    /// Vertex positions.
    pub vertices: Vec<[f64; 3]>,
    /// Vertex indices of each triangle, all `< vertices.len()`.
    pub triangles: Vec<[u32; 3]>,
}

/// A mesh file format.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MeshFormat {
    /// Wavefront OBJ.
    Obj,
    /// Object File Format.
    Off,
    /// PLY with a face element.
    Ply,
    /// STL, binary or ascii.
    Stl,
}

impl MeshFormat {
    /// The mesh format an extension names.
    pub fn from_extension(path: &Path) -> Option<MeshFormat> {
        let ext = path.extension()?.to_str()?.to_ascii_lowercase();
        Some(match ext.as_str() {
            "obj" => MeshFormat::Obj,
            "off" => MeshFormat::Off,
            "ply" => MeshFormat::Ply,
            "stl" => MeshFormat::Stl,
            _ => return None,
        })
    }
}

impl Mesh {
    /// Reads a mesh, its format taken from the extension.
    pub fn read(path: &Path) -> Result<Mesh> {
        let format = MeshFormat::from_extension(path).ok_or_else(|| Error::UnknownFormat {
            path: path.to_path_buf(),
            reason: "not a mesh extension (obj, off, ply, stl)".into(),
        })?;
        let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
        Mesh::from_bytes(path, &bytes, format)
    }

    /// Parses a mesh held in memory; `path` only names it in errors.
    pub fn from_bytes(path: &Path, bytes: &[u8], format: MeshFormat) -> Result<Mesh> {
        let mesh = match format {
            MeshFormat::Obj => parse_obj(path, bytes)?,
            MeshFormat::Off => parse_off(path, bytes)?,
            MeshFormat::Ply => parse_ply(path, bytes)?,
            MeshFormat::Stl => parse_stl(path, bytes)?,
        };
        Ok(mesh)
    }

    /// Total surface area.
    pub fn area(&self) -> f64 {
        self.triangles
            .iter()
            .map(|t| {
                triangle_area(
                    self.vertices[t[0] as usize],
                    self.vertices[t[1] as usize],
                    self.vertices[t[2] as usize],
                )
            })
            .sum()
    }
}

/// Area of a triangle.
pub fn triangle_area(a: [f64; 3], b: [f64; 3], c: [f64; 3]) -> f64 {
    let u = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
    let v = [c[0] - a[0], c[1] - a[1], c[2] - a[2]];
    let n = [
        u[1] * v[2] - u[2] * v[1],
        u[2] * v[0] - u[0] * v[2],
        u[0] * v[1] - u[1] * v[0],
    ];
    0.5 * (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt()
}

fn text<'a>(path: &Path, bytes: &'a [u8]) -> Result<&'a str> {
    std::str::from_utf8(bytes)
        .map_err(|e| Error::malformed(path, Location::Byte(e.valid_up_to() as u64), "not UTF-8 text"))
}

fn number(path: &Path, line: u64, w: &str) -> Result<f64> {
    w.parse::<f64>()
        .map_err(|_| Error::malformed(path, Location::Line(line), format!("'{w}' is not a number")))
}

fn finite(path: &Path, location: Location, index: usize, v: [f64; 3]) -> Result<[f64; 3]> {
    match v.iter().find(|x| !x.is_finite()) {
        Some(&value) => Err(Error::NonFinite {
            path: path.to_path_buf(),
            location,
            index: index as u64,
            value,
        }),
        None => Ok(v),
    }
}

/// Splits a polygon into a triangle fan, checking every index.
fn push_polygon(path: &Path, location: Location, poly: &[i64], nv: usize, out: &mut Vec<[u32; 3]>) -> Result<()> {
    if poly.len() < 3 {
        return Err(Error::malformed(
            path,
            location,
            format!("a face with {} vertices", poly.len()),
        ));
    }
    let check = |i: i64| -> Result<u32> {
        if i < 0 || i as usize >= nv {
            Err(Error::malformed(
                path,
                location,
                format!("vertex index {i} out of range (0..{nv})"),
            ))
        } else {
            Ok(i as u32)
        }
    };
    for k in 1..poly.len() - 1 {
        out.push([check(poly[0])?, check(poly[k])?, check(poly[k + 1])?]);
    }
    Ok(())
}

fn parse_obj(path: &Path, bytes: &[u8]) -> Result<Mesh> {
    let mut mesh = Mesh::default();
    let mut faces: Vec<(u64, Vec<i64>)> = Vec::new();
    for (i, raw) in text(path, bytes)?.lines().enumerate() {
        let line = i as u64 + 1;
        let mut words = raw.split_ascii_whitespace();
        match words.next() {
            Some("v") => {
                let mut v = [0f64; 3];
                for c in &mut v {
                    let w = words.next().ok_or_else(|| {
                        Error::malformed(path, Location::Line(line), "vertex with fewer than 3 coordinates")
                    })?;
                    *c = number(path, line, w)?;
                }
                mesh.vertices
                    .push(finite(path, Location::Line(line), mesh.vertices.len(), v)?);
            }
            Some("f") => {
                let mut poly = Vec::new();
                for w in words {
                    let first = w.split('/').next().unwrap_or("");
                    let idx: i64 = first
                        .parse()
                        .map_err(|_| Error::malformed(path, Location::Line(line), format!("bad face index '{w}'")))?;
                    // OBJ indices are 1-based; negative ones count back from the latest vertex.
                    let nv = mesh.vertices.len() as i64;
                    poly.push(match idx {
                        0 => return Err(Error::malformed(path, Location::Line(line), "face index 0")),
                        i if i > 0 => i - 1,
                        i => nv + i,
                    });
                }
                faces.push((line, poly));
            }
            _ => {}
        }
    }
    let nv = mesh.vertices.len();
    for (line, poly) in faces {
        push_polygon(path, Location::Line(line), &poly, nv, &mut mesh.triangles)?;
    }
    Ok(mesh)
}

/// Whitespace tokens with their line numbers, `#` comments removed.
fn tokens(src: &str) -> impl Iterator<Item = (u64, &str)> {
    src.lines().enumerate().flat_map(|(i, l)| {
        l.split('#')
            .next()
            .unwrap_or("")
            .split_ascii_whitespace()
            .map(move |w| (i as u64 + 1, w))
    })
}

fn parse_off(path: &Path, bytes: &[u8]) -> Result<Mesh> {
    let src = text(path, bytes)?;
    let mut t = tokens(src);
    let eof = |what: &str| {
        Error::truncated(
            path,
            Location::Line(src.lines().count() as u64),
            format!("expected {what}"),
        )
    };
    let (l, magic) = t.next().ok_or_else(|| eof("'OFF'"))?;
    let colour_vertices = match magic {
        "OFF" => false,
        "COFF" | "NOFF" | "CNOFF" | "STOFF" => {
            return Err(Error::unsupported(path, format!("{magic} variant (only plain OFF)")));
        }
        _ => return Err(Error::malformed(path, Location::Line(l), "does not start with 'OFF'")),
    };
    let _ = colour_vertices;
    let mut count = |what: &str| -> Result<(u64, usize)> {
        let (l, w) = t.next().ok_or_else(|| eof(what))?;
        w.parse::<usize>()
            .map(|n| (l, n))
            .map_err(|_| Error::malformed(path, Location::Line(l), format!("{what} '{w}' is not a count")))
    };
    let (_, nv) = count("vertex count")?;
    let (_, nf) = count("face count")?;
    let _ = count("edge count")?;
    let mut mesh = Mesh {
        vertices: Vec::with_capacity(nv.min(src.len() / 6)),
        triangles: Vec::new(),
    };
    let mut t = tokens(src).skip(4).peekable();
    for i in 0..nv {
        let mut v = [0f64; 3];
        let mut line = 0;
        for c in &mut v {
            let (l, w) = t.next().ok_or_else(|| eof("a vertex"))?;
            line = l;
            *c = number(path, l, w)?;
        }
        mesh.vertices.push(finite(path, Location::Line(line), i, v)?);
    }
    let mut poly = Vec::new();
    for _ in 0..nf {
        let (l, w) = t.next().ok_or_else(|| eof("a face"))?;
        let n: usize = w
            .parse()
            .map_err(|_| Error::malformed(path, Location::Line(l), format!("face size '{w}'")))?;
        poly.clear();
        for _ in 0..n {
            let (l2, w) = t.next().ok_or_else(|| eof("a face index"))?;
            poly.push(
                w.parse::<i64>()
                    .map_err(|_| Error::malformed(path, Location::Line(l2), format!("face index '{w}'")))?,
            );
        }
        push_polygon(path, Location::Line(l), &poly, nv, &mut mesh.triangles)?;
        // Per-face colours may follow on the same line; skip the rest of it.
        while t.next_if(|&(l3, _)| l3 == l).is_some() {}
    }
    Ok(mesh)
}

fn parse_stl(path: &Path, bytes: &[u8]) -> Result<Mesh> {
    let binary_len = |n: u32| 84 + 50 * n as u64;
    let is_binary = bytes.len() >= 84 && {
        let n = u32::from_le_bytes([bytes[80], bytes[81], bytes[82], bytes[83]]);
        binary_len(n) == bytes.len() as u64
    };
    let mut dedup = Dedup::default();
    if is_binary {
        let n = u32::from_le_bytes([bytes[80], bytes[81], bytes[82], bytes[83]]) as usize;
        for t in 0..n {
            let rec = &bytes[84 + 50 * t..84 + 50 * (t + 1)];
            let mut tri = [0u32; 3];
            for (k, id) in tri.iter_mut().enumerate() {
                let o = 12 + 12 * k;
                let v = [0, 1, 2]
                    .map(|c| f32::from_le_bytes(rec[o + 4 * c..o + 4 * c + 4].try_into().expect("4 bytes")) as f64);
                let v = finite(path, Location::Byte((84 + 50 * t + o) as u64), t, v)?;
                *id = dedup.id(v);
            }
            dedup.mesh.triangles.push(tri);
        }
        return Ok(dedup.mesh);
    }
    let src = text(path, bytes)?;
    if !src.trim_start().starts_with("solid") {
        let reason = if bytes.len() >= 84 {
            "neither ascii ('solid') nor binary (size ≠ 84 + 50 × triangle count)"
        } else {
            "too short for STL"
        };
        return Err(Error::malformed(path, Location::Byte(0), reason));
    }
    let mut corner = Vec::with_capacity(3);
    let mut last_line = 0;
    for (i, raw) in src.lines().enumerate() {
        let line = i as u64 + 1;
        last_line = line;
        let mut words = raw.split_ascii_whitespace();
        match words.next() {
            Some("vertex") => {
                let mut v = [0f64; 3];
                for c in &mut v {
                    let w = words.next().ok_or_else(|| {
                        Error::malformed(path, Location::Line(line), "vertex with fewer than 3 coordinates")
                    })?;
                    *c = number(path, line, w)?;
                }
                let v = finite(path, Location::Line(line), dedup.mesh.vertices.len(), v)?;
                corner.push(dedup.id(v));
                if corner.len() > 3 {
                    return Err(Error::malformed(
                        path,
                        Location::Line(line),
                        "a facet with more than 3 vertices",
                    ));
                }
            }
            Some("endfacet") => {
                if corner.len() != 3 {
                    return Err(Error::malformed(
                        path,
                        Location::Line(line),
                        format!("a facet with {} vertices", corner.len()),
                    ));
                }
                dedup.mesh.triangles.push([corner[0], corner[1], corner[2]]);
                corner.clear();
            }
            _ => {}
        }
    }
    if !corner.is_empty() {
        return Err(Error::truncated(path, Location::Line(last_line), "an unfinished facet"));
    }
    Ok(dedup.mesh)
}

/// Merges STL's repeated corners into shared vertices (bitwise-equal positions).
#[derive(Default)]
struct Dedup {
    mesh: Mesh,
    ids: HashMap<[u64; 3], u32>,
}

impl Dedup {
    fn id(&mut self, v: [f64; 3]) -> u32 {
        let key = v.map(|c| (c + 0.0).to_bits());
        let next = self.mesh.vertices.len() as u32;
        *self.ids.entry(key).or_insert_with(|| {
            self.mesh.vertices.push(v);
            next
        })
    }
}

fn parse_ply(path: &Path, bytes: &[u8]) -> Result<Mesh> {
    let mut cursor = std::io::Cursor::new(bytes);
    let header = read_header(path, &mut cursor)?;
    let mut mesh = Mesh::default();
    let be = header.encoding == PlyEncoding::BinaryBigEndian;
    let mut faces: Vec<(Location, Vec<i64>)> = Vec::new();
    if !header.elements.iter().any(|e| {
        e.name == "vertex"
            && ["x", "y", "z"]
                .iter()
                .all(|a| e.properties.iter().any(|p| p.name == *a))
    }) {
        return Err(Error::malformed(
            path,
            Location::Line(1),
            "no vertex element with x, y, z",
        ));
    }
    if header.encoding == PlyEncoding::Ascii {
        let body = text(path, &bytes[header.len as usize..])?;
        let mut lines = body.lines().enumerate().map(|(i, l)| (header.lines + 1 + i as u64, l));
        for e in &header.elements {
            for _ in 0..e.count {
                let (line, row) = lines.next().ok_or_else(|| {
                    Error::truncated(
                        path,
                        Location::Line(header.lines + body.lines().count() as u64),
                        format!("expected a '{}' row", e.name),
                    )
                })?;
                let mut words = row.split_ascii_whitespace();
                let mut next = || -> Result<f64> {
                    let w = words
                        .next()
                        .ok_or_else(|| Error::malformed(path, Location::Line(line), "row too short"))?;
                    number(path, line, w)
                };
                let mut v = [0f64; 3];
                let mut poly = Vec::new();
                for p in &e.properties {
                    match p.kind {
                        PropertyKind::Scalar(_) => {
                            let x = next()?;
                            if e.name == "vertex" {
                                match p.name.as_str() {
                                    "x" => v[0] = x,
                                    "y" => v[1] = x,
                                    "z" => v[2] = x,
                                    _ => {}
                                }
                            }
                        }
                        PropertyKind::List { .. } => {
                            let n = next()?;
                            if !(0.0..=1e6).contains(&n) || n.fract() != 0.0 {
                                return Err(Error::malformed(path, Location::Line(line), format!("list length {n}")));
                            }
                            for _ in 0..n as usize {
                                let x = next()?;
                                if e.name == "face" && is_index_list(&p.name) {
                                    poly.push(x as i64);
                                }
                            }
                        }
                    }
                }
                if e.name == "vertex" {
                    mesh.vertices
                        .push(finite(path, Location::Line(line), mesh.vertices.len(), v)?);
                } else if e.name == "face" {
                    faces.push((Location::Line(line), poly));
                }
            }
        }
    } else {
        let mut pos = header.len as usize;
        for e in &header.elements {
            let min_row: usize = e
                .properties
                .iter()
                .map(|p| match p.kind {
                    PropertyKind::Scalar(t) => t.size(),
                    PropertyKind::List { count, .. } => count.size(),
                })
                .sum();
            if e.count > 0 && (min_row == 0 || e.count as u128 * min_row as u128 > (bytes.len() - pos) as u128) {
                return Err(Error::truncated(
                    path,
                    Location::Byte(bytes.len() as u64),
                    format!("{} '{}' rows of at least {min_row} bytes do not fit", e.count, e.name),
                ));
            }
            if e.name != "vertex" && e.name != "face" {
                pos = skip_binary_rows(path, bytes, pos, e, be)?;
                continue;
            }
            for _ in 0..e.count {
                let start = pos;
                let mut v = [0f64; 3];
                let mut poly = Vec::new();
                for p in &e.properties {
                    let short = || {
                        Error::truncated(
                            path,
                            Location::Byte(bytes.len() as u64),
                            format!("expected {} '{}' rows", e.count, e.name),
                        )
                    };
                    match p.kind {
                        PropertyKind::Scalar(t) => {
                            let b = bytes.get(pos..pos + t.size()).ok_or_else(short)?;
                            let x = t.decode(b, be);
                            pos += t.size();
                            if e.name == "vertex" {
                                match p.name.as_str() {
                                    "x" => v[0] = x,
                                    "y" => v[1] = x,
                                    "z" => v[2] = x,
                                    _ => {}
                                }
                            }
                        }
                        PropertyKind::List { count, item } => {
                            let b = bytes.get(pos..pos + count.size()).ok_or_else(short)?;
                            let n = count.decode(b, be);
                            pos += count.size();
                            if n < 0.0 {
                                return Err(Error::malformed(
                                    path,
                                    Location::Byte(start as u64),
                                    "negative list length",
                                ));
                            }
                            let n = n as usize;
                            let items = bytes.get(pos..pos + n * item.size()).ok_or_else(short)?;
                            pos += n * item.size();
                            if e.name == "face" && is_index_list(&p.name) {
                                poly.extend(items.chunks_exact(item.size()).map(|c| item.decode(c, be) as i64));
                            }
                        }
                    }
                }
                if e.name == "vertex" {
                    mesh.vertices
                        .push(finite(path, Location::Byte(start as u64), mesh.vertices.len(), v)?);
                } else {
                    faces.push((Location::Byte(start as u64), poly));
                }
            }
        }
    }
    let nv = mesh.vertices.len();
    for (loc, poly) in faces {
        push_polygon(path, loc, &poly, nv, &mut mesh.triangles)?;
    }
    Ok(mesh)
}

fn is_index_list(name: &str) -> bool {
    name == "vertex_indices" || name == "vertex_index"
}
