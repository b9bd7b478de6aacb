//! Checkpoints: the trained field's weights (burn's burnpack store) and, beside them, what
//! is needed to use it again - its layout, the slab, the poses, the training scale - under a
//! format version.

use std::path::Path;

use burn::prelude::*;
use burn::store::{BurnpackStore, ModuleSnapshot};
use nirf_tof::{Pose, SensorSpec};
use serde::{Deserialize, Serialize};

use crate::error::{FieldError, Result};
use crate::model::NirfField;
use crate::scan::FieldLayout;
use crate::slab::ScreenSlab;

/// The checkpoint format this crate writes and reads.
/// Version 2 added the shared specular lobe and the per-cell specular strength.
pub const CHECKPOINT_FORMAT: &str = "nirf-field/2";
/// The weights file in a checkpoint directory.
pub const WEIGHTS_FILE: &str = "field.bpk";
/// The description file in a checkpoint directory.
pub const META_FILE: &str = "field.json";

/// What a checkpoint says besides the weights.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CheckpointMeta {
    /// Always [`CHECKPOINT_FORMAT`].
    pub format: String,
    /// The sensor the scan was taken with.
    pub sensor: SensorSpec,
    /// The field's layout.
    pub layout: FieldLayout,
    /// The slab.
    pub slab: ScreenSlab,
    /// The poses the field was trained with (refined, once refinement lands).
    pub poses: Vec<Pose>,
    /// Training units: phase outputs were divided by this.
    pub amplitude_ref: f32,
    /// Iterations trained.
    pub iterations: usize,
    /// The scan it was trained on (its `scan_id` or location), so a detector can refuse a
    /// field of another scan.
    pub scan: String,
}

fn err(path: &Path, message: impl Into<String>) -> FieldError {
    FieldError::Checkpoint {
        path: path.display().to_string(),
        message: message.into(),
    }
}

/// Writes the field and its description into directory `dir`.
pub fn save(dir: &Path, field: &NirfField, meta: &CheckpointMeta) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| err(dir, e.to_string()))?;
    let weights = dir.join(WEIGHTS_FILE);
    let mut store = BurnpackStore::from_file(&weights)
        .overwrite(true)
        .auto_extension(false);
    field
        .save_into(&mut store)
        .map_err(|e| err(&weights, format!("{e:?}")))?;
    let text = serde_json::to_string_pretty(meta).map_err(|e| err(dir, e.to_string()))?;
    std::fs::write(dir.join(META_FILE), text).map_err(|e| err(&dir.join(META_FILE), e.to_string()))
}

/// Reads a checkpoint directory onto `device`.
pub fn load(dir: &Path, device: &Device) -> Result<(NirfField, CheckpointMeta)> {
    let meta_path = dir.join(META_FILE);
    let bytes = std::fs::read(&meta_path).map_err(|e| err(&meta_path, e.to_string()))?;
    let value: serde_json::Value = serde_json::from_slice(&bytes)
        .map_err(|e| err(&meta_path, format!("invalid JSON: {e}")))?;
    let format = value
        .get("format")
        .and_then(|f| f.as_str())
        .unwrap_or("(none)");
    if format != CHECKPOINT_FORMAT {
        return Err(err(
            &meta_path,
            format!("format is \"{format}\", expected \"{CHECKPOINT_FORMAT}\""),
        ));
    }
    let meta: CheckpointMeta =
        serde_json::from_value(value).map_err(|e| err(&meta_path, e.to_string()))?;
    let mut field = meta.layout.field.init(device, 0);
    let weights = dir.join(WEIGHTS_FILE);
    if !weights.is_file() {
        return Err(err(&weights, "not found"));
    }
    let mut store = BurnpackStore::from_file(&weights).auto_extension(false);
    field
        .load_from(&mut store)
        .map_err(|e| err(&weights, format!("{e:?}")))?;
    Ok((field, meta))
}
