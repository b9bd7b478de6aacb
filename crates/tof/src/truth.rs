//! Ground truth of simulated scans (`nirf-truth/1`) and detector output (`nirf-detections/1`).
//!
//! Beyond `capture-format.md`, the truth records two optional fields the simulator knows:
//! `true_poses`, the exact sensor pose of every frame (the bundle's poses carry tracking
//! noise; pose refinement is measured against these), and `translucent_regions`, every
//! translucent window in the panel, with or without a camera behind it.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::bundle::{BundleError, Result};
use crate::pose::Pose;

/// The truth format this crate reads and writes.
pub const TRUTH_FORMAT: &str = "nirf-truth/1";
/// The detections format.
pub const DETECTIONS_FORMAT: &str = "nirf-detections/1";

/// The screen's active area.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TruthScreen {
    /// World corners: top-left, top-right, bottom-right, bottom-left, seen from the front.
    pub corners_m: [[f64; 3]; 4],
    /// Width of the active area, metres.
    pub width_m: f64,
    /// Height of the active area, metres.
    pub height_m: f64,
}

/// One hidden camera.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TruthCamera {
    /// Centre of the lens aperture, world metres.
    pub position_m: [f64; 3],
    /// Position on the screen: u from the left edge (0) to the right (1), v from the top (0).
    pub screen_uv: [f64; 2],
    /// Lens diameter, millimetres.
    pub lens_diameter_mm: f64,
    /// Full field-of-view angle, degrees.
    pub fov_deg: f64,
    /// Depth of the lens behind the screen surface, millimetres.
    pub depth_behind_surface_mm: f64,
}

/// A translucent window in the panel.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TruthRegion {
    /// Centre on the screen, as `screen_uv` of cameras.
    pub screen_uv: [f64; 2],
    /// Diameter, millimetres.
    pub diameter_mm: f64,
    /// One-way IR transmittance.
    pub transmittance: f64,
    /// Whether a camera sits behind it.
    pub has_camera: bool,
}

/// The exact pose of one frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TruthPose {
    /// The frame's `index`.
    pub index: u64,
    /// Its exact pose.
    pub pose: Pose,
}

/// `nirf-truth/1`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Truth {
    /// Always [`TRUTH_FORMAT`].
    pub format: String,
    /// The screen.
    pub screen: TruthScreen,
    /// Hidden cameras (empty: none).
    pub cameras: Vec<TruthCamera>,
    /// Free description of the conditions (preset, wall, light, protector, content, seed).
    pub conditions: serde_json::Value,
    /// Folder of noise-free phase outputs, relative to the truth file.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub noise_free: Option<String>,
    /// Exact poses of every frame.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub true_poses: Vec<TruthPose>,
    /// Every translucent window.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub translucent_regions: Vec<TruthRegion>,
}

impl Truth {
    /// Reads and checks a truth file.
    pub fn read(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let shown = path.display().to_string();
        let bytes = std::fs::read(path).map_err(|e| BundleError::io(&shown, e))?;
        let value: serde_json::Value =
            serde_json::from_slice(&bytes).map_err(|e| BundleError::json(&shown, &e))?;
        let truth: Truth = serde_path_to_error::deserialize(&value).map_err(|e| {
            BundleError::invalid(&shown, e.path().to_string(), e.into_inner().to_string())
        })?;
        if truth.format != TRUTH_FORMAT {
            return Err(BundleError::invalid(
                &shown,
                "format",
                format!("is \"{}\", expected \"{TRUTH_FORMAT}\"", truth.format),
            ));
        }
        Ok(truth)
    }

    /// Writes the truth as pretty JSON.
    pub fn write(&self, path: impl AsRef<Path>) -> Result<()> {
        let path = path.as_ref();
        let text = serde_json::to_string_pretty(self)
            .unwrap_or_else(|e| unreachable!("truth serialises: {e}"));
        std::fs::write(path, text).map_err(|e| BundleError::io(path.display().to_string(), e))
    }

    /// The screen diagonal, metres.
    pub fn screen_diagonal_m(&self) -> f64 {
        self.screen.width_m.hypot(self.screen.height_m)
    }
}

/// The reflection grid's size.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct GridSize {
    /// Rows.
    pub rows: u32,
    /// Columns.
    pub cols: u32,
}

/// The screen as the detector found it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DetectedScreen {
    /// World corners, as in the truth.
    pub corners_m: [[f64; 3]; 4],
    /// The reflection grid.
    pub grid: GridSize,
}

/// Time-slot votes behind a detection.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Votes {
    /// Time slots in which the cell was suspicious.
    pub time_slots: u32,
    /// Of those, the slots whose rays showed the camera pattern.
    pub agreeing: u32,
}

/// One detected camera.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DetectedCamera {
    /// World position in the frame of the capture's (or the estimated) poses.
    pub position_m: [f64; 3],
    /// Position on the screen.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub screen_uv: Option<[f64; 2]>,
    /// Grid cell `[row, column]`.
    pub cell: [u32; 2],
    /// Confidence in `[0, 1]`.
    pub confidence: f64,
    /// The votes behind it.
    pub votes: Votes,
}

/// `nirf-detections/1`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Detections {
    /// Always [`DETECTIONS_FORMAT`].
    pub format: String,
    /// The screen.
    pub screen: DetectedScreen,
    /// Detected cameras (empty: none found).
    pub cameras: Vec<DetectedCamera>,
}
