//! `nirf bench ingest`: sustained ingest from many concurrent agents over loopback, next to a
//! bare tonic server that receives the same chunks and does nothing with them. The ratio of
//! the two is the cost of checking, decoding and storing frames. The two steps no server can
//! skip (a frame's SHA-256 and its write) are timed alone too, which bounds that ratio.

use std::sync::Arc;
use std::sync::atomic::{AtomicI64, Ordering};
use std::time::{Duration, Instant};

use anyhow::Context;
use clap::Args;
use nirf_edge_agent::spool::SpooledFrame;
use nirf_edge_agent::upload::chunks_of;
use nirf_ingest::IngestConfig;
use nirf_ingest::config::PayloadCheck;
use nirf_rpc::v1::ingest_client::IngestClient;
use nirf_rpc::v1::ingest_server::{Ingest, IngestServer};
use nirf_rpc::v1::{
    CommitScanRequest, CommitScanResponse, FrameChunk, FrameResult, ListFramesRequest,
    ListFramesResponse, OpenScanRequest, OpenScanResponse, ScanStatusRequest, ScanStatusResponse,
    SensorInfo, UploadFramesResponse,
};
use nirf_store::sql::redact_url;
use nirf_store::{ObjectStoreConfig, SqlStore, StoreConfig};
use nirf_tof::simulate::{SimulationConfig, Simulator};
use tokio_stream::StreamExt;
use tonic::{Request, Response, Status, Streaming};

/// Arguments of `nirf bench ingest`.
#[derive(Debug, Args)]
pub struct BenchIngestArgs {
    /// Database: `postgres://...` (a fresh database on that server, dropped afterwards) or
    /// `sqlite://file` (default: a temporary file).
    #[arg(long)]
    database_url: Option<String>,
    /// Concurrent agents per run, comma-separated (each with its own device and connection).
    #[arg(long, value_delimiter = ',', default_value = "1,4,16")]
    agents: Vec<usize>,
    /// Frames each agent uploads per run.
    #[arg(long, default_value_t = 120)]
    frames: u32,
    /// Frames per upload stream (one acknowledgement each).
    #[arg(long, default_value_t = 10)]
    frames_per_stream: u32,
    /// Payload bytes per chunk.
    #[arg(long, default_value_t = 256 << 10)]
    chunk_bytes: usize,
    /// How much of each payload ingest checks: decode (the default) or header.
    #[arg(long, value_enum, default_value = "decode")]
    payload_check: PayloadCheckArg,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    json: bool,
}

/// `--payload-check`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum PayloadCheckArg {
    /// Decode every frame.
    Decode,
    /// Check headers and the zstd frame's structure only.
    Header,
}

impl PayloadCheckArg {
    fn setting(self) -> PayloadCheck {
        match self {
            Self::Decode => PayloadCheck::Decode,
            Self::Header => PayloadCheck::Header,
        }
    }
}

/// One run against one server.
#[derive(Debug, Clone, serde::Serialize)]
struct LoadRun {
    agents: usize,
    frames: u64,
    seconds: f64,
    frames_per_second: f64,
    mb_per_second: f64,
    ack_p50_ms: f64,
    ack_p99_ms: f64,
}

/// Receives chunks and acknowledges every frame, storing nothing: the floor of the transport.
#[derive(Default)]
struct BareIngest {
    scans: AtomicI64,
}

#[tonic::async_trait]
impl Ingest for BareIngest {
    async fn open_scan(
        &self,
        _: Request<OpenScanRequest>,
    ) -> Result<Response<OpenScanResponse>, Status> {
        Ok(Response::new(OpenScanResponse {
            scan_id: self.scans.fetch_add(1, Ordering::Relaxed) + 1,
            created: true,
        }))
    }

