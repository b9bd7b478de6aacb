//! The detector's stages on hand-made screens and views: the per-view homography against
//! exact ray casting, the coarse stage finding a blob that stays put on the screen among
//! ones that move, or beyond a streak that cuts the panel's dark region in two, and the
//! combined filter's per-frame filters and the fine stage's aim search.

use nalgebra::Vector3;
use nirf_detect::DetectConfig;
use nirf_detect::baseline::{
    BaselineConfig, Candidate, combined_filter, frame_candidates, score_anchors, trace_point,
};
use nirf_detect::coarse::{CoarseConfig, View, coarse_stage};
use nirf_detect::detector::{Stages, aim_offsets, best_aim, plain_panel_offsets};
use nirf_detect::grid::ReflectionGrid;
use nirf_detect::screen::Screen;
use nirf_field::ScreenSlab;
use nirf_field::screen_prompt::ScreenHint;
use nirf_tof::phasor::{PhaseOutputs, phase_from_distance};
use nirf_tof::{PhaseFrame, Pose, SensorSpec};

/// A 150 x 70 mm screen in the plane z = 0 of the world, facing -z, with a 10 x 5 grid.
fn phone_screen() -> Screen {
    Screen {
        slab: ScreenSlab {
            local_to_world: Pose::at([0.0, 0.0, 0.0]),
            min: [-0.085, -0.045, -0.01],
            max: [0.085, 0.045, 0.04],
            plane_scatter_m: 0.0,
            screen_pixels: 0,
            screen: None,
        },
        rect: [-0.075, -0.035, 0.075, 0.035],
        grid: ReflectionGrid { rows: 5, cols: 10 },
        median_distance_m: 0.6,
    }
}

fn pose_at(x: f64, y: f64) -> Pose {
    Pose::look_at(
        Vector3::new(x, y, -0.6),
        Vector3::zeros(),
        Vector3::y(),
        0.0,
    )
}

/// Where the ray through pixel (u, v) of `pose` meets the plane z = 0, as screen uv.
fn cast(screen: &Screen, spec: &SensorSpec, pose: &Pose, u: f64, v: f64) -> [f64; 2] {
    let rc = spec.intrinsics.ray_camera(u, v);
    let iso = pose.isometry();
    let d = iso.rotation * Vector3::new(rc[0], rc[1], rc[2]);
    let o = iso.translation.vector;
    let p = o + d * (-o.z / d.z);
    screen.uv_of_local(&p)
}

#[test]
fn each_views_homography_agrees_with_casting_its_pixel_rays_onto_the_plane() {
    let spec = SensorSpec::nimbus_3d();
    let screen = phone_screen();
    for pose in [pose_at(0.0, 0.0), pose_at(0.25, -0.05), pose_at(-0.3, 0.1)] {
        let h = screen.image_to_screen(&spec, &pose).expect("in view");
        for (u, v) in [(175.0, 143.0), (150.0, 130.0), (200.0, 160.0)] {
            let by_h = h.apply([u, v]).expect("finite");
            let by_ray = cast(&screen, &spec, &pose, u, v);
            assert!(
                (by_h[0] - by_ray[0]).abs() < 1e-6 && (by_h[1] - by_ray[1]).abs() < 1e-6,
                "{by_h:?} vs {by_ray:?}"
            );
        }
        // The screen's centre projects to where the homography sends uv (0.5, 0.5).
        let c = screen
            .project_uv(&spec, &pose, [0.5, 0.5], 0.0)
            .expect("in view");
        let back = h.apply(c).expect("finite");
        assert!((back[0] - 0.5).abs() < 1e-9 && (back[1] - 0.5).abs() < 1e-9);
    }
    // Corners are top-left, top-right, bottom-right, bottom-left.
    let corners = screen.corners_world();
    assert_eq!(corners[0], [-0.075, -0.035, 0.0]);
    assert_eq!(corners[2], [0.075, 0.035, 0.0]);
}

