//! The ingest service: edge agents authenticate with a device token, open scans, stream frames
//! in chunks (each frame checked for size, shape, index, checksum and codec, stored once in the
//! object store and then as a row) and commit scans, which queues their first job stage.
//!
//! # Layout
//! - [`app`]: [`build`] and [`App`] (`port()`, `run_until(shutdown)`).
//! - [`service`]: the `nirf.v1.Ingest` implementation.
//! - [`config`]: the settings, [`IngestConfig`].
//! - [`status`]: the one mapping of errors to gRPC statuses.
//! - [`metrics`]: counters in Prometheus' text format.
//! - [`metrics_http`]: `GET /metrics` on its own port.
//! - `test_support` (feature `test-support`): the real service on port 0 for tests.

pub mod app;
pub mod config;
pub mod metrics;
pub mod metrics_http;
pub mod service;
pub mod status;
#[cfg(feature = "test-support")]
pub mod test_support;

pub use app::{App, build};
pub use config::IngestConfig;
