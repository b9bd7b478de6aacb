//! Smoothing of tracked positions over the scan. A tracker's position noise is white, a few
//! millimetres per frame, and it turns the directions from which a frame sees the screen by
//! the error over the distance: 3 mm at 60 cm is 0.005 in slope, against a streak of the
//! panel's pattern 0.012 wide. The outline's alignment cannot take it out: on the screen's
//! plane a position error and the turn that cancels its image shift look the same, and the
//! turn is what it corrects. A hand-held sweep moves smoothly over a second and the noise
//! does not, so each position is replaced by a robust local quadratic over its neighbours
//! in time. Hand shake faster than that (2 to 9 Hz, under a millimetre) is smoothed away
//! with the noise; a tracker's slow drift stays, as nothing here tells it from the sweep.
//!
//! Orientations are kept as tracked; the outline's alignment turns them afterwards.

use nalgebra::{Isometry3, Matrix3, Vector3};
use nirf_tof::Pose;

/// Tukey's biweight constant, in robust standard deviations: residuals beyond it (a
/// tracker's glitch) get no weight.
const TUKEY_C: f64 = 4.685;

/// Reweighting rounds after the plain least-squares fit.
const ROBUST_ROUNDS: usize = 2;

/// `poses` with each position replaced by a robust quadratic fit, in frame order, over the
/// `half_window` frames on either side of it (fewer at the scan's ends). Frames are taken
/// to be evenly spaced in time, as a sensor's fixed frame rate gives them. `half_window` 0,
/// or fewer than four frames, keeps the poses as they are.
pub fn smoothed_positions(poses: &[Pose], half_window: usize) -> Vec<Pose> {
    if half_window == 0 || poses.len() < 4 {
        return poses.to_vec();
    }
    let positions: Vec<Vector3<f64>> = poses
        .iter()
        .map(|p| p.isometry().translation.vector)
        .collect();
    poses
        .iter()
        .enumerate()
        .map(|(i, pose)| {
            let lo = i.saturating_sub(half_window);
            let hi = (i + half_window + 1).min(poses.len());
            let window: Vec<(f64, Vector3<f64>)> = (lo..hi)
                .map(|j| ((j as f64 - i as f64) / half_window as f64, positions[j]))
                .collect();
            let smoothed = robust_quadratic_at_zero(&window).unwrap_or(positions[i]);
            let iso = pose.isometry();
            Pose::from_isometry(&Isometry3::from_parts(smoothed.into(), iso.rotation))
        })
        .collect()
}

/// The value at `t = 0` of a quadratic in `t` fitted to `points` (`(t, value)`), each axis
/// on its own, reweighted [`ROBUST_ROUNDS`] times with Tukey's biweight of the residuals
/// over their median absolute size; `None` when the fit is singular.
fn robust_quadratic_at_zero(points: &[(f64, Vector3<f64>)]) -> Option<Vector3<f64>> {
    let mut out = Vector3::zeros();
    for axis in 0..3 {
        let mut weights = vec![1.0; points.len()];
        let mut coeffs = weighted_quadratic(points, axis, &weights)?;
        for _ in 0..ROBUST_ROUNDS {
            let residuals: Vec<f64> = points
                .iter()
                .map(|(t, p)| p[axis] - (coeffs[0] + coeffs[1] * t + coeffs[2] * t * t))
                .collect();
            let mut abs: Vec<f64> = residuals.iter().map(|r| r.abs()).collect();
            abs.sort_by(f64::total_cmp);
            let scale = 1.4826 * abs[abs.len() / 2];
            if scale <= 1e-12 {
                break;
            }
            for (w, r) in weights.iter_mut().zip(&residuals) {
                let u = r / (TUKEY_C * scale);
                *w = if u.abs() < 1.0 {
                    (1.0 - u * u).powi(2)
                } else {
                    0.0
                };
            }
            coeffs = weighted_quadratic(points, axis, &weights)?;
        }
        out[axis] = coeffs[0];
    }
    Some(out)
}

