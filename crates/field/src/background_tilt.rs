//! The tilt and range of a scan without poses, from the wall behind the screen.
//!
//! A frame's outline (a phone's is some 70 x 35 pixels, seen in near weak perspective) fixes
//! where the screen is and how it is turned in its plane, but its tilt only to a few degrees,
//! and that error drifts slowly along the sweep: the placed sensors then see the screen from
//! directions a few degrees off, which a glossy panel's view-dependent streaks cannot bear.
//! The background behind the screen (a wall) is bright, opaque and fills most of the image,
//! so the plane fitted to its depth fixes its normal in the camera's frame to a fraction of
//! a degree in every frame.
//!
//! The wall need not be parallel to the screen, only fixed to it: its normal in the screen's
//! frame is one direction for the whole scan. That direction is the median over the frames
//! of what each frame's outline says it is, so that the outline's errors, which differ from
//! frame to frame, cancel. Each frame's screen is then turned by the least rotation that
//! takes that direction, through the frame's own axes, onto the wall normal the frame
//! measures: its tilt comes from the wall, its turn in the plane (about the normal, to first
//! order untouched) and its centre from the outline.
//!
//! The same plane fixes how far each frame's sensor is from the screen. The outline gives
//! that range through its size in the image, which on a dim or textured wall (wood,
//! cement) is a few percent off from frame to frame (measured: 7 to 8% rms on simulated
//! wood and cement, 1.7% on paper); the screen's centre lies at one distance from the wall
//! in every frame, so each frame's centre is moved along its ray to that distance from the
//! wall it measures (0.2 to 2% rms on the same scans).
//!
//! A scan whose frames show no such plane (too few background pixels, or no plane among
//! them) keeps its outlines' tilt and range.
//!
//! Tracked poses are levelled the same way ([`level_poses_to_background`]): once the outline
//! has centred each frame on the screen, a tracker's drift is left in the direction each
//! frame sees the screen from, since a position error and the rotation that cancels its
//! image shift look alike on the screen's plane; the wall tells them apart.

use nalgebra::{Point3, Rotation3, Translation3, Vector3};
use nirf_tof::{PhaseFrame, Pose, SensorSpec};

use crate::pose_init::ScreenInCamera;
use crate::slab::{
    ScreenPoint, ScreenSlab, cap_weights, fit_plane, pixel_ray, plane_basis, scaled_residual,
};

/// Background pixels lie at least this far beyond the screen's plane along their ray, metres:
/// the panel, its bezel and a stand at the screen's depth are left out (a TV hangs some 8 cm
/// in front of its wall).
const BEHIND_SCREEN_M: f64 = 0.03;

/// Pixels within this share of the screen's size beyond its rectangle are left out too: a
/// translucent panel shows the wall through it, dimmed and mixed with its own return.
const SCREEN_MARGIN: f64 = 0.25;

/// Every this many pixels along each image axis is used: a wall's plane is fixed to far
/// better than a degree by a quarter of its pixels.
const STRIDE: usize = 2;

/// A frame's background plane needs at least this many pixels kept by the fit.
const MIN_KEPT: usize = 400;

/// ... and at least this share of the pixels offered: fewer, and the plane is one object
/// among several, not the background.
const MIN_KEPT_SHARE: f64 = 0.5;

/// The share of the amplitude's variation over a wall that a linear function of its position
/// must leave unexplained (its texture, and the illumination's radial fall-off) for the
/// amplitude-related error to be fitted beside the tilt. Seen obliquely, a plain wall leaves
/// 5 to 15%, and the walk is then still well fixed (measured on simulated paper walls: the
/// normal within 0.1 degree in most frames where the plain plane is 0.3 to 0.9 off).
const MIN_OWN_AMPLITUDE_SHARE: f64 = 0.02;

/// Gauss-Newton rounds of the plane with its amplitude walk, each after a trimming but the
/// first.
const WALK_ROUNDS: usize = 8;

/// A frame's range to its screen is taken from its wall only where that changes it by at
/// most this share: more, and the wall's fit or the outline is not what it seems.
const MAX_RANGE_CHANGE: f64 = 0.2;