/// A view of the plain panel (phase of 0.6 m, amplitude 100 with a deterministic ripple
/// of about 1 count), with bright spots added at screen points.
fn view(slot: usize, pose: Pose, spec: &SensorSpec, screen: &Screen, spots: &[[f64; 2]]) -> View {
    let (w, h) = (spec.width as usize, spec.height as usize);
    let phi = phase_from_distance(0.6, spec.modulation_hz);
    let mut p1 = vec![0.0f32; w * h];
    let mut p2 = vec![0.0f32; w * h];
    for i in 0..w * h {
        let ripple = 1.0 * ((i as f64 * 12.9898 + slot as f64 * 78.233).sin() * 43758.5453).fract();
        let a = 100.0 + ripple;
        p1[i] = (a * phi.cos()) as f32;
        p2[i] = (a * phi.sin()) as f32;
    }
    for uv in spots {
        let px = screen.project_uv(spec, &pose, *uv, 0.0).expect("in view");
        let (u, v) = (px[0].round() as usize, px[1].round() as usize);
        // A 2 x 2 blob four times the panel's return, slightly deeper.
        let phi_c = phase_from_distance(0.603, spec.modulation_hz);
        for (du, dv) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
            let i = (v + dv) * w + u + du;
            p1[i] += (300.0 * phi_c.cos()) as f32;
            p2[i] += (300.0 * phi_c.sin()) as f32;
        }
    }
    View {
        slot,
        pose,
        p1,
        p2,
        valid: vec![true; w * h],
    }
}

#[test]
fn the_coarse_stage_marks_the_cell_of_a_blob_that_stays_put_and_not_ones_that_move() {
    let spec = SensorSpec::nimbus_3d();
    let screen = phone_screen();
    let camera_uv = [0.43, 0.52];
    let views: Vec<View> = (0..12)
        .map(|k| {
            let x = -0.2 + 0.04 * k as f64;
            let pose = pose_at(x, 0.02);
            // The camera shows in slots 3..9 (its visible region); a glint moves with the
            // sensor in every slot.
            let glint = [0.2 + 0.05 * k as f64, 0.3];
            let mut spots = vec![glint];
            if (3..9).contains(&k) {
                spots.push(camera_uv);
            }
            view(k, pose, &spec, &screen, &spots)
        })
        .collect();
    let result = coarse_stage(
        &views,
        &spec,
        &screen,
        &ScreenHint::Centre,
        &CoarseConfig::default(),
    );
    assert_eq!(result.skipped_views, 0);
    assert_eq!(result.suspicious.len(), 1, "{:?}", result.suspicious);
    let cell = &result.suspicious[0];
    assert_eq!(
        cell.cell,
        screen.grid.cell_of(camera_uv).expect("on screen")
    );
    assert_eq!(cell.slots, vec![3, 4, 5, 6, 7, 8]);
    // The centroid of the 2 x 2 blob lies half a pixel (about 1 mm) from its anchor pixel.
    assert!(
        (cell.uv[0] - camera_uv[0]).abs() < 0.015 && (cell.uv[1] - camera_uv[1]).abs() < 0.03,
        "{:?}",
        cell.uv
    );
    // The glint was counted in single slots only.
    assert!(
        result
            .reflections
            .iter()
            .filter(|r| r.cell != cell.cell)
            .count()
            >= 6
    );
}

#[test]
fn a_screen_blob_too_big_for_a_cell_is_never_a_reflection() {
    let spec = SensorSpec::nimbus_3d();
    let screen = phone_screen();
    let pose = pose_at(0.0, 0.0);
    let mut v = view(0, pose, &spec, &screen, &[]);
    // A 6 x 6 pixel bright patch (the specular pattern's size, not a lens's).
    let c = screen
        .project_uv(&spec, &pose, [0.3, 0.5], 0.0)
        .expect("in view");
    let (u0, v0) = (c[0] as usize, c[1] as usize);
    for dv in 0..6 {
        for du in 0..6 {
            let i = (v0 + dv) * spec.width as usize + u0 + du;
            v.p1[i] += 400.0;
        }
    }
    let result = coarse_stage(
        &[v],
        &spec,
        &screen,
        &ScreenHint::Centre,
        &CoarseConfig::default(),
    );
    assert!(result.reflections.is_empty(), "{:?}", result.reflections);
}

