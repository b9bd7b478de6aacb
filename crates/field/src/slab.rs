//! The slab around the screen that the field covers, and the rays through it.
//!
//! Local frame of the slab: `z` is the screen normal pointing into the screen (away from the
//! sensor), `x` runs along the screen to the right as the sensor sees it, `y` down; the
//! surface is at `z = 0`, so cameras behind it sit at small positive `z`.
//!
//! The slab is found in the data ([`ScreenSlab::estimate`]): the screen is the dark region the
//! sensor aims at (its outline in amplitude), and its plane is fitted to the depth of that
//! region's pixels over all frames, each weighted by its amplitude squared. A pixel's depth
//! alone separates the screen from the wall poorly: at 11.78 MHz one radian of phase is two
//! metres, so a dark panel's single-pixel depth is noisy by about ten centimetres, and 20 cm
//! of depth moves the phase by only 0.1 rad. So the outline is read in amplitude, and only
//! where the wall is no brighter than the panel (steel, glass) in depth averaged over 3 x 3
//! pixels and measured against the wall's plane ([`crate::depth_mask`]).

use std::collections::VecDeque;

use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use nirf_tof::frame::neighbours4;
use nirf_tof::phasor::PhaseOutputs;
use nirf_tof::{PhaseFrame, Pose, SensorSpec};
use serde::{Deserialize, Serialize};

use crate::depth_mask::{DepthRefusal, depth_screen_mask};
use crate::error::{FieldError, Result};
use crate::outline_depth::{PlaneAxes, outline_offset};
use crate::screen_prompt::{MaskSeed, ScreenHint, ScreenPrompt, inside_convex};

/// A box around the screen, in the slab's local frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScreenSlab {
    /// Local-to-world transform.
    pub local_to_world: Pose,
    /// Box minimum corner, local metres.
    pub min: [f64; 3],
    /// Box maximum corner, local metres.
    pub max: [f64; 3],
    /// Robust scatter of the screen's pixels about the fitted plane, metres, amplitude
    /// weighted (how well the plane is known).
    pub plane_scatter_m: f64,
    /// Screen pixels the fit used, over all frames.
    pub screen_pixels: usize,
    /// The screen's rectangle on the plane, `[x0, y0, x1, y1]` local metres, where the frames
    /// that see it whole agree on a narrower one than the box less its margin (the union of
    /// what all frames see, which a few frames' pose errors widen): see
    /// [`ScreenSlab::screen_rect`]. Absent in slabs saved before it was kept.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub screen: Option<[f64; 4]>,
}

/// How the slab is found.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SlabConfig {
    /// Half-size of the central window whose amplitude is the screen's level, pixels.
    pub centre_window_px: u32,
    /// Pixels eroded from the screen's mask, so that pixels mixing with the wall drop out.
    pub erode_px: u32,
    /// Screen pixels are at most this many times as bright as the image centre's median
    /// (brighter ones belong to the specular pattern, whose depth reads farther).
    pub max_over_centre: f32,
    /// Margin around the screen's extent, metres.
    pub margin_m: f64,
    /// How far in front of the fitted plane the slab reaches, metres.
    pub front_m: f64,
    /// How far behind it the slab reaches, metres (cameras sit up to a few centimetres behind
    /// a TV panel).
    pub back_m: f64,
    /// Rounds of turning the tracked poses so that the screen's projection meets each frame's
    /// outline ([`crate::outline_align`]) before the slab is fitted for good; 0 keeps the
    /// poses as tracked.
    pub align_rounds: usize,
    /// A bundle's tracked positions are smoothed ([`crate::pose_smooth::tracked_poses`])
    /// over this share of the scan's frames on either side of each (at least 3 frames)
    /// before anything uses them; 0 keeps them as tracked. Poses found from the data are
    /// smoothed as they are found ([`crate::pose_init`]).
    pub smooth_share: f64,
    /// Whether tracked poses, once aligned to the outline, are turned onto the tilt that
    /// the wall behind the screen gives each frame and aligned again
    /// ([`crate::outline_align::aligned_poses`],
    /// [`crate::background_tilt::level_poses_to_background`]). A scan whose frames show no
    /// wall fit to trust is left as aligned either way. Off by default: it lowered Fold4's
    /// held-out ratio on three simulated scans, but left the other phone panels as they were
    /// and spread some scans' tilt more (`nirf train --level-to-wall`).
    pub level_to_wall: bool,
    /// The operator's prompt for where the screen is ([`ScreenPrompt`]); without one the
    /// screen is the dark region at each image's centre.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub prompt: Option<ScreenPrompt>,
}

impl Default for SlabConfig {
    fn default() -> Self {
        Self {
            centre_window_px: 4,
            erode_px: 2,
            max_over_centre: 2.0,
            margin_m: 0.01,
            front_m: 0.01,
            back_m: 0.04,
            align_rounds: 2,
            smooth_share: 0.08,
            level_to_wall: false,
            prompt: None,
        }
    }
}

/// A pixel's ray in the slab's local frame, and where it enters and leaves the box.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SlabRay {
    /// Origin (the sensor), local metres.
    pub origin: Vector3<f64>,
    /// Unit direction, local frame.
    pub dir: Vector3<f64>,
    /// Entry distance, metres.
    pub t_near: f64,
    /// Exit distance, metres.
    pub t_far: f64,
}

impl SlabRay {
    /// Appends this ray to `batch` with time code `frame`.
    pub fn push_into(&self, batch: &mut crate::render::RayBatch, frame: i64) {
        let (o, d) = (self.origin, self.dir);
        batch.push(
            [o.x as f32, o.y as f32, o.z as f32],
            [d.x as f32, d.y as f32, d.z as f32],
            self.t_near as f32,
            self.t_far as f32,
            frame,
        );
    }

