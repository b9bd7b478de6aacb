//! The reflection grid (paper, section 5.2): the screen divided into `rows x cols` cells in
//! screen coordinates `(u, v)` (`u` from the left edge, `v` from the top, both in `[0, 1]`).
//!
//! A reflection counts only when every pixel of its blob falls inside one cell and the blob
//! is smaller than a cell: the retro-reflection of a camera is tiny, the screen's specular
//! pattern is not. The strict rule has a blind spot the paper does not discuss: a tiny blob
//! that sits on a cell boundary is never counted, in any view, because the camera does not
//! move on the screen. So the grid also has a second lattice shifted by half a cell in both
//! directions; a blob counts when it fits inside one cell of either lattice, and it is
//! reported in the cell of the main lattice that holds its centroid. With cells at least
//! twice the largest blob's extent, every tiny blob fits one of the two.

use serde::{Deserialize, Serialize};

use crate::homography::Homography;

/// A cell `[row, column]`.
pub type Cell = [u32; 2];

/// The grid over the screen.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ReflectionGrid {
    /// Rows (along `v`).
    pub rows: u32,
    /// Columns (along `u`).
    pub cols: u32,
}

/// Where a blob landed on the grid.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GridHit {
    /// The main lattice's cell holding the blob's centroid.
    pub cell: Cell,
    /// The centroid in screen coordinates.
    pub uv: [f64; 2],
    /// Whether it fitted the main lattice (else the half-shifted one).
    pub main_lattice: bool,
}

impl ReflectionGrid {
    /// A grid of square-ish cells of about `cell_m` over a `width_m x height_m` screen (at
    /// least one cell each way).
    pub fn for_screen(width_m: f64, height_m: f64, cell_m: f64) -> Self {
        let count = |len: f64| ((len / cell_m).round() as u32).max(1);
        Self {
            rows: count(height_m),
            cols: count(width_m),
        }
    }

    /// The main lattice's cell of a screen point, `None` off the screen.
    pub fn cell_of(&self, uv: [f64; 2]) -> Option<Cell> {
        self.lattice_cell(uv, 0.0)
    }

    /// The cell of `uv` in the lattice shifted by `shift` cells (0 or 0.5); `None` off the
    /// screen or, shifted, in the half cells along the edges.
    fn lattice_cell(&self, uv: [f64; 2], shift: f64) -> Option<Cell> {
        if !(0.0..=1.0).contains(&uv[0]) || !(0.0..=1.0).contains(&uv[1]) {
            return None;
        }
        let (rows, cols) = (f64::from(self.rows), f64::from(self.cols));
        let (r, c) = (uv[1] * rows - shift, uv[0] * cols - shift);
        if shift == 0.0 {
            // u = 1 or v = 1 belongs to the last cell.
            return Some([
                (r.floor() as u32).min(self.rows - 1),
                (c.floor() as u32).min(self.cols - 1),
            ]);
        }
        // Shifted cells span [k + 0.5, k + 1.5); the half cells along the edges are none.
        if r < 0.0 || c < 0.0 || r >= rows - 1.0 || c >= cols - 1.0 {
            return None;
        }
        Some([r.floor() as u32, c.floor() as u32])
    }

    /// The centre of a cell in screen coordinates.
    pub fn cell_centre(&self, cell: Cell) -> [f64; 2] {
        [
            (f64::from(cell[1]) + 0.5) / f64::from(self.cols),
            (f64::from(cell[0]) + 0.5) / f64::from(self.rows),
        ]
    }

