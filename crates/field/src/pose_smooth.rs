//! Smoothing of tracked positions over the scan. A tracker's position noise is white, a few
//! millimetres per frame, and it turns the directions from which a frame sees the screen by
//! the error over the distance: 3 mm at 60 cm is 0.005 in slope, against a streak of the
//! panel's pattern 0.012 wide. The outline's alignment cannot take it out: on the screen's
//! plane a position error and the turn that cancels its image shift look the same, and the
//! turn is what it corrects. A hand-held sweep moves smoothly over a few tenths of the scan
//! and the noise does not, so each position is replaced by a robust local quadratic over its
//! neighbours in time; the same smoothing places the sensor in scans without poses
//! ([`crate::pose_init`]). Hand shake (2 to 9 Hz, under a millimetre) is smoothed away with
//! the noise; a tracker's slow drift stays, as nothing here tells it from the sweep.
//!
//! Orientations are kept as tracked; the outline's alignment turns them afterwards.

use nalgebra::{Isometry3, Matrix3, Vector3};
use nirf_tof::Pose;

/// The half window, in frames, that `share` of a scan of `frames` frames gives: at least 3,
/// so that a quadratic has a frame to spare on each side; 0 when `share` is 0.
pub fn half_window(share: f64, frames: usize) -> usize {
    if share <= 0.0 {
        return 0;
    }
    ((share * frames as f64).round() as usize).max(3)
}

/// The poses of a bundle that carries them, as training and detection use them: its
/// tracked poses with their positions smoothed over `config.smooth_share` of the scan, in
/// time: `times_s` are the frames' times (the manifest's `time_s`), so that where a device
/// dropped frames the window still spans as long as its share of frames would.
pub fn tracked_poses(
    manifest_poses: &[Pose],
    times_s: &[f64],
    config: &crate::slab::SlabConfig,
) -> Vec<Pose> {
    let window = half_window(config.smooth_share, manifest_poses.len());
    smoothed_positions(
        manifest_poses,
        &frame_clock(times_s, manifest_poses.len()),
        window,
    )
}

/// The frames' times counted in the scan's typical frame interval (the median of its
/// intervals from one frame to the next), from the first frame: `0, 1, 2, ...` at a steady
/// frame rate, with a jump of `k` where `k - 1` frames were dropped. The frame numbers
/// when there are not `frames` times or they do not advance (a bundle that gives every
/// frame one time).
pub fn frame_clock(times_s: &[f64], frames: usize) -> Vec<f64> {
    let numbers = || (0..frames).map(|k| k as f64).collect();
    if times_s.len() != frames || frames < 2 {
        return numbers();
    }
    let mut steps: Vec<f64> = times_s.windows(2).map(|w| w[1] - w[0]).collect();
    steps.sort_by(f64::total_cmp);
    let typical = steps[steps.len() / 2];
    if !(typical.is_finite() && typical > 0.0) || steps[0] < 0.0 {
        return numbers();
    }
    times_s.iter().map(|t| (t - times_s[0]) / typical).collect()
}

/// `poses` with each position replaced by [`smoothed_position`] over the frames within
/// `half_window` on either side of it on `clock` (fewer at the scan's ends): the frames'
/// times in frame intervals ([`frame_clock`]). `half_window` 0, fewer than four frames, or
/// a clock of another length keeps the poses as they are.
pub fn smoothed_positions(poses: &[Pose], clock: &[f64], half_window: usize) -> Vec<Pose> {
    if half_window == 0 || poses.len() < 4 || clock.len() != poses.len() {
        return poses.to_vec();
    }
    let raw: Vec<(f64, Vector3<f64>)> = clock
        .iter()
        .copied()
        .zip(poses.iter().map(Pose::position))
        .collect();
    poses
        .iter()
        .zip(clock)
        .map(|(pose, &at)| {
            let Some(position) = smoothed_position(&raw, at, half_window) else {
                return *pose;
            };
            let iso = pose.isometry();
            Pose::from_isometry(&Isometry3::from_parts(position.into(), iso.rotation))
        })
        .collect()
}

