//! The job queue's vocabulary: stages, job rows, leases, outcomes and the retry policy.
//!
//! The queue lives in the `jobs` table. A worker claims ready jobs (or jobs whose lease
//! expired), which takes a lease `(id, owner, attempt)`; heartbeat, progress, complete and fail
//! are fenced on that triple, so a worker whose lease was taken over changes nothing. Completing
//! a stage enqueues the next one in the same transaction.

use serde::{Deserialize, Serialize};

use crate::error::{StoreError, StoreResult};
use crate::model::{MeshKind, ScanState};

/// A job stage. Scans pass through train, detect and mesh in that order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Stage {
    /// Train the field on the scan's frames.
    Train,
    /// Run the coarse and fine stages on the trained field.
    Detect,
    /// Build the meshes of the grid and the field.
    Mesh,
}

impl Stage {
    /// Every stage, in pipeline order.
    pub const ALL: [Stage; 3] = [Stage::Train, Stage::Detect, Stage::Mesh];

    /// The stage's name in the `jobs.stage` column.
    pub fn as_str(self) -> &'static str {
        match self {
            Stage::Train => "train",
            Stage::Detect => "detect",
            Stage::Mesh => "mesh",
        }
    }

    /// Parses a stage name.
    pub fn parse(s: &str) -> StoreResult<Stage> {
        Stage::ALL
            .into_iter()
            .find(|st| st.as_str() == s)
            .ok_or_else(|| StoreError::Invalid {
                field: "stage",
                message: format!("unknown stage {s:?}, expected train, detect or mesh"),
            })
    }

    /// The stage enqueued when this one completes.
    pub fn next(self) -> Option<Stage> {
        match self {
            Stage::Train => Some(Stage::Detect),
            Stage::Detect => Some(Stage::Mesh),
            Stage::Mesh => None,
        }
    }

    /// The scan's state once this stage has completed.
    pub fn state_after(self) -> ScanState {
        match self {
            Stage::Train => ScanState::Trained,
            Stage::Detect => ScanState::Detected,
            Stage::Mesh => ScanState::Done,
        }
    }

    /// The dedupe key that makes this stage run once per scan.
    pub fn dedupe_key(self, scan_id: i64) -> String {
        format!("scan:{scan_id}:{}", self.as_str())
    }
}

/// Where a job is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum JobState {
    /// Waiting for its `run_at`.
    Queued,
    /// Leased by a worker.
    Running,
    /// Finished.
    Succeeded,
    /// Failed its last attempt; kept with its last error.
    Dead,
}

impl JobState {
    /// Parses the `jobs.state` column.
    pub fn parse(s: &str) -> StoreResult<JobState> {
        Ok(match s {
            "queued" => JobState::Queued,
            "running" => JobState::Running,
            "succeeded" => JobState::Succeeded,
            "dead" => JobState::Dead,
            other => {
                return Err(StoreError::Corrupt {
                    table: "jobs",
                    message: format!("unknown state {other:?}"),
                });
            }
        })
    }
}

/// A job row.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Job {
    /// Row id.
    pub id: i64,
    /// Owning tenant.
    pub tenant_id: i64,
    /// The scan it works on, if any.
    pub scan_id: Option<i64>,
    /// Its stage.
    pub stage: Stage,
    /// Where it is.
    pub state: JobState,
    /// Stage-specific parameters, JSON.
    pub payload: serde_json::Value,
    /// Dedupe key, unique among queued and running jobs.
    pub dedupe_key: Option<String>,
    /// Attempts started so far (each claim, including a takeover, counts one).
    pub attempt: i64,
    /// Attempts allowed before the job is dead.
    pub max_attempts: i64,
    /// Earliest time to run.
    pub run_at_ms: i64,
    /// The worker holding the lease.
    pub lease_owner: Option<String>,
    /// When the lease runs out.
    pub lease_expires_ms: Option<i64>,
    /// The last failure's message.
    pub last_error: Option<String>,
    /// Creation time.
    pub created_ms: i64,
    /// When it succeeded or died.
    pub finished_ms: Option<i64>,
}

