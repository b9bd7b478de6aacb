//! The screen's plane and outline are found in the data of simulated scans, where the truth
//! is known.

use nalgebra::Vector3;
use nirf_field::slab::{ScreenSlab, SlabConfig};
use nirf_tof::scene::{PanelPreset, WallMaterial};
use nirf_tof::simulate::{SimulationConfig, Simulator};
use nirf_tof::truth::Truth;
use nirf_tof::{Bundle, PhaseFrame, Pose, SensorSpec};

fn scan(
    preset: PanelPreset,
    wall: WallMaterial,
    seed: u64,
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

/// Finds the slab and returns (tilt in degrees, offset of the plane from the screen in m).
fn found(preset: PanelPreset, wall: WallMaterial, seed: u64) -> (f64, f64, ScreenSlab, Truth) {
    let (frames, poses, truth, spec) = scan(preset, wall, seed);
    let slab = ScreenSlab::estimate(&spec, &frames, &poses, &SlabConfig::default())
        .expect("a screen in view");
    let iso = slab.local_to_world.isometry();
    // The truth screen lies in world z = 0, facing -z: the slab's z axis points into it (+z).
    let normal = iso.rotation * Vector3::z();
    let tilt = normal.z.clamp(-1.0, 1.0).acos().to_degrees();
    (tilt, iso.translation.vector.z, slab, truth)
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
        let (tilt, offset, slab, truth) = found(preset, wall, seed);
        eprintln!(
            "{preset} on {wall}: tilt {tilt:.2} deg, offset {:.1} mm, scatter {:.1} mm, {} px",
            offset * 1e3,
            slab.plane_scatter_m * 1e3,
            slab.screen_pixels
        );
        assert!(tilt < 1.5, "{preset}: plane normal off by {tilt} degrees");
        assert!(
            offset.abs() < 0.005,
            "{preset}: plane {offset} m from the screen"
        );
        for c in &truth.screen.corners_m {
            let l = slab.to_local(&Vector3::from(*c));
            for a in 0..2 {
                assert!(
                    l[a] > slab.min[a] && l[a] < slab.max[a],
                    "{preset}: corner {c:?} outside the slab {slab:?}"
                );
            }
        }
        let size = slab.size();
        assert!(
            size[0] < truth.screen.width_m + 0.05 && size[1] < truth.screen.height_m + 0.05,
            "{preset}: slab {size:?} much larger than the screen"
        );
    }
}

#[test]
fn a_screen_without_an_outline_is_refused_rather_than_guessed() {
    // A dark steel wall leaves no brighter background to outline the panel against: the scan
    // is refused with the reason, not fitted wrongly.
    let (frames, poses, _, spec) = scan(PanelPreset::Axon30, WallMaterial::Steel, 4);
    let err = ScreenSlab::estimate(&spec, &frames, &poses, &SlabConfig::default())
        .expect_err("no outline");
    assert!(err.to_string().contains("no screen in view"), "{err}");
}

#[test]
fn a_bundle_with_no_screen_in_view_is_refused() {
    let (mut frames, poses, _, spec) = scan(PanelPreset::Axon40, WallMaterial::Paper, 6);
    for f in &mut frames {
        f.amplitude.iter_mut().for_each(|a| *a = 100.0);
    }
    let err = ScreenSlab::estimate(&spec, &frames, &poses, &SlabConfig::default())
        .expect_err("nothing to fit");
    assert!(err.to_string().contains("no screen in view"), "{err}");
}
