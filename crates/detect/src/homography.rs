//! Plane-to-plane homographies: each view's screen mapped onto the reflection grid.
//!
//! Points are `[x, y]`; a homography `H` maps `p` to `(H [x, y, 1]^T)` divided by its third
//! component. Estimation is the normalised direct linear transform (Hartley): both point
//! sets are moved to their centroid and scaled to a mean distance of `sqrt(2)`, the 2n x 9
//! system is solved for its least singular vector, and the normalisation is undone.

use nalgebra::{Matrix3, SMatrix, SymmetricEigen, Vector3};

use crate::error::{DetectError, Result};

/// A 3 x 3 projective map of the plane, normalised so that its last entry is 1 when it can be.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Homography {
    /// The matrix, row-major as nalgebra stores it.
    pub matrix: Matrix3<f64>,
}

impl Homography {
    /// The identity map.
    pub fn identity() -> Self {
        Self {
            matrix: Matrix3::identity(),
        }
    }

    /// The homography taking each `from[i]` to `to[i]` (at least four pairs, no three of the
    /// first four collinear), least squares when over-determined.
    pub fn from_correspondences(from: &[[f64; 2]], to: &[[f64; 2]]) -> Result<Self> {
        if from.len() != to.len() {
            return Err(DetectError::Geometry(format!(
                "homography needs as many source as target points, got {} and {}",
                from.len(),
                to.len()
            )));
        }
        if from.len() < 4 {
            return Err(DetectError::Geometry(format!(
                "homography needs at least 4 point pairs, got {}",
                from.len()
            )));
        }
        let (tf, nf) = normalisation(from)?;
        let (tt, nt) = normalisation(to)?;
        let mut ata = SMatrix::<f64, 9, 9>::zeros();
        for (p, q) in nf.iter().zip(&nt) {
            let (x, y, u, v) = (p[0], p[1], q[0], q[1]);
            let rows = [
                [-x, -y, -1.0, 0.0, 0.0, 0.0, u * x, u * y, u],
                [0.0, 0.0, 0.0, -x, -y, -1.0, v * x, v * y, v],
            ];
            for r in rows {
                let r = SMatrix::<f64, 9, 1>::from_row_slice(&r);
                ata += r * r.transpose();
            }
        }
        let eig = SymmetricEigen::new(ata);
        let (k, smallest) = eig
            .eigenvalues
            .iter()
            .enumerate()
            .min_by(|a, b| a.1.total_cmp(b.1))
            .map(|(k, v)| (k, *v))
            .ok_or_else(|| DetectError::Geometry("empty eigen-decomposition".into()))?;
        let h = eig.eigenvectors.column(k);
        let hn = Matrix3::new(h[0], h[1], h[2], h[3], h[4], h[5], h[6], h[7], h[8]);
        // A second vanishing singular value means the points do not fix the map.
        let mut values: Vec<f64> = eig.eigenvalues.iter().copied().collect();
        values.sort_by(f64::total_cmp);
        if values[1] <= 1e-12 * values[8].max(1e-300) || !smallest.is_finite() {
            return Err(DetectError::Geometry(
                "homography points are degenerate (three or more collinear)".into(),
            ));
        }
        let tt_inv = tt
            .try_inverse()
            .ok_or_else(|| DetectError::Geometry("target normalisation is singular".into()))?;
        Ok(Self::normalised(tt_inv * hn * tf))
    }

    fn normalised(m: Matrix3<f64>) -> Self {
        let s = m[(2, 2)];
        let matrix = if s.abs() > 1e-12 { m / s } else { m / m.norm() };
        Self { matrix }
    }

    /// Where `p` goes; `None` when it goes to infinity (the line the map sends there).
    pub fn apply(&self, p: [f64; 2]) -> Option<[f64; 2]> {
        let r = self.matrix * Vector3::new(p[0], p[1], 1.0);
        (r.z.abs() > 1e-12).then(|| [r.x / r.z, r.y / r.z])
    }

    /// The inverse map, if the matrix is invertible.
    pub fn inverse(&self) -> Option<Self> {
        self.matrix.try_inverse().map(Self::normalised)
    }

    /// This map followed by `then`.
    pub fn then(&self, then: &Homography) -> Self {
        Self::normalised(then.matrix * self.matrix)
    }
}

