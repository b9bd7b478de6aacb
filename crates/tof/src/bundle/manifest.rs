//! `capture.json`, the manifest of a `nirf-capture/1` bundle: types, parsing and validation.
//!
//! Parsing goes in three steps so that every error names its field: JSON syntax (with line
//! and column), then keys (unknown keys are an error at every level, `x_*` keys are free for
//! extensions), then types and the rules of `capture-format.md`.

use std::collections::{BTreeMap, HashSet};

use serde::{Deserialize, Serialize};
use serde_json::Value;

use super::error::{BundleError, Result};
use super::source::check_relative;
use crate::pose::Pose;
use crate::sensor::SensorSpec;

/// The manifest's file name.
pub const MANIFEST_FILE: &str = "capture.json";
/// The format this crate reads and writes.
pub const CAPTURE_FORMAT: &str = "nirf-capture/1";
/// How far from 1 a quaternion's norm may be.
pub const QUATERNION_NORM_TOLERANCE: f64 = 1e-3;

/// How frames are stored (`encoding`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Encoding {
    /// 16-bit RGBA PNG of the raw taps `h(0), h(pi/2), h(pi), h(3pi/2)`.
    Taps4U16Png,
    /// `.npy` float32/float64 `(H, W, 2|3)`: P1, P2 and optionally amplitude.
    PhasorF32Npy,
    /// 16-bit grey+alpha PNG: radial distance and amplitude.
    DepthAmplitudeU16Png,
}

impl Encoding {
    /// Every encoding.
    pub const ALL: [Encoding; 3] = [
        Encoding::Taps4U16Png,
        Encoding::PhasorF32Npy,
        Encoding::DepthAmplitudeU16Png,
    ];

    /// The name used in `capture.json`.
    pub fn name(self) -> &'static str {
        match self {
            Self::Taps4U16Png => "taps4_u16_png",
            Self::PhasorF32Npy => "phasor_f32_npy",
            Self::DepthAmplitudeU16Png => "depth_amplitude_u16_png",
        }
    }

    /// The file extension of its frames.
    pub fn extension(self) -> &'static str {
        match self {
            Self::Taps4U16Png | Self::DepthAmplitudeU16Png => "png",
            Self::PhasorF32Npy => "npy",
        }
    }

    /// Parses a name as used in `capture.json` and on the command line.
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|e| e.name() == name)
    }
}

impl std::fmt::Display for Encoding {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// One frame's entry in the manifest.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrameEntry {
    /// Frame index, strictly increasing over the bundle.
    pub index: u64,
    /// Capture time, seconds, non-decreasing.
    pub time_s: f64,
    /// The frame file, relative to the bundle.
    pub file: String,
    /// The sensor pose from device tracking, if the bundle has poses.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pose: Option<Pose>,
}

/// A parsed and validated `capture.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// Always [`CAPTURE_FORMAT`].
    pub format: String,
    /// Optional free text.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scan_id: Option<String>,
    /// The sensor.
    pub sensor: SensorSpec,
    /// How frames are stored.
    pub encoding: Encoding,
    /// Frames in capture order.
    pub frames: Vec<FrameEntry>,
    /// `x_*` extension keys at the top level, kept as they were and written back.
    #[serde(skip)]
    pub extensions: BTreeMap<String, Value>,
}

const TOP_KEYS: &[&str] = &["format", "scan_id", "sensor", "encoding", "frames"];
const SENSOR_KEYS: &[&str] = &[
    "model",
    "width",
    "height",
    "intrinsics",
    "modulation_hz",
    "adc_bits",
];
const INTRINSICS_KEYS: &[&str] = &["fx", "fy", "cx", "cy"];
const FRAME_KEYS: &[&str] = &["index", "time_s", "file", "pose"];
const POSE_KEYS: &[&str] = &["position_m", "orientation_xyzw"];

