//! The service as a runnable thing: `build(config)` binds the port and opens the store;
//! `run_until(shutdown)` serves until the future resolves.

use std::future::Future;
use std::sync::Arc;

use anyhow::Context;
use nirf_rpc::v1::ingest_server::IngestServer;
use nirf_store::{FrameObjects, SqlStore};
use tokio::net::TcpListener;

use crate::config::IngestConfig;
use crate::metrics::IngestMetrics;
use crate::service::IngestService;

/// HTTP/2 flow-control window of one upload stream: a frame (300 to 800 kB) moves without
/// waiting on window updates (the default is 64 KiB).
pub const STREAM_WINDOW_BYTES: u32 = 1 << 20;

/// HTTP/2 flow-control window of one connection.
pub const CONNECTION_WINDOW_BYTES: u32 = 4 << 20;

/// A built ingest service, bound and ready to serve.
pub struct App {
    listener: TcpListener,
    service: IngestService,
    max_message_bytes: usize,
    metrics: Arc<IngestMetrics>,
    metrics_listener: Option<TcpListener>,
    port: u16,
    metrics_port: Option<u16>,
    tls: Option<tonic::transport::Identity>,
}

/// Validates the config, opens (and migrates) the store and the object store, binds the port.
pub async fn build(config: IngestConfig) -> anyhow::Result<App> {
    config.validate().context("invalid ingest config")?;
    let store = SqlStore::connect(&config.store)
        .await
        .context("opening the store")?;
    let objects = FrameObjects::open(&config.objects).context("opening the object store")?;
    let listener = TcpListener::bind(&config.listen)
        .await
        .with_context(|| format!("binding {}", config.listen))?;
    let port = listener
        .local_addr()
        .context("reading the bound address")?
        .port();
    let metrics_listener = if config.metrics_listen.is_empty() {
        None
    } else {
        Some(
            TcpListener::bind(&config.metrics_listen)
                .await
                .with_context(|| format!("binding the metrics port {}", config.metrics_listen))?,
        )
    };
    let metrics_port = metrics_listener
        .as_ref()
        .and_then(|l| l.local_addr().ok())
        .map(|a| a.port());
    let tls = match (&config.tls_cert_path, &config.tls_key_path) {
        (Some(cert), Some(key)) => {
            let read = |p: &std::path::Path, what: &str| {
                std::fs::read(p).with_context(|| format!("reading the TLS {what} {}", p.display()))
            };
            Some(tonic::transport::Identity::from_pem(
                read(cert, "certificate")?,
                read(key, "key")?,
            ))
        }
        _ => None,
    };
    let metrics = Arc::new(IngestMetrics::default());
    tracing::info!(port, objects = objects.describe(), "ingest bound");
    Ok(App {
        listener,
        max_message_bytes: config.max_message_bytes,
        service: IngestService::new(store, objects, config, metrics.clone()),
        metrics,
        metrics_listener,
        port,
        metrics_port,
        tls,
    })
}

impl App {
    /// The port it listens on.
    pub fn port(&self) -> u16 {
        self.port
    }

    /// The port of `/metrics`, when it is served.
    pub fn metrics_port(&self) -> Option<u16> {
        self.metrics_port
    }

    /// Its counters.
    pub fn metrics(&self) -> Arc<IngestMetrics> {
        self.metrics.clone()
    }

    /// Serves `nirf.v1.Ingest`, gRPC health and reflection until `shutdown` resolves.
    pub async fn run_until(self, shutdown: impl Future<Output = ()> + Send) -> anyhow::Result<()> {
        let (health, health_service) = tonic_health::server::health_reporter();
        health.set_serving::<IngestServer<IngestService>>().await;
        let reflection = tonic_reflection::server::Builder::configure()
            .register_encoded_file_descriptor_set(nirf_rpc::FILE_DESCRIPTOR_SET)
            .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
            .build_v1()
            .context("building the reflection service")?;
        let metrics_task = self
            .metrics_listener
            .map(|l| tokio::spawn(crate::metrics_http::serve(l, self.metrics.clone())));
        let ingest =
            IngestServer::new(self.service).max_decoding_message_size(self.max_message_bytes);
        let mut server = tonic::transport::Server::builder()
            .initial_stream_window_size(Some(STREAM_WINDOW_BYTES))
            .initial_connection_window_size(Some(CONNECTION_WINDOW_BYTES));
        if let Some(identity) = self.tls {
            server = server
                .tls_config(tonic::transport::ServerTlsConfig::new().identity(identity))
                .context("configuring TLS (is the certificate and key PEM?)")?;
        }
        let served = server
            .add_service(health_service)
            .add_service(reflection)
            .add_service(ingest)
            .serve_with_incoming_shutdown(
                // Small writes (acknowledgements) go out at once, not after a delayed ACK.
                tonic::transport::server::TcpIncoming::from(self.listener).with_nodelay(Some(true)),
                shutdown,
            )
            .await
            .context("serving gRPC");
        if let Some(task) = metrics_task {
            task.abort();
        }
        served
    }
}
