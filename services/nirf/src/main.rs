//! `nirf`, the one command line of the NIRF service.
//!
//! Layout:
//! - `simulate`: `nirf simulate`, simulated scans with truth;
//! - `inspect`: `nirf inspect`, a bundle's summary and previews;
//! - `bench`: `nirf bench ...`, benchmarks that print numbers;
//! - `logging`: structured logs on stderr.

mod bench;
mod inspect;
mod logging;
mod simulate;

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
        Command::Bench(cmd) => bench::run(cmd),
    }
}