/// Frames that need to show the background plane before a scan's tilt is taken from it.
const MIN_FRAMES: usize = 3;

/// A tracked frame is turned onto its wall's tilt by at most this angle, radians
/// ([`level_poses_to_background`]): a tracker is off by tenths of a degree (a phone sweep's
/// median turn is 5 to 8 mrad), so a wall asking for more is a poor fit (the few returns of
/// a steel wall), and the frame keeps its pose. Where more than one frame in ten asks for
/// more, none is turned: on simulated AXON40 scans (seed 1000) all 120 frames of paper,
/// wood and cement walls asked for at most 13 to 19 mrad, and steel and glass walls asked
/// for more in 59 and 44 of them.
const MAX_TRACKED_TURN_RAD: f64 = 0.03;

/// The plane fitted to a frame's background, in the camera's frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct BackgroundPlane {
    /// Unit normal, pointing away from the sensor.
    pub(crate) normal: Vector3<f64>,
    /// The plane's distance from the sensor along the normal, metres.
    pub(crate) offset: f64,
}

/// The plane, in the camera's frame, fitted to the depth of `frame`'s background: its
/// valid, unsaturated pixels beyond `screen`'s plane and outside its rectangle. `None` when
/// the background shows no plane.
pub(crate) fn background_plane(
    spec: &SensorSpec,
    frame: &PhaseFrame,
    screen: &ScreenInCamera,
) -> Option<BackgroundPlane> {
    let at_origin = Pose::at([0.0; 3]);
    let (w, h) = (spec.width as usize, spec.height as usize);
    let normal = screen.axes.column(2).into_owned();
    let (ex, ey) = (
        screen.axes.column(0).into_owned(),
        screen.axes.column(1).into_owned(),
    );
    let half = [
        screen.size[0] * (0.5 + SCREEN_MARGIN),
        screen.size[1] * (0.5 + SCREEN_MARGIN),
    ];
    let plane_offset = screen.centre.dot(&normal);
    let mut points = Vec::new();
    for v in (0..h).step_by(STRIDE) {
        for u in (0..w).step_by(STRIDE) {
            let i = v * w + u;
            if i >= frame.p1.len() || !frame.valid[i] || frame.saturated[i] {
                continue;
            }
            let (o, d) = pixel_ray(spec, &at_origin, u as f64, v as f64);
            let along = d.dot(&normal);
            if along <= 0.05 {
                continue;
            }
            let crossing = plane_offset / along;
            let on_plane = d * crossing - screen.centre;
            if on_plane.dot(&ex).abs() < half[0] && on_plane.dot(&ey).abs() < half[1] {
                continue;
            }
            let Some(q) = ScreenPoint::measured(0, o, d, frame, i, spec.modulation_hz) else {
                continue;
            };
            if q.distance < crossing + BEHIND_SCREEN_M / along {
                continue;
            }
            points.push(q);
        }
    }
    if points.len() < MIN_KEPT {
        return None;
    }
    // As for the screen, a few bright pixels (a glossy wall's highlight, saturated nearly)
    // must not outweigh the rest.
    cap_weights(&mut points);
    let fit = fit_plane(&points, normal)?;
    if fit.kept.len() < MIN_KEPT || (fit.kept.len() as f64) < MIN_KEPT_SHARE * points.len() as f64 {
        return None;
    }
    let (origin, normal) = with_amplitude_walk(&points, fit.origin, fit.normal)?;
    let mut n = normal.normalize();
    if n.dot(&origin) < 0.0 {
        n = -n;
    }
    let plane = BackgroundPlane {
        normal: n,
        offset: n.dot(&origin),
    };
    (n.iter().all(|c| c.is_finite()) && plane.offset.is_finite()).then_some(plane)
}