    /// Where the ray crosses the surface `z = 0` (local x, y), if ahead of the sensor.
    pub fn surface_crossing(&self) -> Option<(f64, f64)> {
        let t = -self.origin.z / self.dir.z;
        (t > 0.0).then(|| {
            (
                self.origin.x + self.dir.x * t,
                self.origin.y + self.dir.y * t,
            )
        })
    }
}

/// The world-frame ray through pixel `(u, v)` from `pose`: origin and unit direction.
pub fn pixel_ray(spec: &SensorSpec, pose: &Pose, u: f64, v: f64) -> (Vector3<f64>, Vector3<f64>) {
    let rc = spec.intrinsics.ray_camera(u, v);
    let iso = pose.isometry();
    let d = (iso.rotation * Vector3::new(rc[0], rc[1], rc[2])).normalize();
    (iso.translation.vector, d)
}

/// The screen's mask in one frame, from `seed`:
/// - [`MaskSeed::Centre`] and [`MaskSeed::Pixel`]: the dark region around the image centre or
///   the pixel, flood-filled over pixels darker than the geometric mean of the seed window's
///   and the border's amplitude (and at most `max_over_centre` times the seed window's), then
///   eroded. Where the border is not twice as bright as the seed window (a steel or glass
///   wall), the region around the seed that stands in front of the background's plane in
///   depth instead ([`crate::depth_mask`]). Empty when neither outlines the screen, or the
///   region reaches the image's edge (no outline to find).
/// - [`MaskSeed::Polygon`] (a corner prompt): the valid pixels inside the quadrilateral at
///   most 1.3 times as bright as its median, eroded by a pixel; the operator's corners stand
///   for the outline, so a wall as dark as the panel does not matter.
/// - [`MaskSeed::Outside`]: an empty mask.
pub fn screen_mask(
    spec: &SensorSpec,
    frame: &PhaseFrame,
    seed: MaskSeed,
    config: &SlabConfig,
) -> Vec<bool> {
    try_screen_mask(spec, frame, seed, config)
        .unwrap_or_else(|_| vec![false; frame.width as usize * frame.height as usize])
}

/// Why a frame gave no screen mask (see [`screen_mask`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MaskRefusal {
    /// The image's border is neither twice as bright as the seed window nor, in depth,
    /// [`crate::depth_mask::MIN_DEPTH_GAP_M`] behind it: nothing brighter or farther around
    /// the screen to outline it against.
    NoContrast,
    /// The dark region reaches the image's edge: the screen does not fit in the view, or
    /// the background is as dark as the panel.
    ReachesEdge,
    /// The seed pixel is not dark, or nothing is left after erosion.
    Empty,
    /// The prompt does not reach this frame.
    Outside,
}

/// [`screen_mask`], saying why a frame gives no mask.
pub fn try_screen_mask(
    spec: &SensorSpec,
    frame: &PhaseFrame,
    seed: MaskSeed,
    config: &SlabConfig,
) -> std::result::Result<Vec<bool>, MaskRefusal> {
    let (w, h) = (frame.width as usize, frame.height as usize);
    let median = |mut v: Vec<f32>| -> f32 {
        if v.is_empty() {
            return 0.0;
        }
        v.sort_by(f32::total_cmp);
        v[v.len() / 2]
    };
    let (cu, cv) = match seed {
        MaskSeed::Centre => (w / 2, h / 2),
        MaskSeed::Pixel([u, v]) => (
            (u.round().max(0.0) as usize).min(w.saturating_sub(1)),
            (v.round().max(0.0) as usize).min(h.saturating_sub(1)),
        ),
        MaskSeed::Polygon(quad) => return Ok(polygon_mask(frame, &quad)),
        MaskSeed::Outside => return Err(MaskRefusal::Outside),
    };
    let r = config.centre_window_px as usize;
    let mut centre = Vec::new();
    for v in cv.saturating_sub(r)..(cv + r + 1).min(h) {
        for u in cu.saturating_sub(r)..(cu + r + 1).min(w) {
            centre.push(frame.amplitude[v * w + u]);
        }
    }
    let mut border = Vec::new();
    for u in 0..w {
        border.push(frame.amplitude[u]);
        border.push(frame.amplitude[(h - 1) * w + u]);
    }
    for v in 0..h {
        border.push(frame.amplitude[v * w]);
        border.push(frame.amplitude[v * w + w - 1]);
    }
    let (a_screen, a_wall) = (median(centre), median(border));
    if a_wall < 2.0 * a_screen.max(1.0) {
        // Nothing brighter around the screen: a steel or glass wall. Its depth may still
        // outline it.
        let mut mask = depth_screen_mask(
            spec,
            frame,
            (cu, cv),
            r,
            config.max_over_centre * a_screen.max(1.0),
        )
        .map_err(|why| match why {
            DepthRefusal::NoStep => MaskRefusal::NoContrast,
            DepthRefusal::ReachesEdge => MaskRefusal::ReachesEdge,
        })?;
        erode_mask(&mut mask, w, h, config.erode_px);
        return if mask.iter().any(|&m| m) {
            Ok(mask)
        } else {
            Err(MaskRefusal::Empty)
        };
    }
    // The plain panel only: the specular pattern's pixels read farther (the amplitude-related
    // depth error) in a pattern that moves with the sensor.
    let threshold = (a_screen.max(1.0) * a_wall)
        .sqrt()
        .min(config.max_over_centre * a_screen.max(1.0));
    let dark = |i: usize| frame.valid[i] && frame.amplitude[i] < threshold;
    // A dark region reaching the image's edge leaves no outline to trust in this frame.
    let mut mask = flood_region(w, h, cv * w + cu, dark).ok_or(MaskRefusal::ReachesEdge)?;
    erode_mask(&mut mask, w, h, config.erode_px);
    if mask.iter().any(|&m| m) {
        Ok(mask)
    } else {
        Err(MaskRefusal::Empty)
    }
}

