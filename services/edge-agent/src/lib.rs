//! The edge agent: a thin client beside a ToF sensor in a room. It captures a scan (from the
//! simulator, a bundle, or a Nimbus 3D's websocket stream), compresses each frame with
//! `nirf-taps/1`, writes it to a local spool before anything else, and uploads from the spool
//! to ingest over gRPC, with retries, exponential backoff and resume from what ingest already
//! holds, then commits the scan. It links neither burn nor sqlx, and builds for aarch64.
//!
//! # Layout
//! - [`source`]: `sim:PRESET`, `bundle:DIR`, `nimbus:HOST[:PORT]`;
//! - [`spool`]: the on-disk spool (`nirf-spool/1`);
//! - [`upload`]: the ingest connection, chunking, which failures are retried;
//! - [`backoff`]: exponential backoff with seeded jitter;
//! - [`agent`]: [`Agent`]: capture and upload together, spooled scans first;
//! - [`config`]: [`AgentConfig`], `[agent]` / `NIRF__AGENT__*`;
//! - [`error`]: the agent's errors, [`AgentError`];
//! - [`memory`]: peak resident memory;
//! - [`cli`]: the command line shared by `nirf-agent` and `nirf agent`.

pub mod agent;
pub mod backoff;
pub mod cli;
pub mod config;
pub mod error;
pub mod memory;
pub mod source;
pub mod spool;
pub mod upload;

pub use agent::{Agent, Progress, ScanReport};
pub use config::{AgentConfig, DeviceToken, RetryConfig};
pub use error::AgentError;
