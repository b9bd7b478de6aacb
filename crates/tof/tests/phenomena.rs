//! One test per phenomenon of `tof-physics.md`: each states what the physics must show and
//! would fail if the simulator got it wrong.

use nalgebra::Vector3;
use nirf_tof::phasor::{PhaseOutputs, Taps4, phase_from_distance};
use nirf_tof::pose::Pose;
use nirf_tof::render::{Phenomena, Renderer};
use nirf_tof::scene::{
    CAT_EYE_GAIN_MAX, CAT_EYE_GAIN_MIN, CameraPlacement, Content, PanelPreset, Protector, Scene,
    SceneConfig, WallMaterial, cat_eye_gain,
};
use nirf_tof::seeded_rng::SeededRng;
use nirf_tof::sensor::{Hdr, SignalImage};
use nirf_tof::{SensorModel, SensorSpec};

const W: usize = 352;

fn nothing() -> Phenomena {
    Phenomena {
        panel_specular: false,
        panel_pattern: false,
        panel_diffuse: false,
        surface_retro: false,
        camera_retro: false,
        window_vignetting: false,
        wall: false,
        protector: false,
        content: false,
        ambient: false,
    }
}

fn scene_with_camera(preset: PanelPreset, uv: [f64; 2], lens_mm: f64, fov: f64) -> Scene {
    let mut scene = Scene::build(
        &SceneConfig {
            preset,
            cameras: 1,
            placements: vec![CameraPlacement {
                screen_uv: Some(uv),
                lens_diameter_mm: Some(lens_mm),
                fov_deg: Some(fov),
                depth_mm: Some(2.0),
            }],
            ..SceneConfig::default()
        },
        11,
    );
    // A camera facing straight out, so that angles are exact.
    scene.cameras[0].axis = [0.0, 0.0, -1.0];
    scene.regions[0].diameter_m = (lens_mm + 1.5) / 1000.0;
    scene
}

fn amplitude(img: &SignalImage, idx: usize) -> f64 {
    img.re[idx].hypot(img.im[idx])
}

fn argmax(img: &SignalImage) -> usize {
    (0..img.re.len())
        .max_by(|&a, &b| amplitude(img, a).total_cmp(&amplitude(img, b)))
        .expect("non-empty image")
}

/// The screen position seen through pixel `idx` from `pose`.
fn pixel_to_screen(scene: &Scene, spec: &SensorSpec, pose: &Pose, idx: usize) -> [f64; 2] {
    let (u, v) = ((idx % W) as f64, (idx / W) as f64);
    let rc = spec.intrinsics.ray_camera(u, v);
    let iso = pose.isometry();
    let d = iso.rotation * Vector3::new(rc[0], rc[1], rc[2]);
    let o = iso.translation.vector;
    let p = o + d * (-o.z / d.z);
    scene.screen_uv(&p)
}

/// A pose at `distance` from `target`, `azimuth_deg` to the right of the screen normal,
/// looking at `target`.
fn pose_around(target: Vector3<f64>, distance: f64, azimuth_deg: f64) -> Pose {
    let a = azimuth_deg.to_radians();
    let eye = target + Vector3::new(distance * a.sin(), 0.0, -distance * a.cos());
    Pose::look_at(eye, target, Vector3::y(), 0.0)
}

fn render(scene: &Scene, phenomena: Phenomena, pose: &Pose) -> SignalImage {
    let spec = SensorSpec::nimbus_3d();
    let model = SensorModel::default();
    let mut r = Renderer::new(scene, &spec, &model);
    r.phenomena = phenomena;
    r.render(pose, 0.0)
}

