//! Scoring detections against the truth (`evaluation.md`): a detection matches a true camera
//! within `max(8 mm, 2% of the screen diagonal)`, each true camera matching at most one
//! detection, nearest pairs first; rates come with their counts and 95% Wilson intervals.
//!
//! Distances are measured on the screen: the offset between a detection and a camera is
//! taken in the true screen's plane, its component along the screen's normal ignored (up to
//! [`MAX_NORMAL_OFFSET_M`]). A ToF sensor's absolute range carries an amplitude-related bias
//! of up to a few centimetres (`tof-physics.md`), so a detection right on the camera can sit
//! 5 to 10 mm in front of or behind it in depth; `evaluation.md` allows the on-screen
//! distance where world positions are not comparable, and along the normal they are not.
//!
//! Nothing here runs before detection has finished: it takes finished detections and the
//! truth, never the other way round.

use nalgebra::Vector3;
use nirf_tof::truth::{Detections, Truth};
use serde::{Deserialize, Serialize};

/// A detection farther than this from a camera along the screen's normal never matches it
/// (a reflection off the wall behind, say), metres.
pub const MAX_NORMAL_OFFSET_M: f64 = 0.05;

/// The unit normal of the truth's screen, from its corners.
fn screen_normal(truth: &Truth) -> Vector3<f64> {
    let c = truth.screen.corners_m.map(Vector3::from);
    let n = (c[1] - c[0]).cross(&(c[3] - c[0]));
    if n.norm() > 1e-12 {
        n.normalize()
    } else {
        Vector3::z()
    }
}

/// The on-screen distance between a detection at `p` and a camera at `c`, or `None` when
/// they lie farther apart along the normal `n` than [`MAX_NORMAL_OFFSET_M`].
pub fn on_screen_distance(p: &Vector3<f64>, c: &Vector3<f64>, n: &Vector3<f64>) -> Option<f64> {
    let d = p - c;
    let along = d.dot(n);
    (along.abs() <= MAX_NORMAL_OFFSET_M).then(|| (d - n * along).norm())
}

/// The match radius for a screen of diagonal `diagonal_m`, metres.
pub fn match_radius_m(diagonal_m: f64) -> f64 {
    (0.02 * diagonal_m).max(0.008)
}

/// How one scan's detections compare with its truth.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
pub struct ScanScore {
    /// True cameras.
    pub cameras: u32,
    /// True cameras matched by a detection.
    pub matched: u32,
    /// Detections.
    pub detections: u32,
    /// Detections that matched no camera.
    pub false_positives: u32,
}

/// Scores one scan: greedy nearest-first matching by on-screen distance.
pub fn score_scan(detections: &Detections, truth: &Truth) -> ScanScore {
    let radius = match_radius_m(truth.screen_diagonal_m());
    let normal = screen_normal(truth);
    let mut pairs: Vec<(f64, usize, usize)> = Vec::new();
    for (i, c) in truth.cameras.iter().enumerate() {
        for (j, d) in detections.cameras.iter().enumerate() {
            let dist = on_screen_distance(
                &Vector3::from(d.position_m),
                &Vector3::from(c.position_m),
                &normal,
            );
            if let Some(dist) = dist.filter(|&x| x <= radius) {
                pairs.push((dist, i, j));
            }
        }
    }
    pairs.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut camera_used = vec![false; truth.cameras.len()];
    let mut detection_used = vec![false; detections.cameras.len()];
    let mut matched = 0;
    for (_, i, j) in pairs {
        if !camera_used[i] && !detection_used[j] {
            camera_used[i] = true;
            detection_used[j] = true;
            matched += 1;
        }
    }
    ScanScore {
        cameras: truth.cameras.len() as u32,
        matched,
        detections: detections.cameras.len() as u32,
        false_positives: detections.cameras.len() as u32 - matched,
    }
}

/// A rate with its count and 95% Wilson interval.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Rate {
    /// Successes.
    pub hits: u32,
    /// Trials.
    pub total: u32,
    /// `hits / total` (`NaN` without trials).
    pub rate: f64,
    /// Lower end of the 95% Wilson interval.
    pub low: f64,
    /// Upper end.
    pub high: f64,
}

