//! Round trips of every encoding, as a directory and as a tar, and the simulator's promise
//! that the same seed gives the same bytes.

use std::path::Path;

use nirf_tof::bundle::{Bundle, BundleWriter, Encoding, FrameData, Manifest};
use nirf_tof::frame::TapFrame;
use nirf_tof::pose::Pose;
use nirf_tof::seeded_rng::SeededRng;
use nirf_tof::simulate::{SimulationConfig, Simulator};
use nirf_tof::truth::Truth;
use nirf_tof::{PhaseFrame, SensorSpec};

fn small_sensor() -> SensorSpec {
    let mut s = SensorSpec::nimbus_3d();
    s.width = 24;
    s.height = 16;
    s.intrinsics.cx = 11.5;
    s.intrinsics.cy = 7.5;
    s
}

/// Random taps covering the whole 12-bit range, including the saturated top value.
fn random_taps(spec: &SensorSpec, seed: u64) -> TapFrame {
    let mut rng = SeededRng::new(seed, &[]);
    let full = spec.full_scale_counts();
    let taps = (0..spec.pixel_count())
        .map(|i| {
            if i == 3 {
                [full, 0, 17, full]
            } else {
                [0; 4].map(|_| (rng.uniform() * f64::from(full)) as u16)
            }
        })
        .collect();
    TapFrame {
        width: spec.width,
        height: spec.height,
        full_scale: full,
        taps,
    }
}

fn write_bundle(out: &Path, encoding: Encoding, frames: &[TapFrame]) -> Manifest {
    let spec = small_sensor();
    let writer =
        BundleWriter::create(out, spec, encoding, Some("round trip".into())).expect("create");
    let entries = frames
        .iter()
        .enumerate()
        .map(|(k, f)| {
            let pose = Pose::look_at(
                nalgebra::Vector3::new(0.1 * k as f64, 0.0, -0.6),
                nalgebra::Vector3::zeros(),
                nalgebra::Vector3::y(),
                0.0,
            );
            writer
                .write_frame(
                    k as u64,
                    0.1 * k as f64,
                    Some(pose),
                    &FrameData::Taps(f.clone()),
                )
                .expect("write")
        })
        .collect();
    writer.finish(entries).expect("finish")
}

#[test]
fn taps_survive_a_round_trip_exactly_in_a_directory_and_a_tar() {
    let dir = tempfile::tempdir().expect("tmp");
    let frames: Vec<TapFrame> = (0..3).map(|k| random_taps(&small_sensor(), k)).collect();
    for out in [dir.path().join("scan"), dir.path().join("scan.tar")] {
        let written = write_bundle(&out, Encoding::Taps4U16Png, &frames);
        let bundle = Bundle::open(&out).expect("open");
        assert_eq!(bundle.manifest(), &written);
        for (k, f) in frames.iter().enumerate() {
            match bundle.read_frame(k).expect("read") {
                FrameData::Taps(t) => assert_eq!(&t, f),
                other => panic!("expected taps, got {other:?}"),
            }
        }
        let p = bundle.read_phase_frame(0).expect("phase");
        assert!(p.saturated[3] && !p.saturated[4]);
        assert_eq!(p.p1[3], f32::from(frames[0].taps[3][0]) - 17.0);
    }
    assert!(
        !dir.path().join("scan.tar.parts").exists(),
        "the staging directory is removed"
    );
}

#[test]
fn phasors_survive_a_round_trip_exactly() {
    let dir = tempfile::tempdir().expect("tmp");
    let frames: Vec<TapFrame> = (0..2)
        .map(|k| random_taps(&small_sensor(), 10 + k))
        .collect();
    let out = dir.path().join("scan");
    write_bundle(&out, Encoding::PhasorF32Npy, &frames);
    let bundle = Bundle::open(&out).expect("open");
    for (k, f) in frames.iter().enumerate() {
        let want = f.phase_frame();
        let got = bundle.read_phase_frame(k).expect("read");
        assert_eq!(got.p1, want.p1);
        assert_eq!(got.p2, want.p2);
        assert_eq!(got.amplitude, want.amplitude);
    }
}

#[test]
fn depth_and_amplitude_survive_within_their_quantisation() {
    let dir = tempfile::tempdir().expect("tmp");
    let frames: Vec<TapFrame> = (0..2)
        .map(|k| random_taps(&small_sensor(), 20 + k))
        .collect();
    let out = dir.path().join("scan");
    write_bundle(&out, Encoding::DepthAmplitudeU16Png, &frames);
    let bundle = Bundle::open(&out).expect("open");
    let spec = small_sensor();
    let depth_quantum = spec.unambiguous_range_m() / 65535.0;
    for (k, f) in frames.iter().enumerate() {
        let want = f.phase_frame();
        let got = bundle.read_phase_frame(k).expect("read");
        let dw = want.distance_m(spec.modulation_hz);
        let dg = got.distance_m(spec.modulation_hz);
        for i in 0..want.len() {
            if want.amplitude[i] < 1.0 {
                continue;
            }
            assert!(
                (got.amplitude[i] - want.amplitude[i]).abs() <= 0.5,
                "amplitude at {i}"
            );
            let mut dd = (f64::from(dg[i]) - f64::from(dw[i])).abs();
            dd = dd.min(spec.unambiguous_range_m() - dd); // wrapped
            assert!(
                dd <= 0.6 * depth_quantum + 1e-6,
                "depth at {i} off by {dd} m"
            );
        }
    }
}

