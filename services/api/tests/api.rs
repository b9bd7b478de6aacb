//! The query API on port 0 over a fresh PostgreSQL database, called over HTTP as a dashboard
//! does: a scan taken through every stage (by the store's own queue calls) is listed, read
//! and meshed by its tenant's operator; other tenants, devices, missing and bad tokens, and
//! malformed parameters each get their status and a message naming the fault.

use std::time::Duration;

use nirf_store::model::{FrameRecord, MeshKind, NewScan, payload_checksum, scan_digest};
use nirf_store::test_support::{TestDatabase, provision_device};
use nirf_store::{
    AuditLog, JobQueue, ScanRepository, Scope, SqlStore, Stage, StageOutput, StoreConfig,
    TenancyRepository, TokenSubject,
};

struct Served {
    url: String,
    store: SqlStore,
    db: TestDatabase,
    stop: tokio::sync::oneshot::Sender<()>,
}

async fn serve(name: &str) -> Served {
    let db = TestDatabase::create(name).await.expect("database");
    let store = SqlStore::connect(&StoreConfig::for_url(db.url.clone()))
        .await
        .expect("store");
    let app = nirf_api::build(nirf_api::ApiConfig {
        listen: "127.0.0.1:0".into(),
        max_page: 50,
        store: StoreConfig::for_url(db.url.clone()),
    })
    .await
    .expect("api");
    let url = format!("http://127.0.0.1:{}", app.port());
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    tokio::spawn(app.run_until(async {
        let _ = stopped.await;
    }));
    Served {
        url,
        store,
        db,
        stop,
    }
}

/// An operator of `tenant_id` with `scopes`, and its token.
async fn operator(store: &SqlStore, tenant_id: i64, name: &str, scopes: &[Scope]) -> String {
    let admin = nirf_store::Principal::service(tenant_id, "test");
    let op = store.create_operator(&admin, name).await.expect("operator");
    store
        .issue_token(
            &admin,
            TokenSubject::Operator(op.id),
            scopes,
            Duration::from_secs(600),
        )
        .await
        .expect("token")
        .token
}

/// A scan of the device taken through train, detect and mesh by the queue's own calls.
async fn finished_scan(store: &SqlStore, device_token: &str) -> (i64, Vec<u8>) {
    let device = store.authenticate(device_token).await.expect("device");
    let (scan, _) = store
        .open_scan(
            &device,
            &NewScan {
                idempotency_key: "room-1".into(),
                sensor: serde_json::json!({ "model": "test", "width": 4, "height": 3 }),
            },
        )
        .await
        .expect("open");
    let checksum = payload_checksum(b"frame");
    store
        .record_frame(
            &device,
            &FrameRecord {
                scan_id: scan.id,
                frame_index: 0,
                time_s: 0.0,
                pose: None,
                object_key: "k/0".into(),
                size_bytes: 5,
                checksum: checksum.clone(),
                codec: "nirf-taps/1".into(),
            },
        )
        .await
        .expect("frame");
    store
        .commit_scan(&device, scan.id, 1, &scan_digest([checksum.as_str()]))
        .await
        .expect("commit");
    let grid = nirf_mesh::reflection_grid_mesh(
        &nirf_mesh::GridMeshSpec {
            origin: [0.0; 3],
            u_axis: [0.1, 0.0, 0.0],
            v_axis: [0.0, 0.05, 0.0],
            columns: 2,
            rows: 1,
            gap: 0.0,
        },
        &[0.0, 1.0],
    )
    .expect("mesh")
    .to_glb("grid")
    .expect("glb");
    for stage in Stage::ALL {
        let lease = store
            .claim("worker-test", &[stage], 1)
            .await
            .expect("claim")
            .pop()
            .expect("a job");
        let output = match stage {
            Stage::Train => StageOutput::Nothing,
            Stage::Detect => StageOutput::Detections {
                detections: serde_json::json!({ "format": "nirf-detections/1", "cameras": [] }),
                figures: serde_json::json!({ "detect": { "frames": 1 } }),
            },
            Stage::Mesh => StageOutput::Meshes(vec![(MeshKind::ReflectionGrid, grid.clone())]),
        };
        store.complete(&lease, output).await.expect("complete");
    }
    (scan.id, grid)
}