impl Rate {
    /// The rate of `hits` in `total`.
    pub fn new(hits: u32, total: u32) -> Self {
        if total == 0 {
            return Self {
                hits,
                total,
                rate: f64::NAN,
                low: f64::NAN,
                high: f64::NAN,
            };
        }
        let (k, n, z) = (f64::from(hits), f64::from(total), 1.959_963_984_540_054);
        let p = k / n;
        let denom = 1.0 + z * z / n;
        let centre = (p + z * z / (2.0 * n)) / denom;
        let half = z * (p * (1.0 - p) / n + z * z / (4.0 * n * n)).sqrt() / denom;
        Self {
            hits,
            total,
            rate: p,
            low: (centre - half).max(0.0),
            high: (centre + half).min(1.0),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nirf_tof::truth::{
        DETECTIONS_FORMAT, DetectedCamera, DetectedScreen, GridSize, TRUTH_FORMAT, TruthCamera,
        TruthScreen, Votes,
    };

    fn truth(cameras: &[[f64; 3]]) -> Truth {
        Truth {
            format: TRUTH_FORMAT.into(),
            screen: TruthScreen {
                corners_m: [[0.0; 3]; 4],
                width_m: 0.15,
                height_m: 0.07,
            },
            cameras: cameras
                .iter()
                .map(|p| TruthCamera {
                    position_m: *p,
                    screen_uv: [0.5, 0.5],
                    lens_diameter_mm: 3.0,
                    fov_deg: 78.0,
                    depth_behind_surface_mm: 2.0,
                })
                .collect(),
            conditions: serde_json::Value::Null,
            noise_free: None,
            true_poses: Vec::new(),
            translucent_regions: Vec::new(),
        }
    }

    fn found(points: &[[f64; 3]]) -> Detections {
        Detections {
            format: DETECTIONS_FORMAT.into(),
            screen: DetectedScreen {
                corners_m: [[0.0; 3]; 4],
                grid: GridSize { rows: 1, cols: 1 },
            },
            cameras: points
                .iter()
                .map(|p| DetectedCamera {
                    position_m: *p,
                    screen_uv: None,
                    cell: [0, 0],
                    confidence: 1.0,
                    votes: Votes {
                        time_slots: 1,
                        agreeing: 1,
                    },
                })
                .collect(),
        }
    }

    #[test]
    fn the_match_radius_is_8_mm_on_a_phone_and_2_percent_of_a_tv_diagonal() {
        assert!((match_radius_m(0.165) - 0.008).abs() < 1e-12);
        assert!((match_radius_m(1.64) - 0.0328).abs() < 1e-12);
    }

    #[test]
    fn each_camera_matches_at_most_one_detection_nearest_first() {
        let t = truth(&[[0.0, 0.0, 0.0], [0.05, 0.0, 0.0]]);
        // Two detections near the first camera (5 and 3 mm), one 20 mm from the second.
        let d = found(&[[0.005, 0.0, 0.0], [0.0, 0.003, 0.0], [0.07, 0.0, 0.0]]);
        let s = score_scan(&d, &t);
        assert_eq!(
            s,
            ScanScore {
                cameras: 2,
                matched: 1,
                detections: 3,
                false_positives: 2
            }
        );
        let none = score_scan(&found(&[]), &truth(&[]));
        assert_eq!(none, ScanScore::default());
    }

    #[test]
    fn depth_along_the_normal_is_ignored_up_to_a_bound() {
        // The test screen's corners are all zero, so its normal falls back to z.
        let t = truth(&[[0.0, 0.0, 0.0]]);
        // 9 mm in front of the camera but 2 mm beside it: a match on a phone.
        let s = score_scan(&found(&[[0.002, 0.0, -0.009]]), &t);
        assert_eq!(s.matched, 1);
        // 6 cm behind (the wall): no match however close on the screen.
        let s = score_scan(&found(&[[0.0, 0.0, 0.06]]), &t);
        assert_eq!(s.matched, 0);
        let n = Vector3::new(0.0, 0.0, 1.0);
        let d = on_screen_distance(&Vector3::new(0.003, 0.004, 0.02), &Vector3::zeros(), &n);
        assert!((d.expect("within the bound") - 0.005).abs() < 1e-12);
    }

    #[test]
    fn wilson_intervals_match_hand_computed_values() {
        // 47/50: p = 0.94, Wilson 95% interval about [0.838, 0.979].
        let r = Rate::new(47, 50);
        assert!((r.rate - 0.94).abs() < 1e-12);
        assert!(
            (r.low - 0.8378).abs() < 1e-3 && (r.high - 0.9794).abs() < 1e-3,
            "{r:?}"
        );
        let zero = Rate::new(0, 20);
        assert!(
            zero.low == 0.0 && (zero.high - 0.1611).abs() < 1e-3,
            "{zero:?}"
        );
        assert!(Rate::new(0, 0).rate.is_nan());
    }
}
