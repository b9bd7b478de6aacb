//! Fresh PostgreSQL databases for tests (feature `test-support`): each test gets its own on the
//! server at `NIRF_TEST_POSTGRES_URL` (default `postgres://postgres@127.0.0.1:5432/postgres`),
//! dropped again by [`TestDatabase::drop_database`].

use sqlx::Connection;

use crate::error::{DbContext, StoreResult};

/// A database created for one test.
#[derive(Debug, Clone)]
pub struct TestDatabase {
    /// Its URL.
    pub url: String,
    admin: String,
    name: String,
}

/// The server tests use.
pub fn admin_url() -> String {
    std::env::var("NIRF_TEST_POSTGRES_URL")
        .unwrap_or_else(|_| "postgres://postgres@127.0.0.1:5432/postgres".into())
}

async fn run(admin: &str, sql: String) -> StoreResult<()> {
    let mut conn = sqlx::PgConnection::connect(admin)
        .await
        .during("connect to the test PostgreSQL (NIRF_TEST_POSTGRES_URL)")?;
    sqlx::raw_sql(sqlx::AssertSqlSafe(sql))
        .execute(&mut conn)
        .await
        .during("manage the test database")?;
    Ok(())
}

impl TestDatabase {
    /// Creates `nirf_test_<name>_<pid>`, dropping a leftover of the same name first.
    pub async fn create(name: &str) -> StoreResult<TestDatabase> {
        let admin = admin_url();
        let db = format!("nirf_test_{name}_{}", std::process::id());
        run(&admin, format!("DROP DATABASE IF EXISTS {db} WITH (FORCE)")).await?;
        run(&admin, format!("CREATE DATABASE {db}")).await?;
        let mut url = url::Url::parse(&admin).map_err(|e| crate::StoreError::Config {
            what: "NIRF_TEST_POSTGRES_URL",
            message: e.to_string(),
        })?;
        url.set_path(&db);
        Ok(TestDatabase {
            url: url.to_string(),
            admin,
            name: db,
        })
    }

    /// Drops the database (closing its connections).
    pub async fn drop_database(self) -> StoreResult<()> {
        run(
            &self.admin,
            format!("DROP DATABASE IF EXISTS {} WITH (FORCE)", self.name),
        )
        .await
    }
}
