//! `nirf-agent`: the edge agent as its own small binary (no burn, no sqlx).

use clap::Parser;

/// Capture a scan beside the sensor and upload it to ingest.
#[derive(Debug, Parser)]
#[command(name = "nirf-agent", version, about)]
struct Cli {
    /// Log as JSON lines (logs go to stderr).
    #[arg(long)]
    log_json: bool,
    #[command(flatten)]
    args: nirf_edge_agent::cli::AgentArgs,
}

#[tokio::main]
async fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    let logs = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr);
    if cli.log_json {
        logs.json().init();
    } else {
        logs.init();
    }
    nirf_edge_agent::cli::run(cli.args).await.map(|_| ())
}
