//! The combined-filter baseline: LAPD (Sami et al., SenSys 2021), the smartphone ToF
//! detector the paper compares against, applied frame by frame to the captured data.
//!
//! Per frame: candidates are the saturated pixels and the brightest ones (amplitude at least
//! [`BaselineConfig::bright_fraction`] of the frame's top percentile); 4-connected
//! components of them; kept when smaller than 9 pixels, nearly square (`|width - height| <= 1`)
//! and 10 to 150 cm away. A saturated pixel has no depth (its clipped taps give no phase;
//! a phone's depth map gives it zero confidence, and those pixels are LAPD's candidates), so
//! a blob's depth is its centre pixel's, or where that is saturated the mean depth of the
//! pixels around it that have one, as LAPD takes it. LAPD ends with a small CNN over the candidate's patch; its weights
//! are not available here, so it is replaced by the test that CNN's input was built for: the
//! candidate's depth lies within 10 mm of the local median depth around it (a lens sits on
//! the surface it looks out of, a light or a reflection off something else does not).
//!
//! Across frames, LAPD's temporal filter: every kept candidate becomes a world point; one
//! within 6 cm of an anchor's first position joins it, else starts one (score 1). A
//! sighting from a sensor position more than 0.5 cm across the line of sight from every
//! earlier one adds 5 (a retro-reflection stays put while the sensor moves, noise does not
//! repeat). LAPD also strikes an anchor seen from more than 35 cm across from an earlier
//! sighting (a lens is seen only within its field of view, a reflective surface from
//! everywhere; blobs the CNN turned down strike too), and more than 3 strikes kill it. That
//! rule is made for LAPD's own scan of a small region: the paper's metre-wide sweep sees
//! wide-angle hidden cameras from further across, and the rule kills them, so it is off by
//! default ([`BaselineConfig::max_spread_m`]). Anchors scoring more than
//! [`BaselineConfig::min_score`] (30), alive and on the screen or within 5 cm of it (LAPD's
//! valid region around the object), are reported.

use nalgebra::Vector3;
use nirf_tof::phasor::PhaseOutputs;
use nirf_tof::{PhaseFrame, Pose, SensorSpec};
use serde::{Deserialize, Serialize};

use crate::blob::{Blob, connected_components};
use crate::error::{DetectError, Result};

/// Settings of the combined filter (LAPD's values by default).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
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
    /// Half-sizes of the windows a blob whose centre has no depth (saturated) takes its
    /// depth from, tried in turn: the mean depth of the pixels in the first that has any
    /// (LAPD's 10- and 20-pixel regions).
    pub depth_windows_px: [usize; 2],
    /// Candidates this close to an anchor's first position join it, metres.
    pub merge_m: f64,
    /// A sighting adds to the score when the sensor lies, across the line of sight, more
    /// than this from every earlier sighting's position, metres.
    pub min_motion_m: f64,
    /// A sighting from further across than this from an earlier one is a strike, metres;
    /// off by default. LAPD sets 0.35: a lens seen only within 10 degrees either side of
    /// its axis at 70 cm, with some slop, for its own scan of a 40 x 20 cm region. The
    /// paper's sweep spans a metre and the hidden cameras' fields of view are 60 to 160
    /// degrees, so there the rule strikes the cameras themselves: on AXON40 (20 scans from
    /// seed 1000) it finds 1 camera of 20, and 16 without it, where the paper reports over
    /// 80% for the combined filter.
    pub max_spread_m: Option<f64>,
    /// An anchor struck more than this many times is dead.
    pub max_strikes: usize,
    /// A new anchor's score.
    pub new_anchor_score: f64,
    /// What a sighting from a new position adds.
    pub score_per_new_pose: f64,
    /// Reported anchors score more than this.
    pub min_score: f64,
    /// Reported anchors lie on the screen or at most this far outside it, metres (LAPD's
    /// valid region around the object the operator framed).
    pub screen_margin_m: f64,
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
            depth_windows_px: [5, 10],
            merge_m: 0.06,
            min_motion_m: 0.005,
            max_spread_m: None,
            max_strikes: 3,
            new_anchor_score: 1.0,
            score_per_new_pose: 5.0,
            min_score: 30.0,
            screen_margin_m: 0.05,
        }
    }
}

