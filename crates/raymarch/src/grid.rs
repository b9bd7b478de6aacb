//! Where the field's voxel grid sits, and where a point falls on it.

use serde::{Deserialize, Serialize};

/// Where the grid sits in the slab's local frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GridPlacement {
    /// Local position of the grid's minimum corner, metres.
    pub min: [f64; 3],
    /// Cell size along each axis, metres.
    pub cell: [f64; 3],
}

/// Where the local position `p` falls on a grid of `cells` cells placed at `grid`, per
/// axis: the lower of the two cells around it (cell centres are the lattice), the fraction
/// towards the next, and whether `p` lies inside (outside it is clamped to the edge and the
/// lookup does not change with it).
pub fn grid_cell(
    p: [f32; 3],
    cells: [usize; 3],
    grid: &GridPlacement,
) -> ([usize; 3], [f32; 3], [bool; 3]) {
    let mut base = [0usize; 3];
    let mut frac = [0f32; 3];
    let mut inside = [false; 3];
    for a in 0..3 {
        let raw = (f64::from(p[a]) - grid.min[a]) / grid.cell[a] - 0.5;
        let g = raw.clamp(0.0, (cells[a] - 1) as f64 - 1e-4);
        let b = (g.floor() as usize).min(cells[a] - 2);
        base[a] = b;
        frac[a] = (g - b as f64) as f32;
        inside[a] = raw == g;
    }
    (base, frac, inside)
}
