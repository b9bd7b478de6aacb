//! Malformed bundles are refused with an error that names the file, the field and what was
//! expected.

use std::path::{Path, PathBuf};

use nirf_tof::SensorSpec;
use nirf_tof::bundle::{Bundle, BundleWriter, Encoding, FrameData};
use nirf_tof::frame::TapFrame;
use nirf_tof::pose::Pose;
use serde_json::{Value, json};

fn spec() -> SensorSpec {
    let mut s = SensorSpec::nimbus_3d();
    s.width = 8;
    s.height = 6;
    s
}

/// A valid three-frame bundle with poses.
fn valid(dir: &Path, encoding: Encoding) -> PathBuf {
    let out = dir.join("scan");
    let writer = BundleWriter::create(&out, spec(), encoding, None).expect("create");
    let frame = TapFrame {
        width: 8,
        height: 6,
        full_scale: 4095,
        taps: vec![[900, 700, 500, 300]; 48],
    };
    let entries = (0..3)
        .map(|k| {
            writer
                .write_frame(
                    k,
                    0.1 * k as f64,
                    Some(Pose::at([0.0, 0.0, -0.6])),
                    &FrameData::Taps(frame.clone()),
                )
                .expect("write")
        })
        .collect();
    writer.finish(entries).expect("finish");
    out
}

fn edit_manifest(bundle: &Path, f: impl FnOnce(&mut Value)) {
    let path = bundle.join("capture.json");
    let mut v: Value = serde_json::from_slice(&std::fs::read(&path).expect("read")).expect("json");
    f(&mut v);
    std::fs::write(&path, serde_json::to_vec_pretty(&v).expect("json")).expect("write");
}

/// Opens the bundle and reads every frame, returning the error text.
fn refusal(bundle: &Path) -> String {
    match Bundle::open(bundle).and_then(|b| b.check_frames()) {
        Ok(()) => panic!("{} was accepted", bundle.display()),
        Err(e) => e.to_string(),
    }
}

fn assert_names(err: &str, parts: &[&str]) {
    for p in parts {
        assert!(err.contains(p), "error {err:?} does not name {p:?}");
    }
}

#[test]
fn a_missing_frame_file_is_named() {
    let dir = tempfile::tempdir().expect("tmp");
    let b = valid(dir.path(), Encoding::Taps4U16Png);
    std::fs::remove_file(b.join("frames/000001.png")).expect("rm");
    assert_names(
        &refusal(&b),
        &[
            "capture.json",
            "frames[1].file",
            "frames/000001.png",
            "not found",
        ],
    );
}

#[test]
fn a_missing_manifest_is_named() {
    let dir = tempfile::tempdir().expect("tmp");
    let b = valid(dir.path(), Encoding::Taps4U16Png);
    std::fs::remove_file(b.join("capture.json")).expect("rm");
    assert_names(&refusal(&b), &["capture.json", "not found"]);
}

#[test]
fn a_frame_of_the_wrong_size_is_named() {
    let dir = tempfile::tempdir().expect("tmp");
    let b = valid(dir.path(), Encoding::Taps4U16Png);
    let small = nirf_tof::bundle::png16::write(
        &[0u16; 4 * 4 * 4],
        nirf_tof::bundle::png16::Channels::Rgba,
        4,
        4,
    );
    std::fs::write(b.join("frames/000002.png"), small).expect("write");
    assert_names(
        &refusal(&b),
        &[
            "frames/000002.png",
            "frames[2]",
            "image is 4x4, expected 8x6",
        ],
    );
}

#[test]
fn a_frame_of_the_wrong_bit_depth_is_named() {
    let dir = tempfile::tempdir().expect("tmp");
    let b = valid(dir.path(), Encoding::Taps4U16Png);
    let mut out = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut out, 8, 6);
        enc.set_color(png::ColorType::Rgba);
        enc.set_depth(png::BitDepth::Eight);
        enc.write_header()
            .expect("header")
            .write_image_data(&[0u8; 8 * 6 * 4])
            .expect("data");
    }
    std::fs::write(b.join("frames/000000.png"), out).expect("write");
    assert_names(
        &refusal(&b),
        &[
            "frames/000000.png",
            "frames[0]",
            "8-bit RGBA PNG, expected 16-bit RGBA",
            "taps4_u16_png",
        ],
    );
}