#[test]
fn the_highlight_moves_with_the_sensor_while_the_camera_stays_put() {
    let scene = scene_with_camera(PanelPreset::Axon40, [0.8, 0.3], 3.0, 120.0);
    let spec = SensorSpec::nimbus_3d();
    let mut cam_uv = Vec::new();
    let mut spot_uv = Vec::new();
    for x in [-0.05, 0.03] {
        let pose = Pose::look_at(
            Vector3::new(x, 0.0, -0.6),
            Vector3::zeros(),
            Vector3::y(),
            0.0,
        );
        let highlight = render(
            &scene,
            Phenomena {
                panel_specular: true,
                ..nothing()
            },
            &pose,
        );
        spot_uv.push(pixel_to_screen(&scene, &spec, &pose, argmax(&highlight)));
        let camera = render(
            &scene,
            Phenomena {
                camera_retro: true,
                ..nothing()
            },
            &pose,
        );
        cam_uv.push(pixel_to_screen(&scene, &spec, &pose, argmax(&camera)));
    }
    let w = scene.panel.width_m;
    // The highlight sits at the foot of the perpendicular: it moves as far as the sensor.
    let moved = (spot_uv[1][0] - spot_uv[0][0]) * w;
    assert!(
        (moved - 0.08).abs() < 0.006,
        "highlight moved {moved} m for an 8 cm step"
    );
    // The camera's return stays on the camera (within a pixel's footprint, ~2.2 mm).
    for uv in &cam_uv {
        let off = ((uv[0] - 0.8) * w).hypot((uv[1] - 0.3) * scene.panel.height_m);
        assert!(off < 0.003, "camera return {off} m from the camera");
    }
}

/// From `pose`: everything but the camera's return, and the camera's return alone (through
/// the protector too when `protector`).
fn rest_and_camera(scene: &Scene, pose: &Pose, protector: bool) -> (SignalImage, SignalImage) {
    let rest = render(
        scene,
        Phenomena {
            camera_retro: false,
            ..Phenomena::default()
        },
        pose,
    );
    let cam = render(
        scene,
        Phenomena {
            camera_retro: true,
            protector,
            ..nothing()
        },
        pose,
    );
    (rest, cam)
}

/// Masking (paper, section 3.2), at both ends of the cat-eye gain's range: head-on, every
/// pixel the camera lights is one the highlight alone already saturates, so the camera only
/// adds to a clipped reading (and the weakest cat eye is a small share of the highlight's
/// light there); 20 degrees off the normal, in a side lobe, the camera outshines everything
/// else at its pixel.
#[test]
fn the_camera_is_masked_in_the_specular_cone_and_visible_in_the_side_lobes() {
    let spec = SensorSpec::nimbus_3d();
    let model = SensorModel::default();
    let full = f64::from(spec.full_scale_counts());
    for gain in [CAT_EYE_GAIN_MIN, CAT_EYE_GAIN_MAX] {
        let mut scene = scene_with_camera(PanelPreset::Axon40, [0.5, 0.5], 3.0, 78.0);
        scene.cameras[0].retro_gain = gain;
        let target = scene.camera_position(&scene.cameras[0]);
        let look = |azimuth: f64| {
            let pose = pose_around(Vector3::new(target.x, target.y, 0.0), 0.6, azimuth);
            rest_and_camera(&scene, &pose, false)
        };
        let (rest, cam) = look(0.0);
        let idx = argmax(&cam);
        let peak = amplitude(&cam, idx);
        let lit: Vec<usize> = (0..cam.re.len())
            .filter(|&i| amplitude(&cam, i) > 0.05 * peak)
            .collect();
        assert!(!lit.is_empty());
        for &i in &lit {
            let taps = model.pixel_taps(&rest, i, &spec, None);
            assert!(
                taps.is_saturated(full),
                "gain {gain}: head-on the highlight alone must clip pixel {i}, which the camera lights: {taps:?}"
            );
        }
        let head_on = peak / amplitude(&rest, idx);
        if gain == CAT_EYE_GAIN_MIN {
            assert!(
                head_on < 0.1,
                "head-on the highlight must swamp the weakest camera: ratio {head_on}"
            );
        }
        let (rest, cam) = look(20.0);
        let idx = argmax(&cam);
        let side = amplitude(&cam, idx) / amplitude(&rest, idx);
        assert!(
            side > 1.5,
            "gain {gain}: in the side lobe the camera must stand out: ratio {side}"
        );
    }
}