    async fn upload_frames(
        &self,
        req: Request<Streaming<FrameChunk>>,
    ) -> Result<Response<UploadFramesResponse>, Status> {
        let mut stream = req.into_inner();
        let mut frames = Vec::new();
        while let Some(chunk) = stream.next().await {
            let chunk = chunk?;
            if chunk.last {
                frames.push(FrameResult {
                    frame_index: chunk.frame_index,
                    code: 0,
                    message: String::new(),
                    duplicate: false,
                });
            }
        }
        Ok(Response::new(UploadFramesResponse {
            stored: frames.len() as u32,
            refused: 0,
            frames,
        }))
    }

    async fn list_frames(
        &self,
        _: Request<ListFramesRequest>,
    ) -> Result<Response<ListFramesResponse>, Status> {
        Ok(Response::new(ListFramesResponse::default()))
    }

    async fn commit_scan(
        &self,
        _: Request<CommitScanRequest>,
    ) -> Result<Response<CommitScanResponse>, Status> {
        Err(Status::unimplemented("the bare server does not commit"))
    }

    async fn scan_status(
        &self,
        _: Request<ScanStatusRequest>,
    ) -> Result<Response<ScanStatusResponse>, Status> {
        Err(Status::unimplemented("the bare server keeps no scans"))
    }
}

fn authed<T>(token: Option<&str>, msg: T) -> Result<Request<T>, Status> {
    let mut r = Request::new(msg);
    if let Some(t) = token {
        let v = format!("Bearer {t}")
            .parse()
            .map_err(|_| Status::internal("token is not header text"))?;
        r.metadata_mut().insert("authorization", v);
    }
    Ok(r)
}

/// One agent: opens a scan, uploads `frames` frames in streams; returns the acknowledgement
/// latencies (last chunk of a stream sent to its response received).
async fn agent_load(
    url: String,
    token: Option<String>,
    key: String,
    sensor: SensorInfo,
    payloads: Arc<Vec<SpooledFrame>>,
    args: (u32, u32, usize),
) -> anyhow::Result<Vec<Duration>> {
    let (frames, per_stream, chunk_bytes) = args;
    let channel = tonic::transport::Endpoint::from_shared(url)
        .context("endpoint")?
        .tcp_nodelay(true)
        .initial_stream_window_size(Some(nirf_ingest::app::STREAM_WINDOW_BYTES))
        .initial_connection_window_size(Some(nirf_ingest::app::CONNECTION_WINDOW_BYTES))
        .connect()
        .await
        .context("connecting")?;
    let mut client = IngestClient::new(channel);
    let token = token.as_deref();
    let scan_id = client
        .open_scan(authed(
            token,
            OpenScanRequest {
                idempotency_key: key,
                sensor: Some(sensor),
            },
        )?)
        .await
        .context("OpenScan")?
        .into_inner()
        .scan_id;
    let mut acks = Vec::new();
    let mut start = 0;
    while start < frames {
        let end = (start + per_stream).min(frames);
        // Two chunks queued at most, so "sent" is close to "on the wire".
        let (tx, rx) = tokio::sync::mpsc::channel::<FrameChunk>(2);
        let p = payloads.clone();
        let producer = tokio::spawn(async move {
            for i in start..end {
                let mut f = p[i as usize % p.len()].clone();
                f.index = i;
                for c in chunks_of(scan_id, &f, chunk_bytes) {
                    if tx.send(c).await.is_err() {
                        break;
                    }
                }
            }
            Instant::now()
        });
        let resp = client
            .upload_frames(authed(
                token,
                tokio_stream::wrappers::ReceiverStream::new(rx),
            )?)
            .await
            .context("UploadFrames")?
            .into_inner();
        let answered = Instant::now();
        let last_sent = producer.await.context("producer")?;
        anyhow::ensure!(
            resp.stored == end - start && resp.refused == 0,
            "frames {start}..{end}: {} stored, {} refused: {:?}",
            resp.stored,
            resp.refused,
            resp.frames.iter().find(|r| r.code != 0)
        );
        acks.push(answered.saturating_duration_since(last_sent));
        start = end;
    }
    Ok(acks)
}

