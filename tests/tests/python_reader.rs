//! A simulated bundle is readable by the tools researchers use: a numpy script decodes it and
//! finds the same phase outputs as Rust wrote, in every encoding.

use std::path::Path;

use nirf_tests::run_python;
use nirf_tof::Encoding;
use nirf_tof::simulate::{SimulationConfig, Simulator};

fn simulate(root: &Path, name: &str, encoding: Encoding, seed: u64) -> std::path::PathBuf {
    let mut c = SimulationConfig {
        frames: 3,
        seed,
        encoding,
        ..SimulationConfig::default()
    };
    c.scene.ambient_lux = 550.0;
    let out = root.join(name);
    Simulator::new(c)
        .write(&out, None, &|| {})
        .expect("simulate");
    out
}

#[test]
fn python_reads_what_rust_wrote_in_every_encoding() {
    let dir = tempfile::tempdir().expect("tmp");
    let taps = simulate(dir.path(), "taps", Encoding::Taps4U16Png, 21);
    let phasor = simulate(dir.path(), "phasor", Encoding::PhasorF32Npy, 21);
    let depth = simulate(dir.path(), "depth", Encoding::DepthAmplitudeU16Png, 21);
    let truth = dir.path().join("taps.truth.json");
    let flag = |s: &str| Path::new(s).to_path_buf();
    let args = [
        flag("--taps"),
        taps,
        flag("--phasor"),
        phasor,
        flag("--depth"),
        depth,
        flag("--truth"),
        truth,
    ];
    let refs: Vec<&Path> = args.iter().map(|p| p.as_path()).collect();
    let (ok, stdout, stderr) = run_python("check_bundle.py", &refs);
    assert!(ok, "the Python check failed: {stdout} {stderr}");
    let report: serde_json::Value = serde_json::from_str(stdout.trim()).expect("one JSON object");
    assert_eq!(report["frames"], 3);
    assert_eq!(report["max_abs_diff_phasor"], 0.0);
    assert!(report["max_abs_diff_depth"].as_f64().expect("number") <= 0.0);
    assert_eq!(report["noise_free_shape"], serde_json::json!([286, 352, 3]));
    assert_eq!(report["cameras"], 1);
}

#[test]
fn the_python_check_fails_on_scans_that_differ() {
    let dir = tempfile::tempdir().expect("tmp");
    let taps = simulate(dir.path(), "taps", Encoding::Taps4U16Png, 1);
    let other = simulate(dir.path(), "other", Encoding::PhasorF32Npy, 2);
    let args = [
        Path::new("--taps"),
        taps.as_path(),
        Path::new("--phasor"),
        other.as_path(),
    ];
    let (ok, stdout, _) = run_python("check_bundle.py", &args);
    assert!(!ok, "different seeds must not compare equal: {stdout}");
    let report: serde_json::Value = serde_json::from_str(stdout.trim()).expect("JSON");
    assert!(report["max_abs_diff_phasor"].as_f64().expect("number") > 10.0);
}
