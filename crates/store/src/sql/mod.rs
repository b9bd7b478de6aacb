//! The SQL repository: one implementation over sqlx's `Any` driver, with the few statements
//! that differ between PostgreSQL and SQLite chosen by [`Dialect`] (claiming jobs, locking the
//! audit head, wake-ups, migrations).
//!
//! Both dialects take `$1`-style parameters and keep times as BIGINT milliseconds, ids as
//! BIGINT and JSON as TEXT, so the rest of the SQL is shared text.

mod audit;
mod jobs;
pub mod migrate;
mod rows;
mod scans;
mod tenancy;

use std::str::FromStr;
use std::sync::Arc;
use std::time::Duration;

use serde::{Deserialize, Serialize};
use sqlx::any::{AnyConnectOptions, AnyPoolOptions};
use sqlx::{Any, AnyPool, Executor, Transaction};
use tokio::sync::Notify;

use crate::error::{DbContext, StoreError, StoreResult};
use crate::queue::QueueConfig;
use crate::repository::{Backend, Repository};

/// The store's settings (`[store]` in the service config, `NIRF__STORE__*`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct StoreConfig {
    /// `postgres://user@host:port/db` or `sqlite://path/to/nirf.db`.
    pub database_url: String,
    /// Pool size.
    pub max_connections: u32,
    /// How long SQLite waits for a lock before failing, milliseconds.
    pub busy_timeout_ms: u64,
    /// Largest compressed mesh accepted, bytes.
    pub max_mesh_bytes: u64,
    /// Queue settings.
    pub queue: QueueConfig,
}

impl Default for StoreConfig {
    fn default() -> Self {
        StoreConfig {
            database_url: "sqlite://nirf-data/nirf.db".into(),
            max_connections: 8,
            busy_timeout_ms: 10_000,
            max_mesh_bytes: 16 << 20,
            queue: QueueConfig::default(),
        }
    }
}

impl StoreConfig {
    /// A config for `database_url` with the other settings at their defaults.
    pub fn for_url(database_url: impl Into<String>) -> Self {
        StoreConfig {
            database_url: database_url.into(),
            ..StoreConfig::default()
        }
    }

    /// Checks the settings and returns the dialect the URL names.
    pub fn validate(&self) -> StoreResult<Dialect> {
        self.queue.validate()?;
        if self.max_connections == 0 {
            return Err(StoreError::Invalid {
                field: "store.max_connections",
                message: "is 0, expected at least 1".into(),
            });
        }
        Dialect::of_url(&self.database_url)
    }
}

/// The SQL dialect.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Dialect {
    /// PostgreSQL.
    Postgres,
    /// SQLite.
    Sqlite,
}

impl Dialect {
    /// The dialect a database URL names.
    pub fn of_url(url: &str) -> StoreResult<Dialect> {
        if url.starts_with("postgres://") || url.starts_with("postgresql://") {
            Ok(Dialect::Postgres)
        } else if url.starts_with("sqlite:") {
            Ok(Dialect::Sqlite)
        } else {
            Err(StoreError::Config {
                what: "store.database_url",
                message: format!(
                    "{:?}: expected a postgres://... or sqlite://... URL",
                    redact_url(url)
                ),
            })
        }
    }
}

/// A URL with any password replaced by `***`, for messages and logs.
pub fn redact_url(url: &str) -> String {
    match url::Url::parse(url) {
        Ok(mut u) if u.password().is_some() => {
            let _ = u.set_password(Some("***"));
            u.to_string()
        }
        Ok(_) => url.to_string(),
        Err(_) => "<unparsable URL>".to_string(),
    }
}

/// The repository on PostgreSQL or SQLite.
#[derive(Clone)]
pub struct SqlStore {
    pool: AnyPool,
    dialect: Dialect,
    config: Arc<StoreConfig>,
    /// Wakes workers waiting in `wait_for_work` (fed by LISTEN on Postgres, by enqueues
    /// in-process on SQLite).
    wakeups: Arc<Notify>,
    listener_started: Arc<std::sync::Once>,
    /// When expired leases were last looked for (Unix ms); claims look again only after
    /// [`SqlStore::reap_interval_ms`], so a busy queue does not pay for it on every claim.
    last_reap_ms: Arc<std::sync::atomic::AtomicI64>,
}

/// The channel Postgres notifies when jobs are enqueued.
pub(crate) const JOBS_CHANNEL: &str = "nirf_jobs";

