//! Structured logs and the shutdown signal for NIRF's binaries (`nirf`, `nirf-ingest`,
//! `nirf-worker`, `nirf-api`, `nirf-agent`): tracing events on stderr, filtered by `RUST_LOG`
//! (default `info`), as compact text or as JSON lines for a log collector. Spans carry the
//! scan and job ids, so every line names what it is about.
//!
//! Layout:
//! - [`init_logs`]: installs the process's subscriber.
//! - [`shutdown_signal`]: resolves on Ctrl-C or SIGTERM (what Kubernetes and Docker send),
//!   so that every service stops the same graceful way.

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

/// Resolves when the process is asked to stop: Ctrl-C (SIGINT) or, on Unix, SIGTERM, which
/// is what Kubernetes and Docker send before they kill a container. Logs which one came.
/// If a handler cannot be installed, that signal is not waited for (the other still is).
pub async fn shutdown_signal() {
    let interrupt = async {
        if tokio::signal::ctrl_c().await.is_err() {
            std::future::pending::<()>().await;
        }
    };
    #[cfg(unix)]
    let terminate = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let terminate = std::future::pending::<()>();
    tokio::select! {
        () = interrupt => tracing::info!(signal = "SIGINT", "shutdown requested"),
        () = terminate => tracing::info!(signal = "SIGTERM", "shutdown requested"),
    }
}
