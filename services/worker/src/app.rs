//! The worker as a runnable thing: [`build`] checks the settings and opens the store and the
//! object store; [`Worker::run_one`] claims at most one job and runs it to its end (tests
//! step workers with it); [`Worker::run_until`] runs jobs until a shutdown future resolves,
//! waking on the queue's notifications and polling as a fallback.
//!
//! While a stage runs, a keeper task renews the job's lease every `heartbeat_ms` and reports
//! the stage's progress, so a long training is neither taken over by another worker nor
//! silent to operators. A stage's error fails the job with its message (the store retries it
//! with backoff, and after its last attempt the job is dead and the scan failed); a lease
//! lost to another worker drops the work without writing anything.

use std::future::Future;
use std::time::{Duration, Instant};

use anyhow::Context;
use nirf_store::model::Scan;
use nirf_store::{
    FailOutcome, FrameObjects, JobQueue, Lease, Principal, ScanRepository, SqlStore, Stage,
    StageOutput, StoreError,
};
use serde::Serialize;
use tokio::sync::watch;
use tracing::Instrument;

use crate::config::WorkerConfig;
use crate::stages::{self, Progress, StageContext};

/// What a worker is doing, for progress bars and logs.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct WorkerProgress {
    /// The job running, if any.
    pub job_id: Option<i64>,
    /// Its scan.
    pub scan_id: Option<i64>,
    /// Its stage.
    pub stage: Option<Stage>,
    /// How far the stage is, 0 to 1.
    pub fraction: f64,
    /// Jobs this worker has finished (succeeded or failed).
    pub finished: u64,
}

/// How a job ended.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "outcome", rename_all = "snake_case")]
pub enum JobOutcome {
    /// The stage succeeded; the next stage's job, if any.
    Succeeded {
        /// The job queued for the next stage.
        next_job: Option<i64>,
    },
    /// The stage failed and the job is queued again.
    Retrying {
        /// Why.
        error: String,
        /// When it may run again, milliseconds since the epoch.
        run_at_ms: i64,
    },
    /// The stage failed its last attempt: the job is dead and the scan failed.
    Dead {
        /// Why.
        error: String,
    },
    /// Another worker took the lease over: nothing was written.
    LeaseLost,
}

/// A job one worker ran.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct JobReport {
    /// The job.
    pub job_id: i64,
    /// Its tenant.
    pub tenant_id: i64,
    /// Its scan.
    pub scan_id: Option<i64>,
    /// Its stage.
    pub stage: Stage,
    /// The attempt this was.
    pub attempt: i64,
    /// Wall time, seconds.
    pub seconds: f64,
    /// How it ended.
    pub outcome: JobOutcome,
}

/// A worker: its store, object store, settings and lease owner name.
pub struct Worker {
    store: SqlStore,
    objects: FrameObjects,
    config: WorkerConfig,
    owner: String,
    progress: watch::Sender<WorkerProgress>,
}

/// Checks the settings and opens (and migrates) the store and the object store.
pub async fn build(config: WorkerConfig) -> anyhow::Result<Worker> {
    config.validate().context("invalid worker settings")?;
    let store = SqlStore::connect(&config.store)
        .await
        .context("opening the store")?;
    let objects = FrameObjects::open(&config.objects).context("opening the object store")?;
    let owner = if config.id.is_empty() {
        let host = std::env::var("HOSTNAME").unwrap_or_else(|_| "local".into());
        format!("worker-{host}-{}", std::process::id())
    } else {
        config.id.clone()
    };
    if !config.work_dir.as_os_str().is_empty() {
        std::fs::create_dir_all(&config.work_dir)
            .with_context(|| format!("creating worker.work_dir {}", config.work_dir.display()))?;
    }
    tracing::info!(worker = %owner, stages = ?config.stages, objects = objects.describe(), "worker ready");
    Ok(Worker {
        store,
        objects,
        config,
        owner,
        progress: watch::channel(WorkerProgress::default()).0,
    })
}

impl Worker {
    /// The name its leases carry.
    pub fn id(&self) -> &str {
        &self.owner
    }

    /// Follows what it is doing.
    pub fn progress(&self) -> watch::Receiver<WorkerProgress> {
        self.progress.subscribe()
    }

    /// Claims at most one job of the configured stages and runs it to its end: `None` when
    /// no job was ready. An error here is the store's (claiming, completing or failing);
    /// a stage's own errors fail the job and come back in its report.
    pub async fn run_one(&self) -> anyhow::Result<Option<JobReport>> {
        let Some(lease) = self
            .store
            .claim(&self.owner, &self.config.stages, 1)
            .await
            .context("claiming a job")?
            .into_iter()
            .next()
        else {
            return Ok(None);
        };
        let job = lease.job.clone();
        let span = tracing::info_span!(
            "job",
            job_id = job.id,
            scan_id = job.scan_id,
            stage = job.stage.as_str(),
            attempt = job.attempt
        );
        self.run_leased(lease).instrument(span).await.map(Some)
    }

