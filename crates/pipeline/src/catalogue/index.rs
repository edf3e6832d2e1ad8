//! Which files a file's halo reaches: an R-tree (`rstar`) of the files' XY bounds, queried with each file's
//! bounds grown by the halo.

use rstar::{RTree, RTreeObject, AABB};

use crate::run::InputFile;

/// A file's XY bounds in the tree.
struct Footprint {
    file: usize,
    envelope: AABB<[f64; 2]>,
}

impl RTreeObject for Footprint {
    type Envelope = AABB<[f64; 2]>;

    fn envelope(&self) -> Self::Envelope {
        self.envelope
    }
}

fn footprint(file: &InputFile, grow: f64) -> Option<AABB<[f64; 2]>> {
    let b = file.bounds()?;
    Some(AABB::from_corners(
        [b.min[0] - grow, b.min[1] - grow],
        [b.max[0] + grow, b.max[1] + grow],
    ))
}

/// For each file, the other files with points within `halo` of its points' bounds (in XY), in increasing order.
/// A file without points to clean has no neighbours and is no one's.
pub fn neighbours(files: &[InputFile], halo: f64) -> Vec<Vec<usize>> {
    let tree = RTree::bulk_load(
        files
            .iter()
            .enumerate()
            .filter_map(|(file, f)| footprint(f, 0.0).map(|envelope| Footprint { file, envelope }))
            .collect(),
    );
    // The spill's halo test is a Euclidean distance ≤ halo plus a slack for rounding (relative to the
    // coordinates' size): the box grown by more holds every such point.
    let size = files
        .iter()
        .filter_map(InputFile::bounds)
        .flat_map(|b| b.min.into_iter().chain(b.max))
        .fold(1f64, |m, v| m.max(v.abs()));
    let grow = halo * 1.01 + size * 1e-9;
    files
        .iter()
        .enumerate()
        .map(|(k, f)| {
            let Some(query) = footprint(f, grow) else {
                return Vec::new();
            };
            let mut v: Vec<usize> = tree
                .locate_in_envelope_intersecting(&query)
                .map(|fp| fp.file)
                .filter(|&j| j != k)
                .collect();
            v.sort_unstable();
            v
        })
        .collect()
}
