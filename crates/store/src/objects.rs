//! Frame payloads in an object store: a local directory by default, S3 (or any S3-compatible
//! server) at scale, memory in tests.
//!
//! Keys are `tenants/{tenant}/scans/{scan}/frames/{index:06}.frame`. Writes are idempotent:
//! storing the same bytes under a key twice is one object; other bytes under a taken key are a
//! conflict, and the stored object is left as it was.

use std::sync::Arc;

use bytes::Bytes;
use object_store::aws::AmazonS3Builder;
use object_store::local::LocalFileSystem;
use object_store::memory::InMemory;
use object_store::path::Path;
use object_store::{ObjectStore, ObjectStoreExt, PutMode, PutPayload};
use serde::{Deserialize, Serialize};

use crate::error::{StoreError, StoreResult};
use crate::model::payload_checksum;

/// Object store settings (`[objects]`, `NIRF__OBJECTS__*`).
#[derive(Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ObjectStoreConfig {
    /// `file:///abs/dir`, a plain directory path, `memory://`, or `s3://bucket[/prefix]`.
    pub url: String,
    /// S3 endpoint for S3-compatible servers (for example `http://127.0.0.1:9000`); AWS when unset.
    pub s3_endpoint: Option<String>,
    /// S3 region; `AWS_REGION` or `us-east-1` when unset.
    pub s3_region: Option<String>,
    /// Path-style requests (`endpoint/bucket/key`), which most S3-compatible servers need.
    pub s3_path_style: bool,
    /// Allow plain HTTP to the endpoint (local servers only).
    pub s3_allow_http: bool,
    /// S3 access key id; `AWS_ACCESS_KEY_ID` when unset.
    pub s3_access_key_id: Option<String>,
    /// S3 secret key; `AWS_SECRET_ACCESS_KEY` when unset. Never logged or printed.
    pub s3_secret_access_key: Option<String>,
}

impl std::fmt::Debug for ObjectStoreConfig {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ObjectStoreConfig")
            .field("url", &self.url)
            .field("s3_endpoint", &self.s3_endpoint)
            .field("s3_region", &self.s3_region)
            .field("s3_path_style", &self.s3_path_style)
            .field("s3_allow_http", &self.s3_allow_http)
            .field("s3_access_key_id", &self.s3_access_key_id)
            .field(
                "s3_secret_access_key",
                &self.s3_secret_access_key.as_ref().map(|_| "<redacted>"),
            )
            .finish()
    }
}

impl Default for ObjectStoreConfig {
    fn default() -> Self {
        ObjectStoreConfig {
            url: "nirf-data/objects".into(),
            s3_endpoint: None,
            s3_region: None,
            s3_path_style: true,
            s3_allow_http: false,
            s3_access_key_id: None,
            s3_secret_access_key: None,
        }
    }
}

/// What a put did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PutOutcome {
    /// A new object.
    Created,
    /// The same bytes were already stored.
    AlreadyPresent,
}

/// The frame store.
#[derive(Debug, Clone)]
pub struct FrameObjects {
    store: Arc<dyn ObjectStore>,
    prefix: Path,
    description: String,
}

impl FrameObjects {
    /// Opens the store a config names. S3 credentials come from the environment
    /// (`AWS_ACCESS_KEY_ID`, `AWS_SECRET_ACCESS_KEY`, `AWS_SESSION_TOKEN`) and are never logged.
    pub fn open(config: &ObjectStoreConfig) -> StoreResult<FrameObjects> {
        let bad = |message: String| StoreError::Config {
            what: "objects.url",
            message,
        };
        let url = config.url.trim();
        if url == "memory://" || url == "memory:" {
            return Ok(FrameObjects::in_memory());
        }
        if let Some(rest) = url.strip_prefix("s3://") {
            let (bucket, prefix) = rest.split_once('/').unwrap_or((rest, ""));
            if bucket.is_empty() {
                return Err(bad(format!(
                    "{url:?}: no bucket, expected s3://bucket[/prefix]"
                )));
            }
            // TLS through rustls needs a process-wide crypto provider. ring is the one linked (it
            // builds without cmake, unlike aws-lc); it lacks post-quantum key exchange.
            #[allow(deprecated)]
            let _ = rustls::crypto::ring::default_provider().install_default();
            let mut builder = AmazonS3Builder::from_env()
                .with_bucket_name(bucket)
                .with_virtual_hosted_style_request(!config.s3_path_style)
                .with_allow_http(config.s3_allow_http);
            let region = config
                .s3_region
                .clone()
                .or_else(|| std::env::var("AWS_REGION").ok())
                .unwrap_or_else(|| "us-east-1".into());
            builder = builder.with_region(region);
            if let Some(key) = &config.s3_access_key_id {
                builder = builder.with_access_key_id(key);
            }
            if let Some(secret) = &config.s3_secret_access_key {
                builder = builder.with_secret_access_key(secret);
            }
            if let Some(endpoint) = &config.s3_endpoint {
                builder = builder.with_endpoint(endpoint);
            }
            let store = builder
                .build()
                .map_err(|e| bad(format!("cannot open {url:?}: {e}")))?;
            return Ok(FrameObjects {
                store: Arc::new(store),
                prefix: Path::from(prefix),
                description: url.to_string(),
            });
        }
        let dir = url.strip_prefix("file://").unwrap_or(url);
        if dir.is_empty() || dir.contains("://") {
            return Err(bad(format!(
                "{url:?}: expected a directory, file:///dir, memory:// or s3://bucket[/prefix]"
            )));
        }
        std::fs::create_dir_all(dir).map_err(|e| bad(format!("cannot create {dir}: {e}")))?;
        let store = LocalFileSystem::new_with_prefix(dir)
            .map_err(|e| bad(format!("cannot open {dir}: {e}")))?;
        Ok(FrameObjects {
            store: Arc::new(store),
            prefix: Path::default(),
            description: format!("file://{dir}"),
        })
    }

