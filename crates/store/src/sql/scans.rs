//! Scans, frames, results and meshes.

use async_trait::async_trait;
use sqlx::{AnyConnection, Row};

use super::{SqlStore, rows};
use crate::audit::NewAudit;
use crate::auth::{Principal, Scope, Subject};
use crate::error::{DbContext, StoreError, StoreResult};
use crate::model::{
    FrameInsert, FrameRecord, MeshKind, NewScan, Scan, ScanResult, ScanState, StoredMesh, now_ms,
    scan_digest,
};
use crate::queue::{Enqueued, NewJob, Stage};
use crate::repository::ScanRepository;

/// The device a principal is, or `Forbidden`.
fn device_of(p: &Principal) -> StoreResult<(i64, i64)> {
    p.require(Scope::ScansWrite)?;
    match p.subject {
        Subject::Device {
            device_id, room_id, ..
        } => Ok((device_id, room_id)),
        _ => Err(StoreError::Forbidden(format!(
            "{} is not a device: only devices open scans and upload frames",
            p.actor()
        ))),
    }
}

/// Frame rows per statement (ten values each, well inside every database's limit on bound
/// parameters).
const FRAME_ROWS_PER_STATEMENT: usize = 64;

impl SqlStore {
    /// A scan the principal may see: its tenant's, and for a device its own.
    pub(crate) async fn visible_scan(
        &self,
        conn: &mut AnyConnection,
        p: &Principal,
        scan_id: i64,
        lock: bool,
    ) -> StoreResult<Scan> {
        let own_device = match p.subject {
            Subject::Device { device_id, .. } => {
                if !p.scopes.contains(&Scope::ScansWrite) {
                    p.require(Scope::ScansRead)?;
                }
                Some(device_id)
            }
            _ => {
                p.require(Scope::ScansRead)?;
                None
            }
        };
        let row = sqlx::query(sqlx::AssertSqlSafe(format!(
            "SELECT {} FROM scans WHERE id = $1 AND tenant_id = $2{}",
            rows::SCAN_COLUMNS,
            if lock { self.for_update() } else { "" }
        )))
        .bind(scan_id)
        .bind(p.tenant_id)
        .fetch_optional(&mut *conn)
        .await
        .during("read scan")?;
        let not_found = || StoreError::NotFound {
            kind: "scan",
            id: scan_id.to_string(),
        };
        let scan = rows::scan(&row.ok_or_else(not_found)?)?;
        if own_device.is_some_and(|d| d != scan.device_id) {
            return Err(not_found());
        }
        Ok(scan)
    }
}

#[async_trait]
impl ScanRepository for SqlStore {
    async fn open_scan(&self, p: &Principal, scan: &NewScan) -> StoreResult<(Scan, bool)> {
        let (device_id, room_id) = device_of(p)?;
        let key = &scan.idempotency_key;
        if key.is_empty() || key.len() > 128 || !key.chars().all(|c| c.is_ascii_graphic()) {
            return Err(StoreError::Invalid {
                field: "idempotency_key",
                message: format!("{key:?}: expected 1 to 128 printable ASCII characters"),
            });
        }
        if !scan.sensor.is_object() {
            return Err(StoreError::Invalid {
                field: "sensor",
                message: "expected a JSON object of sensor metadata".into(),
            });
        }
        let mut tx = self.begin_write().await?;
        let now = now_ms();
        let inserted = sqlx::query(sqlx::AssertSqlSafe(format!(
            "INSERT INTO scans (tenant_id, room_id, device_id, idempotency_key, sensor_json, state, progress, created_ms, updated_ms) \
             VALUES ($1, $2, $3, $4, $5, 'open', 0, $6, $6) \
             ON CONFLICT (device_id, idempotency_key) DO NOTHING RETURNING {}",
            rows::SCAN_COLUMNS
        )))
        .bind(p.tenant_id)
        .bind(room_id)
        .bind(device_id)
        .bind(key)
        .bind(scan.sensor.to_string())
        .bind(now)
        .fetch_optional(&mut *tx)
        .await
        .during("open scan")?;
        let (stored, created) = match inserted {
            Some(row) => (rows::scan(&row)?, true),
            None => {
                let row = sqlx::query(sqlx::AssertSqlSafe(format!(
                    "SELECT {} FROM scans WHERE device_id = $1 AND idempotency_key = $2",
                    rows::SCAN_COLUMNS
                )))
                .bind(device_id)
                .bind(key)
                .fetch_one(&mut *tx)
                .await
                .during("find scan by idempotency key")?;
                let existing = rows::scan(&row)?;
                if existing.sensor != scan.sensor {
                    return Err(StoreError::Conflict(format!(
                        "idempotency key {key:?} already opened scan {} with other sensor metadata",
                        existing.id
                    )));
                }
                (existing, false)
            }
        };
        if created {
            self.append_audit(
                &mut tx,
                p.tenant_id,
                NewAudit::new(p.actor(), "scan.open", format!("scan:{}", stored.id))
                    .with_detail(serde_json::json!({ "room_id": room_id, "idempotency_key": key })),
            )
            .await?;
        }
        tx.commit().await.during("commit scan")?;
        Ok((stored, created))
    }