/// `view` with the wall around the screen four times as bright as the panel (at 0.65 m),
/// and, when `streak` is given, a vertical band of the panel's pattern three times as
/// bright as the panel between those screen u, from the screen's top to its bottom.
fn view_on_wall(
    slot: usize,
    pose: Pose,
    spec: &SensorSpec,
    screen: &Screen,
    spots: &[[f64; 2]],
    streak: Option<[f64; 2]>,
) -> View {
    let mut v = view(slot, pose, spec, screen, spots);
    let w = spec.width as usize;
    let to_screen = screen.image_to_screen(spec, &pose).expect("in view");
    let wall = phase_from_distance(0.65, spec.modulation_hz);
    for i in 0..v.p1.len() {
        let uv = to_screen
            .apply([(i % w) as f64, (i / w) as f64])
            .expect("finite");
        let inside = (0.0..=1.0).contains(&uv[0]) && (0.0..=1.0).contains(&uv[1]);
        if !inside {
            v.p1[i] = (400.0 * wall.cos()) as f32;
            v.p2[i] = (400.0 * wall.sin()) as f32;
        } else if streak.is_some_and(|[a, b]| (a..=b).contains(&uv[0])) {
            v.p1[i] *= 3.0;
            v.p2[i] *= 3.0;
        }
    }
    v
}

#[test]
fn a_camera_beyond_a_streak_that_cuts_the_dark_screen_in_two_is_still_seen() {
    let spec = SensorSpec::nimbus_3d();
    let screen = phone_screen();
    // The seed (the image's centre) lands right of the streak; the camera is left of it.
    let camera_uv = [0.15, 0.5];
    let run = |streak: Option<[f64; 2]>| {
        let views: Vec<View> = (0..6)
            .map(|k| {
                let pose = pose_at(-0.06 + 0.02 * k as f64, 0.0);
                view_on_wall(k, pose, &spec, &screen, &[camera_uv], streak)
            })
            .collect();
        coarse_stage(
            &views,
            &spec,
            &screen,
            &ScreenHint::Centre,
            &CoarseConfig::default(),
        )
    };
    let camera_cell = screen.grid.cell_of(camera_uv).expect("on screen");
    for streak in [None, Some([0.3, 0.34])] {
        let result = run(streak);
        assert_eq!(result.skipped_views, 0, "streak {streak:?}");
        let cells: Vec<_> = result.suspicious.iter().map(|c| c.cell).collect();
        // Only the camera: the streak is far bigger than a cell, and the wall's edge is
        // outside the screen.
        assert_eq!(cells, vec![camera_cell], "streak {streak:?}");
        assert_eq!(result.suspicious[0].slots, vec![0, 1, 2, 3, 4, 5]);
    }
}

/// A frame of 40 x 30 pixels at 0.5 m with amplitude 100, with patches added.
fn small_frame(
    spec: &SensorSpec,
    patches: &[(usize, usize, usize, usize, f32, f64)],
) -> PhaseFrame {
    let (w, h) = (spec.width as usize, spec.height as usize);
    let mut f = PhaseFrame::zeros(spec.width, spec.height);
    let set = |f: &mut PhaseFrame, i: usize, a: f32, d: f64| {
        let phi = phase_from_distance(d, spec.modulation_hz);
        f.p1[i] = a * phi.cos() as f32;
        f.p2[i] = a * phi.sin() as f32;
        f.amplitude[i] = a;
    };
    for i in 0..w * h {
        set(&mut f, i, 100.0, 0.5);
    }
    for &(u0, v0, pw, ph, a, d) in patches {
        for v in v0..v0 + ph {
            for u in u0..u0 + pw {
                set(&mut f, v * w + u, a, d);
            }
        }
    }
    f
}

fn small_spec() -> SensorSpec {
    let mut spec = SensorSpec::nimbus_3d();
    spec.width = 40;
    spec.height = 30;
    spec.intrinsics.cx = 20.0;
    spec.intrinsics.cy = 15.0;
    spec
}

