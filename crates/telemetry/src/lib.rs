//! Structured logs for NIRF's binaries (`nirf`, `nirf-ingest`, `nirf-agent`): tracing events
//! on stderr, filtered by `RUST_LOG` (default `info`), as compact text or as JSON lines for a
//! log collector. Spans carry the scan and job ids, so every line names what it is about.
//!
//! Layout:
//! - [`init_logs`]: installs the process's subscriber.

use tracing_subscriber::EnvFilter;

/// How log lines are written.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LogFormat {
    /// One compact text line per event, for a terminal.
    Text,
    /// One JSON object per line, for a log collector.
    Json,
}

impl LogFormat {
    /// JSON when `json`, else text.
    pub fn json_if(json: bool) -> Self {
        if json { Self::Json } else { Self::Text }
    }
}

/// Installs the global subscriber: events at `RUST_LOG`'s levels (default `info`) to stderr
/// in `format`. Does nothing when one is installed already (a test harness's, say).
pub fn init_logs(format: LogFormat) {
    let filter = EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info"));
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_target(false);
    // `try_init` fails only when a subscriber is already installed, which is then kept.
    let _ = match format {
        LogFormat::Json => builder.json().try_init(),
        LogFormat::Text => builder.compact().try_init(),
    };
}