/// Inside a corner prompt, pixels brighter than this many times the median are left out:
/// a wall as dark as the panel is often a specular one (steel, glass) whose highlight
/// crosses the panel, and those pixels read farther (the amplitude-related depth error).
/// Measured on simulated steel and glass walls: 1.3 keeps the plane within 3.3 degrees
/// where 2 left it 5.5 off.
const POLYGON_MAX_OVER_MEDIAN: f32 = 1.3;
/// Pixels taken off a corner prompt's mask: the operator's corners are approximate, and
/// the pixels at the outline mix panel and wall.
const POLYGON_ERODE_PX: u32 = 1;

/// A corner prompt's mask (see [`screen_mask`]).
fn polygon_mask(frame: &PhaseFrame, quad: &[[f64; 2]; 4]) -> Vec<bool> {
    let (w, h) = (frame.width as usize, frame.height as usize);
    let inside: Vec<bool> = (0..w * h)
        .map(|i| frame.valid[i] && inside_convex(quad, [(i % w) as f64, (i / w) as f64]))
        .collect();
    let mut amps: Vec<f32> = (0..w * h)
        .filter(|&i| inside[i])
        .map(|i| frame.amplitude[i])
        .collect();
    if amps.is_empty() {
        return inside;
    }
    amps.sort_by(f32::total_cmp);
    let cap = POLYGON_MAX_OVER_MEDIAN * amps[amps.len() / 2].max(1.0);
    let mut mask: Vec<bool> = (0..w * h)
        .map(|i| inside[i] && frame.amplitude[i] < cap)
        .collect();
    erode_mask(&mut mask, w, h, POLYGON_ERODE_PX);
    mask
}

/// The 4-connected region of the `w` x `h` image around pixel index `start` whose pixels
/// satisfy `joins` (empty when `start` does not); `None` when it reaches the image's edge.
pub(crate) fn flood_region(
    w: usize,
    h: usize,
    start: usize,
    joins: impl Fn(usize) -> bool,
) -> Option<Vec<bool>> {
    let mut mask = vec![false; w * h];
    let mut queue = VecDeque::new();
    if joins(start) {
        mask[start] = true;
        queue.push_back(start);
    }
    while let Some(i) = queue.pop_front() {
        let (u, v) = (i % w, i / w);
        if u == 0 || v == 0 || u + 1 == w || v + 1 == h {
            return None;
        }
        for j in neighbours4(i, w, h) {
            if !mask[j] && joins(j) {
                mask[j] = true;
                queue.push_back(j);
            }
        }
    }
    Some(mask)
}

/// Takes `by` pixels off the mask's edge (the image's edge counts as outside).
fn erode_mask(mask: &mut [bool], w: usize, h: usize, by: u32) {
    for _ in 0..by {
        let prev = mask.to_vec();
        for (i, m) in mask.iter_mut().enumerate() {
            if on_mask_edge(&prev, i, w, h) {
                *m = false;
            }
        }
    }
}

/// Whether pixel `i` of the `w` x `h` mask is in it and on its edge: a 4-neighbour outside
/// it, or the image's edge.
pub(crate) fn on_mask_edge(mask: &[bool], i: usize, w: usize, h: usize) -> bool {
    let (u, v) = (i % w, i / w);
    mask[i]
        && (u == 0
            || v == 0
            || u + 1 == w
            || v + 1 == h
            || !mask[i - 1]
            || !mask[i + 1]
            || !mask[i - w]
            || !mask[i + w])
}

/// A screen pixel's measurement: its ray, the distance measured along it, and its weight (the
/// inverse of its depth variance, amplitude squared) as measured and as capped for the fit.
#[derive(Debug, Clone, Copy)]
pub(crate) struct ScreenPoint {
    /// Index of the frame it was seen in, among the frames its set was gathered from.
    pub(crate) frame: usize,
    pub(crate) origin: Vector3<f64>,
    pub(crate) ray: Vector3<f64>,
    pub(crate) distance: f64,
    pub(crate) weight: f64,
    pub(crate) capped: f64,
}

impl ScreenPoint {
    /// Pixel `i` of `frame` (index `frame_index` of its set) seen along the ray from
    /// `origin` in direction `ray`: its distance from its phase outputs at `modulation_hz`,
    /// weighted by its amplitude squared (not yet capped). `None` when it returned no light.
    pub(crate) fn measured(
        frame_index: usize,
        origin: Vector3<f64>,
        ray: Vector3<f64>,
        frame: &PhaseFrame,
        i: usize,
        modulation_hz: f64,
    ) -> Option<Self> {
        let po = PhaseOutputs {
            p1: f64::from(*frame.p1.get(i)?),
            p2: f64::from(*frame.p2.get(i)?),
        };
        let a = po.amplitude();
        (a > 0.0).then(|| Self {
            frame: frame_index,
            origin,
            ray,
            distance: po.distance_m(modulation_hz),
            weight: a * a,
            capped: a * a,
        })
    }

    fn point(&self) -> Vector3<f64> {
        self.origin + self.ray * self.distance
    }
}

/// Two unit vectors that span the plane of unit normal `n`, with `n` a right-handed frame.
pub(crate) fn plane_basis(n: &Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
    let helper = if n.x.abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    let x = (helper - n * helper.dot(n)).normalize();
    (x, n.cross(&x))
}