#[test]
fn the_combined_filter_keeps_small_square_blobs_at_the_local_depth_only() {
    let spec = small_spec();
    let config = BaselineConfig::default();
    let pose = Pose::at([0.0, 0.0, 0.0]);
    let check = |patch: (usize, usize, usize, usize, f32, f64)| {
        let f = small_frame(&spec, &[patch]);
        frame_candidates(&f, 0, &spec, &pose, &config)
    };
    // A 2 x 2 lens return at the surface's depth: kept, where it is.
    let (kept, counts) = check((10, 10, 2, 2, 4000.0, 0.5));
    assert_eq!(kept.len(), 1, "{counts:?}");
    assert!((kept[0].pixel[0] - 10.5).abs() < 1e-9 && (kept[0].pixel[1] - 10.5).abs() < 1e-9);
    assert!((kept[0].distance_m - 0.5).abs() < 1e-3);
    // A 3 x 3 blob has 9 pixels: not below 9, dropped.
    assert!(check((10, 10, 3, 3, 4000.0, 0.5)).0.is_empty());
    // A 1 x 4 streak: |width - height| = 3, dropped.
    let (streak, c) = check((10, 10, 1, 4, 4000.0, 0.5));
    assert!(streak.is_empty() && c.blobs == 1 && c.shape == 0, "{c:?}");
    // A bright spot 5 cm behind the surface around it (a light seen through a gap).
    let (deep, c) = check((10, 10, 2, 2, 4000.0, 0.55));
    assert!(
        deep.is_empty() && c.range == 1 && c.local_depth == 0,
        "{c:?}"
    );
    // Out of range: everything at 2 m.
    let far = {
        let mut f = small_frame(&spec, &[(10, 10, 2, 2, 4000.0, 2.0)]);
        let phi = phase_from_distance(2.0, spec.modulation_hz);
        for i in 0..f.p1.len() {
            if f.amplitude[i] < 200.0 {
                f.p1[i] = 100.0 * phi.cos() as f32;
                f.p2[i] = 100.0 * phi.sin() as f32;
            }
        }
        frame_candidates(&f, 0, &spec, &pose, &config)
    };
    assert!(
        far.0.is_empty() && far.1.shape == 1 && far.1.range == 0,
        "{:?}",
        far.1
    );
    // The distance the filter uses is the phase's.
    let po = PhaseOutputs {
        p1: 100.0 * phase_from_distance(0.5, spec.modulation_hz).cos(),
        p2: 100.0 * phase_from_distance(0.5, spec.modulation_hz).sin(),
    };
    assert!((po.distance_m(spec.modulation_hz) - 0.5).abs() < 1e-9);
}

#[test]
fn the_trace_of_a_point_says_which_filter_stopped_it_in_each_frame() {
    let spec = small_spec();
    let config = BaselineConfig::default();
    // The point a 2 x 2 blob at pixels 10..=11 sees at 0.5 m from the origin.
    let ray = spec.intrinsics.ray_camera(10.5, 10.5);
    let dir = Vector3::new(ray[0], ray[1], ray[2]).normalize() * 0.5;
    let point = [dir.x, dir.y, dir.z];
    let frames = vec![
        // Kept: small, square, at the surface's depth.
        small_frame(&spec, &[(10, 10, 2, 2, 4000.0, 0.5)]),
        // Too large: 3 x 3.
        small_frame(&spec, &[(10, 10, 3, 3, 4000.0, 0.5)]),
        // Off the surface: 5 and 6 cm behind it.
        small_frame(&spec, &[(10, 10, 2, 2, 4000.0, 0.55)]),
        small_frame(&spec, &[(10, 10, 2, 2, 4000.0, 0.56)]),
        // Dim: the frame's brightest spot is elsewhere, 40 times the point's pixel (30 cm
        // behind the surface, so that it joins no anchor).
        small_frame(&spec, &[(30, 20, 2, 2, 4000.0, 0.8)]),
        // Out of view: the sensor has passed the point.
        small_frame(&spec, &[(10, 10, 2, 2, 4000.0, 0.5)]),
    ];
    let mut poses = vec![Pose::at([0.0, 0.0, 0.0]); 5];
    poses.push(Pose::at([0.0, 0.0, 1.0]));
    let run = combined_filter(&frames, &poses, &spec, &config);
    let trace = trace_point(point, &frames, &poses, &spec, &config, &run);
    assert_eq!(trace.in_view, 5);
    let f = trace.fates;
    assert_eq!(
        (f.kept, f.too_large, f.off_surface, f.dim),
        (1, 1, 2, 1),
        "{f:?}"
    );
    assert_eq!((f.not_square, f.out_of_range, f.no_depth), (0, 0, 0));
    assert_eq!(trace.too_large_area, Some(9.0));
    let dim = trace.dim_brightness.expect("a dim frame");
    assert!((dim - 100.0 / 2000.0).abs() < 1e-6, "{dim}");
    // The depth test's offsets are 0, 5 and 6 cm: the median is 5 cm.
    let offset = trace.surface_offset_m.expect("offsets");
    assert!((offset - 0.05).abs() < 1e-3, "{offset}");
    // The three blobs measured 0, 5 and 6 cm beyond the point (the too-large one was
    // stopped before it was measured).
    let range = trace.range_error_m.expect("range");
    assert!((range - 0.05).abs() < 1e-3, "{range}");
    // The one kept blob in view became an anchor at the point, seen once: under the score
    // cut.
    let anchor = trace.anchor.expect("an anchor at the point");
    assert_eq!(anchor.sightings, 1);
    assert!(run.anchors.is_empty() && run.rejected.contains(&anchor));
    // A point nowhere near any anchor has none.
    let elsewhere = trace_point([0.3, 0.2, 0.5], &frames, &poses, &spec, &config, &run);
    assert!(elsewhere.anchor.is_none());
}