    async fn scan(&self, p: &Principal, scan_id: i64) -> StoreResult<Scan> {
        let mut conn = self.pool.acquire().await.during("acquire connection")?;
        self.visible_scan(&mut conn, p, scan_id, false).await
    }

    async fn list_scans(&self, p: &Principal, limit: i64) -> StoreResult<Vec<Scan>> {
        p.require(Scope::ScansRead)?;
        let rows = sqlx::query(sqlx::AssertSqlSafe(format!(
            "SELECT {} FROM scans WHERE tenant_id = $1 ORDER BY id DESC LIMIT $2",
            rows::SCAN_COLUMNS
        )))
        .bind(p.tenant_id)
        .bind(limit.clamp(1, 1000))
        .fetch_all(&self.pool)
        .await
        .during("list scans")?;
        rows.iter().map(rows::scan).collect()
    }

    async fn record_frame(&self, p: &Principal, frame: &FrameRecord) -> StoreResult<FrameInsert> {
        let mut outcomes = self.record_frames(p, std::slice::from_ref(frame)).await?;
        outcomes.pop().ok_or(StoreError::Database {
            during: "record frame",
            source: sqlx::Error::RowNotFound,
        })?
    }

    async fn record_frames(
        &self,
        p: &Principal,
        frames: &[FrameRecord],
    ) -> StoreResult<Vec<StoreResult<FrameInsert>>> {
        device_of(p)?;
        let Some(first) = frames.first() else {
            return Ok(Vec::new());
        };
        let scan_id = first.scan_id;
        // Each frame's own faults first: they refuse that frame, not the batch.
        let mut outcomes: Vec<Option<StoreResult<FrameInsert>>> = frames
            .iter()
            .map(|frame| {
                if frame.scan_id != scan_id {
                    Some(Err(StoreError::Invalid {
                        field: "scan_id",
                        message: format!(
                            "frame {}: scan {}, in a batch of scan {scan_id}",
                            frame.frame_index, frame.scan_id
                        ),
                    }))
                } else if frame.frame_index < 0 {
                    Some(Err(StoreError::Invalid {
                        field: "frame_index",
                        message: format!("is {}, expected 0 or more", frame.frame_index),
                    }))
                } else if !frame.time_s.is_finite() {
                    Some(Err(StoreError::Invalid {
                        field: "time_s",
                        message: format!(
                            "frame {}: is {}, expected a finite time",
                            frame.frame_index, frame.time_s
                        ),
                    }))
                } else {
                    None
                }
            })
            .collect();
        let candidates: Vec<usize> = (0..frames.len())
            .filter(|&k| outcomes[k].is_none())
            .collect();
        if candidates.is_empty() {
            return Ok(outcomes.into_iter().flatten().collect());
        }
        let mut tx = self.begin_write().await?;
        let scan = self.visible_scan(&mut tx, p, scan_id, true).await?;
        // What is stored already, for every index of the batch.
        let mut stored: std::collections::HashMap<i64, String> = std::collections::HashMap::new();
        for chunk in candidates.chunks(FRAME_ROWS_PER_STATEMENT) {
            let list: Vec<String> = (0..chunk.len()).map(|k| format!("${}", k + 2)).collect();
            let sql = format!(
                "SELECT frame_index, checksum FROM frames WHERE scan_id = $1 AND frame_index IN ({})",
                list.join(", ")
            );
            let mut query = sqlx::query(sqlx::AssertSqlSafe(sql)).bind(scan_id);
            for &k in chunk {
                query = query.bind(frames[k].frame_index);
            }
            for row in query.fetch_all(&mut *tx).await.during("check frames")? {
                let index: i64 = row.try_get("frame_index").during("decode frame")?;
                let checksum: String = row.try_get("checksum").during("decode frame")?;
                stored.insert(index, checksum);
            }
        }
        let mut new = Vec::new();
        for &k in &candidates {
            let frame = &frames[k];
            let outcome = if let Some(checksum) = stored.get(&frame.frame_index) {
                if *checksum == frame.checksum {
                    Ok(FrameInsert::Duplicate)
                } else {
                    Err(StoreError::Conflict(format!(
                        "frame {} of scan {} is already stored with checksum {checksum}; this upload has {}",
                        frame.frame_index, frame.scan_id, frame.checksum
                    )))
                }
            } else if scan.state != ScanState::Open {
                Err(StoreError::Conflict(format!(
                    "scan {} is {}, frames are accepted only while it is open",
                    scan.id,
                    scan.state.as_str()
                )))
            } else {
                // Later copies of this index in the same batch meet this one.
                stored.insert(frame.frame_index, frame.checksum.clone());
                new.push(k);
                Ok(FrameInsert::Inserted)
            };
            outcomes[k] = Some(outcome);
        }
        let created_ms = now_ms();
        for chunk in new.chunks(FRAME_ROWS_PER_STATEMENT) {
            let values: Vec<String> = (0..chunk.len())
                .map(|r| {
                    let cols: Vec<String> = (1..=10).map(|c| format!("${}", r * 10 + c)).collect();
                    format!("({})", cols.join(", "))
                })
                .collect();
            let sql = format!(
                "INSERT INTO frames (scan_id, frame_index, tenant_id, time_s, pose_json, object_key, size_bytes, checksum, codec, created_ms) VALUES {}",
                values.join(", ")
            );
            let mut query = sqlx::query(sqlx::AssertSqlSafe(sql));
            for &k in chunk {
                let frame = &frames[k];
                query = query
                    .bind(frame.scan_id)
                    .bind(frame.frame_index)
                    .bind(p.tenant_id)
                    .bind(frame.time_s)
                    .bind(frame.pose.as_ref().map(|v| v.to_string()))
                    .bind(frame.object_key.clone())
                    .bind(frame.size_bytes)
                    .bind(frame.checksum.clone())
                    .bind(frame.codec.clone())
                    .bind(created_ms);
            }
            query.execute(&mut *tx).await.during("insert frames")?;
        }
        let audits = new
            .iter()
            .map(|&k| {
                let frame = &frames[k];
                NewAudit::new(
                    p.actor(),
                    "frame.store",
                    format!("scan:{}/frame:{}", frame.scan_id, frame.frame_index),
                )
                .with_detail(
                    serde_json::json!({ "size_bytes": frame.size_bytes, "checksum": frame.checksum }),
                )
            })
            .collect();
        self.append_audits(&mut tx, p.tenant_id, audits).await?;
        tx.commit().await.during("commit frames")?;
        Ok(outcomes.into_iter().flatten().collect())
    }