#[test]
fn extension_keys_are_kept() {
    let dir = tempfile::tempdir().expect("tmp");
    let out = dir.path().join("scan");
    write_bundle(
        &out,
        Encoding::Taps4U16Png,
        &[random_taps(&small_sensor(), 1)],
    );
    let path = out.join("capture.json");
    let mut v: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&path).expect("read")).expect("json");
    v["x_rig"] = serde_json::json!({"operator": "test", "height_m": 1.2});
    v["sensor"]["x_serial"] = serde_json::json!("N3D-0042");
    std::fs::write(&path, serde_json::to_vec(&v).expect("json")).expect("write");
    let bundle = Bundle::open(&out).expect("x_ keys are free");
    assert_eq!(bundle.manifest().extensions["x_rig"]["operator"], "test");
    let again: serde_json::Value =
        serde_json::from_str(&bundle.manifest().to_json()).expect("json");
    assert_eq!(again["x_rig"]["height_m"], 1.2);
}

fn tree_bytes(root: &Path) -> Vec<(String, Vec<u8>)> {
    let mut out = Vec::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(dir) = stack.pop() {
        for e in std::fs::read_dir(&dir).expect("dir") {
            let p = e.expect("entry").path();
            if p.is_dir() {
                stack.push(p);
            } else {
                let rel = p.strip_prefix(root).expect("inside").display().to_string();
                out.push((rel, std::fs::read(&p).expect("read")));
            }
        }
    }
    out.sort();
    out
}

fn small_sim(seed: u64) -> Simulator {
    let mut c = SimulationConfig {
        frames: 4,
        seed,
        ..SimulationConfig::default()
    };
    c.scene.ambient_lux = 550.0;
    c.scene.content = nirf_tof::scene::Content::Video;
    Simulator::new(c)
}

#[test]
fn the_same_seed_gives_the_same_bytes() {
    let dir = tempfile::tempdir().expect("tmp");
    for (name, seed) in [("a", 9), ("b", 9), ("c", 10)] {
        let root = dir.path().join(name);
        std::fs::create_dir_all(&root).expect("mkdir");
        small_sim(seed)
            .write(&root.join("scan"), None, &|| {})
            .expect("simulate");
    }
    let a = tree_bytes(&dir.path().join("a"));
    let b = tree_bytes(&dir.path().join("b"));
    let c = tree_bytes(&dir.path().join("c"));
    assert_eq!(
        a.len(),
        1 + 4 + 4 + 1,
        "manifest, frames, noise-free frames, truth: {:?}",
        a.iter().map(|x| &x.0).collect::<Vec<_>>()
    );
    assert!(a == b, "same seed, different bytes");
    let frame_a = a
        .iter()
        .find(|x| x.0.ends_with("000002.png"))
        .expect("frame");
    let frame_c = c
        .iter()
        .find(|x| x.0.ends_with("000002.png"))
        .expect("frame");
    assert_ne!(frame_a.1, frame_c.1, "another seed must give another scan");
}

#[test]
fn the_truth_and_noise_free_outputs_match_the_scan() {
    let dir = tempfile::tempdir().expect("tmp");
    let sim = small_sim(3);
    let out = dir.path().join("scan");
    let report = sim.write(&out, None, &|| {}).expect("simulate");
    assert_eq!(report.truth, dir.path().join("scan.truth.json"));
    let truth = Truth::read(&report.truth).expect("truth");
    assert_eq!(truth.cameras.len(), 1);
    assert_eq!(truth.true_poses.len(), 4);
    let nf = truth.noise_free.as_deref().expect("noise-free folder");
    let bundle = Bundle::open(&out).expect("open");
    // The noise-free frame is the expected value of the noisy one: close on average.
    let nf_path = dir.path().join(nf).join("000001.npy");
    let arr = nirf_tof::bundle::npy::read(&std::fs::read(&nf_path).expect("npy"), "nf", "f")
        .expect("npy");
    assert_eq!(arr.shape, vec![286, 352, 3]);
    let noisy: PhaseFrame = bundle.read_phase_frame(1).expect("frame");
    let n = noisy.len();
    let mean_clean = (0..n).map(|i| f64::from(arr.data[3 * i])).sum::<f64>() / n as f64;
    let mean_noisy = (0..n).map(|i| f64::from(noisy.p1[i])).sum::<f64>() / n as f64;
    assert!(
        (mean_clean - mean_noisy).abs() < 0.01 * mean_clean.abs().max(10.0),
        "{mean_clean} vs {mean_noisy}"
    );
    // Written poses are the true ones plus tracking noise: close but not equal.
    let (dt, dr) = bundle.manifest().frames[1]
        .pose
        .expect("pose")
        .difference(&truth.true_poses[1].pose);
    assert!(dt > 1e-5 && dt < 0.03 && dr < 2.0, "{dt} m, {dr} deg");
    // The camera lies in the screen's plane region, behind the surface.
    let c = &truth.cameras[0];
    assert!(c.position_m[2] > 0.0 && c.position_m[2] * 1000.0 - c.depth_behind_surface_mm < 1e-9);
}

#[test]
fn scans_without_poses_write_none() {
    let dir = tempfile::tempdir().expect("tmp");
    let mut c = SimulationConfig {
        frames: 2,
        write_poses: false,
        write_noise_free: false,
        ..SimulationConfig::default()
    };
    c.encoding = Encoding::PhasorF32Npy;
    let out = dir.path().join("scan");
    Simulator::new(c)
        .write(&out, Some(&dir.path().join("t.json")), &|| {})
        .expect("simulate");
    let bundle = Bundle::open(&out).expect("open");
    assert!(!bundle.manifest().has_poses());
    assert!(
        Truth::read(dir.path().join("t.json"))
            .expect("truth")
            .noise_free
            .is_none()
    );
    bundle.check_frames().expect("frames decode");
}
