//! The repository: what the services may ask of the store, as traits any backend implements.
//!
//! Split by concern; [`Repository`] is all of them together and is what services hold (as
//! `Arc<dyn Repository>`). Every method that touches tenant data takes a [`Principal`] and sees
//! only that principal's tenant: another tenant's rows read as not found.

use std::time::Duration;

use async_trait::async_trait;

use crate::audit::AuditVerification;
use crate::auth::{IssuedToken, Principal, Scope};
use crate::error::StoreResult;
use crate::model::{
    AuditEntry, Device, FrameInsert, FrameRecord, MeshKind, NewScan, Operator, Room, Scan,
    ScanResult, Site, StoredMesh, Tenant,
};
use crate::queue::{Enqueued, FailOutcome, Job, Lease, NewJob, Stage, StageDepth, StageOutput};

/// Which database a store runs on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Backend {
    /// PostgreSQL, for scale.
    Postgres,
    /// SQLite, the embedded default.
    Sqlite,
}

/// Whom a token is for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TokenSubject {
    /// A device (edge agent).
    Device(i64),
    /// An operator.
    Operator(i64),
}

/// Tenants, their sites, rooms, devices, operators and tokens.
#[async_trait]
pub trait TenancyRepository: Send + Sync {
    /// Creates a tenant (a trusted, administrative act; `actor` names who did it).
    async fn create_tenant(&self, actor: &str, name: &str) -> StoreResult<Tenant>;
    /// Looks a tenant up by name (administrative).
    async fn tenant_by_name(&self, name: &str) -> StoreResult<Tenant>;
    /// Creates a site. Needs `tenant:admin`.
    async fn create_site(&self, p: &Principal, name: &str) -> StoreResult<Site>;
    /// Creates a room in a site of the principal's tenant. Needs `tenant:admin`.
    async fn create_room(&self, p: &Principal, site_id: i64, name: &str) -> StoreResult<Room>;
    /// Registers a device in a room. Needs `tenant:admin`.
    async fn create_device(&self, p: &Principal, room_id: i64, name: &str) -> StoreResult<Device>;
    /// Registers an operator. Needs `tenant:admin`.
    async fn create_operator(&self, p: &Principal, name: &str) -> StoreResult<Operator>;
    /// Issues a token for a device or operator of the tenant, valid for `ttl`. The plain token is
    /// returned once and never stored. Needs `tenant:admin`.
    async fn issue_token(
        &self,
        p: &Principal,
        subject: TokenSubject,
        scopes: &[Scope],
        ttl: Duration,
    ) -> StoreResult<IssuedToken>;
    /// Revokes a token of the tenant. Needs `tenant:admin`.
    async fn revoke_token(&self, p: &Principal, token_id: i64) -> StoreResult<()>;
    /// Checks a bearer token and returns who it is.
    async fn authenticate(&self, token: &str) -> StoreResult<Principal>;
}

/// Scans, frames, results and meshes.
#[async_trait]
pub trait ScanRepository: Send + Sync {
    /// Opens a scan in the device's room; the same idempotency key returns the same scan
    /// (`false` when it already existed). Needs a device principal with `scans:write`.
    async fn open_scan(&self, p: &Principal, scan: &NewScan) -> StoreResult<(Scan, bool)>;
    /// One scan. Needs `scans:read` (or `scans:write` for the device's own scans).
    async fn scan(&self, p: &Principal, scan_id: i64) -> StoreResult<Scan>;
    /// The tenant's latest scans, newest first. Needs `scans:read`.
    async fn list_scans(&self, p: &Principal, limit: i64) -> StoreResult<Vec<Scan>>;
    /// Records a stored frame of an open scan of the device. The same frame twice is one row;
    /// the same index with another checksum is a conflict.
    async fn record_frame(&self, p: &Principal, frame: &FrameRecord) -> StoreResult<FrameInsert>;
    /// Records stored frames of one open scan of the device in one transaction (one commit,
    /// one advance of the audit chain, which still gets a row per frame). Each frame gets
    /// its own outcome, in order, as [`ScanRepository::record_frame`] would give it; the
    /// outer error is the batch's (the scan not visible, the database failing), and then
    /// nothing was recorded.
    async fn record_frames(
        &self,
        p: &Principal,
        frames: &[FrameRecord],
    ) -> StoreResult<Vec<StoreResult<FrameInsert>>>;
    /// A scan's frame rows, in index order.
    async fn frames(&self, p: &Principal, scan_id: i64) -> StoreResult<Vec<FrameRecord>>;
    /// Commits an open scan: checks that frames `0..expected_frames` are all stored and that
    /// `digest` is [`crate::model::scan_digest`] of their checksums, then queues the train
    /// stage in the same transaction. A repeated commit returns the same job.
    async fn commit_scan(
        &self,
        p: &Principal,
        scan_id: i64,
        expected_frames: i64,
        digest: &str,
    ) -> StoreResult<Enqueued>;
    /// A scan's detection result. Needs `results:read`; every read is audited.
    async fn result(&self, p: &Principal, scan_id: i64) -> StoreResult<ScanResult>;
    /// A scan's mesh. Needs `results:read`; every read is audited.
    async fn mesh(&self, p: &Principal, scan_id: i64, kind: MeshKind) -> StoreResult<StoredMesh>;
}