impl BaselineConfig {
    /// Checks that every setting is one the filter can run with, naming the first that is
    /// not.
    pub fn check(&self) -> Result<()> {
        let bad = |field: &str, value: f64, expected: &str| {
            Err(DetectError::Invalid {
                field: format!("baseline.{field}"),
                reason: format!("is {value}, expected {expected}"),
            })
        };
        let unit = |x: f64| x.is_finite() && x > 0.0 && x <= 1.0;
        let positive = |x: f64| x.is_finite() && x > 0.0;
        if !unit(self.bright_fraction) {
            return bad("bright_fraction", self.bright_fraction, "a share in (0, 1]");
        }
        if !unit(self.top_percentile) {
            return bad("top_percentile", self.top_percentile, "a share in (0, 1]");
        }
        let [near, far] = self.range_m;
        if !(near.is_finite() && far.is_finite() && 0.0 <= near && near < far) {
            return bad(
                "range_m",
                near,
                "a nearest distance of 0 or more below the farthest",
            );
        }
        for (field, value) in [
            ("local_depth_tolerance_m", self.local_depth_tolerance_m),
            ("merge_m", self.merge_m),
            ("max_spread_m", self.max_spread_m.unwrap_or(1.0)),
        ] {
            if !positive(value) {
                return bad(field, value, "a positive distance in metres");
            }
        }
        for (field, value) in [
            ("min_motion_m", self.min_motion_m),
            ("screen_margin_m", self.screen_margin_m),
            ("new_anchor_score", self.new_anchor_score),
            ("score_per_new_pose", self.score_per_new_pose),
            ("min_score", self.min_score),
        ] {
            if !(value.is_finite() && value >= 0.0) {
                return bad(field, value, "0 or more");
            }
        }
        if self.max_area_px == 0 {
            return bad("max_area_px", 0.0, "at least 1 pixel");
        }
        Ok(())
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
    /// Sightings from further across than [`BaselineConfig::max_spread_m`].
    pub strikes: usize,
    /// Struck more than [`BaselineConfig::max_strikes`] times.
    pub dead: bool,
}

fn median(values: &mut [f64]) -> Option<f64> {
    if values.is_empty() {
        return None;
    }
    let mid = values.len() / 2;
    let (_, m, _) = values.select_nth_unstable_by(mid, f64::total_cmp);
    Some(*m)
}

/// Which per-frame filter stopped a bright blob, or that none did.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BlobFate {
    /// [`BaselineConfig::max_area_px`] pixels or more.
    TooLarge,
    /// `|width - height|` above [`BaselineConfig::max_aspect_difference`].
    NotSquare,
    /// Nearer or farther than [`BaselineConfig::range_m`].
    OutOfRange,
    /// Neither its centre nor the pixels around it have a depth.
    NoDepth,
    /// Farther than [`BaselineConfig::local_depth_tolerance_m`] from the local depth.
    OffSurface,
    /// Passed every filter: a candidate.
    Kept,
}

/// One bright blob of a frame and what the per-frame filters made of it.
#[derive(Debug, Clone, PartialEq)]
pub struct BlobVerdict {
    /// The blob.
    pub blob: Blob,
    /// Its radial distance as LAPD takes it, metres: at its centre pixel, or around it
    /// where that is saturated (NaN where the filters stopped it before it was measured, or
    /// no pixel had a depth).
    pub distance_m: f64,
    /// Median distance of the pixels around it, metres (where it got that far).
    pub local_m: Option<f64>,
    /// The first filter that stopped it, or [`BlobFate::Kept`].
    pub fate: BlobFate,
}

