//! A stored scan made into a capture bundle on local disk, the form the numerics read: its
//! sensor from the scan row, each frame's payload fetched from the object store, checked
//! against its row's SHA-256, decoded (`nirf-taps/1`) for the scan's sensor shape and
//! written as `taps4_u16_png` with its time and pose.

use std::path::Path;
use std::sync::Arc;

use anyhow::{Context, bail, ensure};
use nirf_store::model::{FrameRecord, Scan};
use nirf_store::{FrameObjects, Principal, ScanRepository, SqlStore};
use nirf_tof::codec::{self, CODEC_NAME, CodecLimits};
use nirf_tof::sensor::Intrinsics;
use nirf_tof::{Bundle, BundleWriter, Encoding, FrameData, Pose, SensorSpec};

/// The name a materialised scan's bundle carries (its `scan_id`), which its checkpoint
/// records: `scan-<id>`.
pub fn bundle_scan_id(scan_id: i64) -> String {
    format!("scan-{scan_id}")
}

/// The sensor of a scan row's `sensor` JSON (as ingest stores it from `SensorInfo`): the
/// given intrinsics, or a centred pinhole with square pixels from the horizontal field of
/// view; ADC bits from the full scale, which must be `2^bits - 1`.
pub fn sensor_spec(sensor: &serde_json::Value) -> anyhow::Result<SensorSpec> {
    let num = |key: &str| {
        sensor[key]
            .as_f64()
            .with_context(|| format!("scan sensor: {key} is {}, expected a number", sensor[key]))
    };
    let model = sensor["model"]
        .as_str()
        .context("scan sensor: model is missing")?
        .to_string();
    let (width, height) = (num("width")?, num("height")?);
    ensure!(
        width >= 1.0 && height >= 1.0 && width.fract() == 0.0 && height.fract() == 0.0,
        "scan sensor: {width} x {height} pixels, expected whole positive sizes"
    );
    let full_scale = num("full_scale")? as u32;
    let bits = (full_scale + 1).trailing_zeros();
    ensure!(
        full_scale >= 1 && full_scale + 1 == 1 << bits && bits <= 16,
        "scan sensor: full_scale {full_scale}, expected 2^bits - 1 for 1 to 16 ADC bits"
    );
    let intrinsics = if sensor["intrinsics"].is_object() {
        let k = &sensor["intrinsics"];
        let get = |key: &str| {
            k[key].as_f64().with_context(|| {
                format!(
                    "scan sensor: intrinsics.{key} is {}, expected pixels",
                    k[key]
                )
            })
        };
        Intrinsics {
            fx: get("fx")?,
            fy: get("fy")?,
            cx: get("cx")?,
            cy: get("cy")?,
        }
    } else {
        let fov = num("fov_deg")?;
        ensure!(
            fov > 0.0 && fov < 180.0,
            "scan sensor: fov_deg {fov} and no intrinsics, expected 0 to 180 degrees"
        );
        let f = width / (2.0 * (fov.to_radians() / 2.0).tan());
        Intrinsics {
            fx: f,
            fy: f,
            cx: (width - 1.0) / 2.0,
            cy: (height - 1.0) / 2.0,
        }
    };
    Ok(SensorSpec {
        model,
        width: width as u32,
        height: height as u32,
        intrinsics,
        modulation_hz: num("modulation_hz")?,
        adc_bits: bits,
    })
}

/// A frame row's pose (`{"rotation": [9, row-major], "translation": [3]}`, camera to
/// world), or `None` for a frame without one.
pub fn pose_of(frame: &FrameRecord) -> anyhow::Result<Option<Pose>> {
    let Some(p) = &frame.pose else {
        return Ok(None);
    };
    let values = |key: &str, n: usize| -> anyhow::Result<Vec<f64>> {
        let v: Vec<f64> = p[key]
            .as_array()
            .map(|a| a.iter().filter_map(serde_json::Value::as_f64).collect())
            .unwrap_or_default();
        ensure!(
            v.len() == n && v.iter().all(|x| x.is_finite()),
            "frame {}: pose {key} has {} numbers, expected {n}",
            frame.frame_index,
            v.len()
        );
        Ok(v)
    };
    let r = values("rotation", 9)?;
    let t = values("translation", 3)?;
    let m = nalgebra::Matrix3::from_row_slice(&r);
    let rotation = nalgebra::Rotation3::from_matrix(&m);
    ensure!(
        (rotation.matrix() - m).abs().max() < 1e-4,
        "frame {}: pose rotation is not a rotation matrix",
        frame.frame_index
    );
    let iso = nalgebra::Isometry3::from_parts(
        nalgebra::Translation3::new(t[0], t[1], t[2]),
        nalgebra::UnitQuaternion::from_rotation_matrix(&rotation),
    );
    Ok(Some(Pose::from_isometry(&iso)))
}