fn percentile_ms(sorted: &[Duration], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let i = ((sorted.len() as f64 - 1.0) * q).round() as usize;
    sorted[i.min(sorted.len() - 1)].as_secs_f64() * 1000.0
}

async fn run_load(
    args: &BenchIngestArgs,
    url: &str,
    tokens: Option<&[String]>,
    agents: usize,
    run: usize,
    sensor: &SensorInfo,
    payloads: &Arc<Vec<SpooledFrame>>,
) -> anyhow::Result<LoadRun> {
    let started = Instant::now();
    let tasks: Vec<_> = (0..agents)
        .map(|a| {
            tokio::spawn(agent_load(
                url.to_string(),
                tokens.map(|t| t[a].clone()),
                format!("bench-{run}-{a}"),
                sensor.clone(),
                payloads.clone(),
                (args.frames, args.frames_per_stream, args.chunk_bytes),
            ))
        })
        .collect();
    let mut acks = Vec::new();
    for t in tasks {
        acks.extend(t.await.context("agent task")??);
    }
    let seconds = started.elapsed().as_secs_f64();
    acks.sort();
    let frames = agents as u64 * u64::from(args.frames);
    let mean_payload =
        payloads.iter().map(|p| p.payload.len() as f64).sum::<f64>() / payloads.len() as f64;
    Ok(LoadRun {
        agents,
        frames,
        seconds,
        frames_per_second: frames as f64 / seconds,
        mb_per_second: frames as f64 * mean_payload / seconds / 1e6,
        ack_p50_ms: percentile_ms(&acks, 0.5),
        ack_p99_ms: percentile_ms(&acks, 0.99),
    })
}

/// The two steps every stored frame needs whatever the server does around them, timed alone
/// on one thread: its SHA-256, and its write into a local objects directory (a conditional
/// create, as ingest does it). With the bare stream's cost they bound the ratio.
#[derive(Debug, Clone, serde::Serialize)]
struct FrameFloor {
    sha256_mb_per_second: f64,
    object_put_mb_per_second: f64,
}

impl FrameFloor {
    /// The best ratio a server doing only these two steps beside the transport could reach
    /// when the run is CPU-bound on `cores` (clients, server and database share them): per
    /// byte, the bare run's cost plus the two steps spread over the cores.
    fn ratio_ceiling(&self, bare_mb_per_second: f64, cores: usize) -> f64 {
        let steps =
            (1.0 / self.sha256_mb_per_second + 1.0 / self.object_put_mb_per_second) / cores as f64;
        (1.0 / bare_mb_per_second) / (1.0 / bare_mb_per_second + steps)
    }
}

/// Times [`FrameFloor`]'s steps over `frames` payloads cycled from `payloads`.
async fn measure_floor(payloads: &[SpooledFrame], frames: usize) -> anyhow::Result<FrameFloor> {
    let bytes: usize = (0..frames)
        .map(|i| payloads[i % payloads.len()].payload.len())
        .sum();
    let started = Instant::now();
    let mut agree = 0;
    for i in 0..frames {
        let f = &payloads[i % payloads.len()];
        agree += usize::from(nirf_tof::checksum::payload_checksum(&f.payload) == f.sha256);
    }
    let sha_s = started.elapsed().as_secs_f64();
    anyhow::ensure!(agree == frames, "checksums disagree with the payloads'");
    let dir = tempfile::tempdir().context("creating the floor's objects directory")?;
    let objects = nirf_store::FrameObjects::open(&ObjectStoreConfig {
        url: dir.path().display().to_string(),
        ..ObjectStoreConfig::default()
    })?;
    // Ingest moves each payload into the store without a copy; so does this (clones of
    // `Bytes` share their buffer).
    let shared: Vec<bytes::Bytes> = payloads
        .iter()
        .map(|f| bytes::Bytes::from(f.payload.clone()))
        .collect();
    let started = Instant::now();
    for i in 0..frames {
        let key = nirf_store::FrameObjects::frame_key(1, 1, i as i64);
        objects
            .put_once(&key, shared[i % shared.len()].clone())
            .await?;
    }
    let put_s = started.elapsed().as_secs_f64();
    Ok(FrameFloor {
        sha256_mb_per_second: bytes as f64 / sha_s / 1e6,
        object_put_mb_per_second: bytes as f64 / put_s / 1e6,
    })
}

