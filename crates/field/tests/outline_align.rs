//! Poses turned to meet the screen's outline: a frame rendered from an exact pose, read with
//! a pose a few tenths of a degree off, is brought back onto the screen.

use nalgebra::{UnitQuaternion, Vector3};
use nirf_field::ScreenSlab;
use nirf_field::outline_align::{align_found_poses, align_to_outline};
use nirf_field::screen_prompt::MaskSeed;
use nirf_field::slab::SlabConfig;
use nirf_tof::{PhaseFrame, Pose, SensorSpec};

/// A 150 x 70 mm dark screen at z = 0 (amplitude 10) on a bright wall (amplitude 400), seen
/// from `pose`.
fn frame(spec: &SensorSpec, pose: &Pose) -> PhaseFrame {
    frame_with_streaks(spec, pose, &[])
}

/// [`frame`], with bright vertical streaks of the panel's pattern (amplitude 900) from top to
/// bottom of the screen over each `[x0, x1]` of `streaks` (metres), as a streak panel shows
/// when the sensor faces those columns. Each pixel is the mean of 4 x 4 samples over its
/// square, so that the pixels along an edge mix both sides as a lens's do.
fn frame_with_streaks(spec: &SensorSpec, pose: &Pose, streaks: &[[f64; 2]]) -> PhaseFrame {
    const SUB: usize = 4;
    let mut f = PhaseFrame::zeros(spec.width, spec.height);
    let iso = pose.isometry();
    let o = iso.translation.vector;
    for i in 0..f.p1.len() {
        let (u, v) = (
            (i % spec.width as usize) as f64,
            (i / spec.width as usize) as f64,
        );
        let mut sum = 0.0;
        for s in 0..SUB * SUB {
            let su = u - 0.5 + ((s % SUB) as f64 + 0.5) / SUB as f64;
            let sv = v - 0.5 + ((s / SUB) as f64 + 0.5) / SUB as f64;
            let rc = spec.intrinsics.ray_camera(su, sv);
            let d = iso.rotation * Vector3::new(rc[0], rc[1], rc[2]);
            let p = o + d * (-o.z / d.z);
            let in_streak = streaks.iter().any(|[x0, x1]| p.x >= *x0 && p.x <= *x1);
            sum += if p.x.abs() <= 0.075 && p.y.abs() <= 0.035 {
                if in_streak { 900.0 } else { 10.0 }
            } else {
                400.0
            };
        }
        let a = (sum / (SUB * SUB) as f64) as f32;
        f.p1[i] = a;
        f.amplitude[i] = a;
    }
    f
}

/// The slab around that screen, in the world frame.
fn phone_slab() -> ScreenSlab {
    ScreenSlab {
        local_to_world: Pose::at([0.0, 0.0, 0.0]),
        min: [-0.085, -0.045, -0.01],
        max: [0.085, 0.045, 0.04],
        plane_scatter_m: 0.0,
        screen_pixels: 0,
        screen: None,
    }
}

/// [`align_to_outline`] of `tracked` onto `frames` over the phone slab's screen, each
/// frame's region sought at the image centre.
fn align_phone(
    spec: &SensorSpec,
    frames: &[PhaseFrame],
    tracked: &[Pose],
) -> (Vec<Pose>, nirf_field::outline_align::AlignReport) {
    align_to_outline(
        spec,
        frames,
        tracked,
        &phone_slab(),
        [-0.075, -0.035, 0.075, 0.035],
        &vec![MaskSeed::Centre; frames.len()],
        &SlabConfig::default(),
    )
}

fn centre_pixel(spec: &SensorSpec, pose: &Pose) -> (f64, f64) {
    let c = pose.world_to_camera(&Vector3::zeros());
    spec.intrinsics.project([c.x, c.y, c.z]).expect("in front")
}

