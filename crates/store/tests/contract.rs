//! The repository contract: the same tests on SQLite (a temporary file) and on the real
//! PostgreSQL at `NIRF_TEST_POSTGRES_URL` (default `postgres://postgres@127.0.0.1:5432/postgres`),
//! each test in a fresh database of its own.

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use nirf_store::audit::GENESIS_HASH;
use nirf_store::mesh::decompress_mesh;
use nirf_store::model::{
    FrameInsert, FrameRecord, MeshKind, NewScan, ScanState, payload_checksum, scan_digest,
};
use nirf_store::queue::StageOutput;
use nirf_store::sql::migrate;
use nirf_store::test_support::{TestDatabase, provision_device};
use nirf_store::{
    AuditLog, Enqueued, FailOutcome, JobQueue, JobState, NewJob, Principal, QueueConfig,
    ScanRepository, Scope, SqlStore, Stage, StoreConfig, StoreError, TenancyRepository,
    TokenSubject,
};
use sqlx::Row;

/// A store on a fresh database, removed again by [`TestDb::finish`].
struct TestDb {
    store: SqlStore,
    pg: Option<TestDatabase>,
    _dir: Option<tempfile::TempDir>,
}

fn config(url: String, queue: QueueConfig) -> StoreConfig {
    StoreConfig {
        queue,
        max_mesh_bytes: 64 << 10,
        ..StoreConfig::for_url(url)
    }
}

impl TestDb {
    async fn sqlite(queue: QueueConfig) -> TestDb {
        let dir = tempfile::tempdir().expect("tempdir");
        let url = format!("sqlite://{}", dir.path().join("nirf.db").display());
        let store = SqlStore::connect(&config(url, queue))
            .await
            .expect("open sqlite store");
        TestDb {
            store,
            pg: None,
            _dir: Some(dir),
        }
    }

    async fn postgres(name: &str, queue: QueueConfig) -> TestDb {
        let db = TestDatabase::create(name)
            .await
            .expect("create test database");
        let store = SqlStore::connect(&config(db.url.clone(), queue))
            .await
            .expect("open postgres store");
        TestDb {
            store,
            pg: Some(db),
            _dir: None,
        }
    }

    async fn finish(self) {
        self.store.close().await;
        if let Some(db) = self.pg {
            db.drop_database().await.expect("drop test database");
        }
    }
}

/// A tenant with one site, room, device and operator, and principals from real tokens.
struct Fixture {
    admin: Principal,
    device: Principal,
    operator: Principal,
    device_token: String,
}

async fn fixture(store: &SqlStore, tenant: &str) -> Fixture {
    let d = provision_device(store, tenant).await.expect("provision");
    let operator = store
        .create_operator(&d.admin, "ana")
        .await
        .expect("operator");
    let ot = store
        .issue_token(
            &d.admin,
            TokenSubject::Operator(operator.id),
            &[],
            Duration::from_secs(3600),
        )
        .await
        .expect("operator token");
    Fixture {
        device: store.authenticate(&d.token).await.expect("device auth"),
        operator: store.authenticate(&ot.token).await.expect("operator auth"),
        device_token: d.token,
        admin: d.admin,
    }
}

fn frame(scan_id: i64, index: i64, payload: &[u8]) -> FrameRecord {
    FrameRecord {
        scan_id,
        frame_index: index,
        time_s: index as f64 / 30.0,
        pose: Some(serde_json::json!({ "t": [0.0, 0.0, index as f64 * 0.01] })),
        object_key: format!("k/{index}"),
        size_bytes: payload.len() as i64,
        checksum: payload_checksum(payload),
        codec: "nirf-taps/1".into(),
    }
}

fn sensor() -> serde_json::Value {
    serde_json::json!({ "model": "nimbus3d", "width": 352, "height": 286 })
}

/// Opens a scan, stores `n` frames and commits it; returns the scan id and the train job.
async fn committed_scan(store: &SqlStore, f: &Fixture, key: &str, n: i64) -> (i64, i64) {
    let (scan, _) = store
        .open_scan(
            &f.device,
            &NewScan {
                idempotency_key: key.into(),
                sensor: sensor(),
            },
        )
        .await
        .expect("open");
    let mut sums = Vec::new();
    for i in 0..n {
        let payload = format!("{key}-{i}").into_bytes();
        store
            .record_frame(&f.device, &frame(scan.id, i, &payload))
            .await
            .expect("frame");
        sums.push(payload_checksum(&payload));
    }
    let job = store
        .commit_scan(
            &f.device,
            scan.id,
            n,
            &scan_digest(sums.iter().map(String::as_str)),
        )
        .await
        .expect("commit");
    (scan.id, job.id())
}

