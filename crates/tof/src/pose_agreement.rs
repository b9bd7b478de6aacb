//! How well a scan's poses agree with the exact ones, once what no measurement can see is
//! set aside: a common rigid error of every pose (the whole sweep moved or turned) moves
//! the scene a field learns and harms nothing, while each frame's own error blurs it.
//!
//! Two figures, both free of that common error:
//! - [`screen_agreement_px`]: where the frames see points of the screen. Each point is moved
//!   to where the poses agree best on seeing it where the exact poses see it; what is left
//!   is the frames' own misplacement, in pixels.
//! - [`view_direction_error_mrad`]: the direction each frame sees the screen from. The
//!   sensor positions are fitted onto the exact ones by one rigid motion; what is left of
//!   each position across the line to the screen, over the range, is how far the frame's
//!   view of a view-dependent panel (its lobe, its streaks) is off, in milliradians.
//!
//! The frames' own error in position is what a tracker's drift leaves after the outline's
//! alignment has turned each frame onto the screen: the image then agrees and the view
//! direction does not, which only the second figure shows.

use nalgebra::{Matrix3, Vector3};

use crate::pose::Pose;
use crate::sensor::Intrinsics;

/// The root mean square, over `points` (world metres) and the frames, of how far `poses`
/// project each point from where `exact` projects it, pixels, after each point is moved to
/// where `poses` agree best (least squares, Gauss-Newton). Frames where either projection
/// falls behind the sensor are left out; `None` when nothing is left or the lengths differ.
pub fn screen_agreement_px(
    intrinsics: &Intrinsics,
    poses: &[Pose],
    exact: &[Pose],
    points: &[[f64; 3]],
) -> Option<f64> {
    if poses.len() != exact.len() {
        return None;
    }
    let project = |p: &Pose, x: &Vector3<f64>| {
        let q = p.world_to_camera(x);
        intrinsics.project([q.x, q.y, q.z])
    };
    let (mut sum, mut count) = (0.0, 0usize);
    for point in points {
        let truth = Vector3::from(*point);
        let seen: Vec<(&Pose, (f64, f64))> = poses
            .iter()
            .zip(exact)
            .filter_map(|(p, e)| Some((p, project(e, &truth)?)))
            .collect();
        let residuals = |x: &Vector3<f64>| -> Vec<(f64, f64)> {
            seen.iter()
                .filter_map(|(p, t)| {
                    let a = project(p, x)?;
                    Some((a.0 - t.0, a.1 - t.1))
                })
                .collect()
        };
        let mut x = truth;
        for _ in 0..8 {
            // Normal equations with the Jacobian by central differences (0.1 mm).
            let h = 1e-4;
            let (mut jtj, mut jtr) = (Matrix3::zeros(), Vector3::zeros());
            let mut ok = true;
            for (p, t) in &seen {
                let Some(a) = project(p, &x) else {
                    continue;
                };
                let mut jac = [[0.0; 3]; 2];
                for c in 0..3 {
                    let mut dx = Vector3::zeros();
                    dx[c] = h;
                    match (project(p, &(x + dx)), project(p, &(x - dx))) {
                        (Some(u), Some(v)) => {
                            jac[0][c] = (u.0 - v.0) / (2.0 * h);
                            jac[1][c] = (u.1 - v.1) / (2.0 * h);
                        }
                        _ => ok = false,
                    }
                }
                let r = [a.0 - t.0, a.1 - t.1];
                for row in 0..2 {
                    for i in 0..3 {
                        jtr[i] += jac[row][i] * r[row];
                        for j in 0..3 {
                            jtj[(i, j)] += jac[row][i] * jac[row][j];
                        }
                    }
                }
            }
            let Some(step) = jtj.try_inverse().map(|inv| inv * jtr) else {
                break;
            };
            if !ok {
                break;
            }
            x -= step;
            if step.norm() < 1e-9 {
                break;
            }
        }
        for (a, b) in residuals(&x) {
            sum += a * a + b * b;
            count += 1;
        }
    }
    (count > 0).then(|| (sum / count as f64).sqrt())
}

