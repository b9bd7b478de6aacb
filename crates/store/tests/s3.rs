//! Frames in S3: the object store against a real S3-compatible server, moto's, started here on
//! a free port with `python3 -m moto.server` (`NIRF_PYTHON` names another interpreter) and
//! stopped when the test ends. `scripts/test` installs it (`pip install 'moto[server]'`).

use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use bytes::Bytes;
use nirf_store::{FrameObjects, ObjectStoreConfig, PutOutcome, StoreError};
use tokio::io::{AsyncReadExt, AsyncWriteExt};

/// A moto server, killed on drop.
struct Moto {
    child: Child,
    port: u16,
}

impl Drop for Moto {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

async fn start_moto() -> Moto {
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .expect("free port")
        .port();
    let python = std::env::var("NIRF_PYTHON").unwrap_or_else(|_| "python3".into());
    let child = Command::new(&python)
        .args(["-m", "moto.server", "-H", "127.0.0.1", "-p", &port.to_string()])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap_or_else(|e| {
            panic!("cannot start {python} -m moto.server: {e}; install it with pip install 'moto[server]' (scripts/test does)")
        });
    let moto = Moto { child, port };
    let start = Instant::now();
    while tokio::net::TcpStream::connect(("127.0.0.1", port))
        .await
        .is_err()
    {
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "moto did not start on port {port}"
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    moto
}

/// Creates a bucket with a plain HTTP request (object_store does not manage buckets).
async fn create_bucket(port: u16, bucket: &str) {
    let mut s = tokio::net::TcpStream::connect(("127.0.0.1", port))
        .await
        .expect("connect");
    let req = format!(
        "PUT /{bucket} HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nContent-Length: 0\r\nConnection: close\r\n\r\n"
    );
    s.write_all(req.as_bytes()).await.expect("write");
    let mut resp = String::new();
    s.read_to_string(&mut resp).await.expect("read");
    assert!(resp.starts_with("HTTP/1.1 200"), "create bucket: {resp}");
}

fn s3_config(port: u16, url: &str) -> ObjectStoreConfig {
    ObjectStoreConfig {
        url: url.into(),
        s3_endpoint: Some(format!("http://127.0.0.1:{port}")),
        s3_region: Some("eu-west-1".into()),
        s3_path_style: true,
        s3_allow_http: true,
        s3_access_key_id: Some("nirf-test".into()),
        s3_secret_access_key: Some("nirf-test-secret".into()),
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn frames_are_stored_once_in_s3_and_read_back() {
    let moto = start_moto().await;
    create_bucket(moto.port, "nirf-frames").await;
    let store =
        FrameObjects::open(&s3_config(moto.port, "s3://nirf-frames/site-a")).expect("open s3");
    let key = FrameObjects::frame_key(4, 17, 3);
    let payload = Bytes::from((0..150_000u32).map(|i| (i % 251) as u8).collect::<Vec<_>>());
    assert_eq!(
        store.put_once(&key, payload.clone()).await.expect("put"),
        PutOutcome::Created
    );
    assert_eq!(
        store.put_once(&key, payload.clone()).await.expect("again"),
        PutOutcome::AlreadyPresent
    );
    let err = store
        .put_once(&key, Bytes::from_static(b"other"))
        .await
        .expect_err("conflict");
    assert!(matches!(err, StoreError::Conflict(_)), "{err}");
    assert_eq!(
        store.get(&key).await.expect("get"),
        payload,
        "bytes survive the round trip"
    );
    assert!(store.exists(&key).await.expect("exists"));
    // Uploads racing for one key: the conditional create lets exactly one of them in.
    let raced = FrameObjects::frame_key(4, 17, 4);
    let racers: Vec<_> = (0..4u8)
        .map(|k| {
            let (store, raced) = (store.clone(), raced.clone());
            tokio::spawn(async move {
                let bytes = Bytes::from(vec![k; 2048]);
                (bytes.clone(), store.put_once(&raced, bytes).await)
            })
        })
        .collect();
    let mut created = Vec::new();
    for r in racers {
        match r.await.expect("task") {
            (bytes, Ok(PutOutcome::Created)) => created.push(bytes),
            (_, Err(StoreError::Conflict(_))) => {}
            (_, other) => panic!("racing put: {other:?}"),
        }
    }
    assert_eq!(created.len(), 1, "one racer creates the object");
    assert_eq!(store.get(&raced).await.expect("get raced"), created[0]);
    // The prefix is part of the key in the bucket: a store without it does not see the frame.
    let bare = FrameObjects::open(&s3_config(moto.port, "s3://nirf-frames")).expect("open bare");
    assert!(!bare.exists(&key).await.expect("exists"));
    assert!(
        bare.exists(&format!("site-a/{key}"))
            .await
            .expect("exists with prefix")
    );
    store.delete(&key).await.expect("delete");
    assert!(matches!(
        store.get(&key).await,
        Err(StoreError::NotFound { .. })
    ));

    // A missing bucket is an error that names the key.
    let missing = FrameObjects::open(&s3_config(moto.port, "s3://no-such-bucket")).expect("open");
    let err = missing
        .put_once(&key, payload)
        .await
        .expect_err("no bucket");
    assert!(err.to_string().contains(&key), "{err}");
}