/// Hartley normalisation of a point set: the similarity taking it to centroid zero and mean
/// distance `sqrt(2)`, and the moved points.
fn normalisation(points: &[[f64; 2]]) -> Result<(Matrix3<f64>, Vec<[f64; 2]>)> {
    let n = points.len() as f64;
    let cx = points.iter().map(|p| p[0]).sum::<f64>() / n;
    let cy = points.iter().map(|p| p[1]).sum::<f64>() / n;
    let mean = points
        .iter()
        .map(|p| (p[0] - cx).hypot(p[1] - cy))
        .sum::<f64>()
        / n;
    if !(mean.is_finite() && mean > 1e-12) {
        return Err(DetectError::Geometry(
            "homography points coincide or are not finite".into(),
        ));
    }
    let s = std::f64::consts::SQRT_2 / mean;
    let t = Matrix3::new(s, 0.0, -s * cx, 0.0, s, -s * cy, 0.0, 0.0, 1.0);
    let moved = points
        .iter()
        .map(|p| [s * (p[0] - cx), s * (p[1] - cy)])
        .collect();
    Ok((t, moved))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: [f64; 2], b: [f64; 2], tol: f64) -> bool {
        (a[0] - b[0]).abs() < tol && (a[1] - b[1]).abs() < tol
    }

    #[test]
    fn four_corners_of_a_scaled_and_shifted_square_give_the_affine_map() {
        // x' = 2x + 3, y' = 0.5y - 1: hand-computed matrix [[2,0,3],[0,0.5,-1],[0,0,1]].
        let from = [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]];
        let to = [[3.0, -1.0], [5.0, -1.0], [5.0, -0.5], [3.0, -0.5]];
        let h = Homography::from_correspondences(&from, &to).expect("fits");
        let want = Matrix3::new(2.0, 0.0, 3.0, 0.0, 0.5, -1.0, 0.0, 0.0, 1.0);
        assert!((h.matrix - want).norm() < 1e-9, "{}", h.matrix);
        assert!(close(
            h.apply([0.5, 0.5]).expect("finite"),
            [4.0, -0.75],
            1e-9
        ));
    }

    #[test]
    fn a_trapezoid_maps_to_the_unit_square_with_the_hand_computed_perspective() {
        // The unit square under H = [[1,0,0],[0,1,0],[1,0,1]] (x' = x/(x+1), y' = y/(x+1))
        // lands on the trapezoid (0,0), (0.5,0), (0.5,0.5), (0,1).
        let square = [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]];
        let trapezoid = [[0.0, 0.0], [0.5, 0.0], [0.5, 0.5], [0.0, 1.0]];
        let h = Homography::from_correspondences(&square, &trapezoid).expect("fits");
        let want = Matrix3::new(1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 1.0, 0.0, 1.0);
        assert!((h.matrix - want).norm() < 1e-9, "{}", h.matrix);
        // The square's centre goes to (1/3, 1/3); the inverse brings it back.
        let c = h.apply([0.5, 0.5]).expect("finite");
        assert!(close(c, [1.0 / 3.0, 1.0 / 3.0], 1e-9), "{c:?}");
        let back = h.inverse().expect("invertible").apply(c).expect("finite");
        assert!(close(back, [0.5, 0.5], 1e-9), "{back:?}");
        // x = -1 goes to infinity.
        assert!(h.apply([-1.0, 0.3]).is_none());
    }

    #[test]
    fn noisy_extra_points_are_fitted_in_the_least_squares_sense() {
        let truth = Homography {
            matrix: Matrix3::new(1.2, 0.1, 5.0, -0.05, 0.9, 2.0, 0.001, 0.002, 1.0),
        };
        let mut from = Vec::new();
        let mut to = Vec::new();
        let mut k = 0.0f64;
        for i in 0..6 {
            for j in 0..5 {
                let p = [f64::from(i) * 40.0, f64::from(j) * 30.0];
                let q = truth.apply(p).expect("finite");
                // Deterministic jitter of 0.01 units.
                k += 1.0;
                from.push(p);
                to.push([q[0] + 0.01 * (k * 1.7).sin(), q[1] + 0.01 * (k * 2.3).cos()]);
            }
        }
        let h = Homography::from_correspondences(&from, &to).expect("fits");
        for p in [[10.0, 10.0], [150.0, 100.0], [200.0, 120.0]] {
            let (a, b) = (h.apply(p).expect("finite"), truth.apply(p).expect("finite"));
            assert!(close(a, b, 0.05), "{a:?} vs {b:?}");
        }
    }

    #[test]
    fn collinear_or_too_few_points_are_refused_with_the_reason() {
        let line = [[0.0, 0.0], [1.0, 1.0], [2.0, 2.0], [3.0, 3.0]];
        let square = [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]];
        let e = Homography::from_correspondences(&line, &square).expect_err("degenerate");
        assert!(e.to_string().contains("degenerate"), "{e}");
        let e = Homography::from_correspondences(&square[..3], &square[..3]).expect_err("few");
        assert!(e.to_string().contains("at least 4"), "{e}");
        let e = Homography::from_correspondences(&square, &square[..3]).expect_err("mismatch");
        assert!(e.to_string().contains("as many"), "{e}");
    }
}