async fn migrations_run_once_and_refuse_edited_history(store: &SqlStore) {
    let dialect = store.dialect();
    let rows = sqlx::query("SELECT version FROM nirf_migrations ORDER BY version")
        .fetch_all(store.pool())
        .await
        .expect("read migrations");
    let versions: Vec<i64> = rows
        .iter()
        .map(|r| r.try_get("version").expect("version"))
        .collect();
    let known: Vec<i64> = migrate::migrations(dialect)
        .iter()
        .map(|m| m.version)
        .collect();
    assert_eq!(versions, known);
    let again = migrate::run(store.pool(), dialect).await.expect("rerun");
    assert!(
        again.applied.is_empty(),
        "second run applied {:?}",
        again.applied
    );
    sqlx::query("UPDATE nirf_migrations SET checksum = 'edited' WHERE version = 1")
        .execute(store.pool())
        .await
        .expect("edit");
    let err = migrate::run(store.pool(), dialect)
        .await
        .expect_err("edited history");
    assert!(err.to_string().contains("different SQL"), "{err}");
    sqlx::query("INSERT INTO nirf_migrations (version, name, checksum, applied_ms) VALUES (999, 'future', 'x', 0)")
        .execute(store.pool())
        .await
        .expect("insert future");
    sqlx::query("DELETE FROM nirf_migrations WHERE version = 1")
        .execute(store.pool())
        .await
        .expect("delete");
    let err = migrate::run(store.pool(), dialect)
        .await
        .expect_err("newer database");
    assert!(err.to_string().contains("run a newer nirf"), "{err}");
}

async fn tokens_authenticate_and_bad_ones_are_refused(store: &SqlStore) {
    let f = fixture(store, "acme").await;
    assert!(f.device.scopes.contains(&Scope::ScansWrite));
    assert!(!f.device.scopes.contains(&Scope::ResultsRead));
    assert_eq!(f.device.actor().split(':').next(), Some("device"));

    // A right lookup with a wrong secret, a malformed token, an unknown one.
    let (head, _) = f.device_token.rsplit_once('_').expect("token shape");
    let forged = format!("{head}_{}", "0".repeat(64));
    for bad in [
        forged.as_str(),
        "nirf_garbage",
        &format!("nirf_{}_{}", "a".repeat(12), "b".repeat(64)),
    ] {
        let err = store.authenticate(bad).await.expect_err("bad token");
        assert!(matches!(err, StoreError::Unauthenticated(_)), "{err}");
        assert!(
            !err.to_string().contains(&f.device_token[18..]),
            "error leaks the secret"
        );
    }

    // Stored as salted hashes: the secret appears nowhere in the table.
    let rows = sqlx::query("SELECT lookup, salt, secret_hash FROM tokens")
        .fetch_all(store.pool())
        .await
        .expect("tokens");
    let secret = f.device_token.rsplit('_').next().expect("secret");
    for row in &rows {
        let hash: Vec<u8> = row.try_get("secret_hash").expect("hash");
        assert_eq!(hash.len(), 32);
        assert_ne!(hex::encode(&hash), secret);
    }

    // Revoked and expired tokens.
    let Principal { subject, .. } = &f.device;
    let nirf_store::Subject::Device {
        device_id,
        token_id,
        ..
    } = subject
    else {
        panic!("device")
    };
    store
        .revoke_token(&f.admin, *token_id)
        .await
        .expect("revoke");
    let err = store
        .authenticate(&f.device_token)
        .await
        .expect_err("revoked");
    assert!(err.to_string().contains("revoked"), "{err}");
    let short = store
        .issue_token(
            &f.admin,
            TokenSubject::Device(*device_id),
            &[],
            Duration::from_millis(1),
        )
        .await
        .expect("short token");
    tokio::time::sleep(Duration::from_millis(20)).await;
    let err = store.authenticate(&short.token).await.expect_err("expired");
    assert!(err.to_string().contains("expired"), "{err}");

    // Only admins manage the tenant.
    let err = store
        .create_site(&f.operator, "annex")
        .await
        .expect_err("operator");
    assert!(matches!(err, StoreError::Forbidden(_)), "{err}");
}

async fn tenants_see_only_their_own_rows(store: &SqlStore) {
    let a = fixture(store, "tenant-a").await;
    let b = fixture(store, "tenant-b").await;
    let (scan_b, job_b) = committed_scan(store, &b, "b-1", 2).await;
    let (scan_a, _) = committed_scan(store, &a, "a-1", 2).await;

    let not_found = |r: Result<_, StoreError>| matches!(r, Err(StoreError::NotFound { .. }));
    assert!(not_found(store.scan(&a.operator, scan_b).await.map(|_| ())));
    assert!(not_found(
        store.frames(&a.operator, scan_b).await.map(|_| ())
    ));
    assert!(not_found(store.job(&a.operator, job_b).await.map(|_| ())));
    assert!(not_found(
        store.result(&a.operator, scan_b).await.map(|_| ())
    ));
    assert!(not_found(
        store
            .record_frame(&a.device, &frame(scan_b, 5, b"x"))
            .await
            .map(|_| ())
    ));
    assert!(not_found(
        store
            .commit_scan(&a.device, scan_b, 2, "d")
            .await
            .map(|_| ())
    ));
    assert!(not_found(
        store
            .enqueue(&a.operator, &NewJob::for_scan(Stage::Detect, scan_b))
            .await
            .map(|_| ())
    ));
    let listed = store.list_scans(&a.operator, 100).await.expect("list");
    assert_eq!(
        listed.iter().map(|s| s.id).collect::<Vec<_>>(),
        vec![scan_a]
    );
    // B's rows are unchanged by A's attempts.
    assert_eq!(
        store
            .frames(&b.operator, scan_b)
            .await
            .expect("frames")
            .len(),
        2
    );
    // A device cannot read results, and an operator cannot upload.
    assert!(matches!(
        store.result(&a.device, scan_a).await,
        Err(StoreError::Forbidden(_))
    ));
    assert!(matches!(
        store
            .record_frame(&a.operator, &frame(scan_a, 9, b"y"))
            .await,
        Err(StoreError::Forbidden(_))
    ));
}

