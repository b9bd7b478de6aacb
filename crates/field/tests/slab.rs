//! The screen's plane and outline are found in the data of simulated scans, where the truth
//! is known.

use nalgebra::Vector3;
use nirf_field::pose_init::initial_poses;
use nirf_field::screen_prompt::ScreenPrompt;
use nirf_field::slab::{ScreenSlab, SlabConfig};
use nirf_tof::scene::{PanelPreset, WallMaterial};
use nirf_tof::simulate::{SimulationConfig, Simulator};
use nirf_tof::trajectory::{SweepConfig, TrackingNoise};
use nirf_tof::truth::Truth;
use nirf_tof::{Bundle, PhaseFrame, Pose, SensorSpec};

fn scan(
    preset: PanelPreset,
    wall: WallMaterial,
    seed: u64,
) -> (Vec<PhaseFrame>, Vec<Pose>, Truth, SensorSpec) {
    scan_with(preset, wall, seed, |_| {})
}

/// [`scan`] with the simulation changed by `adjust` first.
fn scan_with(
    preset: PanelPreset,
    wall: WallMaterial,
    seed: u64,
    adjust: impl FnOnce(&mut SimulationConfig),
) -> (Vec<PhaseFrame>, Vec<Pose>, Truth, SensorSpec) {
    let dir = tempfile::tempdir().expect("tmp");
    let mut c = SimulationConfig {
        frames: 60,
        seed,
        write_noise_free: false,
        ..SimulationConfig::default()
    };
    c.scene.preset = preset;
    c.scene.wall = wall;
    adjust(&mut c);
    let out = dir.path().join("scan");
    Simulator::new(c)
        .write(&out, None, &|| {})
        .expect("simulate");
    let bundle = Bundle::open(&out).expect("open");
    let frames = (0..bundle.len())
        .map(|k| bundle.read_phase_frame(k).expect("frame"))
        .collect();
    let poses = bundle
        .manifest()
        .frames
        .iter()
        .map(|f| f.pose.expect("poses"))
        .collect();
    let truth = Truth::read(dir.path().join("scan.truth.json")).expect("truth");
    (frames, poses, truth, bundle.sensor().clone())
}

/// How far the slab is from the truth's screen: (tilt of its normal in degrees, offset of
/// its plane in metres).
fn plane_error(slab: &ScreenSlab) -> (f64, f64) {
    let iso = slab.local_to_world.isometry();
    // The truth screen lies in world z = 0, facing -z: the slab's z axis points into it (+z).
    let normal = iso.rotation * Vector3::z();
    let tilt = normal.z.clamp(-1.0, 1.0).acos().to_degrees();
    (tilt, iso.translation.vector.z)
}

/// Asserts that the slab's plane is within `max_tilt_deg` and `max_offset_m` of the truth's
/// screen, that it holds every corner, and that it is at most `max_excess_m` larger.
fn assert_fits(
    what: &str,
    slab: &ScreenSlab,
    truth: &Truth,
    max_tilt_deg: f64,
    max_offset_m: f64,
    max_excess_m: f64,
) {
    let (tilt, offset) = plane_error(slab);
    eprintln!(
        "{what}: tilt {tilt:.2} deg, offset {:.1} mm, scatter {:.1} mm, {} px, size {:?}",
        offset * 1e3,
        slab.plane_scatter_m * 1e3,
        slab.screen_pixels,
        slab.size()
    );
    assert!(
        tilt < max_tilt_deg,
        "{what}: plane normal off by {tilt} degrees"
    );
    assert!(
        offset.abs() < max_offset_m,
        "{what}: plane {offset} m from the screen"
    );
    for c in &truth.screen.corners_m {
        let l = slab.to_local(&Vector3::from(*c));
        for a in 0..2 {
            assert!(
                l[a] > slab.min[a] && l[a] < slab.max[a],
                "{what}: corner {c:?} outside the slab {slab:?}"
            );
        }
    }
    let size = slab.size();
    assert!(
        size[0] < truth.screen.width_m + max_excess_m
            && size[1] < truth.screen.height_m + max_excess_m,
        "{what}: slab {size:?} much larger than the {} x {} m screen",
        truth.screen.width_m,
        truth.screen.height_m
    );
}

