//! Closed-form specular lobes in slope space.
//!
//! With the light collocated with the sensor, a surface point returns specular light when a
//! microfacet there faces the sensor. Let `h` be the unit vector from the point to the sensor
//! and `(a_x, a_y) = (h.x_s / h.n, h.y_s / h.n)` its slopes in the surface frame (`x_s`, `y_s`
//! along the surface, `n` its normal). A lobe is a sum of Gaussian blobs over these slopes:
//! a blob at `(0, 0)` is the highlight at the foot of the perpendicular from the sensor, and
//! since slopes change as the sensor moves, every blob moves with it over the surface.

use serde::{Deserialize, Serialize};

/// One anisotropic Gaussian blob of a lobe.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Blob {
    /// Centre slope along the surface x axis.
    pub cx: f64,
    /// Centre slope along the surface y axis.
    pub cy: f64,
    /// Standard deviation along x, slope units.
    pub sx: f64,
    /// Standard deviation along y, slope units.
    pub sy: f64,
    /// Peak return as an albedo equivalent: a value of 1 returns as much as a white
    /// Lambertian surface seen head-on.
    pub peak: f64,
}

impl Blob {
    /// A round blob.
    pub fn round(cx: f64, cy: f64, s: f64, peak: f64) -> Self {
        Self {
            cx,
            cy,
            sx: s,
            sy: s,
            peak,
        }
    }

    /// Its value at slopes `(ax, ay)`.
    #[inline]
    pub fn eval(&self, ax: f64, ay: f64) -> f64 {
        let dx = (ax - self.cx) / self.sx;
        let dy = (ay - self.cy) / self.sy;
        let q = dx * dx + dy * dy;
        if q > 32.0 {
            0.0
        } else {
            self.peak * (-0.5 * q).exp()
        }
    }
}

/// A regular lattice of spots, as the diffraction orders of a pixel grid.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Lattice {
    /// Spot spacing along x, slope units.
    pub gx: f64,
    /// Spot spacing along y, slope units.
    pub gy: f64,
    /// Orders on each side: spots at `i gx, j gy` for `|i|, |j| <= orders`, except (0, 0).
    pub orders: i32,
    /// Spot standard deviation, slope units.
    pub spot: f64,
    /// Peak of the first orders; order `(i, j)` has `peak * decay^(|i| + |j| - 1)`.
    pub peak: f64,
    /// Per-order decay factor.
    pub decay: f64,
}

impl Lattice {
    /// Its value at slopes `(ax, ay)`: only the nearest spot contributes (spots are far
    /// narrower than their spacing).
    #[inline]
    pub fn eval(&self, ax: f64, ay: f64) -> f64 {
        let i = (ax / self.gx).round();
        let j = (ay / self.gy).round();
        let (ii, jj) = (i as i32, j as i32);
        if (ii == 0 && jj == 0) || ii.abs() > self.orders || jj.abs() > self.orders {
            return 0.0;
        }
        let order = ii.abs() + jj.abs() - 1;
        Blob::round(
            i * self.gx,
            j * self.gy,
            self.spot,
            self.peak * self.decay.powi(order),
        )
        .eval(ax, ay)
    }
}

/// A specular lobe: blobs and optional lattices.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Lobe {
    /// Blobs (the core highlight, streaks, spots).
    pub blobs: Vec<Blob>,
    /// Lattices of spots.
    pub lattices: Vec<Lattice>,
}

impl Lobe {
    /// A single round highlight.
    pub fn simple(width: f64, peak: f64) -> Self {
        Self {
            blobs: vec![Blob::round(0.0, 0.0, width, peak)],
            lattices: vec![],
        }
    }

    /// The albedo-equivalent return at slopes `(ax, ay)`.
    #[inline]
    pub fn eval(&self, ax: f64, ay: f64) -> f64 {
        self.blobs.iter().map(|b| b.eval(ax, ay)).sum::<f64>()
            + self.lattices.iter().map(|l| l.eval(ax, ay)).sum::<f64>()
    }

    /// Scales every peak by `k`.
    pub fn scaled(mut self, k: f64) -> Self {
        self.blobs.iter_mut().for_each(|b| b.peak *= k);
        self.lattices.iter_mut().for_each(|l| l.peak *= k);
        self
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn blob_peaks_at_its_centre_and_falls_off() {
        let b = Blob {
            cx: 0.1,
            cy: 0.0,
            sx: 0.01,
            sy: 0.05,
            peak: 2.0,
        };
        assert!((b.eval(0.1, 0.0) - 2.0).abs() < 1e-12);
        assert!((b.eval(0.11, 0.0) - 2.0 * (-0.5f64).exp()).abs() < 1e-12);
        assert!((b.eval(0.1, 0.05) - 2.0 * (-0.5f64).exp()).abs() < 1e-12);
        assert_eq!(b.eval(0.5, 0.5), 0.0);
    }

    #[test]
    fn lattice_has_spots_at_its_orders_only() {
        let l = Lattice {
            gx: 0.1,
            gy: 0.1,
            orders: 2,
            spot: 0.005,
            peak: 1.0,
            decay: 0.5,
        };
        assert_eq!(l.eval(0.0, 0.0), 0.0);
        assert!((l.eval(0.1, 0.0) - 1.0).abs() < 1e-12);
        assert!((l.eval(0.1, 0.1) - 0.5).abs() < 1e-12);
        assert!(l.eval(0.05, 0.0) < 1e-6);
        assert_eq!(l.eval(0.3, 0.0), 0.0);
    }
}
