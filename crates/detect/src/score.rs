//! Scoring detections against the truth (`evaluation.md`): a detection matches a true camera
//! within `max(8 mm, 2% of the screen diagonal)`, each true camera matching at most one
//! detection, nearest pairs first; rates come with their counts and 95% Wilson intervals.
//!
//! Distances are measured on the screen, as `evaluation.md` allows where world positions are
//! not comparable, and here they are not:
//! - A detection that says where it lies on the screen it found (`screen_uv`) is placed at
//!   that spot of the true screen (its width and height), and measured against the camera's
//!   own `screen_uv`. The detector's world frame is the tracker's: a common bias of the
//!   tracked poses moves the screen and every camera found on it together, which says
//!   nothing of where on the screen the camera is. Measured on seed 1001 of the suite: the
//!   screen found and the camera on it both 11 mm off in the world, the camera 1.2 mm off on
//!   the screen. Where on the screen is what an operator acts on.
//! - A detection without `screen_uv` is measured in the world: the offset is taken in the
//!   true screen's plane, its component along the normal ignored (up to
//!   [`MAX_NORMAL_OFFSET_M`]). A ToF sensor's absolute range carries an amplitude-related
//!   bias of up to a few centimetres (`tof-physics.md`), so a detection right on the camera
//!   can sit 5 to 10 mm in front of or behind it in depth.
//!
//! Nothing here runs before detection has finished: it takes finished detections and the
//! truth, never the other way round.

use nalgebra::Vector3;
use nirf_tof::truth::{DetectedCamera, Detections, Truth, TruthCamera};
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

/// The smallest match radius, metres: a phone's (`evaluation.md`: max(8 mm, 2% of the
/// diagonal)).
pub const MIN_MATCH_RADIUS_M: f64 = 0.008;

/// The match radius for a screen of diagonal `diagonal_m`, metres.
pub fn match_radius_m(diagonal_m: f64) -> f64 {
    (0.02 * diagonal_m).max(MIN_MATCH_RADIUS_M)
}

/// The on-screen distance from the spot `uv` of the screen to the nearest true camera,
/// metres; `None` for a scan without cameras. For labelling what a stage looked at, after
/// detection has finished.
pub fn nearest_camera_m(uv: [f64; 2], truth: &Truth) -> Option<f64> {
    truth
        .cameras
        .iter()
        .map(|c| uv_distance(uv, c.screen_uv, truth))
        .min_by(f64::total_cmp)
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

/// The on-screen distance between the spots `a` and `b` of the true screen, in screen
/// coordinates, metres.
pub fn uv_distance(a: [f64; 2], b: [f64; 2], truth: &Truth) -> f64 {
    ((a[0] - b[0]) * truth.screen.width_m).hypot((a[1] - b[1]) * truth.screen.height_m)
}

/// How far detection `d` lies from true camera `c` on the screen (see the module docs), or
/// `None` when a detection placed in the world is too far off the screen's plane.
pub fn detection_distance(d: &DetectedCamera, c: &TruthCamera, truth: &Truth) -> Option<f64> {
    match d.screen_uv {
        Some(uv) => Some(uv_distance(uv, c.screen_uv, truth)),
        None => on_screen_distance(
            &Vector3::from(d.position_m),
            &Vector3::from(c.position_m),
            &screen_normal(truth),
        ),
    }
}

/// Scores one scan: greedy nearest-first matching by on-screen distance.
pub fn score_scan(detections: &Detections, truth: &Truth) -> ScanScore {
    let radius = match_radius_m(truth.screen_diagonal_m());
    let mut pairs: Vec<(f64, usize, usize)> = Vec::new();
    for (i, c) in truth.cameras.iter().enumerate() {
        for (j, d) in detections.cameras.iter().enumerate() {
            let dist = detection_distance(d, c, truth);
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
    fn a_detection_that_says_where_it_is_on_the_screen_is_measured_there() {
        // The true camera sits at uv (0.5, 0.5) of a 150 x 70 mm screen, at the origin.
        let t = truth(&[[0.0, 0.0, 0.0]]);
        let at = |uv: [f64; 2], p: [f64; 3]| {
            let mut d = found(&[p]);
            d.cameras[0].screen_uv = Some(uv);
            d
        };
        // The tracker's frame 11 mm off: in the world the detection misses, on the screen it
        // is 0.01 * 150 = 1.5 mm from the camera.
        let shifted = at([0.51, 0.5], [0.008, 0.0075, 0.0]);
        assert_eq!(score_scan(&shifted, &t).matched, 1);
        assert_eq!(score_scan(&found(&[[0.008, 0.0075, 0.0]]), &t).matched, 0);
        // Right on the camera in the world but pointing 0.12 * 70 = 8.4 mm away on the screen:
        // no match (the radius is 8 mm on a phone).
        let elsewhere = at([0.5, 0.62], [0.0, 0.0, 0.0]);
        assert_eq!(
            score_scan(&elsewhere, &t),
            ScanScore {
                cameras: 1,
                matched: 0,
                detections: 1,
                false_positives: 1,
            }
        );
        let d = detection_distance(&elsewhere.cameras[0], &t.cameras[0], &t).expect("on screen");
        assert!((d - 0.0084).abs() < 1e-12, "{d}");
        assert!((nearest_camera_m([0.5, 0.62], &t).expect("a camera") - 0.0084).abs() < 1e-12);
        assert_eq!(nearest_camera_m([0.5, 0.5], &truth(&[])), None);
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