/// Gauss-Newton rounds of the plane through `points` with a distance error linear in each
/// pixel's amplitude: a ToF sensor reads bright returns a little off (the amplitude-related
/// phase error), and seen obliquely a wall is brighter on its near side, so that error alone
/// would tilt the plane by about a degree. What separates the two is that the amplitude is
/// not a linear function of where the ray meets the plane: the wall's texture, and the
/// illumination's fall-off, which is radial about the sensor's axis. Each round trims on the
/// residuals of the model with its walk: trimmed against the plain plane, the pixels that
/// read farthest off (the brightest, and the darkest) go first, and the walk left in the
/// rest is the part a tilt can mimic. `points` are every pixel offered; the plain fit's
/// `origin` and `normal` start the rounds. Returns the plane's point and normal, or the
/// plain fit where the amplitude follows the position alone.
fn with_amplitude_walk(
    points: &[ScreenPoint],
    origin: Vector3<f64>,
    normal: Vector3<f64>,
) -> Option<(Vector3<f64>, Vector3<f64>)> {
    let mut amps: Vec<f64> = points.iter().map(|q| q.weight.sqrt()).collect();
    amps.sort_by(f64::total_cmp);
    let reference = *amps.get(amps.len() / 2)?;
    if reference <= 0.0 {
        return None;
    }
    let relative = |q: &ScreenPoint| q.weight.sqrt() / reference - 1.0;
    // The scaled residual of the plane once the walk is taken off the distance read.
    let residual = |q: &ScreenPoint, origin: &Vector3<f64>, normal: &Vector3<f64>, walk: f64| {
        let corrected = ScreenPoint {
            distance: q.distance - walk * relative(q),
            ..*q
        };
        scaled_residual(&corrected, origin, normal)
    };
    let (start_origin, start_normal) = (origin, normal);
    let (mut origin, mut normal, mut walk) = (origin, normal.normalize(), 0.0);
    let mut kept: Vec<&ScreenPoint> = points.iter().collect();
    for round in 0..WALK_ROUNDS {
        if round >= 1 {
            let mut z: Vec<f64> = kept
                .iter()
                .map(|q| residual(q, &origin, &normal, walk).abs())
                .collect();
            z.sort_by(f64::total_cmp);
            let scale = 1.4826 * z[z.len() / 2];
            kept = points
                .iter()
                .filter(|q| residual(q, &origin, &normal, walk).abs() < 3.0 * scale)
                .collect();
            if kept.len() < MIN_KEPT {
                return None;
            }
        }
        let (x, y) = plane_basis(&normal);
        let mut m = nalgebra::Matrix4::<f64>::zeros();
        let mut rhs = nalgebra::Vector4::<f64>::zeros();
        for q in &kept {
            let along = q.ray.dot(&normal);
            if along.abs() < 0.05 {
                continue;
            }
            let g = relative(q);
            let s0 = (origin - q.origin).dot(&normal) / along;
            let crossing = q.origin + q.ray * s0 - origin;
            let v = nalgebra::Vector4::new(crossing.dot(&x), crossing.dot(&y), 1.0, g * along);
            let displacement = (q.distance - walk * g - s0) * along;
            let w = q.capped / (along * along);
            m += v * v.transpose() * w;
            rhs += v * (displacement * w);
        }
        // Where the amplitude follows from the position alone (a wall without texture, lit
        // evenly), the walk and the tilt cannot be told apart: the plane is then left as it
        // was fitted.
        let geometry = m.fixed_view::<3, 3>(0, 0).into_owned().try_inverse()?;
        let cross = m.fixed_view::<3, 1>(0, 3).into_owned();
        let own = m[(3, 3)] - (cross.transpose() * geometry * cross)[(0, 0)];
        if own <= MIN_OWN_AMPLITUDE_SHARE * m[(3, 3)] {
            return Some((start_origin, start_normal));
        }
        let sol = m.try_inverse()? * rhs;
        origin += normal * sol.z;
        normal = (normal - x * sol.x - y * sol.y).normalize();
        walk += sol.w;
    }
    Some((origin, normal))
}

/// What [`level_to_background`] did.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Levelling {
    /// Frames whose screen was turned to the background's tilt.
    pub turned: usize,
    /// The median angle those frames were turned by, radians.
    pub median_turn_rad: f64,
}