/// Weighted least-squares coefficients `[c0, c1, c2]` of `c0 + c1 t + c2 t^2` through one
/// axis of `points`.
fn weighted_quadratic(
    points: &[(f64, Vector3<f64>)],
    axis: usize,
    weights: &[f64],
) -> Option<[f64; 3]> {
    let mut normal = Matrix3::<f64>::zeros();
    let mut rhs = Vector3::<f64>::zeros();
    for ((t, p), w) in points.iter().zip(weights) {
        let basis = Vector3::new(1.0, *t, t * t);
        normal += basis * basis.transpose() * *w;
        rhs += basis * (p[axis] * w);
    }
    let c = normal.lu().solve(&rhs)?;
    c.iter().all(|v| v.is_finite()).then(|| [c[0], c[1], c[2]])
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::UnitQuaternion;
    use nirf_tof::seeded_rng::SeededRng;

    /// A sweep along an arc at 0.6 m, turning as it goes, with `noise_m` of white noise per
    /// axis on the reported positions.
    fn sweep(frames: usize, noise_m: f64, seed: u64) -> (Vec<Pose>, Vec<Pose>) {
        let mut rng = SeededRng::new(seed, &[1]);
        let mut truth = Vec::new();
        let mut tracked = Vec::new();
        for k in 0..frames {
            let a = -1.0 + 2.0 * k as f64 / (frames - 1) as f64;
            let position = Vector3::new(0.6 * a.sin(), 0.03 * (3.0 * a).sin(), -0.6 * a.cos());
            let rotation = UnitQuaternion::from_euler_angles(0.01 * k as f64, -a, 0.0);
            truth.push(Pose::from_isometry(&Isometry3::from_parts(
                position.into(),
                rotation,
            )));
            let noisy = position + Vector3::new(rng.normal(), rng.normal(), rng.normal()) * noise_m;
            tracked.push(Pose::from_isometry(&Isometry3::from_parts(
                noisy.into(),
                rotation,
            )));
        }
        (truth, tracked)
    }

    fn rms_error_mm(a: &[Pose], b: &[Pose]) -> f64 {
        let sum: f64 = a
            .iter()
            .zip(b)
            .map(|(p, q)| (p.position() - q.position()).norm_squared())
            .sum();
        1000.0 * (sum / a.len() as f64).sqrt()
    }

    #[test]
    fn white_position_noise_is_cut_to_under_half_and_orientations_are_kept() {
        let (truth, tracked) = sweep(120, 0.002, 7);
        let before = rms_error_mm(&tracked, &truth);
        let smoothed = smoothed_positions(&tracked, 6);
        let after = rms_error_mm(&smoothed, &truth);
        assert!((2.5..4.5).contains(&before), "tracked {before:.2} mm");
        assert!(
            after < 0.5 * before,
            "smoothed {after:.2} mm, tracked {before:.2} mm"
        );
        for (s, t) in smoothed.iter().zip(&tracked) {
            assert!(s.isometry().rotation.angle_to(&t.isometry().rotation) < 1e-12);
        }
        // A smooth sweep without noise comes back as it was (a quadratic follows the arc
        // over a tenth of the scan to well under a tenth of a millimetre).
        let (clean, _) = sweep(120, 0.0, 7);
        assert!(rms_error_mm(&smoothed_positions(&clean, 6), &clean) < 0.05);
    }

    #[test]
    fn a_tracking_glitch_moves_neither_its_neighbours_nor_stays_in_its_own_frame() {
        let (truth, mut tracked) = sweep(60, 0.0, 3);
        let mut iso = tracked[30].isometry();
        iso.translation.vector += Vector3::new(0.05, -0.03, 0.02);
        tracked[30] = Pose::from_isometry(&iso);
        let smoothed = smoothed_positions(&tracked, 6);
        for (k, (s, t)) in smoothed.iter().zip(&truth).enumerate() {
            let off = (s.position() - t.position()).norm();
            // A quadratic follows the arc over the window to about a tenth of a millimetre.
            assert!(off < 3e-4, "frame {k}: {:.3} mm off", 1000.0 * off);
        }
    }

    #[test]
    fn no_window_or_too_few_frames_keep_the_poses() {
        let (_, tracked) = sweep(60, 0.002, 5);
        assert_eq!(smoothed_positions(&tracked, 0), tracked);
        assert_eq!(smoothed_positions(&tracked[..3], 6), tracked[..3].to_vec());
    }
}
