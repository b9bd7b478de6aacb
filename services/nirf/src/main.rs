//! `nirf`, the one command line of the NIRF service.
//!
//! Layout:
//! - `simulate`: `nirf simulate`, simulated scans with truth;
//! - `inspect`: `nirf inspect`, a bundle's summary and previews;
//! - `train`: `nirf train` and `nirf render`, the field;
//! - `detect`: `nirf detect`, NIRF's detector or the combined-filter baseline;
//! - `eval`: `nirf eval`, the evaluation suite and its table;
//! - `mesh`: `nirf mesh`, the field's density as glTF;
//! - `migrate`: `nirf migrate`, the store's schema;
//! - `bench`, `bench_codec`, `bench_queue`, `bench_detect`: `nirf bench ...`, benchmarks that print numbers;
//! - `logging`: structured logs on stderr;
//! - `progress`: progress bars for long work.

mod bench;
mod bench_codec;
mod bench_detect;
mod bench_queue;
mod detect;
mod eval;
mod inspect;
mod logging;
mod mesh;
mod migrate;
mod progress;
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
    /// Benchmarks that print their numbers.
    #[command(subcommand)]
    Bench(bench::BenchCommand),
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    logging::init(cli.log_json);
    match cli.command {
        Command::Simulate(args) => simulate::run(args),
        Command::Inspect(args) => inspect::run(args),
        Command::Train(args) => train::run_train(args),
        Command::Detect(args) => detect::run(args),
        Command::Eval(args) => eval::run(args),
        Command::Render(args) => train::run_render(args),
        Command::Mesh(args) => mesh::run(args),
        Command::Migrate(args) => migrate::run(args),
        Command::Bench(cmd) => bench::run(cmd),
    }
}
