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