#[test]
fn anchors_score_new_positions_and_die_of_sightings_from_too_far_across() {
    let spec = small_spec();
    // LAPD's field-of-view rule, off by default.
    let config = BaselineConfig {
        max_spread_m: Some(0.35),
        ..BaselineConfig::default()
    };
    // A point 0.5 m in front of a sensor that moves along x, seen once per frame.
    let point = [0.0, 0.0, 0.5];
    let seen = |xs: &[f64]| -> (Vec<Candidate>, Vec<Pose>) {
        let poses: Vec<Pose> = xs.iter().map(|&x| Pose::at([x, 0.0, 0.0])).collect();
        let candidates = (0..xs.len())
            .map(|k| Candidate {
                frame: k,
                pixel: [20.0, 15.0],
                distance_m: 0.5,
                position_m: point,
                area: 4,
            })
            .collect();
        (candidates, poses)
    };
    let score = |xs: &[f64], cancels: &[usize]| {
        let (c, p) = seen(xs);
        let (kept, turned): (Vec<_>, Vec<_>) =
            c.into_iter().partition(|c| !cancels.contains(&c.frame));
        let anchors = score_anchors(&kept, &turned, &p, &spec, &config);
        assert_eq!(anchors.len(), 1, "{anchors:?}");
        anchors[0].clone()
    };
    // Seven new positions 2 cm apart after the first: 1 + 7 x 5 = 36, over the cut of 30.
    let moving: Vec<f64> = (0..8).map(|k| 0.02 * k as f64).collect();
    let a = score(&moving, &[]);
    assert!(
        (a.score - 36.0).abs() < 1e-9 && a.sightings == 8 && !a.dead,
        "{a:?}"
    );
    assert!(a.score > config.min_score);
    // Held still (under 5 mm across): nothing learnt, the score stays at 1.
    let still: Vec<f64> = (0..8).map(|k| 0.0005 * k as f64).collect();
    let a = score(&still, &[]);
    assert!((a.score - 1.0).abs() < 1e-9, "{a:?}");
    // Moving towards the point is not across the line of sight: nothing learnt either.
    let (c, _) = seen(&moving);
    let towards: Vec<Pose> = moving
        .iter()
        .map(|&z| Pose::at([0.0, 0.0, z * 0.5]))
        .collect();
    let a = &score_anchors(&c, &[], &towards, &spec, &config)[0];
    assert!((a.score - 1.0).abs() < 1e-9, "{a:?}");
    // Seen from 40 to 55 cm away from the first position: four strikes kill it.
    let wide = [0.0, 0.1, 0.2, 0.3, 0.40, 0.45, 0.50, 0.55];
    let a = score(&wide, &[]);
    assert_eq!(a.strikes, 4);
    assert!(a.dead && (a.score - 1.0).abs() < 1e-9, "{a:?}");
    // Three strikes leave it alive with what it had: 1 + 3 x 5.
    let a = score(&wide[..7], &[]);
    assert!(
        a.strikes == 3 && !a.dead && (a.score - 16.0).abs() < 1e-9,
        "{a:?}"
    );
    // Blobs the CNN's stand-in turned down add no score, but strike.
    let a = score(&moving, &[2, 3, 4]);
    assert!((a.score - 21.0).abs() < 1e-9 && a.sightings == 5, "{a:?}");
    let a = score(&wide, &[4, 5, 6, 7]);
    assert!(a.dead && a.strikes == 4, "{a:?}");
    // Without the rule the wide sweep only scores: 1 + 7 x 5.
    let (c, p) = seen(&wide);
    let a = &score_anchors(&c, &[], &p, &spec, &BaselineConfig::default())[0];
    assert!(
        a.strikes == 0 && !a.dead && (a.score - 36.0).abs() < 1e-9,
        "{a:?}"
    );
}

