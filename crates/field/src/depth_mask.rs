//! The screen's mask from depth, where amplitude cannot outline it.
//!
//! The automatic finder ([`crate::slab::screen_mask`]) outlines the screen as the dark region
//! against a wall at least twice as bright. A steel wall returns about as much infrared as a
//! panel (its diffuse albedo is low and its highlight goes elsewhere) and a glass wall passes
//! most of it to a surface far behind, so there the amplitude says little. The depth still
//! does: the wall stands 8 to 30 centimetres behind a screen hung or propped in front of it,
//! and what lies behind glass a metre or more.
//!
//! Each frame's background is the plane fitted to the depth of the image's border (the wall
//! or what is seen through it; the screen sits well inside a frame that outlines it). The
//! screen is then the region around the seed that stands in front of that plane by at least
//! half as much as the seed does. Measuring against the background plane, not against one
//! depth, keeps the oblique frames of a wide sweep: there the near side of the wall reads
//! nearer than the screen's centre.
//!
//! Single-pixel depth on a dark panel is noisy by about 8 cm at 65 cm, so depth is read from
//! phasors averaged over 3 x 3 pixels (about 2.7 cm), which moves the outline by at most a
//! pixel.

use nalgebra::{Matrix3, Vector3};
use nirf_tof::phasor::PhaseOutputs;
use nirf_tof::{PhaseFrame, SensorSpec};

use crate::slab::flood_region;

/// The seed must stand at least this far in front of the background plane, along its ray,
/// metres: a screen on a stand in front of a wall (8 cm for a wall-hung TV, 15 cm and more
/// for a phone), not a panel flush with its surroundings, which no depth tells apart.
pub const MIN_DEPTH_GAP_M: f64 = 0.05;
/// Width of the image's border band whose depth places the background plane, pixels.
const BORDER_BAND_PX: usize = 3;
/// Fewest border pixels with a depth for a background plane.
const MIN_BORDER_PIXELS: usize = 50;
/// Fewest pixels of a region outlined in depth: a phone's screen at 1.5 m still covers
/// about 350, and smaller patches in front of the background are something else (a
/// highlight's depth error on a panel that fills the view).
const MIN_REGION_PX: usize = 300;

/// Why the depth gave no screen mask.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DepthRefusal {
    /// No background plane (too few border pixels with a depth), the seed does not stand
    /// [`MIN_DEPTH_GAP_M`] in front of it, or the region around the seed is smaller than
    /// 300 pixels, fills less than half its bounding box, or has no step down to the
    /// background around it.
    NoStep,
    /// The region in front of the background reaches the image's edge.
    ReachesEdge,
}

/// Per-pixel distance (metres) from the phasors of each valid, unsaturated pixel's 3 x 3
/// neighbourhood summed; `None` where no such pixel returned light.
fn smoothed_distances(spec: &SensorSpec, frame: &PhaseFrame) -> Vec<Option<f64>> {
    let (w, h) = (frame.width as usize, frame.height as usize);
    let usable = |i: usize| frame.valid[i] && !frame.saturated[i];
    (0..w * h)
        .map(|i| {
            let (u, v) = (i % w, i / w);
            let (mut p1, mut p2) = (0.0f64, 0.0f64);
            for vv in v.saturating_sub(1)..(v + 2).min(h) {
                for uu in u.saturating_sub(1)..(u + 2).min(w) {
                    let j = vv * w + uu;
                    if usable(j) {
                        p1 += f64::from(frame.p1[j]);
                        p2 += f64::from(frame.p2[j]);
                    }
                }
            }
            let po = PhaseOutputs { p1, p2 };
            (po.amplitude() > 0.0).then(|| po.distance_m(spec.modulation_hz))
        })
        .collect()
}

/// The unit ray of pixel `(u, v)` in the camera frame.
fn unit_ray(spec: &SensorSpec, u: usize, v: usize) -> Vector3<f64> {
    let r = spec.intrinsics.ray_camera(u as f64, v as f64);
    Vector3::new(r[0], r[1], r[2]).normalize()
}