/// Writes the committed scan `scan` as a bundle at `dir` and opens it. Every frame
/// `0..expected_frames` must be stored; a missing object, a payload whose checksum is not
/// its row's, a codec other than `nirf-taps/1`, data that does not decode for the scan's
/// sensor, or a pose that is not one is an error naming the frame and its key.
/// `on_frame(done, total)` follows the progress.
pub async fn materialise(
    store: &SqlStore,
    objects: &FrameObjects,
    p: &Principal,
    scan: &Scan,
    dir: &Path,
    on_frame: Arc<dyn Fn(usize, usize) + Send + Sync>,
) -> anyhow::Result<Bundle> {
    let spec = sensor_spec(&scan.sensor).with_context(|| format!("scan {}", scan.id))?;
    let mut rows = store
        .frames(p, scan.id)
        .await
        .with_context(|| format!("listing the frames of scan {}", scan.id))?;
    rows.sort_by_key(|f| f.frame_index);
    let expected = scan
        .expected_frames
        .with_context(|| format!("scan {} is not committed: no frame count", scan.id))?;
    ensure!(
        rows.len() as i64 == expected
            && rows
                .iter()
                .enumerate()
                .all(|(k, f)| f.frame_index == k as i64),
        "scan {}: {} frame rows, expected frames 0 to {}",
        scan.id,
        rows.len(),
        expected - 1
    );
    let mut frames = Vec::with_capacity(rows.len());
    for row in rows {
        if row.codec != CODEC_NAME {
            bail!(
                "frame {} ({}): codec {:?}, expected {CODEC_NAME}",
                row.frame_index,
                row.object_key,
                row.codec
            );
        }
        let pose = pose_of(&row)?;
        let payload = objects
            .get(&row.object_key)
            .await
            .with_context(|| format!("frame {} ({})", row.frame_index, row.object_key))?;
        frames.push((row, pose, payload));
    }
    let with_poses = frames.iter().filter(|(_, pose, _)| pose.is_some()).count();
    ensure!(
        with_poses == 0 || with_poses == frames.len(),
        "scan {}: {with_poses} of {} frames have a pose, expected all or none",
        scan.id,
        frames.len()
    );
    let dir = dir.to_path_buf();
    let scan_id = scan.id;
    tokio::task::spawn_blocking(move || write_bundle(&dir, scan_id, spec, frames, &*on_frame))
        .await
        .context("writing the bundle stopped")?
}

