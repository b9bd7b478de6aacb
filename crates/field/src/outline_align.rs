//! Pose correction from the screen's outline: tracked poses are off by millimetres and
//! tenths of a degree, enough to move the screen by a pixel or two between frames, which
//! blurs the few pixels a camera's retro-reflection covers. Each frame's dark screen region
//! (its holes filled) is compared with the screen rectangle projected by the frame's pose,
//! and the pose is turned by the small pan and tilt that bring the projection's centroid
//! onto the region's. For points on the screen's plane that is what matters: a position
//! error and the rotation that cancels its image shift are indistinguishable there.
//!
//! Frames whose region is not found (no outline, or the region reaches the image's edge),
//! or is not the whole screen (its area disagrees with the projected rectangle's), keep
//! their pose.

use std::collections::VecDeque;

use nalgebra::{UnitQuaternion, Vector3};
use nirf_tof::frame::neighbours4;
use nirf_tof::{PhaseFrame, Pose, SensorSpec};
use serde::{Deserialize, Serialize};

use crate::screen_prompt::{MaskSeed, ScreenHint};
use crate::slab::{ScreenSlab, SlabConfig, screen_mask};

/// What the alignment did.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct AlignReport {
    /// Frames whose pose was turned.
    pub aligned: usize,
    /// Frames left as they were (no outline found).
    pub skipped: usize,
    /// Frames left as they were because their region is not the whole screen (its area
    /// disagrees with the projected rectangle's, as when a bright streak cuts it).
    #[serde(default)]
    pub cut: usize,
    /// Median image shift corrected (before the correction), pixels.
    pub median_shift_px: f64,
}

/// The frame's screen region as the data show it: the dark region around the seed, holes
/// filled. A corner prompt's polygon is the operator's, not the data's outline: its
/// centroid seeds the dark region instead. Empty when none is found.
pub fn filled_screen_region(frame: &PhaseFrame, seed: MaskSeed, config: &SlabConfig) -> Vec<bool> {
    let (w, h) = (frame.width as usize, frame.height as usize);
    let n = w * h;
    let seed = match seed {
        MaskSeed::Polygon(q) => MaskSeed::Pixel([
            q.iter().map(|c| c[0]).sum::<f64>() / 4.0,
            q.iter().map(|c| c[1]).sum::<f64>() / 4.0,
        ]),
        other => other,
    };
    let mask = screen_mask(
        frame,
        seed,
        &SlabConfig {
            erode_px: 0,
            ..config.clone()
        },
    );
    if !mask.iter().any(|m| *m) {
        return mask;
    }
    let mut outside = vec![false; n];
    let mut queue = VecDeque::new();
    for (i, o) in outside.iter_mut().enumerate() {
        let (u, v) = (i % w, i / w);
        if (u == 0 || v == 0 || u + 1 == w || v + 1 == h) && !mask[i] {
            *o = true;
            queue.push_back(i);
        }
    }
    while let Some(i) = queue.pop_front() {
        for j in neighbours4(i, w, h) {
            if !outside[j] && !mask[j] {
                outside[j] = true;
                queue.push_back(j);
            }
        }
    }
    outside.iter().map(|o| !o).collect()
}

/// Centroid and area (pixels) of the image area the rectangle `rect` (`[x0, y0, x1, y1]` on
/// the slab's plane, local metres) covers from `pose`, clipped to the image; `None` when a
/// corner is behind the sensor or nothing is left.
fn projected_centroid(
    spec: &SensorSpec,
    pose: &Pose,
    slab: &ScreenSlab,
    rect: [f64; 4],
) -> Option<([f64; 2], f64)> {
    let mut polygon = Vec::with_capacity(4);
    for (x, y) in [
        (rect[0], rect[1]),
        (rect[2], rect[1]),
        (rect[2], rect[3]),
        (rect[0], rect[3]),
    ] {
        let cam = pose.world_to_camera(&slab.to_world(&Vector3::new(x, y, 0.0)));
        let (u, v) = spec.intrinsics.project([cam.x, cam.y, cam.z])?;
        polygon.push([u, v]);
    }
    // Pixels cover [-0.5, width - 0.5] x [-0.5, height - 0.5].
    let (w, h) = (f64::from(spec.width) - 0.5, f64::from(spec.height) - 0.5);
    for (axis, bound, keep_below) in [
        (0, -0.5, false),
        (0, w, true),
        (1, -0.5, false),
        (1, h, true),
    ] {
        polygon = clip(&polygon, axis, bound, keep_below);
        if polygon.len() < 3 {
            return None;
        }
    }
    let (mut area, mut cx, mut cy) = (0.0, 0.0, 0.0);
    for k in 0..polygon.len() {
        let (p, q) = (polygon[k], polygon[(k + 1) % polygon.len()]);
        let cross = p[0] * q[1] - q[0] * p[1];
        area += cross;
        cx += (p[0] + q[0]) * cross;
        cy += (p[1] + q[1]) * cross;
    }
    (area.abs() > 1e-9).then(|| ([cx / (3.0 * area), cy / (3.0 * area)], 0.5 * area.abs()))
}

/// One Sutherland-Hodgman step: the part of `polygon` on one side of `coordinate[axis] =
/// bound`.
fn clip(polygon: &[[f64; 2]], axis: usize, bound: f64, keep_below: bool) -> Vec<[f64; 2]> {
    let inside = |p: &[f64; 2]| {
        if keep_below {
            p[axis] <= bound
        } else {
            p[axis] >= bound
        }
    };
    let mut out = Vec::with_capacity(polygon.len() + 2);
    for k in 0..polygon.len() {
        let (p, q) = (polygon[k], polygon[(k + 1) % polygon.len()]);
        if inside(&p) {
            out.push(p);
        }
        if inside(&p) != inside(&q) {
            let t = (bound - p[axis]) / (q[axis] - p[axis]);
            out.push([p[0] + (q[0] - p[0]) * t, p[1] + (q[1] - p[1]) * t]);
        }
    }
    out
}