/// The plane `n . x = c` (camera frame, `n` unit) through `points` in the least-squares
/// sense, trimmed: four rounds keep the points within three robust scales of it (the screen
/// where it touches the border, a highlight's bad depth). `None` when they do not fix one.
fn robust_plane(points: &[Vector3<f64>]) -> Option<(Vector3<f64>, f64)> {
    let mut kept: Vec<Vector3<f64>> = points.to_vec();
    let mut plane = None;
    for _ in 0..4 {
        if kept.len() < MIN_BORDER_PIXELS {
            return None;
        }
        let centroid = kept.iter().sum::<Vector3<f64>>() / kept.len() as f64;
        let scatter = kept.iter().fold(Matrix3::zeros(), |m, p| {
            let d = p - centroid;
            m + d * d.transpose()
        });
        let eigen = scatter.symmetric_eigen();
        let (k, _) = eigen
            .eigenvalues
            .iter()
            .enumerate()
            .min_by(|a, b| a.1.total_cmp(b.1))?;
        let n = eigen.eigenvectors.column(k).into_owned().normalize();
        let c = n.dot(&centroid);
        let mut residuals: Vec<f64> = points.iter().map(|p| (n.dot(p) - c).abs()).collect();
        residuals.sort_by(f64::total_cmp);
        let scale = (1.4826 * residuals[residuals.len() / 2]).max(1e-4);
        kept = points
            .iter()
            .filter(|p| (n.dot(p) - c).abs() < 3.0 * scale)
            .copied()
            .collect();
        plane = Some((n, c));
    }
    plane
}

/// The screen's mask in `frame` around pixel `(cu, cv)` from depth: the pixels connected to
/// it that stand in front of the background plane by at least half the seed window's
/// median gap, and are at most `max_amplitude` bright (the panel's specular pattern reads
/// farther than the panel), provided they make a compact region of at least 300 pixels and
/// the ring just beyond them stands at most a quarter of that gap in front of the
/// background. Not eroded. `r` is the seed window's half-size, pixels.
pub fn depth_screen_mask(
    spec: &SensorSpec,
    frame: &PhaseFrame,
    (cu, cv): (usize, usize),
    r: usize,
    max_amplitude: f32,
) -> Result<Vec<bool>, DepthRefusal> {
    let (w, h) = (frame.width as usize, frame.height as usize);
    let distance = smoothed_distances(spec, frame);
    let rays: Vec<Vector3<f64>> = (0..w * h).map(|i| unit_ray(spec, i % w, i / w)).collect();
    let border: Vec<Vector3<f64>> = (0..w * h)
        .filter(|&i| {
            let (u, v) = (i % w, i / w);
            u < BORDER_BAND_PX
                || v < BORDER_BAND_PX
                || u + BORDER_BAND_PX >= w
                || v + BORDER_BAND_PX >= h
        })
        .filter_map(|i| distance[i].map(|d| rays[i] * d))
        .collect();
    let (n, c) = robust_plane(&border).ok_or(DepthRefusal::NoStep)?;
    // How far in front of the background each pixel stands, along its ray.
    let gap = |i: usize| -> Option<f64> {
        let d = distance[i]?;
        let along = n.dot(&rays[i]);
        // A ray parallel to the background, or one meeting it behind the sensor, sees
        // nothing of it: whatever it meets stands in front.
        let background = if along.abs() < 1e-3 || c / along <= 0.0 {
            f64::INFINITY
        } else {
            c / along
        };
        Some(background - d)
    };
    let mut seed_gaps: Vec<f64> = Vec::new();
    for v in cv.saturating_sub(r)..(cv + r + 1).min(h) {
        for u in cu.saturating_sub(r)..(cu + r + 1).min(w) {
            seed_gaps.extend(gap(v * w + u));
        }
    }
    seed_gaps.sort_by(f64::total_cmp);
    let seed_gap = seed_gaps
        .get(seed_gaps.len() / 2)
        .copied()
        .ok_or(DepthRefusal::NoStep)?;
    if seed_gap.is_nan() || seed_gap < MIN_DEPTH_GAP_M {
        return Err(DepthRefusal::NoStep);
    }
    let in_front = |i: usize| {
        frame.valid[i]
            && frame.amplitude[i] <= max_amplitude
            && gap(i).is_some_and(|g| g > 0.5 * seed_gap)
    };
    let mask = flood_region(w, h, cv * w + cu, in_front).ok_or(DepthRefusal::ReachesEdge)?;
    // A screen is a compact quadrilateral: it fills at least half its bounding box (a
    // rectangle turned by 45 degrees does), unlike a ragged patch of noise.
    let area = mask.iter().filter(|m| **m).count();
    let (mut u0, mut u1, mut v0, mut v1) = (w, 0, h, 0);
    for i in (0..w * h).filter(|&i| mask[i]) {
        let (u, v) = (i % w, i / w);
        (u0, u1, v0, v1) = (u0.min(u), u1.max(u), v0.min(v), v1.max(v));
    }
    if area < MIN_REGION_PX || 2 * area < (u1 + 1 - u0) * (v1 + 1 - v0) {
        return Err(DepthRefusal::NoStep);
    }
    // An outline is a step: the ring 2 to 3 pixels beyond the region stands at most a
    // quarter as far in front of the background as the seed. A patch of noise that just
    // passes the threshold has no such ring.
    let (near, far) = (dilated(&mask, w, h, 1), dilated(&mask, w, h, 3));
    let mut ring: Vec<f64> = (0..w * h)
        .filter(|&i| far[i] && !near[i])
        .filter_map(gap)
        .collect();
    ring.sort_by(f64::total_cmp);
    match ring.get(ring.len() / 2) {
        Some(&g) if g < 0.25 * seed_gap => Ok(mask),
        _ => Err(DepthRefusal::NoStep),
    }
}

