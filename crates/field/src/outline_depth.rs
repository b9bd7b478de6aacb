//! The screen plane's distance from its outline seen from many sides.
//!
//! The depth of a screen's pixels places its plane well on an opaque panel, but a panel that
//! is translucent all over (the field study's TV passes 30% of the light each way) returns
//! the wall behind it too, and the phasor of the two reads several centimetres behind the
//! panel. The outline does not mix: the panel's edges are where they are, and a plane placed
//! at the wrong distance moves each frame's edges by that distance times the tangent of the
//! angle the frame sees it at. Over a sweep of 120 degrees the edges agree across frames only
//! at the right distance; [`outline_offset`] finds it along the fitted normal.

use nalgebra::Vector3;
use nirf_tof::{PhaseFrame, Pose, SensorSpec};

use crate::outline_align::filled_screen_region;
use crate::screen_prompt::ScreenHint;
use crate::slab::{SlabConfig, on_mask_edge, pixel_ray};

/// Offsets searched, either side of the plane the depth gives, metres.
const SEARCH_M: f64 = 0.2;
/// Step of the coarse search, metres (refined to a tenth of it around the best).
const STEP_M: f64 = 0.002;
/// Frames with an outline needed for the search (with fewer, edges cannot be compared).
const MIN_FRAMES: usize = 6;

/// One frame's outline: the rays of its region's boundary pixels.
struct Outline {
    origin: Vector3<f64>,
    rays: Vec<Vector3<f64>>,
}

/// The plane a search starts from: a point on it and its axes (`x` and `y` along the
/// screen's edges, `normal` out of the plane; all unit and orthogonal).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlaneAxes {
    /// A point on the plane, world metres.
    pub origin: Vector3<f64>,
    /// Along the screen's rows.
    pub x: Vector3<f64>,
    /// Along the screen's columns.
    pub y: Vector3<f64>,
    /// The plane's normal.
    pub normal: Vector3<f64>,
}

/// The offset along `plane.normal` (metres, positive away from the sensors when the normal
/// points away from them) at which the screen's outline, seen from every frame, agrees best
/// with itself: the least mean robust spread across frames of the four edges. `None` with
/// fewer than six frames showing a whole outline or for a corner prompt (whose polygon is
/// the operator's, not the data's).
pub fn outline_offset(
    spec: &SensorSpec,
    frames: &[PhaseFrame],
    poses: &[Pose],
    hint: &ScreenHint,
    config: &SlabConfig,
    plane: &PlaneAxes,
) -> Option<f64> {
    if matches!(hint, ScreenHint::Quad(_)) {
        return None;
    }
    let w = spec.width as usize;
    let h = spec.height as usize;
    let outlines: Vec<Outline> = frames
        .iter()
        .zip(poses)
        .filter_map(|(frame, pose)| {
            let region = filled_screen_region(spec, frame, hint.seed_for(spec, pose), config);
            let rays: Vec<Vector3<f64>> = (0..w * h)
                .filter(|&i| on_mask_edge(&region, i, w, h))
                .map(|i| pixel_ray(spec, pose, (i % w) as f64, (i / w) as f64).1)
                .collect();
            (rays.len() >= 8).then(|| Outline {
                origin: pose.position(),
                rays,
            })
        })
        .collect();
    if outlines.len() < MIN_FRAMES {
        return None;
    }
    let (n, x, y) = (plane.normal, plane.x, plane.y);
    let spread = |offset: f64| edge_spread(&outlines, plane.origin + n * offset, n, x, y);
    let steps = (SEARCH_M / STEP_M).round() as i64;
    let mut best = (0.0, f64::INFINITY);
    for k in -steps..=steps {
        let d = k as f64 * STEP_M;
        let s = spread(d);
        if s < best.1 {
            best = (d, s);
        }
    }
    let coarse = best.0;
    for k in -10..=10 {
        let d = coarse + k as f64 * STEP_M / 10.0;
        let s = spread(d);
        if s < best.1 {
            best = (d, s);
        }
    }
    Some(best.0)
}

/// Mean over the four edges (left, right, top, bottom along the axes `x`, `y`) of the
/// robust spread across frames of where each frame's outline puts that edge, on the plane
/// through `origin` with normal `n`. An edge is the 2nd or 98th percentile of the outline's
/// crossings along an axis.
fn edge_spread(
    outlines: &[Outline],
    origin: Vector3<f64>,
    n: Vector3<f64>,
    x: Vector3<f64>,
    y: Vector3<f64>,
) -> f64 {
    let mut edges: [Vec<f64>; 4] = Default::default();
    for outline in outlines {
        let (mut xs, mut ys) = (Vec::new(), Vec::new());
        for ray in &outline.rays {
            let along = ray.dot(&n);
            if along.abs() < 0.05 {
                continue;
            }
            let t = (origin - outline.origin).dot(&n) / along;
            if t <= 0.0 {
                continue;
            }
            let p = outline.origin + ray * t - origin;
            xs.push(p.dot(&x));
            ys.push(p.dot(&y));
        }
        if xs.len() < 8 {
            continue;
        }
        xs.sort_by(f64::total_cmp);
        ys.sort_by(f64::total_cmp);
        let q = |v: &[f64], f: f64| v[((v.len() - 1) as f64 * f).round() as usize];
        edges[0].push(q(&xs, 0.02));
        edges[1].push(q(&xs, 0.98));
        edges[2].push(q(&ys, 0.02));
        edges[3].push(q(&ys, 0.98));
    }
    edges.iter_mut().map(|e| robust_sd(e)).sum::<f64>() / 4.0
}

/// 1.4826 times the median absolute deviation (infinite for fewer than three values).
fn robust_sd(values: &mut [f64]) -> f64 {
    if values.len() < 3 {
        return f64::INFINITY;
    }
    values.sort_by(f64::total_cmp);
    let median = values[values.len() / 2];
    let mut dev: Vec<f64> = values.iter().map(|v| (v - median).abs()).collect();
    dev.sort_by(f64::total_cmp);
    1.4826 * dev[dev.len() / 2]
}
