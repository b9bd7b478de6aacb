//! `nirf provision-device` and `nirf agent` as an operator runs them: a device registered on
//! an SQLite store, the real ingest service over that store on port 0, and the agent
//! uploading a simulated scan with its token from the environment.

mod run_nirf;

use std::process::Command;

use nirf_ingest::IngestConfig;
use nirf_store::{ObjectStoreConfig, StoreConfig};
use run_nirf::{nirf, text};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_provisioned_device_uploads_a_scan_with_nirf_agent() {
    let dir = tempfile::tempdir().expect("tmp");
    let db = format!("sqlite://{}", dir.path().join("nirf.db").display());
    let provision = |device: &str| {
        let o = nirf(&[
            "provision-device",
            "--database-url",
            &db,
            "--tenant",
            "acme",
            "--room",
            "lab",
            "--device",
            device,
            "--json",
        ]);
        assert!(o.status.success(), "{}", text(&o));
        let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("one JSON object");
        v
    };
    let first = provision("pi-1");
    let again = provision("pi-1");
    assert_eq!(first["device_id"], again["device_id"], "the same device");
    assert_eq!(first["room_id"], again["room_id"], "the same room");
    assert_ne!(first["token"], again["token"], "a new token each time");
    let token = again["token"].as_str().expect("token").to_string();
    assert!(token.starts_with("nirf_"), "{token}");

    let app = nirf_ingest::build(IngestConfig {
        listen: "127.0.0.1:0".into(),
        metrics_listen: String::new(),
        store: StoreConfig::for_url(db.clone()),
        objects: ObjectStoreConfig {
            url: dir.path().join("objects").display().to_string(),
            ..ObjectStoreConfig::default()
        },
        ..IngestConfig::default()
    })
    .await
    .expect("ingest");
    let port = app.port();
    let (tx, rx) = tokio::sync::oneshot::channel::<()>();
    let server = tokio::spawn(app.run_until(async {
        let _ = rx.await;
    }));

    let spool = dir.path().join("spool");
    let url = format!("http://127.0.0.1:{port}");
    let agent = tokio::task::spawn_blocking({
        let (spool, token) = (spool.clone(), token.clone());
        move || {
            Command::new(env!("CARGO_BIN_EXE_nirf"))
                .args([
                    "agent",
                    "--source",
                    "sim:axon20",
                    "--frames",
                    "4",
                    "--seed",
                    "5",
                ])
                .args(["--ingest", &url, "--scan-key", "cli-1", "--json", "--spool"])
                .arg(&spool)
                .env("NIRF__AGENT__TOKEN", &token)
                .env("RUST_LOG", "warn")
                .output()
                .expect("nirf agent runs")
        }
    })
    .await
    .expect("agent task");
    assert!(agent.status.success(), "{}", text(&agent));
    assert!(!text(&agent).contains(&token), "the token is never printed");
    let report: serde_json::Value = serde_json::from_slice(&agent.stdout).expect("report");
    let scan = &report["scans"][0];
    assert_eq!(scan["idempotency_key"], "cli-1");
    assert_eq!(scan["frames"], 4);
    assert!(scan["job_id"].as_i64().is_some_and(|j| j > 0), "{report}");
    let rss = report["peak_rss_mib"].as_f64().expect("peak memory");
    assert!(rss > 1.0 && rss < 1000.0, "{rss}");

    // A bad setting is named before anything runs.
    let bad = Command::new(env!("CARGO_BIN_EXE_nirf"))
        .args(["agent", "--ingest", "ftp://x"])
        .env("NIRF__AGENT__TOKEN", "t")
        .output()
        .expect("runs");
    assert!(!bad.status.success());
    assert!(text(&bad).contains("agent.ingest_url"), "{}", text(&bad));

    let _ = tx.send(());
    server.await.expect("server").expect("served");
}
