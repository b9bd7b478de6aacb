//! `nirf bench queue`: jobs claimed and completed per second by 1, 2, 4, 8 workers.

use std::time::{Duration, Instant};

use anyhow::Context;
use clap::Args;
use nirf_store::queue::StageOutput;
use nirf_store::sql::redact_url;
use nirf_store::{
    JobQueue, NewJob, Principal, QueueConfig, SqlStore, Stage, StoreConfig, TenancyRepository,
};

/// Arguments of `nirf bench queue`.
#[derive(Debug, Args)]
pub struct BenchQueueArgs {
    /// Database: `postgres://...` (a fresh database `nirf_bench_<pid>` is created on that
    /// server and dropped afterwards) or `sqlite://file` (default: a temporary file).
    #[arg(long)]
    database_url: Option<String>,
    /// Worker counts to run, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "1,2,4,8")]
    workers: Vec<usize>,
    /// Jobs per run.
    #[arg(long, default_value_t = 20_000)]
    jobs: usize,
    /// Jobs claimed per claim call (and completed together, as a batch).
    #[arg(long, default_value_t = 16)]
    batch: i64,
    /// Complete each job on its own (`one`) or each claim's jobs together (`batch`).
    #[arg(long, value_parser = ["one", "batch"], default_value = "batch")]
    complete: String,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    json: bool,
}

/// One measured run.
#[derive(Debug, serde::Serialize)]
struct QueueRun {
    workers: usize,
    jobs: usize,
    seconds: f64,
    jobs_per_second: f64,
}

/// Runs the benchmark.
pub fn run(args: BenchQueueArgs) -> anyhow::Result<()> {
    tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("starting the async runtime")?
        .block_on(run_async(args))
}

async fn run_async(args: BenchQueueArgs) -> anyhow::Result<()> {
    anyhow::ensure!(args.jobs > 0, "--jobs must be at least 1");
    anyhow::ensure!(args.batch > 0, "--batch must be at least 1");
    anyhow::ensure!(
        args.workers.iter().all(|&w| w > 0),
        "--workers: each count must be at least 1"
    );
    let scratch =
        crate::bench_database::ScratchDatabase::open(args.database_url.as_deref()).await?;
    let (url, dialect) = (scratch.url.clone(), scratch.dialect);
    let max_workers = args.workers.iter().copied().max().unwrap_or(1);
    let config = StoreConfig {
        max_connections: (max_workers + 2) as u32,
        queue: QueueConfig::default(),
        ..StoreConfig::for_url(url.clone())
    };
    let result = measure(&args, &config).await;
    scratch.close().await?;
    let runs = result?;
    if args.json {
        println!(
            "{}",
            serde_json::json!({
                "database": redact_url(&url),
                "batch": args.batch,
                "complete": args.complete,
                "cores": std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1),
                "runs": runs,
            })
        );
    } else {
        println!(
            "queue on {} ({:?}), {} jobs a run, claims of {}, completed {}:",
            redact_url(&url),
            dialect,
            args.jobs,
            args.batch,
            if args.complete == "one" {
                "one by one"
            } else {
                "in batches"
            }
        );
        for r in &runs {
            println!(
                "  {:>2} workers: {:>8.0} jobs/s ({:.2} s)",
                r.workers, r.jobs_per_second, r.seconds
            );
        }
    }
    Ok(())
}

async fn measure(args: &BenchQueueArgs, config: &StoreConfig) -> anyhow::Result<Vec<QueueRun>> {
    let store = SqlStore::connect(config)
        .await
        .context("opening the store")?;
    let tenant = store
        .create_tenant(
            "service:bench",
            &format!("bench-{}", nirf_store::model::now_ms()),
        )
        .await
        .context("creating the bench tenant")?;
    let p = Principal::service(tenant.id, "bench");
    let mut runs = Vec::new();
    for &workers in &args.workers {
        let jobs: Vec<NewJob> = (0..args.jobs)
            .map(|i| NewJob {
                stage: Stage::Mesh,
                scan_id: None,
                payload: serde_json::json!({ "n": i }),
                dedupe_key: None,
                max_attempts: None,
                delay_ms: 0,
            })
            .collect();
        for chunk in jobs.chunks(5000) {
            store
                .enqueue_batch(&p, chunk)
                .await
                .context("enqueueing the bench jobs")?;
        }
        let start = Instant::now();
        let mut tasks = Vec::new();
        for w in 0..workers {
            let store = store.clone();
            let batch = args.batch;
            let one_by_one = args.complete == "one";
            tasks.push(tokio::spawn(async move {
                let owner = format!("bench-worker-{w}");
                let mut done = 0usize;
                loop {
                    let leases = store.claim(&owner, &[Stage::Mesh], batch).await?;
                    if leases.is_empty() {
                        return Ok::<usize, nirf_store::StoreError>(done);
                    }
                    if one_by_one {
                        for lease in &leases {
                            store.complete(lease, StageOutput::Nothing).await?;
                            done += 1;
                        }
                    } else {
                        for outcome in store.complete_batch(&leases).await? {
                            outcome?;
                            done += 1;
                        }
                    }
                }
            }));
        }
        let mut done = 0;
        for t in tasks {
            done += t.await.context("bench worker panicked")??;
        }
        let seconds = start.elapsed().as_secs_f64();
        anyhow::ensure!(
            done == args.jobs,
            "{workers} workers completed {done} of {} jobs",
            args.jobs
        );
        runs.push(QueueRun {
            workers,
            jobs: done,
            seconds,
            jobs_per_second: done as f64 / seconds.max(1e-9),
        });
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
    store.close().await;
    Ok(runs)
}
