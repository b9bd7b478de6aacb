//! Poses from the data alone, for bundles that carry none (paper, end of section 4.4: the
//! poses are initialised from the data and then refined with the field).
//!
//! In each frame the screen fixes the sensor's pose relative to it:
//! - its plane, fitted to the depth of its pixels in the camera's frame, gives the normal
//!   and the distance (three degrees of freedom);
//! - its outline, the dark region with its holes filled, met with that plane and enclosed
//!   in the rectangle of least area, gives the centre and the in-plane turn (the other three).
//!
//! The world frame is then the screen's own: origin at the outline's centre, x along the
//! rectangle's side nearest the image's x axis, z along the normal away from the sensor,
//! y = z x x.
//!
//! One frame fixes the plane's tilt only roughly: a dark panel returns little light, its
//! pixels' depths scatter by 10-40 cm, and a plane over some 70 x 35 pixels is then tilted
//! by 4 to 25 degrees (measured on simulated phones). Posed from that plane alone, the
//! screen's corners land up to 8 pixels from where the frame shows them. The outline is
//! sharper: a line is fitted to each of its four sides in the image (through sub-pixel
//! points, where the amplitude crosses halfway from panel to background), and the pose is the
//! one that maps the screen's rectangle (its size the median over the frames, as one plane
//! per frame measures it) onto those four corners (the plane-to-image homography,
//! decomposed with the intrinsics). The plane's fit gives the first guess, the rectangle's
//! size and which side is which; the depths give the scale (the median ratio of the
//! plane's distance to the corners'), so that poses and depths agree on where the surface
//! is. In near weak perspective the outline leaves the tilt a few degrees off, so where the
//! wall behind the screen shows a plane, each frame takes its tilt from that plane's normal
//! instead, and its range from the plane's distance ([`crate::background_tilt`]). Its turn
//! in the plane is then read from the outline's four sides one by one, the middle two of
//! their readings deciding: the highlight can move one side (on Fold4's near-square panel,
//! for a run of frames), and the homography answers to all four corners. The
//! sensor's positions and rotations are then smoothed over time (a robust local quadratic
//! over 15% of the scan's frames on either side: a hand-held sweep moves smoothly, the
//! outline's errors do not), and each frame is turned to see the screen's centre where its
//! own outline shows it, its turn about that direction the smoothed one. Frames in which no
//! screen is found, or whose dark region is not the screen's size (seen head on, the
//! highlight covers the panel or cuts it short; or a few pixels short of the sweep's
//! outline; or with a side no line fits), are placed between their neighbours: on the
//! smoothed sweep at their time, turned in proportion between the placed frames around
//! them. [`crate::outline_align::align_found_poses`] then turns every frame, placed or not,
//! onto its whole screen region's centroid (or centres it by its outline's sides where
//! that region is not the whole screen), and refinement moves them from there.
//!
//! A screen off the image centre (clutter, a sensor aimed askew) is found from an operator's
//! prompt in one frame: the search starts there and follows the outline from frame to frame.

use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};
use nirf_tof::{PhaseFrame, Pose, SensorSpec};
use serde::{Deserialize, Serialize};

use crate::background_tilt::{background_plane, level_to_background, range_to_background};
use crate::error::{FieldError, Result};
use crate::outline_align::filled_screen_region;
use crate::pose_smooth::{half_window, smoothed_position};
use crate::screen_prompt::{MaskSeed, ScreenHint, ScreenPrompt};
use crate::slab::{SlabConfig, fit_plane, pixel_ray, screen_points};

/// Poses placed from the data have their positions smoothed over this share of the scan's
/// frames on either side: each frame's outline moves its position by a few millimetres, and
/// frames seen near head on, whose outline a highlight breaks, come in runs of up to ten in
/// a 120-frame sweep that a narrower window would follow.
const PLACED_SMOOTH_SHARE: f64 = 0.15;

/// A frame's dark region is the screen's outline when its rectangle is within this share of
/// the median over the frames in width and height.
const MAX_OUTLINE_SIZE_OFF: f64 = 0.15;

/// An outline's four corners in the image, pixels, in the order `-x-y, +x-y, +x+y, -x+y`
/// of the screen's axes.
pub type Quad = [[f64; 2]; 4];

/// One frame's screen as [`screen_in_camera`] finds it: its plane and rectangle, and the
/// outline's corners when a line fits each side.
pub type FoundScreen = (ScreenInCamera, Option<Quad>);

/// What the initialisation found.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct InitReport {
    /// Frames whose pose came from their own screen.
    pub placed: usize,
    /// Frames placed between their neighbours (no outline, or no plane, found in them, or a
    /// region of another size than the screen's).
    pub borrowed: usize,
    /// Of those, the frames whose dark region was of another size than the screen's, or
    /// narrower or lower in the image than the sweep around it, or whose outline's sides
    /// did not fit lines where other frames' did.
    #[serde(default)]
    pub partial: usize,
    /// The frames placed between their neighbours, by index.
    #[serde(default)]
    pub borrowed_frames: Vec<usize>,
    /// Frames then turned onto their whole screen region's centroid
    /// ([`crate::outline_align::align_found_poses`]).
    #[serde(default)]
    pub aligned: usize,
    /// Frames whose region was not the whole screen, then centred by their outline's sides
    /// instead.
    #[serde(default)]
    pub by_sides: usize,
    /// Median width and height of the outline's rectangle over the frames that showed one,
    /// metres.
    pub median_size_m: [f64; 2],
    /// Placed frames whose tilt was taken from the wall behind the screen
    /// ([`crate::background_tilt`]).
    #[serde(default)]
    pub levelled: usize,
    /// The median angle those frames' outlines were turned by to meet it, degrees.
    #[serde(default)]
    pub median_levelling_deg: f64,
    /// Frames whose range to the screen was taken from the wall behind it.
    #[serde(default)]
    pub ranged: usize,
}

/// The screen in one frame, in the camera's frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScreenInCamera {
    /// The outline's centre on the plane, camera metres.
    pub centre: Vector3<f64>,
    /// The screen's axes in the camera's frame: x, y (in the plane) and the normal z, away
    /// from the sensor; the columns of a rotation.
    pub axes: Matrix3<f64>,
    /// The rectangle's extent along x and y, metres.
    pub size: [f64; 2],
}

impl ScreenInCamera {
    /// The sensor's pose in the screen's frame.
    pub fn sensor_pose(&self) -> Pose {
        // p_screen = A^T (p_camera - c): the camera's rotation into the screen's frame is A^T
        // and its centre lands at -A^T c.
        let rot = Rotation3::from_matrix_unchecked(self.axes.transpose());
        let position = -(self.axes.transpose() * self.centre);
        let mut iso = nalgebra::Isometry3::identity();
        iso.rotation = UnitQuaternion::from_rotation_matrix(&rot);
        iso.translation.vector = position;
        Pose::from_isometry(&iso)
    }
}

