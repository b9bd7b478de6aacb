//! Pose correction from the screen's outline: tracked poses are off by millimetres and
//! tenths of a degree, enough to move the screen by a pixel or two between frames, which
//! blurs the few pixels a camera's retro-reflection covers. Each frame's screen region (the
//! dark region, joined by the dark parts of the panel that a bright streak of its pattern
//! cuts off, its holes and deep bays filled) is compared with the screen rectangle projected
//! by the frame's pose, and the pose is turned by the small pan and tilt that bring the
//! projection's centroid onto the region's. For points on the screen's plane that is what
//! matters: a position error and the rotation that cancels its image shift are
//! indistinguishable there.
//!
//! Frames whose region is not found (no outline, or the region reaches the image's edge),
//! or is not the whole screen (its area disagrees with the projected rectangle's, as when
//! a bright streak runs along one side), are centred by the outline's sides instead: each
//! side, where the dark pixels near the projected screen end, says how far the screen lies
//! along its normal, and a side that a streak has cut (more inward than its opposite) is
//! left out. Frames where that fails keep their pose.

use std::collections::VecDeque;

use nalgebra::{UnitQuaternion, Vector3};
use nirf_tof::frame::{components4, neighbours4};
use nirf_tof::{PhaseFrame, Pose, SensorSpec};
use serde::{Deserialize, Serialize};

use crate::background_tilt::level_poses_to_background;
use crate::pose_init::{Quad, convex_hull, outline_points};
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
    /// Of the frames skipped or cut, those centred by their outline's sides instead of their
    /// region's centroid (see [`align_to_outline`]).
    #[serde(default)]
    pub by_sides: usize,
    /// Median image shift corrected (before the correction), pixels.
    pub median_shift_px: f64,
    /// Frames turned onto their wall's tilt between the two alignments
    /// ([`aligned_poses`] with [`SlabConfig::level_to_wall`]).
    #[serde(default)]
    pub levelled: usize,
    /// The median angle those frames were turned by, milliradians.
    #[serde(default)]
    pub median_levelling_mrad: f64,
}