/// Caps each point's fit weight at that of three times the points' median amplitude: the
/// few bright pixels beside a highlight would otherwise outweigh the rest.
pub(crate) fn cap_weights(points: &mut [ScreenPoint]) {
    let mut amps: Vec<f64> = points.iter().map(|q| q.weight.sqrt()).collect();
    amps.sort_by(f64::total_cmp);
    let Some(&median) = amps.get(amps.len() / 2) else {
        return;
    };
    let cap = 3.0 * median;
    for q in points {
        q.capped = q.weight.min(cap * cap);
    }
}

/// One Gauss-Newton step of the plane fit: the measured distances' noise lies along the rays,
/// so each point's displacement from the current plane along the normal is regressed on where
/// its ray crosses that plane, which the pose and pixel give exactly (no noise in the
/// regressors, so no errors-in-variables bias however noisy the depth). Returns the new plane.
fn refine_plane(
    points: &[ScreenPoint],
    origin: Vector3<f64>,
    normal: Vector3<f64>,
) -> Option<(Vector3<f64>, Vector3<f64>)> {
    let n = normal.normalize();
    let (x, y) = plane_basis(&n);
    let mut m = Matrix3::zeros();
    let mut rhs = Vector3::zeros();
    for q in points {
        let along = q.ray.dot(&n);
        if along.abs() < 0.05 {
            continue;
        }
        let s0 = (origin - q.origin).dot(&n) / along;
        let crossing = q.origin + q.ray * s0 - origin;
        let v = Vector3::new(crossing.dot(&x), crossing.dot(&y), 1.0);
        let displacement = (q.distance - s0) * along;
        let w = q.capped / (along * along);
        m += v * v.transpose() * w;
        rhs += v * (displacement * w);
    }
    let sol = m.try_inverse()? * rhs;
    Some((origin + n * sol.z, (n - x * sol.x - y * sol.y).normalize()))
}

/// A plane fitted to screen pixels: a point on it, its normal, the pixels kept after
/// trimming, and the robust scale of their scaled residuals.
pub(crate) struct PlaneFit {
    pub(crate) origin: Vector3<f64>,
    pub(crate) normal: Vector3<f64>,
    pub(crate) kept: Vec<ScreenPoint>,
    pub(crate) scale: f64,
}

/// Fits a plane to `points` from their weighted centroid facing `normal`: Gauss-Newton steps,
/// trimming on residuals along the rays scaled by their expected noise. `None` when the
/// points do not fix a plane.
pub(crate) fn fit_plane(points: &[ScreenPoint], normal: Vector3<f64>) -> Option<PlaneFit> {
    let total: f64 = points.iter().map(|q| q.capped).sum();
    if points.is_empty() || total <= 0.0 {
        return None;
    }
    let mut origin = points
        .iter()
        .map(|q| q.point() * q.capped)
        .sum::<Vector3<f64>>()
        / total;
    let mut normal = normal;
    let mut kept = points.to_vec();
    let mut scale = f64::INFINITY;
    for round in 0..12 {
        (origin, normal) = refine_plane(&kept, origin, normal)?;
        if round >= 2 {
            let mut z: Vec<f64> = kept
                .iter()
                .map(|q| scaled_residual(q, &origin, &normal).abs())
                .collect();
            z.sort_by(f64::total_cmp);
            scale = 1.4826 * z[z.len() / 2];
            kept = points
                .iter()
                .filter(|q| scaled_residual(q, &origin, &normal).abs() < 3.0 * scale)
                .copied()
                .collect();
            if kept.is_empty() {
                return None;
            }
        }
    }
    Some(PlaneFit {
        origin,
        normal,
        kept,
        scale,
    })
}

/// Distance of a measurement from the plane along its ray, scaled by the square root of its
/// weight.
pub(crate) fn scaled_residual(
    q: &ScreenPoint,
    origin: &Vector3<f64>,
    normal: &Vector3<f64>,
) -> f64 {
    let along = normal.dot(&q.ray);
    if along.abs() < 0.05 {
        return f64::INFINITY;
    }
    let s0 = (origin - q.origin).dot(normal) / along;
    (q.distance - s0) * q.weight.sqrt()
}

/// The screen pixels of every frame (its mask from `hint`) as measurements, weighted by
/// amplitude squared (the inverse of their depth variance) and capped for the fit at three
/// times the median amplitude: the few bright pixels beside a highlight would otherwise
/// outweigh the whole panel, and they carry the amplitude-related depth error besides.
pub(crate) fn screen_points(
    spec: &SensorSpec,
    frames: &[PhaseFrame],
    poses: &[Pose],
    hint: &ScreenHint,
    config: &SlabConfig,
) -> Result<Vec<ScreenPoint>> {
    let w = spec.width as usize;
    let mut points: Vec<ScreenPoint> = Vec::new();
    let mut refused: Vec<MaskRefusal> = Vec::new();
    for (k, (frame, pose)) in frames.iter().zip(poses).enumerate() {
        let mask = match try_screen_mask(spec, frame, hint.seed_for(spec, pose), config) {
            Ok(mask) => mask,
            Err(why) => {
                refused.push(why);
                continue;
            }
        };
        for (i, _) in mask
            .iter()
            .enumerate()
            .filter(|(i, m)| **m && !frame.saturated[*i])
        {
            let (o, d) = pixel_ray(spec, pose, (i % w) as f64, (i / w) as f64);
            points.extend(ScreenPoint::measured(k, o, d, frame, i, spec.modulation_hz));
        }
    }
    if points.len() < 100 {
        let wanted = match hint {
            ScreenHint::Centre => {
                "a dark region at the image centre, against a brighter or farther background"
            }
            ScreenHint::Point(_) => {
                "a dark region at the prompt's point, against a brighter or farther background"
            }
            ScreenHint::Quad(_) => "valid pixels inside the prompt's corners",
        };
        return Err(FieldError::Data(format!(
            "only {} screen pixels in {} frames: no screen in view ({wanted}){}",
            points.len(),
            frames.len(),
            refusal_summary(&refused)
        )));
    }
    cap_weights(&mut points);
    Ok(points)
}

