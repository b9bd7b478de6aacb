//! `nirf-agent`: the edge agent as its own small binary (no burn, no sqlx).

use clap::Parser;
use nirf_telemetry::{LogFormat, init_logs};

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
    init_logs(LogFormat::json_if(cli.log_json));
    nirf_edge_agent::cli::run(cli.args).await.map(|_| ())
}
