//! An operator's prompt for where the screen is, as SAM takes one (paper, section 5.1): a
//! point on the screen, or its four approximate corners, in one frame. The automatic finder
//! ([`crate::slab::screen_mask`]) looks for the dark region the sensor aims at against a
//! brighter wall, or for the region standing in front of a wall as dark as the panel (steel,
//! glass); a prompt serves the scenes where both fail (a panel flush with a dark wall,
//! clutter around the screen, a screen off the image centre).
//!
//! A prompt is given in one frame's pixels and placed in the world once
//! ([`ScreenHint::resolve`]): a point at the depth measured under it, corners on the plane
//! fitted to the depth inside them. Every frame then gets its own [`MaskSeed`] by projecting
//! the hint with that frame's pose.

use nalgebra::Vector3;
use nirf_tof::phasor::PhaseOutputs;
use nirf_tof::{PhaseFrame, Pose, SensorSpec};
use serde::{Deserialize, Serialize};

use crate::error::{FieldError, Result};
use crate::slab::{ScreenPoint, fit_plane, pixel_ray};

/// Where the operator says the screen is, in the pixels of one frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum ScreenPrompt {
    /// A pixel on the screen's panel.
    Point {
        /// The frame the pixel is in (index into the bundle's frames).
        frame: usize,
        /// `[u, v]`, pixels (`u` right, `v` down, the centre of the top-left pixel at 0, 0).
        pixel: [f64; 2],
    },
    /// The panel's four corners, approximately, in any order around it.
    Corners {
        /// The frame the corners are in.
        frame: usize,
        /// `[u, v]` of each corner, pixels; they may lie outside the image.
        corners: [[f64; 2]; 4],
    },
}

impl ScreenPrompt {
    /// The frame the prompt is given in.
    pub fn frame(&self) -> usize {
        match self {
            Self::Point { frame, .. } | Self::Corners { frame, .. } => *frame,
        }
    }
}

/// A prompt placed in the world, or none (the image centre).
#[derive(Debug, Clone, PartialEq)]
pub enum ScreenHint {
    /// No prompt: the screen is the dark region at each image's centre.
    Centre,
    /// A world point on the screen.
    Point(Vector3<f64>),
    /// The screen's corners in the world, in order around it.
    Quad([Vector3<f64>; 4]),
}

/// Where one frame's screen mask comes from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum MaskSeed {
    /// The dark region around the image centre.
    Centre,
    /// The dark region around this pixel, `[u, v]`.
    Pixel([f64; 2]),
    /// The pixels inside this quadrilateral (image coordinates, in order around it).
    Polygon([[f64; 2]; 4]),
    /// The prompt does not reach this frame (out of view or behind the sensor): no mask.
    Outside,
}

/// Half-size of the window whose median depth places a point prompt, pixels.
const POINT_WINDOW_PX: i64 = 2;
/// A corner prompt's quadrilateral must cover at least this many pixels.
const MIN_QUAD_AREA_PX: f64 = 100.0;
/// Corners are pulled this far towards their centroid before the plane is fitted to the
/// pixels inside, so that approximate corners keep the wall out of the fit.
const QUAD_FIT_SHRINK: f64 = 0.2;

fn invalid(what: String) -> FieldError {
    FieldError::Data(format!("screen prompt: {what}"))
}

