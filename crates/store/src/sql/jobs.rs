//! The job queue on the `jobs` table.

use std::time::Duration;

use async_trait::async_trait;
use sqlx::{AnyConnection, Row};

use super::{Dialect, JOBS_CHANNEL, SqlStore, rows};
use crate::audit::NewAudit;
use crate::auth::{Principal, Scope};
use crate::error::{DbContext, StoreError, StoreResult};
use crate::mesh::compress_mesh;
use crate::model::now_ms;
use crate::queue::{Enqueued, FailOutcome, Job, Lease, NewJob, Stage, StageDepth, StageOutput};
use crate::repository::JobQueue;

/// The `SET` of a fenced completion.
const COMPLETED: &str = "state = 'succeeded', finished_ms = $1, updated_ms = $1, lease_owner = NULL, \
    lease_expires_ms = NULL, last_error = NULL";

/// Most leases completed by one statement.
const MAX_BATCH: usize = 100;

/// Longest error message kept on a job.
const MAX_ERROR_LEN: usize = 4096;

fn stage_list(stages: &[Stage]) -> String {
    // Stage names are fixed identifiers, never caller text.
    stages
        .iter()
        .map(|s| format!("'{}'", s.as_str()))
        .collect::<Vec<_>>()
        .join(", ")
}

fn truncate(s: &str) -> String {
    if s.len() <= MAX_ERROR_LEN {
        return s.to_string();
    }
    let mut end = MAX_ERROR_LEN;
    while !s.is_char_boundary(end) {
        end -= 1;
    }
    format!("{}...", &s[..end])
}

impl SqlStore {
    /// Enqueues inside the caller's transaction (deduplicated on the job's key).
    pub(crate) async fn enqueue_in(
        &self,
        conn: &mut AnyConnection,
        tenant_id: i64,
        job: &NewJob,
    ) -> StoreResult<Enqueued> {
        let now = now_ms();
        let max_attempts = job.max_attempts.unwrap_or(self.config.queue.max_attempts);
        if max_attempts <= 0 {
            return Err(StoreError::Invalid {
                field: "max_attempts",
                message: format!("is {max_attempts}, expected at least 1"),
            });
        }
        let inserted = sqlx::query(
            "INSERT INTO jobs (tenant_id, scan_id, stage, state, payload, dedupe_key, attempt, max_attempts, run_at_ms, created_ms, updated_ms) \
             VALUES ($1, $2, $3, 'queued', $4, $5, 0, $6, $7, $8, $8) \
             ON CONFLICT DO NOTHING RETURNING id",
        )
        .bind(tenant_id)
        .bind(job.scan_id)
        .bind(job.stage.as_str())
        .bind(job.payload.to_string())
        .bind(job.dedupe_key.as_deref())
        .bind(max_attempts)
        .bind(now + job.delay_ms.max(0))
        .bind(now)
        .fetch_optional(&mut *conn)
        .await
        .during("enqueue job")?;
        if let Some(row) = inserted {
            if self.dialect == Dialect::Postgres {
                sqlx::query("SELECT pg_notify($1, $2)")
                    .bind(JOBS_CHANNEL)
                    .bind(job.stage.as_str())
                    .execute(&mut *conn)
                    .await
                    .during("notify workers")?;
            }
            return Ok(Enqueued::New(row.try_get("id").during("decode job id")?));
        }
        let key = job.dedupe_key.as_deref().unwrap_or("");
        let row = sqlx::query(
            "SELECT id FROM jobs WHERE dedupe_key = $1 AND state IN ('queued', 'running') AND tenant_id = $2",
        )
        .bind(key)
        .bind(tenant_id)
        .fetch_optional(&mut *conn)
        .await
        .during("find duplicate job")?
        .ok_or_else(|| {
            StoreError::Conflict(format!(
                "dedupe key {key:?} is held by a live job of another tenant"
            ))
        })?;
        Ok(Enqueued::Duplicate(
            row.try_get("id").during("decode job id")?,
        ))
    }

