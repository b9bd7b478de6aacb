//! `nirf serve`: the ingest service, queue workers and the query API in one process, on one
//! store: a single machine that sensors in rooms upload to, that analyses what they send and
//! that operators query (the embedded default: SQLite and a local directory, or any database
//! and object store).

use std::path::PathBuf;

use anyhow::{Context, ensure};
use clap::Args;
use nirf_api::ApiConfig;
use nirf_ingest::IngestConfig;
use nirf_settings::{FlagValue, Layers};
use nirf_store::{ObjectStoreConfig, StoreConfig};
use nirf_worker::WorkerConfig;
use serde::{Deserialize, Serialize};

/// Arguments of `nirf serve`.
#[derive(Debug, Args)]
pub struct ServeArgs {
    /// A TOML settings file with `[ingest]`, `[worker]` (and `[worker.train]`), `[store]` and
    /// `[objects]` sections; `NIRF__INGEST__*`, `NIRF__WORKER__*`, `NIRF__STORE__*` and
    /// `NIRF__OBJECTS__*` variables override it, and these flags override those.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Address ingest listens on (`ingest.listen`, default 0.0.0.0:50051; port 0 picks one).
    #[arg(long)]
    listen: Option<String>,
    /// Address of the query API, empty for none (`api.listen`, default 0.0.0.0:8080).
    #[arg(long)]
    api_listen: Option<String>,
    /// Address of ingest's `/metrics`, empty for none (`ingest.metrics_listen`).
    #[arg(long)]
    metrics_listen: Option<String>,
    /// The database, `postgres://...` or `sqlite://...` (`store.database_url`).
    #[arg(long)]
    database_url: Option<String>,
    /// Where frames and artefacts go (`objects.url`).
    #[arg(long)]
    objects_url: Option<String>,
    /// Optimiser steps of the train stage (`worker.train.iters`).
    #[arg(long)]
    iters: Option<usize>,
    /// Workers in this process, each running one job at a time.
    #[arg(long, default_value_t = 1)]
    workers: usize,
}

/// Everything `nirf serve` runs, on one store and one object store.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ServeConfig {
    /// The ingest service (its own `store` and `objects` are replaced by the shared ones).
    pub ingest: IngestConfig,
    /// The workers (likewise).
    pub worker: WorkerConfig,
    /// The query API (likewise); an empty `listen` runs none.
    pub api: ApiConfig,
    /// The database both use.
    pub store: StoreConfig,
    /// The object store both use.
    pub objects: ObjectStoreConfig,
}

fn flags(args: &ServeArgs) -> Vec<FlagValue> {
    let mut f = Vec::new();
    let mut put = |flag: &str, path: &str, v: Option<serde_json::Value>| {
        if let Some(v) = v {
            f.push(FlagValue::new(flag, path, v));
        }
    };
    let text = |v: &Option<String>| v.clone().map(serde_json::Value::String);
    put("--listen", "ingest.listen", text(&args.listen));
    put("--api-listen", "api.listen", text(&args.api_listen));
    put(
        "--metrics-listen",
        "ingest.metrics_listen",
        text(&args.metrics_listen),
    );
    put(
        "--database-url",
        "store.database_url",
        text(&args.database_url),
    );
    put("--objects-url", "objects.url", text(&args.objects_url));
    put(
        "--iters",
        "worker.train.iters",
        args.iters.map(|n| n.into()),
    );
    f
}

/// Runs `nirf serve` until Ctrl-C: ingest stops taking uploads, and each worker finishes the
/// job it holds.
pub fn run(args: ServeArgs) -> anyhow::Result<()> {
    ensure!(
        (1..=64).contains(&args.workers),
        "--workers {}: expected 1 to 64",
        args.workers
    );
    let mut config: ServeConfig = Layers::new(&[
        ("ingest", "ingest"),
        ("api", "api"),
        ("worker", "worker"),
        ("store", "store"),
        ("objects", "objects"),
    ])
    .load(args.config.as_deref(), std::env::vars(), &flags(&args))
    .context("loading the settings")?;
    config.ingest.store = config.store.clone();
    config.ingest.objects = config.objects.clone();
    config.worker.store = config.store.clone();
    config.worker.objects = config.objects.clone();
    config.api.store = config.store.clone();
    tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("starting the async runtime")?
        .block_on(serve(config, args.workers))
}

async fn serve(config: ServeConfig, workers: usize) -> anyhow::Result<()> {
    let ingest = nirf_ingest::build(config.ingest.clone()).await?;
    let port = ingest.port();
    let (stop, stopping) = tokio::sync::watch::channel(false);
    let stopped = |mut rx: tokio::sync::watch::Receiver<bool>| async move {
        let _ = rx.wait_for(|s| *s).await;
    };
    let mut tasks = tokio::task::JoinSet::new();
    tasks.spawn(ingest.run_until(stopped(stopping.clone())));
    let api_port = if config.api.listen.is_empty() {
        None
    } else {
        let api = nirf_api::build(config.api.clone()).await?;
        let port = api.port();
        tasks.spawn(api.run_until(stopped(stopping.clone())));
        Some(port)
    };
    let base = if config.worker.id.is_empty() {
        format!("serve-{}", std::process::id())
    } else {
        config.worker.id.clone()
    };
    for k in 0..workers {
        let worker = nirf_worker::build(WorkerConfig {
            id: format!("{base}-{k}"),
            ..config.worker.clone()
        })
        .await?;
        let until = stopped(stopping.clone());
        tasks.spawn(async move { worker.run_until(until).await });
    }
    // The one line scripts wait for: where devices upload.
    println!(
        "ingest listening on port {port}; {}; {workers} worker(s) running",
        api_port.map_or("no query API".to_string(), |p| format!(
            "query API on port {p}"
        ))
    );
    tracing::info!(port, api_port, workers, "serving");
    tokio::select! {
        () = nirf_telemetry::shutdown_signal() => tracing::info!("stopping"),
        Some(ended) = tasks.join_next() => {
            // A part stopped on its own: stop the rest and report why.
            let _ = stop.send(true);
            ended.context("a task panicked")?.context("a part of the service stopped")?;
        }
    }
    let _ = stop.send(true);
    while let Some(ended) = tasks.join_next().await {
        ended.context("a task panicked")??;
    }
    Ok(())
}