/// The position at time `at` of a robust local quadratic through the frames' `raw`
/// positions within `half_window` of it (tricube weights in time, two rounds of bisquare
/// weights against outliers); `None` with fewer than four frames in the window. `raw` is
/// `(time, position)` for the frames that have one, in any order, with time counted in
/// frame intervals ([`frame_clock`]; frame numbers at a steady rate).
pub fn smoothed_position(
    raw: &[(f64, Vector3<f64>)],
    at: f64,
    half_window: usize,
) -> Option<Vector3<f64>> {
    let reach = half_window as f64;
    let near: Vec<(f64, Vector3<f64>, f64)> = raw
        .iter()
        // Half a frame of slack: at a steady rate the window holds exactly the frames within
        // `half_window` frames, whatever the rounding of their times.
        .filter(|(t, _)| (t - at).abs() <= reach + 0.5)
        .map(|(t, p)| {
            let x = ((t - at) / (reach + 1.0)).clamp(-1.0, 1.0);
            (x, *p, (1.0 - x.abs().powi(3)).powi(3))
        })
        .collect();
    if near.len() < 4 {
        return None;
    }
    let mut robust = vec![1.0; near.len()];
    let mut fit = Vector3::zeros();
    for round in 0..3 {
        // Weighted least squares for a + b x + c x^2 in each coordinate; the value at x = 0
        // is a.
        let mut m = Matrix3::zeros();
        let mut rhs = Matrix3::zeros();
        for ((x, p, w), r) in near.iter().zip(&robust) {
            let basis = Vector3::new(1.0, *x, x * x);
            m += basis * basis.transpose() * (w * r);
            rhs += basis * p.transpose() * (w * r);
        }
        let coef = m.try_inverse()? * rhs;
        fit = coef.row(0).transpose();
        if round == 2 {
            break;
        }
        let residuals: Vec<f64> = near
            .iter()
            .map(|(x, p, _)| {
                let basis = Vector3::new(1.0, *x, x * x);
                (p - coef.transpose() * basis).norm()
            })
            .collect();
        let mut sorted = residuals.clone();
        sorted.sort_by(f64::total_cmp);
        let scale = 6.0 * sorted[sorted.len() / 2].max(1e-6);
        for (r, e) in robust.iter_mut().zip(&residuals) {
            let u = (e / scale).min(1.0);
            *r = (1.0 - u * u).powi(2);
        }
    }
    Some(fit)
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
        let smoothed = smoothed_positions(&tracked, &frame_clock(&[], 120), half_window(0.08, 120));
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
        assert!(
            rms_error_mm(
                &smoothed_positions(&clean, &frame_clock(&[], 120), half_window(0.08, 120)),
                &clean
            ) < 0.05
        );
    }

    #[test]
    fn a_tracking_glitch_moves_neither_its_neighbours_nor_stays_in_its_own_frame() {
        let (truth, mut tracked) = sweep(60, 0.0, 3);
        let mut iso = tracked[30].isometry();
        iso.translation.vector += Vector3::new(0.05, -0.03, 0.02);
        tracked[30] = Pose::from_isometry(&iso);
        let smoothed = smoothed_positions(&tracked, &frame_clock(&[], 60), half_window(0.08, 120));
        for (k, (s, t)) in smoothed.iter().zip(&truth).enumerate() {
            let off = (s.position() - t.position()).norm();
            // A quadratic follows the arc over the window to about a tenth of a millimetre.
            assert!(off < 3e-4, "frame {k}: {:.3} mm off", 1000.0 * off);
        }
    }

    #[test]
    fn dropped_frames_are_smoothed_in_time_not_in_frame_order() {
        // A sensor swept at 0.2 m/s, 10 frames a second, that dropped 2 s of frames (20)
        // after its 40th: a straight line in time, a step in frame order.
        let times: Vec<f64> = (0..100)
            .map(|k| 0.1 * k as f64 + if k >= 40 { 2.0 } else { 0.0 })
            .collect();
        let truth: Vec<Pose> = times
            .iter()
            .map(|&t| Pose::at([-0.4 + 0.2 * t, 0.0, -0.6]))
            .collect();
        let clock = frame_clock(&times, truth.len());
        assert!((clock[39] - 39.0).abs() < 1e-9 && (clock[40] - 60.0).abs() < 1e-9);
        let window = half_window(0.08, truth.len());
        let worst_mm = |smoothed: &[Pose]| {
            smoothed
                .iter()
                .zip(&truth)
                .map(|(s, t)| 1000.0 * (s.position() - t.position()).norm())
                .fold(0.0, f64::max)
        };
        let in_time = worst_mm(&smoothed_positions(&truth, &clock, window));
        assert!(in_time < 1e-6, "{in_time} mm");
        // In frame order the quadratic bends across the gap by millimetres.
        let in_order = worst_mm(&smoothed_positions(&truth, &frame_clock(&[], 100), window));
        assert!(in_order > 5.0, "{in_order} mm");
        // Times that do not advance fall back to frame numbers.
        assert_eq!(frame_clock(&[1.5; 4], 4), vec![0.0, 1.0, 2.0, 3.0]);
    }

    #[test]
    fn no_window_or_too_few_frames_keep_the_poses() {
        assert_eq!(half_window(0.0, 120), 0);
        assert_eq!(half_window(0.08, 120), 10);
        assert_eq!(half_window(0.08, 20), 3);
        let (_, tracked) = sweep(60, 0.002, 5);
        let clock = frame_clock(&[], 60);
        assert_eq!(smoothed_positions(&tracked, &clock, 0), tracked);
        assert_eq!(
            smoothed_positions(&tracked[..3], &clock[..3], 6),
            tracked[..3].to_vec()
        );
        assert_eq!(smoothed_positions(&tracked, &clock[..59], 6), tracked);
    }
}