    async fn frames(&self, p: &Principal, scan_id: i64) -> StoreResult<Vec<FrameRecord>> {
        let mut conn = self.pool.acquire().await.during("acquire connection")?;
        self.visible_scan(&mut conn, p, scan_id, false).await?;
        let rows = sqlx::query(sqlx::AssertSqlSafe(format!(
            "SELECT {} FROM frames WHERE scan_id = $1 ORDER BY frame_index",
            rows::FRAME_COLUMNS
        )))
        .bind(scan_id)
        .fetch_all(&mut *conn)
        .await
        .during("read frames")?;
        rows.iter().map(rows::frame).collect()
    }

    async fn commit_scan(
        &self,
        p: &Principal,
        scan_id: i64,
        expected_frames: i64,
        digest: &str,
    ) -> StoreResult<Enqueued> {
        device_of(p)?;
        if expected_frames <= 0 {
            return Err(StoreError::Invalid {
                field: "expected_frames",
                message: format!("is {expected_frames}, expected at least 1"),
            });
        }
        let mut tx = self.begin_write().await?;
        let scan = self.visible_scan(&mut tx, p, scan_id, true).await?;
        if scan.state != ScanState::Open {
            if scan.expected_frames == Some(expected_frames)
                && scan.digest.as_deref() == Some(digest)
            {
                let row = sqlx::query(
                    "SELECT id FROM jobs WHERE scan_id = $1 AND stage = 'train' ORDER BY id LIMIT 1",
                )
                .bind(scan_id)
                .fetch_one(&mut *tx)
                .await
                .during("find train job")?;
                return Ok(Enqueued::Duplicate(
                    row.try_get("id").during("decode job id")?,
                ));
            }
            return Err(StoreError::Conflict(format!(
                "scan {scan_id} was already committed with {} frames and digest {}",
                scan.expected_frames.unwrap_or(0),
                scan.digest.as_deref().unwrap_or("-")
            )));
        }
        let rows = sqlx::query(
            "SELECT frame_index, checksum FROM frames WHERE scan_id = $1 ORDER BY frame_index",
        )
        .bind(scan_id)
        .fetch_all(&mut *tx)
        .await
        .during("read frames for commit")?;
        let mut checksums = Vec::with_capacity(rows.len());
        let mut missing = Vec::new();
        let mut next = 0i64;
        for row in &rows {
            let index: i64 = row.try_get("frame_index").during("decode frame")?;
            if index >= expected_frames {
                return Err(StoreError::Conflict(format!(
                    "scan {scan_id} holds frame {index}, beyond the {expected_frames} frames declared"
                )));
            }
            missing.extend(next..index);
            next = index + 1;
            checksums.push(
                row.try_get::<String, _>("checksum")
                    .during("decode frame")?,
            );
        }
        missing.extend(next..expected_frames);
        if !missing.is_empty() {
            let shown: Vec<String> = missing.iter().take(10).map(i64::to_string).collect();
            return Err(StoreError::Conflict(format!(
                "scan {scan_id} is missing {} of {expected_frames} frames: {}{}",
                missing.len(),
                shown.join(", "),
                if missing.len() > 10 { ", ..." } else { "" }
            )));
        }
        let actual = scan_digest(checksums.iter().map(String::as_str));
        if actual != digest {
            return Err(StoreError::Conflict(format!(
                "scan {scan_id} digest mismatch: declared {digest}, stored frames give {actual}"
            )));
        }
        let now = now_ms();
        sqlx::query(
            "UPDATE scans SET state = 'committed', expected_frames = $1, digest = $2, progress = 0, updated_ms = $3 WHERE id = $4",
        )
        .bind(expected_frames)
        .bind(digest)
        .bind(now)
        .bind(scan_id)
        .execute(&mut *tx)
        .await
        .during("commit scan")?;
        let job = self
            .enqueue_in(
                &mut tx,
                p.tenant_id,
                &NewJob::for_scan(Stage::Train, scan_id),
            )
            .await?;
        self.append_audit(
            &mut tx,
            p.tenant_id,
            NewAudit::new(p.actor(), "scan.commit", format!("scan:{scan_id}")).with_detail(
                serde_json::json!({ "frames": expected_frames, "digest": digest, "train_job": job.id() }),
            ),
        )
        .await?;
        tx.commit().await.during("commit scan")?;
        self.wake_local();
        Ok(job)
    }

