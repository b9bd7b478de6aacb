//! The store's one error type.

/// Everything that can go wrong in the store. Messages name the table, the id or the field that
/// was wrong, and never contain a token's secret.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    /// The database URL or the object store URL could not be used.
    #[error("{what}: {message}")]
    Config {
        /// Which setting was wrong.
        what: &'static str,
        /// What was wrong with it.
        message: String,
    },
    /// The database refused or failed a statement.
    #[error("database error during {during}: {source}")]
    Database {
        /// What the store was doing.
        during: &'static str,
        /// The driver's error.
        #[source]
        source: sqlx::Error,
    },
    /// A migration failed or the database holds a migration this build does not know.
    #[error("migration {version} ({name}): {message}")]
    Migration {
        /// The migration's version number.
        version: i64,
        /// The migration's name.
        name: String,
        /// What went wrong.
        message: String,
    },
    /// No row with this id exists for the caller's tenant (rows of other tenants read as absent).
    #[error("{kind} {id} not found")]
    NotFound {
        /// What was looked up (`scan`, `job`, ...).
        kind: &'static str,
        /// The id asked for.
        id: String,
    },
    /// The token is missing, malformed, unknown, expired or revoked.
    #[error("unauthenticated: {0}")]
    Unauthenticated(String),
    /// The caller is authenticated but lacks a scope or acts outside its room or device.
    #[error("forbidden: {0}")]
    Forbidden(String),
    /// The request conflicts with what is stored (a name taken, a frame stored with other bytes,
    /// a scan no longer open).
    #[error("conflict: {0}")]
    Conflict(String),
    /// A value given to the store is out of range or malformed.
    #[error("invalid {field}: {message}")]
    Invalid {
        /// The field that was wrong.
        field: &'static str,
        /// What was wrong with it.
        message: String,
    },
    /// The job's lease is no longer held by this worker (it expired and another worker took it
    /// over, or the job finished): the call changed nothing.
    #[error("lease lost: job {job_id} attempt {attempt} is no longer held by {owner}")]
    LeaseLost {
        /// The job.
        job_id: i64,
        /// The attempt the caller held.
        attempt: i64,
        /// The caller's worker id.
        owner: String,
    },
    /// A mesh is larger than the configured cap.
    #[error(
        "mesh {kind} of scan {scan_id} is {size} bytes compressed, over the cap of {cap} bytes"
    )]
    MeshTooLarge {
        /// The mesh kind.
        kind: String,
        /// The scan.
        scan_id: i64,
        /// Its compressed size.
        size: u64,
        /// The cap.
        cap: u64,
    },
    /// The object store failed.
    #[error("object store error at {key}: {source}")]
    Object {
        /// The object's key.
        key: String,
        /// The object store's error.
        #[source]
        source: object_store::Error,
    },
    /// A stored row could not be decoded (a corrupt JSON column, an unknown state).
    #[error("corrupt row in {table}: {message}")]
    Corrupt {
        /// The table.
        table: &'static str,
        /// What was wrong.
        message: String,
    },
}

/// Short for `Result<T, StoreError>`.
pub type StoreResult<T> = Result<T, StoreError>;

/// Attaches what the store was doing to a driver error.
pub(crate) trait DbContext<T> {
    /// Maps a `sqlx::Error` into [`StoreError::Database`].
    fn during(self, during: &'static str) -> StoreResult<T>;
}

impl<T> DbContext<T> for Result<T, sqlx::Error> {
    fn during(self, during: &'static str) -> StoreResult<T> {
        self.map_err(|source| StoreError::Database { during, source })
    }
}
