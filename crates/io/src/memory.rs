//! Points held in memory (a caller's arrays: the Python package's numpy arrays), read through [`PointSource`] as
//! a file is. Coordinates are the caller's `f64`s, unquantised. With classes or returns the source describes
//! itself as a LAS 1.4 cloud (point format 6, its header's bounds and count those of the points), so that every
//! rule that reads a LAS file's records reads them the same way; the records' own coordinates are not used.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use las::point::Classification;
use las::{Builder, PointDataBuilder, Transform, Vector};

use crate::chunk::{Attributes, PointChunk};
use crate::error::{Error, Result};
use crate::format::Format;
use crate::las::{extra_dims, las_dimensions};
use crate::schema::{ScalarType, Schema};
use crate::source::{PointSource, SourceInfo};

/// A cloud in memory.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct MemoryCloud {
    /// Coordinates.
    pub xyz: Vec<[f64; 3]>,
    /// ASPRS class of each point, where known.
    pub classification: Option<Vec<u8>>,
    /// `[return number, number of returns]` of each point, where known.
    pub returns: Option<Vec<[u8; 2]>>,
}

impl MemoryCloud {
    /// Checks the arrays: one class and one pair of returns per point, finite coordinates.
    pub fn check(&self, name: &str) -> Result<()> {
        let n = self.xyz.len();
        let bad = |message: String| Error::unsupported(Path::new(name), message);
        if let Some(c) = &self.classification {
            if c.len() != n {
                return Err(bad(format!("{} classes for {n} points", c.len())));
            }
        }
        if let Some(r) = &self.returns {
            if r.len() != n {
                return Err(bad(format!("{} returns for {n} points", r.len())));
            }
            if let Some(i) = r.iter().position(|&[k, of]| k > 15 || of > 15) {
                return Err(bad(format!(
                    "point {i}: return {} of {} (LAS holds 0–15)",
                    r[i][0], r[i][1]
                )));
            }
        }
        if let Some(i) = self.xyz.iter().position(|p| p.iter().any(|v| !v.is_finite())) {
            return Err(bad(format!("point {i}: coordinate {:?} is not finite", self.xyz[i])));
        }
        Ok(())
    }
}

/// Reads a [`MemoryCloud`] in chunks.
pub struct MemorySource {
    cloud: Arc<MemoryCloud>,
    info: SourceInfo,
    builder_header: Option<las::Header>,
    next: usize,
}

impl MemorySource {
    /// A source over `cloud`, named `name` in messages.
    pub fn new(cloud: Arc<MemoryCloud>, name: &str) -> Result<MemorySource> {
        cloud.check(name)?;
        let records = cloud.classification.is_some() || cloud.returns.is_some();
        let header = if records { Some(header(&cloud, name)?) } else { None };
        let schema = match &header {
            Some(h) => Schema {
                xyz: ScalarType::F64,
                dims: las_dimensions(h.point_format(), &extra_dims(h)),
            },
            None => Schema {
                xyz: ScalarType::F64,
                dims: Vec::new(),
            },
        };
        let info = SourceInfo {
            path: PathBuf::from(name),
            format: if records { Format::Las } else { Format::Xyz },
            point_count: Some(cloud.xyz.len() as u64),
            schema,
            las_header: header.clone(),
            ply: None,
        };
        Ok(MemorySource {
            cloud,
            info,
            builder_header: header,
            next: 0,
        })
    }
}

/// A LAS 1.4 point-format-6 header whose bounds and counts are the cloud's.
fn header(cloud: &MemoryCloud, name: &str) -> Result<las::Header> {
    let las_err = |e: las::Error| Error::unsupported(Path::new(name), e.to_string());
    let mut b = Builder::from((1, 4));
    b.point_format = las::point::Format::new(6).map_err(las_err)?;
    // The records' integer coordinates are never read: any transform that holds the extent will do.
    let t = |k: usize| {
        let (lo, hi) = cloud.xyz.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| {
            (a.min(p[k]), b.max(p[k]))
        });
        let lo = if lo.is_finite() { lo } else { 0.0 };
        Transform {
            scale: ((hi - lo) / 1e9).max(1e-9),
            offset: lo,
        }
    };
    b.transforms = Vector {
        x: t(0),
        y: t(1),
        z: t(2),
    };
    let mut h = b.into_header().map_err(las_err)?;
    for i in 0..cloud.xyz.len() {
        h.add_point(&point(cloud, i));
    }
    Ok(h)
}

fn point(cloud: &MemoryCloud, i: usize) -> las::Point {
    let [x, y, z] = cloud.xyz[i];
    let [return_number, number_of_returns] = cloud.returns.as_ref().map_or([1, 1], |r| r[i]);
    las::Point {
        x,
        y,
        z,
        return_number,
        number_of_returns,
        classification: Classification::new(cloud.classification.as_ref().map_or(0, |c| c[i]))
            .unwrap_or(Classification::CreatedNeverClassified),
        ..Default::default()
    }
}

impl PointSource for MemorySource {
    fn info(&self) -> &SourceInfo {
        &self.info
    }

    fn read_chunk(&mut self, max_points: usize, chunk: &mut PointChunk) -> Result<usize> {
        let end = (self.next + max_points.max(1)).min(self.cloud.xyz.len());
        let range = self.next..end;
        self.next = end;
        chunk.index.clear();
        chunk.index.extend(range.start as u64..range.end as u64);
        chunk.xyz.clear();
        chunk.xyz.extend_from_slice(&self.cloud.xyz[range.clone()]);
        chunk.attributes = match &self.builder_header {
            Some(h) => {
                let points = range.map(|i| point(&self.cloud, i));
                Attributes::Las(
                    PointDataBuilder::new()
                        .for_header(h)
                        .build_from_points(points)
                        .map_err(|e| Error::unsupported(&self.info.path, e.to_string()))?,
                )
            }
            None => Attributes::None,
        };
        Ok(chunk.len())
    }
}