impl ScreenHint {
    /// Places `prompt` in the world from its frame's depth and pose; no prompt gives
    /// [`ScreenHint::Centre`]. Errors name the prompt's part that is wrong: a frame out of
    /// range, a pixel outside the image or without a depth, corners that do not make a
    /// quadrilateral, or too few valid pixels inside them to fit a plane.
    pub fn resolve(
        prompt: Option<&ScreenPrompt>,
        spec: &SensorSpec,
        frames: &[PhaseFrame],
        poses: &[Pose],
    ) -> Result<Self> {
        let Some(prompt) = prompt else {
            return Ok(Self::Centre);
        };
        let k = prompt.frame();
        let (Some(frame), Some(pose)) = (frames.get(k), poses.get(k)) else {
            return Err(invalid(format!(
                "frame {k} is out of range: the scan has {} frames",
                frames.len().min(poses.len())
            )));
        };
        let (w, h) = (i64::from(spec.width), i64::from(spec.height));
        match prompt {
            ScreenPrompt::Point { pixel, .. } => {
                let [u, v] = *pixel;
                if !(u.is_finite() && v.is_finite())
                    || u < -0.5
                    || v < -0.5
                    || u >= w as f64 - 0.5
                    || v >= h as f64 - 0.5
                {
                    return Err(invalid(format!(
                        "point ({u}, {v}) is outside frame {k}'s {w} x {h} pixels"
                    )));
                }
                let (cu, cv) = (u.round() as i64, v.round() as i64);
                let mut distances = Vec::new();
                for y in (cv - POINT_WINDOW_PX).max(0)..=(cv + POINT_WINDOW_PX).min(h - 1) {
                    for x in (cu - POINT_WINDOW_PX).max(0)..=(cu + POINT_WINDOW_PX).min(w - 1) {
                        let i = (y * w + x) as usize;
                        if let Some(d) = pixel_distance(frame, i, spec) {
                            distances.push(d);
                        }
                    }
                }
                if distances.is_empty() {
                    return Err(invalid(format!(
                        "point ({u}, {v}) of frame {k} has no valid depth within {POINT_WINDOW_PX} pixels"
                    )));
                }
                distances.sort_by(f64::total_cmp);
                let distance = distances[distances.len() / 2];
                let (o, d) = pixel_ray(spec, pose, u, v);
                Ok(Self::Point(o + d * distance))
            }
            ScreenPrompt::Corners { corners, .. } => {
                if corners.iter().flatten().any(|x| !x.is_finite()) {
                    return Err(invalid(format!(
                        "corners of frame {k} must be finite numbers"
                    )));
                }
                let quad = order_around_centroid(*corners);
                let area = polygon_area(&quad);
                if area < MIN_QUAD_AREA_PX {
                    return Err(invalid(format!(
                        "the corners of frame {k} enclose {area:.0} square pixels, expected at least {MIN_QUAD_AREA_PX:.0}"
                    )));
                }
                if !is_convex(&quad) {
                    return Err(invalid(format!(
                        "the corners of frame {k} do not make a convex quadrilateral"
                    )));
                }
                let centroid = [
                    quad.iter().map(|c| c[0]).sum::<f64>() / 4.0,
                    quad.iter().map(|c| c[1]).sum::<f64>() / 4.0,
                ];
                let inner = quad.map(|c| {
                    [
                        c[0] + (centroid[0] - c[0]) * QUAD_FIT_SHRINK,
                        c[1] + (centroid[1] - c[1]) * QUAD_FIT_SHRINK,
                    ]
                });
                let mut points = Vec::new();
                for i in 0..frame.len() {
                    let (u, v) = ((i as i64 % w) as f64, (i as i64 / w) as f64);
                    if !inside_convex(&inner, [u, v]) {
                        continue;
                    }
                    let Some(distance) = pixel_distance(frame, i, spec) else {
                        continue;
                    };
                    let a = f64::from(frame.amplitude[i]);
                    let (origin, ray) = pixel_ray(spec, pose, u, v);
                    points.push(ScreenPoint {
                        frame: k,
                        origin,
                        ray,
                        distance,
                        weight: a * a,
                        capped: a * a,
                    });
                }
                if points.len() < 30 {
                    return Err(invalid(format!(
                        "only {} valid pixels inside the corners of frame {k}, expected at least 30 to fit the screen's plane",
                        points.len()
                    )));
                }
                let fit = fit_plane(&points, pose.forward()).ok_or_else(|| {
                    invalid(format!("no plane fits inside the corners of frame {k}"))
                })?;
                let world = corners_on_plane(&quad, spec, pose, &fit.origin, &fit.normal, k)?;
                Ok(Self::Quad(world))
            }
        }
    }

    /// A corner prompt placed again on a plane found since (the screen's, fitted to every
    /// frame, which one frame's pixels only approximate); other hints are returned as they
    /// are.
    pub fn on_plane(
        &self,
        prompt: Option<&ScreenPrompt>,
        spec: &SensorSpec,
        poses: &[Pose],
        origin: &Vector3<f64>,
        normal: &Vector3<f64>,
    ) -> Result<Self> {
        match (self, prompt) {
            (Self::Quad(_), Some(ScreenPrompt::Corners { frame, corners })) => {
                let pose = poses.get(*frame).ok_or_else(|| {
                    invalid(format!(
                        "frame {frame} is out of range: the scan has {} frames",
                        poses.len()
                    ))
                })?;
                let quad = order_around_centroid(*corners);
                Ok(Self::Quad(corners_on_plane(
                    &quad, spec, pose, origin, normal, *frame,
                )?))
            }
            _ => Ok(self.clone()),
        }
    }

    /// The seed of the frame seen from `pose`.
    pub fn seed_for(&self, spec: &SensorSpec, pose: &Pose) -> MaskSeed {
        let project = |p: &Vector3<f64>| {
            let cam = pose.world_to_camera(p);
            spec.intrinsics
                .project([cam.x, cam.y, cam.z])
                .map(|(u, v)| [u, v])
        };
        match self {
            Self::Centre => MaskSeed::Centre,
            Self::Point(p) => match project(p) {
                Some([u, v])
                    if u >= 0.0
                        && v >= 0.0
                        && u <= f64::from(spec.width) - 1.0
                        && v <= f64::from(spec.height) - 1.0 =>
                {
                    MaskSeed::Pixel([u, v])
                }
                _ => MaskSeed::Outside,
            },
            Self::Quad(q) => {
                let mut image = [[0.0; 2]; 4];
                for (p, out) in q.iter().zip(&mut image) {
                    match project(p) {
                        Some(uv) => *out = uv,
                        None => return MaskSeed::Outside,
                    }
                }
                MaskSeed::Polygon(image)
            }
        }
    }

    /// The seeds of every frame, one per pose.
    pub fn seeds(&self, spec: &SensorSpec, poses: &[Pose]) -> Vec<MaskSeed> {
        poses.iter().map(|p| self.seed_for(spec, p)).collect()
    }
}

