//! The edge agent against the real ingest service (port 0, a fresh PostgreSQL database, a
//! directory object store): simulated and Nimbus sources, outages, a cut network, refusals.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use futures_util::SinkExt;
use nirf_edge_agent::source::{CaptureLimits, Source, SourceSpec};
use nirf_edge_agent::{Agent, AgentConfig, AgentError, DeviceToken, RetryConfig};
use nirf_ingest::test_support::TestIngest;
use nirf_store::test_support::{ProvisionedDevice, provision_device};
use nirf_store::{FrameObjects, JobQueue, ScanRepository, Stage};
use tokio::net::{TcpListener, TcpStream};

fn config(url: String, token: &str, spool: &std::path::Path) -> AgentConfig {
    AgentConfig {
        ingest_url: url,
        token: DeviceToken::new(token),
        spool_dir: spool.to_path_buf(),
        keep_spool: true,
        chunk_bytes: 64 << 10,
        frames_per_stream: 4,
        retry: RetryConfig {
            initial_backoff_ms: 20,
            max_backoff_ms: 200,
            max_attempts: 200,
        },
        ..AgentConfig::default()
    }
}

async fn sim(frames: u32) -> Source {
    Source::open(
        &SourceSpec::parse("sim:axon40").expect("spec"),
        CaptureLimits {
            frames: Some(frames),
            seed: 3,
        },
    )
    .await
    .expect("sim source")
}