/// The frame's screen region as the data show it: the dark region around the seed (or the
/// region in front of a wall as dark as the panel, see [`screen_mask`]), holes filled. A corner prompt's polygon is the operator's, not the data's outline: its
/// centroid seeds the dark region instead. Empty when none is found.
pub fn filled_screen_region(
    spec: &SensorSpec,
    frame: &PhaseFrame,
    seed: MaskSeed,
    config: &SlabConfig,
) -> Vec<bool> {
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
        spec,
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

/// Dark pieces near the projected screen smaller than this (pixels) are left out of a frame's
/// region: specks of noise on the wall, not parts of the panel.
const MIN_PIECE_PX: usize = 30;

/// A bay of the region (pixels inside its convex hull but not in it) is filled when it
/// reaches at least this far inside the hull, pixels: a bright streak or highlight of the
/// panel's pattern that opens onto a side, not a pixel of noise along it.
const BAY_DEPTH_PX: f64 = 2.0;

/// The whole screen's region in `frame` around `guess` (the screen's corners projected from
/// the frame's pose): the filled dark region around `seed` ([`filled_screen_region`]),
/// joined by every piece of at least 30 pixels darker than the walls beside it within 5
/// pixels of `guess` (the part of the panel that a bright streak across it cuts off), with
/// its deep bays filled (those reaching 2 pixels or more inside its convex hull). The
/// panel's pattern only ever brightens the screen, so what it takes from the dark region
/// lies inside the screen's convex outline, and the hull gives it back; the screen's corners
/// and sides are left where the data put them.
///
/// Measured on simulated 120-frame Fold4 scans (seed 11), whose panel shows broad streaks
/// and a lattice of spots: with the exact poses, the screen's centre as aligned scattered
/// by 0.27 / 0.31 pixel (x / y, rms about an 11-frame running mean) from the seed's region
/// alone and by 0.18 / 0.17 with the whole region, and the frames left to their sides (see
/// [`align_to_outline`]) fell from 25 to 2.
pub fn whole_screen_region(
    spec: &SensorSpec,
    frame: &PhaseFrame,
    seed: MaskSeed,
    guess: &Quad,
    config: &SlabConfig,
) -> Vec<bool> {
    let w = frame.width as usize;
    let mut region = filled_screen_region(spec, frame, seed, config);
    if let Some((dark, _, _)) = dark_near(frame, guess) {
        let pieces = large_components(&dark, w, MIN_PIECE_PX);
        for (r, p) in region.iter_mut().zip(&pieces) {
            *r |= *p;
        }
    }
    let pixels: Vec<[f64; 2]> = region
        .iter()
        .enumerate()
        .filter(|(_, r)| **r)
        .map(|(i, _)| [(i % w) as f64, (i / w) as f64])
        .collect();
    if pixels.len() < 3 {
        return region;
    }
    with_deep_bays(&region, w, &convex_hull(pixels), BAY_DEPTH_PX)
}

/// The image points of the rectangle `rect` (`[x0, y0, x1, y1]` on the slab's plane, local
/// metres) seen from `pose`, in the order `x0 y0, x1 y0, x1 y1, x0 y1`; `None` when a corner
/// is behind the sensor.
fn projected_corners(
    spec: &SensorSpec,
    pose: &Pose,
    slab: &ScreenSlab,
    rect: [f64; 4],
) -> Option<Quad> {
    let mut quad = [[0.0; 2]; 4];
    for (corner, (x, y)) in quad.iter_mut().zip([
        (rect[0], rect[1]),
        (rect[2], rect[1]),
        (rect[2], rect[3]),
        (rect[0], rect[3]),
    ]) {
        let cam = pose.world_to_camera(&slab.to_world(&Vector3::new(x, y, 0.0)));
        let (u, v) = spec.intrinsics.project([cam.x, cam.y, cam.z])?;
        *corner = [u, v];
    }
    Some(quad)
}

/// The image point of the centre of the rectangle `rect` seen from `pose`.
fn projected_centre(
    spec: &SensorSpec,
    pose: &Pose,
    slab: &ScreenSlab,
    rect: [f64; 4],
) -> Option<[f64; 2]> {
    let centre = Vector3::new(0.5 * (rect[0] + rect[2]), 0.5 * (rect[1] + rect[3]), 0.0);
    let cam = pose.world_to_camera(&slab.to_world(&centre));
    spec.intrinsics
        .project([cam.x, cam.y, cam.z])
        .map(|(u, v)| [u, v])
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
    let mut polygon = projected_corners(spec, pose, slab, rect)?.to_vec();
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

/// `region` with its deep bays filled: the pixels inside the convex polygon `hull`
/// (counter-clockwise, pixel centres) that are not in `region`, taken by 4-connected
/// component, where a component reaches at least `depth` pixels inside the hull.
fn with_deep_bays(region: &[bool], w: usize, hull: &[[f64; 2]], depth: f64) -> Vec<bool> {
    let mut out = region.to_vec();
    if hull.len() < 3 {
        return out;
    }
    let h = region.len() / w;
    let inside_by = |p: [f64; 2]| -> f64 {
        (0..hull.len())
            .map(|k| {
                let (a, b) = (hull[k], hull[(k + 1) % hull.len()]);
                let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
                (dx * (p[1] - a[1]) - dy * (p[0] - a[0])) / dx.hypot(dy).max(1e-9)
            })
            .fold(f64::INFINITY, f64::min)
    };
    let (mut u0, mut u1, mut v0, mut v1) = (w, 0, h, 0);
    for p in hull {
        u0 = u0.min(p[0].floor().max(0.0) as usize);
        u1 = u1.max((p[0].ceil() as usize + 1).min(w));
        v0 = v0.min(p[1].floor().max(0.0) as usize);
        v1 = v1.max((p[1].ceil() as usize + 1).min(h));
    }
    let mut depth_of = vec![f64::NEG_INFINITY; region.len()];
    for v in v0..v1 {
        for u in u0..u1 {
            let i = v * w + u;
            if !region[i] {
                depth_of[i] = inside_by([u as f64, v as f64]);
            }
        }
    }
    let bays: Vec<bool> = depth_of.iter().map(|d| *d >= 0.0).collect();
    for bay in components4(&bays, w) {
        if bay.iter().any(|&i| depth_of[i] >= depth) {
            for i in bay {
                out[i] = true;
            }
        }
    }
    out
}

/// The pixels of `mask` in its 4-connected components of at least `min` pixels.
fn large_components(mask: &[bool], w: usize, min: usize) -> Vec<bool> {
    let mut out = vec![false; mask.len()];
    for piece in components4(mask, w).into_iter().filter(|c| c.len() >= min) {
        for i in piece {
            out[i] = true;
        }
    }
    out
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
/// Each frame's region is the whole screen's ([`whole_screen_region`]): a bright streak of
/// the panel's pattern that runs across the screen cuts the dark region around the seed in
/// two, and one side's centroid lies a quarter of the screen off; turning the poses onto it
/// put Fold4's 2 to 3.5 degrees off, against tracking's 0.2 to 0.8, so that the field could
/// not place the streaks in view direction.
///
/// A frame's region is only trusted when its area agrees with the projected rectangle's as
/// the scan's other frames do (within [`REGION_AREA_TOLERANCE`] of their median ratio): a
/// streak along one side narrows it, and no hull gives that back. Such frames, and those
/// whose region is not found, are then centred by their outline's sides where those can be
/// read ([`AlignReport::by_sides`]).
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
            let guess = projected_corners(spec, pose, slab, rect)?;
            let region = whole_screen_region(spec, frame, *seed, &guess, config);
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
    let mut turned = vec![false; poses.len()];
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
        let miss = |current: &Pose| {
            let (projected, _) = projected_centroid(spec, current, slab, rect)?;
            Some([centroid[0] - projected[0], centroid[1] - projected[1]])
        };
        let (current, first) = turn_onto(spec, pose, miss).unwrap_or((*pose, 0.0));
        shifts.push(first);
        report.aligned += 1;
        turned[out.len()] = true;
        out.push(current);
    }
    shifts.sort_by(f64::total_cmp);
    report.median_shift_px = shifts.get(shifts.len() / 2).copied().unwrap_or(0.0);
    report.by_sides = centre_by_sides(spec, frames, poses, &mut out, &turned, slab, rect);
    (out, report)
}

/// Pixels around the projected screen within which a frame's dark pixels are taken as the
/// panel's, and its outline's points as its sides' (see [`side_offsets`]).
const SIDE_REACH_PX: f64 = 5.0;

/// Points a side needs to be read.
const MIN_SIDE_POINTS: usize = 10;

/// How far `p` lies outward of each side of the convex quadrilateral `quad`, pixels
/// (negative inside), in the order of its sides (from corner `k` to corner `k + 1`).
fn outward_of_sides(quad: &Quad, p: [f64; 2]) -> [f64; 4] {
    let doubled_area: f64 = (0..4)
        .map(|k| {
            let (a, b) = (quad[k], quad[(k + 1) % 4]);
            a[0] * b[1] - b[0] * a[1]
        })
        .sum();
    let sign = if doubled_area >= 0.0 { 1.0 } else { -1.0 };
    std::array::from_fn(|k| {
        let (a, b) = (quad[k], quad[(k + 1) % 4]);
        let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
        let len = dx.hypot(dy).max(1e-9);
        -sign * (dx * (p[1] - a[1]) - dy * (p[0] - a[0])) / len
    })
}

/// The side of a quadrilateral a point is nearest, from [`outward_of_sides`]: the one it
/// lies most outward of.
fn nearest_side(outward: &[f64; 4]) -> usize {
    (0..4)
        .max_by(|&i, &j| outward[i].total_cmp(&outward[j]))
        .unwrap_or(0)
}

/// The screen's pixels in `frame` as its sides show them around `guess` (the screen's
/// corners projected from the frame's pose): every pixel within [`SIDE_REACH_PX`] of
/// `guess` darker than the geometric mean of the panel's level (the lower quartile of the
/// pixels 2 pixels or more inside `guess`: seen head on, a bright streak of the panel's
/// pattern can cover its middle) and the wall's beside the side of `guess` it is nearest
/// (the median over the ring from 2 to 5 pixels beyond that reach, nearest that side: a
/// wall lit obliquely is several times brighter on one side of the screen than on the
/// other). Unlike the dark region around one seed, this keeps both parts of a panel that a
/// bright streak cuts in two. With the panel's level, and which sides have a wall at least
/// twice as bright as the panel beside them (the others cannot be read).
fn dark_near(frame: &PhaseFrame, guess: &Quad) -> Option<(Vec<bool>, f64, [bool; 4])> {
    let (w, h) = (frame.width as usize, frame.height as usize);
    // Only the pixels of the box around `guess` out to the wall's ring are read; the rest
    // lie beyond every reach.
    let far = SIDE_REACH_PX + 6.0;
    let span = |axis: usize, size: usize| {
        let (lo, hi) = guess
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), c| {
                (lo.min(c[axis]), hi.max(c[axis]))
            });
        let lo = (lo - far).floor().clamp(0.0, size as f64) as usize;
        let hi = (hi + far).ceil().clamp(0.0, size as f64) as usize;
        lo..hi.max(lo)
    };
    let (us, vs) = (span(0, w), span(1, h));
    let outward: Vec<[f64; 4]> = (0..frame.len())
        .map(|i| {
            let (u, v) = (i % w, i / w);
            if us.contains(&u) && vs.contains(&v) {
                outward_of_sides(guess, [u as f64, v as f64])
            } else {
                [far; 4]
            }
        })
        .collect();
    let beyond = |o: &[f64; 4]| o.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let quantile = |mut v: Vec<f32>, q: f64| -> Option<f32> {
        v.sort_by(f32::total_cmp);
        v.get((v.len() as f64 * q) as usize).copied()
    };
    let panel = quantile(
        (0..frame.len())
            .filter(|&i| frame.valid[i] && beyond(&outward[i]) <= -2.0)
            .map(|i| frame.amplitude[i])
            .collect(),
        0.25,
    )?
    .max(1.0);
    let walls: [Option<f32>; 4] = std::array::from_fn(|k| {
        quantile(
            (0..frame.len())
                .filter(|&i| {
                    let d = beyond(&outward[i]);
                    frame.valid[i]
                        && d > SIDE_REACH_PX + 2.0
                        && d <= SIDE_REACH_PX + 5.0
                        && nearest_side(&outward[i]) == k
                })
                .map(|i| frame.amplitude[i])
                .collect(),
            0.5,
        )
    });
    let readable = walls.map(|wall| wall.is_some_and(|wall| wall >= 2.0 * panel));
    if !readable.iter().any(|r| *r) {
        return None;
    }
    let thresholds = walls.map(|wall| wall.map_or(0.0, |wall| (panel * wall).sqrt()));
    let dark = (0..frame.len())
        .map(|i| {
            let side = nearest_side(&outward[i]);
            frame.valid[i]
                && readable[side]
                && frame.amplitude[i] < thresholds[side]
                && beyond(&outward[i]) <= SIDE_REACH_PX
        })
        .collect();
    Some((dark, f64::from(panel), readable))
}