fn check_keys(value: &Value, path: &str, allowed: &[&str]) -> Result<()> {
    let Some(map) = value.as_object() else {
        return Ok(()); // the type check names a non-object
    };
    for key in map.keys() {
        if !allowed.contains(&key.as_str()) && !key.starts_with("x_") {
            let place = if path.is_empty() {
                "top level".to_string()
            } else {
                path.to_string()
            };
            return Err(BundleError::invalid(
                MANIFEST_FILE,
                if path.is_empty() {
                    key.clone()
                } else {
                    format!("{path}.{key}")
                },
                format!(
                    "unknown key \"{key}\" at {place}, expected one of {} (\"x_*\" keys are free for extensions)",
                    allowed.join(", ")
                ),
            ));
        }
    }
    Ok(())
}

fn check_all_keys(root: &Value) -> Result<()> {
    check_keys(root, "", TOP_KEYS)?;
    if let Some(sensor) = root.get("sensor") {
        check_keys(sensor, "sensor", SENSOR_KEYS)?;
        if let Some(intr) = sensor.get("intrinsics") {
            check_keys(intr, "sensor.intrinsics", INTRINSICS_KEYS)?;
        }
    }
    if let Some(frames) = root.get("frames").and_then(Value::as_array) {
        for (i, frame) in frames.iter().enumerate() {
            check_keys(frame, &format!("frames[{i}]"), FRAME_KEYS)?;
            if let Some(pose) = frame.get("pose").filter(|p| !p.is_null()) {
                check_keys(pose, &format!("frames[{i}].pose"), POSE_KEYS)?;
            }
        }
    }
    Ok(())
}

impl Manifest {
    /// A manifest for `sensor` and `encoding` with no frames yet.
    pub fn new(sensor: SensorSpec, encoding: Encoding, scan_id: Option<String>) -> Self {
        Self {
            format: CAPTURE_FORMAT.into(),
            scan_id,
            sensor,
            encoding,
            frames: Vec::new(),
            extensions: BTreeMap::new(),
        }
    }

    /// Parses and validates the bytes of a `capture.json`.
    pub fn parse(bytes: &[u8]) -> Result<Self> {
        let value: Value =
            serde_json::from_slice(bytes).map_err(|e| BundleError::json(MANIFEST_FILE, &e))?;
        if !value.is_object() {
            return Err(BundleError::invalid(
                MANIFEST_FILE,
                "(root)",
                "expected a JSON object",
            ));
        }
        check_all_keys(&value)?;
        let mut value = value;
        let mut extensions = BTreeMap::new();
        if let Some(map) = value.as_object_mut() {
            let keys: Vec<String> = map
                .keys()
                .filter(|k| k.starts_with("x_"))
                .cloned()
                .collect();
            for key in keys {
                if let Some(v) = map.remove(&key) {
                    extensions.insert(key, v);
                }
            }
        }
        let mut manifest: Manifest = serde_path_to_error::deserialize(&value).map_err(|e| {
            let path = e.path().to_string();
            BundleError::invalid(MANIFEST_FILE, path, e.into_inner().to_string())
        })?;
        manifest.extensions = extensions;
        manifest.validate()?;
        Ok(manifest)
    }

    /// Serialises to pretty JSON.
    pub fn to_json(&self) -> String {
        // A Manifest holds only strings, numbers and JSON values: it always serialises.
        let mut value =
            serde_json::to_value(self).unwrap_or_else(|e| unreachable!("manifest serialises: {e}"));
        if let Some(map) = value.as_object_mut() {
            for (k, v) in &self.extensions {
                map.insert(k.clone(), v.clone());
            }
        }
        serde_json::to_string_pretty(&value)
            .unwrap_or_else(|e| unreachable!("manifest serialises: {e}"))
    }

