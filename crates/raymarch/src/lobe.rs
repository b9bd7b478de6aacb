//! The shared specular lobe's grid over the view direction's slopes.

use serde::{Deserialize, Serialize};

/// The shared specular lobe's grid over the view direction's slopes `(-d_x / d_z, -d_y /
/// d_z)` in the slab's frame (0 is head-on).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LobeConfig {
    /// Cells along each slope axis (at least 2).
    pub cells: usize,
    /// The grid spans slopes in `[-max_slope, max_slope]` on both axes; beyond, the lobe is
    /// its edge value.
    pub max_slope: f64,
}

impl LobeConfig {
    /// Width of a cell in slope.
    pub fn step(&self) -> f64 {
        2.0 * self.max_slope / (self.cells.max(2) - 1) as f64
    }

    /// Where `slope` falls on the grid: per axis the lower cell, the fraction towards the
    /// next, and whether the slope is inside the grid (beyond it the lobe is its edge value
    /// and does not change with the slope).
    pub fn cell_of(&self, slope: [f32; 2]) -> ([usize; 2], [f32; 2], [bool; 2]) {
        let n = self.cells.max(2);
        let step = self.step();
        let mut base = [0usize; 2];
        let mut frac = [0f32; 2];
        let mut inside = [false; 2];
        for a in 0..2 {
            let raw = (f64::from(slope[a]) + self.max_slope) / step;
            let g = raw.clamp(0.0, (n - 1) as f64 - 1e-6);
            let b = (g.floor() as usize).min(n - 2);
            base[a] = b;
            frac[a] = (g - b as f64) as f32;
            inside[a] = raw == g;
        }
        (base, frac, inside)
    }

    /// The four cells around `slope` and their bilinear weights, in the order (0, 0),
    /// (1, 0), (0, 1), (1, 1) of the corners' offsets along x and y.
    pub fn corners(&self, slope: [f32; 2]) -> [(usize, f32); 4] {
        let n = self.cells.max(2);
        let (base, frac, _) = self.cell_of(slope);
        let idx = |i: usize, j: usize| (base[0] + i) + n * (base[1] + j);
        [
            (idx(0, 0), (1.0 - frac[0]) * (1.0 - frac[1])),
            (idx(1, 0), frac[0] * (1.0 - frac[1])),
            (idx(0, 1), (1.0 - frac[0]) * frac[1]),
            (idx(1, 1), frac[0] * frac[1]),
        ]
    }
}