#[test]
fn a_surface_filling_a_pixel_falls_as_one_over_d_squared() {
    let scene = scene_with_camera(PanelPreset::Fold4, [0.9, 0.9], 1.0, 78.0);
    let centre = 143 * W + 176;
    let mut amps = Vec::new();
    for d in [0.4, 0.8] {
        let pose = Pose::look_at(
            Vector3::new(0.0, 0.0, -d),
            Vector3::zeros(),
            Vector3::y(),
            0.0,
        );
        let img = render(
            &scene,
            Phenomena {
                panel_diffuse: true,
                ..nothing()
            },
            &pose,
        );
        amps.push(amplitude(&img, centre));
    }
    let ratio = amps[0] / amps[1];
    assert!((ratio - 4.0).abs() < 0.04, "near/far = {ratio}, expected 4");
}

#[test]
fn a_target_smaller_than_a_pixel_falls_as_one_over_d_to_the_fourth() {
    let scene = scene_with_camera(PanelPreset::Axon40, [0.5, 0.5], 1.0, 120.0);
    let c = scene.camera_position(&scene.cameras[0]);
    let mut totals = Vec::new();
    let mut dists = Vec::new();
    for d in [0.4, 0.8] {
        let pose = Pose::look_at(
            Vector3::new(c.x, c.y, -d),
            Vector3::new(c.x, c.y, 0.0),
            Vector3::y(),
            0.0,
        );
        let img = render(
            &scene,
            Phenomena {
                camera_retro: true,
                ..nothing()
            },
            &pose,
        );
        totals.push((0..img.re.len()).map(|i| amplitude(&img, i)).sum::<f64>());
        dists.push((pose.position() - c).norm());
    }
    let expected = (dists[1] / dists[0]).powi(4);
    let ratio = totals[0] / totals[1];
    assert!(
        (ratio / expected - 1.0).abs() < 0.01,
        "near/far = {ratio}, expected {expected}"
    );
}

#[test]
fn the_point_spread_lights_a_small_blob_for_a_sub_pixel_lens() {
    let scene = scene_with_camera(PanelPreset::Axon40, [0.5, 0.5], 1.0, 120.0);
    let c = scene.camera_position(&scene.cameras[0]);
    let pose = Pose::look_at(
        Vector3::new(c.x + 0.1, c.y, -0.6),
        Vector3::new(c.x, c.y, 0.0),
        Vector3::y(),
        0.0,
    );
    let img = render(
        &scene,
        Phenomena {
            camera_retro: true,
            ..nothing()
        },
        &pose,
    );
    let peak = amplitude(&img, argmax(&img));
    let lit = (0..img.re.len())
        .filter(|&i| amplitude(&img, i) > 0.05 * peak)
        .count();
    assert!((2..=16).contains(&lit), "{lit} pixels above 5% of the peak");
}

#[test]
fn saturation_clips_taps_and_biases_the_phase() {
    let spec = SensorSpec::nimbus_3d();
    let model = SensorModel {
        amplitude_walk_m: 0.0,
        ..SensorModel::default()
    };
    let d = 0.6;
    let phi = phase_from_distance(d, spec.modulation_hz);
    let mut signal = SignalImage::zeros(2, 1);
    signal.add_return(0, 3000.0, d, spec.modulation_hz);
    signal.add_return(1, 60_000.0, d, spec.modulation_hz);
    let full = f64::from(spec.full_scale_counts());
    let moderate = model.pixel_taps(&signal, 0, &spec, None);
    let bright = model.pixel_taps(&signal, 1, &spec, None);
    assert!(!moderate.is_saturated(full));
    assert!(bright.is_saturated(full), "{bright:?}");
    assert!((moderate.phase_outputs().phase() - phi).abs() < 1e-9);
    let bias = (bright.phase_outputs().phase() - phi).abs();
    assert!(
        bias > 0.05,
        "a saturated tap must bias the phase, got {bias} rad"
    );
}

