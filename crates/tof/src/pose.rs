//! Sensor poses: camera-to-world transforms in the bundle's convention (camera x right,
//! y down, z forward; `orientation_xyzw` rotates camera axes into world axes).

use nalgebra::{
    Isometry3, Matrix3, Point3, Quaternion, Rotation3, Translation3, UnitQuaternion, Vector3,
};
use serde::{Deserialize, Serialize};

/// A camera-to-world pose as written in `capture.json`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    /// The optical centre in world metres.
    pub position_m: [f64; 3],
    /// Unit quaternion `[x, y, z, w]` rotating camera axes into world axes.
    pub orientation_xyzw: [f64; 4],
}

impl Pose {
    /// The identity pose at `position_m`.
    pub fn at(position_m: [f64; 3]) -> Self {
        Self {
            position_m,
            orientation_xyzw: [0.0, 0.0, 0.0, 1.0],
        }
    }

    /// A pose at `eye` looking at `target`, with camera y (down) as close as possible to
    /// `down` (world), then rolled by `roll_rad` about the viewing axis.
    pub fn look_at(
        eye: Vector3<f64>,
        target: Vector3<f64>,
        down: Vector3<f64>,
        roll_rad: f64,
    ) -> Self {
        let z = (target - eye).normalize();
        let mut x = down.cross(&z);
        if x.norm() < 1e-9 {
            x = Vector3::x().cross(&z);
        }
        let x = x.normalize();
        let y = z.cross(&x);
        let rot = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, z]));
        let roll = Rotation3::from_axis_angle(&Vector3::z_axis(), roll_rad);
        let q = UnitQuaternion::from_rotation_matrix(&(rot * roll));
        Self::from_isometry(&Isometry3::from_parts(Translation3::from(eye), q))
    }

    /// The norm of the orientation quaternion (1 for a valid pose).
    pub fn quaternion_norm(&self) -> f64 {
        self.orientation_xyzw
            .iter()
            .map(|c| c * c)
            .sum::<f64>()
            .sqrt()
    }

    /// The transform, normalising the quaternion.
    pub fn isometry(&self) -> Isometry3<f64> {
        let [x, y, z, w] = self.orientation_xyzw;
        let q = UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z));
        let [px, py, pz] = self.position_m;
        Isometry3::from_parts(Translation3::new(px, py, pz), q)
    }

    /// The pose of a transform.
    pub fn from_isometry(iso: &Isometry3<f64>) -> Self {
        let q = iso.rotation.quaternion();
        // Keep w >= 0 so that equal rotations print alike.
        let sign = if q.w < 0.0 { -1.0 } else { 1.0 };
        Self {
            position_m: [iso.translation.x, iso.translation.y, iso.translation.z],
            orientation_xyzw: [sign * q.i, sign * q.j, sign * q.k, sign * q.w],
        }
    }

    /// The optical centre.
    pub fn position(&self) -> Vector3<f64> {
        Vector3::from(self.position_m)
    }

    /// The viewing direction (camera z) in world axes.
    pub fn forward(&self) -> Vector3<f64> {
        self.isometry().rotation * Vector3::z()
    }

    /// A world point in camera coordinates.
    pub fn world_to_camera(&self, p: &Vector3<f64>) -> Vector3<f64> {
        self.isometry()
            .inverse_transform_point(&Point3::from(*p))
            .coords
    }

    /// Translation distance (metres) and rotation angle (degrees) between two poses.
    pub fn difference(&self, other: &Pose) -> (f64, f64) {
        let a = self.isometry();
        let b = other.isometry();
        let dt = (a.translation.vector - b.translation.vector).norm();
        let dr = a.rotation.angle_to(&b.rotation).to_degrees();
        (dt, dr)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn look_at_points_camera_z_at_the_target_with_y_down() {
        let pose = Pose::look_at(
            Vector3::new(0.3, -0.1, -0.6),
            Vector3::zeros(),
            Vector3::y(),
            0.0,
        );
        let target_cam = pose.world_to_camera(&Vector3::zeros());
        assert!(target_cam.x.abs() < 1e-9 && target_cam.y.abs() < 1e-9 && target_cam.z > 0.6);
        // A point below the target (world +y is down) appears below the centre (camera +y).
        let below = pose.world_to_camera(&Vector3::new(0.0, 0.05, 0.0));
        assert!(below.y > 0.0);
        assert!((pose.quaternion_norm() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn identity_pose_looks_along_world_z() {
        let pose = Pose::look_at(
            Vector3::new(0.0, 0.0, -1.0),
            Vector3::zeros(),
            Vector3::y(),
            0.0,
        );
        let (dt, dr) = pose.difference(&Pose::at([0.0, 0.0, -1.0]));
        assert!(dt < 1e-12 && dr < 1e-6, "{dt} {dr}");
    }
}
