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

/// A tenant provisioned for a test: a site `hq`, a room `lab`, a device `<tenant>-agent` and
/// an hour-long device token.
#[derive(Debug, Clone)]
pub struct ProvisionedDevice {
    /// The tenant.
    pub tenant_id: i64,
    /// A service principal of the tenant with every scope.
    pub admin: crate::Principal,
    /// The room.
    pub room_id: i64,
    /// The device.
    pub device_id: i64,
    /// The device's bearer token.
    pub token: String,
}

/// Creates a tenant named `tenant` with one room and one device, and issues the device a token.
pub async fn provision_device(
    store: &crate::SqlStore,
    tenant: &str,
) -> StoreResult<ProvisionedDevice> {
    use crate::TenancyRepository;
    let t = store.create_tenant("service:test", tenant).await?;
    let admin = crate::Principal::service(t.id, "test");
    let site = store.create_site(&admin, "hq").await?;
    let room = store.create_room(&admin, site.id, "lab").await?;
    let device = store
        .create_device(&admin, room.id, &format!("{tenant}-agent"))
        .await?;
    let token = store
        .issue_token(
            &admin,
            crate::TokenSubject::Device(device.id),
            &[],
            std::time::Duration::from_secs(3600),
        )
        .await?
        .token;
    Ok(ProvisionedDevice {
        tenant_id: t.id,
        admin,
        room_id: room.id,
        device_id: device.id,
        token,
    })
}