/// A job to enqueue.
#[derive(Debug, Clone, PartialEq)]
pub struct NewJob {
    /// Its stage.
    pub stage: Stage,
    /// The scan it works on.
    pub scan_id: Option<i64>,
    /// Parameters.
    pub payload: serde_json::Value,
    /// Dedupe key; `None` for none.
    pub dedupe_key: Option<String>,
    /// Attempts allowed; `None` for the queue's default.
    pub max_attempts: Option<i64>,
    /// Delay before it may run, milliseconds.
    pub delay_ms: i64,
}

impl NewJob {
    /// The job for `stage` of `scan_id`, deduplicated per scan and stage.
    pub fn for_scan(stage: Stage, scan_id: i64) -> NewJob {
        NewJob {
            stage,
            scan_id: Some(scan_id),
            payload: serde_json::json!({ "scan_id": scan_id }),
            dedupe_key: Some(stage.dedupe_key(scan_id)),
            max_attempts: None,
            delay_ms: 0,
        }
    }
}

/// What an enqueue did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Enqueued {
    /// A new job with this id.
    New(i64),
    /// A live job with the same dedupe key exists: its id.
    Duplicate(i64),
}

impl Enqueued {
    /// The job's id, new or existing.
    pub fn id(self) -> i64 {
        match self {
            Enqueued::New(id) | Enqueued::Duplicate(id) => id,
        }
    }
}

/// A claimed job and the lease that fences every later call about it.
#[derive(Debug, Clone, PartialEq)]
pub struct Lease {
    /// The job as claimed (state running, attempt already counted).
    pub job: Job,
    /// The worker id that holds it.
    pub owner: String,
}

impl Lease {
    /// The job's id.
    pub fn job_id(&self) -> i64 {
        self.job.id
    }

    /// The attempt this lease is for.
    pub fn attempt(&self) -> i64 {
        self.job.attempt
    }

    /// The error for a call made on this lease after it was lost.
    pub fn lost(&self) -> StoreError {
        StoreError::LeaseLost {
            job_id: self.job_id(),
            attempt: self.attempt(),
            owner: self.owner.clone(),
        }
    }
}

/// What a stage produced, written in the transaction that completes its job.
#[derive(Debug, Clone, PartialEq, Default)]
pub enum StageOutput {
    /// Nothing for the database (the train stage keeps its checkpoint in the object store).
    #[default]
    Nothing,
    /// The detect stage's result.
    Detections {
        /// The `nirf-detections/1` document.
        detections: serde_json::Value,
        /// Per-stage figures.
        figures: serde_json::Value,
    },
    /// The mesh stage's meshes: kind and uncompressed binary glTF.
    Meshes(Vec<(MeshKind, Vec<u8>)>),
}

/// What a failure did to the job.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FailOutcome {
    /// Queued again to run at this time.
    Retry {
        /// When it may run again.
        run_at_ms: i64,
    },
    /// No attempts left: the job is dead and keeps its error.
    Dead,
}

/// Queue depth of one stage.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct StageDepth {
    /// The stage.
    pub stage: Stage,
    /// Jobs ready to run now.
    pub ready: i64,
    /// Jobs queued for later (backing off or delayed).
    pub scheduled: i64,
    /// Jobs leased by workers.
    pub running: i64,
}

/// The PostgreSQL query a KEDA `postgresql` scaler runs to size the workers of one stage: jobs
/// of that stage ready now or running (one number, from the same partial indexes the queue
/// uses).
pub fn keda_depth_query(stage: Stage) -> String {
    format!(
        "SELECT COUNT(*) FROM jobs WHERE stage = '{}' AND \
         ((state = 'queued' AND run_at_ms <= CAST(EXTRACT(EPOCH FROM clock_timestamp()) * 1000 AS BIGINT)) \
          OR state = 'running')",
        stage.as_str()
    )
}

