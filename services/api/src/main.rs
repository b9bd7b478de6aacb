//! `nirf-api`: the query API as its own process.

use anyhow::Context;
use clap::Parser;
use nirf_api::ApiConfig;
use nirf_settings::FlagValue;
use nirf_telemetry::{LogFormat, init_logs};

/// Serve the query API over HTTP/JSON. Settings come from the defaults, then `--config` (a
/// TOML file with `[api]` and `[store]` sections), then `NIRF__API__*` and `NIRF__STORE__*`
/// variables, then these flags.
#[derive(Debug, Parser)]
#[command(name = "nirf-api", version, about)]
struct Args {
    /// A TOML settings file.
    #[arg(long)]
    config: Option<std::path::PathBuf>,
    /// Address to listen on (`api.listen`, default 0.0.0.0:8080).
    #[arg(long)]
    listen: Option<String>,
    /// The database, `postgres://...` or `sqlite://...` (`store.database_url`).
    #[arg(long)]
    database_url: Option<String>,
    /// Log as JSON lines.
    #[arg(long)]
    log_json: bool,
}

#[tokio::main]
async fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    init_logs(LogFormat::json_if(args.log_json));
    let mut flags = Vec::new();
    if let Some(v) = &args.listen {
        flags.push(FlagValue::new("--listen", "listen", v.clone()));
    }
    if let Some(v) = &args.database_url {
        flags.push(FlagValue::new(
            "--database-url",
            "store.database_url",
            v.clone(),
        ));
    }
    let config = ApiConfig::load(args.config.as_deref(), std::env::vars(), &flags)
        .context("loading the api settings")?;
    let app = nirf_api::build(config).await?;
    tracing::info!(port = app.port(), "serving");
    app.run_until(nirf_telemetry::shutdown_signal()).await
}