#[test]
fn a_truncated_png_is_named() {
    let dir = tempfile::tempdir().expect("tmp");
    let b = valid(dir.path(), Encoding::Taps4U16Png);
    let path = b.join("frames/000001.png");
    let bytes = std::fs::read(&path).expect("read");
    std::fs::write(&path, &bytes[..bytes.len() / 2]).expect("write");
    assert_names(&refusal(&b), &["frames/000001.png", "frames[1]", "PNG"]);
}

#[test]
fn taps_above_the_adc_range_are_named() {
    let dir = tempfile::tempdir().expect("tmp");
    let b = valid(dir.path(), Encoding::Taps4U16Png);
    let mut samples = vec![100u16; 8 * 6 * 4];
    samples[4 * 9 + 2] = 5000;
    let png_bytes =
        nirf_tof::bundle::png16::write(&samples, nirf_tof::bundle::png16::Channels::Rgba, 8, 6);
    std::fs::write(b.join("frames/000001.png"), png_bytes).expect("write");
    assert_names(
        &refusal(&b),
        &[
            "frames/000001.png",
            "tap value 5000 at pixel (1, 1)",
            "4095",
        ],
    );
}

#[test]
fn an_npy_frame_of_the_wrong_shape_is_named() {
    let dir = tempfile::tempdir().expect("tmp");
    let b = valid(dir.path(), Encoding::PhasorF32Npy);
    let bytes = nirf_tof::bundle::npy::write_f32(&[6, 8, 4], &[0.0; 6 * 8 * 4]);
    std::fs::write(b.join("frames/000000.npy"), bytes).expect("write");
    assert_names(
        &refusal(&b),
        &[
            "frames/000000.npy",
            "shape [6, 8, 4]",
            "expected (6, 8, 2) or (6, 8, 3)",
        ],
    );
}

#[test]
fn bad_json_is_named_with_its_position() {
    let dir = tempfile::tempdir().expect("tmp");
    let b = valid(dir.path(), Encoding::Taps4U16Png);
    std::fs::write(
        b.join("capture.json"),
        "{\n  \"format\": \"nirf-capture/1\",\n  \"sensor\": {,\n}",
    )
    .expect("write");
    assert_names(&refusal(&b), &["capture.json", "invalid JSON at line 3"]);
}

#[test]
fn an_unknown_key_is_named_and_x_keys_are_free() {
    let dir = tempfile::tempdir().expect("tmp");
    let b = valid(dir.path(), Encoding::Taps4U16Png);
    edit_manifest(&b, |v| v["fromat"] = json!("nirf-capture/1"));
    assert_names(
        &refusal(&b),
        &["capture.json", "fromat", "unknown key", "top level"],
    );
    let b2 = dir.path().join("second");
    std::fs::create_dir_all(&b2).expect("mkdir");
    let b2 = valid(&b2, Encoding::Taps4U16Png);
    edit_manifest(&b2, |v| {
        v["frames"][1]["pose"]["positon_m"] = json!([0, 0, 0])
    });
    assert_names(&refusal(&b2), &["frames[1].pose.positon_m", "unknown key"]);
}

#[test]
fn mixed_present_and_absent_poses_are_named() {
    let dir = tempfile::tempdir().expect("tmp");
    let b = valid(dir.path(), Encoding::Taps4U16Png);
    edit_manifest(&b, |v| {
        v["frames"][2]
            .as_object_mut()
            .expect("object")
            .remove("pose");
    });
    assert_names(
        &refusal(&b),
        &["frames[2].pose", "absent", "every frame or for none"],
    );
}

#[test]
fn a_non_unit_quaternion_is_named() {
    let dir = tempfile::tempdir().expect("tmp");
    let b = valid(dir.path(), Encoding::Taps4U16Png);
    edit_manifest(&b, |v| {
        v["frames"][1]["pose"]["orientation_xyzw"] = json!([0.0, 0.0, 0.0, 0.9])
    });
    assert_names(
        &refusal(&b),
        &[
            "frames[1].pose.orientation_xyzw",
            "norm 0.900000",
            "unit quaternion",
        ],
    );
}

