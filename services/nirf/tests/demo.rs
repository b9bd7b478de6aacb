//! `nirf demo`: the whole service in one process on the embedded store, as a person with no
//! setup runs it, and `nirf worker --drain` on a queue with nothing in it.

mod run_nirf;
use run_nirf::{nirf, text};

#[test]
fn the_demo_uploads_trains_detects_and_meshes_a_scan_and_finds_its_camera() {
    let dir = tempfile::tempdir().expect("tmp");
    let out = dir.path().join("demo");
    let shown = out.to_str().expect("utf-8");
    let run = nirf(&[
        "demo",
        "--out",
        shown,
        "--frames",
        "60",
        "--seed",
        "1000",
        "--iters",
        "150",
        "--batch-rays",
        "1024",
        "--max-cells",
        "60000",
        "--json",
    ]);
    assert!(run.status.success(), "{}", text(&run));
    let report: serde_json::Value = serde_json::from_slice(&run.stdout).expect("JSON report");
    let stages: Vec<&str> = report["jobs"]
        .as_array()
        .expect("jobs")
        .iter()
        .map(|j| {
            assert_eq!(j["outcome"]["outcome"], "succeeded", "{j}");
            j["stage"].as_str().expect("stage")
        })
        .collect();
    assert_eq!(stages, ["train", "detect", "mesh"], "{report:#}");
    assert_eq!(report["frames"], 60);
    assert_eq!(
        (
            &report["cameras_hidden"],
            &report["cameras_matched"],
            &report["false_positives"]
        ),
        (
            &serde_json::json!(1),
            &serde_json::json!(1),
            &serde_json::json!(0)
        ),
        "{report:#}"
    );
    assert_eq!(report["audit_intact"], true, "{report:#}");
    assert!(
        report["audit_rows"].as_i64().expect("rows") > 60,
        "{report:#}"
    );
    // What it wrote: the detections as stored, and both meshes as glTF.
    let detections: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("detections.json")).expect("detections"))
            .expect("JSON");
    assert_eq!(detections, report["detections"]);
    assert_eq!(detections["format"], "nirf-detections/1");
    for mesh in ["grid.glb", "density.glb"] {
        let glb = std::fs::read(out.join(mesh)).expect(mesh);
        nirf_mesh::glb::parse_glb(&glb).unwrap_or_else(|e| panic!("{mesh}: {e}"));
    }
    assert!(out.join("cloud/nirf.db").is_file());
    let png = std::fs::read(out.join("report.png")).expect("report");
    assert_eq!(&png[1..4], b"PNG");
    // The field the worker trained renders a frame here, as any checkpoint does.
    let frame = dir.path().join("frame.png");
    let render = nirf(&[
        "render",
        out.join("model").to_str().expect("utf-8"),
        "--frame",
        "10",
        "--out",
        frame.to_str().expect("utf-8"),
    ]);
    assert!(render.status.success(), "{}", text(&render));
    assert!(frame.is_file());
}

#[test]
fn a_worker_drains_an_empty_queue_and_names_a_bad_setting() {
    let dir = tempfile::tempdir().expect("tmp");
    let db = format!("sqlite://{}", dir.path().join("nirf.db").display());
    let objects = dir.path().join("objects");
    let run = nirf(&[
        "worker",
        "--database-url",
        &db,
        "--objects-url",
        objects.to_str().expect("utf-8"),
        "--drain",
    ]);
    assert!(run.status.success(), "{}", text(&run));
    assert!(run.stdout.is_empty(), "no job ran: {}", text(&run));
    let bad = nirf(&[
        "worker",
        "--database-url",
        &db,
        "--stages",
        "train,paint",
        "--drain",
    ]);
    assert!(!bad.status.success());
    assert!(
        text(&bad).contains("--stages: stages[1]") && text(&bad).contains("paint"),
        "{}",
        text(&bad)
    );
    let bad = nirf(&["worker", "--database-url", &db, "--iters", "0", "--drain"]);
    assert!(!bad.status.success());
    assert!(text(&bad).contains("worker.train.iters"), "{}", text(&bad));
}

/// A child process killed when the test ends, even by a failed assertion.
struct Reaped(std::process::Child);

impl Drop for Reaped {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// `nirf serve` as a lab machine runs it: devices upload to it, and its worker analyses what
/// they send; SIGTERM (as Kubernetes and Docker send it) stops it cleanly.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn nirf_serve_takes_an_upload_analyses_it_to_the_end_and_stops_cleanly_on_sigterm() {
    use nirf_store::{Principal, ScanRepository, SqlStore, StoreConfig, TenancyRepository};
    use std::io::BufRead;

    let dir = tempfile::tempdir().expect("tmp");
    let db = format!("sqlite://{}", dir.path().join("nirf.db").display());
    let objects = dir.path().join("objects");
    let provisioned = nirf(&[
        "provision-device",
        "--database-url",
        &db,
        "--tenant",
        "acme",
        "--room",
        "lab",
        "--device",
        "pi-1",
        "--json",
    ]);
    assert!(provisioned.status.success(), "{}", text(&provisioned));
    let device: serde_json::Value = serde_json::from_slice(&provisioned.stdout).expect("JSON");