/// Runs the benchmark.
pub fn run(args: BenchIngestArgs) -> anyhow::Result<()> {
    tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("starting the async runtime")?
        .block_on(run_async(args))
}

async fn run_async(args: BenchIngestArgs) -> anyhow::Result<()> {
    anyhow::ensure!(
        args.agents.iter().all(|&a| a > 0),
        "--agents: each count must be at least 1"
    );
    anyhow::ensure!(
        args.frames > 0 && args.frames_per_stream > 0,
        "--frames and --frames-per-stream must be at least 1"
    );
    anyhow::ensure!(
        (1024..=1 << 20).contains(&args.chunk_bytes),
        "--chunk-bytes {}: expected 1024 to 1048576",
        args.chunk_bytes
    );
    // Eight distinct simulated frames, cycled.
    let sim = Simulator::new(SimulationConfig {
        frames: 8,
        seed: 4,
        ..SimulationConfig::default()
    });
    let spec = sim.written_sensor();
    let payloads: Vec<SpooledFrame> = (0..8)
        .map(|k| {
            let payload = nirf_tof::codec::encode(&sim.noisy_frame(k), 1).context("encoding")?;
            Ok(SpooledFrame {
                index: k as u32,
                time_s: k as f64 / 30.0,
                pose: None,
                sha256: nirf_tof::checksum::payload_checksum(&payload),
                payload,
            })
        })
        .collect::<anyhow::Result<_>>()?;
    let payloads = Arc::new(payloads);
    let sensor = nirf_edge_agent::upload::sensor_info(
        &nirf_edge_agent::source::SensorDescription::of_spec(&spec),
    );

    let scratch =
        crate::bench_database::ScratchDatabase::open(args.database_url.as_deref()).await?;
    let objects = tempfile::tempdir().context("creating the objects directory")?;
    let max_agents = args.agents.iter().copied().max().unwrap_or(1);
    let config = IngestConfig {
        listen: "127.0.0.1:0".into(),
        metrics_listen: String::new(),
        store: StoreConfig {
            max_connections: 16,
            ..StoreConfig::for_url(scratch.url.clone())
        },
        objects: ObjectStoreConfig {
            url: objects.path().display().to_string(),
            ..ObjectStoreConfig::default()
        },
        payload_check: args.payload_check.setting(),
        ..IngestConfig::default()
    };
    let store = SqlStore::connect(&config.store)
        .await
        .context("opening the store")?;
    let mut tokens = Vec::with_capacity(max_agents);
    {
        use nirf_store::{Principal, TenancyRepository, TokenSubject};
        let tenant = store.create_tenant("service:bench", "bench").await?;
        let admin = Principal::service(tenant.id, "bench");
        let site = store.create_site(&admin, "bench").await?;
        let room = store.create_room(&admin, site.id, "bench").await?;
        for a in 0..max_agents {
            let d = store
                .create_device(&admin, room.id, &format!("agent-{a}"))
                .await?;
            tokens.push(
                store
                    .issue_token(
                        &admin,
                        TokenSubject::Device(d.id),
                        &[],
                        Duration::from_secs(3600),
                    )
                    .await?
                    .token,
            );
        }
    }
    let app = nirf_ingest::build(config.clone()).await?;
    let ingest_url = format!("http://127.0.0.1:{}", app.port());
    let (stop_ingest, rx) = tokio::sync::oneshot::channel::<()>();
    let ingest = tokio::spawn(app.run_until(async {
        let _ = rx.await;
    }));

    let bare_listener = tokio::net::TcpListener::bind("127.0.0.1:0").await?;
    let bare_url = format!("http://{}", bare_listener.local_addr()?);
    let (stop_bare, rx) = tokio::sync::oneshot::channel::<()>();
    let bare = tokio::spawn(
        tonic::transport::Server::builder()
            .initial_stream_window_size(Some(nirf_ingest::app::STREAM_WINDOW_BYTES))
            .initial_connection_window_size(Some(nirf_ingest::app::CONNECTION_WINDOW_BYTES))
            .add_service(
                IngestServer::new(BareIngest::default())
                    .max_decoding_message_size(config.max_message_bytes),
            )
            .serve_with_incoming_shutdown(
                tonic::transport::server::TcpIncoming::from(bare_listener).with_nodelay(Some(true)),
                async {
                    let _ = rx.await;
                },
            ),
    );

    let mut rows = Vec::new();
    for (i, &n) in args.agents.iter().enumerate() {
        let bare_run = run_load(&args, &bare_url, None, n, i, &sensor, &payloads).await?;
        let ingest_run =
            run_load(&args, &ingest_url, Some(&tokens), n, i, &sensor, &payloads).await?;
        rows.push((ingest_run, bare_run));
    }
    let _ = stop_ingest.send(());
    let _ = stop_bare.send(());
    ingest.await.context("ingest task")??;
    bare.await.context("bare server task")??;
    store.close().await;
    let database = redact_url(&scratch.url);
    scratch.close().await?;
    let floor = measure_floor(&payloads, 240).await?;

    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let mean_kb =
        payloads.iter().map(|p| p.payload.len() as f64).sum::<f64>() / payloads.len() as f64 / 1e3;
    if args.json {
        println!(
            "{}",
            serde_json::json!({
                "database": database,
                "cores": cores,
                "frame_kb": mean_kb,
                "frames_per_stream": args.frames_per_stream,
                "payload_check": format!("{:?}", args.payload_check).to_lowercase(),
                "floor": floor,
                "runs": rows.iter().map(|(i, b)| serde_json::json!({
                    "ingest": i, "bare": b, "ratio": i.mb_per_second / b.mb_per_second,
                    "ratio_ceiling": floor.ratio_ceiling(b.mb_per_second, cores),
                })).collect::<Vec<_>>(),
            })
        );
    } else {
        println!(
            "ingest over loopback on {database}, {cores} cores: {} frames per agent of {mean_kb:.0} kB \
             (nirf-taps/1), {} frames per stream, {} kB chunks; objects in a local directory; \
             payload check {:?}",
            args.frames,
            args.frames_per_stream,
            args.chunk_bytes >> 10,
            args.payload_check
        );
        println!(
            "one thread, the steps every frame needs: SHA-256 {:.0} MB/s, objects-directory \
             write {:.0} MB/s; ceiling: the ratio a server doing only these beside the \
             transport would reach, CPU-bound on {cores} cores",
            floor.sha256_mb_per_second, floor.object_put_mb_per_second
        );
        println!(
            "{:>6} | {:>9} {:>8} {:>8} {:>8} | {:>9} {:>8} {:>8} | {:>5} {:>7}",
            "agents",
            "frames/s",
            "MB/s",
            "ack p50",
            "ack p99",
            "bare f/s",
            "MB/s",
            "ack p99",
            "ratio",
            "ceiling"
        );
        for (i, b) in &rows {
            println!(
                "{:>6} | {:>9.0} {:>8.1} {:>6.1}ms {:>6.1}ms | {:>9.0} {:>8.1} {:>6.1}ms | {:>5.2} {:>7.2}",
                i.agents,
                i.frames_per_second,
                i.mb_per_second,
                i.ack_p50_ms,
                i.ack_p99_ms,
                b.frames_per_second,
                b.mb_per_second,
                b.ack_p99_ms,
                i.mb_per_second / b.mb_per_second,
                floor.ratio_ceiling(b.mb_per_second, cores)
            );
        }
    }
    Ok(())
}
