//! `nirf-ingest`: the ingest service as its own process.

use anyhow::Context;
use clap::Parser;
use nirf_ingest::IngestConfig;

/// Serve `nirf.v1.Ingest` on gRPC.
#[derive(Debug, Parser)]
#[command(name = "nirf-ingest", version, about)]
struct Args {
    /// Address to listen on.
    #[arg(long, env = "NIRF__INGEST__LISTEN", default_value = "0.0.0.0:50051")]
    listen: String,
    /// Address of the plain-HTTP `/metrics` endpoint (empty for none).
    #[arg(
        long,
        env = "NIRF__INGEST__METRICS_LISTEN",
        default_value = "0.0.0.0:9464"
    )]
    metrics_listen: String,
    /// PEM certificate chain: serve TLS (with --tls-key).
    #[arg(long, env = "NIRF__INGEST__TLS_CERT_PATH")]
    tls_cert: Option<std::path::PathBuf>,
    /// PEM private key for --tls-cert.
    #[arg(long, env = "NIRF__INGEST__TLS_KEY_PATH")]
    tls_key: Option<std::path::PathBuf>,
    /// The database (`postgres://...` or `sqlite://...`).
    #[arg(
        long,
        env = "NIRF__STORE__DATABASE_URL",
        default_value = "sqlite://nirf-data/nirf.db"
    )]
    database_url: String,
    /// Where frames go (a directory, `s3://bucket/prefix`, `memory://`).
    #[arg(long, env = "NIRF__OBJECTS__URL", default_value = "nirf-data/objects")]
    objects_url: String,
}

#[tokio::main]
async fn main() -> anyhow::Result<()> {
    tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        .init();
    let args = Args::parse();
    let mut config = IngestConfig {
        listen: args.listen,
        ..IngestConfig::default()
    };
    config.store.database_url = args.database_url;
    config.objects.url = args.objects_url;
    let app = nirf_ingest::build(config).await?;
    tracing::info!(port = app.port(), "serving");
    app.run_until(async {
        let _ = tokio::signal::ctrl_c().await;
    })
    .await
    .context("ingest stopped")
}
