//! Hand-held sweeps in front of the screen (paper, section 6.1, Fig. 10c) and the tracking
//! noise of the poses a device reports.

use nalgebra::{Isometry3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::pose::Pose;
use crate::seeded_rng::SeededRng;

/// How a sweep is made.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SweepConfig {
    /// Mean distance from the screen centre, metres (about 0.6 for a phone, metres for a TV).
    pub distance_m: f64,
    /// Relative variation of the distance over the sweep.
    pub distance_variation: f64,
    /// Azimuth range, degrees, centred on the screen normal (the paper's 120-degree range).
    pub azimuth_range_deg: f64,
    /// Amplitude of the vertical motion, degrees of elevation.
    pub elevation_amplitude_deg: f64,
    /// Hand shake: position amplitude, metres.
    pub shake_m: f64,
    /// Hand shake: orientation amplitude, degrees.
    pub shake_deg: f64,
    /// Aim error: how far from the screen centre the sensor points, metres (slowly varying).
    pub aim_error_m: f64,
    /// Seconds between kept frames (every third frame at 30 fps).
    pub frame_interval_s: f64,
}

impl Default for SweepConfig {
    fn default() -> Self {
        Self::phone()
    }
}

impl SweepConfig {
    /// A phone sweep at about 60 cm.
    pub fn phone() -> Self {
        Self {
            distance_m: 0.6,
            distance_variation: 0.12,
            azimuth_range_deg: 120.0,
            elevation_amplitude_deg: 10.0,
            shake_m: 0.0015,
            shake_deg: 0.25,
            aim_error_m: 0.012,
            frame_interval_s: 0.1,
        }
    }

    /// A TV sweep at about 2 m: the whole 65-inch panel (1.43 x 0.81 m) stays inside the
    /// sensor's 66 x 56 degree view across the 120-degree sweep, its near edge included,
    /// so every frame shows the screen's outline. From 1.2 m it overflowed the view in most
    /// frames, and the screen could not be outlined in half the scans.
    pub fn tv() -> Self {
        Self {
            distance_m: 2.0,
            aim_error_m: 0.08,
            ..Self::phone()
        }
    }
}

/// Tracking noise added to reported poses.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct TrackingNoise {
    /// White position noise per axis, metres.
    pub position_m: f64,
    /// White orientation noise per axis, degrees.
    pub orientation_deg: f64,
    /// Drift of position over the whole scan (random walk), metres.
    pub position_drift_m: f64,
    /// Drift of orientation over the whole scan, degrees.
    pub orientation_drift_deg: f64,
}

impl Default for TrackingNoise {
    fn default() -> Self {
        Self {
            position_m: 0.002,
            orientation_deg: 0.15,
            position_drift_m: 0.005,
            orientation_drift_deg: 0.3,
        }
    }
}

/// One frame of a trajectory.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrajectoryFrame {
    /// Capture time, seconds.
    pub time_s: f64,
    /// Exact pose.
    pub pose: Pose,
}

/// A hand-held sweep of `frames` frames around a screen centred on the origin, facing `-z`.
pub fn sweep(config: &SweepConfig, frames: usize, seed: u64) -> Vec<TrajectoryFrame> {
    let mut rng = SeededRng::new(seed, &[0x7EA7]);
    let half_az = 0.5 * config.azimuth_range_deg.to_radians() * rng.range(0.85, 1.0);
    let direction = if rng.uniform() < 0.5 { 1.0 } else { -1.0 };
    let elev0 = rng.range(-5.0, 10.0).to_radians();
    let elev_amp = config.elevation_amplitude_deg.to_radians();
    let elev_phase = rng.range(0.0, std::f64::consts::TAU);
    let dist_phase = rng.range(0.0, std::f64::consts::TAU);
    // Hand shake: a few sinusoids at 2-9 Hz with random phases, per axis.
    let shake: Vec<(f64, f64, usize)> = (0..12)
        .map(|k| {
            (
                rng.range(2.0, 9.0),
                rng.range(0.0, std::f64::consts::TAU),
                k % 6,
            )
        })
        .collect();
    let aim_phase = [
        rng.range(0.0, 6.3),
        rng.range(0.0, 6.3),
        rng.range(0.0, 6.3),
    ];
    let duration = config.frame_interval_s * frames.saturating_sub(1).max(1) as f64;
    (0..frames)
        .map(|k| {
            let time_s = k as f64 * config.frame_interval_s;
            let s = time_s / duration; // 0..1
            // Eased azimuth: slower at the ends, as a hand turns around.
            let eased = 0.5 - 0.5 * (std::f64::consts::PI * s).cos();
            let az = direction * half_az * (2.0 * eased - 1.0);
            let el = elev0 + elev_amp * (std::f64::consts::TAU * 1.3 * s + elev_phase).sin();
            let r = config.distance_m
                * (1.0
                    + config.distance_variation
                        * (std::f64::consts::TAU * 0.8 * s + dist_phase).sin());
            let mut eye = Vector3::new(
                r * el.cos() * az.sin(),
                -r * el.sin(),
                -r * el.cos() * az.cos(),
            );
            let mut ang = [0.0; 3];
            for &(freq, phase, axis) in &shake {
                let v = (std::f64::consts::TAU * freq * time_s + phase).sin() / 2.0;
                if axis < 3 {
                    eye[axis] += config.shake_m * v;
                } else {
                    ang[axis - 3] += config.shake_deg.to_radians() * v;
                }
            }
            let aim = Vector3::new(
                config.aim_error_m * (std::f64::consts::TAU * 0.5 * s + aim_phase[0]).sin(),
                config.aim_error_m * (std::f64::consts::TAU * 0.7 * s + aim_phase[1]).sin(),
                0.0,
            );
            let roll = 3f64.to_radians() * (std::f64::consts::TAU * 0.4 * s + aim_phase[2]).sin();
            let base = Pose::look_at(eye, aim, Vector3::y(), roll).isometry();
            let jitter = UnitQuaternion::from_euler_angles(ang[0], ang[1], ang[2]);
            let pose = Pose::from_isometry(&Isometry3::from_parts(
                base.translation,
                base.rotation * jitter,
            ));
            TrajectoryFrame { time_s, pose }
        })
        .collect()
}

