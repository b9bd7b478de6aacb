//! `nirf demo`: the whole service in one process on the embedded default (SQLite and a local
//! directory). A scan is simulated; a device is provisioned and uploads it through the edge
//! agent to the ingest service on a local port; a queue worker trains the field, detects and
//! builds the meshes, one job per stage; an operator, with a token of their own, reads the
//! result and the meshes through the query API on another local port (each read audited); the detections are scored against the
//! simulator's truth, read only then; the tenant's audit chain is verified.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use clap::Args;
use nirf_edge_agent::source::{CaptureLimits, Source, SourceSpec};
use nirf_edge_agent::{Agent, AgentConfig, DeviceToken};
use nirf_ingest::IngestConfig;
use nirf_store::model::MeshKind;
use nirf_store::{
    AuditLog, FrameObjects, ObjectStoreConfig, Principal, Scope, SqlStore, StoreConfig,
    TenancyRepository, TokenSubject,
};
use nirf_tof::simulate::Simulator;
use nirf_tof::truth::{Detections, Truth};
use nirf_worker::config::TrainStageConfig;
use nirf_worker::stages::{DETECT_REPORT, MODEL_FILES, model_artefact};
use nirf_worker::{JobOutcome, JobReport, WorkerConfig};
use serde::Serialize;

use crate::simulate::SceneArgs;

/// Arguments of `nirf demo`.
#[derive(Debug, Args)]
pub struct DemoArgs {
    /// Where everything goes: the scan, the store, the frames, the results.
    #[arg(long, default_value = "out/demo")]
    out: PathBuf,
    #[command(flatten)]
    scene: SceneArgs,
    /// Optimiser steps of the train stage.
    #[arg(long, default_value_t = 600)]
    iters: usize,
    /// Rays per step.
    #[arg(long, default_value_t = 2048)]
    batch_rays: usize,
    /// Grid cells at most, unless that leaves cells over 1.5 pixels wide on the screen (a TV
    /// seen from metres): then up to 1 000 000, one pixel a cell.
    #[arg(long, default_value_t = 250_000)]
    max_cells: usize,
    /// Compute device of the train stage: flex (CPU), cuda, wgpu.
    #[arg(long, default_value = "flex")]
    device: String,
    /// Print the report as JSON on stdout.
    #[arg(long)]
    json: bool,
}

/// What the demo did.
#[derive(Debug, Serialize)]
struct DemoReport {
    scan_id: i64,
    frames: u32,
    upload_seconds: f64,
    uploaded_bytes: u64,
    jobs: Vec<JobReport>,
    cameras_hidden: u32,
    cameras_found: u32,
    cameras_matched: u32,
    false_positives: u32,
    detections: serde_json::Value,
    audit_rows: i64,
    audit_intact: bool,
    seconds: f64,
    outputs: Outputs,
}

#[derive(Debug, Serialize)]
struct Outputs {
    scan: String,
    truth: String,
    database: String,
    objects: String,
    detections: String,
    report: String,
    model: String,
    grid_mesh: String,
    density_mesh: String,
}

/// Removes a directory the demo writes afresh, refusing one that is not a directory.
fn clear(path: &Path) -> anyhow::Result<()> {
    if path.is_file() {
        bail!(
            "{}: a file is in the way, expected a directory",
            path.display()
        );
    }
    if path.exists() {
        std::fs::remove_dir_all(path).with_context(|| format!("clearing {}", path.display()))?;
    }
    Ok(())
}

/// Runs `nirf demo`.
pub fn run(args: DemoArgs) -> anyhow::Result<()> {
    tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("starting the async runtime")?
        .block_on(demo(args))
}