#[test]
fn hdr_recovers_a_pixel_that_one_exposure_saturates() {
    let spec = SensorSpec::nimbus_3d();
    let model = SensorModel {
        amplitude_walk_m: 0.0,
        hdr: Some(Hdr { short_ratio: 0.3 }),
        ..SensorModel::default()
    };
    let d = 0.6;
    let mut signal = SignalImage::zeros(1, 1);
    signal.add_return(0, 20_000.0, d, spec.modulation_hz);
    let taps = model.pixel_taps(&signal, 0, &spec, None);
    let out_full = f64::from(((1u32 << model.output_adc_bits(&spec)) - 1) as u16);
    assert_eq!(model.output_adc_bits(&spec), 14);
    assert!(!taps.is_saturated(out_full), "{taps:?}");
    let err = (taps.phase_outputs().phase() - phase_from_distance(d, spec.modulation_hz)).abs();
    assert!(err < 1e-6, "phase error {err}");
    // Amplitude in long-exposure counts: 20000 e- / 4 e-/count.
    assert!((taps.phase_outputs().amplitude() - 5000.0).abs() < 1.0);
}

#[test]
fn bright_returns_read_farther_by_the_amplitude_walk() {
    let spec = SensorSpec::nimbus_3d();
    let model = SensorModel::default();
    let d = 0.6;
    let mut signal = SignalImage::zeros(2, 1);
    signal.add_return(0, 100.0, d, spec.modulation_hz);
    signal.add_return(1, 12_000.0, d, spec.modulation_hz);
    let read = |idx| {
        model
            .pixel_taps(&signal, idx, &spec, None)
            .phase_outputs()
            .distance_m(spec.modulation_hz)
    };
    let dim = read(0) - d;
    let bright = read(1) - d;
    assert!(dim.abs() < 0.001, "dim return off by {dim} m");
    let expected = model.amplitude_walk(12_000.0);
    assert!(
        expected > 0.015 && (bright - expected).abs() < 0.002,
        "bright return off by {bright} m, walk {expected}"
    );
}

/// Predicted variance of one tap in counts: shot noise, read noise, quantisation.
fn tap_variance(model: &SensorModel, electrons: f64) -> f64 {
    let g = model.gain_e_per_count;
    electrons / (g * g) + model.read_noise_e.powi(2) / (g * g) + 1.0 / 12.0
}

#[test]
fn noise_statistics_match_the_model() {
    let spec = SensorSpec::nimbus_3d();
    let model = SensorModel::default();
    let n = 40_000;
    for background in [0.0, 3000.0] {
        let mut signal = SignalImage::zeros(n, 1);
        for i in 0..n {
            signal.add_return(i, 2000.0, 0.9, spec.modulation_hz);
            signal.background_e[i] = background;
        }
        let taps = model.expose(&signal, &spec, &mut SeededRng::new(5, &[background as u64]));
        let p1: Vec<f64> = taps
            .taps
            .iter()
            .map(|t| f64::from(t[0]) - f64::from(t[2]))
            .collect();
        let mean = p1.iter().sum::<f64>() / n as f64;
        let var = p1.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
        let expected = model.pixel_taps(&signal, 0, &spec, None);
        let e_taps = Taps4(
            expected
                .0
                .map(|c| (c - model.black_level_counts) * model.gain_e_per_count),
        );
        let predicted = tap_variance(&model, e_taps.0[0]) + tap_variance(&model, e_taps.0[2]);
        assert!(
            (var / predicted - 1.0).abs() < 0.05,
            "background {background}: var(P1) {var:.2}, model {predicted:.2}"
        );
        let se = (predicted / n as f64).sqrt();
        assert!(
            (mean - expected.phase_outputs().p1).abs() < 4.0 * se,
            "mean {mean}"
        );
    }
}

