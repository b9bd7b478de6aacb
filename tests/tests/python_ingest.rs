//! A Python client generated with grpcio-tools from `proto/` opens, uploads and commits a scan
//! against the real ingest service (port 0, a fresh PostgreSQL database).

use std::path::Path;

use nirf_ingest::test_support::TestIngest;
use nirf_store::test_support::provision_device;
use nirf_store::{JobQueue, ScanRepository, Stage, TenancyRepository};
use nirf_tests::run_python;
use nirf_tof::codec;
use nirf_tof::simulate::{SimulationConfig, Simulator};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_python_grpc_client_uploads_and_commits_a_scan() {
    let ingest = TestIngest::start("python_ingest", |c| c.metrics_listen = String::new())
        .await
        .expect("ingest");
    let (port, store) = (ingest.port, &ingest.store);
    let dir = tempfile::tempdir().expect("tmp");
    let token = provision_device(store, "acme")
        .await
        .expect("provision")
        .token;

    let frames = dir.path().join("frames");
    std::fs::create_dir_all(&frames).expect("mkdir");
    let sim = Simulator::new(SimulationConfig {
        frames: 3,
        seed: 2,
        ..SimulationConfig::default()
    });
    for k in 0..3 {
        let bytes = codec::encode(&sim.noisy_frame(k), 1).expect("encode");
        std::fs::write(frames.join(format!("{k:06}.frame")), bytes).expect("write");
    }
    let port_s = port.to_string();
    let proto = nirf_tests::crate_dir().join("../proto");
    let args: Vec<&Path> = vec![
        Path::new("--port"),
        Path::new(&port_s),
        Path::new("--token"),
        Path::new(&token),
        Path::new("--frames"),
        &frames,
        Path::new("--proto"),
        &proto,
    ];
    // The client blocks this worker thread; the server runs on the other.
    let (ok, stdout, stderr) =
        tokio::task::block_in_place(|| run_python("ingest_client.py", &args));
    assert!(
        ok,
        "the Python client failed (pip install grpcio-tools; scripts/test does):\n{stderr}"
    );
    let r: serde_json::Value = serde_json::from_str(stdout.trim()).expect("one JSON object");
    assert_eq!(r["created"], true, "{r}");
    assert_eq!(
        (r["stored"].as_u64(), r["refused"].as_u64()),
        (Some(3), Some(0)),
        "{r}"
    );
    assert_eq!(r["listed"], serde_json::json!([0, 1, 2]));
    assert_eq!(r["job_created"], true);
    assert_eq!(r["state"], "committed");
    assert_eq!(r["bad_token"], "UNAUTHENTICATED");
    // What Python uploaded is what the store holds.
    let scan_id = r["scan_id"].as_i64().expect("scan id");
    let device_p = store.authenticate(&token).await.expect("auth");
    let rows = store.frames(&device_p, scan_id).await.expect("frames");
    let sums: Vec<&str> = rows.iter().map(|f| f.checksum.as_str()).collect();
    let want: Vec<&str> = r["sha256"]
        .as_array()
        .expect("sums")
        .iter()
        .filter_map(|v| v.as_str())
        .collect();
    assert_eq!(sums, want);
    let depth = store.queue_depth().await.expect("depth");
    assert_eq!(
        depth
            .iter()
            .find(|d| d.stage == Stage::Train)
            .map(|d| d.ready),
        Some(1)
    );

    ingest.stop().await.expect("stop");
}
