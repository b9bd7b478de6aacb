//! The query API's settings.

use nirf_store::StoreConfig;
use serde::{Deserialize, Serialize};

/// `[api]` settings, with the store it reads.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ApiConfig {
    /// Address to listen on; port 0 picks a free one.
    pub listen: String,
    /// The most rows one list call returns.
    pub max_page: i64,
    /// The database.
    pub store: StoreConfig,
}

impl Default for ApiConfig {
    fn default() -> Self {
        ApiConfig {
            listen: "0.0.0.0:8080".into(),
            max_page: 1000,
            store: StoreConfig::default(),
        }
    }
}

impl ApiConfig {
    /// Loads the settings in layers: the defaults, then `file` (TOML; `[api]` and `[store]` are
    /// read, other components' sections are left alone), then the `NIRF__` variables among
    /// `env`, then `flags`. Not yet validated.
    pub fn load(
        file: Option<&std::path::Path>,
        env: impl IntoIterator<Item = (String, String)>,
        flags: &[nirf_settings::FlagValue],
    ) -> Result<Self, nirf_settings::SettingsError> {
        nirf_settings::Layers::new(&[("api", ""), ("store", "store")]).load(file, env, flags)
    }

    /// Checks the settings.
    pub fn validate(&self) -> anyhow::Result<()> {
        anyhow::ensure!(
            (1..=100_000).contains(&self.max_page),
            "api.max_page is {}, expected 1 to 100000",
            self.max_page
        );
        Ok(())
    }
}