async fn scans_open_once_take_frames_once_and_commit_checked(store: &SqlStore) {
    let f = fixture(store, "acme").await;
    let new = NewScan {
        idempotency_key: "sweep-1".into(),
        sensor: sensor(),
    };
    let (scan, created) = store.open_scan(&f.device, &new).await.expect("open");
    assert!(created);
    let (again, created) = store.open_scan(&f.device, &new).await.expect("reopen");
    assert!(!created);
    assert_eq!(again.id, scan.id);
    let other = NewScan {
        idempotency_key: "sweep-1".into(),
        sensor: serde_json::json!({ "model": "x" }),
    };
    assert!(matches!(
        store.open_scan(&f.device, &other).await,
        Err(StoreError::Conflict(_))
    ));
    assert!(matches!(
        store
            .open_scan(
                &f.device,
                &NewScan {
                    idempotency_key: "bad key".into(),
                    sensor: sensor()
                }
            )
            .await,
        Err(StoreError::Invalid {
            field: "idempotency_key",
            ..
        })
    ));

    let payloads: Vec<Vec<u8>> = (0..4).map(|i| vec![i as u8; 100 + i]).collect();
    for (i, p) in payloads.iter().enumerate() {
        if i == 2 {
            continue;
        }
        assert_eq!(
            store
                .record_frame(&f.device, &frame(scan.id, i as i64, p))
                .await
                .expect("frame"),
            FrameInsert::Inserted
        );
    }
    assert_eq!(
        store
            .record_frame(&f.device, &frame(scan.id, 1, &payloads[1]))
            .await
            .expect("dup"),
        FrameInsert::Duplicate
    );
    let err = store
        .record_frame(&f.device, &frame(scan.id, 1, b"other"))
        .await
        .expect_err("conflict");
    assert!(err.to_string().contains("frame 1 of scan"), "{err}");
    assert!(matches!(
        store
            .record_frame(&f.device, &frame(scan.id, -1, b"z"))
            .await,
        Err(StoreError::Invalid {
            field: "frame_index",
            ..
        })
    ));

    let sums: Vec<String> = payloads.iter().map(|p| payload_checksum(p)).collect();
    let digest = scan_digest(sums.iter().map(String::as_str));
    let err = store
        .commit_scan(&f.device, scan.id, 4, &digest)
        .await
        .expect_err("missing frame");
    assert!(
        err.to_string().contains("missing 1 of 4 frames: 2"),
        "{err}"
    );
    store
        .record_frame(&f.device, &frame(scan.id, 2, &payloads[2]))
        .await
        .expect("frame 2");
    let err = store
        .commit_scan(&f.device, scan.id, 4, &"0".repeat(64))
        .await
        .expect_err("digest");
    assert!(err.to_string().contains("digest mismatch"), "{err}");
    let err = store
        .commit_scan(&f.device, scan.id, 3, &digest)
        .await
        .expect_err("beyond");
    assert!(err.to_string().contains("beyond the 3 frames"), "{err}");

    let job = store
        .commit_scan(&f.device, scan.id, 4, &digest)
        .await
        .expect("commit");
    assert!(matches!(job, Enqueued::New(_)));
    let again = store
        .commit_scan(&f.device, scan.id, 4, &digest)
        .await
        .expect("recommit");
    assert_eq!(again, Enqueued::Duplicate(job.id()));
    let err = store
        .record_frame(&f.device, &frame(scan.id, 4, b"late"))
        .await
        .expect_err("late frame");
    assert!(err.to_string().contains("committed"), "{err}");
    let stored = store.scan(&f.operator, scan.id).await.expect("scan");
    assert_eq!(stored.state, ScanState::Committed);
    assert_eq!(stored.expected_frames, Some(4));
    let frames = store.frames(&f.operator, scan.id).await.expect("frames");
    assert_eq!(
        frames.iter().map(|r| r.frame_index).collect::<Vec<_>>(),
        vec![0, 1, 2, 3]
    );
    assert_eq!(frames[3].checksum, sums[3]);
    assert_eq!(frames[3].pose, frame(scan.id, 3, b"").pose);
    let train = store.job(&f.operator, job.id()).await.expect("job");
    assert_eq!(
        (train.stage, train.state, train.scan_id),
        (Stage::Train, JobState::Queued, Some(scan.id))
    );
}

