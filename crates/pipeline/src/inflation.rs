//! Inflation neighbourhoods: each point's k = 100 nearest input positions within the radius, whose mean
//! displacement each pass subtracts (PointCleanNet's inflation correction).

use pointclean_spatial::{Cloud, KnnGrid, Near};

use crate::settings::Settings;

/// Inflation neighbourhoods (cloud positions) of the points within `margin` of the core, kept in the blocks the
/// threads built them in (no copy into one list: at k = 100 they are the largest thing a tile holds).
pub(crate) struct Lists {
    block: usize,
    parts: Vec<Part>,
}

struct Part {
    /// `len + 1` offsets into `items`.
    offsets: Vec<usize>,
    items: Vec<u32>,
}

impl Lists {
    pub(crate) fn of(&self, i: usize) -> &[u32] {
        let part = &self.parts[i / self.block];
        let j = i % self.block;
        &part.items[part.offsets[j]..part.offsets[j + 1]]
    }
}

pub(crate) fn inflation_neighbours(cloud: &Cloud, dist: &[f64], margin: f64, s: &Settings) -> Lists {
    let n = cloud.len();
    let threads = s.threads.clamp(1, n.max(1));
    let block = n.div_ceil(threads).max(1);
    let grid = KnnGrid::new(cloud, s.inflation_k);
    let grid = &grid;
    let parts: Vec<Part> = std::thread::scope(|scope| {
        let handles: Vec<_> = (0..n)
            .step_by(block)
            .map(|start| {
                scope.spawn(move || {
                    let end = (start + block).min(n);
                    let mut offsets = Vec::with_capacity(end - start + 1);
                    offsets.push(0);
                    let needed = (start..end).filter(|&i| dist[i] <= margin).count();
                    let mut items = Vec::with_capacity(needed * s.inflation_k);
                    let mut scratch = Vec::new();
                    let mut near: Vec<Near> = Vec::new();
                    for i in start..end {
                        if dist[i] <= margin {
                            grid.knn(&cloud.xyz()[i], s.inflation_k, Some(s.radius), &mut scratch, &mut near);
                            items.extend(near.iter().map(|m| m.index));
                        }
                        offsets.push(items.len());
                    }
                    Part { offsets, items }
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join().expect("no panic")).collect()
    });
    Lists { block, parts }
}
