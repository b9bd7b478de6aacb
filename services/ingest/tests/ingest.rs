//! The ingest service end to end: the real server on port 0, the real PostgreSQL (a fresh
//! database per test), frames in a directory object store, driven by the generated client.

use std::time::Duration;

use nirf_ingest::IngestConfig;
use nirf_ingest::config::PayloadCheck;
use nirf_ingest::test_support::TestIngest;
use nirf_rpc::v1::ingest_client::IngestClient;
use nirf_rpc::v1::{
    CommitScanRequest, FrameChunk, FrameResult, ListFramesRequest, OpenScanRequest,
    ScanStatusRequest, SensorInfo, UploadFramesResponse,
};
use nirf_store::model::{payload_checksum, scan_digest};
use nirf_store::test_support::provision_device;
use nirf_store::{FrameObjects, JobQueue, ObjectStoreConfig, SqlStore, Stage, TenancyRepository};
use nirf_tof::codec;
use nirf_tof::frame::TapFrame;
use nirf_tof::simulate::{SimulationConfig, Simulator};
use tonic::transport::Channel;
use tonic::{Code, Request};

/// A running ingest over a fresh database, with two tenants' device tokens.
struct Harness {
    ingest: TestIngest,
    token: String,
    other_token: String,
}

async fn device_token(store: &SqlStore, tenant: &str) -> String {
    provision_device(store, tenant)
        .await
        .expect("provision")
        .token
}

impl Harness {
    async fn start(name: &str) -> Harness {
        Self::start_with(name, |_| {}).await
    }

    async fn start_with(name: &str, adjust: impl FnOnce(&mut IngestConfig)) -> Harness {
        let ingest = TestIngest::start(name, adjust).await.expect("ingest");
        let token = device_token(&ingest.store, "acme").await;
        let other_token = device_token(&ingest.store, "globex").await;
        Harness {
            ingest,
            token,
            other_token,
        }
    }

    async fn client(&self) -> IngestClient<Channel> {
        IngestClient::connect(self.ingest.url())
            .await
            .expect("connect")
    }

    fn metrics_port(&self) -> u16 {
        self.ingest.metrics_port.expect("metrics served")
    }

    async fn stop(self) {
        self.ingest.stop().await.expect("stop");
    }
}

fn authed<T>(token: &str, msg: T) -> Request<T> {
    let mut r = Request::new(msg);
    r.metadata_mut().insert(
        "authorization",
        format!("Bearer {token}").parse().expect("ascii"),
    );
    r
}

fn sensor() -> SensorInfo {
    SensorInfo {
        model: "nimbus3d".into(),
        width: 352,
        height: 286,
        modulation_hz: 20e6,
        full_scale: 4095,
        fov_deg: 66.0,
        intrinsics: None,
    }
}

fn frames(n: usize) -> Vec<TapFrame> {
    let sim = Simulator::new(SimulationConfig {
        frames: n,
        seed: 9,
        ..SimulationConfig::default()
    });
    (0..n).map(|k| sim.noisy_frame(k)).collect()
}

/// The result of frame `index` in an upload's response.
fn result_of(resp: &UploadFramesResponse, index: u32) -> &FrameResult {
    resp.frames
        .iter()
        .find(|r| r.frame_index == index)
        .expect("a result for the frame")
}

/// A decompression bomb: `payload`'s header (a frame of the sensor) over a zstd body of
/// 32 MiB of zeros.
fn bomb_behind(payload: &[u8]) -> Vec<u8> {
    let mut bomb = payload[..24].to_vec();
    let body = zstd::bulk::compress(&vec![0u8; 32 << 20], 19).expect("bomb");
    bomb[20..24].copy_from_slice(&(body.len() as u32).to_le_bytes());
    bomb.extend_from_slice(&body);
    bomb
}

/// The chunks of one frame: 64 KiB pieces, metadata on the first, checksum on the last.
fn chunks(scan_id: i64, index: u32, payload: &[u8], sha256: &str) -> Vec<FrameChunk> {
    let pieces: Vec<&[u8]> = payload.chunks(64 << 10).collect();
    pieces
        .iter()
        .enumerate()
        .map(|(i, data)| FrameChunk {
            scan_id,
            frame_index: index,
            time_s: if i == 0 { index as f64 / 30.0 } else { 0.0 },
            pose: None,
            codec: if i == 0 {
                codec::CODEC_NAME.into()
            } else {
                String::new()
            },
            frame_size: if i == 0 { payload.len() as u64 } else { 0 },
            data: data.to_vec(),
            last: i + 1 == pieces.len(),
            sha256: if i + 1 == pieces.len() {
                sha256.into()
            } else {
                String::new()
            },
        })
        .collect()
}

