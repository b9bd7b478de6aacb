//! Embedded migrations, one list per dialect, applied in order at start-up and by
//! `nirf migrate`. Each is applied in its own transaction and recorded with a checksum; an
//! applied migration whose text changed, or a database newer than this build, is refused.

use sha2::{Digest, Sha256};
use sqlx::{Any, AnyPool, Connection, Executor, Row};

use super::Dialect;
use crate::error::{DbContext, StoreError, StoreResult};

/// One migration.
#[derive(Debug, Clone, Copy)]
pub struct Migration {
    /// Version, from 1, in order.
    pub version: i64,
    /// Short name.
    pub name: &'static str,
    /// The SQL.
    pub sql: &'static str,
}

const POSTGRES: &[Migration] = &[Migration {
    version: 1,
    name: "init",
    sql: include_str!("../../migrations/postgres/0001_init.sql"),
}];

const SQLITE: &[Migration] = &[Migration {
    version: 1,
    name: "init",
    sql: include_str!("../../migrations/sqlite/0001_init.sql"),
}];

/// The migrations of a dialect.
pub fn migrations(dialect: Dialect) -> &'static [Migration] {
    match dialect {
        Dialect::Postgres => POSTGRES,
        Dialect::Sqlite => SQLITE,
    }
}

/// What a run of the migrations did.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MigrationReport {
    /// Versions applied by this run.
    pub applied: Vec<i64>,
    /// The schema version after the run.
    pub version: i64,
}

fn checksum(sql: &str) -> String {
    hex::encode(Sha256::digest(sql.as_bytes()))
}

const CREATE_TABLE: &str = "CREATE TABLE IF NOT EXISTS nirf_migrations (
    version BIGINT PRIMARY KEY, name TEXT NOT NULL, checksum TEXT NOT NULL, applied_ms BIGINT NOT NULL)";

/// Applies the pending migrations.
pub async fn run(pool: &AnyPool, dialect: Dialect) -> StoreResult<MigrationReport> {
    let mut conn = pool
        .acquire()
        .await
        .during("acquire connection for migrations")?;
    if dialect == Dialect::Postgres {
        // One migrator at a time across processes.
        conn.execute("SELECT pg_advisory_lock(7262738)")
            .await
            .during("take the migration lock")?;
    }
    let result = apply_all(&mut conn, dialect).await;
    if dialect == Dialect::Postgres {
        conn.execute("SELECT pg_advisory_unlock(7262738)")
            .await
            .during("release the migration lock")?;
    }
    result
}

async fn apply_all(
    conn: &mut sqlx::pool::PoolConnection<Any>,
    dialect: Dialect,
) -> StoreResult<MigrationReport> {
    conn.execute(CREATE_TABLE)
        .await
        .during("create nirf_migrations")?;
    let known = migrations(dialect);
    let rows = sqlx::query("SELECT version, name, checksum FROM nirf_migrations ORDER BY version")
        .fetch_all(&mut **conn)
        .await
        .during("read nirf_migrations")?;
    let mut applied_before = Vec::new();
    for row in &rows {
        let version: i64 = row.try_get("version").during("decode nirf_migrations")?;
        let name: String = row.try_get("name").during("decode nirf_migrations")?;
        let sum: String = row.try_get("checksum").during("decode nirf_migrations")?;
        let Some(m) = known.iter().find(|m| m.version == version) else {
            return Err(StoreError::Migration {
                version,
                name,
                message: format!(
                    "the database has it but this build knows migrations up to {}: run a newer nirf",
                    known.last().map_or(0, |m| m.version)
                ),
            });
        };
        if sum != checksum(m.sql) {
            return Err(StoreError::Migration {
                version,
                name,
                message: "was applied with different SQL than this build's (edited after release?)"
                    .into(),
            });
        }
        applied_before.push(version);
    }
    let mut applied = Vec::new();
    for m in known
        .iter()
        .filter(|m| !applied_before.contains(&m.version))
    {
        let mut tx = match dialect {
            Dialect::Sqlite => conn.begin_with("BEGIN IMMEDIATE").await,
            Dialect::Postgres => conn.begin().await,
        }
        .during("begin migration")?;
        let already = sqlx::query("SELECT COUNT(*) AS n FROM nirf_migrations WHERE version = $1")
            .bind(m.version)
            .fetch_one(&mut *tx)
            .await
            .during("check migration")?
            .try_get::<i64, _>("n")
            .during("check migration")?;
        if already > 0 {
            continue;
        }
        tx.execute(sqlx::raw_sql(sqlx::AssertSqlSafe(m.sql)))
            .await
            .map_err(|e| StoreError::Migration {
                version: m.version,
                name: m.name.into(),
                message: e.to_string(),
            })?;
        sqlx::query(
            "INSERT INTO nirf_migrations (version, name, checksum, applied_ms) VALUES ($1, $2, $3, $4)",
        )
        .bind(m.version)
        .bind(m.name)
        .bind(checksum(m.sql))
        .bind(crate::model::now_ms())
        .execute(&mut *tx)
        .await
        .during("record migration")?;
        tx.commit().await.during("commit migration")?;
        tracing::info!(version = m.version, name = m.name, "migration applied");
        applied.push(m.version);
    }
    Ok(MigrationReport {
        applied,
        version: known.last().map_or(0, |m| m.version),
    })
}