    /// Wakes this process's waiting workers (SQLite has no LISTEN/NOTIFY; Postgres wakes them
    /// through the listener, and this wakes local ones sooner).
    pub(crate) fn wake_local(&self) {
        self.wakeups.notify_waiters();
    }

    /// How often claims look for expired leases: a quarter of the lease, at most a second.
    fn reap_interval_ms(&self) -> i64 {
        (self.config.queue.lease_ms / 4).clamp(1, 1000)
    }

    /// Whether this claim should look for expired leases (and marks that it does).
    fn reap_due(&self, now: i64) -> bool {
        use std::sync::atomic::Ordering;
        let last = self.last_reap_ms.load(Ordering::Relaxed);
        now - last >= self.reap_interval_ms()
            && self
                .last_reap_ms
                .compare_exchange(last, now, Ordering::Relaxed, Ordering::Relaxed)
                .is_ok()
    }

    /// Puts expired leases back in the queue, or makes them dead when their attempts are used up.
    async fn reap_expired(&self, conn: &mut AnyConnection, now: i64) -> StoreResult<()> {
        let rows = sqlx::query(
            "UPDATE jobs SET \
                 state = CASE WHEN attempt >= max_attempts THEN 'dead' ELSE 'queued' END, \
                 last_error = 'lease of ' || COALESCE(lease_owner, '?') || ' expired on attempt ' || CAST(attempt AS TEXT), \
                 finished_ms = CASE WHEN attempt >= max_attempts THEN $1 ELSE NULL END, \
                 run_at_ms = $1, lease_owner = NULL, lease_expires_ms = NULL, updated_ms = $1 \
             WHERE state = 'running' AND lease_expires_ms <= $1 \
             RETURNING id, tenant_id, scan_id, state, last_error",
        )
        .bind(now)
        .fetch_all(&mut *conn)
        .await
        .during("reap expired leases")?;
        for row in rows {
            let d = "decode reaped job";
            let id: i64 = row.try_get("id").during(d)?;
            let state: String = row.try_get("state").during(d)?;
            let error: String = row.try_get("last_error").during(d)?;
            tracing::warn!(job_id = id, state = %state, error = %error, "lease expired");
            if state == "dead" {
                let tenant_id: i64 = row.try_get("tenant_id").during(d)?;
                let scan_id: Option<i64> = row.try_get("scan_id").during(d)?;
                self.mark_dead(conn, id, tenant_id, scan_id, &error, "service:queue")
                    .await?;
            }
        }
        Ok(())
    }

    /// Records a dead job: its scan fails, and the audit log says so.
    async fn mark_dead(
        &self,
        conn: &mut AnyConnection,
        job_id: i64,
        tenant_id: i64,
        scan_id: Option<i64>,
        error: &str,
        actor: &str,
    ) -> StoreResult<()> {
        if let Some(scan_id) = scan_id {
            sqlx::query("UPDATE scans SET state = 'failed', updated_ms = $1 WHERE id = $2")
                .bind(now_ms())
                .bind(scan_id)
                .execute(&mut *conn)
                .await
                .during("fail scan")?;
        }
        self.append_audit(
            conn,
            tenant_id,
            NewAudit::new(actor, "job.dead", format!("job:{job_id}"))
                .with_detail(serde_json::json!({ "scan_id": scan_id, "error": error })),
        )
        .await?;
        Ok(())
    }