/// Turns each frame's screen (`screens[k]`) to the tilt the background's normal in that
/// frame (`walls[k]`) gives it. The background's normal in the screen's frame is the median
/// over the frames whose screen came from its outline's four sides (`outlined[k]`): a frame
/// where they were not all found (the specular highlight over the panel, seen head on) has
/// only its dark pixels' plane, tilted by up to tens of degrees, and takes the wall's tilt
/// without a say in it. Frames without a background plane, and all frames when fewer than
/// [`MIN_FRAMES`] outlined ones show one, are left as they are.
pub fn level_to_background(
    screens: &mut [Option<ScreenInCamera>],
    walls: &[Option<Vector3<f64>>],
    outlined: &[bool],
) -> Levelling {
    let in_screen: Vec<Vector3<f64>> = screens
        .iter()
        .zip(walls)
        .zip(outlined)
        .filter(|(_, o)| **o)
        .filter_map(|((s, w), _)| Some(s.as_ref()?.axes.transpose() * w.as_ref()?))
        .collect();
    if in_screen.len() < MIN_FRAMES {
        return Levelling::default();
    }
    let median = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let wall = Vector3::new(
        median(in_screen.iter().map(|n| n.x).collect()),
        median(in_screen.iter().map(|n| n.y).collect()),
        median(in_screen.iter().map(|n| n.z).collect()),
    );
    if wall.norm() < 1e-6 {
        return Levelling::default();
    }
    let wall = wall.normalize();
    let mut turns = Vec::new();
    for (screen, measured) in screens.iter_mut().zip(walls) {
        let (Some(s), Some(m)) = (screen.as_mut(), measured) else {
            continue;
        };
        let predicted = s.axes * wall;
        let Some(turn) = Rotation3::rotation_between(&predicted, m) else {
            continue;
        };
        s.axes = turn.matrix() * s.axes;
        turns.push(turn.angle());
    }
    Levelling {
        turned: turns.len(),
        median_turn_rad: if turns.is_empty() { 0.0 } else { median(turns) },
    }
}

/// Tracked `poses` turned so that each frame sees the screen from the direction its wall's
/// plane gives ([`level_to_background`]): the screen is the slab's rectangle (`rect`, local
/// `[x0, y0, x1, y1]` on its plane), each frame's screen in its camera is what its pose
/// makes of it, and each frame's sensor is moved about the screen's centre, which stays
/// where that frame's camera sees it. A tracker's rotations drift by tenths of a degree and
/// its positions by millimetres, and once the outline has centred each frame on the screen
/// both are left as an error in the direction the frame sees the screen from; the wall,
/// fitted to thousands of pixels, fixes it frame by frame (measured on a simulated 60-frame
/// Fold4 sweep, `tests/slab.rs`: the frames' tilt spread from 7.0 to 2.2 mrad). Frames
/// without a background plane, or whose wall asks for a turn over [`MAX_TRACKED_TURN_RAD`],
/// keep their pose, and all of them do where fewer than [`MIN_FRAMES`] are levelled or most
/// frames' walls ask too much (a steel or glass wall).
pub fn level_poses_to_background(
    spec: &SensorSpec,
    frames: &[PhaseFrame],
    poses: &[Pose],
    slab: &ScreenSlab,
    rect: [f64; 4],
) -> (Vec<Pose>, Levelling) {
    let local = slab.local_to_world.isometry();
    let centre_local = Vector3::new(0.5 * (rect[0] + rect[2]), 0.5 * (rect[1] + rect[3]), 0.0);
    let size = [rect[2] - rect[0], rect[3] - rect[1]];
    let mut screens: Vec<Option<ScreenInCamera>> = poses
        .iter()
        .map(|pose| {
            let camera_from_local = pose.isometry().inverse() * local;
            let centre = camera_from_local
                .transform_point(&Point3::from(centre_local))
                .coords;
            let axes = camera_from_local
                .rotation
                .to_rotation_matrix()
                .matrix()
                .to_owned();
            // The slab's normal points away from the sensors in front of it.
            (axes.column(2).dot(&centre) > 0.0 && centre.z > 0.0).then_some(ScreenInCamera {
                centre,
                axes,
                size,
            })
        })
        .collect();
    let planes: Vec<Option<BackgroundPlane>> = screens
        .iter()
        .zip(frames)
        .map(|(s, f)| background_plane(spec, f, s.as_ref()?))
        .collect();
    let walls: Vec<Option<Vector3<f64>>> = planes.iter().map(|p| p.map(|p| p.normal)).collect();
    let outlined = vec![true; screens.len()];
    let before = screens.clone();
    let levelling = level_to_background(&mut screens, &walls, &outlined);
    // A turn beyond what tracking can be off by is the wall's fit, not the pose, at fault.
    let mut turns = Vec::new();
    for (s, b) in screens.iter_mut().zip(&before) {
        if let (Some(after), Some(b)) = (s.as_ref(), b) {
            let turn = Rotation3::from_matrix_unchecked(after.axes * b.axes.transpose()).angle();
            if turn > MAX_TRACKED_TURN_RAD {
                *s = Some(*b);
            } else {
                turns.push(turn);
            }
        }
    }
    if turns.len() < MIN_FRAMES || 10 * turns.len() < 9 * levelling.turned {
        return (poses.to_vec(), Levelling::default());
    }
    turns.sort_by(f64::total_cmp);
    let levelling = Levelling {
        turned: turns.len(),
        median_turn_rad: turns[turns.len() / 2],
    };
    let levelled = screens
        .iter()
        .zip(poses)
        .map(|(s, pose)| match s {
            // The sensor in the screen's frame (centred on the rectangle), taken into the
            // world: the screen's centre stays where the frame's camera sees it.
            Some(s) => Pose::from_isometry(
                &(local * Translation3::from(centre_local) * s.sensor_pose().isometry()),
            ),
            None => *pose,
        })
        .collect();
    (levelled, levelling)
}