/// A frame's bright mask: saturated pixels and those reaching
/// [`BaselineConfig::bright_fraction`] of the top percentile's amplitude (valid pixels only),
/// with that threshold. `None` when the frame has no valid pixel.
fn bright_mask(frame: &PhaseFrame, config: &BaselineConfig) -> Option<(Vec<bool>, f32)> {
    let mut amps: Vec<f32> = frame
        .amplitude
        .iter()
        .zip(&frame.valid)
        .filter(|(_, v)| **v)
        .map(|(a, _)| *a)
        .collect();
    if amps.is_empty() {
        return None;
    }
    amps.sort_by(f32::total_cmp);
    let top = amps[((amps.len() - 1) as f64 * config.top_percentile) as usize];
    let threshold = (config.bright_fraction * f64::from(top)) as f32;
    let mask = (0..frame.amplitude.len())
        .map(|i| frame.valid[i] && (frame.saturated[i] || frame.amplitude[i] >= threshold))
        .collect();
    Some((mask, threshold))
}

/// Every bright blob of a frame with the per-frame filters' verdict on it, in the order
/// LAPD applies them: shape, the blob's depth, range, then the CNN's stand-in (the local
/// depth).
pub fn frame_blobs(
    frame: &PhaseFrame,
    spec: &SensorSpec,
    config: &BaselineConfig,
) -> Vec<BlobVerdict> {
    let width = frame.width as usize;
    let height = frame.height as usize;
    let Some((mask, _)) = bright_mask(frame, config) else {
        return Vec::new();
    };
    // A saturated pixel has no depth: its clipped taps give no phase (a phone's depth map
    // has zero confidence there, which is what LAPD's candidates are).
    let depth = |i: usize| {
        (frame.valid[i] && !frame.saturated[i]).then(|| {
            PhaseOutputs {
                p1: f64::from(frame.p1[i]),
                p2: f64::from(frame.p2[i]),
            }
            .distance_m(spec.modulation_hz)
        })
    };
    connected_components(&mask, &frame.amplitude, width)
        .into_iter()
        .map(|blob| {
            let verdict = |distance_m, local_m, fate| BlobVerdict {
                distance_m,
                local_m,
                fate,
                blob: blob.clone(),
            };
            if blob.area() >= config.max_area_px {
                return verdict(f64::NAN, None, BlobFate::TooLarge);
            }
            if blob.width().abs_diff(blob.height()) > config.max_aspect_difference {
                return verdict(f64::NAN, None, BlobFate::NotSquare);
            }
            // The blob's depth as LAPD takes it: at its centre pixel, or where that has none
            // (saturated), the mean depth of the pixels around it that have one.
            let (cu, cv) = (blob.centroid[0] as usize, blob.centroid[1] as usize);
            let window = |r: usize, keep: &dyn Fn(usize) -> bool| {
                let mut out = Vec::new();
                for y in cv.saturating_sub(r)..(cv + r + 1).min(height) {
                    for x in cu.saturating_sub(r)..(cu + r + 1).min(width) {
                        let j = y * width + x;
                        if keep(j) {
                            out.extend(depth(j));
                        }
                    }
                }
                out
            };
            let centre = (cv < height && cu < width)
                .then(|| depth(cv * width + cu))
                .flatten();
            let d = centre.or_else(|| {
                config.depth_windows_px.iter().find_map(|&r| {
                    let around = window(r, &|_| true);
                    (!around.is_empty()).then(|| around.iter().sum::<f64>() / around.len() as f64)
                })
            });
            let Some(d) = d else {
                return verdict(f64::NAN, None, BlobFate::NoDepth);
            };
            if d < config.range_m[0] || d > config.range_m[1] {
                return verdict(d, None, BlobFate::OutOfRange);
            }
            // The CNN's stand-in: the median depth around the blob, outside the bright mask.
            let mut around = window(config.local_window_px, &|j| !mask[j]);
            match median(&mut around) {
                None => verdict(d, None, BlobFate::NoDepth),
                Some(local) if (d - local).abs() > config.local_depth_tolerance_m => {
                    verdict(d, Some(local), BlobFate::OffSurface)
                }
                Some(local) => verdict(d, Some(local), BlobFate::Kept),
            }
        })
        .collect()
}

/// Which blobs of a frame pass the per-frame filters, as candidates.
pub fn frame_candidates(
    frame: &PhaseFrame,
    k: usize,
    spec: &SensorSpec,
    pose: &Pose,
    config: &BaselineConfig,
) -> (Vec<Candidate>, FilterCounts) {
    let (kept, _, counts) = frame_points(frame, k, spec, pose, config);
    (kept, counts)
}