/// The job queue.
#[async_trait]
pub trait JobQueue: Send + Sync {
    /// Enqueues a job for the principal's tenant (deduplicated on its key). Needs `jobs:read`.
    async fn enqueue(&self, p: &Principal, job: &NewJob) -> StoreResult<Enqueued>;
    /// Enqueues many jobs in one transaction (all or none), audited as one row.
    async fn enqueue_batch(&self, p: &Principal, jobs: &[NewJob]) -> StoreResult<Vec<Enqueued>>;
    /// Claims up to `limit` ready jobs of `stages` for worker `owner`. Expired leases are put
    /// back first (or made dead when their attempts are used up).
    async fn claim(&self, owner: &str, stages: &[Stage], limit: i64) -> StoreResult<Vec<Lease>>;
    /// Extends a lease; returns the new expiry. Fails with `LeaseLost` when it was taken over.
    async fn heartbeat(&self, lease: &Lease) -> StoreResult<i64>;
    /// Sets the scan's progress (0 to 1) for the job's stage; fenced like `heartbeat`.
    async fn report_progress(&self, lease: &Lease, progress: f64) -> StoreResult<()>;
    /// Completes a job, writes its output and enqueues the next stage, all in one transaction.
    async fn complete(&self, lease: &Lease, output: StageOutput) -> StoreResult<Option<Enqueued>>;
    /// Completes many jobs that produced nothing for the database in one transaction (the
    /// batch completion of River and Oban): one result per lease, in order, `LeaseLost` for
    /// those no longer held, the rest completed and their next stages enqueued.
    async fn complete_batch(
        &self,
        leases: &[Lease],
    ) -> StoreResult<Vec<StoreResult<Option<Enqueued>>>>;
    /// Fails an attempt: retried after a backoff, or dead after the last attempt.
    async fn fail(&self, lease: &Lease, error: &str) -> StoreResult<FailOutcome>;
    /// One job of the tenant. Needs `jobs:read`.
    async fn job(&self, p: &Principal, job_id: i64) -> StoreResult<Job>;
    /// The tenant's dead jobs with their last errors, newest first. Needs `jobs:read`.
    async fn dead_jobs(&self, p: &Principal) -> StoreResult<Vec<Job>>;
    /// Ready, scheduled and running jobs per stage, from one query (every stage listed).
    async fn queue_depth(&self) -> StoreResult<Vec<StageDepth>>;
    /// Waits until a job may have become ready or `timeout` passes; `true` on a wake-up.
    async fn wait_for_work(&self, timeout: Duration) -> StoreResult<bool>;
}

/// The audit log.
#[async_trait]
pub trait AuditLog: Send + Sync {
    /// The tenant's audit rows after `after_seq`, oldest first. Needs `tenant:admin`.
    async fn audit_log(
        &self,
        p: &Principal,
        after_seq: i64,
        limit: i64,
    ) -> StoreResult<Vec<AuditEntry>>;
    /// Checks a tenant's whole chain (administrative).
    async fn verify_audit(&self, tenant_id: i64) -> StoreResult<AuditVerification>;
}

/// Everything the store offers.
pub trait Repository: TenancyRepository + ScanRepository + JobQueue + AuditLog {
    /// The database behind it.
    fn backend(&self) -> Backend;
}