    async fn claim_postgres(
        &self,
        owner: &str,
        stages: &[Stage],
        limit: i64,
        now: i64,
    ) -> StoreResult<Vec<Job>> {
        let mut conn = self.pool.acquire().await.during("acquire connection")?;
        {
            let mut tx = sqlx::Connection::begin(&mut *conn)
                .await
                .during("begin reap")?;
            self.reap_expired(&mut tx, now).await?;
            tx.commit().await.during("commit reap")?;
        }
        let rows = sqlx::query(sqlx::AssertSqlSafe(format!(
            "WITH picked AS MATERIALIZED ( \
                 SELECT id FROM jobs \
                 WHERE state = 'queued' AND stage IN ({stages}) AND run_at_ms <= $1 \
                 ORDER BY run_at_ms, id LIMIT $2 \
                 FOR UPDATE SKIP LOCKED) \
             UPDATE jobs SET state = 'running', attempt = jobs.attempt + 1, lease_owner = $3, \
                 lease_expires_ms = $4, updated_ms = $1 \
             FROM picked WHERE jobs.id = picked.id \
             RETURNING {cols}",
            stages = stage_list(stages),
            cols = rows::JOB_COLUMNS
                .split(", ")
                .map(|c| format!("jobs.{c}"))
                .collect::<Vec<_>>()
                .join(", ")
        )))
        .bind(now)
        .bind(limit)
        .bind(owner)
        .bind(now + self.config.queue.lease_ms)
        .fetch_all(&mut *conn)
        .await
        .during("claim jobs")?;
        rows.iter().map(rows::job).collect()
    }

    async fn claim_sqlite(
        &self,
        owner: &str,
        stages: &[Stage],
        limit: i64,
        now: i64,
    ) -> StoreResult<Vec<Job>> {
        let mut tx = self.begin_write().await?;
        if self.reap_due(now) {
            self.reap_expired(&mut tx, now).await?;
        }
        let rows = sqlx::query(sqlx::AssertSqlSafe(format!(
            "UPDATE jobs SET state = 'running', attempt = attempt + 1, lease_owner = $3, \
                 lease_expires_ms = $4, updated_ms = $1 \
             WHERE id IN (SELECT id FROM jobs \
                 WHERE state = 'queued' AND stage IN ({stages}) AND run_at_ms <= $1 \
                 ORDER BY run_at_ms, id LIMIT $2) \
             RETURNING {cols}",
            stages = stage_list(stages),
            cols = rows::JOB_COLUMNS
        )))
        .bind(now)
        .bind(limit)
        .bind(owner)
        .bind(now + self.config.queue.lease_ms)
        .fetch_all(&mut *tx)
        .await
        .during("claim jobs")?;
        tx.commit().await.during("commit claim")?;
        rows.iter().map(rows::job).collect()
    }

    /// The fenced update every lease call starts with; `LeaseLost` when it matched nothing.
    async fn fenced(
        &self,
        conn: &mut AnyConnection,
        lease: &Lease,
        set: &'static str,
        bind_first: i64,
    ) -> StoreResult<()> {
        let done = sqlx::query(sqlx::AssertSqlSafe(format!(
            "UPDATE jobs SET {set} WHERE id = $2 AND lease_owner = $3 AND attempt = $4 AND state = 'running'"
        )))
        .bind(bind_first)
        .bind(lease.job_id())
        .bind(&lease.owner)
        .bind(lease.attempt())
        .execute(&mut *conn)
        .await
        .during("update leased job")?;
        if done.rows_affected() == 0 {
            return Err(lease.lost());
        }
        Ok(())
    }

    /// After a job completed: its scan moves to the stage's state and the next stage is
    /// enqueued, in the caller's transaction.
    async fn advance_scan(
        &self,
        conn: &mut AnyConnection,
        lease: &Lease,
        now: i64,
    ) -> StoreResult<Option<Enqueued>> {
        let Some(scan_id) = lease.job.scan_id else {
            return Ok(None);
        };
        sqlx::query("UPDATE scans SET state = $1, progress = $2, updated_ms = $3 WHERE id = $4")
            .bind(lease.job.stage.state_after().as_str())
            .bind(if lease.job.stage.next().is_some() {
                0.0
            } else {
                1.0
            })
            .bind(now)
            .bind(scan_id)
            .execute(&mut *conn)
            .await
            .during("advance scan")?;
        match lease.job.stage.next() {
            Some(stage) => Ok(Some(
                self.enqueue_in(conn, lease.job.tenant_id, &NewJob::for_scan(stage, scan_id))
                    .await?,
            )),
            None => Ok(None),
        }
    }