/// A frame's candidates, the blobs only the CNN's stand-in turned down (LAPD lets those
/// strike anchors), and the filters' counts.
fn frame_points(
    frame: &PhaseFrame,
    k: usize,
    spec: &SensorSpec,
    pose: &Pose,
    config: &BaselineConfig,
) -> (Vec<Candidate>, Vec<Candidate>, FilterCounts) {
    let mut counts = FilterCounts::default();
    let (mut out, mut cancels) = (Vec::new(), Vec::new());
    for v in frame_blobs(frame, spec, config) {
        counts.blobs += 1;
        if matches!(v.fate, BlobFate::TooLarge | BlobFate::NotSquare) {
            continue;
        }
        counts.shape += 1;
        if v.fate == BlobFate::OutOfRange || v.distance_m.is_nan() {
            continue;
        }
        counts.range += 1;
        let kept = match v.fate {
            BlobFate::Kept => true,
            BlobFate::OffSurface => false,
            _ => continue,
        };
        let blob = &v.blob;
        let rc = spec
            .intrinsics
            .ray_camera(blob.centroid[0], blob.centroid[1]);
        let iso = pose.isometry();
        let dir = (iso.rotation * Vector3::new(rc[0], rc[1], rc[2])).normalize();
        let p = iso.translation.vector + dir * v.distance_m;
        let candidate = Candidate {
            frame: k,
            pixel: blob.centroid,
            distance_m: v.distance_m,
            position_m: [p.x, p.y, p.z],
            area: blob.area(),
        };
        if kept {
            counts.local_depth += 1;
            out.push(candidate);
        } else {
            cancels.push(candidate);
        }
    }
    (out, cancels, counts)
}

/// Where a world point falls in a frame taken from `pose`, pixels, when it falls inside it.
fn pixel_in_view(point: &Vector3<f64>, pose: &Pose, spec: &SensorSpec) -> Option<(f64, f64)> {
    let (w, h) = (f64::from(spec.width), f64::from(spec.height));
    let cam = pose.world_to_camera(point);
    spec.intrinsics
        .project([cam.x, cam.y, cam.z])
        .filter(|&(u, v)| u >= 0.0 && v >= 0.0 && u < w && v < h)
}