    async fn run_leased(&self, lease: Lease) -> anyhow::Result<JobReport> {
        let started = Instant::now();
        let job = lease.job.clone();
        tracing::info!(worker = %self.owner, "job claimed");
        self.progress.send_modify(|p| {
            p.job_id = Some(job.id);
            p.scan_id = job.scan_id;
            p.stage = Some(job.stage);
            p.fraction = 0.0;
        });
        let (progress, mut progress_rx) = Progress::new();
        let keeper = {
            let store = self.store.clone();
            let lease = lease.clone();
            let every = Duration::from_millis(self.config.heartbeat_ms);
            let shown = self.progress.clone();
            tokio::spawn(async move {
                let mut tick = tokio::time::interval(every);
                tick.tick().await;
                loop {
                    tokio::select! {
                        _ = tick.tick() => {
                            if let Err(e) = store.heartbeat(&lease).await {
                                tracing::warn!(error = %e, "renewing the lease failed");
                                if matches!(e, StoreError::LeaseLost { .. }) {
                                    return;
                                }
                            }
                            let fraction = *progress_rx.borrow_and_update();
                            if let Err(e) = store.report_progress(&lease, fraction).await {
                                tracing::warn!(error = %e, "reporting progress failed");
                            }
                        }
                        changed = progress_rx.changed() => {
                            if changed.is_err() {
                                return;
                            }
                            let fraction = *progress_rx.borrow();
                            shown.send_modify(|p| p.fraction = fraction);
                        }
                    }
                }
            })
        };
        let result = self.run_stage(&lease, progress).await;
        keeper.abort();
        let outcome = match result {
            Ok(output) => match self.store.complete(&lease, output).await {
                Ok(next) => JobOutcome::Succeeded {
                    next_job: next.map(|e| e.id()),
                },
                Err(StoreError::LeaseLost { .. }) => JobOutcome::LeaseLost,
                Err(e) => {
                    // The result could not be written (a mesh over the cap, a bad document):
                    // the job fails with that reason rather than hanging until its lease ends.
                    let error = format!("writing the {} result: {e}", job.stage.as_str());
                    self.fail(&lease, error).await?
                }
            },
            Err(e) => self.fail(&lease, format!("{e:#}")).await?,
        };
        let seconds = started.elapsed().as_secs_f64();
        match &outcome {
            JobOutcome::Succeeded { next_job } => {
                tracing::info!(seconds, next_job, "job succeeded")
            }
            JobOutcome::Retrying { error, run_at_ms } => {
                tracing::warn!(seconds, %error, run_at_ms, "job failed, will retry")
            }
            JobOutcome::Dead { error } => {
                tracing::error!(seconds, %error, "job failed its last attempt")
            }
            JobOutcome::LeaseLost => tracing::warn!(seconds, "lease lost, result dropped"),
        }
        self.progress.send_modify(|p| {
            *p = WorkerProgress {
                finished: p.finished + 1,
                ..WorkerProgress::default()
            }
        });
        Ok(JobReport {
            job_id: job.id,
            tenant_id: job.tenant_id,
            scan_id: job.scan_id,
            stage: job.stage,
            attempt: job.attempt,
            seconds,
            outcome,
        })
    }

    async fn fail(&self, lease: &Lease, error: String) -> anyhow::Result<JobOutcome> {
        match self.store.fail(lease, &error).await {
            Ok(FailOutcome::Retry { run_at_ms }) => Ok(JobOutcome::Retrying { error, run_at_ms }),
            Ok(FailOutcome::Dead) => Ok(JobOutcome::Dead { error }),
            Err(StoreError::LeaseLost { .. }) => Ok(JobOutcome::LeaseLost),
            Err(e) => Err(e).context("recording the job's failure"),
        }
    }

    async fn run_stage(&self, lease: &Lease, progress: Progress) -> anyhow::Result<StageOutput> {
        let job = &lease.job;
        let scan_id = job
            .scan_id
            .with_context(|| format!("job {} names no scan", job.id))?;
        let principal = Principal::service(job.tenant_id, self.owner.clone());
        let scan: Scan = self
            .store
            .scan(&principal, scan_id)
            .await
            .with_context(|| format!("reading scan {scan_id}"))?;
        let work = if self.config.work_dir.as_os_str().is_empty() {
            tempfile::Builder::new()
                .prefix(&format!("nirf-scan-{scan_id}-"))
                .tempdir()
        } else {
            tempfile::Builder::new()
                .prefix(&format!("nirf-scan-{scan_id}-"))
                .tempdir_in(&self.config.work_dir)
        }
        .context("creating the job's scratch directory")?;
        let ctx = StageContext {
            store: &self.store,
            objects: &self.objects,
            config: &self.config,
            principal: &principal,
            scan: &scan,
            work: work.path(),
            progress,
        };
        match job.stage {
            Stage::Train => stages::train(&ctx).await,
            Stage::Detect => stages::detect_cameras(&ctx).await,
            Stage::Mesh => stages::mesh(&ctx).await,
        }
    }

    /// Runs jobs until `shutdown` resolves. The job running then is finished first (its
    /// lease would otherwise keep it from other workers until it ran out).
    pub async fn run_until(&self, shutdown: impl Future<Output = ()> + Send) -> anyhow::Result<()> {
        tokio::pin!(shutdown);
        let poll = Duration::from_millis(self.config.store.queue.poll_ms as u64);
        loop {
            let ran = self.run_one().await;
            // Between jobs: stop if shutdown has come.
            tokio::select! {
                biased;
                _ = &mut shutdown => return Ok(()),
                _ = std::future::ready(()) => {}
            }
            match ran {
                Ok(Some(_)) => continue,
                Ok(None) => {}
                Err(e) => {
                    tracing::error!(error = %format!("{e:#}"), "the queue failed; retrying after a poll")
                }
            }
            tokio::select! {
                _ = &mut shutdown => return Ok(()),
                _ = self.store.wait_for_work(poll) => {}
            }
        }
    }
}
