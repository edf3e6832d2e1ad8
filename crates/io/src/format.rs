//! Which format a path or a byte stream holds.

use std::fmt;
use std::path::Path;

use crate::error::{Error, Result};

/// A point-cloud file format.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    /// ASPRS LAS.
    Las,
    /// LASzip-compressed LAS.
    Laz,
    /// Stanford PLY (any encoding).
    Ply,
    /// Whitespace-separated text, `x y z [more]`.
    Xyz,
    /// Comma-separated text (read like XYZ, written with commas).
    Csv,
}

impl Format {
    /// The format an extension names (`.las`, `.laz`, `.ply`, `.xyz`/`.txt`/`.pts`/`.asc`, `.csv`).
    pub fn from_extension(path: &Path) -> Option<Format> {
        let ext = path.extension()?.to_str()?.to_ascii_lowercase();
        Some(match ext.as_str() {
            "las" => Format::Las,
            "laz" => Format::Laz,
            "ply" => Format::Ply,
            "xyz" | "txt" | "pts" | "asc" => Format::Xyz,
            "csv" => Format::Csv,
            _ => return None,
        })
    }

    /// The format the first bytes of a file show, where they are conclusive.
    pub fn sniff(head: &[u8]) -> Option<Format> {
        if crate::las::sniff(head) {
            // Bit 7 (or 6) of the point format byte at offset 104 marks LASzip compression.
            return Some(match head.get(104) {
                Some(b) if b & 0xC0 != 0 => Format::Laz,
                _ => Format::Las,
            });
        }
        if head.starts_with(b"ply\n") || head.starts_with(b"ply\r\n") {
            return Some(Format::Ply);
        }
        None
    }

    /// The format of an input: sniffed from `head` when conclusive, else by extension, else XYZ if `head` is text.
    pub fn detect(path: &Path, head: &[u8]) -> Result<Format> {
        if let Some(f) = Format::sniff(head) {
            return Ok(f);
        }
        if let Some(f) = Format::from_extension(path) {
            return match f {
                Format::Las | Format::Laz => Err(Error::UnknownFormat {
                    path: path.to_path_buf(),
                    reason: "named like LAS/LAZ but does not start with 'LASF'".into(),
                }),
                Format::Ply => Err(Error::UnknownFormat {
                    path: path.to_path_buf(),
                    reason: "named like PLY but does not start with 'ply'".into(),
                }),
                f => Ok(f),
            };
        }
        if let Some(mesh) = crate::mesh::MeshFormat::from_extension(path) {
            return Err(Error::UnknownFormat {
                path: path.to_path_buf(),
                reason: format!(
                    "a mesh ({}), not a point cloud: sample points from it first (`pointclean corrupt --sample`)",
                    format!("{mesh:?}").to_uppercase()
                ),
            });
        }
        if !head.is_empty() && head.iter().all(|&b| b.is_ascii_graphic() || b.is_ascii_whitespace()) {
            return Ok(Format::Xyz);
        }
        Err(Error::UnknownFormat {
            path: path.to_path_buf(),
            reason: "neither the extension nor the first bytes name a supported format (las, laz, ply, xyz, csv)"
                .into(),
        })
    }
}

impl fmt::Display for Format {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Format::Las => "LAS",
            Format::Laz => "LAZ",
            Format::Ply => "PLY",
            Format::Xyz => "XYZ",
            Format::Csv => "CSV",
        })
    }
}