impl SqlStore {
    /// Connects, runs the migrations and returns the store.
    pub async fn connect(config: &StoreConfig) -> StoreResult<SqlStore> {
        let dialect = config.validate()?;
        sqlx::any::install_default_drivers();
        let mut url = config.database_url.clone();
        if dialect == Dialect::Sqlite {
            prepare_sqlite_path(&url)?;
            if !url.contains("mode=") {
                url.push_str(if url.contains('?') {
                    "&mode=rwc"
                } else {
                    "?mode=rwc"
                });
            }
        }
        let options = AnyConnectOptions::from_str(&url).map_err(|e| StoreError::Config {
            what: "store.database_url",
            message: format!("{}: {e}", redact_url(&config.database_url)),
        })?;
        let busy = config.busy_timeout_ms;
        let pool = AnyPoolOptions::new()
            .max_connections(config.max_connections)
            .acquire_timeout(Duration::from_secs(30))
            .after_connect(move |conn, _meta| {
                Box::pin(async move {
                    if conn.backend_name().eq_ignore_ascii_case("sqlite") {
                        conn.execute(sqlx::AssertSqlSafe(format!(
                            "PRAGMA busy_timeout = {busy}; PRAGMA foreign_keys = ON; \
                             PRAGMA journal_mode = WAL; PRAGMA synchronous = NORMAL;"
                        )))
                        .await?;
                    }
                    Ok(())
                })
            })
            .connect_with(options)
            .await
            .map_err(|e| StoreError::Config {
                what: "store.database_url",
                message: format!(
                    "cannot connect to {}: {e}",
                    redact_url(&config.database_url)
                ),
            })?;
        let store = SqlStore {
            pool,
            dialect,
            config: Arc::new(config.clone()),
            wakeups: Arc::new(Notify::new()),
            listener_started: Arc::new(std::sync::Once::new()),
            last_reap_ms: Arc::new(std::sync::atomic::AtomicI64::new(0)),
        };
        migrate::run(&store.pool, dialect).await?;
        tracing::info!(
            database = %redact_url(&config.database_url),
            dialect = ?dialect,
            "store ready"
        );
        Ok(store)
    }

    /// The dialect in use.
    pub fn dialect(&self) -> Dialect {
        self.dialect
    }

    /// The settings the store was opened with.
    pub fn config(&self) -> &StoreConfig {
        &self.config
    }

    /// The connection pool (for tests and benchmarks that inspect rows directly).
    pub fn pool(&self) -> &AnyPool {
        &self.pool
    }

    /// Closes the pool.
    pub async fn close(&self) {
        self.pool.close().await;
    }

    /// Begins a transaction that will write: `BEGIN IMMEDIATE` on SQLite, so the write lock is
    /// taken up front and concurrent writers queue on the busy timeout instead of failing.
    pub(crate) async fn begin_write(&self) -> StoreResult<Transaction<'static, Any>> {
        match self.dialect {
            Dialect::Sqlite => self.pool.begin_with("BEGIN IMMEDIATE").await,
            Dialect::Postgres => self.pool.begin().await,
        }
        .during("begin transaction")
    }

    /// The row lock of a read-modify-write that changes no key: `FOR NO KEY UPDATE` on
    /// Postgres, nothing on SQLite (whose write transactions are serial). Not `FOR UPDATE`:
    /// that conflicts with the `KEY SHARE` locks foreign-key checks take, so two transactions
    /// that each inserted a row referencing a tenant (a frame, an audit row) and then locked
    /// the tenant's audit head deadlocked.
    pub(crate) fn for_update(&self) -> &'static str {
        match self.dialect {
            Dialect::Postgres => " FOR NO KEY UPDATE",
            Dialect::Sqlite => "",
        }
    }
}

impl Repository for SqlStore {
    fn backend(&self) -> Backend {
        match self.dialect {
            Dialect::Postgres => Backend::Postgres,
            Dialect::Sqlite => Backend::Sqlite,
        }
    }
}

/// Creates the directory of a `sqlite://` file URL.
fn prepare_sqlite_path(url: &str) -> StoreResult<()> {
    let path = url
        .trim_start_matches("sqlite://")
        .trim_start_matches("sqlite:")
        .split('?')
        .next()
        .unwrap_or("");
    if path.is_empty() || path == ":memory:" {
        return Err(StoreError::Config {
            what: "store.database_url",
            message: format!(
                "{url:?}: an in-memory SQLite database is one per connection; give a file path"
            ),
        });
    }
    if let Some(dir) = std::path::Path::new(path).parent()
        && !dir.as_os_str().is_empty()
    {
        std::fs::create_dir_all(dir).map_err(|e| StoreError::Config {
            what: "store.database_url",
            message: format!("cannot create {}: {e}", dir.display()),
        })?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn urls_pick_dialects_and_passwords_are_redacted() {
        assert_eq!(
            Dialect::of_url("postgres://a@b/c").ok(),
            Some(Dialect::Postgres)
        );
        assert_eq!(Dialect::of_url("sqlite://x.db").ok(), Some(Dialect::Sqlite));
        let err = Dialect::of_url("mysql://u:hunter2@h/d").expect_err("mysql");
        assert!(!err.to_string().contains("hunter2"), "{err}");
        assert_eq!(
            redact_url("postgres://u:pw@h:5432/d"),
            "postgres://u:***@h:5432/d"
        );
    }
}