#[test]
fn the_plane_and_outline_of_phone_screens_are_found() {
    for (preset, wall, seed) in [
        (PanelPreset::Axon40, WallMaterial::Paper, 3),
        (PanelPreset::Fold4, WallMaterial::Paper, 4),
        (PanelPreset::Axon40, WallMaterial::Wood, 4),
        (PanelPreset::Axon20, WallMaterial::Cement, 4),
        (PanelPreset::Mix4, WallMaterial::Paper, 4),
    ] {
        let (frames, poses, truth, spec) = scan(preset, wall, seed);
        let slab = ScreenSlab::estimate(&spec, &frames, &poses, &SlabConfig::default())
            .expect("a screen in view");
        assert_fits(
            &format!("{preset} on {wall}"),
            &slab,
            &truth,
            1.5,
            0.005,
            0.05,
        );
    }
}

#[test]
fn a_screen_before_a_steel_or_glass_wall_is_outlined_by_its_depth() {
    // A steel wall returns about as much infrared as the panel, and a glass one passes it
    // to a surface far behind: no frame's border is twice as bright as the screen, so the
    // amplitude outlines nothing. The wall stands 15 to 30 cm behind the screen, and what
    // glass shows a metre farther: the depth outlines it. The steel wall's highlight
    // crosses the panel and biases its depth, as with a corner prompt below: within 3
    // degrees and 6 mm (the slab reaches 1 cm in front and 4 cm behind).
    for (preset, wall, seed) in [
        (PanelPreset::Axon30, WallMaterial::Steel, 4),
        (PanelPreset::Axon40, WallMaterial::Glass, 3),
    ] {
        let (frames, poses, truth, spec) = scan(preset, wall, seed);
        let slab = ScreenSlab::estimate(&spec, &frames, &poses, &SlabConfig::default())
            .expect("the screen outlined in depth");
        assert_fits(
            &format!("{preset} on {wall}"),
            &slab,
            &truth,
            3.0,
            0.006,
            0.05,
        );
    }
}

#[test]
fn the_plane_of_a_screen_translucent_all_over_is_placed_by_its_outline() {
    // The field study's TV passes 30% of the light each way, so its pixels return the wall
    // 8 cm behind it too: their depth alone put the plane 4.9 cm behind the panel (seed 2,
    // exact poses), where the slab would miss the panel and the cameras behind it. The
    // outline, seen from across the sweep, agrees with itself only at the panel's distance.
    // Tracked poses drift by millimetres, which moves the whole slab sideways: their
    // corners are checked against a slab with a 2 cm margin instead of 1 cm.
    for (exact, max_offset_m, margin_m) in [(true, 0.004, 0.01), (false, 0.012, 0.02)] {
        let (frames, poses, truth, spec) =
            scan_with(PanelPreset::Tv65, WallMaterial::Paper, 2, |c| {
                c.scene.cameras = 0;
                if exact {
                    c.tracking = TrackingNoise {
                        position_m: 0.0,
                        orientation_deg: 0.0,
                        position_drift_m: 0.0,
                        orientation_drift_deg: 0.0,
                    };
                }
            });
        let config = SlabConfig {
            margin_m,
            ..SlabConfig::default()
        };
        let slab =
            ScreenSlab::estimate(&spec, &frames, &poses, &config).expect("the TV is in view");
        assert_fits(
            &format!("tv65, exact poses {exact}"),
            &slab,
            &truth,
            1.0,
            max_offset_m,
            0.08,
        );
    }
}

