//! The worker's command line, shared by the `nirf-worker` binary and `nirf worker`.

use anyhow::Context;
use clap::Args;
use nirf_settings::FlagValue;

use crate::config::WorkerConfig;

/// Claim scans' jobs from the queue and run their stages (train, detect, mesh). Settings come
/// from the defaults, then `--config` (a TOML file with `[worker]`, `[store]` and `[objects]`
/// sections), then `NIRF__WORKER__*`, `NIRF__STORE__*` and `NIRF__OBJECTS__*` variables, then
/// these flags.
#[derive(Debug, Args)]
pub struct WorkerArgs {
    /// A TOML settings file.
    #[arg(long)]
    config: Option<std::path::PathBuf>,
    /// The database, `postgres://...` or `sqlite://...` (`store.database_url`).
    #[arg(long)]
    database_url: Option<String>,
    /// Where frames are and artefacts go: a directory, `s3://bucket/prefix` (`objects.url`).
    #[arg(long)]
    objects_url: Option<String>,
    /// Stages to claim, comma-separated (`worker.stages`, default train,detect,mesh).
    #[arg(long, value_delimiter = ',')]
    stages: Option<Vec<String>>,
    /// Optimiser steps of the train stage (`worker.train.iters`).
    #[arg(long)]
    iters: Option<usize>,
    /// Compute device of the train stage: flex, cuda, wgpu (`worker.train.device`).
    #[arg(long)]
    device: Option<String>,
    /// Run the jobs ready now, then exit (instead of waiting for more).
    #[arg(long)]
    drain: bool,
}

fn flags(args: &WorkerArgs) -> Vec<FlagValue> {
    let mut f = Vec::new();
    if let Some(v) = &args.database_url {
        f.push(FlagValue::new(
            "--database-url",
            "store.database_url",
            v.clone(),
        ));
    }
    if let Some(v) = &args.objects_url {
        f.push(FlagValue::new("--objects-url", "objects.url", v.clone()));
    }
    if let Some(v) = &args.stages {
        f.push(FlagValue::new("--stages", "stages", serde_json::json!(v)));
    }
    if let Some(v) = args.iters {
        f.push(FlagValue::new(
            "--iters",
            "train.iters",
            serde_json::json!(v),
        ));
    }
    if let Some(v) = &args.device {
        f.push(FlagValue::new("--device", "train.device", v.clone()));
    }
    f
}

/// Loads the settings and runs the worker until Ctrl-C, or, with `--drain`, until no job is
/// ready (printing one JSON report per job).
pub async fn run(args: WorkerArgs) -> anyhow::Result<()> {
    let config = WorkerConfig::load(args.config.as_deref(), std::env::vars(), &flags(&args))
        .context("loading the worker settings")?;
    let worker = crate::build(config).await?;
    if args.drain {
        let mut ran = 0;
        while let Some(report) = worker.run_one().await? {
            println!("{}", serde_json::to_string(&report)?);
            ran += 1;
        }
        tracing::info!(jobs = ran, "queue drained");
        return Ok(());
    }
    worker
        .run_until(nirf_telemetry::shutdown_signal())
        .await
        .context("worker stopped")
}