/// What kept the frames in `refused` from giving a mask, most common first, with what the
/// operator can do about it: `""` when nothing was refused.
fn refusal_summary(refused: &[MaskRefusal]) -> String {
    let mut parts: Vec<(usize, &str)> = [
        (
            MaskRefusal::ReachesEdge,
            "the dark region reaches the image's edge (the screen does not fit in the view: \
             sweep from farther away, or give the screen's corners as a prompt)",
        ),
        (
            MaskRefusal::NoContrast,
            "the image's border is neither twice as bright as its centre nor 5 cm behind it \
             (the screen fills the view, or nothing brighter or farther surrounds it: sweep \
             from farther away, or give its corners as a prompt)",
        ),
        (
            MaskRefusal::Empty,
            "the seed pixel is not darker than the border",
        ),
        (MaskRefusal::Outside, "the prompt is out of view"),
    ]
    .into_iter()
    .map(|(why, text)| (refused.iter().filter(|&&r| r == why).count(), text))
    .filter(|(count, _)| *count > 0)
    .collect();
    parts.sort_by_key(|part| std::cmp::Reverse(part.0));
    if parts.is_empty() {
        return String::new();
    }
    let listed: Vec<String> = parts
        .iter()
        .map(|(count, text)| format!("in {count}: {text}"))
        .collect();
    format!("; frames without a screen mask: {}", listed.join("; "))
}

/// Turns searched about the normal for the screen's rows, radians either way (8 degrees).
const MAX_TURN_RAD: f64 = 0.14;

/// The angle (radians, about the normal, from `x` towards `y`) by which to turn the axes of
/// `points` (plane coordinates) so that the box holding all but their outer 0.2% has the
/// least area: for a rectangle's pixels, the turn that puts the axes along its edges.
fn edge_aligned_turn(points: &[[f64; 2]]) -> f64 {
    if points.len() < 100 {
        return 0.0;
    }
    let area = |a: f64| {
        let (c, s) = (a.cos(), a.sin());
        let mut us: Vec<f64> = points.iter().map(|p| p[0] * c + p[1] * s).collect();
        let mut vs: Vec<f64> = points.iter().map(|p| p[1] * c - p[0] * s).collect();
        let spread = |v: &mut Vec<f64>| {
            let lo = (v.len() - 1) / 500;
            let hi = v.len() - 1 - lo;
            let low = *v.select_nth_unstable_by(lo, f64::total_cmp).1;
            let high = *v.select_nth_unstable_by(hi, f64::total_cmp).1;
            high - low
        };
        spread(&mut us) * spread(&mut vs)
    };
    let mut best = (0.0, area(0.0));
    let steps = 70;
    for k in -steps..=steps {
        let a = MAX_TURN_RAD * f64::from(k) / f64::from(steps);
        let found = area(a);
        if found < best.1 {
            best = (a, found);
        }
    }
    best.0
}

/// The share of a frame's screen crossings (and of all frames' crossings pooled) left out at
/// each end of its extent along an axis: a stray pixel does not widen the screen.
const EXTENT_TRIM: f64 = 0.002;
/// Crossings a frame needs for its own extent to count.
const MIN_FRAME_CROSSINGS: usize = 50;
/// Frames with [`MIN_FRAME_CROSSINGS`] a scan needs before their agreement is looked for.
const MIN_EXTENT_FRAMES: usize = 5;
/// The quantile of the frames' spans along an axis taken as the screen's whole width there.
const WHOLE_SPAN_QUANTILE: f64 = 0.9;
/// A frame whose span along an axis is at least this share of the whole width sees the
/// screen whole along it.
const WHOLE_SPAN_SHARE: f64 = 0.9;
/// The share of frames that must see the screen whole along an axis for their agreement to
/// place its edges there.
const MIN_WHOLE_FRAMES_SHARE: f64 = 0.5;
/// The most the centres of the frames that see the screen whole may spread along an axis
/// (their 10% to 90% range), as a share of its width, for them to agree: pose errors move
/// them by millimetres, while frames that each see another part of a screen too large for
/// any of them to see whole (all spans alike, as the sensor's view cuts them) spread far.
const MAX_CENTRE_SPREAD_SHARE: f64 = 0.1;

/// The plane coordinates `crossing` gives each point of `points`, frame by frame: a frame's
/// points are consecutive, and frames are told apart by [`ScreenPoint::frame`]. Not by the
/// sensor's position: a sensor at rest (on a stand, or between moves) gives consecutive
/// frames the same position, and pooled into one they would count as a single frame's view.
fn crossings_per_frame(
    points: &[ScreenPoint],
    crossing: impl Fn(&ScreenPoint) -> [f64; 2],
) -> Vec<Vec<[f64; 2]>> {
    let mut per_frame: Vec<Vec<[f64; 2]>> = Vec::new();
    let mut last_frame: Option<usize> = None;
    for q in points {
        if last_frame != Some(q.frame) {
            per_frame.push(Vec::new());
            last_frame = Some(q.frame);
        }
        if let Some(frame) = per_frame.last_mut() {
            frame.push(crossing(q));
        }
    }
    per_frame
}

/// The `q` quantile of `v` (sorted in place; `v` not empty).
fn quantile(v: &mut [f64], q: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q) as usize]
}

