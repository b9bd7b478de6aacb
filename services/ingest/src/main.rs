//! `nirf-ingest`: the ingest service as its own process.

use anyhow::Context;
use clap::Parser;
use nirf_ingest::IngestConfig;
use nirf_settings::FlagValue;
use nirf_telemetry::{LogFormat, init_logs};

/// Serve `nirf.v1.Ingest` on gRPC. Settings come from the defaults, then `--config` (a TOML
/// file with `[ingest]`, `[store]` and `[objects]` sections), then `NIRF__INGEST__*`,
/// `NIRF__STORE__*` and `NIRF__OBJECTS__*` variables, then these flags.
#[derive(Debug, Parser)]
#[command(name = "nirf-ingest", version, about)]
struct Args {
    /// A TOML settings file.
    #[arg(long)]
    config: Option<std::path::PathBuf>,
    /// Address to listen on (`ingest.listen`, default 0.0.0.0:50051).
    #[arg(long)]
    listen: Option<String>,
    /// Address of the plain-HTTP `/metrics` endpoint, empty for none (`ingest.metrics_listen`).
    #[arg(long)]
    metrics_listen: Option<String>,
    /// PEM certificate chain: serve TLS (with --tls-key).
    #[arg(long)]
    tls_cert: Option<std::path::PathBuf>,
    /// PEM private key for --tls-cert.
    #[arg(long)]
    tls_key: Option<std::path::PathBuf>,
    /// The database, `postgres://...` or `sqlite://...` (`store.database_url`).
    #[arg(long)]
    database_url: Option<String>,
    /// Where frames go: a directory, `s3://bucket/prefix`, `memory://` (`objects.url`).
    #[arg(long)]
    objects_url: Option<String>,
    /// Log as JSON lines.
    #[arg(long)]
    log_json: bool,
}

fn flags(args: &Args) -> Vec<FlagValue> {
    let mut f = Vec::new();
    let mut put = |flag: &str, path: &str, v: Option<String>| {
        if let Some(v) = v {
            f.push(FlagValue::new(flag, path, v));
        }
    };
    put("--listen", "listen", args.listen.clone());
    put(
        "--metrics-listen",
        "metrics_listen",
        args.metrics_listen.clone(),
    );
    let path = |p: &Option<std::path::PathBuf>| p.as_ref().map(|p| p.display().to_string());
    put("--tls-cert", "tls_cert_path", path(&args.tls_cert));
    put("--tls-key", "tls_key_path", path(&args.tls_key));
    put(
        "--database-url",
        "store.database_url",
        args.database_url.clone(),
    );
    put("--objects-url", "objects.url", args.objects_url.clone());
    f
}

#[tokio::main]
async fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    init_logs(LogFormat::json_if(args.log_json));
    let config = IngestConfig::load(args.config.as_deref(), std::env::vars(), &flags(&args))
        .context("loading the ingest settings")?;
    let app = nirf_ingest::build(config).await?;
    tracing::info!(port = app.port(), "serving");
    app.run_until(nirf_telemetry::shutdown_signal())
        .await
        .context("ingest stopped")
}
