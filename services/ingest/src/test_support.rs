//! The real ingest service for tests of this and other crates (feature `test-support`): on
//! port 0, over a fresh PostgreSQL database, with frames in a temporary directory.

use std::sync::Arc;

use nirf_store::test_support::TestDatabase;
use nirf_store::{ObjectStoreConfig, SqlStore, StoreConfig};

use crate::config::IngestConfig;
use crate::metrics::IngestMetrics;

/// A running ingest service and what it writes to.
pub struct TestIngest {
    /// Its database.
    pub db: TestDatabase,
    /// A store handle on that database, for checks.
    pub store: SqlStore,
    /// The directory its object store writes to.
    pub objects_dir: tempfile::TempDir,
    /// The settings it runs with.
    pub config: IngestConfig,
    /// Its gRPC port.
    pub port: u16,
    /// Its `/metrics` port.
    pub metrics_port: Option<u16>,
    /// Its counters.
    pub metrics: Arc<IngestMetrics>,
    shutdown: Option<tokio::sync::oneshot::Sender<()>>,
    server: Option<tokio::task::JoinHandle<anyhow::Result<()>>>,
}

impl TestIngest {
    /// Starts ingest on `127.0.0.1:0` over a fresh database `name`; `adjust` may change the
    /// settings first (TLS, limits).
    pub async fn start(name: &str, adjust: impl FnOnce(&mut IngestConfig)) -> anyhow::Result<Self> {
        let db = TestDatabase::create(name).await?;
        let objects_dir = tempfile::tempdir()?;
        let mut config = IngestConfig {
            listen: "127.0.0.1:0".into(),
            metrics_listen: "127.0.0.1:0".into(),
            store: StoreConfig::for_url(db.url.clone()),
            objects: ObjectStoreConfig {
                url: objects_dir.path().display().to_string(),
                ..ObjectStoreConfig::default()
            },
            ..IngestConfig::default()
        };
        adjust(&mut config);
        let store = SqlStore::connect(&config.store).await?;
        let mut me = Self {
            db,
            store,
            objects_dir,
            config,
            port: 0,
            metrics_port: None,
            metrics: Arc::new(IngestMetrics::default()),
            shutdown: None,
            server: None,
        };
        me.serve().await?;
        Ok(me)
    }

    async fn serve(&mut self) -> anyhow::Result<()> {
        let app = crate::build(self.config.clone()).await?;
        self.port = app.port();
        self.metrics_port = app.metrics_port();
        self.metrics = app.metrics();
        let (tx, rx) = tokio::sync::oneshot::channel::<()>();
        self.shutdown = Some(tx);
        self.server = Some(tokio::spawn(app.run_until(async {
            let _ = rx.await;
        })));
        Ok(())
    }

    /// `http://127.0.0.1:<port>`.
    pub fn url(&self) -> String {
        format!("http://127.0.0.1:{}", self.port)
    }

    /// Stops serving (the database and objects stay), as an outage would.
    pub async fn pause(&mut self) -> anyhow::Result<()> {
        if let Some(tx) = self.shutdown.take() {
            let _ = tx.send(());
        }
        if let Some(server) = self.server.take() {
            server.await??;
        }
        Ok(())
    }

    /// Serves again after [`pause`](Self::pause), on the same port.
    pub async fn resume(&mut self) -> anyhow::Result<()> {
        self.config.listen = format!("127.0.0.1:{}", self.port);
        self.config.metrics_listen = "127.0.0.1:0".into();
        self.serve().await
    }

    /// Stops the service and drops its database.
    pub async fn stop(mut self) -> anyhow::Result<()> {
        self.pause().await?;
        self.store.close().await;
        self.db.drop_database().await?;
        Ok(())
    }
}
