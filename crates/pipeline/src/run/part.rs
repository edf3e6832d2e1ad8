//! Parts of a file, for jobs smaller than a file: the cells of an XY grid over the file's bounds. A part's job
//! cleans the file's points in its cell as cores, with the file's other points and its neighbours' within the
//! halo as halo-only points, and writes their results to a results file ([`super::clean_part`]); once every part
//! is done, the file is written from its parts' results in input order ([`super::assemble`]). The halo makes
//! every core result exact, so the output is the whole file's, point for point.

use pointclean_spatial::{Bounds, GridMode, Tiling};
use serde::{Deserialize, Serialize};

use crate::error::Result;

/// One cell of a file's part grid.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Part {
    /// The grid's extent (the bounds of the file's points cleaned), `[min, max]`.
    pub extent: [[f64; 3]; 2],
    /// Side of a cell, file units.
    pub size: f64,
    /// This cell's number (row-major over x, y).
    pub cell: usize,
    /// Cells in the grid: the file's parts.
    pub cells: usize,
}

impl Part {
    /// The parts of a file of `points` points cleaned within `extent`, about `job_points` each where the points
    /// spread evenly (cells of equal area; at least one). One part: the whole file.
    pub fn split(extent: Bounds, points: u64, job_points: u64) -> Result<Vec<Part>> {
        let wanted = points.div_ceil(job_points.max(1)).max(1) as f64;
        let [wx, wy] = [0, 1].map(|k| (extent.max[k] - extent.min[k]).max(0.0));
        // Slightly over the exact side, so that a span of whole cells does not open a row of empty ones.
        let size = ((wx * wy / wanted).sqrt().max(wx.max(wy) / wanted) * (1.0 + 1e-9)).max(1e-9);
        let grid = Tiling::new(extent, size, GridMode::Xy, 0.0)?;
        let cells = grid.len();
        Ok((0..cells)
            .map(|cell| Part {
                extent: [extent.min, extent.max],
                size,
                cell,
                cells,
            })
            .collect())
    }

    /// The grid and this cell, to tell a point's part.
    pub fn cells(&self) -> Result<PartCells> {
        let [min, max] = self.extent;
        Ok(PartCells {
            grid: Tiling::new(Bounds { min, max }, self.size, GridMode::Xy, 0.0)?,
            cell: self.cell,
        })
    }
}

/// A part's grid, to tell which of a file's points are its cores.
#[derive(Debug, Clone)]
pub struct PartCells {
    grid: Tiling,
    cell: usize,
}

impl PartCells {
    /// Whether `p` is in this part (a point outside the grid's extent is in its nearest cell).
    pub fn holds(&self, p: &[f64; 3]) -> bool {
        self.grid.tile_of(p) == self.cell
    }

    /// The box of this part's points: its cell within the extent.
    pub fn bounds(&self) -> Bounds {
        let cell = self.grid.core_bounds(self.cell);
        let extent = self.grid.extent();
        let mut b = extent;
        for k in 0..2 {
            b.min[k] = cell.min[k].max(extent.min[k]);
            b.max[k] = cell.max[k].min(extent.max[k]);
        }
        b
    }

    /// The cell's share of the extent's area (an estimate of its share of the points).
    pub fn share(&self) -> f64 {
        let (b, e) = (self.bounds(), self.grid.extent());
        let area = |b: &Bounds| (0..2).map(|k| (b.max[k] - b.min[k]).max(0.0)).product::<f64>();
        if area(&e) > 0.0 {
            area(&b) / area(&e)
        } else {
            1.0 / self.grid.len() as f64
        }
    }
}
