//! The agent's settings, `[agent]` in the settings file and `NIRF__AGENT__*` in the
//! environment; flags override both.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

/// A device token. It is never printed: `Debug` shows only that one is set.
#[derive(Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(transparent)]
pub struct DeviceToken(String);

impl DeviceToken {
    /// Wraps a token.
    pub fn new(token: impl Into<String>) -> Self {
        Self(token.into())
    }

    /// The token, for the `authorization` header only.
    pub fn expose(&self) -> &str {
        &self.0
    }
}

impl std::fmt::Debug for DeviceToken {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.0.is_empty() {
            f.write_str("DeviceToken(unset)")
        } else {
            f.write_str("DeviceToken(***)")
        }
    }
}

/// How failed calls are retried: exponential backoff with jitter, up to a number of
/// consecutive failures (any progress resets the count).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RetryConfig {
    /// The first wait, milliseconds.
    pub initial_backoff_ms: u64,
    /// The longest wait, milliseconds.
    pub max_backoff_ms: u64,
    /// Consecutive failed attempts before the agent gives up (the spool keeps the scan).
    pub max_attempts: u32,
}

impl Default for RetryConfig {
    fn default() -> Self {
        Self {
            initial_backoff_ms: 250,
            max_backoff_ms: 30_000,
            max_attempts: 12,
        }
    }
}

/// `[agent]` settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AgentConfig {
    /// The ingest service, `http://HOST:PORT` or `https://HOST:PORT`.
    pub ingest_url: String,
    /// The device token.
    pub token: DeviceToken,
    /// PEM certificate of the authority that signed ingest's certificate (for `https`;
    /// without it the system's web roots are used).
    pub ca_cert_path: Option<PathBuf>,
    /// Where frames are kept until the scan is committed.
    pub spool_dir: PathBuf,
    /// Keep frame files after the commit.
    pub keep_spool: bool,
    /// Bytes of payload per upload chunk (1 KiB to 1 MiB).
    pub chunk_bytes: usize,
    /// Frames per upload stream; each stream ends with ingest's per-frame results.
    pub frames_per_stream: u32,
    /// zstd level of the frame codec (1 to 19).
    pub codec_level: i32,
    /// Connection timeout, milliseconds.
    pub connect_timeout_ms: u64,
    /// Retries.
    pub retry: RetryConfig,
}

impl Default for AgentConfig {
    fn default() -> Self {
        Self {
            ingest_url: "http://127.0.0.1:50051".into(),
            token: DeviceToken::default(),
            ca_cert_path: None,
            spool_dir: PathBuf::from("nirf-spool"),
            keep_spool: false,
            chunk_bytes: 256 << 10,
            frames_per_stream: 30,
            codec_level: 1,
            connect_timeout_ms: 5_000,
            retry: RetryConfig::default(),
        }
    }
}

impl AgentConfig {
    /// Checks the settings; errors name the setting, what it is and what was expected.
    pub fn validate(&self) -> Result<(), String> {
        if !(self.ingest_url.starts_with("http://") || self.ingest_url.starts_with("https://")) {
            return Err(format!(
                "agent.ingest_url is {:?}, expected http://HOST:PORT or https://HOST:PORT",
                self.ingest_url
            ));
        }
        let t = self.token.expose();
        if t.is_empty() {
            return Err("agent.token is not set (--token or NIRF__AGENT__TOKEN)".into());
        }
        if !t.bytes().all(|b| b.is_ascii_graphic()) {
            return Err("agent.token holds characters that are not printable ASCII".into());
        }
        if !(1024..=1 << 20).contains(&self.chunk_bytes) {
            return Err(format!(
                "agent.chunk_bytes is {}, expected 1024 to 1048576",
                self.chunk_bytes
            ));
        }
        if self.frames_per_stream == 0 {
            return Err("agent.frames_per_stream is 0, expected at least 1".into());
        }
        if !(1..=19).contains(&self.codec_level) {
            return Err(format!(
                "agent.codec_level is {}, expected 1 to 19",
                self.codec_level
            ));
        }
        let r = &self.retry;
        if r.initial_backoff_ms == 0 || r.max_backoff_ms < r.initial_backoff_ms {
            return Err(format!(
                "agent.retry: initial_backoff_ms {} and max_backoff_ms {}, expected 0 < initial <= max",
                r.initial_backoff_ms, r.max_backoff_ms
            ));
        }
        if r.max_attempts == 0 {
            return Err("agent.retry.max_attempts is 0, expected at least 1".into());
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tokens_never_print_and_bad_settings_are_named() {
        let c = AgentConfig {
            token: DeviceToken::new("nirf_abc_supersecret"),
            ..AgentConfig::default()
        };
        assert!(c.validate().is_ok());
        assert!(!format!("{c:?}").contains("supersecret"));
        let bad = |f: fn(&mut AgentConfig), needle: &str| {
            let mut c = c.clone();
            f(&mut c);
            let err = c.validate().expect_err(needle);
            assert!(err.contains(needle), "{err}");
        };
        bad(|c| c.ingest_url = "ftp://x".into(), "agent.ingest_url");
        bad(|c| c.token = DeviceToken::default(), "agent.token");
        bad(|c| c.chunk_bytes = 10, "agent.chunk_bytes is 10");
        bad(|c| c.frames_per_stream = 0, "frames_per_stream");
        bad(|c| c.codec_level = 30, "codec_level is 30");
        bad(|c| c.retry.max_backoff_ms = 1, "agent.retry");
    }
}
