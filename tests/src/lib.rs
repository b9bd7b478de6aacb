//! Tests that span crates and processes: the bundle and the wire contract as other tools use them.
//!
//! Layout:
//! - `tests/python_reader.rs`: a Python script (numpy, Pillow) reads simulated bundles and
//!   checks their phase outputs against what Rust wrote;
//! - `python/check_bundle.py`: that script;
//! - `tests/python_ingest.rs`: a Python gRPC client (grpcio-tools, stubs generated from
//!   `proto/` at run time) uploads a scan to the real ingest service;
//! - `python/ingest_client.py`: that client;
//! - this library: helpers the tests share.

use std::path::{Path, PathBuf};
use std::process::Command;

/// The folder of this crate (where `python/` lives).
pub fn crate_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The Python interpreter to use: `$NIRF_PYTHON`, else `python3`.
pub fn python() -> String {
    std::env::var("NIRF_PYTHON").unwrap_or_else(|_| "python3".into())
}

/// Runs a Python script from `python/` with arguments; returns (success, stdout, stderr).
///
/// # Panics
/// When Python cannot be started or lacks numpy and Pillow: the tests need them
/// (`.ci/run` installs them).
pub fn run_python(script: &str, args: &[&Path]) -> (bool, String, String) {
    let probe = Command::new(python())
        .args(["-c", "import numpy, PIL"])
        .output();
    match probe {
        Ok(o) if o.status.success() => {}
        Ok(o) => panic!(
            "{} lacks numpy or Pillow (pip install numpy pillow): {}",
            python(),
            String::from_utf8_lossy(&o.stderr)
        ),
        Err(e) => panic!("cannot start {}: {e}", python()),
    }
    let out = Command::new(python())
        .arg(crate_dir().join("python").join(script))
        .args(args)
        .output()
        .unwrap_or_else(|e| panic!("running {script}: {e}"));
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}
