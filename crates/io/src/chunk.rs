//! Chunks: the unit in which points move through readers, writers and stages.

/// The non-coordinate attributes of a chunk's points.
#[derive(Debug, Clone, Default)]
pub enum Attributes {
    /// No attributes (xyz only).
    #[default]
    None,
    /// LAS/LAZ records in their on-disk layout, coordinates included: written back byte for byte.
    Las(las::PointData),
    /// One column per schema dimension, in schema order; every value held exactly as an `f64`.
    Columns(Vec<Vec<f64>>),
}

/// A batch of points in source order, each with its original index.
#[derive(Debug, Clone, Default)]
pub struct PointChunk {
    /// 0-based position of each point in its source file.
    pub index: Vec<u64>,
    /// Coordinates in file units.
    pub xyz: Vec<[f64; 3]>,
    /// Everything else.
    pub attributes: Attributes,
}

impl PointChunk {
    /// Number of points.
    pub fn len(&self) -> usize {
        self.xyz.len()
    }

    /// True when the chunk holds no point.
    pub fn is_empty(&self) -> bool {
        self.xyz.is_empty()
    }
}