/// The poses a tracker would report for `truth`: white noise plus slow drift.
pub fn tracked_poses(truth: &[TrajectoryFrame], noise: &TrackingNoise, seed: u64) -> Vec<Pose> {
    let mut rng = SeededRng::new(seed, &[0x7EAC]);
    let n = truth.len().max(1) as f64;
    let step_p = noise.position_drift_m / n.sqrt();
    let step_r = noise.orientation_drift_deg.to_radians() / n.sqrt();
    let mut drift_p = Vector3::zeros();
    let mut drift_r = Vector3::zeros();
    truth
        .iter()
        .map(|f| {
            drift_p += Vector3::new(rng.normal(), rng.normal(), rng.normal()) * step_p;
            drift_r += Vector3::new(rng.normal(), rng.normal(), rng.normal()) * step_r;
            let dp =
                drift_p + Vector3::new(rng.normal(), rng.normal(), rng.normal()) * noise.position_m;
            let white = noise.orientation_deg.to_radians();
            let dr = drift_r + Vector3::new(rng.normal(), rng.normal(), rng.normal()) * white;
            let iso = f.pose.isometry();
            let rot = UnitQuaternion::from_scaled_axis(dr) * iso.rotation;
            Pose::from_isometry(&Isometry3::from_parts(
                (iso.translation.vector + dp).into(),
                rot,
            ))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_phone_sweep_stays_in_front_of_the_screen_and_looks_at_it() {
        let frames = sweep(&SweepConfig::phone(), 120, 3);
        assert_eq!(frames.len(), 120);
        let mut az_min = f64::MAX;
        let mut az_max = f64::MIN;
        for f in &frames {
            let p = f.pose.position();
            assert!(p.z < -0.2, "in front: {p:?}");
            assert!((0.45..0.75).contains(&p.norm()), "distance {}", p.norm());
            let az = p.x.atan2(-p.z).to_degrees();
            az_min = az_min.min(az);
            az_max = az_max.max(az);
            // The screen centre is near the image centre.
            let c = f.pose.world_to_camera(&Vector3::zeros());
            assert!((c.x / c.z).abs() < 0.1 && (c.y / c.z).abs() < 0.1);
        }
        assert!(az_max - az_min > 90.0, "azimuth range {az_min}..{az_max}");
    }

    #[test]
    fn tracked_poses_are_off_by_millimetres_and_tenths_of_a_degree() {
        let frames = sweep(&SweepConfig::phone(), 120, 3);
        let tracked = tracked_poses(&frames, &TrackingNoise::default(), 3);
        let (mut sum_t, mut sum_r) = (0.0, 0.0);
        for (f, t) in frames.iter().zip(&tracked) {
            let (dt, dr) = f.pose.difference(t);
            sum_t += dt;
            sum_r += dr;
        }
        let (mt, mr) = (sum_t / 120.0, sum_r / 120.0);
        assert!((0.001..0.02).contains(&mt), "mean position error {mt}");
        assert!((0.05..1.0).contains(&mr), "mean rotation error {mr}");
    }
}