/// `mask` grown by `by` pixels in every direction (a square neighbourhood).
fn dilated(mask: &[bool], w: usize, h: usize, by: usize) -> Vec<bool> {
    let rows: Vec<bool> = (0..w * h)
        .map(|i| {
            let (u, v) = (i % w, i / w);
            (u.saturating_sub(by)..(u + by + 1).min(w)).any(|uu| mask[v * w + uu])
        })
        .collect();
    (0..w * h)
        .map(|i| {
            let (u, v) = (i % w, i / w);
            (v.saturating_sub(by)..(v + by + 1).min(h)).any(|vv| rows[vv * w + u])
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use nirf_tof::phasor::phase_from_distance;
    use nirf_tof::sensor::Intrinsics;

    /// A 64 x 48 sensor at 11.78 MHz.
    fn spec() -> SensorSpec {
        SensorSpec {
            model: "test".into(),
            width: 64,
            height: 48,
            intrinsics: Intrinsics {
                fx: 60.0,
                fy: 60.0,
                cx: 31.5,
                cy: 23.5,
            },
            modulation_hz: 11.78e6,
            adc_bits: 12,
        }
    }

    /// A frame of a wall, the plane `z = wall_z + tilt * x` (camera frame, metres), with a
    /// rectangle of pixels `[u0, u1) x [v0, v1)` showing a screen parallel to it at
    /// `z = screen_z + tilt * x` instead; the screen is `screen_amp` bright and the wall
    /// `wall_amp`. Noise-free.
    fn frame(
        wall_z: f64,
        tilt: f64,
        screen_z: f64,
        rect: [usize; 4],
        screen_amp: f64,
        wall_amp: f64,
    ) -> PhaseFrame {
        let shape =
            |u: usize, v: usize| (rect[0]..rect[1]).contains(&u) && (rect[2]..rect[3]).contains(&v);
        frame_of(wall_z, tilt, screen_z, shape, screen_amp, wall_amp)
    }

    /// [`frame`] with the screen's pixels those where `shape(u, v)` holds.
    fn frame_of(
        wall_z: f64,
        tilt: f64,
        screen_z: f64,
        shape: impl Fn(usize, usize) -> bool,
        screen_amp: f64,
        wall_amp: f64,
    ) -> PhaseFrame {
        let s = spec();
        let (w, h) = (s.width as usize, s.height as usize);
        let mut p1 = Vec::new();
        let mut p2 = Vec::new();
        for i in 0..w * h {
            let (u, v) = (i % w, i / w);
            let ray = unit_ray(&s, u, v);
            let on_screen = shape(u, v);
            // The plane z = z0 + tilt * x along the ray t * ray: t (ray.z - tilt ray.x) = z0.
            let (z0, amp) = if on_screen {
                (screen_z, screen_amp)
            } else {
                (wall_z, wall_amp)
            };
            let distance = z0 / (ray.z - tilt * ray.x);
            let po = PhaseOutputs::from_polar(amp, phase_from_distance(distance, s.modulation_hz));
            p1.push(po.p1 as f32);
            p2.push(po.p2 as f32);
        }
        let amplitude = p1.iter().zip(&p2).map(|(a, b)| a.hypot(*b)).collect();
        PhaseFrame {
            width: w as u32,
            height: h as u32,
            p1,
            p2,
            amplitude,
            saturated: vec![false; w * h],
            valid: vec![true; w * h],
        }
    }

    fn count(mask: &[bool]) -> usize {
        mask.iter().filter(|m| **m).count()
    }

    /// The screen's pixels in the tests: 36 x 24.
    const RECT: [usize; 4] = [14, 50, 12, 36];

    /// Asserts that `mask` holds the inside of [`RECT`] and as many pixels to within a pixel
    /// along each side (its outer ring mixes with the wall in the 3 x 3 average).
    fn assert_rect(mask: &[bool]) {
        let mut inner = (15..49).flat_map(|u| (13..35).map(move |v| v * 64 + u));
        assert!(inner.all(|i| mask[i]), "the screen's inside is in the mask");
        let n = count(mask);
        assert!(
            (34 * 22..=37 * 25).contains(&n),
            "{n} pixels, expected the rectangle's"
        );
    }

    #[test]
    fn a_screen_in_front_of_a_wall_as_bright_is_found_by_its_depth() {
        let f = frame(0.85, 0.0, 0.65, RECT, 230.0, 240.0);
        assert_rect(&depth_screen_mask(&spec(), &f, (32, 24), 4, 1e9).expect("a mask"));
    }

    #[test]
    fn an_oblique_wall_nearer_than_the_screen_on_one_side_does_not_join_it() {
        // The wall's left side reads nearer than the screen (0.65 m): the plane, not one
        // depth, tells the two apart.
        let f = frame(0.85, 1.2, 0.65, RECT, 230.0, 240.0);
        let s = spec();
        let left = unit_ray(&s, 0, 24);
        assert!(
            0.85 / (left.z - 1.2 * left.x) < 0.65,
            "the set-up has a near wall"
        );
        assert_rect(&depth_screen_mask(&s, &f, (32, 24), 4, 1e9).expect("a mask"));
    }

    #[test]
    fn a_screen_flush_with_its_wall_or_filling_the_view_is_refused() {
        let flush = frame(0.65, 0.0, 0.63, [22, 42, 17, 31], 230.0, 240.0);
        assert_eq!(
            depth_screen_mask(&spec(), &flush, (32, 24), 4, 1e9),
            Err(DepthRefusal::NoStep)
        );
        // The screen runs off the image's right edge (and so through the border band).
        let off = frame(0.85, 0.0, 0.65, [22, 64, 17, 31], 230.0, 240.0);
        assert_eq!(
            depth_screen_mask(&spec(), &off, (32, 24), 4, 1e9),
            Err(DepthRefusal::ReachesEdge)
        );
    }

    #[test]
    fn a_region_without_a_step_down_to_the_background_is_refused() {
        // The screen's edge slopes down to the wall over 16 pixels on every side: no ring
        // beyond the region lies near the background.
        let s = spec();
        let mut f = frame(0.85, 0.0, 0.85, [0, 0, 0, 0], 230.0, 230.0);
        for i in 0..64 * 48 {
            let (u, v) = ((i % 64) as f64, (i / 64) as f64);
            let inside = (32.0 - (u - 31.5).abs()).min(24.0 - (v - 23.5).abs());
            let z = 0.85 - 0.2 * ((inside - 4.0) / 16.0).clamp(0.0, 1.0);
            let ray = unit_ray(&s, i % 64, i / 64);
            let po =
                PhaseOutputs::from_polar(230.0, phase_from_distance(z / ray.z, s.modulation_hz));
            f.p1[i] = po.p1 as f32;
            f.p2[i] = po.p2 as f32;
        }
        assert_eq!(
            depth_screen_mask(&s, &f, (32, 24), 4, 1e9),
            Err(DepthRefusal::NoStep)
        );
    }

    #[test]
    fn a_ragged_or_small_region_is_refused() {
        // A cross of arms 6 pixels wide: 444 pixels in front of the wall, a quarter of its
        // 40 x 40 box.
        let cross = |u: usize, v: usize| {
            ((12..52).contains(&u) && (21..27).contains(&v))
                || ((29..35).contains(&u) && (4..44).contains(&v))
        };
        let f = frame_of(0.85, 0.0, 0.65, cross, 230.0, 240.0);
        assert_eq!(
            depth_screen_mask(&spec(), &f, (32, 24), 2, 1e9),
            Err(DepthRefusal::NoStep)
        );
        // A 16 x 12 rectangle: compact, but under 300 pixels.
        let small = frame(0.85, 0.0, 0.65, [24, 40, 18, 30], 230.0, 240.0);
        assert_eq!(
            depth_screen_mask(&spec(), &small, (32, 24), 2, 1e9),
            Err(DepthRefusal::NoStep)
        );
    }

    #[test]
    fn pixels_brighter_than_the_cap_are_left_out() {
        // A bright streak down column 22 of the screen, at the same depth.
        let mut f = frame(0.85, 0.0, 0.65, RECT, 230.0, 240.0);
        for v in RECT[2]..RECT[3] {
            let i = v * 64 + 22;
            f.p1[i] *= 3.0;
            f.p2[i] *= 3.0;
            f.amplitude[i] *= 3.0;
        }
        let whole = depth_screen_mask(&spec(), &f, (32, 24), 4, 1e9).expect("a mask");
        assert!(whole[24 * 64 + 22] && whole[24 * 64 + 18]);
        let capped = depth_screen_mask(&spec(), &f, (32, 24), 4, 460.0).expect("a mask");
        assert!(!capped[24 * 64 + 22], "the streak is left out");
        assert!(
            !capped[24 * 64 + 18],
            "and the part beyond it is no longer connected"
        );
        assert!(capped[24 * 64 + 35]);
    }
}