    /// Completes up to [`MAX_BATCH`] leases with one fenced statement and one commit.
    async fn complete_chunk(
        &self,
        leases: &[Lease],
    ) -> StoreResult<Vec<StoreResult<Option<Enqueued>>>> {
        let now = now_ms();
        let fences: Vec<String> = (0..leases.len())
            .map(|i| {
                let b = 2 + 3 * i;
                format!(
                    "(id = ${} AND lease_owner = ${} AND attempt = ${})",
                    b,
                    b + 1,
                    b + 2
                )
            })
            .collect();
        let sql = format!(
            "UPDATE jobs SET {COMPLETED} WHERE state = 'running' AND ({}) RETURNING id, attempt",
            fences.join(" OR ")
        );
        let mut tx = self.begin_write().await?;
        let mut q = sqlx::query(sqlx::AssertSqlSafe(sql)).bind(now);
        for l in leases {
            q = q.bind(l.job_id()).bind(l.owner.as_str()).bind(l.attempt());
        }
        let rows = q.fetch_all(&mut *tx).await.during("complete jobs")?;
        let mut completed = std::collections::HashSet::with_capacity(rows.len());
        for row in &rows {
            let id: i64 = row.try_get("id").during("decode completed job")?;
            let attempt: i64 = row.try_get("attempt").during("decode completed job")?;
            completed.insert((id, attempt));
        }
        let mut out = Vec::with_capacity(leases.len());
        let mut woke = false;
        for l in leases {
            if completed.contains(&(l.job_id(), l.attempt())) {
                let next = self.advance_scan(&mut tx, l, now).await?;
                woke |= next.is_some();
                out.push(Ok(next));
            } else {
                out.push(Err(l.lost()));
            }
        }
        tx.commit().await.during("commit completions")?;
        if woke {
            self.wake_local();
        }
        Ok(out)
    }

    async fn write_output(
        &self,
        conn: &mut AnyConnection,
        lease: &Lease,
        output: StageOutput,
    ) -> StoreResult<()> {
        let job = &lease.job;
        let actor = format!("service:{}", lease.owner);
        let scan_id = match (&output, job.scan_id) {
            (StageOutput::Nothing, _) => return Ok(()),
            (_, Some(id)) => id,
            (_, None) => {
                return Err(StoreError::Invalid {
                    field: "stage output",
                    message: format!("job {} has no scan to attach its output to", job.id),
                });
            }
        };
        let now = now_ms();
        match output {
            StageOutput::Nothing => {}
            StageOutput::Detections {
                detections,
                figures,
            } => {
                sqlx::query(
                    "INSERT INTO results (scan_id, tenant_id, job_id, detections_json, figures_json, created_ms) \
                     VALUES ($1, $2, $3, $4, $5, $6) \
                     ON CONFLICT (scan_id) DO UPDATE SET job_id = excluded.job_id, \
                         detections_json = excluded.detections_json, figures_json = excluded.figures_json, \
                         created_ms = excluded.created_ms",
                )
                .bind(scan_id)
                .bind(job.tenant_id)
                .bind(job.id)
                .bind(detections.to_string())
                .bind(figures.to_string())
                .bind(now)
                .execute(&mut *conn)
                .await
                .during("write result")?;
                self.append_audit(
                    conn,
                    job.tenant_id,
                    NewAudit::new(actor, "result.write", format!("scan:{scan_id}"))
                        .with_detail(serde_json::json!({ "job_id": job.id })),
                )
                .await?;
            }
            StageOutput::Meshes(meshes) => {
                for (kind, glb) in meshes {
                    let stored = compress_mesh(scan_id, kind, &glb, self.config.max_mesh_bytes)?;
                    sqlx::query(
                        "INSERT INTO meshes (tenant_id, scan_id, kind, format, size_bytes, raw_size_bytes, data, created_ms) \
                         VALUES ($1, $2, $3, $4, $5, $6, $7, $8) \
                         ON CONFLICT (scan_id, kind) DO UPDATE SET format = excluded.format, \
                             size_bytes = excluded.size_bytes, raw_size_bytes = excluded.raw_size_bytes, \
                             data = excluded.data, created_ms = excluded.created_ms",
                    )
                    .bind(job.tenant_id)
                    .bind(scan_id)
                    .bind(kind.as_str())
                    .bind(&stored.format)
                    .bind(stored.size_bytes)
                    .bind(stored.raw_size_bytes)
                    .bind(stored.data)
                    .bind(now)
                    .execute(&mut *conn)
                    .await
                    .during("write mesh")?;
                    self.append_audit(
                        conn,
                        job.tenant_id,
                        NewAudit::new(actor.clone(), "mesh.write", format!("scan:{scan_id}"))
                            .with_detail(serde_json::json!({
                                "kind": kind.as_str(),
                                "size_bytes": stored.size_bytes,
                                "raw_size_bytes": stored.raw_size_bytes,
                            })),
                    )
                    .await?;
                }
            }
        }
        Ok(())
    }
}