    async fn result(&self, p: &Principal, scan_id: i64) -> StoreResult<ScanResult> {
        p.require(Scope::ResultsRead)?;
        let mut tx = self.begin_write().await?;
        let row = sqlx::query(
            "SELECT scan_id, job_id, detections_json, figures_json, created_ms FROM results \
             WHERE scan_id = $1 AND tenant_id = $2",
        )
        .bind(scan_id)
        .bind(p.tenant_id)
        .fetch_optional(&mut *tx)
        .await
        .during("read result")?
        .ok_or_else(|| StoreError::NotFound {
            kind: "result of scan",
            id: scan_id.to_string(),
        })?;
        let d = "decode result";
        let parse = |col: &str| -> StoreResult<serde_json::Value> {
            let text: String = row.try_get(col).during(d)?;
            serde_json::from_str(&text).map_err(|e| StoreError::Corrupt {
                table: "results",
                message: format!("{col}: {e}"),
            })
        };
        let result = ScanResult {
            scan_id: row.try_get("scan_id").during(d)?,
            job_id: row.try_get("job_id").during(d)?,
            detections: parse("detections_json")?,
            figures: parse("figures_json")?,
            created_ms: row.try_get("created_ms").during(d)?,
        };
        self.append_audit(
            &mut tx,
            p.tenant_id,
            NewAudit::new(p.actor(), "result.read", format!("scan:{scan_id}")),
        )
        .await?;
        tx.commit().await.during("audit result read")?;
        Ok(result)
    }

    async fn mesh(&self, p: &Principal, scan_id: i64, kind: MeshKind) -> StoreResult<StoredMesh> {
        p.require(Scope::ResultsRead)?;
        let mut tx = self.begin_write().await?;
        let row = sqlx::query(
            "SELECT format, size_bytes, raw_size_bytes, data FROM meshes \
             WHERE scan_id = $1 AND tenant_id = $2 AND kind = $3",
        )
        .bind(scan_id)
        .bind(p.tenant_id)
        .bind(kind.as_str())
        .fetch_optional(&mut *tx)
        .await
        .during("read mesh")?
        .ok_or_else(|| StoreError::NotFound {
            kind: "mesh of scan",
            id: format!("{scan_id} ({})", kind.as_str()),
        })?;
        let d = "decode mesh";
        let mesh = StoredMesh {
            scan_id,
            kind,
            format: row.try_get("format").during(d)?,
            size_bytes: row.try_get("size_bytes").during(d)?,
            raw_size_bytes: row.try_get("raw_size_bytes").during(d)?,
            data: row.try_get("data").during(d)?,
        };
        self.append_audit(
            &mut tx,
            p.tenant_id,
            NewAudit::new(p.actor(), "mesh.read", format!("scan:{scan_id}"))
                .with_detail(serde_json::json!({ "kind": kind.as_str() })),
        )
        .await?;
        tx.commit().await.during("audit mesh read")?;
        Ok(mesh)
    }
}