/// The screen's extent on the slab's plane, along its `x` and `y` axes (`(low, high)`,
/// metres), from every frame's screen crossings.
///
/// Pooling every frame's crossings gives the union of what the frames see, and so the
/// outermost of them: a few frames whose tracked poses are off by millimetres widen the screen
/// by as much, and training and scoring then take rays that pass beside the panel for the
/// screen's. Where most frames see the screen whole along an axis, their spans agree: the
/// screen is as wide as the widest of them ([`WHOLE_SPAN_QUANTILE`]) and centred where those
/// frames' centres agree (their median, the centres within [`MAX_CENTRE_SPREAD_SHARE`] of the
/// width), and frames that disagree drop out. Where few frames do (a large or translucent
/// panel seen in parts), only the union is known. Where an operator's corners drew the
/// frames' masks, [`ScreenSlab::estimate`] keeps the union: it is their quad.
#[derive(Debug, Clone, Copy, PartialEq)]
struct ScreenExtent {
    /// The pooled crossings' extent, per axis.
    union: [(f64, f64); 2],
    /// The extent the frames that see the screen whole agree on, per axis, within the union;
    /// `None` along an axis too few frames see whole.
    agreed: [Option<(f64, f64)>; 2],
}

impl ScreenExtent {
    /// The extent of `per_frame`, each frame's crossings (plane coordinates, metres).
    fn of_frames(per_frame: &[Vec<[f64; 2]>]) -> Self {
        let axis = |k: usize| -> ((f64, f64), Option<(f64, f64)>) {
            let mut pooled: Vec<f64> = per_frame.iter().flatten().map(|p| p[k]).collect();
            if pooled.is_empty() {
                return ((0.0, 0.0), None);
            }
            let union = (
                quantile(&mut pooled, EXTENT_TRIM),
                quantile(&mut pooled, 1.0 - EXTENT_TRIM),
            );
            let spans: Vec<(f64, f64)> = per_frame
                .iter()
                .filter(|f| f.len() >= MIN_FRAME_CROSSINGS)
                .map(|f| {
                    let mut v: Vec<f64> = f.iter().map(|p| p[k]).collect();
                    (
                        quantile(&mut v, EXTENT_TRIM),
                        quantile(&mut v, 1.0 - EXTENT_TRIM),
                    )
                })
                .collect();
            if spans.len() < MIN_EXTENT_FRAMES {
                return (union, None);
            }
            let mut widths: Vec<f64> = spans.iter().map(|s| s.1 - s.0).collect();
            let width = quantile(&mut widths, WHOLE_SPAN_QUANTILE);
            let mut centres: Vec<f64> = spans
                .iter()
                .filter(|s| s.1 - s.0 >= WHOLE_SPAN_SHARE * width)
                .map(|s| 0.5 * (s.0 + s.1))
                .collect();
            if (centres.len() as f64) < MIN_WHOLE_FRAMES_SHARE * spans.len() as f64 {
                return (union, None);
            }
            let spread = quantile(&mut centres, 0.9) - quantile(&mut centres, 0.1);
            if spread > MAX_CENTRE_SPREAD_SHARE * width {
                return (union, None);
            }
            let centre = quantile(&mut centres, 0.5);
            let (lo, hi) = (
                (centre - 0.5 * width).max(union.0),
                (centre + 0.5 * width).min(union.1),
            );
            (union, (hi > lo).then_some((lo, hi)))
        };
        let ((ux, ax), (uy, ay)) = (axis(0), axis(1));
        Self {
            union: [ux, uy],
            agreed: [ax, ay],
        }
    }

    /// The screen's rectangle, `[x0, y0, x1, y1]`, where the frames agree on a narrower
    /// extent than the union along at least one axis (the union along the other).
    fn agreed(&self) -> Option<[f64; 4]> {
        let [ux, uy] = self.union;
        let narrower = |a: Option<(f64, f64)>, u: (f64, f64)| a.filter(|a| *a != u);
        if narrower(self.agreed[0], ux).is_none() && narrower(self.agreed[1], uy).is_none() {
            return None;
        }
        let (x0, x1) = self.agreed[0].unwrap_or(ux);
        let (y0, y1) = self.agreed[1].unwrap_or(uy);
        Some([x0, y0, x1, y1])
    }
}

impl ScreenSlab {
    /// Whether `ray` meets the screen itself: it crosses the surface inside
    /// [`ScreenSlab::screen_rect`]. Through the margin a ray sees the wall behind, which the slab
    /// cannot hold, so only these rays are trained on and scored.
    pub fn meets_screen(&self, ray: &SlabRay, margin_m: f64) -> bool {
        let [x0, y0, x1, y1] = self.screen_rect(margin_m);
        ray.surface_crossing()
            .is_some_and(|(cx, cy)| cx >= x0 && cx <= x1 && cy >= y0 && cy <= y1)
    }

    /// The ray of pixel index `pixel` (`v * width + u`) from `pose`, in the slab's frame, if it
    /// crosses the box.
    pub fn pixel_ray_local(&self, spec: &SensorSpec, pose: &Pose, pixel: usize) -> Option<SlabRay> {
        let w = spec.width as usize;
        let (o, d) = pixel_ray(spec, pose, (pixel % w) as f64, (pixel / w) as f64);
        let (origin, dir) = (self.to_local(&o), self.dir_to_local(&d));
        let (t_near, t_far) = self.intersect_local(&origin, &dir)?;
        Some(SlabRay {
            origin,
            dir,
            t_near,
            t_far,
        })
    }