#[test]
fn ambient_light_adds_noise_but_no_signal() {
    let scene_dark = Scene::build(
        &SceneConfig {
            ambient_lux: 5.0,
            cameras: 0,
            ..SceneConfig::default()
        },
        3,
    );
    let scene_sun = Scene {
        ambient_lux: 2800.0,
        ..scene_dark.clone()
    };
    let pose = Pose::look_at(
        Vector3::new(0.2, 0.0, -0.6),
        Vector3::zeros(),
        Vector3::y(),
        0.0,
    );
    let dark = render(&scene_dark, Phenomena::default(), &pose);
    let sun = render(&scene_sun, Phenomena::default(), &pose);
    assert_eq!(dark.re, sun.re);
    assert_eq!(dark.im, sun.im);
    let wall_px = 10 * W + 10;
    assert!(sun.background_e[wall_px] > 100.0 * dark.background_e[wall_px].max(1.0) / 10.0);
    assert!(sun.background_e[wall_px] > 1000.0);
}

#[test]
fn a_privacy_film_shrinks_the_visible_region() {
    let visible_angles = |protector: Option<Protector>| -> Vec<f64> {
        let mut scene = scene_with_camera(PanelPreset::Axon40, [0.5, 0.5], 3.0, 140.0);
        scene.protector = protector;
        let c = scene.camera_position(&scene.cameras[0]);
        (0..35)
            .map(|k| 2.0 * f64::from(k))
            .filter(|&az| {
                let pose = pose_around(Vector3::new(c.x, c.y, 0.0), 0.6, az);
                let (rest, cam) = rest_and_camera(&scene, &pose, true);
                let idx = argmax(&cam);
                amplitude(&cam, idx) > 0.5 * amplitude(&rest, idx) && amplitude(&cam, idx) > 200.0
            })
            .collect()
    };
    let bare = visible_angles(None);
    let privacy = visible_angles(Protector::parse("privacy-glass").expect("valid"));
    assert!(
        bare.iter().any(|&a| a > 40.0),
        "bare screen visible at {bare:?}"
    );
    assert!(
        !privacy.is_empty(),
        "the camera must stay visible near the normal"
    );
    assert!(
        privacy.iter().all(|&a| a <= 34.0),
        "privacy film visible at {privacy:?}"
    );
    assert!(
        privacy.len() < bare.len(),
        "privacy {privacy:?} vs bare {bare:?}"
    );
}

#[test]
fn double_reflection_adds_two_phasors_at_slightly_different_depths() {
    let scene = scene_with_camera(PanelPreset::Axon40, [0.5, 0.5], 3.0, 120.0);
    let c = scene.camera_position(&scene.cameras[0]);
    let pose = pose_around(Vector3::new(c.x, c.y, 0.0), 0.6, 20.0);
    let surface = render(
        &scene,
        Phenomena {
            surface_retro: true,
            ..nothing()
        },
        &pose,
    );
    let camera = render(
        &scene,
        Phenomena {
            camera_retro: true,
            ..nothing()
        },
        &pose,
    );
    let both = render(
        &scene,
        Phenomena {
            surface_retro: true,
            camera_retro: true,
            ..nothing()
        },
        &pose,
    );
    let idx = argmax(&camera);
    assert!((both.re[idx] - surface.re[idx] - camera.re[idx]).abs() < 1e-6 * amplitude(&both, idx));
    let f = SensorSpec::nimbus_3d().modulation_hz;
    let dist = |img: &SignalImage| {
        PhaseOutputs {
            p1: img.re[idx],
            p2: img.im[idx],
        }
        .distance_m(f)
    };
    let (ds, dc, db) = (dist(&surface), dist(&camera), dist(&both));
    // The camera's return comes from behind the surface (depth plus the path inside it).
    assert!(dc - ds > 0.003, "camera {dc} vs surface {ds}");
    assert!(
        ds < db && db < dc,
        "mixed depth {db} must lie between {ds} and {dc}"
    );
    // The first reflection is the small one.
    assert!(amplitude(&surface, idx) < 0.5 * amplitude(&camera, idx));
}