async fn demo(args: DemoArgs) -> anyhow::Result<()> {
    let start = Instant::now();
    let simulation = args.scene.simulation()?;
    if args.iters == 0 {
        bail!("--iters 0: expected at least one step");
    }
    let out = &args.out;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let scan_dir = out.join("scan");
    let cloud = out.join("cloud");
    clear(&scan_dir)?;
    clear(&cloud)?;
    std::fs::create_dir_all(&cloud).with_context(|| format!("creating {}", cloud.display()))?;

    // 1. The room: a simulated sweep in front of a screen, its truth put aside.
    let frames = simulation.frames;
    let sim = Simulator::new(simulation);
    let bar = crate::progress::bar(frames as u64, "simulate", "frames");
    let truth_path = out.join("scan.truth.json");
    sim.write(&scan_dir, Some(&truth_path), &|| bar.inc(1))
        .with_context(|| format!("simulating the scan into {}", scan_dir.display()))?;
    bar.finish_and_clear();
    eprintln!("simulated {frames} frames into {}", scan_dir.display());

    // 2. The cloud on the embedded default.
    let database = format!("sqlite://{}", cloud.join("nirf.db").display());
    let store_config = StoreConfig::for_url(database.clone());
    let objects = ObjectStoreConfig {
        url: cloud.join("objects").display().to_string(),
        ..ObjectStoreConfig::default()
    };
    let store = SqlStore::connect(&store_config)
        .await
        .with_context(|| format!("opening {database}"))?;
    let tenant = store
        .create_tenant("service:nirf-demo", "demo")
        .await
        .context("creating the tenant")?;
    let admin = Principal::service(tenant.id, "nirf-demo");
    let site = store.create_site(&admin, "hq").await?;
    let room = store.create_room(&admin, site.id, "lab").await?;
    let device = store.create_device(&admin, room.id, "demo-agent").await?;
    let operator = store.create_operator(&admin, "demo-operator").await?;
    let day = Duration::from_secs(86_400);
    let device_token = store
        .issue_token(&admin, TokenSubject::Device(device.id), &[], day)
        .await
        .context("issuing the device's token")?
        .token;
    let operator_token = store
        .issue_token(
            &admin,
            TokenSubject::Operator(operator.id),
            &[Scope::ScansRead, Scope::ResultsRead, Scope::Admin],
            day,
        )
        .await
        .context("issuing the operator's token")?
        .token;

    let ingest = nirf_ingest::build(IngestConfig {
        listen: "127.0.0.1:0".into(),
        metrics_listen: String::new(),
        store: store_config.clone(),
        objects: objects.clone(),
        ..IngestConfig::default()
    })
    .await
    .context("starting ingest")?;
    let ingest_url = format!("http://127.0.0.1:{}", ingest.port());
    let (stop_ingest, stopped) = tokio::sync::oneshot::channel::<()>();
    let serving = tokio::spawn(ingest.run_until(async {
        let _ = stopped.await;
    }));

    // 3. The edge agent uploads the scan; the commit queues its training.
    let source = format!("bundle:{}", scan_dir.display());
    let agent = Agent::new(AgentConfig {
        ingest_url: ingest_url.clone(),
        token: DeviceToken::new(device_token),
        spool_dir: cloud.join("spool"),
        ..AgentConfig::default()
    })
    .map_err(|e| anyhow::anyhow!("starting the agent: {e}"))?;
    let opened = Source::open(
        &SourceSpec::parse(&source).map_err(|e| anyhow::anyhow!("{e}"))?,
        CaptureLimits {
            frames: None,
            seed: 0,
        },
    )
    .await
    .map_err(|e| anyhow::anyhow!("opening {source}: {e}"))?;
    let uploaded = agent
        .capture_and_upload(opened, &source, "demo-scan")
        .await
        .map_err(|e| anyhow::anyhow!("uploading the scan: {e}"))?;
    eprintln!(
        "uploaded scan {} ({} frames, {:.1} MB) to ingest at {ingest_url} in {:.1} s; train job {} queued",
        uploaded.scan_id,
        uploaded.frames,
        uploaded.payload_bytes as f64 / 1e6,
        uploaded.seconds,
        uploaded.job_id
    );

    // 4. A worker runs the stages, one job each.
    let worker = nirf_worker::build(WorkerConfig {
        id: "demo-worker".into(),
        work_dir: cloud.join("work"),
        heartbeat_ms: 1000,
        train: TrainStageConfig {
            device: args.device.clone(),
            iters: args.iters,
            batch_rays: args.batch_rays,
            max_cells: args.max_cells,
            ..TrainStageConfig::default()
        },
        store: store_config.clone(),
        objects: objects.clone(),
        ..WorkerConfig::default()
    })
    .await
    .context("starting the worker")?;
    let bar = crate::progress::bar(1000, "stage", "per mille");
    let mut watched = worker.progress();
    let shown = bar.clone();
    let follower = tokio::spawn(async move {
        while watched.changed().await.is_ok() {
            let p = watched.borrow().clone();
            if let Some(stage) = p.stage {
                shown.set_message(stage.as_str().to_string());
            }
            shown.set_position((p.fraction * 1000.0) as u64);
        }
    });
    let mut jobs = Vec::new();
    while let Some(report) = worker.run_one().await.context("running the queue")? {
        bar.suspend(|| {
            eprintln!(
                "{} stage of scan {} took {:.1} s: {}",
                report.stage.as_str(),
                uploaded.scan_id,
                report.seconds,
                match &report.outcome {
                    JobOutcome::Succeeded { .. } => "done".to_string(),
                    other => format!("{other:?}"),
                }
            )
        });
        let failed = !matches!(report.outcome, JobOutcome::Succeeded { .. });
        jobs.push(report);
        if failed {
            break;
        }
    }
    follower.abort();
    bar.finish_and_clear();
    let _ = stop_ingest.send(());
    serving
        .await
        .context("ingest panicked")?
        .context("ingest failed")?;
    if let Some(bad) = jobs
        .iter()
        .find(|j| !matches!(j.outcome, JobOutcome::Succeeded { .. }))
    {
        bail!("the {} stage failed: {:?}", bad.stage.as_str(), bad.outcome);
    }

    // 5. The operator reads the result and the meshes through the query API, with their
    // own token.
    let api = nirf_api::build(nirf_api::ApiConfig {
        listen: "127.0.0.1:0".into(),
        store: store_config.clone(),
        ..nirf_api::ApiConfig::default()
    })
    .await
    .context("starting the query API")?;
    let api_url = format!("http://127.0.0.1:{}", api.port());
    let (stop_api, api_stopped) = tokio::sync::oneshot::channel::<()>();
    let api_serving = tokio::spawn(api.run_until(async {
        let _ = api_stopped.await;
    }));
    // reqwest's rustls needs a process-wide provider, even for plain HTTP.
    #[allow(deprecated)]
    let _ = rustls::crypto::ring::default_provider().install_default();
    let client = reqwest::Client::new();
    let fetch = |path: String| {
        let request = client
            .get(format!("{api_url}{path}"))
            .bearer_auth(&operator_token);
        async move {
            let response = request
                .send()
                .await
                .with_context(|| format!("GET {path}"))?;
            let status = response.status();
            let body = response
                .bytes()
                .await
                .with_context(|| format!("reading GET {path}"))?;
            if !status.is_success() {
                bail!("GET {path}: {status}: {}", String::from_utf8_lossy(&body));
            }
            Ok::<_, anyhow::Error>(body)
        }
    };
    let result: serde_json::Value =
        serde_json::from_slice(&fetch(format!("/v1/scans/{}/result", uploaded.scan_id)).await?)
            .context("the result is not JSON")?;
    let detections_json = result["detections"].clone();
    let detections_path = out.join("detections.json");
    std::fs::write(
        &detections_path,
        serde_json::to_string_pretty(&detections_json)?,
    )
    .with_context(|| format!("writing {}", detections_path.display()))?;
    let mut mesh_paths = Vec::new();
    for (kind, name) in [
        (MeshKind::ReflectionGrid, "grid.glb"),
        (MeshKind::DensitySurface, "density.glb"),
    ] {
        let glb = fetch(format!(
            "/v1/scans/{}/meshes/{}",
            uploaded.scan_id,
            kind.as_str()
        ))
        .await?;
        let path = out.join(name);
        std::fs::write(&path, glb).with_context(|| format!("writing {}", path.display()))?;
        mesh_paths.push(path.display().to_string());
    }
    let _ = stop_api.send(());
    api_serving
        .await
        .context("the query API panicked")?
        .context("the query API failed")?;

    // The field and the detector's PNG report, as the stages keep them.
    let artefacts = FrameObjects::open(&objects).context("opening the object store")?;
    let model_dir = out.join("model");
    clear(&model_dir)?;
    std::fs::create_dir_all(&model_dir)
        .with_context(|| format!("creating {}", model_dir.display()))?;
    let mut copies: Vec<(String, PathBuf)> = MODEL_FILES
        .iter()
        .map(|f| (model_artefact(f), model_dir.join(f)))
        .collect();
    let report_png = out.join("report.png");
    copies.push((DETECT_REPORT.to_string(), report_png.clone()));
    for (name, path) in copies {
        let key = FrameObjects::artefact_key(tenant.id, uploaded.scan_id, &name);
        let bytes = artefacts
            .get(&key)
            .await
            .with_context(|| format!("reading {key}"))?;
        std::fs::write(&path, bytes).with_context(|| format!("writing {}", path.display()))?;
    }

    // 6. Only now the truth: how the detections compare with it.
    let detections: Detections = serde_json::from_value(detections_json.clone())
        .context("the result is not nirf-detections/1")?;
    let truth =
        Truth::read(&truth_path).with_context(|| format!("reading {}", truth_path.display()))?;
    let score = nirf_detect::score::score_scan(&detections, &truth);
    let audit = store
        .verify_audit(tenant.id)
        .await
        .context("verifying the audit chain")?;
    store.close().await;

    let report = DemoReport {
        scan_id: uploaded.scan_id,
        frames: uploaded.frames,
        upload_seconds: uploaded.seconds,
        uploaded_bytes: uploaded.payload_bytes,
        jobs,
        cameras_hidden: score.cameras,
        cameras_found: score.detections,
        cameras_matched: score.matched,
        false_positives: score.false_positives,
        detections: detections_json,
        audit_rows: audit.rows,
        audit_intact: audit.is_intact(),
        seconds: start.elapsed().as_secs_f64(),
        outputs: Outputs {
            scan: scan_dir.display().to_string(),
            truth: truth_path.display().to_string(),
            database: database.clone(),
            objects: objects.url.clone(),
            detections: detections_path.display().to_string(),
            report: report_png.display().to_string(),
            model: model_dir.display().to_string(),
            grid_mesh: mesh_paths[0].clone(),
            density_mesh: mesh_paths[1].clone(),
        },
    };
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        println!(
            "scan {}: {} of {} hidden camera(s) found, {} false alarm(s), in {:.1} s",
            report.scan_id,
            report.cameras_matched,
            report.cameras_hidden,
            report.false_positives,
            report.seconds
        );
        for c in &detections.cameras {
            println!(
                "  cell {:?}: confidence {:.2} ({} of {} slots)",
                c.cell, c.confidence, c.votes.agreeing, c.votes.time_slots
            );
        }
        println!(
            "audit: {} rows, chain {}",
            report.audit_rows,
            if report.audit_intact {
                "intact"
            } else {
                "BROKEN"
            }
        );
        println!(
            "results: {} (detections), {} (report), {} (field), {} and {} (meshes); store {}",
            report.outputs.detections,
            report.outputs.report,
            report.outputs.model,
            report.outputs.grid_mesh,
            report.outputs.density_mesh,
            report.outputs.database
        );
    }
    if !audit.is_intact() {
        bail!("the audit chain is broken: {:?}", audit.problem);
    }
    Ok(())
}