    /// Finds the screen in the frames (outline in amplitude, plane in depth) and builds the
    /// slab around it. `poses` are the frames' sensor poses.
    ///
    /// The plane's orientation comes from the depth. Its distance comes from the outline
    /// when at least six frames show it whole ([`crate::outline_depth`]): a panel
    /// translucent all over returns the wall behind it too, and its depth reads centimetres
    /// behind it (on the opaque phone panels the two agree to about 2 mm, the outline
    /// nearer the truth). The rows run along the outline's edges.
    pub fn estimate(
        spec: &SensorSpec,
        frames: &[PhaseFrame],
        poses: &[Pose],
        config: &SlabConfig,
    ) -> Result<Self> {
        Self::estimate_with_outline_poses(spec, frames, poses, poses, config)
    }

    /// [`ScreenSlab::estimate`] with the outline seen from `outline_poses` (the poses as
    /// tracked, where `poses` have been turned to meet the outline: the outline cannot
    /// place the plane from poses fitted to it).
    pub fn estimate_with_outline_poses(
        spec: &SensorSpec,
        frames: &[PhaseFrame],
        poses: &[Pose],
        outline_poses: &[Pose],
        config: &SlabConfig,
    ) -> Result<Self> {
        let mean_forward = poses
            .iter()
            .map(Pose::forward)
            .sum::<Vector3<f64>>()
            .normalize();
        let mut hint = ScreenHint::resolve(config.prompt.as_ref(), spec, frames, poses)?;
        // One frame's pixels place a corner prompt only roughly: the corners are placed
        // again on the plane fitted to every frame, and the masks drawn again from them.
        let rounds = if matches!(hint, ScreenHint::Quad(_)) {
            3
        } else {
            1
        };
        let mut fit = None;
        for round in 0..rounds {
            let points = screen_points(spec, frames, poses, &hint, config)?;
            let found = fit_plane(&points, mean_forward)
                .ok_or_else(|| FieldError::Data("no plane fits the screen's pixels".into()))?;
            if round + 1 < rounds {
                hint = hint.on_plane(
                    config.prompt.as_ref(),
                    spec,
                    poses,
                    &found.origin,
                    &found.normal,
                )?;
            }
            fit = Some(found);
        }
        let Some(PlaneFit {
            origin,
            normal,
            kept,
            scale,
        }) = fit
        else {
            return Err(FieldError::Data("no plane fits the screen's pixels".into()));
        };
        let mut normal = normal;
        // The normal points away from the sensors.
        let mean_eye =
            poses.iter().map(Pose::position).sum::<Vector3<f64>>() / poses.len().max(1) as f64;
        if (mean_eye - origin).dot(&normal) > 0.0 {
            normal = -normal;
        }
        let mean_x = poses
            .iter()
            .map(|p| p.isometry().rotation * Vector3::x())
            .sum::<Vector3<f64>>();
        let mut x = mean_x - normal * mean_x.dot(&normal);
        if x.norm() < 1e-6 {
            x = normal.cross(&Vector3::y());
        }
        let x = x.normalize();
        let y = normal.cross(&x);
        let mut origin = origin;
        if let Some(offset_m) = outline_offset(
            spec,
            frames,
            outline_poses,
            &hint,
            config,
            &PlaneAxes {
                origin,
                x,
                y,
                normal,
            },
        ) {
            origin += normal * offset_m;
        }
        // The sensors' mean x axis sets the screen's rows only roughly (a hand rolls the
        // sensor a little, and a sweep seen from below and one side rolls it more): the rows
        // are turned about the normal to the angle at which the screen's pixels fill their
        // bounding box best, its edges.
        let crossings: Vec<[f64; 2]> = kept
            .iter()
            .step_by((kept.len() / 20_000).max(1))
            .map(|q| {
                let s0 = (origin - q.origin).dot(&normal) / q.ray.dot(&normal);
                let p = q.origin + q.ray * s0 - origin;
                [p.dot(&x), p.dot(&y)]
            })
            .collect();
        let turn = edge_aligned_turn(&crossings);
        let (x, y) = (
            x * turn.cos() + y * turn.sin(),
            y * turn.cos() - x * turn.sin(),
        );
        let rot = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, normal]));
        let iso = Isometry3::from_parts(
            Translation3::from(origin),
            UnitQuaternion::from_rotation_matrix(&rot),
        );
        // Where each ray crosses the plane (exact, unlike the noisy measured point).
        let per_frame = crossings_per_frame(&kept, |q| {
            let s0 = (origin - q.origin).dot(&normal) / q.ray.dot(&normal);
            let l = iso
                .inverse_transform_point(&Point3::from(q.origin + q.ray * s0))
                .coords;
            [l.x, l.y]
        });
        let extent = ScreenExtent::of_frames(&per_frame);
        let [(x0, x1), (y0, y1)] = extent.union;
        // An operator's corners draw every frame's mask from one quad on the plane, so the
        // frames' spans are that quad less each frame's erosion, not evidence of their own:
        // the quad (the union) is the screen.
        let screen = if matches!(hint, ScreenHint::Quad(_)) {
            None
        } else {
            extent.agreed()
        };
        let total_w: f64 = kept.iter().map(|q| q.weight).sum();
        let mean_w = total_w / kept.len() as f64;
        Ok(Self {
            local_to_world: Pose::from_isometry(&iso),
            min: [x0 - config.margin_m, y0 - config.margin_m, -config.front_m],
            max: [x1 + config.margin_m, y1 + config.margin_m, config.back_m],
            plane_scatter_m: scale / mean_w.sqrt(),
            screen_pixels: kept.len(),
            screen,
        })
    }

    /// The screen's rectangle on the plane, `[x0, y0, x1, y1]` local metres: where the frames
    /// that see the screen whole agree on it ([`ScreenSlab::screen`]), else the box less
    /// `margin_m` on each side.
    pub fn screen_rect(&self, margin_m: f64) -> [f64; 4] {
        self.screen.unwrap_or([
            self.min[0] + margin_m,
            self.min[1] + margin_m,
            self.max[0] - margin_m,
            self.max[1] - margin_m,
        ])
    }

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
            plane_scatter_m: 0.0,
            screen_pixels: 0,
            screen: None,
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

    /// A frame's screen crossings: a regular grid over `[x0, x1] x [y0, y1]`, 4 mm apart.
    fn crossings(x0: f64, x1: f64, y0: f64, y1: f64) -> Vec<[f64; 2]> {
        let (nx, ny) = (((x1 - x0) / 0.004) as usize, ((y1 - y0) / 0.004) as usize);
        (0..=nx)
            .flat_map(|i| {
                (0..=ny).map(move |j| {
                    [
                        x0 + (x1 - x0) * i as f64 / nx as f64,
                        y0 + (y1 - y0) * j as f64 / ny as f64,
                    ]
                })
            })
            .collect()
    }

    #[test]
    fn frames_seeing_the_screen_whole_place_it_where_they_agree_not_where_a_few_stray() {
        // A 180 x 150 mm screen; 6 of 30 frames see it 8 mm to the left (their poses off).
        let frames: Vec<Vec<[f64; 2]>> = (0..30)
            .map(|k| {
                let dx = if k < 6 {
                    -0.008
                } else {
                    0.0005 * (k % 3) as f64
                };
                crossings(-0.09 + dx, 0.09 + dx, -0.075, 0.075)
            })
            .collect();
        let e = ScreenExtent::of_frames(&frames);
        // The union takes in the stray frames.
        assert!((e.union[0].0 + 0.098).abs() < 1e-3, "{:?}", e.union);
        let [x0, y0, x1, y1] = e.agreed().expect("most frames agree");
        assert!(
            (x0 + 0.09).abs() < 1.5e-3 && (x1 - 0.09).abs() < 1.5e-3,
            "{x0} {x1}"
        );
        // Along y every frame agrees with the union.
        assert!((y0 - e.union[1].0).abs() < 1e-12 && (y1 - e.union[1].1).abs() < 1e-12);
    }

    #[test]
    fn frames_that_each_see_a_part_of_the_screen_leave_it_the_union() {
        // A 1.4 m screen seen 0.5 m at a time, the views sliding across it: every span is
        // alike, but their centres spread over most of the screen.
        let frames: Vec<Vec<[f64; 2]>> = (0..20)
            .map(|k| {
                let x0 = -0.7 + 0.9 * k as f64 / 19.0;
                crossings(x0, x0 + 0.5, -0.1, 0.1)
            })
            .collect();
        let e = ScreenExtent::of_frames(&frames);
        assert_eq!(e.agreed[0], None);
        // The union (less its trimmed stray crossings, here the ends few frames reach).
        assert!(
            (e.union[0].0 + 0.7).abs() < 0.03 && (e.union[0].1 - 0.7).abs() < 0.03,
            "{:?}",
            e.union
        );
        // Frames that see only parts of it at different widths: too few see it whole.
        let parts: Vec<Vec<[f64; 2]>> = (0..20)
            .map(|k| crossings(-0.7, -0.7 + 0.07 * (k + 1) as f64, -0.1, 0.1))
            .collect();
        let e = ScreenExtent::of_frames(&parts);
        assert_eq!(e.agreed[0], None);
        // Too few frames to tell.
        let e = ScreenExtent::of_frames(&frames[..4]);
        assert_eq!(e.agreed(), None);
    }

    #[test]
    fn frames_from_one_sensor_position_stay_apart() {
        // Three frames from a sensor at rest, then one from elsewhere: four frames' crossings,
        // the first three apart although their origins are alike.
        let point = |frame: usize, origin: Vector3<f64>, x: f64| ScreenPoint {
            frame,
            origin,
            ray: Vector3::new(x, 0.0, 1.0).normalize(),
            distance: 0.6,
            weight: 1.0,
            capped: 1.0,
        };
        let rest = Vector3::new(0.0, 0.0, -0.6);
        let moved = Vector3::new(0.1, 0.0, -0.6);
        let points: Vec<ScreenPoint> = (0..3)
            .flat_map(|k| [point(k, rest, -0.1), point(k, rest, 0.1)])
            .chain([point(3, moved, 0.0)])
            .collect();
        let per_frame = crossings_per_frame(&points, |q| [q.ray.x, q.origin.x]);
        assert_eq!(per_frame.len(), 4, "{per_frame:?}");
        for frame in &per_frame[..3] {
            assert_eq!(frame.len(), 2);
            assert!((frame[0][0] - points[0].ray.x).abs() < 1e-12);
            assert!((frame[1][0] - points[1].ray.x).abs() < 1e-12);
        }
        assert_eq!(per_frame[3], vec![[0.0, 0.1]]);
    }

    #[test]
    fn a_slab_keeps_its_screen_through_serde_and_reads_older_ones_without_it() {
        let mut s = slab();
        let unset = s.screen_rect(0.01);
        for (a, b) in unset.iter().zip([-0.09, -0.04, 0.09, 0.04]) {
            assert!((a - b).abs() < 1e-12, "{unset:?}");
        }
        s.screen = Some([-0.08, -0.04, 0.085, 0.04]);
        assert_eq!(s.screen_rect(0.01), [-0.08, -0.04, 0.085, 0.04]);
        let json = serde_json::to_string(&s).expect("serialises");
        let back: ScreenSlab = serde_json::from_str(&json).expect("reads back");
        assert_eq!(back, s);
        let older = json.replace(r#","screen":[-0.08,-0.04,0.085,0.04]"#, "");
        assert_ne!(older, json);
        let back: ScreenSlab = serde_json::from_str(&older).expect("reads an older slab");
        assert_eq!(back.screen, None);
    }
}