/// The root mean square, over the frames, of how far `poses` see `target` (world metres)
/// from a direction other than `exact`'s, milliradians: the sensor positions are first
/// fitted onto the exact ones by the rigid motion of least squares (Kabsch), then each
/// frame's remaining position error across its exact line of sight to `target`, over its
/// range, is its direction's error. `None` for fewer than three frames or differing lengths.
pub fn view_direction_error_mrad(poses: &[Pose], exact: &[Pose], target: [f64; 3]) -> Option<f64> {
    if poses.len() != exact.len() || poses.len() < 3 {
        return None;
    }
    let a: Vec<Vector3<f64>> = poses.iter().map(Pose::position).collect();
    let b: Vec<Vector3<f64>> = exact.iter().map(Pose::position).collect();
    let n = a.len() as f64;
    let (ca, cb) = (
        a.iter().sum::<Vector3<f64>>() / n,
        b.iter().sum::<Vector3<f64>>() / n,
    );
    let h: Matrix3<f64> = a
        .iter()
        .zip(&b)
        .map(|(p, q)| (p - ca) * (q - cb).transpose())
        .sum();
    let svd = h.svd(true, true);
    let (u, v_t) = (svd.u?, svd.v_t?);
    let d = (v_t.transpose() * u.transpose()).determinant().signum();
    let rotation =
        v_t.transpose() * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, d)) * u.transpose();
    let target = Vector3::from(target);
    let mut sum = 0.0;
    for (p, q) in a.iter().zip(&b) {
        let moved = rotation * (p - ca) + cb;
        let sight = target - q;
        let range = sight.norm().max(1e-9);
        let u = sight / range;
        let e = moved - q;
        let across = e - u * e.dot(&u);
        sum += (1e3 * across.norm() / range).powi(2);
    }
    Some((sum / n).sqrt())
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Isometry3, UnitQuaternion};

    fn intrinsics() -> Intrinsics {
        Intrinsics {
            fx: 271.0,
            fy: 280.6,
            cx: 175.5,
            cy: 142.5,
        }
    }

    /// A sweep of `n` sensors 0.6 m from the origin, from 40 degrees one side to the other.
    fn sweep(n: usize) -> Vec<Pose> {
        (0..n)
            .map(|k| {
                let a = (-40.0 + 80.0 * k as f64 / (n - 1) as f64).to_radians();
                let eye = Vector3::new(0.6 * a.sin(), 0.05, -0.6 * a.cos());
                Pose::look_at(eye, Vector3::zeros(), Vector3::new(0.0, 1.0, 0.0), 0.0)
            })
            .collect()
    }

    fn moved(p: &Pose, by: &Isometry3<f64>) -> Pose {
        Pose::from_isometry(&(by * p.isometry()))
    }

    const SCREEN: [[f64; 3]; 3] = [[0.0, 0.0, 0.0], [0.08, 0.06, 0.0], [-0.08, -0.06, 0.0]];

    #[test]
    fn a_common_rigid_error_costs_nothing_and_a_frames_own_error_shows() {
        let exact = sweep(15);
        let k = intrinsics();
        // Every pose moved and turned alike: nothing to see in either figure.
        let common = Isometry3::new(
            Vector3::new(0.004, -0.003, 0.006),
            Vector3::new(0.01, -0.02, 0.005),
        );
        let shifted: Vec<Pose> = exact.iter().map(|p| moved(p, &common)).collect();
        let image = screen_agreement_px(&k, &shifted, &exact, &SCREEN).expect("frames");
        let view = view_direction_error_mrad(&shifted, &exact, [0.0; 3]).expect("frames");
        assert!(image < 1e-3, "a common error shows as {image} px");
        assert!(view < 1e-3, "a common error shows as {view} mrad");
        // One frame turned by 4 mrad about its own centre: the image moves by about a pixel
        // in that frame (271 px per radian), the direction it sees the screen from does not.
        let mut turned = exact.clone();
        let p = turned[7].isometry();
        let rot = UnitQuaternion::from_scaled_axis(Vector3::new(0.0, 0.004, 0.0));
        turned[7] = Pose::from_isometry(&Isometry3::from_parts(p.translation, rot * p.rotation));
        let image = screen_agreement_px(&k, &turned, &exact, &SCREEN).expect("frames");
        let view = view_direction_error_mrad(&turned, &exact, [0.0; 3]).expect("frames");
        // 1.08 px in one frame of 15 is 0.28 px rms, less what moving the points takes up.
        assert!(
            image > 0.15 && image < 0.3,
            "a turned frame shows as {image} px"
        );
        assert!(view < 1e-6, "a turn about the sensor shows as {view} mrad");
        // One frame moved 6 mm across its line of sight: 10 mrad off at 0.6 m, 2.6 mrad rms
        // over 15 frames (less the little the rigid fit takes up).
        let mut shifted = exact.clone();
        let p = shifted[7].isometry();
        shifted[7] = Pose::from_isometry(&Isometry3::from_parts(
            (p.translation.vector + Vector3::new(0.006, 0.0, 0.0)).into(),
            p.rotation,
        ));
        let view = view_direction_error_mrad(&shifted, &exact, [0.0; 3]).expect("frames");
        assert!(
            view > 2.2 && view < 2.7,
            "a moved frame shows as {view} mrad"
        );
    }

    #[test]
    fn mismatched_or_too_few_frames_have_no_figure() {
        let exact = sweep(5);
        let k = intrinsics();
        assert_eq!(screen_agreement_px(&k, &exact[..4], &exact, &SCREEN), None);
        assert_eq!(
            view_direction_error_mrad(&exact[..2], &exact[..2], [0.0; 3]),
            None
        );
        assert_eq!(
            view_direction_error_mrad(&exact[..4], &exact, [0.0; 3]),
            None
        );
    }
}