/// Checks, decodes and writes every frame, then the manifest, and opens the bundle.
fn write_bundle(
    dir: &Path,
    scan_id: i64,
    spec: SensorSpec,
    frames: Vec<(FrameRecord, Option<Pose>, bytes::Bytes)>,
    on_frame: &(dyn Fn(usize, usize) + Send + Sync),
) -> anyhow::Result<Bundle> {
    let writer = BundleWriter::create(
        dir,
        spec.clone(),
        Encoding::Taps4U16Png,
        Some(bundle_scan_id(scan_id)),
    )
    .with_context(|| format!("creating the bundle {}", dir.display()))?;
    let total = frames.len();
    let mut entries = Vec::with_capacity(total);
    for (done, (row, pose, payload)) in frames.into_iter().enumerate() {
        let at = || format!("frame {} ({})", row.frame_index, row.object_key);
        let got = nirf_tof::checksum::payload_checksum(&payload);
        ensure!(
            got == row.checksum,
            "{}: the stored payload has SHA-256 {got}, its row says {}",
            at(),
            row.checksum
        );
        let taps =
            codec::decode_for_sensor(&payload, spec.width, spec.height, &CodecLimits::default())
                .with_context(at)?;
        ensure!(
            taps.full_scale == spec.full_scale_counts(),
            "{}: full scale {}, the scan's sensor has {}",
            at(),
            taps.full_scale,
            spec.full_scale_counts()
        );
        let entry = writer
            .write_frame(
                row.frame_index as u64,
                row.time_s,
                pose,
                &FrameData::Taps(taps),
            )
            .with_context(at)?;
        entries.push(entry);
        on_frame(done + 1, total);
    }
    writer
        .finish(entries)
        .with_context(|| format!("scan {scan_id}: the frames do not make a valid bundle"))?;
    Bundle::open(dir).with_context(|| format!("opening {}", dir.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sensors_come_from_their_intrinsics_or_their_field_of_view() {
        let spec = SensorSpec::nimbus_3d();
        let json = serde_json::json!({
            "model": spec.model, "width": spec.width, "height": spec.height,
            "modulation_hz": spec.modulation_hz, "full_scale": 4095, "fov_deg": 66.0,
            "intrinsics": { "fx": spec.intrinsics.fx, "fy": spec.intrinsics.fy,
                            "cx": spec.intrinsics.cx, "cy": spec.intrinsics.cy },
        });
        assert_eq!(sensor_spec(&json).expect("spec"), spec);

        let mut fov_only = json.clone();
        fov_only["intrinsics"] = serde_json::Value::Null;
        fov_only["fov_deg"] = serde_json::json!(90.0);
        let k = sensor_spec(&fov_only).expect("spec").intrinsics;
        // 90 degrees across 352 pixels: f = 176 px.
        assert!(
            (k.fx - 176.0).abs() < 1e-9 && (k.fy - 176.0).abs() < 1e-9,
            "{k:?}"
        );
        assert!(
            (k.cx - 175.5).abs() < 1e-12 && (k.cy - 142.5).abs() < 1e-12,
            "{k:?}"
        );

        for (key, value, named) in [
            ("full_scale", serde_json::json!(4000), "full_scale 4000"),
            ("width", serde_json::json!("wide"), "width"),
            ("model", serde_json::Value::Null, "model"),
        ] {
            let mut bad = json.clone();
            bad[key] = value;
            let err = sensor_spec(&bad).expect_err(key).to_string();
            assert!(err.contains(named), "{key}: {err}");
        }
        let mut no_fov = fov_only;
        no_fov["fov_deg"] = serde_json::json!(0.0);
        assert!(
            sensor_spec(&no_fov)
                .expect_err("fov")
                .to_string()
                .contains("fov_deg")
        );
    }

    fn row(pose: serde_json::Value) -> FrameRecord {
        FrameRecord {
            scan_id: 1,
            frame_index: 7,
            time_s: 0.2,
            pose: Some(pose),
            object_key: "k".into(),
            size_bytes: 1,
            checksum: String::new(),
            codec: CODEC_NAME.into(),
        }
    }

    #[test]
    fn poses_read_back_as_ingest_stores_them() {
        // A quarter turn about z: camera x is world y.
        let pose = pose_of(&row(serde_json::json!({
            "rotation": [0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0],
            "translation": [0.1, -0.2, 0.5],
        })))
        .expect("pose")
        .expect("some");
        assert_eq!(pose.position_m, [0.1, -0.2, 0.5]);
        let x = pose.isometry().rotation * nalgebra::Vector3::x();
        assert!((x - nalgebra::Vector3::y()).norm() < 1e-12, "{x}");

        let err = pose_of(&row(serde_json::json!({
            "rotation": [2.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            "translation": [0.0, 0.0, 0.0],
        })))
        .expect_err("not a rotation")
        .to_string();
        assert!(err.contains("frame 7") && err.contains("rotation"), "{err}");
        let err = pose_of(&row(
            serde_json::json!({ "rotation": [1.0], "translation": [] }),
        ))
        .expect_err("short")
        .to_string();
        assert!(err.contains("9"), "{err}");
        let mut none = row(serde_json::Value::Null);
        none.pose = None;
        assert!(pose_of(&none).expect("none").is_none());
    }
}