    /// Checks the rules of `capture-format.md` that types alone do not.
    pub fn validate(&self) -> Result<()> {
        let bad = |field: String, m: String| Err(BundleError::invalid(MANIFEST_FILE, field, m));
        if self.format != CAPTURE_FORMAT {
            return bad(
                "format".into(),
                format!("is \"{}\", expected \"{CAPTURE_FORMAT}\"", self.format),
            );
        }
        if let Some(key) = self.extensions.keys().find(|k| !k.starts_with("x_")) {
            return bad(key.clone(), format!("unknown key \"{key}\" at top level"));
        }
        let s = &self.sensor;
        if s.width == 0 || s.height == 0 || s.width > 16_384 || s.height > 16_384 {
            return bad(
                "sensor".into(),
                format!(
                    "size {}x{}, expected width and height in 1..=16384",
                    s.width, s.height
                ),
            );
        }
        let i = &s.intrinsics;
        for (name, v, positive) in [
            ("fx", i.fx, true),
            ("fy", i.fy, true),
            ("cx", i.cx, false),
            ("cy", i.cy, false),
        ] {
            if !v.is_finite() || (positive && v <= 0.0) {
                return bad(
                    format!("sensor.intrinsics.{name}"),
                    format!(
                        "is {v}, expected a finite{} number of pixels",
                        if positive { " positive" } else { "" }
                    ),
                );
            }
        }
        if !s.modulation_hz.is_finite() || s.modulation_hz <= 0.0 {
            return bad(
                "sensor.modulation_hz".into(),
                format!(
                    "is {}, expected a positive frequency in Hz",
                    s.modulation_hz
                ),
            );
        }
        if !(1..=16).contains(&s.adc_bits) {
            return bad(
                "sensor.adc_bits".into(),
                format!("is {}, expected 1..=16", s.adc_bits),
            );
        }
        if self.frames.is_empty() {
            return bad(
                "frames".into(),
                "is empty, expected at least one frame".into(),
            );
        }
        let with_pose = self.frames[0].pose.is_some();
        let mut files = HashSet::new();
        for (k, f) in self.frames.iter().enumerate() {
            if let Err(m) = check_relative(&f.file) {
                return bad(format!("frames[{k}].file"), m);
            }
            let want = self.encoding.extension();
            if !f.file.to_ascii_lowercase().ends_with(&format!(".{want}")) {
                return bad(
                    format!("frames[{k}].file"),
                    format!(
                        "\"{}\" does not end in .{want}, expected a .{want} file for encoding {}",
                        f.file, self.encoding
                    ),
                );
            }
            if !files.insert(f.file.as_str()) {
                return bad(
                    format!("frames[{k}].file"),
                    format!("\"{}\" is named by an earlier frame too", f.file),
                );
            }
            if !f.time_s.is_finite() {
                return bad(
                    format!("frames[{k}].time_s"),
                    format!("is {}, expected a finite time in seconds", f.time_s),
                );
            }
            if k > 0 {
                let prev = &self.frames[k - 1];
                if f.index <= prev.index {
                    return bad(
                        format!("frames[{k}].index"),
                        format!(
                            "is {}, expected greater than frames[{}].index = {} (indices strictly increase)",
                            f.index,
                            k - 1,
                            prev.index
                        ),
                    );
                }
                if f.time_s < prev.time_s {
                    return bad(
                        format!("frames[{k}].time_s"),
                        format!(
                            "is {}, expected at least frames[{}].time_s = {} (times do not decrease)",
                            f.time_s,
                            k - 1,
                            prev.time_s
                        ),
                    );
                }
            }
            match (&f.pose, with_pose) {
                (Some(_), false) => {
                    return bad(
                        format!("frames[{k}].pose"),
                        "is present but frames[0] has none: poses must be given for every frame or for none".into(),
                    );
                }
                (None, true) => {
                    return bad(
                        format!("frames[{k}].pose"),
                        "is absent but frames[0] has one: poses must be given for every frame or for none".into(),
                    );
                }
                _ => {}
            }
            if let Some(pose) = &f.pose {
                if pose.position_m.iter().any(|v| !v.is_finite()) {
                    return bad(
                        format!("frames[{k}].pose.position_m"),
                        format!("is {:?}, expected finite metres", pose.position_m),
                    );
                }
                let norm = pose.quaternion_norm();
                if !norm.is_finite() || (norm - 1.0).abs() > QUATERNION_NORM_TOLERANCE {
                    return bad(
                        format!("frames[{k}].pose.orientation_xyzw"),
                        format!(
                            "has norm {norm:.6}, expected a unit quaternion (norm within {QUATERNION_NORM_TOLERANCE} of 1)"
                        ),
                    );
                }
            }
        }
        Ok(())
    }

    /// Whether the frames carry poses.
    pub fn has_poses(&self) -> bool {
        self.frames.first().is_some_and(|f| f.pose.is_some())
    }
}