#[test]
fn a_screen_too_large_for_the_view_is_refused_with_what_to_do() {
    // From a metre, the 65-inch TV overflows the sensor's 66 x 56 degree view in every
    // frame: its dark region reaches the image's edge, and there is no outline to fit.
    let (frames, poses, _, spec) = scan_with(PanelPreset::Tv65, WallMaterial::Paper, 2, |c| {
        c.scene.cameras = 0;
        c.sweep = Some(SweepConfig {
            distance_m: 0.9,
            ..SweepConfig::tv()
        });
    });
    let err = ScreenSlab::estimate(&spec, &frames, &poses, &SlabConfig::default())
        .expect_err("the screen does not fit");
    let text = err.to_string();
    // At 0.9 m the panel fills the whole border, so no frame has a brighter surround.
    assert!(
        text.contains("no screen in view")
            && text.contains("frames without a screen mask: in 60: ")
            && text.contains("the screen fills the view")
            && text.contains("sweep from farther away"),
        "{err}"
    );
}

#[test]
fn a_bundle_with_no_screen_in_view_is_refused() {
    let (mut frames, poses, _, spec) = scan(PanelPreset::Axon40, WallMaterial::Paper, 6);
    // A blank view: every pixel returns the same phasor, so neither amplitude nor depth
    // outlines anything.
    for f in &mut frames {
        f.amplitude.iter_mut().for_each(|a| *a = 100.0);
        f.p1.iter_mut().for_each(|p| *p = 100.0);
        f.p2.iter_mut().for_each(|p| *p = 0.0);
    }
    let err = ScreenSlab::estimate(&spec, &frames, &poses, &SlabConfig::default())
        .expect_err("nothing to fit");
    assert!(err.to_string().contains("no screen in view"), "{err}");
}

/// Where the truth's screen corners appear in frame `k`, nudged by a few pixels as an
/// operator's clicks would be.
fn clicked_corners(truth: &Truth, spec: &SensorSpec, pose: &Pose) -> [[f64; 2]; 4] {
    let nudges = [[2.0, -1.5], [-1.0, 2.0], [1.5, 1.0], [-2.0, -1.0]];
    let mut out = [[0.0; 2]; 4];
    for ((c, n), o) in truth.screen.corners_m.iter().zip(nudges).zip(&mut out) {
        let cam = pose.world_to_camera(&Vector3::from(*c));
        let (u, v) = spec
            .intrinsics
            .project([cam.x, cam.y, cam.z])
            .expect("in front");
        *o = [u + n[0], v + n[1]];
    }
    out
}

fn with_prompt(prompt: ScreenPrompt) -> SlabConfig {
    SlabConfig {
        prompt: Some(prompt),
        ..SlabConfig::default()
    }
}

#[test]
fn a_corner_prompt_finds_the_screen_on_a_steel_wall() {
    // The scan outlined in depth above: four approximate corners in one frame stand for the
    // outline as well, and the plane and extent come out as on a bright wall.
    let (frames, poses, truth, spec) = scan(PanelPreset::Axon30, WallMaterial::Steel, 4);
    // Corners listed out of order: the prompt takes them in any order.
    let c = clicked_corners(&truth, &spec, &poses[30]);
    let prompt = ScreenPrompt::Corners {
        frame: 30,
        corners: [c[2], c[0], c[1], c[3]],
    };
    let slab = ScreenSlab::estimate(&spec, &frames, &poses, &with_prompt(prompt))
        .expect("the prompted screen");
    // The steel wall's highlight crosses the panel and biases its depth: within 4 degrees
    // and 6 mm (the slab reaches 1 cm in front and 4 cm behind).
    assert_fits("axon30 on steel, prompted", &slab, &truth, 4.0, 0.006, 0.04);
}

/// The frames as a sensor whose optical axis sits `by` pixels left of the image centre
/// would see them: every image moves right by `by` pixels (the left columns repeat the
/// first and carry no measurement), and the principal point with it.
fn shifted(frames: &[PhaseFrame], spec: &SensorSpec, by: usize) -> (Vec<PhaseFrame>, SensorSpec) {
    let w = spec.width as usize;
    let shift = |v: &[f32]| -> Vec<f32> {
        v.chunks(w)
            .flat_map(|row| (0..w).map(move |u| row[u.saturating_sub(by)]))
            .collect()
    };
    let shift_b = |v: &[bool]| -> Vec<bool> {
        v.chunks(w)
            .flat_map(|row| (0..w).map(move |u| row[u.saturating_sub(by)]))
            .collect()
    };
    // The columns shifted in carry no measurement of their own (copies of the first).
    let shift_valid = |v: &[bool]| -> Vec<bool> {
        v.chunks(w)
            .flat_map(|row| (0..w).map(move |u| u >= by && row[u - by]))
            .collect()
    };
    let out = frames
        .iter()
        .map(|f| PhaseFrame {
            width: f.width,
            height: f.height,
            p1: shift(&f.p1),
            p2: shift(&f.p2),
            amplitude: shift(&f.amplitude),
            saturated: shift_b(&f.saturated),
            valid: shift_valid(&f.valid),
        })
        .collect();
    let mut spec = spec.clone();
    spec.intrinsics.cx += by as f64;
    (out, spec)
}