/// Where the rays of the image corners `quad` (frame `k`, seen from `pose`) meet the plane
/// through `origin` with `normal`.
fn corners_on_plane(
    quad: &[[f64; 2]; 4],
    spec: &SensorSpec,
    pose: &Pose,
    origin: &Vector3<f64>,
    normal: &Vector3<f64>,
    k: usize,
) -> Result<[Vector3<f64>; 4]> {
    let mut world = [Vector3::zeros(); 4];
    for (c, out) in quad.iter().zip(&mut world) {
        let (o, d) = pixel_ray(spec, pose, c[0], c[1]);
        let along = d.dot(normal);
        let s = (origin - o).dot(normal) / along;
        if along.abs() < 1e-6 || !s.is_finite() || s <= 0.0 {
            return Err(invalid(format!(
                "corner ({}, {}) of frame {k} does not meet the screen's plane in front of the sensor",
                c[0], c[1]
            )));
        }
        *out = o + d * s;
    }
    Ok(world)
}

/// The distance measured at pixel `i`, when it is valid, unsaturated and lit.
fn pixel_distance(frame: &PhaseFrame, i: usize, spec: &SensorSpec) -> Option<f64> {
    if !frame.valid[i] || frame.saturated[i] {
        return None;
    }
    let po = PhaseOutputs {
        p1: f64::from(frame.p1[i]),
        p2: f64::from(frame.p2[i]),
    };
    (po.amplitude() > 0.0).then(|| po.distance_m(spec.modulation_hz))
}

/// The corners sorted by their angle around the centroid (clockwise on the image, whose `v`
/// runs down).
fn order_around_centroid(mut corners: [[f64; 2]; 4]) -> [[f64; 2]; 4] {
    let cu = corners.iter().map(|c| c[0]).sum::<f64>() / 4.0;
    let cv = corners.iter().map(|c| c[1]).sum::<f64>() / 4.0;
    corners.sort_by(|a, b| {
        let ta = (a[1] - cv).atan2(a[0] - cu);
        let tb = (b[1] - cv).atan2(b[0] - cu);
        ta.total_cmp(&tb)
    });
    corners
}

/// The area of a simple polygon, square pixels.
fn polygon_area(polygon: &[[f64; 2]]) -> f64 {
    let n = polygon.len();
    let twice: f64 = (0..n)
        .map(|k| {
            let (p, q) = (polygon[k], polygon[(k + 1) % n]);
            p[0] * q[1] - q[0] * p[1]
        })
        .sum();
    0.5 * twice.abs()
}

/// The signed turn at each vertex: all of one sign for a convex polygon.
fn turns(polygon: &[[f64; 2]]) -> impl Iterator<Item = f64> + '_ {
    let n = polygon.len();
    (0..n).map(move |k| {
        let (a, b, c) = (polygon[k], polygon[(k + 1) % n], polygon[(k + 2) % n]);
        (b[0] - a[0]) * (c[1] - b[1]) - (b[1] - a[1]) * (c[0] - b[0])
    })
}

fn is_convex(polygon: &[[f64; 2]]) -> bool {
    let t: Vec<f64> = turns(polygon).collect();
    t.iter().all(|x| *x > 0.0) || t.iter().all(|x| *x < 0.0)
}

/// Whether `p` lies inside (or on) the convex polygon, whichever way round it runs.
pub fn inside_convex(polygon: &[[f64; 2]], p: [f64; 2]) -> bool {
    let n = polygon.len();
    let (mut pos, mut neg) = (false, false);
    for k in 0..n {
        let (a, b) = (polygon[k], polygon[(k + 1) % n]);
        let cross = (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0]);
        pos |= cross > 0.0;
        neg |= cross < 0.0;
        if pos && neg {
            return false;
        }
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn corners_in_any_order_come_out_around_the_centroid() {
        let square = [[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]];
        let shuffled = [square[2], square[0], square[3], square[1]];
        let ordered = order_around_centroid(shuffled);
        assert!(is_convex(&ordered), "{ordered:?}");
        assert!((polygon_area(&ordered) - 100.0).abs() < 1e-9);
        // A bow tie, as the shuffled order reads, is not convex.
        assert!(!is_convex(&shuffled));
    }

    #[test]
    fn inside_a_quadrilateral_is_where_every_edge_agrees() {
        let quad = [[0.0, 0.0], [10.0, 0.0], [12.0, 8.0], [1.0, 10.0]];
        assert!(inside_convex(&quad, [5.0, 5.0]));
        assert!(inside_convex(&quad, [0.0, 0.0]), "a corner counts");
        assert!(
            !inside_convex(&quad, [11.5, 1.0]),
            "right of the slanted edge"
        );
        assert!(!inside_convex(&quad, [-0.1, 5.0]));
        let reversed = [quad[3], quad[2], quad[1], quad[0]];
        assert!(inside_convex(&reversed, [5.0, 5.0]));
        assert!(!inside_convex(&reversed, [11.5, 1.0]));
    }
}