async fn concurrent_workers_complete_every_job_exactly_once(store: &SqlStore) {
    let f = fixture(store, "acme").await;
    let jobs = 240;
    let batch: Vec<NewJob> = (0..jobs)
        .map(|i| NewJob {
            stage: Stage::Mesh,
            scan_id: None,
            payload: serde_json::json!({ "n": i }),
            dedupe_key: Some(format!("bench-{}", i % (jobs - 10))),
            max_attempts: None,
            delay_ms: 0,
        })
        .collect();
    let enqueued = store
        .enqueue_batch(&f.admin, &batch)
        .await
        .expect("enqueue");
    // The last ten reuse the first ten keys: duplicates, not new jobs.
    let jobs = jobs - 10;
    assert_eq!(
        enqueued
            .iter()
            .filter(|e| matches!(e, Enqueued::New(_)))
            .count(),
        jobs
    );
    assert_eq!(enqueued[jobs], Enqueued::Duplicate(enqueued[0].id()));
    let done = Arc::new(Mutex::new(Vec::new()));
    let mut workers = Vec::new();
    for w in 0..6 {
        let store = store.clone();
        let done = done.clone();
        workers.push(tokio::spawn(async move {
            let owner = format!("worker-{w}");
            loop {
                let leases = store.claim(&owner, &[Stage::Mesh], 7).await.expect("claim");
                if leases.is_empty() {
                    break;
                }
                // Half the workers complete one by one, half in batches.
                if w % 2 == 0 {
                    for lease in leases {
                        store
                            .complete(&lease, StageOutput::Nothing)
                            .await
                            .expect("complete");
                        done.lock().expect("lock").push(lease.job_id());
                    }
                } else {
                    let outcomes = store.complete_batch(&leases).await.expect("batch");
                    for (lease, outcome) in leases.iter().zip(outcomes) {
                        outcome.expect("completed");
                        done.lock().expect("lock").push(lease.job_id());
                    }
                }
            }
        }));
    }
    for w in workers {
        w.await.expect("worker");
    }
    let done = done.lock().expect("lock").clone();
    let mut counts: BTreeMap<i64, usize> = BTreeMap::new();
    for id in &done {
        *counts.entry(*id).or_default() += 1;
    }
    assert_eq!(counts.len(), jobs, "every job completed");
    assert!(counts.values().all(|&c| c == 1), "a job completed twice");
    let row =
        sqlx::query("SELECT COUNT(*) AS n, MAX(attempt) AS a FROM jobs WHERE state = 'succeeded'")
            .fetch_one(store.pool())
            .await
            .expect("count");
    assert_eq!(row.try_get::<i64, _>("n").expect("n"), jobs as i64);
    assert_eq!(row.try_get::<i64, _>("a").expect("a"), 1);
}

async fn expired_lease_is_taken_over_and_late_calls_are_refused(store: &SqlStore) {
    let f = fixture(store, "acme").await;
    let (scan, job) = committed_scan(store, &f, "s", 1).await;
    let a = store
        .claim("worker-a", &[Stage::Train], 1)
        .await
        .expect("claim a");
    assert_eq!(a.len(), 1);
    assert_eq!((a[0].job_id(), a[0].attempt()), (job, 1));
    assert!(
        store
            .claim("worker-b", &[Stage::Train], 1)
            .await
            .expect("claim b")
            .is_empty()
    );
    store.heartbeat(&a[0]).await.expect("heartbeat while held");
    store.report_progress(&a[0], 0.5).await.expect("progress");
    assert!((store.scan(&f.operator, scan).await.expect("scan").progress - 0.5).abs() < 1e-9);
    assert!(matches!(
        store.report_progress(&a[0], 1.5).await,
        Err(StoreError::Invalid { .. })
    ));

    // worker-a stops heart-beating; its lease (400 ms here) runs out.
    tokio::time::sleep(Duration::from_millis(600)).await;
    let b = store
        .claim("worker-b", &[Stage::Train], 1)
        .await
        .expect("take over");
    assert_eq!(b.len(), 1);
    assert_eq!(
        (b[0].job_id(), b[0].attempt()),
        (job, 2),
        "a takeover counts as an attempt"
    );
    for r in [
        store.heartbeat(&a[0]).await.map(|_| ()),
        store.report_progress(&a[0], 0.9).await,
        store
            .complete(&a[0], StageOutput::Nothing)
            .await
            .map(|_| ()),
        store.fail(&a[0], "late").await.map(|_| ()),
    ] {
        assert!(
            matches!(r, Err(StoreError::LeaseLost { attempt: 1, .. })),
            "{r:?}"
        );
    }
    let next = store
        .complete(&b[0], StageOutput::Nothing)
        .await
        .expect("complete b");
    assert!(matches!(next, Some(Enqueued::New(_))));
    let row = store.job(&f.operator, job).await.expect("job");
    assert_eq!((row.state, row.attempt), (JobState::Succeeded, 2));
}