/// How far a frame's region may be from the scan's usual share of its projected rectangle
/// and still be trusted: 6%, about what a pixel of noise all round its outline gives.
const REGION_AREA_TOLERANCE: f64 = 0.06;

/// Turns each pose so that the projection of the screen rectangle `rect` (in `slab`'s local
/// frame) is centred on the frame's own screen region. Two rounds per frame.
///
/// A frame's region is only trusted when its area agrees with the projected rectangle's as
/// the scan's other frames do (within [`REGION_AREA_TOLERANCE`] of their median ratio). A
/// bright streak of the panel's pattern that runs across the whole screen cuts the dark
/// region in two, and the seed keeps one side: its centroid then lies a quarter of the
/// screen off, and turning the pose onto it put Fold4's poses 2 to 3.5 degrees off, against
/// tracking's 0.2 to 0.8, so that the field could not place the streaks in view direction:
/// it rendered them at a seventh of their brightness, even in the frames it trained on.
pub fn align_to_outline(
    spec: &SensorSpec,
    frames: &[PhaseFrame],
    poses: &[Pose],
    slab: &ScreenSlab,
    rect: [f64; 4],
    seeds: &[MaskSeed],
    config: &SlabConfig,
) -> (Vec<Pose>, AlignReport) {
    let w = spec.width as usize;
    let mut report = AlignReport::default();
    // Each frame's region centroid and its area over the projected rectangle's.
    let seen: Vec<Option<([f64; 2], f64)>> = frames
        .iter()
        .zip(poses)
        .zip(seeds)
        .map(|((frame, pose), seed)| {
            let region = filled_screen_region(frame, *seed, config);
            let count = region.iter().filter(|r| **r).count();
            if count < 50 {
                return None;
            }
            let (_, area) = projected_centroid(spec, pose, slab, rect)?;
            let (mut su, mut sv) = (0.0, 0.0);
            for (i, _) in region.iter().enumerate().filter(|(_, r)| **r) {
                su += (i % w) as f64;
                sv += (i / w) as f64;
            }
            let c = count as f64;
            Some(([su / c, sv / c], c / area.max(1.0)))
        })
        .collect();
    let mut ratios: Vec<f64> = seen.iter().flatten().map(|s| s.1).collect();
    ratios.sort_by(f64::total_cmp);
    let usual = ratios.get(ratios.len() / 2).copied().unwrap_or(1.0);
    let mut shifts = Vec::new();
    let mut out = Vec::with_capacity(poses.len());
    for (pose, found) in poses.iter().zip(&seen) {
        let Some((centroid, ratio)) = *found else {
            report.skipped += 1;
            out.push(*pose);
            continue;
        };
        if (ratio / usual - 1.0).abs() > REGION_AREA_TOLERANCE {
            report.cut += 1;
            out.push(*pose);
            continue;
        }
        let mut current = *pose;
        let mut first = None;
        for _ in 0..2 {
            let Some((projected, _)) = projected_centroid(spec, &current, slab, rect) else {
                break;
            };
            let (du, dv) = (centroid[0] - projected[0], centroid[1] - projected[1]);
            first.get_or_insert(du.hypot(dv));
            // Turning the camera by theta about its y axis moves image points by
            // -fx * theta; about its x axis by +fy * phi.
            let theta = -du / spec.intrinsics.fx;
            let phi = dv / spec.intrinsics.fy;
            let turn = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), phi)
                * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), theta);
            let mut iso = current.isometry();
            iso.rotation *= turn;
            current = Pose::from_isometry(&iso);
        }
        shifts.push(first.unwrap_or(0.0));
        report.aligned += 1;
        out.push(current);
    }
    shifts.sort_by(f64::total_cmp);
    report.median_shift_px = shifts.get(shifts.len() / 2).copied().unwrap_or(0.0);
    (out, report)
}

/// Finds the slab and aligns the poses to the screen's outline, `rounds` times: each round
/// fits the slab with the current poses and aligns the original poses to it. Returns the
/// aligned poses, the slab fitted with them, and the last round's report.
pub fn aligned_poses(
    spec: &SensorSpec,
    frames: &[PhaseFrame],
    poses: &[Pose],
    config: &SlabConfig,
    rounds: usize,
) -> crate::Result<(Vec<Pose>, ScreenSlab, AlignReport)> {
    let mut current = poses.to_vec();
    let mut report = AlignReport::default();
    // Each frame's region is sought where the prompt lands by the tracked pose: a pose off
    // by a pixel or two still seeds inside the same dark region.
    let seeds =
        ScreenHint::resolve(config.prompt.as_ref(), spec, frames, poses)?.seeds(spec, poses);
    for _ in 0..rounds {
        let slab = ScreenSlab::estimate_with_outline_poses(spec, frames, &current, poses, config)?;
        let m = config.margin_m;
        let rect = [
            slab.min[0] + m,
            slab.min[1] + m,
            slab.max[0] - m,
            slab.max[1] - m,
        ];
        (current, report) = align_to_outline(spec, frames, poses, &slab, rect, &seeds, config);
    }
    let slab = ScreenSlab::estimate_with_outline_poses(spec, frames, &current, poses, config)?;
    Ok((current, slab, report))
}