#[test]
fn bad_combined_filter_settings_are_refused_by_name() {
    assert!(BaselineConfig::default().check().is_ok());
    let refused = |config: BaselineConfig, field: &str| {
        let e = config.check().expect_err(field).to_string();
        assert!(e.contains(&format!("baseline.{field}")), "{e}");
    };
    refused(
        BaselineConfig {
            bright_fraction: 1.5,
            ..BaselineConfig::default()
        },
        "bright_fraction",
    );
    refused(
        BaselineConfig {
            range_m: [1.5, 0.1],
            ..BaselineConfig::default()
        },
        "range_m",
    );
    refused(
        BaselineConfig {
            max_spread_m: Some(0.0),
            ..BaselineConfig::default()
        },
        "max_spread_m",
    );
    refused(
        BaselineConfig {
            min_score: f64::NAN,
            ..BaselineConfig::default()
        },
        "min_score",
    );
    refused(
        BaselineConfig {
            max_area_px: 0,
            ..BaselineConfig::default()
        },
        "max_area_px",
    );
}

#[test]
fn stages_parse_and_unknown_ones_are_named() {
    assert_eq!(
        Stages::parse("s1,s2").expect("both"),
        Stages { s1: true, s2: true }
    );
    assert_eq!(
        Stages::parse("s2").expect("fine"),
        Stages {
            s1: false,
            s2: true
        }
    );
    let e = Stages::parse("s1,s3").expect_err("s3");
    assert!(e.to_string().contains("\"s3\""), "{e}");
    assert!(Stages::parse("").is_err());
}

#[test]
fn a_cell_holds_a_camera_on_a_majority_of_at_least_three_agreeing_slots_and_a_share_of_the_scan() {
    use nirf_detect::detector::{DetectConfig, holds_camera};
    let config = DetectConfig::default();
    assert_eq!(config.min_agreeing_slots, 3);
    // The paper's majority, in a 60-frame scan (the floor is 3 slots).
    assert!(holds_camera(20, 39, 60, &config));
    assert!(!holds_camera(19, 39, 60, &config));
    assert!(!holds_camera(3, 6, 60, &config));
    assert!(holds_camera(3, 5, 60, &config));
    // A majority of a cell seen in 3 slots is 2 agreeing: not enough.
    assert!(!holds_camera(2, 3, 60, &config));
    assert!(holds_camera(3, 3, 60, &config));
    // In 120 frames the floor is 5% of them, 6 slots: 3 of 4 or 5 is not enough.
    assert!(!holds_camera(3, 4, 120, &config));
    assert!(!holds_camera(5, 5, 120, &config));
    assert!(holds_camera(6, 8, 120, &config));
    // 5% of 61 frames is 3.05: rounded up, 4.
    assert!(!holds_camera(3, 3, 61, &config));
    assert!(holds_camera(4, 4, 61, &config));
    // With both floors at 0 the vote is the paper's alone.
    let paper = DetectConfig {
        min_agreeing_slots: 0,
        min_agreeing_share: 0.0,
        ..DetectConfig::default()
    };
    assert!(holds_camera(2, 3, 120, &paper));
    assert!(!holds_camera(2, 4, 120, &paper));
}