async fn upload(
    client: &mut IngestClient<Channel>,
    token: &str,
    chunks: Vec<FrameChunk>,
) -> Result<UploadFramesResponse, tonic::Status> {
    client
        .upload_frames(authed(token, tokio_stream::iter(chunks)))
        .await
        .map(|r| r.into_inner())
}

async fn open(client: &mut IngestClient<Channel>, token: &str, key: &str) -> i64 {
    client
        .open_scan(authed(
            token,
            OpenScanRequest {
                idempotency_key: key.into(),
                sensor: Some(sensor()),
            },
        ))
        .await
        .expect("open")
        .into_inner()
        .scan_id
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_scan_is_uploaded_stored_byte_for_byte_and_queued_once() {
    let h = Harness::start("ingest_full").await;
    let mut c = h.client().await;
    let first = c
        .open_scan(authed(
            &h.token,
            OpenScanRequest {
                idempotency_key: "sweep-1".into(),
                sensor: Some(sensor()),
            },
        ))
        .await
        .expect("open")
        .into_inner();
    assert!(first.created);
    assert_eq!(
        open(&mut c, &h.token, "sweep-1").await,
        first.scan_id,
        "a retried open returns the same scan"
    );
    let scan = first.scan_id;

    let payloads: Vec<Vec<u8>> = frames(6)
        .iter()
        .map(|f| codec::encode(f, 1).expect("encode"))
        .collect();
    let sums: Vec<String> = payloads.iter().map(|p| payload_checksum(p)).collect();
    let all: Vec<FrameChunk> = payloads
        .iter()
        .enumerate()
        .flat_map(|(i, p)| chunks(scan, i as u32, p, &sums[i]))
        .collect();
    assert!(all.len() > 6, "frames span several chunks");
    let resp = upload(&mut c, &h.token, all).await.expect("upload");
    assert_eq!((resp.stored, resp.refused), (6, 0), "{:?}", resp.frames);

    // Byte-identical in the object store, one row each.
    let objects = FrameObjects::open(&ObjectStoreConfig {
        url: h.ingest.objects_dir.path().display().to_string(),
        ..ObjectStoreConfig::default()
    })
    .expect("objects");
    let tenant = h
        .ingest
        .store
        .tenant_by_name("acme")
        .await
        .expect("tenant")
        .id;
    for (i, p) in payloads.iter().enumerate() {
        let got = objects
            .get(&FrameObjects::frame_key(tenant, scan, i as i64))
            .await
            .expect("object");
        assert_eq!(&got[..], &p[..], "frame {i}");
    }
    let listed = c
        .list_frames(authed(&h.token, ListFramesRequest { scan_id: scan }))
        .await
        .expect("list")
        .into_inner();
    assert_eq!(listed.frame_indices, vec![0, 1, 2, 3, 4, 5]);
    assert_eq!(listed.sha256, sums);

    let digest = scan_digest(sums.iter().map(String::as_str));
    let commit = c
        .commit_scan(authed(
            &h.token,
            CommitScanRequest {
                scan_id: scan,
                expected_frames: 6,
                digest: digest.clone(),
            },
        ))
        .await
        .expect("commit")
        .into_inner();
    assert!(commit.created);
    let again = c
        .commit_scan(authed(
            &h.token,
            CommitScanRequest {
                scan_id: scan,
                expected_frames: 6,
                digest,
            },
        ))
        .await
        .expect("recommit")
        .into_inner();
    assert_eq!(
        (again.job_id, again.created),
        (commit.job_id, false),
        "the train job is queued once"
    );
    // A committed scan takes no more frames.
    let late = chunks(scan, 6, &payloads[0], &sums[0]);
    let err = upload(&mut c, &h.token, late).await.expect_err("committed");
    assert_eq!(err.code(), Code::FailedPrecondition);
    assert!(err.message().contains("is committed"), "{}", err.message());
    let depth = h.ingest.store.queue_depth().await.expect("depth");
    assert_eq!(
        depth
            .iter()
            .find(|d| d.stage == Stage::Train)
            .map(|d| d.ready),
        Some(1)
    );
    let status = c
        .scan_status(authed(&h.token, ScanStatusRequest { scan_id: scan }))
        .await
        .expect("status")
        .into_inner();
    assert_eq!(
        (status.state.as_str(), status.frames_stored),
        ("committed", 6)
    );
    let text = h.ingest.metrics.render();
    assert!(text.contains("nirf_ingest_frames_stored_total 6"), "{text}");
    // The same counters over HTTP, as Prometheus scrapes them.
    let scraped = http_get(h.metrics_port(), "/metrics").await;
    assert!(scraped.starts_with("HTTP/1.1 200"), "{scraped}");
    assert!(
        scraped.contains("nirf_ingest_frames_stored_total 6"),
        "{scraped}"
    );
    assert!(
        scraped.contains("nirf_ingest_bytes_stored_total"),
        "{scraped}"
    );
    assert!(
        http_get(h.metrics_port(), "/other")
            .await
            .starts_with("HTTP/1.1 404")
    );
    h.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_cut_upload_resumes_with_nothing_lost_or_duplicated() {
    let h = Harness::start("ingest_resume").await;
    let mut c = h.client().await;
    let scan = open(&mut c, &h.token, "sweep-cut").await;
    let payloads: Vec<Vec<u8>> = frames(5)
        .iter()
        .map(|f| codec::encode(f, 1).expect("encode"))
        .collect();
    let sums: Vec<String> = payloads.iter().map(|p| payload_checksum(p)).collect();

    // Frames 0-2, then half of frame 3, then the connection goes away.
    let (tx, rx) = tokio::sync::mpsc::channel::<FrameChunk>(64);
    let mut cut_client = h.client().await;
    let token = h.token.clone();
    let call = tokio::spawn(async move {
        cut_client
            .upload_frames(authed(
                &token,
                tokio_stream::wrappers::ReceiverStream::new(rx),
            ))
            .await
    });
    for i in 0..3 {
        for ch in chunks(scan, i, &payloads[i as usize], &sums[i as usize]) {
            tx.send(ch).await.expect("send");
        }
    }
    let half = chunks(scan, 3, &payloads[3], &sums[3]);
    tx.send(half[0].clone()).await.expect("send");
    // Wait until the server has stored the three complete frames, then cut.
    for _ in 0..200 {
        let l = c
            .list_frames(authed(&h.token, ListFramesRequest { scan_id: scan }))
            .await
            .expect("list")
            .into_inner();
        if l.frame_indices.len() == 3 {
            break;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    call.abort();
    drop(tx);
    let _ = call.await;

    let listed = c
        .list_frames(authed(&h.token, ListFramesRequest { scan_id: scan }))
        .await
        .expect("list")
        .into_inner();
    assert_eq!(
        listed.frame_indices,
        vec![0, 1, 2],
        "complete frames kept, the cut one not stored"
    );
    // Resume from frame 2 (sent again) to the end.
    let rest: Vec<FrameChunk> = (2..5)
        .flat_map(|i| chunks(scan, i, &payloads[i as usize], &sums[i as usize]))
        .collect();
    let resp = upload(&mut c, &h.token, rest).await.expect("resume");
    assert_eq!(resp.stored, 3);
    assert!(
        resp.frames[0].duplicate,
        "frame 2 was already stored: accepted once"
    );
    assert!(!resp.frames[1].duplicate);
    let digest = scan_digest(sums.iter().map(String::as_str));
    c.commit_scan(authed(
        &h.token,
        CommitScanRequest {
            scan_id: scan,
            expected_frames: 5,
            digest,
        },
    ))
    .await
    .expect("commit");
    let files = walk(h.ingest.objects_dir.path());
    assert_eq!(files, 5, "one object per frame");
    h.stop().await;
}

async fn http_get(port: u16, path: &str) -> String {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let mut s = tokio::net::TcpStream::connect(("127.0.0.1", port))
        .await
        .expect("connect");
    let req = format!("GET {path} HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n");
    s.write_all(req.as_bytes()).await.expect("write");
    let mut out = String::new();
    s.read_to_string(&mut out).await.expect("read");
    out
}

fn walk(dir: &std::path::Path) -> usize {
    std::fs::read_dir(dir)
        .expect("dir")
        .map(|e| {
            let p = e.expect("entry").path();
            if p.is_dir() { walk(&p) } else { 1 }
        })
        .sum()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_calls_and_bad_frames_are_refused_with_their_status() {
    let h = Harness::start("ingest_refusals").await;
    let mut c = h.client().await;
    let scan = open(&mut c, &h.token, "sweep-bad").await;

    // Tokens.
    let err = c
        .scan_status(Request::new(ScanStatusRequest { scan_id: scan }))
        .await
        .expect_err("no token");
    assert_eq!(err.code(), Code::Unauthenticated);
    let forged = format!("nirf_{}_{}", "a".repeat(12), "b".repeat(64));
    let err = c
        .scan_status(authed(&forged, ScanStatusRequest { scan_id: scan }))
        .await
        .expect_err("bad token");
    assert_eq!(err.code(), Code::Unauthenticated);
    assert!(
        !err.message().contains(&"b".repeat(64)),
        "the token is echoed: {}",
        err.message()
    );
    // Another tenant's device sees no such scan.
    let err = c
        .scan_status(authed(&h.other_token, ScanStatusRequest { scan_id: scan }))
        .await
        .expect_err("other tenant");
    assert_eq!(err.code(), Code::NotFound);
    let good = frames(3);
    let payload = |f: &TapFrame| codec::encode(f, 1).expect("encode");
    let p0 = payload(&good[0]);
    let err = upload(
        &mut c,
        &h.other_token,
        chunks(scan, 0, &p0, &payload_checksum(&p0)),
    )
    .await
    .expect_err("other tenant upload");
    assert_eq!(err.code(), Code::NotFound);

    // One stream: good, wrong size, bad checksum, a bomb, an oversized frame_size, good.
    let small = TapFrame {
        width: 320,
        height: 240,
        full_scale: 4095,
        taps: vec![[100, 200, 300, 400]; 320 * 240],
    };
    let wrong_size = payload(&small);
    let p2 = payload(&good[2]);
    let bomb = bomb_behind(&p0);
    let mut stream = Vec::new();
    stream.extend(chunks(scan, 0, &p0, &payload_checksum(&p0)));
    stream.extend(chunks(scan, 1, &wrong_size, &payload_checksum(&wrong_size)));
    stream.extend(chunks(scan, 2, &p2, &"0".repeat(64)));
    stream.extend(chunks(scan, 3, &bomb, &payload_checksum(&bomb)));
    let mut huge = chunks(scan, 4, &p2, &payload_checksum(&p2));
    huge[0].frame_size = 64 << 20;
    stream.extend(huge);
    stream.extend(chunks(scan, 5, &p2, &payload_checksum(&p2)));
    let resp = upload(&mut c, &h.token, stream).await.expect("upload");
    let by_index = |i: u32| result_of(&resp, i);
    assert_eq!(by_index(0).code, 0);
    assert_eq!(by_index(1).code, Code::InvalidArgument as i32);
    assert!(
        by_index(1)
            .message
            .contains("320 x 240 frame, the sensor gives 352 x 286"),
        "{}",
        by_index(1).message
    );
    assert_eq!(by_index(2).code, Code::DataLoss as i32);
    assert!(
        by_index(2).message.contains("sha256"),
        "{}",
        by_index(2).message
    );
    assert_eq!(by_index(3).code, Code::InvalidArgument as i32);
    assert!(
        by_index(3).message.contains("corrupt"),
        "{}",
        by_index(3).message
    );
    assert_eq!(by_index(4).code, Code::InvalidArgument as i32);
    assert!(
        by_index(4).message.contains("frame_size"),
        "{}",
        by_index(4).message
    );
    assert_eq!(
        by_index(5).code,
        0,
        "the good frame after the bad ones is stored"
    );
    assert_eq!((resp.stored, resp.refused), (2, 4));

    // A message over the size limit ends the stream; the frame before it stays stored.
    let mut over = chunks(scan, 6, &p2, &payload_checksum(&p2));
    over.truncate(1);
    over[0].data = vec![7u8; 3 << 20];
    over[0].frame_size = 3 << 20;
    let mut stream = chunks(scan, 7, &p2, &payload_checksum(&p2));
    stream.extend(over);
    let err = upload(&mut c, &h.token, stream)
        .await
        .expect_err("oversized message");
    assert_eq!(err.code(), Code::OutOfRange, "{err}");
    let listed = c
        .list_frames(authed(&h.token, ListFramesRequest { scan_id: scan }))
        .await
        .expect("list")
        .into_inner();
    assert_eq!(listed.frame_indices, vec![0, 5, 7]);
    // Commit refuses a scan with missing frames, naming them.
    let err = c
        .commit_scan(authed(
            &h.token,
            CommitScanRequest {
                scan_id: scan,
                expected_frames: 8,
                digest: "x".into(),
            },
        ))
        .await
        .expect_err("missing frames");
    assert_eq!(err.code(), Code::FailedPrecondition);
    assert!(
        err.message().contains("missing 5 of 8 frames"),
        "{}",
        err.message()
    );
    let text = h.ingest.metrics.render();
    assert!(
        text.contains("nirf_ingest_frames_refused_total 4"),
        "{text}"
    );
    h.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn with_a_certificate_the_service_speaks_only_tls() {
    let dir = tempfile::tempdir().expect("tmp");
    let certified =
        rcgen::generate_simple_self_signed(vec!["localhost".to_string()]).expect("cert");
    let cert_pem = certified.cert.pem();
    let (cert, key) = (dir.path().join("cert.pem"), dir.path().join("key.pem"));
    std::fs::write(&cert, &cert_pem).expect("write cert");
    std::fs::write(&key, certified.signing_key.serialize_pem()).expect("write key");
    let ingest = TestIngest::start("ingest_tls", |c| {
        c.metrics_listen = String::new();
        c.tls_cert_path = Some(cert);
        c.tls_key_path = Some(key);
    })
    .await
    .expect("ingest");
    let port = ingest.port;
    let token = device_token(&ingest.store, "acme").await;

    let tls = tonic::transport::ClientTlsConfig::new()
        .ca_certificate(tonic::transport::Certificate::from_pem(&cert_pem))
        .domain_name("localhost");
    let channel = Channel::from_shared(format!("https://127.0.0.1:{port}"))
        .expect("uri")
        .tls_config(tls)
        .expect("tls")
        .connect()
        .await
        .expect("TLS connect");
    let mut c = IngestClient::new(channel);
    let scan = open(&mut c, &token, "tls-sweep").await;
    assert!(scan > 0);
    // A plaintext client gets nowhere.
    let plain = async {
        let mut p = IngestClient::connect(format!("http://127.0.0.1:{port}")).await?;
        p.scan_status(authed(&token, ScanStatusRequest { scan_id: scan }))
            .await
            .map_err(|e| -> Box<dyn std::error::Error> { Box::new(e) })?;
        Ok::<(), Box<dyn std::error::Error>>(())
    };
    let refused = tokio::time::timeout(Duration::from_secs(10), plain).await;
    assert!(matches!(refused, Ok(Err(_))), "plaintext was served");

    ingest.stop().await.expect("stop");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_header_check_refuses_what_it_can_see_and_stores_the_rest_undecoded() {
    let h = Harness::start_with("ingest_header_check", |c| {
        c.payload_check = PayloadCheck::Header;
    })
    .await;
    let mut c = h.client().await;
    let scan = open(&mut c, &h.token, "sweep-header").await;
    let good = frames(2);
    let p0 = codec::encode(&good[0], 1).expect("encode");
    let bomb = bomb_behind(&p0);
    // Bytes flipped inside a compressed block: the device checksummed them as they are.
    let mut flipped = codec::encode(&good[1], 1).expect("encode");
    let mid = flipped.len() / 2;
    for b in &mut flipped[mid..mid + 16] {
        *b ^= 0x5a;
    }
    let mut stream = Vec::new();
    stream.extend(chunks(scan, 0, &p0, &payload_checksum(&p0)));
    stream.extend(chunks(scan, 1, &bomb, &payload_checksum(&bomb)));
    stream.extend(chunks(scan, 2, &flipped, &payload_checksum(&flipped)));
    let resp = upload(&mut c, &h.token, stream).await.expect("upload");
    let by_index = |i: u32| result_of(&resp, i);
    assert_eq!(by_index(0).code, 0);
    assert_eq!(by_index(1).code, Code::InvalidArgument as i32);
    assert!(
        by_index(1).message.contains("frame 1")
            && by_index(1).message.contains("declares 33554432 bytes"),
        "{}",
        by_index(1).message
    );
    // Not decoded, so stored; the train stage's decode is where it is found.
    assert_eq!(by_index(2).code, 0, "{}", by_index(2).message);
    assert!(codec::decode(&flipped, &codec::CodecLimits::default()).is_err());
    h.stop().await;
}