/// Merges candidates into anchors and scores them over the sensor's positions, as LAPD's
/// temporal filter does, frame by frame: a candidate within [`BaselineConfig::merge_m`] of
/// an anchor's first position joins it, else starts one with
/// [`BaselineConfig::new_anchor_score`]. A sighting from a position that lies, across the
/// line of sight, more than [`BaselineConfig::min_motion_m`] from every earlier one adds
/// [`BaselineConfig::score_per_new_pose`]; one more than [`BaselineConfig::max_spread_m`]
/// from an earlier one (checked in the order they came, as LAPD does) is a strike instead: a
/// lens shows only within its field of view, a reflective surface from everywhere. After
/// more than [`BaselineConfig::max_strikes`] strikes the anchor is dead, its score back to
/// the new-anchor score. `cancels` are blobs the CNN's stand-in turned down: they may strike
/// an anchor and add positions to it, but neither score nor start one.
pub fn score_anchors(
    candidates: &[Candidate],
    cancels: &[Candidate],
    poses: &[Pose],
    spec: &SensorSpec,
    config: &BaselineConfig,
) -> Vec<Anchor> {
    struct Building {
        first: Vector3<f64>,
        sum: Vector3<f64>,
        count: usize,
        frames: Vec<usize>,
        positions: Vec<Vector3<f64>>,
        score: f64,
        strikes: usize,
        dead: bool,
    }
    let mut order: Vec<(&Candidate, bool)> = candidates
        .iter()
        .map(|c| (c, true))
        .chain(cancels.iter().map(|c| (c, false)))
        .collect();
    // Frame by frame, kept blobs before the turned-down ones (a stable sort keeps their order).
    order.sort_by_key(|(c, kept)| (c.frame, !kept));
    let mut anchors: Vec<Building> = Vec::new();
    for (c, kept) in order {
        let Some(pose) = poses.get(c.frame) else {
            continue;
        };
        let here = pose.position();
        let p = Vector3::from(c.position_m);
        let nearest = anchors
            .iter_mut()
            .map(|a| ((a.first - p).norm(), a))
            .filter(|(d, _)| *d <= config.merge_m)
            .min_by(|a, b| a.0.total_cmp(&b.0));
        let Some((_, a)) = nearest else {
            if kept {
                anchors.push(Building {
                    first: p,
                    sum: p,
                    count: 1,
                    frames: vec![c.frame],
                    positions: vec![here],
                    score: config.new_anchor_score,
                    strikes: 0,
                    dead: false,
                });
            }
            continue;
        };
        if kept {
            a.sum += p;
            a.count += 1;
            if !a.frames.contains(&c.frame) {
                a.frames.push(c.frame);
            }
        }
        // Distances across the line of sight from the anchor to its first sighting.
        let axis = (a.positions[0] - a.first).normalize();
        let across = |q: &Vector3<f64>| {
            let d = here - q;
            (d - axis * d.dot(&axis)).norm()
        };
        let mut informative = true;
        let mut outside = false;
        for q in &a.positions {
            let d = across(q);
            if d < config.min_motion_m {
                informative = false;
                break;
            }
            if config.max_spread_m.is_some_and(|m| d > m) {
                outside = true;
                break;
            }
        }
        if !informative {
            continue;
        }
        if outside {
            a.strikes += 1;
            if a.strikes > config.max_strikes {
                a.dead = true;
                a.score = config.new_anchor_score;
            }
        } else if kept && !a.dead {
            a.score += config.score_per_new_pose;
        }
        a.positions.push(here);
    }
    anchors
        .into_iter()
        .map(|a| {
            let centre = a.sum / a.count as f64;
            let in_view = poses
                .iter()
                .filter(|pose| pixel_in_view(&centre, pose, spec).is_some())
                .count();
            Anchor {
                position_m: [centre.x, centre.y, centre.z],
                score: a.score,
                sightings: a.frames.len(),
                in_view,
                strikes: a.strikes,
                dead: a.dead,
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
    let (mut candidates, mut cancels) = (Vec::new(), Vec::new());
    for (k, (f, p)) in frames.iter().zip(poses).enumerate() {
        let (found, turned_down, c) = frame_points(f, k, spec, p, config);
        candidates.extend(found);
        cancels.extend(turned_down);
        counts += c;
    }
    let mut all = score_anchors(&candidates, &cancels, poses, spec, config);
    all.sort_by(|a, b| b.score.total_cmp(&a.score));
    let (anchors, rejected) = all
        .into_iter()
        .partition(|a| !a.dead && a.score > config.min_score);
    BaselineRun {
        anchors,
        rejected,
        counts,
    }
}

/// How many of a point's in-view frames ended each way in the per-frame filters.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct FateCounts {
    /// No bright blob reached the point's pixel.
    pub dim: usize,
    /// The blob there had [`BaselineConfig::max_area_px`] pixels or more.
    pub too_large: usize,
    /// The blob there was not nearly square.
    pub not_square: usize,
    /// The blob there measured out of range.
    pub out_of_range: usize,
    /// The blob there had no valid pixel around it.
    pub no_depth: usize,
    /// The blob there was off the local depth.
    pub off_surface: usize,
    /// The blob there became a candidate.
    pub kept: usize,
}

impl FateCounts {
    fn add(&mut self, fate: Option<BlobFate>) {
        let n = match fate {
            None => &mut self.dim,
            Some(BlobFate::TooLarge) => &mut self.too_large,
            Some(BlobFate::NotSquare) => &mut self.not_square,
            Some(BlobFate::OutOfRange) => &mut self.out_of_range,
            Some(BlobFate::NoDepth) => &mut self.no_depth,
            Some(BlobFate::OffSurface) => &mut self.off_surface,
            Some(BlobFate::Kept) => &mut self.kept,
        };
        *n += 1;
    }
}

impl std::ops::AddAssign for FateCounts {
    fn add_assign(&mut self, o: Self) {
        self.dim += o.dim;
        self.too_large += o.too_large;
        self.not_square += o.not_square;
        self.out_of_range += o.out_of_range;
        self.no_depth += o.no_depth;
        self.off_surface += o.off_surface;
        self.kept += o.kept;
    }
}

/// What the combined filter made of one point of the room, frame by frame: where it loses a
/// camera the truth names, which the evaluation asks after detection has finished.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PointTrace {
    /// Frames that have the point in view.
    pub in_view: usize,
    /// How those frames ended: the fate of the blob nearest the point's pixel (within
    /// [`TRACE_RADIUS_PX`]), or dim.
    pub fates: FateCounts,
    /// Median over the dim frames of the amplitude at the point's pixel over the frame's
    /// brightness threshold (under 1: too faint to be a candidate).
    pub dim_brightness: Option<f64>,
    /// Median area of the too-large blobs, pixels.
    pub too_large_area: Option<f64>,
    /// Median over the blobs that reached the depth test of their distance minus the local
    /// depth, metres (a lens behind a panel measures behind it).
    pub surface_offset_m: Option<f64>,
    /// Median over the blobs at the point of their distance minus the point's distance from
    /// the sensor, metres (what the range filter and the anchors' positions see).
    pub range_error_m: Option<f64>,
    /// The anchor nearest the point within [`BaselineConfig::merge_m`], scored or not.
    pub anchor: Option<Anchor>,
}

/// A blob counts as at a point when one of its pixels lies this close to the point's pixel.
pub const TRACE_RADIUS_PX: f64 = 3.0;

/// Follows a world point through the combined filter's run over a scan: in each frame that
/// has it in view, the fate of the bright blob nearest its pixel, and the anchor it ended in.
pub fn trace_point(
    point_m: [f64; 3],
    frames: &[PhaseFrame],
    poses: &[Pose],
    spec: &SensorSpec,
    config: &BaselineConfig,
    run: &BaselineRun,
) -> PointTrace {
    let point = Vector3::from(point_m);
    let mut fates = FateCounts::default();
    let (mut dim, mut large, mut offset, mut range) = (vec![], vec![], vec![], vec![]);
    let mut in_view = 0;
    for (frame, pose) in frames.iter().zip(poses) {
        let Some((u, v)) = pixel_in_view(&point, pose, spec) else {
            continue;
        };
        in_view += 1;
        let width = frame.width as usize;
        let gap = |i: usize| {
            let (x, y) = ((i % width) as f64, (i / width) as f64);
            (x - u).hypot(y - v)
        };
        let nearest = frame_blobs(frame, spec, config)
            .into_iter()
            .map(|b| {
                (
                    b.blob
                        .pixels
                        .iter()
                        .map(|&i| gap(i))
                        .fold(f64::INFINITY, f64::min),
                    b,
                )
            })
            .filter(|(g, _)| *g <= TRACE_RADIUS_PX)
            .min_by(|a, b| a.0.total_cmp(&b.0))
            .map(|(_, b)| b);
        fates.add(nearest.as_ref().map(|b| b.fate));
        match nearest {
            None => {
                let i = (v as usize).min(frame.height as usize - 1) * width
                    + (u as usize).min(width - 1);
                if let Some((_, threshold)) = bright_mask(frame, config) {
                    dim.push(f64::from(frame.amplitude[i]) / f64::from(threshold).max(1e-9));
                }
            }
            Some(b) => {
                if b.fate == BlobFate::TooLarge {
                    large.push(b.blob.area() as f64);
                }
                if let Some(local) = b.local_m {
                    offset.push(b.distance_m - local);
                }
                if !b.distance_m.is_nan() {
                    range.push(b.distance_m - (point - pose.position()).norm());
                }
            }
        }
    }
    let anchor = run
        .anchors
        .iter()
        .chain(&run.rejected)
        .map(|a| ((Vector3::from(a.position_m) - point).norm(), a))
        .filter(|(d, _)| *d <= config.merge_m)
        .min_by(|a, b| a.0.total_cmp(&b.0))
        .map(|(_, a)| a.clone());
    PointTrace {
        in_view,
        fates,
        dim_brightness: median(&mut dim),
        too_large_area: median(&mut large),
        surface_offset_m: median(&mut offset),
        range_error_m: median(&mut range),
        anchor,
    }
}