    /// An empty in-memory store.
    pub fn in_memory() -> FrameObjects {
        FrameObjects {
            store: Arc::new(InMemory::new()),
            prefix: Path::default(),
            description: "memory://".into(),
        }
    }

    /// Where the store is, for logs (no credentials).
    pub fn describe(&self) -> &str {
        &self.description
    }

    /// The key of a frame.
    pub fn frame_key(tenant_id: i64, scan_id: i64, frame_index: i64) -> String {
        format!("tenants/{tenant_id}/scans/{scan_id}/frames/{frame_index:06}.frame")
    }

    /// The key of an artefact a stage derives from a scan (the trained field's files, the
    /// train stage's report): `tenants/{t}/scans/{s}/artefacts/{name}`.
    pub fn artefact_key(tenant_id: i64, scan_id: i64, name: &str) -> String {
        format!("tenants/{tenant_id}/scans/{scan_id}/artefacts/{name}")
    }

    fn path(&self, key: &str) -> Path {
        let mut path = self.prefix.clone();
        for part in key.split('/') {
            path = path.join(part);
        }
        path
    }

    fn object_err(key: &str) -> impl Fn(object_store::Error) -> StoreError + '_ {
        move |source| StoreError::Object {
            key: key.to_string(),
            source,
        }
    }

    /// Stores bytes under `key` once: the same bytes again are [`PutOutcome::AlreadyPresent`],
    /// other bytes are a conflict and leave the stored object untouched.
    ///
    /// The write is a conditional create (a hard link on a directory, `If-None-Match: *` on
    /// S3), so of two uploads racing for one key exactly one creates it and the other is
    /// compared against it. A store without conditional writes (an S3-compatible server with
    /// them switched off) is read first and then written, which leaves that race open.
    pub async fn put_once(&self, key: &str, bytes: Bytes) -> StoreResult<PutOutcome> {
        let path = self.path(key);
        // `Bytes` clones share the buffer: nothing is copied.
        match self
            .store
            .put_opts(
                &path,
                PutPayload::from(bytes.clone()),
                PutMode::Create.into(),
            )
            .await
        {
            Ok(_) => Ok(PutOutcome::Created),
            Err(object_store::Error::AlreadyExists { .. }) => {
                self.compare_stored(key, &bytes).await
            }
            Err(object_store::Error::NotImplemented { .. }) => {
                match self.compare_stored(key, &bytes).await {
                    Err(StoreError::NotFound { .. }) => {
                        self.store
                            .put(&path, PutPayload::from(bytes))
                            .await
                            .map_err(Self::object_err(key))?;
                        Ok(PutOutcome::Created)
                    }
                    other => other,
                }
            }
            Err(e) => Err(Self::object_err(key)(e)),
        }
    }

    /// [`PutOutcome::AlreadyPresent`] when the object under `key` holds `bytes`, a conflict
    /// naming both checksums when it holds others, not found when there is none.
    async fn compare_stored(&self, key: &str, bytes: &Bytes) -> StoreResult<PutOutcome> {
        let stored = self.get(key).await?;
        if stored == *bytes {
            return Ok(PutOutcome::AlreadyPresent);
        }
        Err(StoreError::Conflict(format!(
            "object {key} is already stored with other bytes (checksum {}, this one {})",
            payload_checksum(&stored),
            payload_checksum(bytes)
        )))
    }

    /// Stores bytes under `key`, replacing what was there: for artefacts a stage derives
    /// again when it is retried (frames, which devices upload, go through [`Self::put_once`]).
    pub async fn put(&self, key: &str, bytes: Bytes) -> StoreResult<()> {
        self.store
            .put(&self.path(key), PutPayload::from(bytes))
            .await
            .map_err(Self::object_err(key))?;
        Ok(())
    }

    /// Reads an object.
    pub async fn get(&self, key: &str) -> StoreResult<Bytes> {
        match self.store.get(&self.path(key)).await {
            Ok(got) => got.bytes().await.map_err(Self::object_err(key)),
            Err(object_store::Error::NotFound { .. }) => Err(StoreError::NotFound {
                kind: "object",
                id: key.to_string(),
            }),
            Err(e) => Err(Self::object_err(key)(e)),
        }
    }

    /// Whether an object exists.
    pub async fn exists(&self, key: &str) -> StoreResult<bool> {
        match self.store.head(&self.path(key)).await {
            Ok(_) => Ok(true),
            Err(object_store::Error::NotFound { .. }) => Ok(false),
            Err(e) => Err(Self::object_err(key)(e)),
        }
    }

    /// Deletes an object (absent is fine).
    pub async fn delete(&self, key: &str) -> StoreResult<()> {
        match self.store.delete(&self.path(key)).await {
            Ok(()) | Err(object_store::Error::NotFound { .. }) => Ok(()),
            Err(e) => Err(Self::object_err(key)(e)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn memory_and_directory_stores_put_once() {
        let dir = tempfile::tempdir().expect("tempdir");
        let local = FrameObjects::open(&ObjectStoreConfig {
            url: dir.path().join("objects").display().to_string(),
            ..ObjectStoreConfig::default()
        })
        .expect("open dir");
        for store in [FrameObjects::in_memory(), local] {
            let key = FrameObjects::frame_key(1, 2, 3);
            assert_eq!(key, "tenants/1/scans/2/frames/000003.frame");
            let a = Bytes::from_static(b"frame bytes");
            assert_eq!(
                store.put_once(&key, a.clone()).await.expect("put"),
                PutOutcome::Created
            );
            assert_eq!(
                store.put_once(&key, a.clone()).await.expect("put"),
                PutOutcome::AlreadyPresent
            );
            let err = store
                .put_once(&key, Bytes::from_static(b"other"))
                .await
                .expect_err("conflict");
            assert!(
                err.to_string().contains("already stored with other bytes"),
                "{err}"
            );
            assert_eq!(
                store.get(&key).await.expect("get"),
                a,
                "{}",
                store.describe()
            );
            assert!(matches!(
                store.get("tenants/1/none").await,
                Err(StoreError::NotFound { .. })
            ));
        }
        assert!(
            dir.path()
                .join("objects/tenants/1/scans/2/frames/000003.frame")
                .exists()
        );
    }

    /// Two uploads of one frame racing (a device's retry while its first stream is still being
    /// stored): exactly one creates the object, and it keeps the winner's bytes. A read and
    /// then a write let several "create" it, the last one's bytes winning over a row that
    /// names the first one's checksum.
    #[tokio::test(flavor = "multi_thread", worker_threads = 4)]
    async fn of_uploads_racing_for_one_key_exactly_one_creates_it() {
        let dir = tempfile::tempdir().expect("tempdir");
        let local = FrameObjects::open(&ObjectStoreConfig {
            url: dir.path().display().to_string(),
            ..ObjectStoreConfig::default()
        })
        .expect("open dir");
        for store in [FrameObjects::in_memory(), local] {
            for round in 0..20 {
                let key = FrameObjects::frame_key(1, 7, round);
                let racers: Vec<_> = (0..8u8)
                    .map(|k| {
                        let store = store.clone();
                        let key = key.clone();
                        let bytes = Bytes::from(vec![k; 4096]);
                        tokio::spawn(
                            async move { (bytes.clone(), store.put_once(&key, bytes).await) },
                        )
                    })
                    .collect();
                let mut created = Vec::new();
                for r in racers {
                    let (bytes, outcome) = r.await.expect("task");
                    match outcome {
                        Ok(PutOutcome::Created) => created.push(bytes),
                        Err(StoreError::Conflict(m)) => {
                            assert!(m.contains("other bytes"), "{m}");
                        }
                        other => panic!("{}: unexpected {other:?}", store.describe()),
                    }
                }
                assert_eq!(
                    created.len(),
                    1,
                    "{} round {round}: creators",
                    store.describe()
                );
                assert_eq!(store.get(&key).await.expect("get"), created[0]);
            }
        }
    }

    #[tokio::test]
    async fn artefacts_are_replaced_where_frames_are_not() {
        let store = FrameObjects::in_memory();
        let key = FrameObjects::artefact_key(4, 9, "field.bpk");
        assert_eq!(key, "tenants/4/scans/9/artefacts/field.bpk");
        store
            .put(&key, Bytes::from_static(b"first fit"))
            .await
            .expect("put");
        store
            .put(&key, Bytes::from_static(b"second fit"))
            .await
            .expect("replace");
        assert_eq!(store.get(&key).await.expect("get"), &b"second fit"[..]);
    }

    #[test]
    fn debug_output_hides_the_secret_key() {
        let config = ObjectStoreConfig {
            s3_secret_access_key: Some("wJalrXUtnFEMI".into()),
            ..ObjectStoreConfig::default()
        };
        assert!(!format!("{config:?}").contains("wJalrXUtnFEMI"));
    }

    #[test]
    fn bad_urls_are_named() {
        for url in ["s3://", "ftp://host/x", ""] {
            let err = FrameObjects::open(&ObjectStoreConfig {
                url: url.into(),
                ..ObjectStoreConfig::default()
            })
            .expect_err(url);
            assert!(err.to_string().contains("objects.url"), "{err}");
        }
    }
}
