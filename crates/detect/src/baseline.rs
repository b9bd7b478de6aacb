//! The combined-filter baseline: LAPD (Sami et al., SenSys 2021), the smartphone ToF
//! detector the paper compares against, applied frame by frame to the captured data.
//!
//! Per frame: candidates are the saturated pixels and the brightest ones (amplitude at least
//! [`BaselineConfig::bright_fraction`] of the frame's top percentile); 4-connected
//! components of them; kept when smaller than 9 pixels, nearly square (`|width - height| <= 1`)
//! and 10 to 150 cm away. LAPD ends with a small CNN over the candidate's patch; its weights
//! are not available here, so it is replaced by the test that CNN's input was built for: the
//! candidate's depth lies within 10 mm of the local median depth around it (a lens sits on
//! the surface it looks out of, a light or a reflection off something else does not).
//!
//! Across frames: every kept candidate becomes a world point; points within 6 cm merge into
//! anchors; an anchor's score grows by one each time it is seen again after the sensor has
//! moved more than 0.5 cm (a retro-reflection stays put while the sensor moves, noise does
//! not repeat) and shrinks by one each frame that has the anchor in view and does not see
//! it. Anchors with a score of at least [`BaselineConfig::min_score`] are reported.

use nalgebra::Vector3;
use nirf_tof::phasor::PhaseOutputs;
use nirf_tof::{PhaseFrame, Pose, SensorSpec};
use serde::{Deserialize, Serialize};

use crate::blob::{Blob, connected_components};

/// Settings of the combined filter (LAPD's values by default).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct BaselineConfig {
    /// Bright candidates reach this share of the frame's top-percentile amplitude.
    pub bright_fraction: f64,
    /// The percentile the brightness is measured against.
    pub top_percentile: f64,
    /// Blobs smaller than this many pixels.
    pub max_area_px: usize,
    /// `|width - height|` at most.
    pub max_aspect_difference: usize,
    /// Nearest and farthest candidate, metres.
    pub range_m: [f64; 2],
    /// The CNN's stand-in: depth within this much of the local median, metres.
    pub local_depth_tolerance_m: f64,
    /// Half-size of the window of the local median, pixels.
    pub local_window_px: usize,
    /// Candidates closer than this merge into one anchor, metres.
    pub merge_m: f64,
    /// A sighting adds to the score when the sensor moved more than this since the last,
    /// metres.
    pub min_motion_m: f64,
    /// What a frame that has the anchor in view and does not see it takes off the score.
    pub miss_penalty: f64,
    /// Reported anchors score at least this.
    pub min_score: f64,
}

impl Default for BaselineConfig {
    fn default() -> Self {
        Self {
            bright_fraction: 0.5,
            top_percentile: 0.999,
            max_area_px: 9,
            max_aspect_difference: 1,
            range_m: [0.10, 1.50],
            local_depth_tolerance_m: 0.010,
            local_window_px: 4,
            merge_m: 0.06,
            min_motion_m: 0.005,
            miss_penalty: 1.0,
            min_score: 3.0,
        }
    }
}

/// A candidate that passed the per-frame filters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Candidate {
    /// The frame's position in the scan.
    pub frame: usize,
    /// Centroid, pixels.
    pub pixel: [f64; 2],
    /// Radial distance, metres.
    pub distance_m: f64,
    /// World point.
    pub position_m: [f64; 3],
    /// Pixels in the blob.
    pub area: usize,
}

/// How many blobs each per-frame filter let through (summed over frames).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct FilterCounts {
    /// Bright or saturated blobs.
    pub blobs: usize,
    /// Of those, small and nearly square.
    pub shape: usize,
    /// Of those, within range.
    pub range: usize,
    /// Of those, at the local depth (the CNN's stand-in).
    pub local_depth: usize,
}

impl std::ops::AddAssign for FilterCounts {
    fn add_assign(&mut self, o: Self) {
        self.blobs += o.blobs;
        self.shape += o.shape;
        self.range += o.range;
        self.local_depth += o.local_depth;
    }
}

/// An anchor: candidates of several frames at one place.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Anchor {
    /// Mean world position of its candidates.
    pub position_m: [f64; 3],
    /// Its score.
    pub score: f64,
    /// Frames that saw it.
    pub sightings: usize,
    /// Frames that had it in view.
    pub in_view: usize,
}

fn median(values: &mut [f64]) -> Option<f64> {
    if values.is_empty() {
        return None;
    }
    let mid = values.len() / 2;
    let (_, m, _) = values.select_nth_unstable_by(mid, f64::total_cmp);
    Some(*m)
}

