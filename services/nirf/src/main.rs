//! `nirf`, the one command line of the NIRF service.
//!
//! Layout:
//! - `simulate`: `nirf simulate`, simulated scans with truth;
//! - `inspect`: `nirf inspect`, a bundle's summary and previews;
//! - `train`: `nirf train` and `nirf render`, the field;
//! - `serve`: `nirf serve`, ingest and workers in one process;
//! - `demo`: `nirf demo`, the whole service in one process on the embedded store;
//! - `nirf worker`: a queue worker (`nirf_worker::cli`, also the `nirf-worker` binary);
//! - `detect`: `nirf detect`, NIRF's detector or the combined-filter baseline;
//! - `eval`: `nirf eval`, the evaluation suite and its table;
//! - `mesh`: `nirf mesh`, the field's density as glTF;
//! - `migrate`: `nirf migrate`, the store's schema;
//! - `provision`: `nirf provision-device`, a device and its token;
//! - `nirf agent`: the edge agent (`nirf_edge_agent::cli`, also the `nirf-agent` binary);
//! - `bench`, `bench_codec`, `bench_queue`, `bench_detect`, `bench_ingest`: `nirf bench ...`,
//!   benchmarks that print numbers; `bench_database`: the database they run on;
//! - `progress`: progress bars for long work;
//! - `prompt`: the screen prompt flags of `nirf train` and `nirf detect`.
//!
//! Logs are structured (`nirf_telemetry`).

mod bench;
mod bench_codec;
mod bench_database;
mod bench_detect;
mod bench_ingest;
mod bench_queue;
mod bench_train;
mod demo;
mod detect;
mod eval;
mod inspect;
mod mesh;
mod migrate;
mod progress;
mod prompt;
mod provision;
mod serve;
mod simulate;
mod train;

use clap::{Parser, Subcommand};

/// Find spy cameras hidden behind screens with a Time-of-Flight sensor.
#[derive(Debug, Parser)]
#[command(name = "nirf", version, about)]
struct Cli {
    /// Log as JSON lines instead of text (logs go to stderr).
    #[arg(long, global = true)]
    log_json: bool,
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Simulate a scan of a screen, with hidden cameras and known truth.
    Simulate(simulate::SimulateArgs),
    /// Summarise a capture bundle and write PNG previews of a frame.
    Inspect(inspect::InspectArgs),
    /// Train a field on a bundle and write a checkpoint.
    Train(train::TrainArgs),
    /// Find hidden cameras in a scan.
    Detect(detect::DetectArgs),
    /// Run the evaluation suite and write its table.
    Eval(eval::EvalArgs),
    /// Render a frame's pose from a trained field.
    Render(train::RenderArgs),
    /// Write the iso-surface of a trained field's density as binary glTF.
    Mesh(mesh::MeshArgs),
    /// Create or update the store's schema (PostgreSQL or SQLite).
    Migrate(migrate::MigrateArgs),
    /// Register a device (and its tenant, site and room) and issue it a token.
    ProvisionDevice(provision::ProvisionArgs),
    /// Capture a scan and upload it to ingest (spooled, retried, resumed).
    Agent(nirf_edge_agent::cli::AgentArgs),
    /// The whole service in one process on SQLite and a local directory: simulate a scan,
    /// upload it through ingest, train, detect and mesh it in a worker, read the result.
    Demo(demo::DemoArgs),
    /// Serve ingest and queue workers in one process, on one store.
    Serve(serve::ServeArgs),
    /// Run a queue worker: claim scans' jobs and run their stages.
    Worker(nirf_worker::cli::WorkerArgs),
    /// Benchmarks that print their numbers.
    #[command(subcommand)]
    Bench(bench::BenchCommand),
}

/// mimalloc, for the tensors training and rendering allocate ([`nirf_allocator`]).
#[global_allocator]
static ALLOCATOR: nirf_allocator::Allocator = nirf_allocator::Allocator;

fn main() -> anyhow::Result<()> {
    nirf_allocator::configure();
    let cli = Cli::parse();
    nirf_telemetry::init_logs(nirf_telemetry::LogFormat::json_if(cli.log_json));
    match cli.command {
        Command::Simulate(args) => simulate::run(args),
        Command::Inspect(args) => inspect::run(args),
        Command::Train(args) => train::run_train(args),
        Command::Detect(args) => detect::run(args),
        Command::Eval(args) => eval::run(args),
        Command::Render(args) => train::run_render(args),
        Command::Mesh(args) => mesh::run(args),
        Command::Migrate(args) => migrate::run(args),
        Command::ProvisionDevice(args) => provision::run(args),
        Command::Agent(args) => agent(args),
        Command::Demo(args) => demo::run(args),
        Command::Serve(args) => serve::run(args),
        Command::Worker(args) => on_runtime(nirf_worker::cli::run(args)),
        Command::Bench(cmd) => bench::run(cmd),
    }
}

/// Runs `future` on a multi-threaded runtime.
fn on_runtime<T>(
    future: impl std::future::Future<Output = anyhow::Result<T>>,
) -> anyhow::Result<T> {
    tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .map_err(|e| anyhow::anyhow!("starting the async runtime: {e}"))?
        .block_on(future)
}

/// `nirf agent`: the edge agent on its own runtime.
fn agent(args: nirf_edge_agent::cli::AgentArgs) -> anyhow::Result<()> {
    on_runtime(nirf_edge_agent::cli::run(args)).map(|_| ())
}