#[test]
fn a_pose_turned_a_few_tenths_of_a_degree_is_brought_back_onto_the_screen() {
    let spec = SensorSpec::nimbus_3d();
    let mut frames = Vec::new();
    let mut exact = Vec::new();
    let mut tracked = Vec::new();
    for (k, x) in [-0.15, 0.0, 0.12].into_iter().enumerate() {
        let pose = Pose::look_at(
            Vector3::new(x, 0.02, -0.6),
            Vector3::new(0.01, -0.005, 0.0),
            Vector3::y(),
            0.0,
        );
        frames.push(frame(&spec, &pose));
        // Tracking that is 0.3 degrees off in pan and 0.2 in tilt.
        let mut iso = pose.isometry();
        let sign = if k % 2 == 0 { 1.0 } else { -1.0 };
        iso.rotation *=
            UnitQuaternion::from_euler_angles(sign * 0.2f64.to_radians(), 0.3f64.to_radians(), 0.0);
        tracked.push(Pose::from_isometry(&iso));
        exact.push(pose);
    }
    let (aligned, report) = align_phone(&spec, &frames, &tracked);
    assert_eq!((report.aligned, report.skipped, report.cut), (3, 0, 0));
    // 0.3 degrees is about 1.5 pixels: the correction found that much.
    assert!(report.median_shift_px > 1.0, "{report:?}");
    for ((a, t), e) in aligned.iter().zip(&tracked).zip(&exact) {
        let (want, before, after) = (
            centre_pixel(&spec, e),
            centre_pixel(&spec, t),
            centre_pixel(&spec, a),
        );
        let miss = |p: (f64, f64)| (p.0 - want.0).hypot(p.1 - want.1);
        assert!(miss(before) > 1.0, "{before:?} vs {want:?}");
        // Within the quantisation of a pixel outline's centroid, and a third of the error.
        assert!(
            miss(after) < 0.4 && miss(after) < miss(before) / 3.0,
            "{after:?} vs {want:?}"
        );
    }
}

#[test]
fn a_frame_without_an_outline_keeps_its_pose() {
    let spec = SensorSpec::nimbus_3d();
    let slab = phone_slab();
    let mut bright = PhaseFrame::zeros(spec.width, spec.height);
    bright.p1.iter_mut().for_each(|x| *x = 400.0);
    bright.amplitude.iter_mut().for_each(|x| *x = 400.0);
    let pose = Pose::at([0.0, 0.0, -0.6]);
    let (aligned, report) = align_to_outline(
        &spec,
        &[bright],
        &[pose],
        &slab,
        [-0.075, -0.035, 0.075, 0.035],
        &[MaskSeed::Centre],
        &SlabConfig::default(),
    );
    assert_eq!((report.aligned, report.skipped), (0, 1));
    assert_eq!(aligned[0], pose);
}

/// Four frames seen from either side of the phone screen, frame 1 showing `streaks`:
/// the frames, their exact poses, and those poses turned 0.3 degrees off in pan and 0.2 in
/// tilt.
fn four_frames_with_streaks_in_frame_1(
    spec: &SensorSpec,
    streaks: &[[f64; 2]],
) -> (Vec<PhaseFrame>, Vec<Pose>, Vec<Pose>) {
    let (mut frames, mut exact, mut off) = (Vec::new(), Vec::new(), Vec::new());
    for (k, x) in [-0.15, -0.05, 0.05, 0.15].into_iter().enumerate() {
        let pose = Pose::look_at(
            Vector3::new(x, 0.02, -0.6),
            Vector3::new(0.01, -0.005, 0.0),
            Vector3::y(),
            0.0,
        );
        let shown: &[[f64; 2]] = if k == 1 { streaks } else { &[] };
        frames.push(frame_with_streaks(spec, &pose, shown));
        let mut iso = pose.isometry();
        iso.rotation *=
            UnitQuaternion::from_euler_angles(0.2f64.to_radians(), 0.3f64.to_radians(), 0.0);
        off.push(Pose::from_isometry(&iso));
        exact.push(pose);
    }
    (frames, exact, off)
}

/// [`four_frames_with_streaks_in_frame_1`], tracked by the poses that are off, and aligned.
/// Returns the exact poses, the tracked ones and their alignment.
fn align_with_streaks_in_frame_1(
    spec: &SensorSpec,
    streaks: &[[f64; 2]],
) -> (
    Vec<Pose>,
    Vec<Pose>,
    Vec<Pose>,
    nirf_field::outline_align::AlignReport,
) {
    let (frames, exact, tracked) = four_frames_with_streaks_in_frame_1(spec, streaks);
    let (aligned, report) = align_phone(spec, &frames, &tracked);
    (exact, tracked, aligned, report)
}

/// How far `pose` puts the screen's centre in the image from where `exact` does, pixels.
fn centre_miss(spec: &SensorSpec, pose: &Pose, exact: &Pose) -> f64 {
    let (got, want) = (centre_pixel(spec, pose), centre_pixel(spec, exact));
    (got.0 - want.0).hypot(got.1 - want.1)
}