/// The screen in `frame`, seen from a sensor at the origin looking along +z, as its plane
/// and outline's rectangle give it, and the outline's four corners in the image (in the
/// order `-x-y, +x-y, +x+y, -x+y` of the screen's axes) when a line fits each side: `None`
/// when no outline or no plane is found.
pub fn screen_in_camera(
    spec: &SensorSpec,
    frame: &PhaseFrame,
    config: &SlabConfig,
) -> Option<FoundScreen> {
    screen_in_camera_around(spec, frame, None, config)
}

/// [`screen_in_camera`] with the screen sought as the dark region around `seed` (a pixel on
/// the panel, `[u, v]`) instead of the image centre; `None` seeks it at the centre.
pub fn screen_in_camera_around(
    spec: &SensorSpec,
    frame: &PhaseFrame,
    seed: Option<[f64; 2]>,
    config: &SlabConfig,
) -> Option<FoundScreen> {
    let at_origin = Pose::at([0.0; 3]);
    // From the origin, a world point one metre along the seed's ray projects back onto it.
    let (hint, mask_seed) = match seed {
        None => (ScreenHint::Centre, MaskSeed::Centre),
        Some([u, v]) => {
            let (o, d) = pixel_ray(spec, &at_origin, u, v);
            (ScreenHint::Point(o + d), MaskSeed::Pixel([u, v]))
        }
    };
    let points = screen_points(
        spec,
        std::slice::from_ref(frame),
        std::slice::from_ref(&at_origin),
        &hint,
        config,
    )
    .ok()?;
    let plane = fit_plane(&points, Vector3::z())?;
    let mut normal = plane.normal.normalize();
    if normal.dot(&plane.origin) < 0.0 {
        normal = -normal;
    }
    let region = filled_screen_region(spec, frame, mask_seed, config);
    let w = spec.width as usize;
    // The image's x axis on the plane gives the in-plane basis the rectangle is found in.
    let ex = {
        let x = Vector3::x() - normal * normal.x;
        if x.norm() < 1e-6 {
            return None;
        }
        x.normalize()
    };
    let ey = normal.cross(&ex);
    let mut flat = Vec::new();
    for (i, _) in region.iter().enumerate().filter(|(_, r)| **r) {
        let (u, v) = ((i % w) as f64, (i / w) as f64);
        // A region pixel stands for the square it covers: its four corners, so that the
        // rectangle reaches the outline rather than the outermost pixel centres.
        for (du, dv) in [(-0.5, -0.5), (0.5, -0.5), (0.5, 0.5), (-0.5, 0.5)] {
            let (_, d) = pixel_ray(spec, &at_origin, u + du, v + dv);
            let along = d.dot(&normal);
            if along <= 1e-6 {
                continue;
            }
            let p = d * (plane.origin.dot(&normal) / along) - plane.origin;
            flat.push([p.dot(&ex), p.dot(&ey)]);
        }
    }
    if flat.len() < 4 * 50 {
        return None;
    }
    let hull = convex_hull(flat);
    let rect = min_area_rectangle(&hull)?;
    // The rectangle's side nearest the image's x axis is the screen's x, pointing along it.
    let (c, s) = (rect.angle.cos(), rect.angle.sin());
    let (mut ax, mut size) = ([c, s], rect.size);
    if s.abs() > c.abs() {
        ax = [-s, c];
        size = [rect.size[1], rect.size[0]];
    }
    if ax[0] < 0.0 {
        ax = [-ax[0], -ax[1]];
    }
    let x = (ex * ax[0] + ey * ax[1]).normalize();
    let y = normal.cross(&x);
    let centre = plane.origin + ex * rect.centre[0] + ey * rect.centre[1];
    let screen = ScreenInCamera {
        centre,
        axes: Matrix3::from_columns(&[x, y, normal]),
        size,
    };
    let mut guess = [[0.0; 2]; 4];
    for (k, (sx, sy)) in [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)]
        .into_iter()
        .enumerate()
    {
        let p = centre + x * (sx * size[0] / 2.0) + y * (sy * size[1] / 2.0);
        let (u, v) = spec.intrinsics.project([p.x, p.y, p.z])?;
        guess[k] = [u, v];
    }
    let quad = fit_quad(&region, &frame.amplitude, w, spec.height as usize, guess);
    Some((screen, quad))
}