async fn poison_job_dies_after_its_attempts_with_its_error(store: &SqlStore) {
    let f = fixture(store, "acme").await;
    let (scan, _) = committed_scan(store, &f, "s", 1).await;
    let mut outcomes = Vec::new();
    for attempt in 1..=3 {
        let mut leases = Vec::new();
        for _ in 0..200 {
            leases = store.claim("w", &[Stage::Train], 1).await.expect("claim");
            if !leases.is_empty() {
                break;
            }
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        assert_eq!(leases.len(), 1, "attempt {attempt} became ready again");
        assert_eq!(leases[0].attempt(), attempt);
        outcomes.push(
            store
                .fail(&leases[0], &format!("NaN loss on attempt {attempt}"))
                .await
                .expect("fail"),
        );
    }
    assert!(matches!(outcomes[0], FailOutcome::Retry { .. }));
    assert!(matches!(outcomes[1], FailOutcome::Retry { .. }));
    assert_eq!(outcomes[2], FailOutcome::Dead);
    tokio::time::sleep(Duration::from_millis(50)).await;
    assert!(
        store
            .claim("w", &[Stage::Train], 1)
            .await
            .expect("claim")
            .is_empty()
    );
    let dead = store.dead_jobs(&f.operator).await.expect("dead");
    assert_eq!(dead.len(), 1);
    assert_eq!(dead[0].last_error.as_deref(), Some("NaN loss on attempt 3"));
    assert_eq!(dead[0].attempt, 3);
    assert_eq!(
        store.scan(&f.operator, scan).await.expect("scan").state,
        ScanState::Failed
    );

    // A worker that dies on the last attempt: the expired lease makes the job dead.
    let (_, job) = committed_scan(store, &f, "s2", 1).await;
    let mut last = None;
    for _ in 0..3 {
        for _ in 0..200 {
            let got = store
                .claim("crashy", &[Stage::Train], 1)
                .await
                .expect("claim");
            if let Some(l) = got.into_iter().next() {
                last = Some(l);
                break;
            }
            tokio::time::sleep(Duration::from_millis(25)).await;
        }
    }
    assert_eq!(last.as_ref().map(|l| l.attempt()), Some(3));
    tokio::time::sleep(Duration::from_millis(600)).await;
    assert!(
        store
            .claim("w", &[Stage::Train], 1)
            .await
            .expect("claim")
            .is_empty()
    );
    let row = store.job(&f.operator, job).await.expect("job");
    assert_eq!(row.state, JobState::Dead);
    assert!(
        row.last_error
            .as_deref()
            .unwrap_or("")
            .contains("expired on attempt 3"),
        "{:?}",
        row.last_error
    );
}

fn tiny_glb(body: usize) -> Vec<u8> {
    let mut v = b"glTF".to_vec();
    v.extend(2u32.to_le_bytes());
    v.extend(((12 + body) as u32).to_le_bytes());
    v.extend((0..body).map(|i| (i * 7 % 13) as u8));
    v
}

async fn stages_chain_and_outputs_commit_with_their_job(store: &SqlStore) {
    let f = fixture(store, "acme").await;
    let (scan, _) = committed_scan(store, &f, "s", 1).await;
    let train = store
        .claim("w", &[Stage::Train], 1)
        .await
        .expect("train")
        .remove(0);
    let detect_job = store
        .complete(&train, StageOutput::Nothing)
        .await
        .expect("complete")
        .expect("next");
    assert_eq!(
        store.scan(&f.operator, scan).await.expect("scan").state,
        ScanState::Trained
    );
    let detect = store
        .claim("w", &[Stage::Detect, Stage::Mesh], 4)
        .await
        .expect("detect");
    assert_eq!(detect.len(), 1);
    assert_eq!(detect[0].job_id(), detect_job.id());
    let detections = serde_json::json!({ "format": "nirf-detections/1", "cameras": [] });
    store
        .complete(
            &detect[0],
            StageOutput::Detections {
                detections: detections.clone(),
                figures: serde_json::json!({ "s1_ms": 3 }),
            },
        )
        .await
        .expect("complete detect");
    let result = store.result(&f.operator, scan).await.expect("result");
    assert_eq!(result.detections, detections);
    assert_eq!(result.job_id, Some(detect_job.id()));

    let mesh = store
        .claim("w", &[Stage::Mesh], 1)
        .await
        .expect("mesh")
        .remove(0);
    // Past the cap (64 KiB here): refused, nothing written, the lease still held.
    let noisy: Vec<u8> = {
        let mut v = tiny_glb(0);
        let mut x = 12345u64;
        v.extend((0..200_000).map(|_| {
            x = x
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (x >> 56) as u8
        }));
        let len = v.len() as u32;
        v[8..12].copy_from_slice(&len.to_le_bytes());
        v
    };
    let err = store
        .complete(
            &mesh,
            StageOutput::Meshes(vec![(MeshKind::DensitySurface, noisy)]),
        )
        .await
        .expect_err("too big");
    assert!(matches!(err, StoreError::MeshTooLarge { .. }), "{err}");
    assert_eq!(
        store
            .job(&f.operator, mesh.job_id())
            .await
            .expect("job")
            .state,
        JobState::Running
    );
    let grid = nirf_mesh::reflection_grid_mesh(
        &nirf_mesh::GridMeshSpec {
            origin: [0.0, 0.0, 0.6],
            u_axis: [0.15, 0.0, 0.0],
            v_axis: [0.0, -0.07, 0.0],
            columns: 12,
            rows: 6,
            gap: 0.1,
        },
        &(0..72).map(|i| (i % 7) as f32 / 6.0).collect::<Vec<_>>(),
    )
    .expect("grid mesh")
    .to_glb("reflection grid")
    .expect("glb");
    let glb = grid.clone();
    assert_eq!(
        store
            .complete(
                &mesh,
                StageOutput::Meshes(vec![(MeshKind::ReflectionGrid, grid)])
            )
            .await
            .expect("complete mesh"),
        None
    );
    let stored = store
        .mesh(&f.operator, scan, MeshKind::ReflectionGrid)
        .await
        .expect("mesh");
    let back = decompress_mesh(&stored).expect("decompress");
    assert_eq!(back, glb);
    let parsed = nirf_mesh::glb::parse_glb(&back).expect("a valid GLB");
    assert_eq!(parsed.json["accessors"][0]["count"], 4 * 72);
    assert!(stored.size_bytes < stored.raw_size_bytes);
    let s = store.scan(&f.operator, scan).await.expect("scan");
    assert_eq!((s.state, s.progress), (ScanState::Done, 1.0));

    // Reads of results are audited.
    let log = store.audit_log(&f.admin, 0, 1000).await.expect("log");
    let actions: Vec<&str> = log.iter().map(|e| e.action.as_str()).collect();
    for want in [
        "scan.open",
        "frame.store",
        "scan.commit",
        "result.write",
        "result.read",
        "mesh.write",
        "mesh.read",
    ] {
        assert!(actions.contains(&want), "{want} missing from {actions:?}");
    }
    let read = log
        .iter()
        .find(|e| e.action == "result.read")
        .expect("read row");
    assert_eq!(read.actor, f.operator.actor());
    assert_eq!(read.target, format!("scan:{scan}"));
}

async fn batch_completion_fences_each_lease(store: &SqlStore) {
    let f = fixture(store, "acme").await;
    let mut scans = Vec::new();
    for i in 0..3 {
        scans.push(committed_scan(store, &f, &format!("s{i}"), 1).await.0);
    }
    let leases = store.claim("w", &[Stage::Train], 10).await.expect("claim");
    assert_eq!(leases.len(), 3);
    store.fail(&leases[1], "lost").await.expect("fail one");
    let outcomes = store.complete_batch(&leases).await.expect("batch");
    assert!(
        matches!(outcomes[0], Ok(Some(Enqueued::New(_)))),
        "{:?}",
        outcomes[0]
    );
    assert!(
        matches!(outcomes[1], Err(StoreError::LeaseLost { .. })),
        "{:?}",
        outcomes[1]
    );
    assert!(
        matches!(outcomes[2], Ok(Some(Enqueued::New(_)))),
        "{:?}",
        outcomes[2]
    );
    let states: Vec<ScanState> = scan_states(store, &f, &scans).await;
    assert_eq!(
        states,
        vec![ScanState::Trained, ScanState::Committed, ScanState::Trained]
    );
    let detect = store
        .claim("w", &[Stage::Detect], 10)
        .await
        .expect("claim detect");
    assert_eq!(detect.len(), 2);
}

async fn scan_states(store: &SqlStore, f: &Fixture, scans: &[i64]) -> Vec<ScanState> {
    let mut out = Vec::new();
    for &id in scans {
        out.push(store.scan(&f.operator, id).await.expect("scan").state);
    }
    out
}

async fn dedupe_keys_hold_one_live_job(store: &SqlStore) {
    let f = fixture(store, "acme").await;
    let (scan, train) = committed_scan(store, &f, "s", 1).await;
    let again = store
        .enqueue(&f.operator, &NewJob::for_scan(Stage::Train, scan))
        .await
        .expect("enqueue");
    assert_eq!(again, Enqueued::Duplicate(train));
    let lease = store
        .claim("w", &[Stage::Train], 1)
        .await
        .expect("claim")
        .remove(0);
    assert_eq!(
        store
            .enqueue(&f.operator, &NewJob::for_scan(Stage::Train, scan))
            .await
            .expect("running"),
        Enqueued::Duplicate(train)
    );
    store
        .complete(&lease, StageOutput::Nothing)
        .await
        .expect("complete");
    let rerun = store
        .enqueue(&f.operator, &NewJob::for_scan(Stage::Train, scan))
        .await
        .expect("rerun");
    assert!(matches!(rerun, Enqueued::New(id) if id != train));
}

async fn queue_depth_counts_each_stage(store: &SqlStore) {
    let f = fixture(store, "acme").await;
    for i in 0..3 {
        committed_scan(store, &f, &format!("s{i}"), 1).await;
    }
    store
        .enqueue(
            &f.admin,
            &NewJob {
                delay_ms: 60_000,
                ..NewJob::for_scan(Stage::Mesh, 1)
            },
        )
        .await
        .ok();
    store.claim("w", &[Stage::Train], 1).await.expect("claim");
    let depth = store.queue_depth().await.expect("depth");
    let train = depth
        .iter()
        .find(|d| d.stage == Stage::Train)
        .expect("train");
    assert_eq!((train.ready, train.running, train.scheduled), (2, 1, 0));
    let mesh = depth.iter().find(|d| d.stage == Stage::Mesh).expect("mesh");
    assert_eq!((mesh.ready, mesh.scheduled), (0, 1));
    assert_eq!(
        depth
            .iter()
            .find(|d| d.stage == Stage::Detect)
            .map(|d| d.ready),
        Some(0)
    );
}

async fn waiting_workers_wake_on_enqueue(store: &SqlStore) {
    let f = fixture(store, "acme").await;
    // Start the listener, then wait while a job is enqueued elsewhere.
    assert!(
        !store
            .wait_for_work(Duration::from_millis(300))
            .await
            .expect("idle wait")
    );
    let waiter = {
        let store = store.clone();
        tokio::spawn(async move {
            let start = std::time::Instant::now();
            let woke = store
                .wait_for_work(Duration::from_secs(20))
                .await
                .expect("wait");
            (woke, start.elapsed())
        })
    };
    tokio::time::sleep(Duration::from_millis(300)).await;
    committed_scan(store, &f, "s", 1).await;
    let (woke, waited) = waiter.await.expect("waiter");
    assert!(woke, "woken by the enqueue, not the timeout");
    assert!(waited < Duration::from_secs(10), "waited {waited:?}");
}

async fn audit_chain_verifies_and_a_hand_edit_is_found(store: &SqlStore) {
    let f = fixture(store, "acme").await;
    let g = fixture(store, "globex").await;
    committed_scan(store, &f, "s", 3).await;
    committed_scan(store, &g, "s", 2).await;
    let v = store.verify_audit(f.admin.tenant_id).await.expect("verify");
    assert!(v.is_intact(), "{v:?}");
    assert!(v.rows >= 10, "rows {}", v.rows);
    let log = store.audit_log(&f.admin, 0, 1000).await.expect("log");
    assert_eq!(log[0].prev_hash, GENESIS_HASH);
    assert!(
        log.windows(2)
            .all(|w| w[1].prev_hash == w[0].hash && w[1].seq == w[0].seq + 1)
    );
    assert!(matches!(
        store.audit_log(&f.operator, 0, 10).await,
        Err(StoreError::Forbidden(_))
    ));

    // The application cannot change or remove audit rows: the database refuses.
    for sql in [
        "UPDATE audit_log SET target = 'scan:999' WHERE seq = 3",
        "DELETE FROM audit_log WHERE seq = 3",
    ] {
        let err = sqlx::query(sqlx::AssertSqlSafe(sql))
            .execute(store.pool())
            .await
            .expect_err(sql);
        assert!(err.to_string().contains("append-only"), "{sql}: {err}");
    }

    // Someone with the database's owner rights edits a row by hand: verification finds it.
    let bypass = match store.dialect() {
        nirf_store::Dialect::Postgres => {
            "SET session_replication_role = replica; \
             UPDATE audit_log SET target = 'scan:999' WHERE seq = 3 AND tenant_id = $T; \
             SET session_replication_role = DEFAULT;"
        }
        nirf_store::Dialect::Sqlite => {
            "DROP TRIGGER audit_log_no_update; \
             UPDATE audit_log SET target = 'scan:999' WHERE seq = 3 AND tenant_id = $T;"
        }
    }
    .replace("$T", &f.admin.tenant_id.to_string());
    let mut conn = store.pool().acquire().await.expect("conn");
    sqlx::raw_sql(sqlx::AssertSqlSafe(bypass))
        .execute(&mut *conn)
        .await
        .expect("hand edit");
    drop(conn);
    let v = store.verify_audit(f.admin.tenant_id).await.expect("verify");
    assert_eq!(
        v.problem.as_deref(),
        Some("row 3: contents do not match its hash (the row was changed)")
    );
    assert!(
        store
            .verify_audit(g.admin.tenant_id)
            .await
            .expect("verify other")
            .is_intact()
    );
}

fn fast_queue() -> QueueConfig {
    QueueConfig {
        max_attempts: 3,
        backoff_base_ms: 10,
        backoff_max_ms: 40,
        lease_ms: 400,
        poll_ms: 50,
    }
}

/// Many devices' uploads of one tenant at once (as ingest serves them): every frame lands and
/// the audit chain stays whole. With `FOR UPDATE` on the audit head this deadlocked on
/// PostgreSQL, since each frame's foreign keys take `KEY SHARE` on the tenant first.
async fn concurrent_frame_writes_of_one_tenant_all_land(store: &SqlStore) {
    let f = fixture(store, "acme").await;
    let writers: Vec<_> = (0..6)
        .map(|w| {
            let (store, device) = (store.clone(), f.device.clone());
            tokio::spawn(async move {
                let (scan, _) = store
                    .open_scan(
                        &device,
                        &NewScan {
                            idempotency_key: format!("w{w}"),
                            sensor: sensor(),
                        },
                    )
                    .await
                    .expect("open");
                for i in 0..12 {
                    let payload = format!("w{w}-{i}").into_bytes();
                    store
                        .record_frame(&device, &frame(scan.id, i, &payload))
                        .await
                        .unwrap_or_else(|e| panic!("writer {w}, frame {i}: {e}"));
                }
                scan.id
            })
        })
        .collect();
    for w in writers {
        let scan = w.await.expect("writer");
        let rows = store.frames(&f.device, scan).await.expect("frames");
        assert_eq!(rows.len(), 12);
    }
    let v = store.verify_audit(f.admin.tenant_id).await.expect("verify");
    assert!(v.is_intact(), "{v:?}");
}

/// A batch of frame rows gets each frame's own outcome, as one at a time would: new rows,
/// a duplicate of a stored frame, a conflicting checksum, an index twice in the batch, a bad
/// index; and one audit row per stored frame, the chain intact. Another device's scan
/// refuses the whole batch and records nothing.
async fn frame_batches_give_each_frame_its_outcome(store: &SqlStore) {
    let f = fixture(store, "acme").await;
    let (scan, _) = store
        .open_scan(
            &f.device,
            &NewScan {
                idempotency_key: "batch".into(),
                sensor: sensor(),
            },
        )
        .await
        .expect("open");
    store
        .record_frame(&f.device, &frame(scan.id, 0, b"zero"))
        .await
        .expect("frame 0");
    store
        .record_frame(&f.device, &frame(scan.id, 1, b"one"))
        .await
        .expect("frame 1");
    let audit_before = store.audit_log(&f.admin, 0, 1000).await.expect("log").len();
    // 70 new frames: more than one statement's worth of rows.
    let mut batch = vec![
        frame(scan.id, 0, b"zero"),
        frame(scan.id, 1, b"not one"),
        frame(scan.id, 2, b"two"),
        frame(scan.id, 2, b"two"),
        frame(scan.id, -3, b"bad"),
    ];
    batch.extend((3..72).map(|i| frame(scan.id, i, format!("f{i}").as_bytes())));
    let outcomes = store
        .record_frames(&f.device, &batch)
        .await
        .expect("the batch");
    assert_eq!(outcomes.len(), batch.len());
    assert_eq!(
        *outcomes[0].as_ref().expect("duplicate"),
        FrameInsert::Duplicate
    );
    let conflict = outcomes[1].as_ref().expect_err("conflict").to_string();
    assert!(
        conflict.contains("frame 1 of scan") && conflict.contains("already stored"),
        "{conflict}"
    );
    assert_eq!(*outcomes[2].as_ref().expect("new"), FrameInsert::Inserted);
    assert_eq!(
        *outcomes[3].as_ref().expect("twice"),
        FrameInsert::Duplicate,
        "the second copy in a batch meets the first"
    );
    let invalid = outcomes[4].as_ref().expect_err("bad index").to_string();
    assert!(invalid.contains("frame_index"), "{invalid}");
    assert!(
        outcomes[5..]
            .iter()
            .all(|o| matches!(o, Ok(FrameInsert::Inserted))),
        "{outcomes:?}"
    );
    let rows = store.frames(&f.device, scan.id).await.expect("frames");
    assert_eq!(
        rows.iter().map(|r| r.frame_index).collect::<Vec<_>>(),
        (0..72).collect::<Vec<_>>()
    );
    assert_eq!(
        rows[1].checksum,
        payload_checksum(b"one"),
        "the stored frame 1 stays"
    );
    let log = store.audit_log(&f.admin, 0, 1000).await.expect("log");
    let stored: Vec<&str> = log[audit_before..]
        .iter()
        .filter(|e| e.action == "frame.store")
        .map(|e| e.target.as_str())
        .collect();
    assert_eq!(stored.len(), 70, "one audit row per new frame");
    assert_eq!(stored[0], format!("scan:{}/frame:2", scan.id));
    let v = store.verify_audit(f.admin.tenant_id).await.expect("verify");
    assert!(v.is_intact(), "{v:?}");
    // Another tenant's device does not see the scan: the whole batch is refused.
    let g = fixture(store, "globex").await;
    let err = store
        .record_frames(
            &g.device,
            &[frame(scan.id, 80, b"x"), frame(scan.id, 81, b"y")],
        )
        .await
        .expect_err("not its scan");
    assert!(err.to_string().contains("scan"), "{err}");
    let rows = store.frames(&f.device, scan.id).await.expect("frames");
    assert_eq!(rows.len(), 72, "nothing recorded");
}

macro_rules! contract {
    ($($name:ident),* $(,)?) => {
        mod on_sqlite {
            $(
                #[tokio::test(flavor = "multi_thread", worker_threads = 4)]
                async fn $name() {
                    let db = super::TestDb::sqlite(super::fast_queue()).await;
                    super::$name(&db.store).await;
                    db.finish().await;
                }
            )*
        }
        mod on_postgres {
            $(
                #[tokio::test(flavor = "multi_thread", worker_threads = 4)]
                async fn $name() {
                    let db = super::TestDb::postgres(stringify!($name), super::fast_queue()).await;
                    super::$name(&db.store).await;
                    db.finish().await;
                }
            )*
        }
    };
}

contract!(
    migrations_run_once_and_refuse_edited_history,
    tokens_authenticate_and_bad_ones_are_refused,
    tenants_see_only_their_own_rows,
    scans_open_once_take_frames_once_and_commit_checked,
    concurrent_workers_complete_every_job_exactly_once,
    expired_lease_is_taken_over_and_late_calls_are_refused,
    poison_job_dies_after_its_attempts_with_its_error,
    stages_chain_and_outputs_commit_with_their_job,
    dedupe_keys_hold_one_live_job,
    batch_completion_fences_each_lease,
    queue_depth_counts_each_stage,
    waiting_workers_wake_on_enqueue,
    audit_chain_verifies_and_a_hand_edit_is_found,
    concurrent_frame_writes_of_one_tenant_all_land,
    frame_batches_give_each_frame_its_outcome,
);
