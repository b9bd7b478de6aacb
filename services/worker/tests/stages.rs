//! Workers stepped one job at a time against the real ingest service and PostgreSQL: a
//! simulated phone scan uploaded by the edge agent is trained, detected and meshed, with the
//! camera found where the simulator hid it; a frame damaged in the object store fails the
//! train job with the frame's name until the job is dead.

use std::time::Duration;

use nirf_edge_agent::source::{CaptureLimits, Source, SourceSpec};
use nirf_edge_agent::{Agent, AgentConfig, DeviceToken, ScanReport};
use nirf_ingest::test_support::TestIngest;
use nirf_store::model::{MeshKind, ScanState};
use nirf_store::test_support::{ProvisionedDevice, provision_device};
use nirf_store::{AuditLog, FrameObjects, JobQueue, ScanRepository, Stage};
use nirf_tof::truth::Truth;
use nirf_tof::{SimulationConfig, Simulator};
use nirf_worker::config::TrainStageConfig;
use nirf_worker::{JobOutcome, WorkerConfig};

/// Simulates an axon40 scan into `dir/scan` and returns its truth.
fn simulate(dir: &std::path::Path, frames: usize, seed: u64) -> Truth {
    let sim = Simulator::new(SimulationConfig {
        frames,
        seed,
        write_noise_free: false,
        ..SimulationConfig::default()
    });
    sim.write(&dir.join("scan"), None, &|| {})
        .expect("simulate");
    sim.truth(None)
}

/// Uploads `dir/scan` with the edge agent, as a sensor in a room does.
async fn upload(
    ingest: &TestIngest,
    device: &ProvisionedDevice,
    dir: &std::path::Path,
) -> ScanReport {
    let source = format!("bundle:{}", dir.join("scan").display());
    let agent = Agent::new(AgentConfig {
        ingest_url: ingest.url(),
        token: DeviceToken::new(&device.token),
        spool_dir: dir.join("spool"),
        ..AgentConfig::default()
    })
    .expect("agent");
    let source_spec = SourceSpec::parse(&source).expect("source");
    let opened = Source::open(
        &source_spec,
        CaptureLimits {
            frames: None,
            seed: 0,
        },
    )
    .await
    .expect("open source");
    agent
        .capture_and_upload(opened, &source, "room-scan")
        .await
        .expect("uploaded")
}

fn worker_config(ingest: &TestIngest, work: &std::path::Path) -> WorkerConfig {
    WorkerConfig {
        id: "worker-test".into(),
        work_dir: work.to_path_buf(),
        heartbeat_ms: 100,
        train: TrainStageConfig {
            iters: 150,
            batch_rays: 1024,
            max_cells: 60_000,
            ..TrainStageConfig::default()
        },
        store: ingest.config.store.clone(),
        objects: ingest.config.objects.clone(),
        ..WorkerConfig::default()
    }
}

