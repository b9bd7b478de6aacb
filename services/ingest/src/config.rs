//! The ingest service's settings.

use nirf_store::{ObjectStoreConfig, StoreConfig};
use serde::{Deserialize, Serialize};

/// How much of each frame's payload ingest checks (its size, index, SHA-256 and codec name
/// are always checked).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PayloadCheck {
    /// Decode the whole frame: corrupt data is refused at upload (about 1.7 ms of CPU for
    /// a 340 kB frame).
    Decode,
    /// Check the codec's header and the zstd frame's header and block structure (shape,
    /// declared sizes, decompression bombs) without decompressing; corrupt data inside a
    /// block that the device itself checksummed is found when the train stage decodes it.
    Header,
}

/// `[ingest]` settings, with the store and object store it writes to.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct IngestConfig {
    /// Address to listen on; port 0 picks a free one.
    pub listen: String,
    /// PEM certificate chain for TLS; with `tls_key_path`, the service speaks only TLS.
    pub tls_cert_path: Option<std::path::PathBuf>,
    /// PEM private key for TLS.
    pub tls_key_path: Option<std::path::PathBuf>,
    /// Address of the plain-HTTP `/metrics` endpoint; empty for none.
    pub metrics_listen: String,
    /// Largest gRPC message accepted, bytes (a chunk and its fields).
    pub max_message_bytes: usize,
    /// Largest frame payload, bytes.
    pub max_frame_bytes: u64,
    /// Frame indices must be below this.
    pub max_frames: u32,
    /// Upload streams one device may have open at once.
    pub streams_per_device: usize,
    /// How much of each frame's payload is checked before it is stored.
    pub payload_check: PayloadCheck,
    /// The database.
    pub store: StoreConfig,
    /// Where frame payloads go.
    pub objects: ObjectStoreConfig,
}

impl Default for IngestConfig {
    fn default() -> Self {
        IngestConfig {
            listen: "0.0.0.0:50051".into(),
            metrics_listen: "0.0.0.0:9464".into(),
            tls_cert_path: None,
            tls_key_path: None,
            max_message_bytes: 2 << 20,
            max_frame_bytes: 8 << 20,
            max_frames: 100_000,
            streams_per_device: 4,
            payload_check: PayloadCheck::Decode,
            store: StoreConfig::default(),
            objects: ObjectStoreConfig::default(),
        }
    }
}

impl IngestConfig {
    /// Loads the settings in layers: the defaults, then `file` (TOML; `[ingest]`, `[store]`
    /// and `[objects]` are read, other components' sections are left alone), then the
    /// `NIRF__` variables among `env`, then `flags`. Not yet validated.
    pub fn load(
        file: Option<&std::path::Path>,
        env: impl IntoIterator<Item = (String, String)>,
        flags: &[nirf_settings::FlagValue],
    ) -> Result<Self, nirf_settings::SettingsError> {
        nirf_settings::Layers::new(&[("ingest", ""), ("store", "store"), ("objects", "objects")])
            .load(file, env, flags)
    }

    /// Checks the settings.
    pub fn validate(&self) -> anyhow::Result<()> {
        anyhow::ensure!(
            self.max_message_bytes >= 64 << 10,
            "ingest.max_message_bytes is {}, expected at least 65536",
            self.max_message_bytes
        );
        anyhow::ensure!(self.max_frame_bytes > 0, "ingest.max_frame_bytes is 0");
        anyhow::ensure!(self.max_frames > 0, "ingest.max_frames is 0");
        anyhow::ensure!(
            self.streams_per_device > 0,
            "ingest.streams_per_device is 0"
        );
        anyhow::ensure!(
            self.tls_cert_path.is_some() == self.tls_key_path.is_some(),
            "ingest.tls_cert_path and ingest.tls_key_path go together: give both or neither"
        );
        self.store.validate()?;
        Ok(())
    }
}