/// Retry policy and lease settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct QueueConfig {
    /// Attempts a job gets unless it says otherwise.
    pub max_attempts: i64,
    /// The first retry's delay, milliseconds; doubled each attempt.
    pub backoff_base_ms: i64,
    /// The longest retry delay, milliseconds.
    pub backoff_max_ms: i64,
    /// How long a claim holds a job before another worker may take it over, milliseconds.
    pub lease_ms: i64,
    /// How often an idle worker polls when no wake-up arrives, milliseconds.
    pub poll_ms: i64,
}

impl Default for QueueConfig {
    fn default() -> Self {
        QueueConfig {
            max_attempts: 5,
            backoff_base_ms: 2_000,
            backoff_max_ms: 600_000,
            lease_ms: 60_000,
            poll_ms: 2_000,
        }
    }
}

impl QueueConfig {
    /// Checks the settings.
    pub fn validate(&self) -> StoreResult<()> {
        let positive = |field: &'static str, v: i64| {
            if v <= 0 {
                Err(StoreError::Invalid {
                    field,
                    message: format!("is {v}, expected more than 0"),
                })
            } else {
                Ok(())
            }
        };
        positive("queue.max_attempts", self.max_attempts)?;
        positive("queue.backoff_base_ms", self.backoff_base_ms)?;
        positive("queue.lease_ms", self.lease_ms)?;
        positive("queue.poll_ms", self.poll_ms)?;
        if self.backoff_max_ms < self.backoff_base_ms {
            return Err(StoreError::Invalid {
                field: "queue.backoff_max_ms",
                message: format!(
                    "is {}, expected at least backoff_base_ms = {}",
                    self.backoff_max_ms, self.backoff_base_ms
                ),
            });
        }
        Ok(())
    }

    /// The delay before retrying after failed attempt `attempt` (from 1): exponential, capped,
    /// with "equal jitter" (half fixed, half spread) drawn from a hash of the job id and the
    /// attempt, so jobs that fail together retry apart, and the same job and attempt always
    /// get the same delay.
    pub fn backoff_ms(&self, job_id: i64, attempt: i64) -> i64 {
        let exp = (attempt - 1).clamp(0, 40) as u32;
        let full = self
            .backoff_base_ms
            .saturating_mul(1i64 << exp.min(40))
            .min(self.backoff_max_ms);
        let half = full / 2;
        let spread = splitmix64((job_id as u64) ^ ((attempt as u64) << 32)) % (half as u64 + 1);
        half + spread as i64
    }
}

/// SplitMix64: a fast, well-mixed hash of one word.
fn splitmix64(mut x: u64) -> u64 {
    x = x.wrapping_add(0x9e37_79b9_7f4a_7c15);
    x = (x ^ (x >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    x ^ (x >> 31)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn backoff_doubles_within_jitter_and_caps() {
        let q = QueueConfig {
            backoff_base_ms: 1000,
            backoff_max_ms: 16_000,
            ..QueueConfig::default()
        };
        for attempt in 1..=8 {
            let full = (1000i64 << (attempt - 1)).min(16_000);
            for job in 0..50 {
                let d = q.backoff_ms(job, attempt);
                assert!(
                    d >= full / 2 && d <= full,
                    "attempt {attempt} job {job}: {d} not in [{}, {full}]",
                    full / 2
                );
            }
        }
        let delays: std::collections::BTreeSet<i64> = (0..50).map(|j| q.backoff_ms(j, 3)).collect();
        assert!(
            delays.len() > 25,
            "jitter spreads jobs: {} distinct of 50",
            delays.len()
        );
        assert_eq!(q.backoff_ms(9, 2), q.backoff_ms(9, 2));
    }

    #[test]
    fn stages_chain_and_validate() {
        assert_eq!(Stage::Train.next(), Some(Stage::Detect));
        assert_eq!(Stage::Detect.next(), Some(Stage::Mesh));
        assert_eq!(Stage::Mesh.next(), None);
        assert!(Stage::parse("fit").is_err());
        let bad = QueueConfig {
            backoff_max_ms: 1,
            ..QueueConfig::default()
        };
        assert!(
            bad.validate()
                .expect_err("refused")
                .to_string()
                .contains("backoff_max_ms")
        );
    }
}