async fn get(url: &str, token: Option<&str>) -> (u16, Vec<u8>, Option<String>) {
    // reqwest's rustls needs a process-wide provider, even for plain HTTP.
    #[allow(deprecated)]
    let _ = rustls::crypto::ring::default_provider().install_default();
    let client = reqwest::Client::new();
    let mut request = client.get(url);
    if let Some(t) = token {
        request = request.header("authorization", format!("Bearer {t}"));
    }
    let response = request.send().await.expect("request");
    let status = response.status().as_u16();
    let kind = response
        .headers()
        .get("content-type")
        .and_then(|v| v.to_str().ok())
        .map(str::to_string);
    (status, response.bytes().await.expect("body").to_vec(), kind)
}

fn json(body: &[u8]) -> serde_json::Value {
    serde_json::from_slice(body).expect("JSON body")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn operators_read_their_tenants_scans_results_and_meshes_and_nothing_else() {
    let s = serve("api_reads").await;
    let acme = provision_device(&s.store, "acme").await.expect("acme");
    let other = provision_device(&s.store, "globex").await.expect("globex");
    let (scan_id, grid) = finished_scan(&s.store, &acme.token).await;
    let reader = operator(
        &s.store,
        acme.tenant_id,
        "ops",
        &[Scope::ScansRead, Scope::ResultsRead, Scope::JobsRead],
    )
    .await;
    let outsider = operator(
        &s.store,
        other.tenant_id,
        "ops",
        &[Scope::ScansRead, Scope::ResultsRead],
    )
    .await;
    let u = |path: &str| format!("{}{path}", s.url);

    let (status, body, _) = get(&u("/v1/scans"), Some(&reader)).await;
    assert_eq!(status, 200, "{}", String::from_utf8_lossy(&body));
    let scans = json(&body);
    assert_eq!(scans["scans"].as_array().expect("list").len(), 1);
    assert_eq!(scans["scans"][0]["state"], "done");
    let (_, body, _) = get(&u(&format!("/v1/scans/{scan_id}")), Some(&reader)).await;
    assert_eq!(json(&body)["id"], scan_id);
    let (_, body, _) = get(&u(&format!("/v1/scans/{scan_id}/frames")), Some(&reader)).await;
    assert_eq!(json(&body)["frames"][0]["codec"], "nirf-taps/1");

    let (status, body, _) = get(&u(&format!("/v1/scans/{scan_id}/result")), Some(&reader)).await;
    assert_eq!(status, 200);
    let result = json(&body);
    assert_eq!(result["detections"]["format"], "nirf-detections/1");
    assert_eq!(result["figures"]["detect"]["frames"], 1);
    let (status, body, kind) = get(
        &u(&format!("/v1/scans/{scan_id}/meshes/reflection_grid")),
        Some(&reader),
    )
    .await;
    assert_eq!((status, kind.as_deref()), (200, Some("model/gltf-binary")));
    assert_eq!(body, grid, "the mesh as the stage stored it");
    nirf_mesh::glb::parse_glb(&body).expect("binary glTF");

    // The reads of the result and the mesh are audited under the operator's name.
    let admin = nirf_store::Principal::service(acme.tenant_id, "test");
    let log = s.store.audit_log(&admin, 0, 1000).await.expect("audit");
    let by_operator: Vec<&str> = log
        .iter()
        .filter(|e| e.actor.starts_with("operator:"))
        .map(|e| e.action.as_str())
        .collect();
    assert!(by_operator.contains(&"result.read"), "{by_operator:?}");
    assert!(
        by_operator.iter().any(|a| a.starts_with("mesh")),
        "{by_operator:?}"
    );

    // Another tenant sees nothing of it; a device may not read results.
    let (_, body, _) = get(&u("/v1/scans"), Some(&outsider)).await;
    assert_eq!(json(&body)["scans"].as_array().expect("list").len(), 0);
    for path in [
        format!("/v1/scans/{scan_id}"),
        format!("/v1/scans/{scan_id}/result"),
        format!("/v1/scans/{scan_id}/meshes/reflection_grid"),
    ] {
        let (status, body, _) = get(&u(&path), Some(&outsider)).await;
        assert_eq!(status, 404, "{path}: {}", String::from_utf8_lossy(&body));
        assert_eq!(json(&body)["error"], "not_found");
    }
    let (status, body, _) = get(
        &u(&format!("/v1/scans/{scan_id}/result")),
        Some(&acme.token),
    )
    .await;
    assert_eq!(status, 403, "{}", String::from_utf8_lossy(&body));
    let (status, _, _) = get(&u("/v1/audit"), Some(&reader)).await;
    assert_eq!(status, 403, "the audit log needs tenant:admin");

    // No token, a forged one, malformed parameters, unknown ids and routes.
    let (status, body, _) = get(&u("/v1/scans"), None).await;
    assert_eq!(status, 401);
    assert!(
        json(&body)["message"]
            .as_str()
            .expect("text")
            .contains("authorization")
    );
    let (status, _, _) = get(&u("/v1/scans"), Some("nirf_forged_token")).await;
    assert_eq!(status, 401);
    for (path, named) in [
        ("/v1/scans?limit=0", "limit=0"),
        ("/v1/scans?limit=51", "limit=51"),
        ("/v1/scans?limit=many", "limit=\"many\""),
        ("/v1/scans/abc", "scan \"abc\""),
        ("/v1/scans/1/meshes/cube", "mesh kind \"cube\""),
    ] {
        let (status, body, _) = get(&u(path), Some(&reader)).await;
        assert_eq!(status, 400, "{path}");
        let message = json(&body)["message"].as_str().expect("text").to_string();
        assert!(message.contains(named), "{path}: {message}");
    }
    let (status, _, _) = get(&u("/v1/scans/999999"), Some(&reader)).await;
    assert_eq!(status, 404);
    let (status, body, _) = get(&u("/v1/nothing"), Some(&reader)).await;
    assert_eq!(
        (status, json(&body)["error"].clone()),
        (404, "no_route".into())
    );
    let (status, body, _) = get(&u("/v1/jobs/dead"), Some(&reader)).await;
    assert_eq!(status, 200);
    assert_eq!(json(&body)["jobs"].as_array().expect("list").len(), 0);

    let _ = s.stop.send(());
    s.store.close().await;
    s.db.drop_database().await.expect("drop");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_route_of_the_openapi_document_is_served() {
    let s = serve("api_openapi").await;
    let (status, body, _) = get(&format!("{}/openapi.json", s.url), None).await;
    assert_eq!(status, 200);
    let doc = json(&body);
    assert_eq!(doc["openapi"], "3.1.0");
    let paths = doc["paths"].as_object().expect("paths");
    assert_eq!(paths.len(), 10);
    for path in paths.keys() {
        let concrete = path
            .replace("{scan_id}", "1")
            .replace("{job_id}", "1")
            .replace("{kind}", "reflection_grid");
        let (status, body, _) = get(&format!("{}{concrete}", s.url), None).await;
        let open = path == "/healthz" || path == "/openapi.json";
        // An unauthenticated call reaches the route (401), never the fallback (404).
        assert_eq!(
            status,
            if open { 200 } else { 401 },
            "{path}: {}",
            String::from_utf8_lossy(&body)
        );
    }
    let _ = s.stop.send(());
    s.store.close().await;
    s.db.drop_database().await.expect("drop");
}
