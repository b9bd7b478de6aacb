//! `nirf-worker`: a queue worker as its own process.

use clap::Parser;
use nirf_telemetry::{LogFormat, init_logs};
use nirf_worker::cli::WorkerArgs;

/// A NIRF queue worker.
#[derive(Debug, Parser)]
#[command(name = "nirf-worker", version, about)]
struct Cli {
    #[command(flatten)]
    worker: WorkerArgs,
    /// Log as JSON lines.
    #[arg(long)]
    log_json: bool,
}

#[tokio::main]
async fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    init_logs(LogFormat::json_if(cli.log_json));
    nirf_worker::cli::run(cli.worker).await
}