/// Every frame of a committed scan is stored once, byte for byte what the spool holds, and
/// one train job is queued.
async fn check_stored(
    ingest: &TestIngest,
    device: &ProvisionedDevice,
    spool: &std::path::Path,
    key: &str,
    scan_id: i64,
    frames: u32,
) {
    let rows = ingest
        .store
        .frames(&device.admin, scan_id)
        .await
        .expect("frames");
    assert_eq!(rows.len(), frames as usize, "one row per frame");
    let objects = FrameObjects::open(&ingest.config.objects).expect("objects");
    let scan = nirf_edge_agent::spool::SpooledScan::open(&spool.join(key)).expect("spooled");
    let m = scan.manifest();
    assert_eq!(
        (m.scan_id, m.captured_frames),
        (Some(scan_id), Some(frames)),
        "the spool's manifest records the scan, whole: {m:?}"
    );
    assert!(m.job_id.is_some(), "and its commit: {m:?}");
    for (i, row) in rows.iter().enumerate() {
        assert_eq!(row.frame_index, i as i64);
        let spooled = scan.read_frame(i as u32).expect("spooled frame");
        let stored = objects.get(&row.object_key).await.expect("object");
        assert_eq!(
            &stored[..],
            &spooled.payload[..],
            "frame {i} byte-identical"
        );
        assert_eq!(row.checksum, spooled.sha256);
    }
    let depth = ingest.store.queue_depth().await.expect("depth");
    let train = depth
        .iter()
        .find(|d| d.stage == Stage::Train)
        .map(|d| d.ready);
    assert_eq!(train, Some(1), "the train job is queued once");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_simulated_scan_is_spooled_uploaded_and_committed_once() {
    let ingest = TestIngest::start("agent_sim", |_| {})
        .await
        .expect("ingest");
    let device = provision_device(&ingest.store, "acme")
        .await
        .expect("device");
    let spool = tempfile::tempdir().expect("spool");
    let agent = Agent::new(config(ingest.url(), &device.token, spool.path())).expect("agent");
    let report = agent
        .capture_and_upload(sim(10).await, "sim:axon40", "room1-sweep1")
        .await
        .expect("upload");
    assert_eq!(report.frames, 10);
    assert_eq!((report.retries, report.duplicates), (0, 0));
    assert!(
        report.raw_bytes as f64 / report.payload_bytes as f64 > 1.5,
        "frames are compressed: {report:?}"
    );
    check_stored(
        &ingest,
        &device,
        spool.path(),
        "room1-sweep1",
        report.scan_id,
        10,
    )
    .await;
    let scan = ingest
        .store
        .scan(&device.admin, report.scan_id)
        .await
        .expect("scan");
    assert_eq!(scan.expected_frames, Some(10));
    assert!(
        agent.upload_pending().await.expect("pending").is_empty(),
        "nothing is left in the spool"
    );
    ingest.stop().await.expect("stop");
}

/// A TCP relay in front of ingest whose link can be cut (every connection dropped, new ones
/// refused) and healed, as a flaky network would.
struct Relay {
    port: u16,
    up: Arc<AtomicBool>,
    generation: Arc<tokio::sync::watch::Sender<u64>>,
}

impl Relay {
    async fn start(upstream: u16) -> Relay {
        let listener = TcpListener::bind("127.0.0.1:0").await.expect("bind");
        let port = listener.local_addr().expect("addr").port();
        let up = Arc::new(AtomicBool::new(true));
        let generation = Arc::new(tokio::sync::watch::channel(0u64).0);
        let (u, g) = (up.clone(), generation.clone());
        tokio::spawn(async move {
            while let Ok((mut client, _)) = listener.accept().await {
                if !u.load(Ordering::SeqCst) {
                    drop(client);
                    continue;
                }
                let mut cut = g.subscribe();
                tokio::spawn(async move {
                    let Ok(mut server) = TcpStream::connect(("127.0.0.1", upstream)).await else {
                        return;
                    };
                    tokio::select! {
                        _ = tokio::io::copy_bidirectional(&mut client, &mut server) => {}
                        _ = cut.changed() => {}
                    }
                });
            }
        });
        Relay {
            port,
            up,
            generation,
        }
    }

    fn url(&self) -> String {
        format!("http://127.0.0.1:{}", self.port)
    }

    fn cut(&self) {
        self.up.store(false, Ordering::SeqCst);
        self.generation.send_modify(|g| *g += 1);
    }

    fn heal(&self) {
        self.up.store(true, Ordering::SeqCst);
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_network_cut_mid_upload_resumes_with_nothing_lost_or_duplicated() {
    let ingest = TestIngest::start("agent_cut", |_| {})
        .await
        .expect("ingest");
    let device = provision_device(&ingest.store, "acme")
        .await
        .expect("device");
    let relay = Relay::start(ingest.port).await;
    let spool = tempfile::tempdir().expect("spool");
    let agent =
        Arc::new(Agent::new(config(relay.url(), &device.token, spool.path())).expect("agent"));
    let source = sim(24).await;
    let a = agent.clone();
    let run =
        tokio::spawn(async move { a.capture_and_upload(source, "sim:axon40", "cut-1").await });
    // Cut the link once some frames are stored, in the middle of the upload.
    let mut progress = agent.progress();
    loop {
        progress.changed().await.expect("progress");
        if progress.borrow().uploaded >= 8 {
            break;
        }
    }
    relay.cut();
    tokio::time::sleep(Duration::from_millis(500)).await;
    relay.heal();
    let report = run.await.expect("task").expect("upload after the cut");
    assert_eq!(report.frames, 24);
    assert!(report.retries >= 1, "the cut was noticed: {report:?}");
    check_stored(&ingest, &device, spool.path(), "cut-1", report.scan_id, 24).await;
    ingest.stop().await.expect("stop");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_outage_loses_nothing_and_the_next_run_uploads_the_spool() {
    let mut ingest = TestIngest::start("agent_outage", |_| {})
        .await
        .expect("ingest");
    let device = provision_device(&ingest.store, "acme")
        .await
        .expect("device");
    ingest.pause().await.expect("outage");
    let spool = tempfile::tempdir().expect("spool");
    let mut cfg = config(ingest.url(), &device.token, spool.path());
    cfg.retry.max_attempts = 3;
    let agent = Agent::new(cfg.clone()).expect("agent");
    let err = agent
        .capture_and_upload(sim(6).await, "sim:axon40", "outage-1")
        .await
        .expect_err("ingest is down");
    let text = err.to_string();
    assert!(matches!(err, AgentError::GaveUp { .. }), "{text}");
    assert!(
        text.contains("outage-1") && text.contains("stays in the spool"),
        "{text}"
    );
    assert!(
        !text.contains(&device.token),
        "the token is never printed: {text}"
    );
    let kept =
        nirf_edge_agent::spool::SpooledScan::open(&spool.path().join("outage-1")).expect("kept");
    assert_eq!(
        kept.frame_indices().expect("frames"),
        (0..6).collect::<Vec<_>>()
    );
    assert_eq!(kept.manifest().captured_frames, Some(6));

    // Ingest is back; a new agent process on the same spool uploads the scan.
    ingest.resume().await.expect("back");
    let again = Agent::new(cfg).expect("agent");
    let reports = again.upload_pending().await.expect("pending");
    assert_eq!(reports.len(), 1);
    assert_eq!(
        (reports[0].idempotency_key.as_str(), reports[0].frames),
        ("outage-1", 6)
    );
    check_stored(
        &ingest,
        &device,
        spool.path(),
        "outage-1",
        reports[0].scan_id,
        6,
    )
    .await;
    ingest.stop().await.expect("stop");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn refusals_stop_the_agent_at_once_with_their_reason() {
    let ingest = TestIngest::start("agent_refused", |_| {})
        .await
        .expect("ingest");
    let spool = tempfile::tempdir().expect("spool");
    let forged = format!("nirf_{}_{}", "a".repeat(12), "b".repeat(64));
    let agent = Agent::new(config(ingest.url(), &forged, spool.path())).expect("agent");
    let started = std::time::Instant::now();
    let err = agent
        .capture_and_upload(sim(2).await, "sim:axon40", "bad-token")
        .await
        .expect_err("bad token");
    match &err {
        AgentError::Refused { call, code, .. } => {
            assert_eq!((*call, *code), ("OpenScan", tonic::Code::Unauthenticated));
        }
        other => panic!("expected a refusal, got {other}"),
    }
    assert!(!err.to_string().contains(&"b".repeat(64)), "{err}");
    assert!(
        started.elapsed() < Duration::from_secs(30),
        "a refusal is not retried for minutes"
    );
    let bad = Agent::new(AgentConfig {
        chunk_bytes: 1,
        ..config(ingest.url(), &forged, spool.path())
    });
    assert!(matches!(bad, Err(AgentError::Config(m)) if m.contains("chunk_bytes")));
    ingest.stop().await.expect("stop");
}

/// One raw image as a Nimbus 3D sends it: `u16` samples of 4 sequences, the `f32` header
/// written over the first bytes.
fn nimbus_message(width: u32, height: u32, k: u32) -> (Vec<u8>, Vec<[u16; 4]>) {
    let plane = (width * height) as usize;
    let taps: Vec<[u16; 4]> = (0..plane)
        .map(|p| std::array::from_fn(|s| ((p * 13 + s * 101 + k as usize * 7) % 4000) as u16))
        .collect();
    let mut buf = vec![0u8; 4 * plane * 2];
    for (p, t) in taps.iter().enumerate() {
        for (s, v) in t.iter().enumerate() {
            let o = 2 * (s * plane + p);
            buf[o..o + 2].copy_from_slice(&v.to_le_bytes());
        }
    }
    let header = [
        1.0f32,
        64.0,
        1.0,
        width as f32,
        height as f32,
        0.0,
        0.0,
        4.0,
        30.0,
        40.0,
        0.0,
        0.0,
        k as f32,
        0.0,
        0.0,
        0.0,
    ];
    for (i, h) in header.iter().enumerate() {
        buf[4 * i..4 * i + 4].copy_from_slice(&h.to_le_bytes());
    }
    (buf, taps)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_nimbus_stream_is_captured_and_uploaded() {
    use tokio_tungstenite::tungstenite::Message;
    let (width, height) = (64u32, 48u32);
    let images: Vec<(Vec<u8>, Vec<[u16; 4]>)> =
        (0..7).map(|k| nimbus_message(width, height, k)).collect();
    // The fake sensor: ws://127.0.0.1:PORT/stream sends its images.
    let sensor = TcpListener::bind("127.0.0.1:0").await.expect("bind");
    let sensor_port = sensor.local_addr().expect("addr").port();
    let sent: Vec<Vec<u8>> = images.iter().map(|(b, _)| b.clone()).collect();
    let fake = tokio::spawn(async move {
        let (tcp, _) = sensor.accept().await.expect("accept");
        let mut ws = tokio_tungstenite::accept_async(tcp)
            .await
            .expect("handshake");
        ws.send(Message::Text("hello".into()))
            .await
            .expect("text is skipped");
        for b in sent {
            ws.send(Message::Binary(b.into())).await.expect("send");
        }
        // A sensor keeps its stream open; this one until the agent goes away.
        while let Some(Ok(_)) = futures_util::StreamExt::next(&mut ws).await {}
    });

    let ingest = TestIngest::start("agent_nimbus", |_| {})
        .await
        .expect("ingest");
    let device = provision_device(&ingest.store, "acme")
        .await
        .expect("device");
    let spool = tempfile::tempdir().expect("spool");
    let agent = Agent::new(config(ingest.url(), &device.token, spool.path())).expect("agent");
    let spec = SourceSpec::parse(&format!("nimbus:127.0.0.1:{sensor_port}")).expect("spec");
    let source = Source::open(
        &spec,
        CaptureLimits {
            frames: Some(5),
            seed: 0,
        },
    )
    .await
    .expect("connect");
    let described = source.sensor();
    assert_eq!((described.width, described.height), (width, height));
    // The stream's region is a centred crop of the sensor: its principal point moved with it.
    let k = described.intrinsics.expect("the Nimbus's intrinsics");
    assert!(
        (k.cx - (f64::from(width) - 1.0) / 2.0).abs() < 1e-9
            && (k.cy - (f64::from(height) - 1.0) / 2.0).abs() < 1e-9,
        "{k:?}"
    );
    let report = agent
        .capture_and_upload(source, &spec.describe(), "nimbus-1")
        .await
        .expect("upload");
    assert_eq!(report.frames, 5);
    fake.abort();

    let rows = ingest
        .store
        .frames(&device.admin, report.scan_id)
        .await
        .expect("rows");
    assert_eq!(rows.len(), 5);
    let objects = FrameObjects::open(&ingest.config.objects).expect("objects");
    let covered = 32; // 64 header bytes over the first 32 samples
    for (k, row) in rows.iter().enumerate() {
        let payload = objects.get(&row.object_key).await.expect("object");
        let frame = nirf_tof::codec::decode(&payload, &nirf_tof::codec::CodecLimits::default())
            .expect("decode");
        assert_eq!((frame.width, frame.height), (width, height));
        let expected = &images[k].1;
        assert_eq!(frame.taps.len(), expected.len());
        for (p, (got, sent)) in frame.taps.iter().zip(expected).enumerate() {
            if p < covered {
                assert_eq!(*got, [4095; 4], "frame {k} pixel {p}: under the header");
            } else {
                assert_eq!(got, sent, "frame {k} pixel {p}");
            }
        }
        assert!(row.pose.is_none());
        // The sensor's clock: its frame counter (k) at its 30 frames per second.
        assert!(
            (row.time_s - k as f64 / 30.0).abs() < 1e-6,
            "frame {k} at {} s",
            row.time_s
        );
    }
    check_stored(
        &ingest,
        &device,
        spool.path(),
        "nimbus-1",
        report.scan_id,
        5,
    )
    .await;
    ingest.stop().await.expect("stop");
}

/// A fake Nimbus JSON-RPC service on `listener`: it answers one request and sends its
/// request line and body on `seen`.
async fn fake_rpc(
    listener: TcpListener,
    seen: tokio::sync::oneshot::Sender<(String, serde_json::Value)>,
) {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let (mut tcp, _) = listener.accept().await.expect("accept");
    let mut buf = Vec::new();
    let mut chunk = [0u8; 4096];
    // Read the head, then as much body as Content-Length says.
    let (head, body) = loop {
        let n = tcp.read(&mut chunk).await.expect("read");
        assert!(n > 0, "the request ended early");
        buf.extend_from_slice(&chunk[..n]);
        let text = String::from_utf8_lossy(&buf).to_string();
        if let Some((head, body)) = text.split_once("\r\n\r\n") {
            let length: usize = head
                .lines()
                .find_map(|l| l.strip_prefix("Content-Length: "))
                .and_then(|v| v.trim().parse().ok())
                .expect("a Content-Length");
            if body.len() >= length {
                break (head.to_string(), body[..length].to_string());
            }
        }
    };
    let reply = r#"{"id":0,"jsonrpc":"2.0","result":{"success":0}}"#;
    tcp.write_all(
        format!(
            "HTTP/1.1 200 OK\r\nContent-Type: application/json\r\nContent-Length: {}\r\n\r\n{reply}",
            reply.len()
        )
        .as_bytes(),
    )
    .await
    .expect("reply");
    let _ = tcp.shutdown().await;
    let line = head.lines().next().unwrap_or_default().to_string();
    let _ = seen.send((line, serde_json::from_str(&body).expect("a JSON body")));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_agent_asks_the_nimbus_for_raw_images_before_it_reads_them() {
    use tokio_tungstenite::tungstenite::Message;
    let (width, height) = (32u32, 24u32);
    let rpc = TcpListener::bind("127.0.0.1:0").await.expect("bind rpc");
    let rpc_port = rpc.local_addr().expect("addr").port();
    let (seen_tx, seen_rx) = tokio::sync::oneshot::channel();
    let rpc_task = tokio::spawn(fake_rpc(rpc, seen_tx));
    // The stream sends raw images only once raw mode was asked for; before, it is silent
    // (a sensor in processed mode would send images the agent refuses).
    let sensor = TcpListener::bind("127.0.0.1:0").await.expect("bind");
    let sensor_port = sensor.local_addr().expect("addr").port();
    let (switched_tx, switched_rx) = tokio::sync::oneshot::channel::<()>();
    let fake = tokio::spawn(async move {
        let (tcp, _) = sensor.accept().await.expect("accept");
        let mut ws = tokio_tungstenite::accept_async(tcp)
            .await
            .expect("handshake");
        switched_rx.await.expect("raw mode asked for");
        for k in 0..3 {
            let (b, _) = nimbus_message(width, height, k);
            ws.send(Message::Binary(b.into())).await.expect("send");
        }
        while let Some(Ok(_)) = futures_util::StreamExt::next(&mut ws).await {}
    });
    let watcher = tokio::spawn(async move {
        let seen = seen_rx.await.expect("the request");
        let _ = switched_tx.send(());
        seen
    });
    let spec =
        SourceSpec::parse(&format!("nimbus:127.0.0.1:{sensor_port}:{rpc_port}")).expect("spec");
    let mut source = Source::open(
        &spec,
        CaptureLimits {
            frames: Some(3),
            seed: 0,
        },
    )
    .await
    .expect("connect");
    let described = source.sensor();
    assert_eq!((described.width, described.height), (width, height));
    let mut frames = 0;
    while source.next_frame().await.expect("frame").is_some() {
        frames += 1;
    }
    assert_eq!(frames, 3);
    let (line, body) = watcher.await.expect("watcher");
    assert_eq!(line, "POST /jsonrpc HTTP/1.1");
    assert_eq!(
        body,
        serde_json::json!({
            "method": "setParameter",
            "params": {"component": "preprocessing", "ID": 0, "param": [1]},
            "jsonrpc": "2.0",
            "id": 0
        })
    );
    rpc_task.await.expect("rpc");
    fake.abort();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_agent_uploads_over_tls_to_a_service_it_trusts() {
    let dir = tempfile::tempdir().expect("tmp");
    let certified =
        rcgen::generate_simple_self_signed(vec!["localhost".to_string()]).expect("cert");
    let (cert, key) = (dir.path().join("cert.pem"), dir.path().join("key.pem"));
    std::fs::write(&cert, certified.cert.pem()).expect("write cert");
    std::fs::write(&key, certified.signing_key.serialize_pem()).expect("write key");
    let ca = cert.clone();
    let ingest = TestIngest::start("agent_tls", |c| {
        c.tls_cert_path = Some(cert);
        c.tls_key_path = Some(key);
    })
    .await
    .expect("ingest");
    let device = provision_device(&ingest.store, "acme")
        .await
        .expect("device");
    let spool = dir.path().join("spool");
    let mut cfg = config(
        format!("https://localhost:{}", ingest.port),
        &device.token,
        &spool,
    );
    cfg.ca_cert_path = Some(ca);
    let agent = Agent::new(cfg.clone()).expect("agent");
    let report = agent
        .capture_and_upload(sim(3).await, "sim:axon40", "tls-1")
        .await
        .expect("upload over TLS");
    check_stored(&ingest, &device, &spool, "tls-1", report.scan_id, 3).await;
    cfg.ca_cert_path = Some(dir.path().join("missing.pem"));
    let err = Agent::new(cfg)
        .expect("agent")
        .capture_and_upload(sim(1).await, "sim:axon40", "tls-2")
        .await
        .expect_err("no CA file");
    assert!(err.to_string().contains("missing.pem"), "{err}");
    ingest.stop().await.expect("stop");
}
