//! Scoring detections against the truth (`evaluation.md`): a detection matches a true camera
//! within `max(8 mm, 2% of the screen diagonal)`, each true camera matching at most one
//! detection, nearest pairs first; rates come with their counts and 95% Wilson intervals.
//!
//! Nothing here runs before detection has finished: it takes finished detections and the
//! truth, never the other way round.

use nalgebra::Vector3;
use nirf_tof::truth::{Detections, Truth};
use serde::{Deserialize, Serialize};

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

/// Scores one scan: greedy nearest-first matching in world coordinates.
pub fn score_scan(detections: &Detections, truth: &Truth) -> ScanScore {
    let radius = match_radius_m(truth.screen_diagonal_m());
    let mut pairs: Vec<(f64, usize, usize)> = Vec::new();
    for (i, c) in truth.cameras.iter().enumerate() {
        for (j, d) in detections.cameras.iter().enumerate() {
            let dist = (Vector3::from(c.position_m) - Vector3::from(d.position_m)).norm();
            if dist <= radius {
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