#[test]
fn each_panel_preset_has_its_own_pattern() {
    let spec = SensorSpec::nimbus_3d();
    let mut images = Vec::new();
    for preset in PanelPreset::PHONES {
        let scene = Scene::build(
            &SceneConfig {
                preset,
                cameras: 0,
                ..SceneConfig::default()
            },
            1,
        );
        let pose = Pose::look_at(
            Vector3::new(-0.012, 0.006, -0.6),
            Vector3::zeros(),
            Vector3::y(),
            0.0,
        );
        let img = render(
            &scene,
            Phenomena {
                panel_specular: true,
                panel_pattern: true,
                ..nothing()
            },
            &pose,
        );
        let diffuse = SensorModel::default().illumination_e_m2 * scene.panel.diffuse_albedo / 0.36;
        // The pattern: where the highlight is at least three times the panel's diffuse return.
        let mask: Vec<bool> = (0..img.re.len())
            .map(|i| amplitude(&img, i) > 3.0 * diffuse)
            .collect();
        let area = mask.iter().filter(|m| **m).count();
        // Vertical against horizontal spread of the pattern, in screen metres.
        let (mut sxx, mut syy, mut n) = (0.0, 0.0, 0.0);
        for (i, _) in mask.iter().enumerate().filter(|(_, m)| **m) {
            let uv = pixel_to_screen(&scene, &spec, &pose, i);
            let (x, y) = (
                (uv[0] - 0.5) * scene.panel.width_m,
                (uv[1] - 0.5) * scene.panel.height_m,
            );
            sxx += x * x;
            syy += y * y;
            n += 1.0;
        }
        images.push((preset, mask, area, (syy / n).sqrt() / (sxx / n).sqrt()));
    }
    let area = |p: PanelPreset| {
        images
            .iter()
            .find(|i| i.0 == p)
            .map(|i| i.2)
            .expect("rendered")
    };
    // AXON40 has the most compact pattern; MIX4 and Fold4 larger ones.
    for p in [
        PanelPreset::Axon20,
        PanelPreset::Axon30,
        PanelPreset::Mix4,
        PanelPreset::Fold4,
    ] {
        assert!(
            area(p) as f64 > 1.3 * area(PanelPreset::Axon40) as f64,
            "{p}: {} vs axon40 {}",
            area(p),
            area(PanelPreset::Axon40)
        );
    }
    assert!(area(PanelPreset::Fold4) > area(PanelPreset::Mix4));
    // No two presets light the same pixels.
    for a in 0..images.len() {
        for b in a + 1..images.len() {
            let (ma, mb) = (&images[a].1, &images[b].1);
            let inter = ma.iter().zip(mb).filter(|(x, y)| **x && **y).count() as f64;
            let union = ma.iter().zip(mb).filter(|(x, y)| **x || **y).count() as f64;
            assert!(
                inter / union < 0.8,
                "{} and {} overlap by {:.2}",
                images[a].0,
                images[b].0,
                inter / union
            );
        }
    }
}

#[test]
fn axon20_and_axon30_have_strong_vertical_streaks() {
    use nirf_tof::scene::lobe::Lobe;
    // Second moments of each lobe over slopes, without the round core.
    let moments = |lobe: &Lobe| {
        let (mut xx, mut yy) = (0.0, 0.0);
        for i in -200..=200 {
            for j in -200..=200 {
                let (ax, ay) = (f64::from(i) * 0.002, f64::from(j) * 0.002);
                let v = lobe.eval(ax, ay);
                xx += v * ax * ax;
                yy += v * ay * ay;
            }
        }
        yy / xx
    };
    for preset in [PanelPreset::Axon20, PanelPreset::Axon30] {
        let r = moments(&preset.panel().lobe);
        assert!(r > 2.0, "{preset}: vertical/horizontal spread {r}");
    }
    let r = moments(&PanelPreset::Mix4.panel().lobe);
    assert!(
        (0.5..2.0).contains(&r),
        "mix4's lattice is not streaky: {r}"
    );
}