/// The distance between two points in the plane of the truth's screen.
fn on_screen(a: [f64; 3], b: [f64; 3], truth: &Truth) -> f64 {
    let v = |p: [f64; 3]| nalgebra::Vector3::from(p);
    let c = truth.screen.corners_m.map(v);
    let n = (c[1] - c[0]).cross(&(c[3] - c[0])).normalize();
    let d = v(a) - v(b);
    let along = d.dot(&n);
    assert!(along.abs() < 0.05, "{along} m off the screen's plane");
    (d - along * n).norm()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_committed_scan_is_trained_detected_and_meshed_by_stepping_a_worker() {
    let ingest = TestIngest::start("worker_stages", |_| {})
        .await
        .expect("ingest");
    let device = provision_device(&ingest.store, "acme")
        .await
        .expect("device");
    let dir = tempfile::tempdir().expect("tmp");
    let truth = simulate(dir.path(), 60, 1000);
    let uploaded = upload(&ingest, &device, dir.path()).await;
    let worker = nirf_worker::build(worker_config(&ingest, &dir.path().join("work")))
        .await
        .expect("worker");

    let mut next = Some(uploaded.job_id);
    for stage in [Stage::Train, Stage::Detect, Stage::Mesh] {
        let report = worker
            .run_one()
            .await
            .expect("run")
            .expect("a job is ready");
        assert_eq!(
            (Some(report.job_id), report.stage, report.scan_id),
            (next, stage, Some(uploaded.scan_id)),
            "{report:?}"
        );
        next = match report.outcome {
            JobOutcome::Succeeded { next_job } => next_job,
            other => panic!("{stage:?} did not succeed: {other:?}"),
        };
        let scan = ingest
            .store
            .scan(&device.admin, uploaded.scan_id)
            .await
            .expect("scan");
        assert_eq!(scan.state, stage.state_after(), "after {stage:?}");
    }
    assert_eq!(next, None, "the mesh stage is the last");
    assert!(
        worker.run_one().await.expect("run").is_none(),
        "nothing left"
    );

    // The trained field is kept as the scan's artefact.
    let objects = FrameObjects::open(&ingest.config.objects).expect("objects");
    for name in ["model/field.bpk", "model/field.json", "train.json"] {
        let key = FrameObjects::artefact_key(device.tenant_id, uploaded.scan_id, name);
        assert!(objects.exists(&key).await.expect("head"), "{key}");
    }

    // One camera, where the simulator hid it, confirmed by most of its time slots.
    let result = ingest
        .store
        .result(&device.admin, uploaded.scan_id)
        .await
        .expect("result");
    let found: nirf_tof::truth::Detections =
        serde_json::from_value(result.detections.clone()).expect("nirf-detections/1");
    assert_eq!(found.cameras.len(), 1, "{:#}", result.detections);
    let d = on_screen(
        found.cameras[0].position_m,
        truth.cameras[0].position_m,
        &truth,
    );
    assert!(d < 0.008, "{d} m from the camera: {:#}", result.detections);
    let votes = found.cameras[0].votes;
    assert!(2 * votes.agreeing > votes.time_slots, "{votes:?}");
    assert_eq!(
        result.figures["train"]["iterations"], 150,
        "{:#}",
        result.figures
    );
    assert_eq!(
        result.figures["detect"]["frames"], 60,
        "{:#}",
        result.figures
    );

    // The grid mesh has a quad per cell, and the camera's cell is the hottest.
    let grid = ingest
        .store
        .mesh(&device.admin, uploaded.scan_id, MeshKind::ReflectionGrid)
        .await
        .expect("grid mesh");
    let glb = zstd::decode_all(&grid.data[..]).expect("zstd");
    let parsed = nirf_mesh::glb::parse_glb(&glb).expect("glb");
    let cells = (found.screen.grid.rows * found.screen.grid.cols) as u64;
    let positions = parsed.json["accessors"][0]["count"]
        .as_u64()
        .expect("count");
    assert_eq!(positions, 4 * cells, "four vertices per cell");
    let scores: Vec<f64> = result.figures["cell_scores"]["scores"]
        .as_array()
        .expect("scores")
        .iter()
        .map(|s| s.as_f64().expect("score"))
        .collect();
    let [row, col] = found.cameras[0].cell;
    let hottest = scores.iter().cloned().fold(0.0, f64::max);
    assert_eq!(
        scores[(row * found.screen.grid.cols + col) as usize],
        hottest
    );
    assert!(hottest > 0.6, "{hottest}");
    let surface = ingest
        .store
        .mesh(&device.admin, uploaded.scan_id, MeshKind::DensitySurface)
        .await
        .expect("density mesh");
    let surface = nirf_mesh::glb::parse_glb(&zstd::decode_all(&surface.data[..]).expect("zstd"))
        .expect("glb");
    // The surface lies around the screen, in the world as the detections are.
    let min = &surface.json["accessors"][0]["min"];
    let max = &surface.json["accessors"][0]["max"];
    let centre: [f64; 3] = std::array::from_fn(|k| {
        0.5 * (min[k].as_f64().expect("min") + max[k].as_f64().expect("max"))
    });
    let screen_centre: [f64; 3] =
        std::array::from_fn(|k| truth.screen.corners_m.iter().map(|c| c[k]).sum::<f64>() / 4.0);
    let off = (0..3)
        .map(|k| (centre[k] - screen_centre[k]).powi(2))
        .sum::<f64>()
        .sqrt();
    assert!(
        off < 0.05,
        "density surface centred {off} m from the screen"
    );

    // Every change and read was audited, and the chain holds.
    let log = ingest
        .store
        .audit_log(&device.admin, 0, 10_000)
        .await
        .expect("audit");
    for action in ["result.write", "result.read"] {
        assert!(log.iter().any(|e| e.action == action), "{action} audited");
    }
    assert!(
        log.iter().any(|e| e.actor == "service:worker-test"),
        "the worker acts under its own name"
    );
    let verified = ingest
        .store
        .verify_audit(device.tenant_id)
        .await
        .expect("verify");
    assert!(verified.is_intact(), "{verified:?}");
    ingest.stop().await.expect("stop");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_frame_damaged_in_the_object_store_fails_training_by_name_until_the_job_is_dead() {
    let ingest = TestIngest::start("worker_damage", |c| {
        c.store.queue.max_attempts = 2;
        c.store.queue.backoff_base_ms = 1;
        c.store.queue.backoff_max_ms = 2;
    })
    .await
    .expect("ingest");
    let device = provision_device(&ingest.store, "acme")
        .await
        .expect("device");
    let dir = tempfile::tempdir().expect("tmp");
    simulate(dir.path(), 4, 3);
    let uploaded = upload(&ingest, &device, dir.path()).await;
    // Frame 2's object is replaced behind the store's back.
    let key = FrameObjects::frame_key(device.tenant_id, uploaded.scan_id, 2);
    std::fs::write(ingest.objects_dir.path().join(&key), b"not the frame").expect("damage");

    let worker = nirf_worker::build(worker_config(&ingest, &dir.path().join("work")))
        .await
        .expect("worker");
    let first = worker.run_one().await.expect("run").expect("train job");
    let JobOutcome::Retrying { error, .. } = &first.outcome else {
        panic!("expected a retry: {first:?}");
    };
    assert!(
        error.contains("frame 2") && error.contains(&key) && error.contains("SHA-256"),
        "{error}"
    );
    tokio::time::sleep(Duration::from_millis(20)).await;
    let second = worker.run_one().await.expect("run").expect("retried");
    assert_eq!(second.job_id, first.job_id);
    assert!(
        matches!(second.outcome, JobOutcome::Dead { .. }),
        "{second:?}"
    );
    let scan = ingest
        .store
        .scan(&device.admin, uploaded.scan_id)
        .await
        .expect("scan");
    assert_eq!(scan.state, ScanState::Failed);
    let dead = ingest.store.dead_jobs(&device.admin).await.expect("dead");
    assert_eq!(dead.len(), 1);
    assert!(
        dead[0]
            .last_error
            .as_deref()
            .is_some_and(|e| e.contains("frame 2")),
        "{:?}",
        dead[0].last_error
    );
    // Nothing was trained, and the scan's good frames are still stored.
    let model = FrameObjects::artefact_key(device.tenant_id, uploaded.scan_id, "model/field.bpk");
    assert!(
        !FrameObjects::open(&ingest.config.objects)
            .expect("objects")
            .exists(&model)
            .await
            .expect("head")
    );
    assert_eq!(
        ingest
            .store
            .frames(&device.admin, uploaded.scan_id)
            .await
            .expect("rows")
            .len(),
        4
    );
    ingest.stop().await.expect("stop");
}