#[async_trait]
impl JobQueue for SqlStore {
    async fn enqueue(&self, p: &Principal, job: &NewJob) -> StoreResult<Enqueued> {
        p.require(Scope::JobsRead)?;
        let mut tx = self.begin_write().await?;
        if let Some(scan_id) = job.scan_id {
            self.owned(&mut tx, "scans", "scan", scan_id, p.tenant_id)
                .await?;
        }
        let enqueued = self.enqueue_in(&mut tx, p.tenant_id, job).await?;
        if let Enqueued::New(id) = enqueued {
            self.append_audit(
                &mut tx,
                p.tenant_id,
                NewAudit::new(p.actor(), "job.enqueue", format!("job:{id}")).with_detail(
                    serde_json::json!({ "stage": job.stage.as_str(), "scan_id": job.scan_id }),
                ),
            )
            .await?;
        }
        tx.commit().await.during("commit enqueue")?;
        self.wake_local();
        Ok(enqueued)
    }

    async fn enqueue_batch(&self, p: &Principal, jobs: &[NewJob]) -> StoreResult<Vec<Enqueued>> {
        p.require(Scope::JobsRead)?;
        let mut tx = self.begin_write().await?;
        let mut out = Vec::with_capacity(jobs.len());
        for job in jobs {
            if let Some(scan_id) = job.scan_id {
                self.owned(&mut tx, "scans", "scan", scan_id, p.tenant_id)
                    .await?;
            }
            out.push(self.enqueue_in(&mut tx, p.tenant_id, job).await?);
        }
        let new = out.iter().filter(|e| matches!(e, Enqueued::New(_))).count();
        self.append_audit(
            &mut tx,
            p.tenant_id,
            NewAudit::new(p.actor(), "job.enqueue_batch", format!("jobs:{new}")).with_detail(
                serde_json::json!({
                    "new": new,
                    "duplicates": out.len() - new,
                    "first": out.first().map(|e| e.id()),
                    "last": out.last().map(|e| e.id()),
                }),
            ),
        )
        .await?;
        tx.commit().await.during("commit enqueue batch")?;
        self.wake_local();
        Ok(out)
    }

    async fn claim(&self, owner: &str, stages: &[Stage], limit: i64) -> StoreResult<Vec<Lease>> {
        if stages.is_empty() || limit <= 0 {
            return Ok(Vec::new());
        }
        if owner.is_empty() || owner.len() > 200 {
            return Err(StoreError::Invalid {
                field: "worker id",
                message: format!("{owner:?}: expected 1 to 200 characters"),
            });
        }
        let now = now_ms();
        let jobs = match self.dialect {
            Dialect::Postgres => self.claim_postgres(owner, stages, limit, now).await?,
            Dialect::Sqlite => self.claim_sqlite(owner, stages, limit, now).await?,
        };
        Ok(jobs
            .into_iter()
            .map(|job| Lease {
                job,
                owner: owner.to_string(),
            })
            .collect())
    }