/// The pixel where `pose` sees the point a third of the way across the truth's panel (from
/// its first corner along both sides), as an operator would click on it.
fn a_third_across(truth: &Truth, pose: &Pose, spec: &SensorSpec) -> [f64; 2] {
    let c = &truth.screen.corners_m;
    let on_screen = Vector3::new(
        c[0][0] + (c[1][0] - c[0][0]) / 3.0,
        c[0][1] + (c[3][1] - c[0][1]) / 3.0,
        c[0][2],
    );
    let cam = pose.world_to_camera(&on_screen);
    let (u, v) = spec
        .intrinsics
        .project([cam.x, cam.y, cam.z])
        .expect("in front");
    [u, v]
}

#[test]
fn a_point_prompt_finds_a_screen_away_from_the_image_centre() {
    let (frames, poses, truth, spec) = scan(PanelPreset::Axon40, WallMaterial::Paper, 3);
    let plain =
        ScreenSlab::estimate(&spec, &frames, &poses, &SlabConfig::default()).expect("plain");
    // Moved 70 pixels right, the screen leaves the image centre, which the finder seeds at
    // without a prompt: whatever it finds there is not the screen.
    let (frames, spec) = shifted(&frames, &spec, 70);
    let unprompted = ScreenSlab::estimate(&spec, &frames, &poses, &SlabConfig::default());
    let matches_plain = |slab: &ScreenSlab| {
        (0..2).all(|a| {
            (slab.min[a] - plain.min[a]).abs() < 2e-3 && (slab.max[a] - plain.max[a]).abs() < 2e-3
        })
    };
    assert!(
        unprompted.as_ref().map_or(true, |s| !matches_plain(s)),
        "{unprompted:?}"
    );
    // A point a third of the way across the panel in frame 10.
    let k = 10;
    let [u, v] = a_third_across(&truth, &poses[k], &spec);
    let pointed = ScreenSlab::estimate(
        &spec,
        &frames,
        &poses,
        &with_prompt(ScreenPrompt::Point {
            frame: k,
            pixel: [u, v],
        }),
    )
    .expect("the pointed screen");
    assert!(matches_plain(&pointed), "{pointed:?} vs {plain:?}");
}

