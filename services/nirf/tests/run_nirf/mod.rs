//! Running the `nirf` binary from the command-line tests.

use std::process::{Command, Output};

/// Runs `nirf` with `args`, logs at warn.
pub fn nirf(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_nirf"))
        .args(args)
        .env("RUST_LOG", "warn")
        .output()
        .expect("nirf runs")
}

/// Its stdout then stderr, as text.
pub fn text(o: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}