/// Sets each frame's distance to its screen (`screens[k]`, along the ray to its centre,
/// which the outline fixes) from the background's plane in that frame (`walls[k]`). The
/// screen's centre lies at one distance from the wall in every frame; that distance is the
/// median over the frames of what each frame's outline and wall say it is, and each frame's
/// centre is then moved along its ray to that distance from its own wall. The outline alone
/// gives the range through its size in the image, a few percent off on a dim or textured
/// wall (the screen's edge crosses halfway between panel and wall a pixel early or late),
/// where the wall's plane, fitted to thousands of pixels, puts it within millimetres.
/// Returns the frames moved: none when fewer than [`MIN_FRAMES`] show a wall, and a frame
/// whose move would change its range by more than [`MAX_RANGE_CHANGE`] is left as it was.
pub(crate) fn range_to_background(
    screens: &mut [Option<ScreenInCamera>],
    walls: &[Option<BackgroundPlane>],
) -> usize {
    let mut heights: Vec<f64> = screens
        .iter()
        .zip(walls)
        .filter_map(|(s, w)| {
            let (s, w) = (s.as_ref()?, w.as_ref()?);
            Some(w.offset - w.normal.dot(&s.centre))
        })
        .filter(|h| h.is_finite())
        .collect();
    if heights.len() < MIN_FRAMES {
        return 0;
    }
    heights.sort_by(f64::total_cmp);
    let height = heights[heights.len() / 2];
    let mut moved = 0;
    for (screen, wall) in screens.iter_mut().zip(walls) {
        let (Some(s), Some(w)) = (screen.as_mut(), wall) else {
            continue;
        };
        let along = w.normal.dot(&s.centre);
        if along <= 0.0 {
            continue;
        }
        let factor = (w.offset - height) / along;
        if factor.is_finite() && (factor - 1.0).abs() <= MAX_RANGE_CHANGE {
            s.centre *= factor;
            moved += 1;
        }
    }
    moved
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Matrix3;

    fn screen(tilt: Rotation3<f64>) -> ScreenInCamera {
        ScreenInCamera {
            centre: Vector3::new(0.0, 0.0, 0.6),
            axes: tilt.matrix() * Matrix3::identity(),
            size: [0.15, 0.07],
        }
    }

    #[test]
    fn screens_take_the_tilt_of_a_wall_at_a_fixed_angle_to_them() {
        // The wall is turned 10 degrees about the screen's y axis from the screen; each
        // frame's camera sees both from its own rotation, and each outline's tilt is off
        // by its own few degrees.
        let wall_in_screen = Rotation3::from_axis_angle(&Vector3::y_axis(), 0.17) * Vector3::z();
        let cameras: Vec<Rotation3<f64>> = (0..10)
            .map(|k| {
                Rotation3::from_euler_angles(0.05 * (k as f64 - 4.0), 0.1 - 0.02 * k as f64, 0.0)
            })
            .collect();
        // The outlines' errors about the screen's x and y, spread about zero; frame 4 has no
        // outline, and its dark pixels' plane is 40 degrees off.
        let about_x = [-0.06, -0.04, -0.02, 0.0, 0.7, 0.02, 0.04, 0.06, 0.01, -0.01];
        let about_y = [0.03, -0.05, 0.0, 0.05, 0.0, -0.03, 0.01, -0.01, 0.02, -0.02];
        let errors: Vec<Rotation3<f64>> = about_x
            .iter()
            .zip(&about_y)
            .map(|(&x, &y)| Rotation3::from_euler_angles(x, y, 0.0))
            .collect();
        let outlined: Vec<bool> = (0..10).map(|k| k != 4).collect();
        let mut screens: Vec<Option<ScreenInCamera>> = cameras
            .iter()
            .zip(&errors)
            .map(|(c, e)| Some(screen(e * c)))
            .collect();
        let walls: Vec<Option<Vector3<f64>>> =
            cameras.iter().map(|c| Some(c * wall_in_screen)).collect();
        // Each frame's screen normal taken back into the world: one direction, were the
        // screens right.
        let world_normals = |screens: &[Option<ScreenInCamera>]| -> Vec<Vector3<f64>> {
            screens
                .iter()
                .zip(&cameras)
                .map(|(s, c)| c.inverse() * s.as_ref().expect("screen").axes.column(2).into_owned())
                .collect()
        };
        let spread = |normals: &[Vector3<f64>]| {
            normals
                .iter()
                .flat_map(|a| normals.iter().map(move |b| a.angle(b)))
                .fold(0.0, f64::max)
        };
        let before = spread(&world_normals(&screens));
        assert!(before > 0.6, "the screens disagree by {before} rad");
        let done = level_to_background(&mut screens, &walls, &outlined);
        assert_eq!(done.turned, 10);
        assert!(done.median_turn_rad > 0.02, "{done:?}");
        let after = world_normals(&screens);
        for (k, n) in after.iter().enumerate() {
            // The median over the frames of the outlines' errors is not quite zero, so a
            // common remainder stays; what varied from frame to frame is gone.
            let off = n.angle(&Vector3::z());
            assert!(off < 0.03, "frame {k}: {off} rad from the true normal");
        }
        assert!(
            spread(&after) < before / 5.0,
            "the screens' normals still spread by {} rad in the world (before: {before})",
            spread(&after)
        );
    }

    /// A wall 0.8 m in front of the sensor with unit `normal`, seen by a grid of `columns`
    /// x `rows` rays over 0.8 x 0.6 of the image plane; `read` gives each ray's amplitude and
    /// the distance it reads beyond the wall.
    fn wall_points(
        normal: Vector3<f64>,
        columns: usize,
        rows: usize,
        mut read: impl FnMut(&Vector3<f64>) -> (f64, f64),
    ) -> Vec<ScreenPoint> {
        let origin = Vector3::new(0.0, 0.0, 0.8);
        let mut points = Vec::new();
        for i in 0..columns {
            for j in 0..rows {
                let ray = Vector3::new(
                    -0.4 + 0.8 * i as f64 / (columns - 1) as f64,
                    -0.3 + 0.6 * j as f64 / (rows - 1) as f64,
                    1.0,
                )
                .normalize();
                let (a, beyond) = read(&ray);
                points.push(ScreenPoint {
                    frame: 0,
                    origin: Vector3::zeros(),
                    ray,
                    distance: origin.dot(&normal) / ray.dot(&normal) + beyond,
                    weight: a * a,
                    capped: a * a,
                });
            }
        }
        points
    }

    /// The plain plane through `points` is over 0.3 degrees off the wall's true `normal`, and
    /// the plane fitted with the walk term under 0.1.
    fn assert_walk_fixes_the_tilt(points: &[ScreenPoint], normal: Vector3<f64>) {
        let plain = fit_plane(points, Vector3::z()).expect("a plane");
        let plain_off = plain.normal.angle(&normal).to_degrees();
        let (_, fitted) = with_amplitude_walk(points, plain.origin, plain.normal).expect("a plane");
        let off = fitted.angle(&normal).to_degrees();
        assert!(plain_off > 0.3, "without the walk term {plain_off} deg off");
        assert!(
            off < 0.1,
            "{off} deg off (without the walk term {plain_off})"
        );
    }

    #[test]
    fn a_wall_read_off_where_it_is_bright_keeps_its_tilt() {
        use nirf_tof::seeded_rng::SeededRng;
        // The wall turned 30 degrees about y; its amplitude falls off across the image
        // (brighter on the near side) and varies with its texture, and every pixel reads
        // 20 mm per unit of relative amplitude too far, plus 5 mm of noise.
        let normal = Vector3::new(0.5f64.sin(), 0.0, 0.5f64.cos());
        let mut rng = SeededRng::new(7, &[1]);
        let points = wall_points(normal, 60, 40, |ray| {
            let a = 1000.0 * (1.0 - 0.8 * ray.x) * rng.range(0.6, 1.4);
            (a, 0.02 * (a / 1000.0 - 1.0) + 0.005 * rng.normal())
        });
        assert_walk_fixes_the_tilt(&points, normal);
    }

    #[test]
    fn a_plain_wall_lit_from_the_sensor_keeps_its_tilt() {
        use nirf_tof::seeded_rng::SeededRng;
        // Paper seen 40 degrees off: 2% texture, the illumination falling off radially about
        // the sensor's axis and with the distance, and a walk of 15 mm per unit of relative
        // amplitude. Most of the amplitude follows the position, but not linearly, and that
        // fixes the walk. Noise: 4 mm at the median amplitude, less where brighter.
        let normal = Vector3::new(0.7f64.sin(), 0.0, 0.7f64.cos());
        let mut rng = SeededRng::new(5, &[3]);
        let origin = Vector3::new(0.0, 0.0, 0.8);
        let points = wall_points(normal, 80, 60, |ray| {
            let distance = origin.dot(&normal) / ray.dot(&normal);
            let off_axis = 1.0 - ray.z * ray.z;
            let a = 1000.0 * ray.dot(&normal) * (1.0 - 1.0 * off_axis) / (distance * distance)
                * (1.0 + 0.02 * rng.normal());
            (
                a,
                0.015 * (a / 1000.0 - 1.0) + 0.004 * rng.normal() * (1000.0 / a).sqrt(),
            )
        });
        assert_walk_fixes_the_tilt(&points, normal);
    }

    #[test]
    fn a_wall_without_texture_keeps_its_plain_fit() {
        // The amplitude follows the position alone: the walk term would be the tilt's twin.
        let normal = Vector3::new(0.3f64.sin(), 0.0, 0.3f64.cos());
        let points = wall_points(normal, 30, 20, |ray| (1000.0 * (1.0 - 0.8 * ray.x), 0.0));
        let start = normal + Vector3::new(0.0, 0.01, 0.0);
        let origin = Vector3::new(0.0, 0.0, 0.8);
        let (_, n) = with_amplitude_walk(&points, origin, start).expect("a plane");
        assert!((n - start).norm() < 1e-12, "{n:?} against {start:?}");
    }

    #[test]
    fn too_few_frames_with_a_wall_leave_the_screens_as_they_are() {
        let tilt = Rotation3::from_euler_angles(0.05, 0.0, 0.0);
        // Three frames show the wall, but one has no screen and one no outline.
        let mut screens = vec![
            Some(screen(tilt)),
            Some(screen(tilt)),
            None,
            Some(screen(tilt)),
        ];
        let walls = vec![Some(Vector3::z()); 4];
        let done = level_to_background(&mut screens, &walls, &[true, true, true, false]);
        assert_eq!(done, Levelling::default());
        let s = screens[0].as_ref().expect("screen");
        assert!((s.axes - tilt.matrix()).norm() < 1e-12);
    }

    #[test]
    fn each_frame_takes_its_range_from_its_wall() {
        use nirf_tof::seeded_rng::SeededRng;
        // A wall 0.25 m behind the screen and turned 8 degrees from it; eight sensors see
        // the screen's centre from 0.45 to 0.8 m along their own rays. Each outline puts the
        // centre on the right ray but 8% nearer or farther, at random; one frame's wall fit
        // is far off (it would move its screen by 40%) and one frame shows no wall.
        let wall_normal = Rotation3::from_axis_angle(&Vector3::x_axis(), 0.14) * Vector3::z();
        let wall_point = Vector3::new(0.0, 0.0, 0.25);
        let mut rng = SeededRng::new(3, &[2]);
        let mut truth = Vec::new();
        let mut screens = Vec::new();
        let mut walls = Vec::new();
        for k in 0..8 {
            // The camera at `position` in the screen's frame, looking with rotation `rot`.
            let position = Vector3::new(0.3 * (k as f64 - 3.5) / 3.5, 0.05, -0.6);
            let range = 0.45 + 0.05 * k as f64;
            let position = position.normalize() * range;
            let rot = Rotation3::face_towards(&(-position), &Vector3::y());
            // Camera frame: p_cam = rot^T (p_screen - position).
            let centre = rot.inverse() * (-position);
            let n = rot.inverse() * wall_normal;
            truth.push(centre);
            screens.push(Some(ScreenInCamera {
                centre: centre * (1.0 + 0.08 * rng.range(-1.0, 1.0)),
                axes: rot.inverse().into_inner(),
                size: [0.15, 0.07],
            }));
            let offset = n.dot(&(rot.inverse() * (wall_point - position)));
            walls.push(Some(BackgroundPlane { normal: n, offset }));
        }
        let far_off = walls[5].expect("a wall");
        walls[5] = Some(BackgroundPlane {
            offset: far_off.offset * 1.6,
            ..far_off
        });
        walls[6] = None;
        let before: Vec<Vector3<f64>> = screens.iter().map(|s| s.expect("screen").centre).collect();
        let moved = range_to_background(&mut screens, &walls);
        assert_eq!(
            moved, 6,
            "frames 5 (a wall fit too far off) and 6 (none) stay"
        );
        // Every moved screen ends at one distance from its wall: the same error along the
        // wall's normal in each, the median's, where the outlines alone were 8% off at random.
        let along_error = |k: usize, c: Vector3<f64>| {
            let n = walls[k].map_or(Vector3::z(), |w| w.normal);
            n.dot(&(c - truth[k]))
        };
        let mut common = None;
        let mut before_sq = 0.0;
        for (k, s) in screens.iter().enumerate() {
            let c = s.expect("screen").centre;
            assert!(
                c.normalize().angle(&truth[k].normalize()) < 1e-9,
                "frame {k} left its ray"
            );
            if k == 5 || k == 6 {
                assert_eq!(c, before[k], "frame {k}");
                continue;
            }
            before_sq += along_error(k, before[k]).powi(2);
            let e = along_error(k, c);
            let first = *common.get_or_insert(e);
            assert!(
                (e - first).abs() < 1e-9,
                "frame {k}: {e} m off along the normal, frame 0 {first}"
            );
        }
        let before_rms = (before_sq / 6.0).sqrt();
        let common = common.expect("moved frames");
        assert!(before_rms > 0.02, "{before_rms}");
        assert!(
            common.abs() < 0.4 * before_rms,
            "{common} m against {before_rms} before"
        );
        // With fewer than three frames showing a wall nothing moves.
        let mut two: Vec<Option<ScreenInCamera>> = screens[..2].to_vec();
        let mut shifted = two.clone();
        for s in shifted.iter_mut().flatten() {
            s.centre *= 1.05;
        }
        two.clone_from(&shifted);
        assert_eq!(range_to_background(&mut two, &walls[..2]), 0);
        assert_eq!(two, shifted);
    }
}
