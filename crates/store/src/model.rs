//! The rows the store keeps, as Rust values. Times are Unix milliseconds.

use serde::{Deserialize, Serialize};

use crate::error::{StoreError, StoreResult};

/// Milliseconds since the Unix epoch, now.
pub fn now_ms() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_millis() as i64)
        .unwrap_or(0)
}

/// A customer: every other row belongs to exactly one.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Tenant {
    /// Row id.
    pub id: i64,
    /// Unique name.
    pub name: String,
    /// Creation time.
    pub created_ms: i64,
}

/// A site (a building) of a tenant.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Site {
    /// Row id.
    pub id: i64,
    /// Owning tenant.
    pub tenant_id: i64,
    /// Name, unique within the tenant.
    pub name: String,
}

/// A room of a site, where scans are taken.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Room {
    /// Row id.
    pub id: i64,
    /// Owning tenant.
    pub tenant_id: i64,
    /// Its site.
    pub site_id: i64,
    /// Name, unique within the site.
    pub name: String,
}

/// An edge agent beside a sensor, bound to a room.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Device {
    /// Row id.
    pub id: i64,
    /// Owning tenant.
    pub tenant_id: i64,
    /// Its room.
    pub room_id: i64,
    /// Name, unique within the tenant.
    pub name: String,
}

/// A person using the query API.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Operator {
    /// Row id.
    pub id: i64,
    /// Owning tenant.
    pub tenant_id: i64,
    /// Name, unique within the tenant.
    pub name: String,
}

/// Where a scan is in its life.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ScanState {
    /// Frames are being uploaded.
    Open,
    /// All frames are in; the train stage is queued.
    Committed,
    /// The field is trained; detection is queued.
    Trained,
    /// Detection finished; the mesh stage is queued.
    Detected,
    /// Every stage finished.
    Done,
    /// A stage's job died after its last attempt.
    Failed,
}

impl ScanState {
    /// The state's name in the `scans.state` column.
    pub fn as_str(self) -> &'static str {
        match self {
            ScanState::Open => "open",
            ScanState::Committed => "committed",
            ScanState::Trained => "trained",
            ScanState::Detected => "detected",
            ScanState::Done => "done",
            ScanState::Failed => "failed",
        }
    }

    /// Parses the `scans.state` column.
    pub fn parse(s: &str) -> StoreResult<ScanState> {
        Ok(match s {
            "open" => ScanState::Open,
            "committed" => ScanState::Committed,
            "trained" => ScanState::Trained,
            "detected" => ScanState::Detected,
            "done" => ScanState::Done,
            "failed" => ScanState::Failed,
            other => {
                return Err(StoreError::Corrupt {
                    table: "scans",
                    message: format!("unknown state {other:?}"),
                });
            }
        })
    }
}

/// A scan: one sweep of a sensor in a room.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Scan {
    /// Row id.
    pub id: i64,
    /// Owning tenant.
    pub tenant_id: i64,
    /// The room scanned.
    pub room_id: i64,
    /// The device that took it.
    pub device_id: i64,
    /// The device's idempotency key: opening twice with the same key returns this scan.
    pub idempotency_key: String,
    /// Sensor metadata (the bundle's `sensor` object), as JSON.
    pub sensor: serde_json::Value,
    /// Where the scan is.
    pub state: ScanState,
    /// Progress of the current stage, 0 to 1.
    pub progress: f64,
    /// Frame count declared at commit.
    pub expected_frames: Option<i64>,
    /// Digest declared at commit.
    pub digest: Option<String>,
    /// Creation time.
    pub created_ms: i64,
    /// Last change.
    pub updated_ms: i64,
}

/// What a device asks for when it opens a scan.
#[derive(Debug, Clone, PartialEq)]
pub struct NewScan {
    /// The device's idempotency key (1 to 128 printable characters).
    pub idempotency_key: String,
    /// Sensor metadata as JSON.
    pub sensor: serde_json::Value,
}

/// One stored frame's row.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrameRecord {
    /// The scan.
    pub scan_id: i64,
    /// Frame index within the scan (0-based).
    pub frame_index: i64,
    /// Capture time in seconds from the scan's start.
    pub time_s: f64,
    /// The sensor pose, as JSON, when the device tracked one.
    pub pose: Option<serde_json::Value>,
    /// The object store key of its payload.
    pub object_key: String,
    /// Payload size in bytes.
    pub size_bytes: i64,
    /// Hex SHA-256 of the payload.
    pub checksum: String,
    /// Codec of the payload.
    pub codec: String,
}

/// What happened when a frame row was recorded.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrameInsert {
    /// A new row.
    Inserted,
    /// The same frame (index and checksum) was already stored: nothing changed.
    Duplicate,
}

/// A scan's detection result, written by the detect stage.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScanResult {
    /// The scan.
    pub scan_id: i64,
    /// The job that wrote it.
    pub job_id: Option<i64>,
    /// The `nirf-detections/1` document.
    pub detections: serde_json::Value,
    /// Per-stage figures (timings, counts, quality).
    pub figures: serde_json::Value,
    /// When it was written.
    pub created_ms: i64,
}

/// Which mesh.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MeshKind {
    /// The reflection grid with a score per cell.
    ReflectionGrid,
    /// The iso-surface of the field's density grid.
    DensitySurface,
}

impl MeshKind {
    /// The kind's name in the `meshes.kind` column.
    pub fn as_str(self) -> &'static str {
        match self {
            MeshKind::ReflectionGrid => "reflection_grid",
            MeshKind::DensitySurface => "density_surface",
        }
    }

    /// Parses the `meshes.kind` column.
    pub fn parse(s: &str) -> StoreResult<MeshKind> {
        match s {
            "reflection_grid" => Ok(MeshKind::ReflectionGrid),
            "density_surface" => Ok(MeshKind::DensitySurface),
            other => Err(StoreError::Invalid {
                field: "mesh kind",
                message: format!("{other:?}, expected reflection_grid or density_surface"),
            }),
        }
    }
}

/// A stored mesh: binary glTF, zstd-compressed.
#[derive(Debug, Clone, PartialEq)]
pub struct StoredMesh {
    /// The scan.
    pub scan_id: i64,
    /// Which mesh.
    pub kind: MeshKind,
    /// The stored format, `model/gltf-binary+zstd`.
    pub format: String,
    /// Size of the stored (compressed) bytes.
    pub size_bytes: i64,
    /// Size of the glTF before compression.
    pub raw_size_bytes: i64,
    /// The compressed bytes.
    pub data: Vec<u8>,
}

/// One row of the audit log.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AuditEntry {
    /// The tenant whose chain this row extends.
    pub tenant_id: i64,
    /// Position in the chain, from 1.
    pub seq: i64,
    /// Who acted (`device:7`, `operator:3`, `service:worker-a`).
    pub actor: String,
    /// What was done (`scan.open`, `result.read`, ...).
    pub action: String,
    /// What it was done to (`scan:12`, `scan:12/frame:3`).
    pub target: String,
    /// Details, as JSON text.
    pub detail: String,
    /// When.
    pub at_ms: i64,
    /// The previous row's hash (64 zeros for the first).
    pub prev_hash: String,
    /// This row's hash.
    pub hash: String,
}

/// Frame checksums and the scan digest, as the upload contract defines them.
pub use nirf_tof::checksum::{payload_checksum, scan_digest};