/// How far each side of the outline lies outward of the side of `guess` (the screen's
/// corners projected from a pose, in the order `x0 y0, x1 y0, x1 y1, x0 y1`), pixels: the
/// median over the outline's points within [`SIDE_REACH_PX`] of that side and nearest it,
/// those within 3 pixels of a corner left out; `None` for a side with fewer than
/// [`MIN_SIDE_POINTS`] points. With each side's outward unit normal.
fn side_offsets(frame: &PhaseFrame, guess: &Quad) -> Option<[(Option<f64>, [f64; 2]); 4]> {
    let (dark, panel, readable) = dark_near(frame, guess)?;
    let (w, h) = (frame.width as usize, frame.height as usize);
    let points = outline_points(&dark, &frame.amplitude, w, h, panel);
    let normals: [[f64; 2]; 4] = std::array::from_fn(|k| {
        // The gradient of the outward distance: one pixel along the normal moves it by one.
        let o = outward_of_sides(guess, [0.0, 0.0])[k];
        [
            outward_of_sides(guess, [1.0, 0.0])[k] - o,
            outward_of_sides(guess, [0.0, 1.0])[k] - o,
        ]
    });
    let along = |k: usize, p: [f64; 2]| outward_of_sides(guess, p)[k];
    let within_side = |k: usize, p: [f64; 2]| {
        let (a, b) = (guess[k], guess[(k + 1) % 4]);
        let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
        let t = ((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / (dx * dx + dy * dy).max(1e-9);
        (0.0..=1.0).contains(&t)
    };
    let mut offsets = [(None, [0.0; 2]); 4];
    for (k, slot) in offsets.iter_mut().enumerate() {
        let mut d: Vec<f64> = points
            .iter()
            .filter(|p| {
                let own = along(k, **p).abs();
                let near_corner = guess.iter().any(|c| (p[0] - c[0]).hypot(p[1] - c[1]) < 3.0);
                own <= SIDE_REACH_PX
                    && within_side(k, **p)
                    && !near_corner
                    && (0..4).all(|o| o == k || along(o, **p).abs() > own)
            })
            .map(|p| along(k, *p))
            .collect();
        d.sort_by(f64::total_cmp);
        let offset = (readable[k] && d.len() >= MIN_SIDE_POINTS).then(|| d[d.len() / 2]);
        *slot = (offset, normals[k]);
    }
    Some(offsets)
}

/// Turns `pose` by the pan and tilt that cancel `miss(pose)` (the image shift, pixels, from
/// where the pose projects the screen to where the frame shows it), two rounds; returns the
/// turned pose and the first round's shift. `None` when `miss` finds nothing.
fn turn_onto(
    spec: &SensorSpec,
    pose: &Pose,
    miss: impl Fn(&Pose) -> Option<[f64; 2]>,
) -> Option<(Pose, f64)> {
    let mut current = *pose;
    let mut first = None;
    for _ in 0..2 {
        let Some([du, dv]) = miss(&current) else {
            break;
        };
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
    first.map(|f| (current, f))
}

/// Centres by their outline's sides ([`side_offsets`], read around the screen projected
/// from the frame's pose) the frames the region's centroid could not align (those not
/// `turned`). The aligned frames keep their centroid's turn: over all frames the centroid
/// is the less noisy of the two, even where a highlight along one side pulls it (measured on
/// tracked AXON20 and Fold4 scans: sides for those frames too left the screen's centre
/// 0.25 and 0.35 pixel rms off from frame to frame in x, against 0.09 and 0.27). Each side read says how far the screen lies along that side's normal
/// from where the pose puts it, less what the aligned frames' sides say at their aligned
/// poses (the median per side): a rectangle a little larger or smaller than the outline,
/// and the difference between a region's centroid and its sides, are then the same for both
/// kinds of frame. The shift is the one those sides give ([`shift_from_sides`], which drops
/// a side that a bright streak has cut). Returns how many frames were centred so; the
/// others keep their pose.
///
/// A frame left as tracked keeps its tracking error and lacks the part that the aligned
/// frames' turns share: the screen's plane lies where its depths put it, which the panel's
/// dim return moves by millimetres along the rays, and each pose is turned to see the screen
/// there. On a tracked AXON20 scan the 14 frames seen head on, whose highlight cuts the dark
/// region, were left 1 to 2.5 pixels from their aligned neighbours in where they put the
/// screen's centre, and the held-out frame among them scored a relative error of 0.52 on the
/// pixels along the outline, against 0.05 in the other held-out frames. Their neighbours'
/// orientations do not place them either: the hand's shake turns the sensor by a pixel or
/// more from one frame to the next.
fn centre_by_sides(
    spec: &SensorSpec,
    frames: &[PhaseFrame],
    poses: &[Pose],
    out: &mut [Pose],
    turned: &[bool],
    slab: &ScreenSlab,
    rect: [f64; 4],
) -> usize {
    let read = |k: usize, pose: &Pose| {
        let guess = projected_corners(spec, pose, slab, rect)?;
        side_offsets(&frames[k], &guess)
    };
    let mut usual: [Vec<f64>; 4] = Default::default();
    for k in (0..out.len()).filter(|&k| turned[k]) {
        if let Some(sides) = read(k, &out[k]) {
            for (list, (offset, _)) in usual.iter_mut().zip(sides) {
                list.extend(offset);
            }
        }
    }
    let usual: Vec<Option<f64>> = usual
        .into_iter()
        .map(|mut v| {
            v.sort_by(f64::total_cmp);
            (v.len() >= 3).then(|| v[v.len() / 2])
        })
        .collect();
    let mut centred = 0;
    for k in (0..out.len()).filter(|&k| !turned[k]) {
        let Some(sides) = read(k, &poses[k]) else {
            continue;
        };
        let mut corrected = sides;
        for (side, usual) in corrected.iter_mut().zip(&usual) {
            side.0 = side.0.zip(*usual).map(|(offset, usual)| offset - usual);
        }
        let Some(shift) = shift_from_sides(corrected) else {
            continue;
        };
        let Some(start) = projected_centre(spec, &poses[k], slab, rect) else {
            continue;
        };
        let target = [start[0] + shift[0], start[1] + shift[1]];
        let miss = |pose: &Pose| {
            let p = projected_centre(spec, pose, slab, rect)?;
            Some([target[0] - p[0], target[1] - p[1]])
        };
        if let Some((pose, _)) = turn_onto(spec, &poses[k], miss) {
            out[k] = pose;
            centred += 1;
        }
    }
    centred
}

/// How much more inward than its opposite a side may lie before it is taken to be cut
/// (pixels; see [`shift_from_sides`]).
const CUT_SIDE_PX: f64 = 1.0;

/// The image shift that best moves each side by its offset along its outward normal
/// (`sides`: offset, or `None` for a side not read, and normal; in the order `x0 y0, x1 y0,
/// x1 y1, x0 y1` of [`side_offsets`]), least squares. Opposite sides moved by one shift
/// have offsets of opposite sign; where the two together lie more than [`CUT_SIDE_PX`]
/// inward, the more inward one is dropped: a bright streak or highlight of the panel's
/// pattern along a side only ever eats into the dark region. `None` when a pair of opposite
/// sides has neither side left.
fn shift_from_sides(sides: [(Option<f64>, [f64; 2]); 4]) -> Option<[f64; 2]> {
    let mut rows = Vec::with_capacity(4);
    for (i, j) in [(0, 2), (1, 3)] {
        match (sides[i].0, sides[j].0) {
            (Some(a), Some(b)) if a + b < -CUT_SIDE_PX => {
                let keep = if a >= b { i } else { j };
                rows.push((sides[keep].1, sides[keep].0?));
            }
            (Some(a), Some(b)) => {
                rows.push((sides[i].1, a));
                rows.push((sides[j].1, b));
            }
            (Some(a), None) => rows.push((sides[i].1, a)),
            (None, Some(b)) => rows.push((sides[j].1, b)),
            (None, None) => return None,
        }
    }
    let (mut a, mut b, mut c, mut r0, mut r1) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for (n, o) in &rows {
        a += n[0] * n[0];
        b += n[0] * n[1];
        c += n[1] * n[1];
        r0 += n[0] * o;
        r1 += n[1] * o;
    }
    let det = a * c - b * b;
    (det > 0.25).then(|| [(c * r0 - b * r1) / det, (a * r1 - b * r0) / det])
}

/// Aligns the poses of a scan without poses, as [`crate::pose_init::initial_poses`] found
/// them, to each frame's whole screen region, as [`align_to_outline`] aligns a tracked
/// scan's: the frames placed from their own screen and those placed between their
/// neighbours alike. Returns the poses and what the alignment did.
///
/// A frame placed from its own screen takes its view from the outline's four sides, each a
/// line fitted to a boundary a bright streak or highlight can bend, and the frames placed
/// between their neighbours (seen head on, where a streak cuts the dark region) take a view
/// interpolated over their run, a pixel or two from where each sees the screen as the hand
/// shakes. The whole region's centroid places both better: on simulated 120-frame scans
/// without poses (seed 11) the screen's centre as found scattered by 0.46 / 0.48 pixel (x /
/// y, rms about an 11-frame running mean) on Fold4 and 0.22 / 0.14 on AXON30, and by 0.23 /
/// 0.15 and 0.17 / 0.05 once aligned.
pub fn align_found_poses(
    spec: &SensorSpec,
    frames: &[PhaseFrame],
    poses: &[Pose],
    slab: &ScreenSlab,
    config: &SlabConfig,
) -> crate::Result<(Vec<Pose>, AlignReport)> {
    let seeds =
        ScreenHint::resolve(config.prompt.as_ref(), spec, frames, poses)?.seeds(spec, poses);
    let rect = slab.screen_rect(config.margin_m);
    Ok(align_to_outline(
        spec, frames, poses, slab, rect, &seeds, config,
    ))
}

/// Finds the slab and aligns the poses to the screen's outline, `rounds` times: each round
/// fits the slab with the current poses and aligns the original poses to it. With
/// `config.level_to_wall`, the aligned poses are then turned onto the tilt the wall behind
/// the screen gives each frame ([`level_poses_to_background`]) and aligned again the same
/// way, from the levelled poses: the outline centres each frame on the screen, which a
/// position error and the rotation that cancels it leave alike, and only the wall tells
/// the two apart. Returns the aligned poses, the slab fitted with them, and the last
/// round's report.
///
/// Measured on simulated 120-frame Fold4 sweeps with a tracker's noise (600-step fields,
/// held-out error over one measurement's): the scan of seed 11 went from 1.28 / 1.15 / 1.36
/// to 1.01 / 1.03 / 0.99 (training seeds 0, 1, 2), seed 13 from 4.86 / 4.89 to 4.29 / 4.55,
/// and seed 12 from 3.33 / 2.34 to 3.16 / 2.83; the spread of the frames' tilt against the
/// truth fell from 4.4–4.7 to 1.9–2.6 mrad after refinement. The other phone panels moved
/// by at most 0.03 either way.
pub fn aligned_poses(
    spec: &SensorSpec,
    frames: &[PhaseFrame],
    poses: &[Pose],
    config: &SlabConfig,
    rounds: usize,
) -> crate::Result<(Vec<Pose>, ScreenSlab, AlignReport)> {
    let (aligned, slab, report) = outline_rounds(spec, frames, poses, config, rounds)?;
    if !config.level_to_wall || rounds == 0 {
        return Ok((aligned, slab, report));
    }
    let (levelled, levelling) = level_poses_to_background(
        spec,
        frames,
        &aligned,
        &slab,
        slab.screen_rect(config.margin_m),
    );
    if levelling.turned == 0 {
        return Ok((aligned, slab, report));
    }
    let (aligned, slab, report) = outline_rounds(spec, frames, &levelled, config, rounds)?;
    Ok((
        aligned,
        slab,
        AlignReport {
            levelled: levelling.turned,
            median_levelling_mrad: levelling.median_turn_rad * 1e3,
            ..report
        },
    ))
}

/// [`aligned_poses`]' rounds of the outline's alignment alone.
fn outline_rounds(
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
        let rect = slab.screen_rect(config.margin_m);
        (current, report) = align_to_outline(spec, frames, poses, &slab, rect, &seeds, config);
    }
    let slab = ScreenSlab::estimate_with_outline_poses(spec, frames, &current, poses, config)?;
    Ok((current, slab, report))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The outward normals of an upright rectangle's sides in the image, in the order
    /// `x0 y0, x1 y0, x1 y1, x0 y1` (image v grows downwards).
    const NORMALS: [[f64; 2]; 4] = [[0.0, -1.0], [1.0, 0.0], [0.0, 1.0], [-1.0, 0.0]];

    fn sides_moved_by(shift: [f64; 2]) -> [(Option<f64>, [f64; 2]); 4] {
        NORMALS.map(|n| (Some(n[0] * shift[0] + n[1] * shift[1]), n))
    }

    fn assert_near(got: [f64; 2], want: [f64; 2]) {
        assert!(
            (got[0] - want[0]).abs() < 1e-9 && (got[1] - want[1]).abs() < 1e-9,
            "{got:?} vs {want:?}"
        );
    }

    #[test]
    fn sides_give_the_shift_and_a_side_cut_inward_is_dropped() {
        let shift = [1.2, -0.7];
        let exact = shift_from_sides(sides_moved_by(shift)).expect("four sides");
        assert_near(exact, shift);
        // A streak along the right side moves it 3 pixels inward: left alone gives x.
        let mut cut = sides_moved_by(shift);
        cut[1].0 = cut[1].0.map(|o| o - 3.0);
        assert_near(shift_from_sides(cut).expect("three sides"), shift);
        // An outline a pixel larger all round is no cut: both sides stay, and cancel.
        let mut larger = sides_moved_by(shift);
        for side in &mut larger {
            side.0 = side.0.map(|o| o + 1.0);
        }
        assert_near(shift_from_sides(larger).expect("four sides"), shift);
        // One side of each pair fixes both directions; neither side of a pair fixes none.
        let mut two = sides_moved_by(shift);
        (two[0].0, two[3].0) = (None, None);
        assert_near(shift_from_sides(two).expect("two sides"), shift);
        let mut none_in_x = sides_moved_by(shift);
        (none_in_x[1].0, none_in_x[3].0) = (None, None);
        assert_eq!(shift_from_sides(none_in_x), None);
    }

    #[test]
    fn a_point_is_measured_outward_of_each_side_of_a_quadrilateral() {
        let quad = [[10.0, 20.0], [50.0, 20.0], [50.0, 40.0], [10.0, 40.0]];
        let near = |got: [f64; 4], want: [f64; 4]| {
            assert!(
                got.iter().zip(want).all(|(g, w)| (g - w).abs() < 1e-12),
                "{got:?} vs {want:?}"
            );
        };
        // Sides: top (y 20), right (x 50), bottom (y 40), left (x 10).
        near(
            outward_of_sides(&quad, [55.0, 30.0]),
            [-10.0, 5.0, -10.0, -45.0],
        );
        near(
            outward_of_sides(&quad, [30.0, 17.0]),
            [3.0, -20.0, -23.0, -20.0],
        );
        assert_eq!(nearest_side(&outward_of_sides(&quad, [55.0, 30.0])), 1);
        assert_eq!(nearest_side(&outward_of_sides(&quad, [30.0, 38.0])), 2);
        // The other winding reads the same, side for side.
        let reversed = [quad[1], quad[0], quad[3], quad[2]];
        near(
            outward_of_sides(&reversed, [55.0, 30.0]),
            [-10.0, -45.0, -10.0, 5.0],
        );
    }

    /// A 30 x 20 pixel mask on a 40 x 30 image with its top-left corner at (5, 5), less
    /// `cut` and plus `extra`.
    fn rectangle_mask(cut: &[(usize, usize)], extra: &[(usize, usize)]) -> Vec<bool> {
        let w = 40;
        let mut mask = vec![false; w * 30];
        for v in 5..25 {
            for u in 5..35 {
                mask[v * w + u] = true;
            }
        }
        for &(u, v) in cut {
            mask[v * w + u] = false;
        }
        for &(u, v) in extra {
            mask[v * w + u] = true;
        }
        mask
    }

    fn hull_of(mask: &[bool], w: usize) -> Vec<[f64; 2]> {
        convex_hull(
            mask.iter()
                .enumerate()
                .filter(|(_, m)| **m)
                .map(|(i, _)| [(i % w) as f64, (i / w) as f64])
                .collect(),
        )
    }

    #[test]
    fn a_deep_bay_is_filled_and_a_shallow_one_is_not() {
        let w = 40;
        // A streak 3 pixels wide opening onto the right side, 6 pixels deep; a dent one
        // pixel deep in the top side; and one pixel of noise standing out of the bottom
        // side, whose hull leaves thin slivers beside it.
        let mut cut: Vec<(usize, usize)> = (29..35)
            .flat_map(|u| (14..17).map(move |v| (u, v)))
            .collect();
        cut.push((12, 5));
        let mask = rectangle_mask(&cut, &[(20, 25)]);
        let filled = with_deep_bays(&mask, w, &hull_of(&mask, w), BAY_DEPTH_PX);
        for &(u, v) in &cut[..cut.len() - 1] {
            assert!(filled[v * w + u], "streak pixel ({u}, {v}) filled");
        }
        assert!(!filled[5 * w + 12], "the dent stays");
        // Nothing outside the hull, and nothing in the slivers beside the noise pixel.
        let added: Vec<usize> = (0..mask.len()).filter(|&i| filled[i] && !mask[i]).collect();
        assert_eq!(added.len(), cut.len() - 1, "{added:?}");
    }

    #[test]
    fn pieces_smaller_than_the_least_are_left_out() {
        let w = 40;
        let mut mask = vec![false; w * 30];
        // A 6 x 6 piece and a 3 x 3 one, apart.
        for v in 2..8 {
            for u in 2..8 {
                mask[v * w + u] = true;
            }
        }
        for v in 20..23 {
            for u in 30..33 {
                mask[v * w + u] = true;
            }
        }
        let kept = large_components(&mask, w, 10);
        assert_eq!(kept.iter().filter(|k| **k).count(), 36);
        assert!(kept[2 * w + 2] && !kept[20 * w + 30]);
        assert_eq!(large_components(&mask, w, 9), mask);
    }
}