/// Which blobs of a frame pass the per-frame filters, as candidates.
pub fn frame_candidates(
    frame: &PhaseFrame,
    k: usize,
    spec: &SensorSpec,
    pose: &Pose,
    config: &BaselineConfig,
) -> (Vec<Candidate>, FilterCounts) {
    let mut counts = FilterCounts::default();
    let width = frame.width as usize;
    let height = frame.height as usize;
    let mut amps: Vec<f32> = frame
        .amplitude
        .iter()
        .zip(&frame.valid)
        .filter(|(_, v)| **v)
        .map(|(a, _)| *a)
        .collect();
    if amps.is_empty() {
        return (Vec::new(), counts);
    }
    amps.sort_by(f32::total_cmp);
    let top = amps[((amps.len() - 1) as f64 * config.top_percentile) as usize];
    let threshold = (config.bright_fraction * f64::from(top)) as f32;
    let mask: Vec<bool> = (0..frame.amplitude.len())
        .map(|i| frame.valid[i] && (frame.saturated[i] || frame.amplitude[i] >= threshold))
        .collect();
    let distance = |i: usize| {
        PhaseOutputs {
            p1: f64::from(frame.p1[i]),
            p2: f64::from(frame.p2[i]),
        }
        .distance_m(spec.modulation_hz)
    };
    let passes = |b: &Blob| {
        b.area() < config.max_area_px
            && b.width().abs_diff(b.height()) <= config.max_aspect_difference
    };
    let mut out = Vec::new();
    for blob in connected_components(&mask, &frame.amplitude, width) {
        counts.blobs += 1;
        if !passes(&blob) {
            continue;
        }
        counts.shape += 1;
        let d = distance(blob.peak_pixel);
        if d < config.range_m[0] || d > config.range_m[1] {
            continue;
        }
        counts.range += 1;
        // The CNN's stand-in: the depth around the blob (outside it).
        let r = config.local_window_px;
        let (u, v) = (blob.peak_pixel % width, blob.peak_pixel / width);
        let mut around = Vec::new();
        for y in v.saturating_sub(r)..(v + r + 1).min(height) {
            for x in u.saturating_sub(r)..(u + r + 1).min(width) {
                let j = y * width + x;
                if frame.valid[j] && !blob.pixels.contains(&j) && !mask[j] {
                    around.push(distance(j));
                }
            }
        }
        let Some(local) = median(&mut around) else {
            continue;
        };
        if (d - local).abs() > config.local_depth_tolerance_m {
            continue;
        }
        counts.local_depth += 1;
        let rc = spec
            .intrinsics
            .ray_camera(blob.centroid[0], blob.centroid[1]);
        let iso = pose.isometry();
        let dir = (iso.rotation * Vector3::new(rc[0], rc[1], rc[2])).normalize();
        let p = iso.translation.vector + dir * d;
        out.push(Candidate {
            frame: k,
            pixel: blob.centroid,
            distance_m: d,
            position_m: [p.x, p.y, p.z],
            area: blob.area(),
        });
    }
    (out, counts)
}

/// Merges candidates into anchors and scores them over the frames' poses.
pub fn score_anchors(
    candidates: &[Candidate],
    poses: &[Pose],
    spec: &SensorSpec,
    config: &BaselineConfig,
) -> Vec<Anchor> {
    struct Building {
        sum: Vector3<f64>,
        count: usize,
        frames: Vec<usize>,
    }
    let mut anchors: Vec<Building> = Vec::new();
    for c in candidates {
        let p = Vector3::from(c.position_m);
        let nearest = anchors
            .iter_mut()
            .map(|a| {
                let d = (a.sum / a.count as f64 - p).norm();
                (d, a)
            })
            .filter(|(d, _)| *d <= config.merge_m)
            .min_by(|a, b| a.0.total_cmp(&b.0));
        match nearest {
            Some((_, a)) => {
                a.sum += p;
                a.count += 1;
                if !a.frames.contains(&c.frame) {
                    a.frames.push(c.frame);
                }
            }
            None => anchors.push(Building {
                sum: p,
                count: 1,
                frames: vec![c.frame],
            }),
        }
    }
    let (w, h) = (f64::from(spec.width), f64::from(spec.height));
    anchors
        .into_iter()
        .map(|a| {
            let centre = a.sum / a.count as f64;
            let mut score = 0.0;
            let mut in_view = 0;
            let mut last_counted: Option<Vector3<f64>> = None;
            for (k, pose) in poses.iter().enumerate() {
                let cam = pose.world_to_camera(&centre);
                let visible = spec
                    .intrinsics
                    .project([cam.x, cam.y, cam.z])
                    .is_some_and(|(u, v)| u >= 0.0 && v >= 0.0 && u < w && v < h);
                if !visible {
                    continue;
                }
                in_view += 1;
                if a.frames.contains(&k) {
                    let here = pose.position();
                    match last_counted {
                        Some(prev) if (here - prev).norm() <= config.min_motion_m => {}
                        _ => {
                            if last_counted.is_some() {
                                score += 1.0;
                            }
                            last_counted = Some(here);
                        }
                    }
                } else {
                    score -= config.miss_penalty;
                }
            }
            Anchor {
                position_m: [centre.x, centre.y, centre.z],
                score,
                sightings: a.frames.len(),
                in_view,
            }
        })
        .collect()
}

/// What the combined filter found in a scan.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BaselineRun {
    /// Reported anchors, best first.
    pub anchors: Vec<Anchor>,
    /// Anchors under the score cut, best first.
    pub rejected: Vec<Anchor>,
    /// What each per-frame filter let through.
    pub counts: FilterCounts,
}

/// Runs the whole combined filter over a scan's frames.
pub fn combined_filter(
    frames: &[PhaseFrame],
    poses: &[Pose],
    spec: &SensorSpec,
    config: &BaselineConfig,
) -> BaselineRun {
    let mut counts = FilterCounts::default();
    let mut candidates = Vec::new();
    for (k, (f, p)) in frames.iter().zip(poses).enumerate() {
        let (found, c) = frame_candidates(f, k, spec, p, config);
        candidates.extend(found);
        counts += c;
    }
    let mut all = score_anchors(&candidates, poses, spec, config);
    all.sort_by(|a, b| b.score.total_cmp(&a.score));
    let (anchors, rejected) = all.into_iter().partition(|a| a.score >= config.min_score);
    BaselineRun {
        anchors,
        rejected,
        counts,
    }
}