    let mut serve = Reaped(
        std::process::Command::new(env!("CARGO_BIN_EXE_nirf"))
            .args([
                "serve",
                "--listen",
                "127.0.0.1:0",
                "--api-listen",
                "127.0.0.1:0",
                "--metrics-listen",
                "",
                "--database-url",
                &db,
                "--objects-url",
                objects.to_str().expect("utf-8"),
                "--iters",
                "150",
            ])
            .env("NIRF__WORKER__TRAIN__BATCH_RAYS", "1024")
            .env("NIRF__WORKER__TRAIN__MAX_CELLS", "60000")
            .env("NIRF__WORKER__HEARTBEAT_MS", "500")
            .env("RUST_LOG", "warn")
            .stdout(std::process::Stdio::piped())
            .spawn()
            .expect("nirf serve starts"),
    );
    let mut line = String::new();
    std::io::BufReader::new(serve.0.stdout.take().expect("stdout"))
        .read_line(&mut line)
        .expect("the listening line");
    let port: u16 = line
        .split("port ")
        .nth(1)
        .and_then(|rest| rest.split(';').next())
        .and_then(|p| p.trim().parse().ok())
        .unwrap_or_else(|| panic!("no port in {line:?}"));
    let api_port: u16 = line
        .split("query API on port ")
        .nth(1)
        .and_then(|rest| rest.split(';').next())
        .and_then(|p| p.trim().parse().ok())
        .unwrap_or_else(|| panic!("no API port in {line:?}"));

    let scan = dir.path().join("scan");
    let simulated = nirf(&[
        "simulate",
        "--preset",
        "axon40",
        "--no-noise-free",
        "--frames",
        "60",
        "--seed",
        "1000",
        "--out",
        scan.to_str().expect("utf-8"),
    ]);
    assert!(simulated.status.success(), "{}", text(&simulated));
    let source = format!("bundle:{}", scan.display());
    let spool = dir.path().join("spool");
    let uploaded = std::process::Command::new(env!("CARGO_BIN_EXE_nirf"))
        .args([
            "agent",
            "--source",
            &source,
            "--ingest",
            &format!("http://127.0.0.1:{port}"),
            "--spool",
            spool.to_str().expect("utf-8"),
            "--json",
        ])
        .env(
            "NIRF__AGENT__TOKEN",
            device["token"].as_str().expect("token"),
        )
        .env("RUST_LOG", "warn")
        .output()
        .expect("agent runs");
    assert!(uploaded.status.success(), "{}", text(&uploaded));
    let report: serde_json::Value = serde_json::from_slice(&uploaded.stdout).expect("JSON");
    let scan_id = report["scans"][0]["scan_id"].as_i64().expect("scan id");

    let store = SqlStore::connect(&StoreConfig::for_url(db.clone()))
        .await
        .expect("store");
    let admin = Principal::service(device["tenant_id"].as_i64().expect("tenant"), "test");
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(300);
    loop {
        let s = store.scan(&admin, scan_id).await.expect("scan");
        if s.state == nirf_store::model::ScanState::Done {
            break;
        }
        assert_ne!(s.state, nirf_store::model::ScanState::Failed, "{s:?}");
        assert!(
            std::time::Instant::now() < deadline,
            "not done in time: {s:?}"
        );
        tokio::time::sleep(std::time::Duration::from_millis(500)).await;
    }
    // An operator reads the result over the query API.
    let operator = store
        .create_operator(&admin, "ops")
        .await
        .expect("operator");
    let token = store
        .issue_token(
            &admin,
            nirf_store::TokenSubject::Operator(operator.id),
            &[nirf_store::Scope::ResultsRead],
            std::time::Duration::from_secs(600),
        )
        .await
        .expect("token")
        .token;
    #[allow(deprecated)]
    let _ = rustls::crypto::ring::default_provider().install_default();
    let response = reqwest::Client::new()
        .get(format!(
            "http://127.0.0.1:{api_port}/v1/scans/{scan_id}/result"
        ))
        .bearer_auth(&token)
        .send()
        .await
        .expect("GET result");
    assert_eq!(response.status().as_u16(), 200);
    let result: serde_json::Value =
        serde_json::from_slice(&response.bytes().await.expect("body")).expect("JSON");
    assert_eq!(
        result["detections"]["cameras"]
            .as_array()
            .expect("cameras")
            .len(),
        1,
        "{result:#}"
    );
    // SIGTERM, as Kubernetes and Docker stop a container: a clean exit, not a kill.
    let stopped = std::process::Command::new("kill")
        .args(["-TERM", &serve.0.id().to_string()])
        .status()
        .expect("kill");
    assert!(stopped.success());
    let status = serve.0.wait().expect("serve exits");
    assert!(
        status.success(),
        "serve stops cleanly on SIGTERM: {status:?}"
    );
}
