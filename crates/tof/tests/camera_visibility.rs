//! How far a hidden camera stands above the noise over a simulated scan
//! ([`Simulator::camera_visibility`]).

use nirf_tof::scene::{
    CAT_EYE_GAIN_MAX, CAT_EYE_GAIN_MIN, CameraPlacement, PanelPreset, SceneConfig,
};
use nirf_tof::simulate::{SimulationConfig, Simulator};

fn scan(preset: PanelPreset, lens_mm: f64, fov_deg: f64, seed: u64) -> Simulator {
    Simulator::new(SimulationConfig {
        scene: SceneConfig {
            preset,
            cameras: 1,
            placements: vec![CameraPlacement {
                screen_uv: Some([0.3, 0.4]),
                lens_diameter_mm: Some(lens_mm),
                fov_deg: Some(fov_deg),
                depth_mm: None,
            }],
            ..SceneConfig::default()
        },
        seed,
        frames: 40,
        write_noise_free: false,
        ..SimulationConfig::default()
    })
}

/// A phone's 3 mm lens stands well above the noise in part of the sweep (its side lobes),
/// and a lens of a third the diameter (a ninth of the area) less: between a ninth, where
/// the noise is the panel's and the room's, and a third, where it is the camera's own
/// light's shot noise.
#[test]
fn a_phone_camera_stands_above_the_noise_and_a_smaller_lens_less() {
    let big = scan(PanelPreset::Axon40, 3.0, 120.0, 7).camera_visibility();
    let small = scan(PanelPreset::Axon40, 1.0, 120.0, 7).camera_visibility();
    assert_eq!((big.len(), small.len()), (1, 1));
    let (big, small) = (&big[0], &small[0]);
    assert_eq!(big.camera, 0);
    assert!((big.lens_mm - 3.0).abs() < 1e-9, "{big:?}");
    assert!(big.peak_snr > 20.0, "{big:?}");
    assert!(big.frames_over_6 >= 5, "{big:?}");
    assert!(big.frames_over_3 >= big.frames_over_6);
    assert!(big.peak_snr >= big.median_snr);
    let ratio = big.peak_snr / small.peak_snr;
    eprintln!("3 mm: {big:?}\n1 mm: {small:?}");
    assert!((2.5..10.0).contains(&ratio), "{ratio}: {big:?} {small:?}");
}

/// A 1 mm lens behind the 65-inch TV, swept from 2 m, never reaches 6 times the noise of one
/// phase output (the coarse stage's blob threshold), with a cat-eye gain in the upper half
/// of the range: a single frame's detector cannot see it there.
#[test]
fn a_one_millimetre_lens_behind_the_tv_stays_under_the_noise() {
    let v = scan(PanelPreset::Tv65, 1.0, 78.0, 7).camera_visibility();
    assert_eq!(v.len(), 1);
    eprintln!("1 mm behind the TV: {:?}", v[0]);
    let mid = (CAT_EYE_GAIN_MIN * CAT_EYE_GAIN_MAX).sqrt();
    assert!(v[0].retro_gain > mid, "{:?}", v[0]);
    assert!(v[0].peak_snr < 6.0, "{:?}", v[0]);
    assert_eq!(v[0].frames_over_6, 0, "{:?}", v[0]);
    // A 10 mm lens there does stand out.
    let v = scan(PanelPreset::Tv65, 10.0, 140.0, 7).camera_visibility();
    eprintln!("10 mm behind the TV: {:?}", v[0]);
    assert!(v[0].peak_snr > 6.0, "{:?}", v[0]);
}

/// Without a camera there is nothing to measure.
#[test]
fn a_scan_without_a_camera_has_no_visibility() {
    let sim = Simulator::new(SimulationConfig {
        scene: SceneConfig {
            cameras: 0,
            ..SceneConfig::default()
        },
        frames: 4,
        write_noise_free: false,
        ..SimulationConfig::default()
    });
    assert!(sim.camera_visibility().is_empty());
}