    async fn heartbeat(&self, lease: &Lease) -> StoreResult<i64> {
        let expires = now_ms() + self.config.queue.lease_ms;
        let mut conn = self.pool.acquire().await.during("acquire connection")?;
        self.fenced(&mut conn, lease, "lease_expires_ms = $1", expires)
            .await?;
        Ok(expires)
    }

    async fn report_progress(&self, lease: &Lease, progress: f64) -> StoreResult<()> {
        if !(0.0..=1.0).contains(&progress) {
            return Err(StoreError::Invalid {
                field: "progress",
                message: format!("is {progress}, expected 0 to 1"),
            });
        }
        let mut tx = self.begin_write().await?;
        self.fenced(&mut tx, lease, "updated_ms = $1", now_ms())
            .await?;
        if let Some(scan_id) = lease.job.scan_id {
            sqlx::query("UPDATE scans SET progress = $1, updated_ms = $2 WHERE id = $3")
                .bind(progress)
                .bind(now_ms())
                .bind(scan_id)
                .execute(&mut *tx)
                .await
                .during("report progress")?;
        }
        tx.commit().await.during("commit progress")?;
        Ok(())
    }

    async fn complete(&self, lease: &Lease, output: StageOutput) -> StoreResult<Option<Enqueued>> {
        let now = now_ms();
        let mut tx = self.begin_write().await?;
        self.fenced(&mut tx, lease, COMPLETED, now).await?;
        self.write_output(&mut tx, lease, output).await?;
        let next = self.advance_scan(&mut tx, lease, now).await?;
        tx.commit().await.during("commit completion")?;
        if next.is_some() {
            self.wake_local();
        }
        Ok(next)
    }

    async fn complete_batch(
        &self,
        leases: &[Lease],
    ) -> StoreResult<Vec<StoreResult<Option<Enqueued>>>> {
        let mut out = Vec::with_capacity(leases.len());
        for chunk in leases.chunks(MAX_BATCH) {
            out.extend(self.complete_chunk(chunk).await?);
        }
        Ok(out)
    }

    async fn fail(&self, lease: &Lease, error: &str) -> StoreResult<FailOutcome> {
        let now = now_ms();
        let error = truncate(error);
        let dead = lease.attempt() >= lease.job.max_attempts;
        let run_at = now
            + self
                .config
                .queue
                .backoff_ms(lease.job_id(), lease.attempt());
        let mut tx = self.begin_write().await?;
        let done = sqlx::query(
            "UPDATE jobs SET state = $1, last_error = $2, run_at_ms = $3, finished_ms = $4, \
                 lease_owner = NULL, lease_expires_ms = NULL, updated_ms = $5 \
             WHERE id = $6 AND lease_owner = $7 AND attempt = $8 AND state = 'running'",
        )
        .bind(if dead { "dead" } else { "queued" })
        .bind(&error)
        .bind(if dead { now } else { run_at })
        .bind(if dead { Some(now) } else { None })
        .bind(now)
        .bind(lease.job_id())
        .bind(&lease.owner)
        .bind(lease.attempt())
        .execute(&mut *tx)
        .await
        .during("fail job")?;
        if done.rows_affected() == 0 {
            return Err(lease.lost());
        }
        if dead {
            self.mark_dead(
                &mut tx,
                lease.job_id(),
                lease.job.tenant_id,
                lease.job.scan_id,
                &error,
                &format!("service:{}", lease.owner),
            )
            .await?;
        }
        tx.commit().await.during("commit failure")?;
        tracing::warn!(
            job_id = lease.job_id(),
            attempt = lease.attempt(),
            dead,
            error = %error,
            "job attempt failed"
        );
        Ok(if dead {
            FailOutcome::Dead
        } else {
            FailOutcome::Retry { run_at_ms: run_at }
        })
    }