#[test]
fn a_point_prompt_places_a_scan_without_poses_whose_screen_is_off_the_image_centre() {
    let (frames, poses, truth, spec) = scan(PanelPreset::Axon40, WallMaterial::Paper, 3);
    let (centred, centred_report) =
        initial_poses(&spec, &frames, &SlabConfig::default()).expect("placed at the centre");
    // The same scan with the screen 70 pixels right of the image centre, where the
    // unprompted search looks: it does not find the screen the centred scan was placed by.
    let centred_spec = spec.clone();
    let (frames, spec) = shifted(&frames, &spec, 70);
    let same_place = |placed: &[Pose]| {
        let mut d: Vec<f64> = placed
            .iter()
            .zip(&centred)
            .map(|(a, b)| (a.position() - b.position()).norm())
            .collect();
        d.sort_by(f64::total_cmp);
        d[d.len() / 2]
    };
    match initial_poses(&spec, &frames, &SlabConfig::default()) {
        Err(e) => eprintln!("unprompted: {e}"),
        Ok((placed, report)) => {
            let off = same_place(&placed);
            eprintln!("unprompted: {report:?}, median {off:.3} m from the centred placement");
            assert!(
                off > 0.05,
                "unprompted search placed the shifted scan, {off} m off"
            );
        }
    }
    // One click on the panel in frame 40 (where its tracked pose puts a point a third of
    // the way across it): the search starts there and follows the screen through the sweep.
    let k = 40;
    let [u, v] = a_third_across(&truth, &poses[k], &spec);
    let prompt = ScreenPrompt::Point {
        frame: k,
        pixel: [u, v],
    };
    let (placed, report) =
        initial_poses(&spec, &frames, &with_prompt(prompt)).expect("placed from the prompt");
    let off = same_place(&placed);
    // Where each pose puts the screen's corners in the image against where the exact pose
    // puts them, pixels (median over frames and corners).
    let exact: Vec<Pose> = truth.true_poses.iter().map(|p| p.pose).collect();
    let c = &truth.screen.corners_m;
    let corner_error = |placed: &[Pose], spec: &SensorSpec| {
        let project = |pose: &Pose, p: &[f64; 3]| {
            let c = pose.world_to_camera(&Vector3::from(*p));
            spec.intrinsics.project([c.x, c.y, c.z]).expect("in front")
        };
        let mut offs: Vec<f64> = placed
            .iter()
            .zip(&exact)
            .flat_map(|(p, t)| {
                c.iter().map(move |corner| {
                    let (a, b) = (project(p, corner), project(t, corner));
                    (a.0 - b.0).hypot(a.1 - b.1)
                })
            })
            .collect();
        offs.sort_by(f64::total_cmp);
        offs[offs.len() / 2]
    };
    let (px, centred_px) = (
        corner_error(&placed, &spec),
        corner_error(&centred, &centred_spec),
    );
    eprintln!(
        "prompted: {report:?}, median {off:.4} m from the centred placement, corners {px:.2} px \
         off (centred: {centred_report:?}, {centred_px:.2} px)"
    );
    // The shift moves the pixels and the principal point together, so the geometry is the
    // centred scan's; only frames whose outline the shift pushes against the image's edge
    // are lost, and are placed between their neighbours, as are the frames seen near head
    // on (a highlight cuts their dark region short) in both scans.
    assert!(
        report.placed >= 40
            && centred_report.placed >= 50
            && report.placed + report.borrowed == 60
            && centred_report.partial >= 1,
        "{report:?} against {centred_report:?}"
    );
    assert!(
        off < 0.015,
        "median position {off} m from the centred placement"
    );
    assert!(px < 2.0, "corners {px:.2} px off (median)");
    // A prompt in a frame the scan does not have is refused by name.
    let e = initial_poses(
        &spec,
        &frames,
        &with_prompt(ScreenPrompt::Point {
            frame: 60,
            pixel: [u, v],
        }),
    )
    .expect_err("no frame 60");
    assert!(
        e.to_string().contains("frame 60") && e.to_string().contains("60 frames"),
        "{e}"
    );
}

#[test]
fn a_malformed_prompt_is_refused_with_what_is_wrong() {
    let (frames, poses, _, spec) = scan(PanelPreset::Axon40, WallMaterial::Paper, 6);
    let n = frames.len();
    let cases = [
        (
            ScreenPrompt::Point {
                frame: n,
                pixel: [80.0, 60.0],
            },
            format!("frame {n} is out of range: the scan has {n} frames"),
        ),
        (
            ScreenPrompt::Point {
                frame: 0,
                pixel: [400.0, 60.0],
            },
            "is outside frame 0".to_string(),
        ),
        (
            ScreenPrompt::Corners {
                frame: 1,
                corners: [[10.0, 10.0], [50.0, 10.0], [90.0, 10.0], [130.0, 10.0]],
            },
            "the corners of frame 1 enclose 0 square pixels".to_string(),
        ),
    ];
    for (prompt, want) in cases {
        let err = ScreenSlab::estimate(&spec, &frames, &poses, &with_prompt(prompt.clone()))
            .expect_err("refused");
        let text = err.to_string();
        assert!(
            text.contains("screen prompt") && text.contains(&want),
            "{prompt:?}: {text}"
        );
    }
}

