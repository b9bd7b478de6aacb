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

/// mimalloc, for the tensors training and rendering allocate ([`nirf_allocator`]).
#[global_allocator]
static ALLOCATOR: nirf_allocator::Allocator = nirf_allocator::Allocator;

#[tokio::main]
async fn main() -> anyhow::Result<()> {
    nirf_allocator::configure();
    let cli = Cli::parse();
    init_logs(LogFormat::json_if(cli.log_json));
    nirf_worker::cli::run(cli.worker).await
}
