//! Column lists and row decoders shared by the SQL modules.

use sqlx::Row;
use sqlx::any::AnyRow;

use crate::error::{DbContext, StoreError, StoreResult};
use crate::model::{AuditEntry, FrameRecord, Scan, ScanState};
use crate::queue::{Job, JobState, Stage};

/// The columns [`scan`] reads.
pub(crate) const SCAN_COLUMNS: &str = "id, tenant_id, room_id, device_id, idempotency_key, \
    sensor_json, state, progress, expected_frames, digest, created_ms, updated_ms";

/// The columns [`job`] reads.
pub(crate) const JOB_COLUMNS: &str = "id, tenant_id, scan_id, stage, state, payload, dedupe_key, \
    attempt, max_attempts, run_at_ms, lease_owner, lease_expires_ms, last_error, created_ms, \
    finished_ms";

/// The columns [`frame`] reads.
pub(crate) const FRAME_COLUMNS: &str =
    "scan_id, frame_index, time_s, pose_json, object_key, size_bytes, checksum, codec";

/// The columns [`audit_entry`] reads.
pub(crate) const AUDIT_COLUMNS: &str =
    "tenant_id, seq, actor, action, target, detail, at_ms, prev_hash, hash";

fn json(table: &'static str, column: &str, text: &str) -> StoreResult<serde_json::Value> {
    serde_json::from_str(text).map_err(|e| StoreError::Corrupt {
        table,
        message: format!("{column} is not JSON: {e}"),
    })
}

/// Decodes a `scans` row.
pub(crate) fn scan(row: &AnyRow) -> StoreResult<Scan> {
    let d = "decode scans row";
    Ok(Scan {
        id: row.try_get("id").during(d)?,
        tenant_id: row.try_get("tenant_id").during(d)?,
        room_id: row.try_get("room_id").during(d)?,
        device_id: row.try_get("device_id").during(d)?,
        idempotency_key: row.try_get("idempotency_key").during(d)?,
        sensor: json(
            "scans",
            "sensor_json",
            &row.try_get::<String, _>("sensor_json").during(d)?,
        )?,
        state: ScanState::parse(&row.try_get::<String, _>("state").during(d)?)?,
        progress: row.try_get("progress").during(d)?,
        expected_frames: row.try_get("expected_frames").during(d)?,
        digest: row.try_get("digest").during(d)?,
        created_ms: row.try_get("created_ms").during(d)?,
        updated_ms: row.try_get("updated_ms").during(d)?,
    })
}

/// Decodes a `jobs` row.
pub(crate) fn job(row: &AnyRow) -> StoreResult<Job> {
    let d = "decode jobs row";
    Ok(Job {
        id: row.try_get("id").during(d)?,
        tenant_id: row.try_get("tenant_id").during(d)?,
        scan_id: row.try_get("scan_id").during(d)?,
        stage: Stage::parse(&row.try_get::<String, _>("stage").during(d)?).map_err(|e| {
            StoreError::Corrupt {
                table: "jobs",
                message: e.to_string(),
            }
        })?,
        state: JobState::parse(&row.try_get::<String, _>("state").during(d)?)?,
        payload: json(
            "jobs",
            "payload",
            &row.try_get::<String, _>("payload").during(d)?,
        )?,
        dedupe_key: row.try_get("dedupe_key").during(d)?,
        attempt: row.try_get("attempt").during(d)?,
        max_attempts: row.try_get("max_attempts").during(d)?,
        run_at_ms: row.try_get("run_at_ms").during(d)?,
        lease_owner: row.try_get("lease_owner").during(d)?,
        lease_expires_ms: row.try_get("lease_expires_ms").during(d)?,
        last_error: row.try_get("last_error").during(d)?,
        created_ms: row.try_get("created_ms").during(d)?,
        finished_ms: row.try_get("finished_ms").during(d)?,
    })
}

/// Decodes a `frames` row.
pub(crate) fn frame(row: &AnyRow) -> StoreResult<FrameRecord> {
    let d = "decode frames row";
    let pose: Option<String> = row.try_get("pose_json").during(d)?;
    Ok(FrameRecord {
        scan_id: row.try_get("scan_id").during(d)?,
        frame_index: row.try_get("frame_index").during(d)?,
        time_s: row.try_get("time_s").during(d)?,
        pose: pose.map(|p| json("frames", "pose_json", &p)).transpose()?,
        object_key: row.try_get("object_key").during(d)?,
        size_bytes: row.try_get("size_bytes").during(d)?,
        checksum: row.try_get("checksum").during(d)?,
        codec: row.try_get("codec").during(d)?,
    })
}

/// Decodes an `audit_log` row.
pub(crate) fn audit_entry(row: &AnyRow) -> StoreResult<AuditEntry> {
    let d = "decode audit_log row";
    Ok(AuditEntry {
        tenant_id: row.try_get("tenant_id").during(d)?,
        seq: row.try_get("seq").during(d)?,
        actor: row.try_get("actor").during(d)?,
        action: row.try_get("action").during(d)?,
        target: row.try_get("target").during(d)?,
        detail: row.try_get("detail").during(d)?,
        at_ms: row.try_get("at_ms").during(d)?,
        prev_hash: row.try_get("prev_hash").during(d)?,
        hash: row.try_get("hash").during(d)?,
    })
}