/// The spread (median distance from the median, milliradians) of the frames' rotation
/// errors against the truth about the screen's two in-plane axes: what the direction each
/// frame sees a view-dependent panel from is off by, once the sweep's common error is set
/// aside. The truth's screen lies in world z = 0, so its axes are the world's.
fn tilt_spread_mrad(poses: &[Pose], truth: &Truth) -> f64 {
    let errors: Vec<Vector3<f64>> = poses
        .iter()
        .zip(&truth.true_poses)
        .map(|(p, t)| (p.isometry().rotation * t.pose.isometry().rotation.inverse()).scaled_axis())
        .collect();
    let median = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let centre = [
        median(errors.iter().map(|e| e.x).collect()),
        median(errors.iter().map(|e| e.y).collect()),
    ];
    1e3 * median(
        errors
            .iter()
            .map(|e| (e.x - centre[0]).hypot(e.y - centre[1]))
            .collect(),
    )
}

#[test]
fn tracked_poses_take_their_tilt_from_the_wall_and_keep_the_screen_in_view() {
    use nirf_field::outline_align::aligned_poses;
    use nirf_tof::pose_agreement::screen_agreement_px;
    let (frames, tracked, truth, spec) = scan(PanelPreset::Fold4, WallMaterial::Paper, 11);
    let (aligned, _, plain) =
        aligned_poses(&spec, &frames, &tracked, &SlabConfig::default(), 2).expect("aligned");
    assert_eq!(plain.levelled, 0, "levelling is off by default");
    let to_wall = SlabConfig {
        level_to_wall: true,
        ..SlabConfig::default()
    };
    let (levelled, _, report) =
        aligned_poses(&spec, &frames, &tracked, &to_wall, 2).expect("levelled");
    assert_eq!(report.levelled, frames.len(), "{report:?}");
    assert!(
        (0.5..20.0).contains(&report.median_levelling_mrad),
        "{report:?}"
    );
    let (before, after) = (
        tilt_spread_mrad(&aligned, &truth),
        tilt_spread_mrad(&levelled, &truth),
    );
    eprintln!("tilt spread: {before:.2} mrad aligned, {after:.2} mrad levelled");
    assert!(
        after < 0.7 * before,
        "the wall left a tilt spread of {after:.2} mrad, against {before:.2} mrad from the outline alone"
    );
    // The screen stays where each frame sees it.
    let exact: Vec<Pose> = truth.true_poses.iter().map(|t| t.pose).collect();
    let corners: Vec<[f64; 3]> = truth.screen.corners_m.to_vec();
    let agreement = |poses: &[Pose]| {
        screen_agreement_px(&spec.intrinsics, poses, &exact, &corners).expect("agreement")
    };
    let (seen_before, seen_after) = (agreement(&aligned), agreement(&levelled));
    eprintln!("screen agreement: {seen_before:.3} px aligned, {seen_after:.3} px levelled");
    assert!(
        seen_after < seen_before + 0.15,
        "levelling moved the screen in view: {seen_after:.3} px against {seen_before:.3} px"
    );
}

#[test]
fn a_steel_wall_levels_no_tracked_pose() {
    use nirf_field::outline_align::aligned_poses;
    // Steel sends the sensor's light away: its plane, fitted to the few returns, asks most
    // frames for turns no tracker is off by.
    let (frames, tracked, _, spec) = scan(PanelPreset::Axon30, WallMaterial::Steel, 4);
    let (aligned, _, _) =
        aligned_poses(&spec, &frames, &tracked, &SlabConfig::default(), 2).expect("aligned");
    let to_wall = SlabConfig {
        level_to_wall: true,
        ..SlabConfig::default()
    };
    let (levelled, _, report) =
        aligned_poses(&spec, &frames, &tracked, &to_wall, 2).expect("levelled");
    assert_eq!(report.levelled, 0, "{report:?}");
    assert_eq!(levelled, aligned);
}