#[test]
fn the_aim_search_covers_its_square_nearest_first_and_keeps_off_the_screen_edge() {
    // A 156 x 72 mm screen, 3 mm each way in 0.5 mm steps: 13 x 13 points in the middle.
    let size = [0.156, 0.072];
    let margin = [0.05, 0.1];
    let middle = aim_offsets([0.5, 0.5], 0.003, 0.0005, size, margin);
    assert_eq!(middle.len(), 169);
    assert_eq!(middle[0], [0.0, 0.0]);
    let mm = |o: &[f64; 2]| (o[0] * size[0]).hypot(o[1] * size[1]) * 1e3;
    assert!(middle.windows(2).all(|p| mm(&p[0]) <= mm(&p[1]) + 1e-9));
    let far = middle.iter().map(mm).fold(0.0, f64::max);
    assert!((far - 3.0 * 2f64.sqrt()).abs() < 1e-6, "farthest {far} mm");

    // 2 mm inside the margin along v (0.1 + 0.0278): only 2 mm of the 3 towards the edge.
    let v = 0.1 + 0.002 / size[1];
    let near_top = aim_offsets([0.5, v], 0.003, 0.0005, size, margin);
    assert_eq!(near_top.len(), 13 * 11);
    assert!(near_top.iter().all(|o| v + o[1] >= margin[1] - 1e-12));

    // Already past the margin: no point gets nearer the edge, points further in stay.
    let v = 0.93;
    let past = aim_offsets([0.5, v], 0.003, 0.0005, size, margin);
    assert_eq!(past.len(), 13 * 7);
    assert!(past.iter().all(|o| o[1] <= 1e-12));

    // Off: the point itself only.
    assert_eq!(
        aim_offsets([0.5, 0.5], 0.0, 0.0005, size, margin),
        vec![[0.0, 0.0]]
    );
}

#[test]
fn the_aim_with_the_highest_median_contrast_wins_and_the_nearer_of_equals() {
    let contrasts = vec![
        vec![1.0, 1.1, 1.2],
        // One high outlier does not carry a point: its median is 1.0.
        vec![5.0, 1.0, 0.9],
        vec![1.3, 1.25, 1.1],
        vec![1.25, 1.3, 1.1],
        vec![],
        vec![f64::NAN],
    ];
    assert_eq!(best_aim(&contrasts), Some(2));
    assert_eq!(best_aim(&[vec![], vec![f64::NAN]]), None);
}

#[test]
fn a_bad_aim_search_is_refused_by_name() {
    let ok = DetectConfig::default();
    assert!(ok.check_aim().is_ok());
    let negative = DetectConfig {
        aim_search_m: -0.001,
        ..DetectConfig::default()
    };
    let err = negative
        .check_aim()
        .expect_err("a negative reach is refused")
        .to_string();
    assert!(
        err.contains("aim_search_m") && err.contains("-0.001"),
        "{err}"
    );
    let too_fine = DetectConfig {
        aim_step_m: 0.0001,
        ..DetectConfig::default()
    };
    let err = too_fine
        .check_aim()
        .expect_err("a step giving over 20 steps is refused")
        .to_string();
    assert!(
        err.contains("aim_step_m") && err.contains("0.00015"),
        "{err}"
    );
    let off = DetectConfig {
        aim_search_m: 0.0,
        aim_step_m: 0.0,
        ..DetectConfig::default()
    };
    assert!(off.check_aim().is_ok());
}

#[test]
fn the_plain_panel_beside_a_point_is_read_on_the_screen_only() {
    let (du, dv) = (0.05, 0.1);
    assert_eq!(
        plain_panel_offsets([0.5, 0.5], du, dv),
        vec![[du, 0.0], [-du, 0.0], [0.0, dv], [0.0, -dv]]
    );
    // A bottom-left corner cell keeps the points to its right and above it.
    assert_eq!(
        plain_panel_offsets([0.038, 0.925], du, dv),
        vec![[du, 0.0], [0.0, -dv]]
    );
    assert_eq!(
        plain_panel_offsets([0.97, 0.05], du, dv),
        vec![[-du, 0.0], [0.0, dv]]
    );
    // A point on the screen but nearer its edge than half the offset is dropped too: 0.12
    // less 0.1 is 0.02, under 0.05 from the edge. Along the other axis the point may lie
    // near the edge (u 0.01, moved along v only).
    assert_eq!(
        plain_panel_offsets([0.5, 0.12], du, dv),
        vec![[du, 0.0], [-du, 0.0], [0.0, dv]]
    );
    assert_eq!(
        plain_panel_offsets([0.01, 0.5], du, dv),
        vec![[du, 0.0], [0.0, dv], [0.0, -dv]]
    );
    assert_eq!(
        plain_panel_offsets([0.5, 0.92], du, dv),
        vec![[du, 0.0], [-du, 0.0], [0.0, -dv]]
    );
}