    async fn job(&self, p: &Principal, job_id: i64) -> StoreResult<Job> {
        p.require(Scope::JobsRead)?;
        let row = sqlx::query(sqlx::AssertSqlSafe(format!(
            "SELECT {} FROM jobs WHERE id = $1 AND tenant_id = $2",
            rows::JOB_COLUMNS
        )))
        .bind(job_id)
        .bind(p.tenant_id)
        .fetch_optional(&self.pool)
        .await
        .during("read job")?
        .ok_or_else(|| StoreError::NotFound {
            kind: "job",
            id: job_id.to_string(),
        })?;
        rows::job(&row)
    }

    async fn dead_jobs(&self, p: &Principal) -> StoreResult<Vec<Job>> {
        p.require(Scope::JobsRead)?;
        let rows = sqlx::query(sqlx::AssertSqlSafe(format!(
            "SELECT {} FROM jobs WHERE tenant_id = $1 AND state = 'dead' ORDER BY id DESC LIMIT 1000",
            rows::JOB_COLUMNS
        )))
        .bind(p.tenant_id)
        .fetch_all(&self.pool)
        .await
        .during("read dead jobs")?;
        rows.iter().map(rows::job).collect()
    }

    async fn queue_depth(&self) -> StoreResult<Vec<StageDepth>> {
        let rows = sqlx::query(
            "SELECT stage, \
                 COUNT(*) FILTER (WHERE state = 'queued' AND run_at_ms <= $1) AS ready, \
                 COUNT(*) FILTER (WHERE state = 'queued' AND run_at_ms > $1) AS scheduled, \
                 COUNT(*) FILTER (WHERE state = 'running') AS running \
             FROM jobs WHERE state IN ('queued', 'running') GROUP BY stage",
        )
        .bind(now_ms())
        .fetch_all(&self.pool)
        .await
        .during("queue depth")?;
        let mut depths: Vec<StageDepth> = Stage::ALL
            .into_iter()
            .map(|stage| StageDepth {
                stage,
                ready: 0,
                scheduled: 0,
                running: 0,
            })
            .collect();
        for row in rows {
            let d = "decode queue depth";
            let stage = Stage::parse(&row.try_get::<String, _>("stage").during(d)?)?;
            if let Some(slot) = depths.iter_mut().find(|s| s.stage == stage) {
                slot.ready = row.try_get("ready").during(d)?;
                slot.scheduled = row.try_get("scheduled").during(d)?;
                slot.running = row.try_get("running").during(d)?;
            }
        }
        Ok(depths)
    }

    async fn wait_for_work(&self, timeout: Duration) -> StoreResult<bool> {
        if self.dialect == Dialect::Postgres {
            self.start_listener();
        }
        Ok(tokio::time::timeout(timeout, self.wakeups.notified())
            .await
            .is_ok())
    }
}

impl SqlStore {
    /// Starts (once) the task that turns Postgres notifications into local wake-ups.
    fn start_listener(&self) {
        let url = self.config.database_url.clone();
        let wakeups = self.wakeups.clone();
        self.listener_started.call_once(move || {
            tokio::spawn(async move {
                loop {
                    match sqlx::postgres::PgListener::connect(&url).await {
                        Ok(mut listener) => {
                            if let Err(e) = listener.listen(JOBS_CHANNEL).await {
                                tracing::warn!(error = %e, "LISTEN failed; polling");
                            } else {
                                loop {
                                    match listener.recv().await {
                                        Ok(_) => wakeups.notify_waiters(),
                                        Err(e) => {
                                            tracing::warn!(error = %e, "job listener lost; reconnecting");
                                            break;
                                        }
                                    }
                                }
                            }
                        }
                        Err(e) => tracing::warn!(error = %e, "cannot LISTEN for jobs; polling"),
                    }
                    tokio::time::sleep(Duration::from_secs(1)).await;
                }
            });
        });
    }
}