/// Asserts that `before` put the screen's centre more than a pixel from where `exact` does
/// and `after` brings it back to under 0.3 pixel.
fn assert_brought_back(spec: &SensorSpec, before: &Pose, after: &Pose, exact: &Pose) {
    assert!(centre_miss(spec, before, exact) > 1.0);
    let miss = centre_miss(spec, after, exact);
    assert!(miss < 0.3, "{miss}");
}

#[test]
fn a_frame_whose_screen_a_bright_streak_cuts_is_aligned_by_its_whole_region() {
    let spec = SensorSpec::nimbus_3d();
    // In frame 1 a streak runs down the screen right of its centre: the dark region around
    // the centre is only the screen's left 70%, and its centroid a quarter of the screen
    // off. The dark part right of the streak joins it, and the streak between them lies
    // inside their convex hull: the whole screen's region.
    let (exact, tracked, aligned, report) = align_with_streaks_in_frame_1(&spec, &[[0.03, 0.045]]);
    assert_eq!(
        (report.aligned, report.cut, report.skipped, report.by_sides),
        (4, 0, 0, 0),
        "{report:?}"
    );
    let miss = |pose: &Pose, exact: &Pose| centre_miss(&spec, pose, exact);
    // Tracked, the frame puts the screen's centre a pixel and a half off; its region puts it
    // back.
    assert_brought_back(&spec, &tracked[1], &aligned[1], &exact[1]);
    for k in [0, 2, 3] {
        assert!(
            miss(&aligned[k], &exact[k]) < miss(&tracked[k], &exact[k]) / 3.0,
            "frame {k}"
        );
    }
}

#[test]
fn a_frame_whose_screen_a_streak_along_a_side_narrows_is_centred_by_its_sides() {
    let spec = SensorSpec::nimbus_3d();
    // A second streak along frame 1's right side moves that side 3 pixels inward, which no
    // hull gives back: the frame's region is too small, the side is dropped and the left
    // one centres the frame alone.
    let (exact, tracked, aligned, report) =
        align_with_streaks_in_frame_1(&spec, &[[0.03, 0.045], [0.068, 0.075]]);
    assert_eq!((report.cut, report.by_sides), (1, 1), "{report:?}");
    assert_brought_back(&spec, &tracked[1], &aligned[1], &exact[1]);
    // Without the streaks, that frame is aligned by its region like the others.
    let (_, _, _, report) = align_with_streaks_in_frame_1(&spec, &[]);
    assert_eq!(
        (report.aligned, report.cut, report.by_sides),
        (4, 0, 0),
        "{report:?}"
    );
}

#[test]
fn the_frames_of_a_scan_without_poses_are_aligned_to_their_whole_region() {
    let spec = SensorSpec::nimbus_3d();
    // A scan without poses: frame 1 (seen head on, a streak cutting its dark region) was
    // placed between its neighbours, and frame 3 from its own outline, a streak or highlight
    // bending it; both views are 0.3 degrees off in pan and 0.2 in tilt.
    let (frames, exact, off) = four_frames_with_streaks_in_frame_1(&spec, &[[0.03, 0.045]]);
    let found = vec![exact[0], off[1], exact[2], off[3]];
    let (aligned, report) = align_found_poses(
        &spec,
        &frames,
        &found,
        &phone_slab(),
        &SlabConfig::default(),
    )
    .expect("aligned");
    assert_eq!(
        (report.aligned, report.cut, report.by_sides),
        (4, 0, 0),
        "{report:?}"
    );
    for k in [1, 3] {
        assert_brought_back(&spec, &found[k], &aligned[k], &exact[k]);
    }
    // The frames whose view was right stay where they were, to a quarter of a pixel (the
    // region's pixels, not the exact outline, place them).
    for k in [0, 2] {
        let miss = centre_miss(&spec, &aligned[k], &exact[k]);
        assert!(miss < 0.25, "frame {k}: {miss}");
    }
    // A second streak along frame 1's right side narrows its region: it is centred by its
    // sides instead, the others being their reference.
    let (frames, exact, off) =
        four_frames_with_streaks_in_frame_1(&spec, &[[0.03, 0.045], [0.068, 0.075]]);
    let found = vec![exact[0], off[1], exact[2], exact[3]];
    let (aligned, report) = align_found_poses(
        &spec,
        &frames,
        &found,
        &phone_slab(),
        &SlabConfig::default(),
    )
    .expect("aligned");
    assert_eq!((report.cut, report.by_sides), (1, 1), "{report:?}");
    assert_brought_back(&spec, &found[1], &aligned[1], &exact[1]);
}