    /// Whether the screen points `uvs` (a blob's pixels) all fall inside one cell of the
    /// lattice shifted by `shift`, with an extent below one cell each way.
    fn fits(&self, uvs: &[[f64; 2]], shift: f64) -> bool {
        let Some(first) = uvs.first().and_then(|p| self.lattice_cell(*p, shift)) else {
            return false;
        };
        let (mut u0, mut u1, mut v0, mut v1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
        for p in uvs {
            if self.lattice_cell(*p, shift) != Some(first) {
                return false;
            }
            (u0, u1, v0, v1) = (u0.min(p[0]), u1.max(p[0]), v0.min(p[1]), v1.max(p[1]));
        }
        (u1 - u0) < 1.0 / f64::from(self.cols) && (v1 - v0) < 1.0 / f64::from(self.rows)
    }

    /// Where a blob of image pixels lands, given the view's image-to-screen homography:
    /// `None` when a pixel falls off the screen, the blob straddles cells of both lattices,
    /// or it is larger than a cell. `centroid_px` is the blob's (weighted) centroid.
    pub fn place_blob(
        &self,
        to_screen: &Homography,
        pixels_uv: &[[f64; 2]],
        centroid_px: [f64; 2],
    ) -> Option<GridHit> {
        let uvs: Vec<[f64; 2]> = pixels_uv
            .iter()
            .map(|p| to_screen.apply(*p))
            .collect::<Option<_>>()?;
        let main_lattice = self.fits(&uvs, 0.0);
        if !main_lattice && !self.fits(&uvs, 0.5) {
            return None;
        }
        let uv = to_screen.apply(centroid_px)?;
        Some(GridHit {
            cell: self.cell_of(uv)?,
            uv,
            main_lattice,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn screen_points_map_to_the_hand_computed_cells() {
        let g = ReflectionGrid { rows: 4, cols: 8 };
        assert_eq!(g.cell_of([0.0, 0.0]), Some([0, 0]));
        assert_eq!(g.cell_of([0.51, 0.26]), Some([1, 4]));
        assert_eq!(g.cell_of([1.0, 1.0]), Some([3, 7]));
        assert_eq!(g.cell_of([1.01, 0.5]), None);
        assert_eq!(g.cell_centre([1, 4]), [4.5 / 8.0, 1.5 / 4.0]);
        let g = ReflectionGrid::for_screen(0.150, 0.070, 0.012);
        assert_eq!((g.rows, g.cols), (6, 13));
    }

    #[test]
    fn a_blob_inside_one_cell_counts_and_one_straddling_both_lattices_does_not() {
        let g = ReflectionGrid { rows: 10, cols: 10 };
        // Image pixels = screen uv x 100: cells are 10 x 10 pixels.
        let h = Homography {
            matrix: nalgebra::Matrix3::new(0.01, 0.0, 0.0, 0.0, 0.01, 0.0, 0.0, 0.0, 1.0),
        };
        let blob = |u0: f64, v0: f64| -> Vec<[f64; 2]> {
            (0..3)
                .flat_map(|a| (0..3).map(move |b| [u0 + f64::from(a), v0 + f64::from(b)]))
                .collect()
        };
        let inside = g
            .place_blob(&h, &blob(32.0, 53.0), [33.0, 54.0])
            .expect("fits");
        assert_eq!(inside.cell, [5, 3]);
        assert!(inside.main_lattice);
        // Across the boundary u = 40 of the main lattice, but inside the shifted cell
        // spanning 35..45: counted, in the main cell of its centroid.
        let shifted = g
            .place_blob(&h, &blob(39.0, 52.0), [40.2, 53.0])
            .expect("fits");
        assert_eq!(shifted.cell, [5, 4]);
        assert!(!shifted.main_lattice);
        // A blob wider than a cell never fits.
        let wide: Vec<[f64; 2]> = (0..12).map(|a| [31.0 + f64::from(a), 52.0]).collect();
        assert!(g.place_blob(&h, &wide, [36.0, 52.0]).is_none());
        // A 7-pixel blob straddling u = 40 and the shifted boundary u = 45 fits neither.
        let straddling: Vec<[f64; 2]> = (0..7).map(|a| [38.0 + f64::from(a) * 1.2, 52.0]).collect();
        assert!(g.place_blob(&h, &straddling, [41.6, 52.0]).is_none());
        // Off the screen.
        assert!(g.place_blob(&h, &blob(99.0, 50.0), [100.0, 51.0]).is_none());
    }
}
