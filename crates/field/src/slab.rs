//! The slab around the screen that the field covers, and the rays through it.
//!
//! Local frame of the slab: `z` is the screen normal pointing into the screen (away from the
//! sensor), `x` runs along the screen to the right as the sensor sees it, `y` down; the
//! surface is at `z = 0`, so cameras behind it sit at small positive `z`.
//!
//! Finding the slab in a bundle's data (the screen's plane and outline) is not here yet: see
//! the field issue's note for what was tried and why it is harder than a plane fit.

use nalgebra::{Point3, Vector3};
use nirf_tof::{Pose, SensorSpec};
use serde::{Deserialize, Serialize};

/// A box around the screen, in the slab's local frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScreenSlab {
    /// Local-to-world transform.
    pub local_to_world: Pose,
    /// Box minimum corner, local metres.
    pub min: [f64; 3],
    /// Box maximum corner, local metres.
    pub max: [f64; 3],
}

/// The world-frame ray through pixel `(u, v)` from `pose`: origin and unit direction.
pub fn pixel_ray(spec: &SensorSpec, pose: &Pose, u: f64, v: f64) -> (Vector3<f64>, Vector3<f64>) {
    let rc = spec.intrinsics.ray_camera(u, v);
    let iso = pose.isometry();
    let d = (iso.rotation * Vector3::new(rc[0], rc[1], rc[2])).normalize();
    (iso.translation.vector, d)
}

impl ScreenSlab {
    /// A world point in the slab's local frame.
    pub fn to_local(&self, p: &Vector3<f64>) -> Vector3<f64> {
        self.local_to_world
            .isometry()
            .inverse_transform_point(&Point3::from(*p))
            .coords
    }

    /// A world direction in the slab's local frame.
    pub fn dir_to_local(&self, d: &Vector3<f64>) -> Vector3<f64> {
        self.local_to_world.isometry().rotation.inverse() * d
    }

    /// A local point in the world frame.
    pub fn to_world(&self, p: &Vector3<f64>) -> Vector3<f64> {
        self.local_to_world
            .isometry()
            .transform_point(&Point3::from(*p))
            .coords
    }

    /// Where a local-frame ray enters and leaves the box, if it crosses it.
    pub fn intersect_local(&self, o: &Vector3<f64>, d: &Vector3<f64>) -> Option<(f64, f64)> {
        let (mut t0, mut t1) = (0.0f64, f64::INFINITY);
        for k in 0..3 {
            if d[k].abs() < 1e-12 {
                if o[k] < self.min[k] || o[k] > self.max[k] {
                    return None;
                }
                continue;
            }
            let (a, b) = ((self.min[k] - o[k]) / d[k], (self.max[k] - o[k]) / d[k]);
            t0 = t0.max(a.min(b));
            t1 = t1.min(a.max(b));
        }
        (t1 > t0).then_some((t0, t1))
    }

    /// The box's size, metres.
    pub fn size(&self) -> [f64; 3] {
        [
            self.max[0] - self.min[0],
            self.max[1] - self.min[1],
            self.max[2] - self.min[2],
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn slab() -> ScreenSlab {
        // Local frame: origin at (0, 0, 1), axes rotated 90 degrees about world y.
        let iso = nalgebra::Isometry3::from_parts(
            nalgebra::Translation3::new(0.0, 0.0, 1.0),
            nalgebra::UnitQuaternion::from_axis_angle(
                &Vector3::y_axis(),
                std::f64::consts::FRAC_PI_2,
            ),
        );
        ScreenSlab {
            local_to_world: Pose::from_isometry(&iso),
            min: [-0.1, -0.05, -0.01],
            max: [0.1, 0.05, 0.04],
        }
    }

    #[test]
    fn points_and_directions_go_to_the_local_frame_and_back() {
        let s = slab();
        let p = Vector3::new(0.3, -0.2, 0.7);
        let back = s.to_world(&s.to_local(&p));
        assert!((back - p).norm() < 1e-12);
        // Local z is world x after a quarter turn about y.
        let d = s.dir_to_local(&Vector3::x());
        assert!((d - Vector3::z()).norm() < 1e-12, "{d:?}");
    }

    #[test]
    fn rays_enter_and_leave_the_box_where_its_faces_are() {
        let s = slab();
        let (t0, t1) = s
            .intersect_local(&Vector3::new(0.0, 0.0, -0.5), &Vector3::z())
            .expect("crosses");
        assert!(
            (t0 - 0.49).abs() < 1e-12 && (t1 - 0.54).abs() < 1e-12,
            "{t0} {t1}"
        );
        let d = Vector3::new(0.1, 0.0, 1.0).normalize();
        let (t0, t1) = s
            .intersect_local(&Vector3::new(0.0, 0.0, -0.5), &d)
            .expect("crosses");
        assert!((t0 * d.z - 0.49).abs() < 1e-9 && (t1 * d.z - 0.54).abs() < 1e-9);
        // Steeper, it leaves through the side before reaching the back.
        let d = Vector3::new(0.19, 0.0, 1.0).normalize();
        let (t0, t1) = s
            .intersect_local(&Vector3::new(0.0, 0.0, -0.5), &d)
            .expect("crosses");
        assert!((t1 * d.x - 0.1).abs() < 1e-9 && t0 < t1);
        assert!(
            s.intersect_local(&Vector3::new(1.0, 0.0, -0.5), &Vector3::z())
                .is_none()
        );
        assert_eq!(s.size(), [0.2, 0.1, 0.05]);
    }

    #[test]
    fn a_pixel_ray_points_where_the_camera_looks() {
        let spec = SensorSpec::nimbus_3d();
        let pose = Pose::look_at(
            Vector3::new(0.0, 0.0, -0.6),
            Vector3::zeros(),
            Vector3::y(),
            0.0,
        );
        let (o, d) = pixel_ray(&spec, &pose, spec.intrinsics.cx, spec.intrinsics.cy);
        assert!((o - Vector3::new(0.0, 0.0, -0.6)).norm() < 1e-12);
        assert!((d - Vector3::z()).norm() < 1e-9);
    }
}