#[test]
fn a_decreasing_index_is_named() {
    let dir = tempfile::tempdir().expect("tmp");
    let b = valid(dir.path(), Encoding::Taps4U16Png);
    edit_manifest(&b, |v| v["frames"][2]["index"] = json!(1));
    assert_names(
        &refusal(&b),
        &[
            "frames[2].index",
            "is 1, expected greater than frames[1].index = 1",
        ],
    );
}

#[test]
fn a_decreasing_time_is_named() {
    let dir = tempfile::tempdir().expect("tmp");
    let b = valid(dir.path(), Encoding::Taps4U16Png);
    edit_manifest(&b, |v| v["frames"][1]["time_s"] = json!(5.0));
    assert_names(
        &refusal(&b),
        &["frames[2].time_s", "expected at least frames[1].time_s = 5"],
    );
}

#[test]
fn wrong_types_formats_and_encodings_are_named() {
    type Edit = Box<dyn Fn(&mut Value)>;
    let cases: Vec<(Edit, Vec<&str>)> = vec![
        (
            Box::new(|v: &mut Value| v["format"] = json!("nirf-capture/2")),
            vec!["format", "expected \"nirf-capture/1\""],
        ),
        (
            Box::new(|v: &mut Value| v["frames"][0]["time_s"] = json!("soon")),
            vec!["frames[0].time_s", "invalid type"],
        ),
        (
            Box::new(|v: &mut Value| v["encoding"] = json!("jpeg")),
            vec!["encoding", "jpeg"],
        ),
        (
            Box::new(|v: &mut Value| v["sensor"]["intrinsics"]["fx"] = json!(-3.0)),
            vec!["sensor.intrinsics.fx", "positive"],
        ),
        (
            Box::new(|v: &mut Value| v["sensor"]["adc_bits"] = json!(20)),
            vec!["sensor.adc_bits", "1..=16"],
        ),
        (
            Box::new(|v: &mut Value| v["frames"] = json!([])),
            vec!["frames", "at least one frame"],
        ),
        (
            Box::new(|v: &mut Value| v["frames"][1]["file"] = json!("../../etc/passwd.png")),
            vec!["frames[1].file", "leaves the bundle"],
        ),
        (
            Box::new(|v: &mut Value| v["frames"][1]["file"] = json!("frames/000000.png")),
            vec!["frames[1].file", "earlier frame"],
        ),
        (
            Box::new(|v: &mut Value| v["frames"][0]["file"] = json!("frames/000000.npy")),
            vec!["frames[0].file", "expected a .png file"],
        ),
    ];
    for (k, (edit, parts)) in cases.into_iter().enumerate() {
        let dir = tempfile::tempdir().expect("tmp");
        let b = valid(dir.path(), Encoding::Taps4U16Png);
        edit_manifest(&b, edit);
        let err = refusal(&b);
        assert!(err.starts_with("capture.json: "), "case {k}: {err}");
        assert_names(&err, &parts);
    }
}

#[test]
fn a_truncated_tar_is_named() {
    let dir = tempfile::tempdir().expect("tmp");
    let out = dir.path().join("scan.tar");
    let writer = BundleWriter::create(&out, spec(), Encoding::Taps4U16Png, None).expect("create");
    let frame = TapFrame {
        width: 8,
        height: 6,
        full_scale: 4095,
        taps: vec![[1, 2, 3, 4]; 48],
    };
    let entries = (0..2)
        .map(|k| {
            writer
                .write_frame(k, 0.0, None, &FrameData::Taps(frame.clone()))
                .expect("write")
        })
        .collect();
    writer.finish(entries).expect("finish");
    let bytes = std::fs::read(&out).expect("read");
    // Cut inside the last frame's data.
    std::fs::write(&out, &bytes[..bytes.len() - 1500]).expect("write");
    let err = refusal(&out);
    assert_names(&err, &["scan.tar"]);
    assert!(
        err.contains("truncated") || err.contains("not found"),
        "{err}"
    );
}
