//! Everything NIRF's services keep, behind one repository trait: tenants and their sites,
//! rooms, devices and operators; tokens (salted hashes only); scans and their frames; the job
//! queue (leases fenced on owner and attempt, backoff, dead jobs, dedupe, stage chaining);
//! detection results; meshes; and the hash-chained audit log. It runs on PostgreSQL for scale
//! and on SQLite as the embedded default. Frame payloads go to an object store.
//!
//! # Layout
//! - [`repository`]: the [`Repository`] traits services program against.
//! - [`sql`]: [`SqlStore`], the implementation on PostgreSQL and SQLite, and its migrations.
//! - [`auth`]: scopes, principals and bearer tokens.
//! - [`queue`]: stages, jobs, leases, outcomes and the retry policy.
//! - [`audit`]: the audit chain's hashing and verification.
//! - [`mesh`]: meshes as stored (GLB, zstd, size cap).
//! - [`objects`]: frame payloads in an object store (directory, S3, memory).
//! - [`model`]: the rows as Rust values.
//! - `test_support` (feature `test-support`): fresh PostgreSQL databases for tests.
//! - [`error`]: the store's one error type.

pub mod audit;
pub mod auth;
pub mod error;
pub mod mesh;
pub mod model;
pub mod objects;
pub mod queue;
pub mod repository;
pub mod sql;
#[cfg(feature = "test-support")]
pub mod test_support;

pub use auth::{IssuedToken, Principal, Scope, Subject};
pub use error::{StoreError, StoreResult};
pub use objects::{FrameObjects, ObjectStoreConfig, PutOutcome};
pub use queue::{
    Enqueued, FailOutcome, Job, JobState, Lease, NewJob, QueueConfig, Stage, StageOutput,
};
pub use repository::{
    AuditLog, Backend, JobQueue, Repository, ScanRepository, TenancyRepository, TokenSubject,
};
pub use sql::{Dialect, SqlStore, StoreConfig};