/// The outline's corners: a line fitted to each side of `region`'s boundary (the midpoints
/// between its pixels and their outside 4-neighbours), each boundary point given to the
/// side of `guess` it lies nearest, those near a corner left out; two rounds, the second
/// against the first's quadrilateral, dropping points over a pixel and a half from their
/// line. `None` when a side has too few points or two sides do not meet.
fn fit_quad(
    region: &[bool],
    amplitude: &[f32],
    w: usize,
    h: usize,
    guess: [[f64; 2]; 4],
) -> Option<[[f64; 2]; 4]> {
    let mut inside: Vec<f32> = region
        .iter()
        .zip(amplitude)
        .filter(|(r, _)| **r)
        .map(|(_, a)| *a)
        .collect();
    if inside.is_empty() {
        return None;
    }
    inside.sort_by(f32::total_cmp);
    let panel = f64::from(inside[inside.len() / 2]);
    let edge = outline_points(region, amplitude, w, h, panel);
    let distance = |p: [f64; 2], a: [f64; 2], b: [f64; 2]| {
        let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
        let len = dx.hypot(dy).max(1e-9);
        let t = ((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / (len * len);
        let t = t.clamp(0.0, 1.0);
        (p[0] - a[0] - t * dx).hypot(p[1] - a[1] - t * dy)
    };
    let mut quad = guess;
    for round in 0..2 {
        let mut lines = Vec::with_capacity(4);
        for side in 0..4 {
            let (a, b) = (quad[side], quad[(side + 1) % 4]);
            let points: Vec<[f64; 2]> = edge
                .iter()
                .copied()
                .filter(|&p| {
                    let d = distance(p, a, b);
                    let nearest =
                        (0..4).all(|o| o == side || distance(p, quad[o], quad[(o + 1) % 4]) > d);
                    let near_corner = quad.iter().any(|c| (p[0] - c[0]).hypot(p[1] - c[1]) < 3.0);
                    nearest && !near_corner && (round == 0 || d < 1.5)
                })
                .collect();
            if points.len() < 8 {
                return None;
            }
            lines.push(fit_line(&points)?);
        }
        let mut next = [[0.0; 2]; 4];
        for k in 0..4 {
            // Corner k joins the side before it (k - 1) and the side from it (k).
            next[k] = intersect(lines[(k + 3) % 4], lines[k])?;
        }
        quad = next;
    }
    Some(quad)
}

/// The sub-pixel points of `region`'s boundary: for each region pixel and each of its
/// 4-neighbours outside it, where the amplitude, read along the step from the last region
/// pixel through the next two, crosses halfway from `panel` (the region's level) to the
/// background's two pixels out (the first one out mixes panel and wall); the midpoint of the
/// step where the background two pixels out is not brighter than `panel`.
pub(crate) fn outline_points(
    region: &[bool],
    amplitude: &[f32],
    w: usize,
    h: usize,
    panel: f64,
) -> Vec<[f64; 2]> {
    let at = |u: i64, v: i64| -> Option<f64> {
        (u >= 0 && v >= 0 && u < w as i64 && v < h as i64)
            .then(|| f64::from(amplitude[v as usize * w + u as usize]))
    };
    let mut edge = Vec::new();
    for (i, _) in region.iter().enumerate().filter(|(_, r)| **r) {
        let (u, v) = ((i % w) as i64, (i / w) as i64);
        for (du, dv) in [(-1i64, 0i64), (1, 0), (0, -1), (0, 1)] {
            let (nu, nv) = (u + du, v + dv);
            let outside = nu < 0
                || nv < 0
                || nu >= w as i64
                || nv >= h as i64
                || !region[nv as usize * w + nu as usize];
            if !outside {
                continue;
            }
            // Sub-pixel: where the amplitude, read along the step from the last panel
            // pixel through the next two, crosses halfway from the panel's level to the
            // background's two pixels out (the first one out mixes panel and wall).
            let crossing = match (at(u, v), at(nu, nv), at(nu + du, nv + dv)) {
                (Some(a0), Some(a1), Some(a2)) if a2 > panel => {
                    let mid = 0.5 * (panel + a2);
                    if a1 >= mid {
                        ((mid - a0) / (a1 - a0).max(1e-9)).clamp(0.0, 1.0)
                    } else {
                        1.0 + ((mid - a1) / (a2 - a1).max(1e-9)).clamp(0.0, 1.0)
                    }
                }
                _ => 0.5,
            };
            edge.push([
                u as f64 + crossing * du as f64,
                v as f64 + crossing * dv as f64,
            ]);
        }
    }
    edge
}

/// A line through `points` (total least squares): a point on it and its unit direction.
fn fit_line(points: &[[f64; 2]]) -> Option<([f64; 2], [f64; 2])> {
    let n = points.len() as f64;
    let mx = points.iter().map(|p| p[0]).sum::<f64>() / n;
    let my = points.iter().map(|p| p[1]).sum::<f64>() / n;
    let (mut sxx, mut sxy, mut syy) = (0.0, 0.0, 0.0);
    for p in points {
        let (dx, dy) = (p[0] - mx, p[1] - my);
        sxx += dx * dx;
        sxy += dx * dy;
        syy += dy * dy;
    }
    let angle = 0.5 * (2.0 * sxy).atan2(sxx - syy);
    let dir = [angle.cos(), angle.sin()];
    (sxx + syy > 1e-9).then_some(([mx, my], dir))
}

/// Where two lines (point, direction) meet; `None` when nearly parallel.
fn intersect(a: ([f64; 2], [f64; 2]), b: ([f64; 2], [f64; 2])) -> Option<[f64; 2]> {
    let ((p, d), (q, e)) = (a, b);
    let det = d[0] * (-e[1]) - d[1] * (-e[0]);
    if det.abs() < 1e-6 {
        return None;
    }
    let (rx, ry) = (q[0] - p[0], q[1] - p[1]);
    let t = (rx * (-e[1]) - ry * (-e[0])) / det;
    Some([p[0] + t * d[0], p[1] + t * d[1]])
}

/// The screen of `size` (metres) whose corners `-x-y, +x-y, +x+y, -x+y` the sensor sees at
/// `corners` (pixels): the homography from the screen's plane to the image, decomposed with
/// the intrinsics. `None` when it is degenerate or puts the screen behind the sensor.
pub fn screen_from_corners(
    spec: &SensorSpec,
    corners: &[[f64; 2]; 4],
    size: [f64; 2],
) -> Option<ScreenInCamera> {
    let (hw, hh) = (size[0] / 2.0, size[1] / 2.0);
    let plane = [[-hw, -hh], [hw, -hh], [hw, hh], [-hw, hh]];
    // Normalised image coordinates, so that the homography is K^-1 H directly.
    let seen: Vec<[f64; 2]> = corners
        .iter()
        .map(|c| {
            let r = spec.intrinsics.ray_camera(c[0], c[1]);
            [r[0], r[1]]
        })
        .collect();
    // h33 = 1; eight equations in the other eight entries.
    let mut a = nalgebra::SMatrix::<f64, 8, 8>::zeros();
    let mut b = nalgebra::SVector::<f64, 8>::zeros();
    for k in 0..4 {
        let ([x, y], [u, v]) = (plane[k], seen[k]);
        a.set_row(
            2 * k,
            &nalgebra::SMatrix::<f64, 1, 8>::from_row_slice(&[
                x,
                y,
                1.0,
                0.0,
                0.0,
                0.0,
                -u * x,
                -u * y,
            ]),
        );
        a.set_row(
            2 * k + 1,
            &nalgebra::SMatrix::<f64, 1, 8>::from_row_slice(&[
                0.0,
                0.0,
                0.0,
                x,
                y,
                1.0,
                -v * x,
                -v * y,
            ]),
        );
        b[2 * k] = u;
        b[2 * k + 1] = v;
    }
    let hvec = a.lu().solve(&b)?;
    let m = Matrix3::new(
        hvec[0], hvec[1], hvec[2], hvec[3], hvec[4], hvec[5], hvec[6], hvec[7], 1.0,
    );
    let (c1, c2, c3) = (
        m.column(0).into_owned(),
        m.column(1).into_owned(),
        m.column(2).into_owned(),
    );
    let mut scale = 2.0 / (c1.norm() + c2.norm());
    if !scale.is_finite() {
        return None;
    }
    if c3.z * scale < 0.0 {
        scale = -scale;
    }
    let (r1, r2, t) = (c1 * scale, c2 * scale, c3 * scale);
    let approx = Matrix3::from_columns(&[r1, r2, r1.cross(&r2)]);
    let svd = approx.svd(true, true);
    let r = svd.u? * svd.v_t?;
    if r.determinant() < 0.0 {
        return None;
    }
    // The normal (the third axis) points away from the sensor.
    if r.column(2).dot(&t) < 0.0 {
        return None;
    }
    Some(ScreenInCamera {
        centre: t,
        axes: r,
        size,
    })
}

/// Each frame's screen when an operator's prompt says where it is: the prompt's frame is
/// searched around the prompt's pixel (a point, or the corners' centroid: the outline must
/// still come from the data, since the pose is read from it), and the search then walks out
/// from that frame both ways, each frame searched around the centre of the outline its
/// neighbour towards the prompt's frame showed (a sweep moves the screen a few pixels a
/// frame). A frame without an outline passes its seed on unchanged. An error when the
/// prompt's frame is not in the scan.
fn screens_followed_from(
    prompt: &ScreenPrompt,
    spec: &SensorSpec,
    frames: &[PhaseFrame],
    config: &SlabConfig,
) -> Result<Vec<Option<FoundScreen>>> {
    let k = prompt.frame();
    if k >= frames.len() {
        return Err(FieldError::Data(format!(
            "screen prompt: frame {k} is out of range: the scan has {} frames",
            frames.len()
        )));
    }
    let start = match prompt {
        ScreenPrompt::Point { pixel, .. } => *pixel,
        ScreenPrompt::Corners { corners, .. } => [
            corners.iter().map(|c| c[0]).sum::<f64>() / 4.0,
            corners.iter().map(|c| c[1]).sum::<f64>() / 4.0,
        ],
    };
    let mut found = vec![None; frames.len()];
    let mut search = |j: usize, seed: [f64; 2]| -> [f64; 2] {
        let screen = screen_in_camera_around(spec, &frames[j], Some(seed), config);
        let next = screen
            .as_ref()
            .and_then(|(s, _)| {
                spec.intrinsics
                    .project([s.centre.x, s.centre.y, s.centre.z])
            })
            .map_or(seed, |(u, v)| [u, v]);
        found[j] = screen;
        next
    };
    let at_prompt = search(k, start);
    let mut seed = at_prompt;
    for j in k + 1..frames.len() {
        seed = search(j, seed);
    }
    let mut seed = at_prompt;
    for j in (0..k).rev() {
        seed = search(j, seed);
    }
    Ok(found)
}

/// Every frame's pose in the screen's frame, from the screen found in it; frames without one
/// are placed between their neighbours ([`between_placed`]). The screen is the dark region
/// at each image's centre, or, with `config.prompt`, the one the prompt points at, followed
/// from its frame to the others ([`screens_followed_from`]). An error when no frame shows the
/// screen, or when the prompt's frame is not in the scan.
pub fn initial_poses(
    spec: &SensorSpec,
    frames: &[PhaseFrame],
    config: &SlabConfig,
) -> Result<(Vec<Pose>, InitReport)> {
    let mut found: Vec<Option<FoundScreen>> = match &config.prompt {
        None => frames
            .iter()
            .map(|f| screen_in_camera(spec, f, config))
            .collect(),
        Some(prompt) => screens_followed_from(prompt, spec, frames, config)?,
    };
    if found.iter().all(Option::is_none) {
        let sought = match &config.prompt {
            None => "a dark region at the image centre".to_string(),
            Some(p) => format!(
                "a dark region around the prompt's pixel in frame {}, followed from frame to frame",
                p.frame()
            ),
        };
        return Err(FieldError::Data(format!(
            "no poses in the bundle, and none of its {} frames shows a screen outline to \
             place the sensor by ({sought}, inside the image, against a brighter background)",
            frames.len()
        )));
    }
    let median = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let sizes: Vec<[f64; 2]> = found.iter().flatten().map(|s| s.0.size).collect();
    let size = [
        median(sizes.iter().map(|s| s[0]).collect()),
        median(sizes.iter().map(|s| s[1]).collect()),
    ];
    // A region much smaller or larger than the screen is not its outline (a highlight has cut
    // the dark panel in two, or the wall joins it): that frame is placed between its
    // neighbours instead.
    let mut partial = 0;
    for f in &mut found {
        let off = f.as_ref().is_some_and(|(s, _)| {
            (0..2).any(|i| (s.size[i] / size[i] - 1.0).abs() > MAX_OUTLINE_SIZE_OFF)
        });
        if off {
            *f = None;
            partial += 1;
        }
    }
    // Where the outlines' sides fit lines, a frame whose sides do not (seen head on, the
    // highlight breaks one) would be placed by its region's rectangle, which a highlight
    // across its end moves: on a 120-frame AXON20 sweep the two such frames were placed
    // 2.8 and 4.2 pixels off. It is placed between its neighbours too, as is one whose
    // outline falls short of the sweep's ([`short_of_the_sweep`]).
    let window = half_window(PLACED_SMOOTH_SHARE, frames.len());
    let short = short_of_the_sweep(&found, window);
    let outlines = found.iter().flatten().any(|(_, quad)| quad.is_some());
    for (f, short) in found.iter_mut().zip(short) {
        let sideless = outlines && f.as_ref().is_some_and(|(_, quad)| quad.is_none());
        if short || sideless {
            *f = None;
            partial += 1;
        }
    }
    let placed: Vec<usize> = (0..frames.len()).filter(|&k| found[k].is_some()).collect();
    // Each placed frame's screen: the one mapping the rectangle of that size onto its
    // outline's corners, else (no outline's sides fitted) its plane's.
    let from_outline: Vec<Option<ScreenInCamera>> = found
        .iter()
        .map(|f| {
            let (_, quad) = f.as_ref()?;
            screen_from_corners(spec, quad.as_ref()?, size)
        })
        .collect();
    let outlined: Vec<bool> = from_outline.iter().map(Option::is_some).collect();
    let mut own: Vec<Option<ScreenInCamera>> = found
        .iter()
        .zip(from_outline)
        .map(|(f, o)| o.or_else(|| f.map(|(plane, _)| plane)))
        .collect();
    // The outline found is a little inside the dark panel's edge (its mixed pixels drop
    // out), so the corners put the screen a few percent too far. One frame's depth gives
    // its distance well, if not its tilt: the median ratio of the plane's distance to the
    // corners' sets the scale, so that the depths and the poses agree on where the
    // screen's surface is (the slab is fitted to the depths).
    let mut ratios: Vec<f64> = found
        .iter()
        .zip(&own)
        .filter_map(|(f, o)| Some(f.as_ref()?.0.centre.norm() / o.as_ref()?.centre.norm()))
        .filter(|r| r.is_finite())
        .collect();
    ratios.sort_by(f64::total_cmp);
    let scale = ratios.get(ratios.len() / 2).copied().unwrap_or(1.0);
    for s in own.iter_mut().flatten() {
        s.centre *= scale;
        s.size = [s.size[0] * scale, s.size[1] * scale];
    }
    let size = [size[0] * scale, size[1] * scale];
    // The outlines' tilt is uncertain by degrees, and their range by a few percent; the
    // wall behind the screen fixes both.
    let planes: Vec<_> = own
        .iter()
        .zip(frames)
        .map(|(s, f)| background_plane(spec, f, s.as_ref()?))
        .collect();
    let walls: Vec<Option<Vector3<f64>>> = planes.iter().map(|p| p.map(|p| p.normal)).collect();
    let levelling = level_to_background(&mut own, &walls, &outlined);
    let ranged = range_to_background(&mut own, &planes);
    // The homography's turn in the plane answers to all four corners, and on a near-square
    // panel the highlight moves one side for a run of frames: the median side decides.
    for (s, f) in own.iter_mut().zip(&found) {
        if let (Some(s), Some((_, Some(quad)))) = (s.as_mut(), f) {
            turn_to_sides(spec, s, quad);
        }
    }
    let raw: Vec<(f64, Vector3<f64>)> = own
        .iter()
        .enumerate()
        .filter_map(|(k, s)| s.map(|s| (k as f64, s.sensor_pose().position())))
        .collect();
    let screens = with_smoothed_turns(&own, window);
    let own: Vec<Option<Pose>> = screens
        .iter()
        .enumerate()
        .map(|(k, s)| {
            s.map(|s| match smoothed_position(&raw, k as f64, window) {
                Some(p) => looking_at(s.centre, s.axes.column(0).into_owned(), p),
                None => s.sensor_pose(),
            })
        })
        .collect();
    let poses = (0..frames.len())
        .map(|k| own[k].unwrap_or_else(|| between_placed(&own, &screens, &raw, k, window)))
        .collect();
    let report = InitReport {
        placed: placed.len(),
        borrowed: frames.len() - placed.len(),
        median_size_m: size,
        partial,
        borrowed_frames: (0..frames.len()).filter(|&k| found[k].is_none()).collect(),
        aligned: 0,
        by_sides: 0,
        levelled: levelling.turned,
        median_levelling_deg: levelling.median_turn_rad.to_degrees(),
        ranged,
    };
    Ok((poses, report))
}

/// An outline is taken to be cut short when its width or height in the image falls short of
/// the sweep's by more than this many pixels ([`short_of_the_sweep`]).
const MAX_OUTLINE_SHORT_PX: f64 = 2.0;

/// Which frames' outlines (`found`, their corners in the image) are narrower or lower in
/// the image than the sweep around them has the screen, by more than
/// [`MAX_OUTLINE_SHORT_PX`]: the sweep's is the robust local quadratic
/// ([`smoothed_position`]) over `window` frames on either side through the other frames'
/// widths and heights (the mean of each pair of opposite sides). As the sensor comes to
/// face a streak panel, its highlight eats into one side of the dark region for a frame or
/// two before it cuts it, and an outline a few pixels short puts the screen's centre half
/// that far off: on a 120-frame AXON30 sweep the frames on either side of the run seen head
/// on were placed 3.3 and 3.6 pixels off, within the size check's 15%.
fn short_of_the_sweep(found: &[Option<FoundScreen>], window: usize) -> Vec<bool> {
    let side = |q: &Quad, i: usize| {
        let (a, b) = (q[i], q[(i + 1) % 4]);
        (b[0] - a[0]).hypot(b[1] - a[1])
    };
    let sizes: Vec<(f64, Vector3<f64>)> = found
        .iter()
        .enumerate()
        .filter_map(|(k, f)| {
            let q = f.as_ref()?.1?;
            let size = [
                0.5 * (side(&q, 0) + side(&q, 2)),
                0.5 * (side(&q, 1) + side(&q, 3)),
            ];
            Some((k as f64, Vector3::new(size[0], size[1], 0.0)))
        })
        .collect();
    let mut short = vec![false; found.len()];
    if window == 0 {
        return short;
    }
    for (t, size) in &sizes {
        let others: Vec<(f64, Vector3<f64>)> =
            sizes.iter().filter(|(u, _)| u != t).copied().collect();
        if let Some(sweep) = smoothed_position(&others, *t, window) {
            short[*t as usize] = (0..2).any(|i| sweep[i] - size[i] > MAX_OUTLINE_SHORT_PX);
        }
    }
    short
}

/// Turns `screen` about its normal onto the outline's sides (`quad`, its corners in the
/// image): each side, met with the screen's plane, says how far the screen is turned in
/// its plane, and the mean of the middle two of the four is taken, so that one side the
/// highlight has moved does not turn the screen. The homography of the four corners
/// answers to all of them: on a near-square panel (Fold4) whose highlight took one side for
/// 14 frames, it left those frames' turn 5 to 6 degrees off. The screen is left as it is
/// when a corner's ray misses its plane.
fn turn_to_sides(spec: &SensorSpec, screen: &mut ScreenInCamera, quad: &Quad) {
    let n = screen.axes.column(2).into_owned();
    let (x, y) = (
        screen.axes.column(0).into_owned(),
        screen.axes.column(1).into_owned(),
    );
    let offset = n.dot(&screen.centre);
    let on_plane = |c: &[f64; 2]| {
        let r = spec.intrinsics.ray_camera(c[0], c[1]);
        let r = Vector3::new(r[0], r[1], r[2]);
        let along = r.dot(&n);
        (along > 1e-6).then(|| r * (offset / along))
    };
    let Some(p) = quad.iter().map(on_plane).collect::<Option<Vec<_>>>() else {
        return;
    };
    // The sides run from corner to corner in the order -x-y, +x-y, +x+y, -x+y.
    let expected = [x, y, -x, -y];
    let mut turns: Vec<f64> = (0..4)
        .map(|i| {
            let d = p[(i + 1) % 4] - p[i];
            let d = d - n * d.dot(&n);
            expected[i].cross(&d).dot(&n).atan2(expected[i].dot(&d))
        })
        .collect();
    turns.sort_by(f64::total_cmp);
    let turn = 0.5 * (turns[1] + turns[2]);
    let axis = nalgebra::Unit::new_normalize(n);
    screen.axes = Rotation3::from_axis_angle(&axis, turn).matrix() * screen.axes;
}

/// `screens` with each one's turn in its plane smoothed over time: the sensor's rotation in
/// the screen's frame is smoothed over `window` frames on either side (a robust local
/// quadratic of its rotation vector from the middle frame's), and each screen's axes are
/// those the smoothed rotation sees; centres are kept. The outline's sides set each frame's
/// turn about the screen's normal a degree or two off at random (measured: 1.6 degrees rms
/// frame to frame on simulated phones on paper, 2 on wood), where a hand-held sensor turns
/// smoothly; that turn moves a pixel at the screen's edge by a pixel about its centre.
fn with_smoothed_turns(
    screens: &[Option<ScreenInCamera>],
    window: usize,
) -> Vec<Option<ScreenInCamera>> {
    let turns: Vec<(usize, UnitQuaternion<f64>)> = screens
        .iter()
        .enumerate()
        .filter_map(|(k, s)| Some((k, s.as_ref()?.sensor_pose().isometry().rotation)))
        .collect();
    let Some(&(_, reference)) = turns.get(turns.len() / 2).filter(|_| window > 0) else {
        return screens.to_vec();
    };
    let raw: Vec<(f64, Vector3<f64>)> = turns
        .iter()
        .map(|(k, q)| (*k as f64, (reference.inverse() * q).scaled_axis()))
        .collect();
    screens
        .iter()
        .enumerate()
        .map(|(k, s)| {
            let mut s = (*s)?;
            // The sweep's smoother, here over rotation vectors.
            if let Some(v) = smoothed_position(&raw, k as f64, window) {
                // The sensor's rotation into the screen's frame is the axes' transpose.
                let rotation = reference * UnitQuaternion::from_scaled_axis(v);
                s.axes = rotation.to_rotation_matrix().matrix().transpose();
            }
            Some(s)
        })
        .collect()
}

/// The pose of frame `k`, in which no screen was found (seen head on, the highlight covers
/// the panel), from the placed frames around it (`own` their poses, `screens` their screens
/// as seen, `raw` their positions as placed): its position where the sweep's robust local
/// quadratic through theirs passes at its time, and its view of the screen (where the
/// centre lies in the image, how the screen is turned) in proportion to time between the
/// last placed frame's before it and the first's after it. With placed frames on one side
/// only, or too few of them around it for the quadratic, it takes the nearest placed
/// frame's pose.
fn between_placed(
    own: &[Option<Pose>],
    screens: &[Option<ScreenInCamera>],
    raw: &[(f64, Vector3<f64>)],
    k: usize,
    window: usize,
) -> Pose {
    let before = (0..k).rev().find(|&j| own[j].is_some());
    let after = (k + 1..own.len()).find(|&j| own[j].is_some());
    let nearest = match (before, after) {
        (Some(b), Some(a)) => {
            if k - b <= a - k {
                b
            } else {
                a
            }
        }
        (Some(j), None) | (None, Some(j)) => j,
        (None, None) => return Pose::at([0.0; 3]),
    };
    let fallback = own[nearest].unwrap_or_else(|| Pose::at([0.0; 3]));
    let (Some(b), Some(a)) = (before, after) else {
        return fallback;
    };
    let (Some(sb), Some(sa), Some(position)) = (
        screens[b],
        screens[a],
        smoothed_position(raw, k as f64, window),
    ) else {
        return fallback;
    };
    let t = (k - b) as f64 / (a - b) as f64;
    let blend = |u: Vector3<f64>, v: Vector3<f64>| u.normalize() * (1.0 - t) + v.normalize() * t;
    let x = blend(
        sb.axes.column(0).into_owned(),
        sa.axes.column(0).into_owned(),
    );
    looking_at(blend(sb.centre, sa.centre), x, position)
}

/// The pose at `position` (world, the screen's frame) that sees the screen's centre along
/// the camera-frame direction `centre`, with the screen's x axis seen along `x_axis` turned
/// about that direction (TRIAD: the first pair of directions held exactly).
fn looking_at(centre: Vector3<f64>, x_axis: Vector3<f64>, position: Vector3<f64>) -> Pose {
    let triad = |primary: Vector3<f64>, secondary: Vector3<f64>| {
        let a = primary.normalize();
        let b = a.cross(&secondary);
        let b = if b.norm() < 1e-9 {
            a.cross(&Vector3::y()).normalize()
        } else {
            b.normalize()
        };
        Matrix3::from_columns(&[a, b, a.cross(&b)])
    };
    let camera = triad(centre, x_axis);
    let world = triad(-position, Vector3::x());
    let rotation = world * camera.transpose();
    let mut iso = nalgebra::Isometry3::identity();
    iso.rotation =
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(rotation));
    iso.translation.vector = position;
    Pose::from_isometry(&iso)
}

/// The convex hull of `points`, counter-clockwise (Andrew's monotone chain).
pub(crate) fn convex_hull(mut points: Vec<[f64; 2]>) -> Vec<[f64; 2]> {
    points.sort_by(|a, b| a[0].total_cmp(&b[0]).then(a[1].total_cmp(&b[1])));
    points.dedup();
    if points.len() < 3 {
        return points;
    }
    let cross = |o: [f64; 2], a: [f64; 2], b: [f64; 2]| {
        (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
    };
    let mut hull: Vec<[f64; 2]> = Vec::with_capacity(points.len() * 2);
    for pass in 0..2 {
        let start = hull.len();
        let iter: Box<dyn Iterator<Item = &[f64; 2]>> = if pass == 0 {
            Box::new(points.iter())
        } else {
            Box::new(points.iter().rev())
        };
        for &p in iter {
            while hull.len() >= start + 2
                && cross(hull[hull.len() - 2], hull[hull.len() - 1], p) <= 0.0
            {
                hull.pop();
            }
            hull.push(p);
        }
        hull.pop();
    }
    hull
}

/// A rectangle in the plane: centre, the direction of its first side (radians) and its
/// side lengths.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Rectangle {
    centre: [f64; 2],
    angle: f64,
    size: [f64; 2],
}

/// The rectangle of least area around a convex polygon: one of its sides lies along one of
/// the polygon's edges.
fn min_area_rectangle(hull: &[[f64; 2]]) -> Option<Rectangle> {
    if hull.len() < 3 {
        return None;
    }
    let mut best: Option<(f64, Rectangle)> = None;
    for k in 0..hull.len() {
        let (p, q) = (hull[k], hull[(k + 1) % hull.len()]);
        let (dx, dy) = (q[0] - p[0], q[1] - p[1]);
        let len = dx.hypot(dy);
        if len < 1e-12 {
            continue;
        }
        let (c, s) = (dx / len, dy / len);
        let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
        for v in hull {
            let a = v[0] * c + v[1] * s;
            let b = -v[0] * s + v[1] * c;
            lo = [lo[0].min(a), lo[1].min(b)];
            hi = [hi[0].max(a), hi[1].max(b)];
        }
        let size = [hi[0] - lo[0], hi[1] - lo[1]];
        let area = size[0] * size[1];
        if best.as_ref().is_none_or(|(a, _)| area < *a) {
            let (ma, mb) = ((lo[0] + hi[0]) / 2.0, (lo[1] + hi[1]) / 2.0);
            best = Some((
                area,
                Rectangle {
                    centre: [ma * c - mb * s, ma * s + mb * c],
                    angle: s.atan2(c),
                    size,
                },
            ));
        }
    }
    best.map(|b| b.1)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_least_rectangle_of_a_turned_rectangle_is_itself() {
        let (c, s) = (0.3f64.cos(), 0.3f64.sin());
        let corners = [[-0.04, -0.07], [0.04, -0.07], [0.04, 0.07], [-0.04, 0.07]];
        let mut points: Vec<[f64; 2]> = corners
            .iter()
            .map(|p| [0.01 + p[0] * c - p[1] * s, -0.02 + p[0] * s + p[1] * c])
            .collect();
        // Points inside do not change the hull.
        points.push([0.01, -0.02]);
        points.push([0.02, -0.01]);
        let hull = convex_hull(points);
        assert_eq!(hull.len(), 4);
        let r = min_area_rectangle(&hull).expect("a rectangle");
        assert!((r.centre[0] - 0.01).abs() < 1e-12 && (r.centre[1] + 0.02).abs() < 1e-12);
        let mut size = r.size;
        size.sort_by(f64::total_cmp);
        assert!((size[0] - 0.08).abs() < 1e-12 && (size[1] - 0.14).abs() < 1e-12);
        // The first side lies along one of the rectangle's, modulo a quarter turn.
        let turn = (r.angle - 0.3).rem_euclid(std::f64::consts::FRAC_PI_2);
        assert!(
            turn.min(std::f64::consts::FRAC_PI_2 - turn) < 1e-9,
            "{}",
            r.angle
        );
    }

    #[test]
    fn a_frame_without_a_screen_is_placed_on_the_sweep_between_its_neighbours() {
        // A sweep on an arc 0.6 m around the screen's centre, each sensor aimed a little
        // beside it; frame 5 found no screen.
        let truth: Vec<Pose> = (0..11)
            .map(|k| {
                let a = -0.5 + 0.1 * k as f64;
                let eye = nalgebra::Point3::new(0.6 * a.sin(), 0.05 + 0.01 * a, -0.6 * a.cos());
                let target = nalgebra::Point3::new(0.02 * a, -0.01, 0.0);
                let iso = nalgebra::Isometry3::face_towards(&eye, &target, &-Vector3::y());
                Pose::from_isometry(&iso)
            })
            .collect();
        let seen = |p: &Pose| ScreenInCamera {
            centre: p.world_to_camera(&Vector3::zeros()),
            axes: p
                .isometry()
                .rotation
                .inverse()
                .to_rotation_matrix()
                .into_inner(),
            size: [0.15, 0.07],
        };
        let mut own: Vec<Option<Pose>> = truth.iter().copied().map(Some).collect();
        let mut screens: Vec<Option<ScreenInCamera>> =
            truth.iter().map(|p| Some(seen(p))).collect();
        own[5] = None;
        screens[5] = None;
        let raw: Vec<(f64, Vector3<f64>)> = (0..11)
            .filter(|&k| k != 5)
            .map(|k| (k as f64, truth[k].position()))
            .collect();
        // Placed as seen, the others come back as they are.
        let again = looking_at(
            seen(&truth[4]).centre,
            seen(&truth[4]).axes.column(0).into_owned(),
            truth[4].position(),
        );
        let (dt, dr) = again.difference(&truth[4]);
        assert!(dt < 1e-12 && dr < 1e-9, "{dt} m, {dr} deg");
        let placed = between_placed(&own, &screens, &raw, 5, 3);
        let (dt, dr) = placed.difference(&truth[5]);
        assert!(
            dt < 0.001 && dr < 0.1,
            "{} mm, {dr} deg from the true pose",
            1000.0 * dt
        );
        // The nearest neighbour's pose, as frames without a screen took before, is 60 mm off.
        let (dt, _) = truth[4].difference(&truth[5]);
        assert!(dt > 0.05, "{dt}");
        // With placed frames on one side only, the nearest one's pose.
        own[10] = None;
        screens[10] = None;
        let end = between_placed(&own, &screens, &raw, 10, 3);
        assert_eq!(end, truth[9]);
    }

    #[test]
    fn a_screen_is_turned_onto_the_median_of_its_outlines_sides() {
        // A Fold4-sized screen seen 50 degrees off its normal; the highlight has moved the
        // outline's +x side (corners 1 and 2).
        let spec = SensorSpec::nimbus_3d();
        let eye = nalgebra::Point3::new(0.6 * 0.87f64.sin(), 0.04, -0.6 * 0.87f64.cos());
        let iso =
            nalgebra::Isometry3::face_towards(&eye, &nalgebra::Point3::origin(), &-Vector3::y());
        let pose = Pose::from_isometry(&iso);
        let size = [0.18, 0.15];
        let corner = |x: f64, y: f64| {
            let c = pose.world_to_camera(&Vector3::new(x * size[0] / 2.0, y * size[1] / 2.0, 0.0));
            let (u, v) = spec.intrinsics.project([c.x, c.y, c.z]).expect("in front");
            [u, v]
        };
        let mut quad = [
            corner(-1.0, -1.0),
            corner(1.0, -1.0),
            corner(1.0, 1.0),
            corner(-1.0, 1.0),
        ];
        // The +x side's line turned 8 degrees about its middle; its corners slide along the
        // sides either side of it, as where lines fitted to each side meet.
        let line = |a: [f64; 2], b: [f64; 2]| {
            let l = (b[0] - a[0]).hypot(b[1] - a[1]);
            (a, [(b[0] - a[0]) / l, (b[1] - a[1]) / l])
        };
        let (bottom, top) = (line(quad[0], quad[1]), line(quad[3], quad[2]));
        let (middle, along) = line(
            [
                0.5 * (quad[1][0] + quad[2][0]),
                0.5 * (quad[1][1] + quad[2][1]),
            ],
            quad[2],
        );
        let (c, s) = (8f64.to_radians().cos(), 8f64.to_radians().sin());
        let turned = (
            middle,
            [c * along[0] - s * along[1], s * along[0] + c * along[1]],
        );
        quad[1] = intersect(bottom, turned).expect("the sides meet");
        quad[2] = intersect(top, turned).expect("the sides meet");
        let truth = iso.rotation.inverse().to_rotation_matrix().into_inner();
        let turn_off = |s: &ScreenInCamera| {
            let x = Vector3::from(s.axes.column(0));
            x.angle(&Vector3::from(truth.column(0))).to_degrees()
        };
        let mut screen = screen_from_corners(&spec, &quad, size).expect("a screen");
        // The tilt as the wall gives it: the true normal, the homography's turn kept.
        let level = Rotation3::rotation_between(
            &Vector3::from(screen.axes.column(2)),
            &Vector3::from(truth.column(2)),
        )
        .expect("a turn");
        screen.axes = level.matrix() * screen.axes;
        let before = turn_off(&screen);
        turn_to_sides(&spec, &mut screen, &quad);
        let after = turn_off(&screen);
        assert!(before > 1.0, "the homography's turn is {before} deg off");
        assert!(after < 0.3, "{after} deg off, {before} before");
        let normal_off =
            Vector3::from(screen.axes.column(2)).angle(&Vector3::from(truth.column(2)));
        assert!(normal_off < 1e-9, "the normal is kept: {normal_off} rad");
    }

    #[test]
    fn each_screens_turn_in_its_plane_is_smoothed_over_the_sweep() {
        use nirf_tof::seeded_rng::SeededRng;
        // 60 frames on an arc 0.6 m around the screen, the sensor rolling slowly as it
        // goes; each outline turns its screen about the normal by up to 2 degrees at random.
        // Frame 20 shows no screen.
        let mut rng = SeededRng::new(9, &[4]);
        let truth: Vec<ScreenInCamera> = (0..60)
            .map(|k| {
                let a = -0.9 + 0.03 * k as f64;
                let eye = nalgebra::Point3::new(0.6 * a.sin(), 0.1 * a, -0.6 * a.cos());
                let up = Rotation3::from_axis_angle(&Vector3::z_axis(), 0.1 * a) * -Vector3::y();
                let iso = nalgebra::Isometry3::face_towards(&eye, &nalgebra::Point3::origin(), &up);
                let pose = Pose::from_isometry(&iso);
                ScreenInCamera {
                    centre: pose.world_to_camera(&Vector3::zeros()),
                    axes: iso.rotation.inverse().to_rotation_matrix().into_inner(),
                    size: [0.15, 0.07],
                }
            })
            .collect();
        let mut screens: Vec<Option<ScreenInCamera>> = truth
            .iter()
            .map(|s| {
                let normal = Vector3::from(s.axes.column(2));
                let turn = Rotation3::from_axis_angle(
                    &nalgebra::Unit::new_normalize(normal),
                    rng.range(-2.0, 2.0).to_radians(),
                );
                Some(ScreenInCamera {
                    axes: turn.matrix() * s.axes,
                    ..*s
                })
            })
            .collect();
        screens[20] = None;
        let turn_error = |found: &[Option<ScreenInCamera>]| {
            let errors: Vec<f64> = found
                .iter()
                .zip(&truth)
                .filter_map(|(f, t)| {
                    let x = Vector3::from(f.as_ref()?.axes.column(0));
                    Some(x.angle(&Vector3::from(t.axes.column(0))).to_degrees())
                })
                .collect();
            (errors.iter().map(|e| e * e).sum::<f64>() / errors.len() as f64).sqrt()
        };
        let smoothed = with_smoothed_turns(&screens, 9);
        let (before, after) = (turn_error(&screens), turn_error(&smoothed));
        assert!(before > 0.9, "{before} deg rms before");
        // A local quadratic over 19 frames takes out more than half of white noise.
        assert!(
            after < 0.5 * before,
            "{after} deg rms against {before} before"
        );
        assert!(smoothed[20].is_none());
        for (s, t) in smoothed.iter().zip(&screens) {
            if let (Some(s), Some(t)) = (s, t) {
                assert_eq!(s.centre, t.centre, "centres are kept");
            }
        }
        // Nothing to smooth over: the screens come back as they were.
        assert_eq!(with_smoothed_turns(&screens, 0), screens);
    }

    #[test]
    fn a_screen_seen_from_a_pose_gives_that_pose_back() {
        let axes = Matrix3::from_columns(&[
            Vector3::new(0.99, 0.1, 0.0).normalize(),
            Vector3::new(-0.1, 0.99, 0.05).normalize(),
            Vector3::new(0.0, -0.05, 1.0).normalize(),
        ]);
        // Orthonormalise the columns (Gram-Schmidt) so they form a rotation.
        let z = axes.column(2).into_owned();
        let x = (axes.column(0) - z * z.dot(&axes.column(0))).normalize();
        let y = z.cross(&x);
        let s = ScreenInCamera {
            centre: Vector3::new(0.01, -0.02, 0.35),
            axes: Matrix3::from_columns(&[x, y, z]),
            size: [0.07, 0.15],
        };
        let pose = s.sensor_pose();
        // The screen's centre (world origin) is at `centre` in the camera's frame, and its
        // normal (world z) is the third axis.
        let c = pose.world_to_camera(&Vector3::zeros());
        assert!((c - s.centre).norm() < 1e-12, "{c:?}");
        let n = pose.isometry().rotation.inverse() * Vector3::z();
        assert!((n - z).norm() < 1e-12, "{n:?}");
    }

    #[test]
    fn an_outline_a_few_pixels_short_of_the_sweeps_is_found() {
        // A sweep whose screen grows from 60 x 30 to 80 x 40 pixels in the image, the
        // outlines' widths and heights off by up to 0.3 pixel (a fixed pseudo-random
        // sequence). A highlight eats 3 pixels into frame 20's width and into frame 41's
        // height; frame 30 is a pixel short, within what the test allows.
        let screen = ScreenInCamera {
            centre: Vector3::new(0.0, 0.0, 0.4),
            axes: Matrix3::identity(),
            size: [0.15, 0.07],
        };
        let cut = |k: usize| match k {
            20 => [3.0, 0.0],
            41 => [0.0, 3.0],
            30 => [1.0, 0.0],
            _ => [0.0, 0.0],
        };
        let mut found: Vec<Option<FoundScreen>> = (0..60)
            .map(|k| {
                let t = k as f64 / 59.0;
                let noise = |i: f64| 0.3 * (k as f64 * 12.9898 + i * 78.233).sin();
                let w = 60.0 + 20.0 * t + noise(0.0) - cut(k)[0];
                let h = 30.0 + 10.0 * t + noise(1.0) - cut(k)[1];
                let (u, v) = (100.0 + 0.3 * k as f64, 50.0);
                let quad = [[u, v], [u + w, v], [u + w, v + h], [u, v + h]];
                Some((screen, Some(quad)))
            })
            .collect();
        // A frame whose sides fit no line, and one without a screen, are not compared.
        found[10] = found[10].map(|(s, _)| (s, None));
        found[50] = None;
        let short: Vec<usize> = short_of_the_sweep(&found, 9)
            .iter()
            .enumerate()
            .filter_map(|(k, s)| s.then_some(k))
            .collect();
        assert_eq!(short, vec![20, 41]);
        // No window, no sweep to compare with.
        assert!(short_of_the_sweep(&found, 0).iter().all(|s| !s));
    }
}