/// The truth's screen as a rectangle in the slab's frame, `[x0, y0, x1, y1]` local metres.
fn truth_rect(slab: &ScreenSlab, truth: &Truth) -> [f64; 4] {
    let mut rect = [
        f64::INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::NEG_INFINITY,
    ];
    for c in &truth.screen.corners_m {
        let l = slab.to_local(&Vector3::from(*c));
        rect = [
            rect[0].min(l.x),
            rect[1].min(l.y),
            rect[2].max(l.x),
            rect[3].max(l.y),
        ];
    }
    rect
}

/// The median distance from the sensor to the screen's centre over a scan, metres.
fn median_distance(slab: &ScreenSlab, poses: &[Pose]) -> f64 {
    let centre = slab.to_world(&Vector3::zeros());
    let mut d: Vec<f64> = poses
        .iter()
        .map(|p| (p.position() - centre).norm())
        .collect();
    d.sort_by(f64::total_cmp);
    d[d.len() / 2]
}

/// Where the screen's rectangle lies. Under exact poses it lies inside the active area,
/// never beside it (training takes only rays that meet it), by at most the mask's erosion
/// and a pixel of the outline's blur, in pixel footprints at the sweep's distance: the dark
/// outline takes in the bezel, which is as dark as the panel, and erosion and blur take
/// more than the bezel back (1 to 5.5 mm on the phone presets, 0.5 to 2.6 footprints).
/// Under tracked poses, whose drift between frames moves the screen in the tracked frame
/// by millimetres, its size stays within 9 mm of the truth's.
#[test]
fn the_screen_rectangle_lies_just_inside_the_active_area() {
    for (preset, wall, seed) in [
        (PanelPreset::Axon40, WallMaterial::Paper, 3),
        (PanelPreset::Fold4, WallMaterial::Paper, 4),
        (PanelPreset::Axon30, WallMaterial::Paper, 4),
        (PanelPreset::Mix4, WallMaterial::Paper, 4),
        (PanelPreset::Axon20, WallMaterial::Cement, 4),
        (PanelPreset::Axon40, WallMaterial::Paper, 5),
    ] {
        let (frames, tracked, truth, spec) = scan(preset, wall, seed);
        let exact: Vec<Pose> = truth.true_poses.iter().map(|t| t.pose).collect();
        let config = SlabConfig::default();
        let slab = ScreenSlab::estimate(&spec, &frames, &exact, &config).expect("a screen");
        let (found, want) = (slab.screen_rect(config.margin_m), truth_rect(&slab, &truth));
        let footprint_mm = median_distance(&slab, &exact) / spec.intrinsics.fx * 1e3;
        // How far each edge lies inside the truth's, millimetres.
        let inside_mm = [
            found[0] - want[0],
            found[1] - want[1],
            want[2] - found[2],
            want[3] - found[3],
        ]
        .map(|d| d * 1e3);
        let most_mm = (f64::from(config.erode_px) + 1.0) * footprint_mm;
        eprintln!(
            "{preset} on {wall}, seed {seed}, exact poses: edges {inside_mm:.1?} mm inside \
             (a pixel is {footprint_mm:.2} mm; at most {most_mm:.1} mm allowed)"
        );
        for (k, inside) in inside_mm.iter().enumerate() {
            assert!(
                (-0.5..most_mm).contains(inside),
                "{preset} on {wall}, seed {seed}: edge {k} of the screen rectangle {found:?} \
                 lies {inside:.1} mm inside the truth's {want:?}, not -0.5 to {most_mm:.1}"
            );
        }
        let slab = ScreenSlab::estimate(&spec, &frames, &tracked, &config).expect("a screen");
        let found = slab.screen_rect(config.margin_m);
        let size_mm = [
            (found[2] - found[0] - truth.screen.width_m) * 1e3,
            (found[3] - found[1] - truth.screen.height_m) * 1e3,
        ];
        eprintln!("{preset} on {wall}, seed {seed}, tracked poses: size off by {size_mm:.1?} mm");
        for (axis, off) in size_mm.iter().enumerate() {
            assert!(
                off.abs() < 9.0,
                "{preset} on {wall}, seed {seed}: the screen rectangle {found:?} is {off:.1} mm \
                 off the truth's size along axis {axis}"
            );
        }
    }
}
