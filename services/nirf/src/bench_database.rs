//! The database a benchmark runs on: a temporary SQLite file by default, or a fresh database
//! `nirf_bench_<pid>` on a given PostgreSQL server, dropped afterwards.

use anyhow::Context;
use nirf_store::Dialect;
use nirf_store::sql::redact_url;

/// A benchmark's database.
pub struct ScratchDatabase {
    /// Its URL.
    pub url: String,
    /// Its dialect.
    pub dialect: Dialect,
    postgres: Option<(String, String)>,
    _dir: tempfile::TempDir,
}

impl ScratchDatabase {
    /// `url` names the server (`postgres://...`) or the SQLite file; `None` is a temporary
    /// SQLite file.
    pub async fn open(url: Option<&str>) -> anyhow::Result<Self> {
        let dir = tempfile::tempdir().context("creating a temporary directory")?;
        let url = url
            .map(str::to_owned)
            .unwrap_or_else(|| format!("sqlite://{}", dir.path().join("bench.db").display()));
        let dialect = Dialect::of_url(&url).context("--database-url")?;
        let (url, postgres) = match dialect {
            Dialect::Postgres => {
                let db = format!("nirf_bench_{}", std::process::id());
                admin_sql(&url, &format!("DROP DATABASE IF EXISTS {db} WITH (FORCE)")).await?;
                admin_sql(&url, &format!("CREATE DATABASE {db}")).await?;
                let mut u = url::Url::parse(&url).context("--database-url")?;
                u.set_path(&db);
                (u.to_string(), Some((url, db)))
            }
            Dialect::Sqlite => (url, None),
        };
        Ok(Self {
            url,
            dialect,
            postgres,
            _dir: dir,
        })
    }

    /// Drops the PostgreSQL database (a SQLite file goes with its directory).
    pub async fn close(self) -> anyhow::Result<()> {
        if let Some((admin, db)) = &self.postgres {
            admin_sql(admin, &format!("DROP DATABASE IF EXISTS {db} WITH (FORCE)")).await?;
        }
        Ok(())
    }
}

async fn admin_sql(url: &str, sql: &str) -> anyhow::Result<()> {
    use sqlx::Connection;
    let mut conn = sqlx::PgConnection::connect(url)
        .await
        .with_context(|| format!("connecting to {}", redact_url(url)))?;
    sqlx::raw_sql(sqlx::AssertSqlSafe(sql.to_string()))
        .execute(&mut conn)
        .await
        .with_context(|| format!("running {sql:?}"))?;
    Ok(())
}