#[test]
fn display_content_adds_unmodulated_light_on_the_panel_only() {
    let off = Scene::build(
        &SceneConfig {
            content: Content::Off,
            cameras: 0,
            ambient_lux: 0.0,
            ..SceneConfig::default()
        },
        2,
    );
    let white = Scene {
        content: Content::StaticWhite,
        ..off.clone()
    };
    let pose = Pose::look_at(
        Vector3::new(0.25, 0.0, -0.6),
        Vector3::zeros(),
        Vector3::y(),
        0.0,
    );
    let a = render(&off, Phenomena::default(), &pose);
    let b = render(&white, Phenomena::default(), &pose);
    let centre = 143 * W + 176; // on the panel
    let corner = 5 * W + 5; // on the wall
    assert!(b.background_e[centre] - a.background_e[centre] > 50.0);
    assert_eq!(a.background_e[corner], b.background_e[corner]);
    let (pa, pb) = (amplitude(&a, centre), amplitude(&b, centre));
    assert!(
        (pb - pa).abs() < 0.05 * b.background_e[centre],
        "modulated part stays small: {pa} vs {pb}"
    );
}

#[test]
fn walls_differ_by_material_and_glass_mixes_two_depths() {
    let base = Scene::build(
        &SceneConfig {
            cameras: 0,
            ..SceneConfig::default()
        },
        4,
    );
    let pose = Pose::look_at(
        Vector3::new(0.0, 0.0, -0.6),
        Vector3::zeros(),
        Vector3::y(),
        0.0,
    );
    let f = SensorSpec::nimbus_3d().modulation_hz;
    let mut means = Vec::new();
    for wall in WallMaterial::ALL {
        let scene = Scene {
            wall,
            ..base.clone()
        };
        let img = render(
            &scene,
            Phenomena {
                wall: true,
                ..nothing()
            },
            &pose,
        );
        let px = 40 * W + 40;
        let d = PhaseOutputs {
            p1: img.re[px],
            p2: img.im[px],
        }
        .distance_m(f);
        let plane_d = {
            let rc = SensorSpec::nimbus_3d().intrinsics.ray_camera(40.0, 40.0);
            let n = Vector3::new(rc[0], rc[1], rc[2]).norm();
            (scene.wall_distance_m + 0.6) * n
        };
        if wall == WallMaterial::Glass {
            assert!(
                d > plane_d + 0.3,
                "glass shows the room behind it: {d} vs wall {plane_d}"
            );
        } else {
            assert!((d - plane_d).abs() < 0.002, "{wall}: {d} vs {plane_d}");
        }
        means.push((wall, img.return_e.iter().sum::<f64>()));
    }
    let paper = means[0].1;
    for (wall, total) in &means[1..] {
        assert!(
            (total / paper - 1.0).abs() > 0.1,
            "{wall} returns like paper"
        );
    }
}

/// The cat eye returns far more than a white diffuse disc of its size: the gain is
/// log-uniform over its range, so its median over many scenes is the range's geometric mean,
/// and every camera of every scene draws one inside the range.
#[test]
fn cat_eye_gains_are_log_uniform_and_much_stronger_than_a_diffuse_disc() {
    assert!((cat_eye_gain(0.0) - CAT_EYE_GAIN_MIN).abs() < 1e-9);
    assert!((cat_eye_gain(1.0) - CAT_EYE_GAIN_MAX).abs() < 1e-9);
    let mid = (CAT_EYE_GAIN_MIN * CAT_EYE_GAIN_MAX).sqrt();
    assert!((cat_eye_gain(0.5) - mid).abs() < 1e-9);
    let mut gains: Vec<f64> = (0..400u64)
        .flat_map(|seed| {
            Scene::build(
                &SceneConfig {
                    cameras: 2,
                    ..SceneConfig::default()
                },
                seed,
            )
            .cameras
            .into_iter()
            .map(|c| c.retro_gain)
        })
        .collect();
    assert_eq!(gains.len(), 800);
    assert!(
        gains
            .iter()
            .all(|g| (CAT_EYE_GAIN_MIN..=CAT_EYE_GAIN_MAX).contains(g))
    );
    gains.sort_by(f64::total_cmp);
    // Even the weakest cat eye returns several times what a white diffuse disc does.
    assert!(gains[0] >= 5.0, "weakest gain {}", gains[0]);
    let median = gains[gains.len() / 2];
    assert!(
        (median / mid).ln().abs() < 0.2,
        "median gain {median}, expected about {mid}"
    );
}
