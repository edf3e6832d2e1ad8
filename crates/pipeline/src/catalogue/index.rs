//! Which files a file's (or a part's) halo reaches: an R-tree (`rstar`) of the files' XY bounds, queried with
//! the box grown by the halo.

use rstar::{RTree, RTreeObject, AABB};

use pointclean_spatial::Bounds;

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

fn footprint(b: Bounds, grow: f64) -> AABB<[f64; 2]> {
    AABB::from_corners([b.min[0] - grow, b.min[1] - grow], [b.max[0] + grow, b.max[1] + grow])
}

/// The files' XY bounds, to ask which files a box's halo reaches.
pub struct FileIndex {
    tree: RTree<Footprint>,
    grow: f64,
}

impl FileIndex {
    /// The index of `files` for halos of width `halo`.
    pub fn new(files: &[InputFile], halo: f64) -> FileIndex {
        let tree = RTree::bulk_load(
            files
                .iter()
                .enumerate()
                .filter_map(|(file, f)| {
                    f.bounds().map(|b| Footprint {
                        file,
                        envelope: footprint(b, 0.0),
                    })
                })
                .collect(),
        );
        // The spill's halo test is a Euclidean distance ≤ halo plus a slack for rounding (relative to the
        // coordinates' size): the box grown by more holds every such point.
        let size = files
            .iter()
            .filter_map(InputFile::bounds)
            .flat_map(|b| b.min.into_iter().chain(b.max))
            .fold(1f64, |m, v| m.max(v.abs()));
        FileIndex {
            tree,
            grow: halo * 1.01 + size * 1e-9,
        }
    }

    /// The files other than `except` with points within the halo of `bounds` (in XY), in increasing order.
    pub fn near(&self, bounds: Bounds, except: usize) -> Vec<usize> {
        let mut v: Vec<usize> = self
            .tree
            .locate_in_envelope_intersecting(&footprint(bounds, self.grow))
            .map(|fp| fp.file)
            .filter(|&j| j != except)
            .collect();
        v.sort_unstable();
        v
    }
}

/// For each file, the other files with points within `halo` of its points' bounds (in XY), in increasing order.
/// A file without points to clean has no neighbours and is no one's.
pub fn neighbours(files: &[InputFile], halo: f64) -> Vec<Vec<usize>> {
    let index = FileIndex::new(files, halo);
    files
        .iter()
        .enumerate()
        .map(|(k, f)| f.bounds().map_or_else(Vec::new, |b| index.near(b, k)))
        .collect()
}
