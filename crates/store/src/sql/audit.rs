//! Appending to and reading the audit chain.

use async_trait::async_trait;
use sqlx::{AnyConnection, Row};

use super::{SqlStore, rows};
use crate::audit::{AuditVerification, NewAudit, entry_hash, verify_chain};
use crate::auth::{Principal, Scope};
use crate::error::{DbContext, StoreError, StoreResult};
use crate::model::{AuditEntry, now_ms};
use crate::repository::AuditLog;

/// Audit rows per INSERT statement (nine values each, well inside every database's limit on
/// bound parameters).
const AUDIT_ROWS_PER_STATEMENT: usize = 64;

impl SqlStore {
    /// Appends one row to a tenant's chain inside the caller's transaction, so the audit row
    /// commits with the change it records or not at all.
    pub(crate) async fn append_audit(
        &self,
        conn: &mut AnyConnection,
        tenant_id: i64,
        entry: NewAudit,
    ) -> StoreResult<AuditEntry> {
        let mut rows = self.append_audits(conn, tenant_id, vec![entry]).await?;
        rows.pop().ok_or(StoreError::Database {
            during: "append audit row",
            source: sqlx::Error::RowNotFound,
        })
    }

    /// Appends rows to a tenant's chain, in order, inside the caller's transaction: the
    /// chain's head is locked and advanced once, and the rows go in a few statements.
    pub(crate) async fn append_audits(
        &self,
        conn: &mut AnyConnection,
        tenant_id: i64,
        entries: Vec<NewAudit>,
    ) -> StoreResult<Vec<AuditEntry>> {
        if entries.is_empty() {
            return Ok(Vec::new());
        }
        let head = sqlx::query(sqlx::AssertSqlSafe(format!(
            "SELECT audit_seq, audit_hash FROM tenants WHERE id = $1{}",
            self.for_update()
        )))
        .bind(tenant_id)
        .fetch_optional(&mut *conn)
        .await
        .during("lock audit head")?
        .ok_or_else(|| StoreError::NotFound {
            kind: "tenant",
            id: tenant_id.to_string(),
        })?;
        let mut seq: i64 = head
            .try_get::<i64, _>("audit_seq")
            .during("decode audit head")?;
        let mut prev_hash: String = head.try_get("audit_hash").during("decode audit head")?;
        let at_ms = now_ms();
        let mut out = Vec::with_capacity(entries.len());
        for entry in entries {
            seq += 1;
            let detail = entry.detail.to_string();
            let hash = entry_hash(
                tenant_id,
                seq,
                &entry.actor,
                entry.action,
                &entry.target,
                &detail,
                at_ms,
                &prev_hash,
            );
            out.push(AuditEntry {
                tenant_id,
                seq,
                actor: entry.actor,
                action: entry.action.to_string(),
                target: entry.target,
                detail,
                at_ms,
                prev_hash: std::mem::replace(&mut prev_hash, hash.clone()),
                hash,
            });
        }
        for rows in out.chunks(AUDIT_ROWS_PER_STATEMENT) {
            let values: Vec<String> = (0..rows.len())
                .map(|r| {
                    let b = r * 9;
                    format!(
                        "(${}, ${}, ${}, ${}, ${}, ${}, ${}, ${}, ${})",
                        b + 1,
                        b + 2,
                        b + 3,
                        b + 4,
                        b + 5,
                        b + 6,
                        b + 7,
                        b + 8,
                        b + 9
                    )
                })
                .collect();
            let sql = format!(
                "INSERT INTO audit_log (tenant_id, seq, actor, action, target, detail, at_ms, prev_hash, hash) VALUES {}",
                values.join(", ")
            );
            let mut query = sqlx::query(sqlx::AssertSqlSafe(sql));
            for row in rows {
                query = query
                    .bind(row.tenant_id)
                    .bind(row.seq)
                    .bind(row.actor.clone())
                    .bind(row.action.clone())
                    .bind(row.target.clone())
                    .bind(row.detail.clone())
                    .bind(row.at_ms)
                    .bind(row.prev_hash.clone())
                    .bind(row.hash.clone());
            }
            query
                .execute(&mut *conn)
                .await
                .during("append audit rows")?;
        }
        sqlx::query("UPDATE tenants SET audit_seq = $1, audit_hash = $2 WHERE id = $3")
            .bind(seq)
            .bind(&prev_hash)
            .bind(tenant_id)
            .execute(&mut *conn)
            .await
            .during("advance audit head")?;
        Ok(out)
    }
}

#[async_trait]
impl AuditLog for SqlStore {
    async fn audit_log(
        &self,
        p: &Principal,
        after_seq: i64,
        limit: i64,
    ) -> StoreResult<Vec<AuditEntry>> {
        p.require(Scope::Admin)?;
        let rows = sqlx::query(sqlx::AssertSqlSafe(format!(
            "SELECT {} FROM audit_log WHERE tenant_id = $1 AND seq > $2 ORDER BY seq LIMIT $3",
            rows::AUDIT_COLUMNS
        )))
        .bind(p.tenant_id)
        .bind(after_seq)
        .bind(limit.clamp(1, 10_000))
        .fetch_all(&self.pool)
        .await
        .during("read audit log")?;
        rows.iter().map(rows::audit_entry).collect()
    }

    async fn verify_audit(&self, tenant_id: i64) -> StoreResult<AuditVerification> {
        let mut tx = self.pool.begin().await.during("begin audit verification")?;
        let head = sqlx::query("SELECT audit_seq, audit_hash FROM tenants WHERE id = $1")
            .bind(tenant_id)
            .fetch_optional(&mut *tx)
            .await
            .during("read audit head")?
            .ok_or_else(|| StoreError::NotFound {
                kind: "tenant",
                id: tenant_id.to_string(),
            })?;
        let rows = sqlx::query(sqlx::AssertSqlSafe(format!(
            "SELECT {} FROM audit_log WHERE tenant_id = $1 ORDER BY seq",
            rows::AUDIT_COLUMNS
        )))
        .bind(tenant_id)
        .fetch_all(&mut *tx)
        .await
        .during("read audit log")?;
        tx.commit().await.during("end audit verification")?;
        let entries = rows
            .iter()
            .map(rows::audit_entry)
            .collect::<StoreResult<Vec<_>>>()?;
        Ok(verify_chain(
            &entries,
            head.try_get("audit_seq").during("decode audit head")?,
            &head
                .try_get::<String, _>("audit_hash")
                .during("decode audit head")?,
        ))
    }
}
