//! The deployment files (`deploy/base/`, kustomize, and `docker-compose.yml`) configure the
//! services the way their own loaders read settings: every container's settings (the mounted
//! TOML, its variables, placeholders for the secret's keys) load and validate; its ports and
//! probes are the ones those settings listen on; every manifest is in the kustomization; and
//! each KEDA scaler's query is the queue's own, counting on a real Postgres exactly the jobs
//! the queue reports as ready or running for the stages its worker pool claims. The core
//! objects also pass Kubernetes' own schemas, strictly (no unknown field), with
//! kubernetes-validate (`scripts/test` installs it); KEDA's objects are checked field by
//! field here instead, since its schemas are not bundled.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use nirf_api::ApiConfig;
use nirf_ingest::IngestConfig;
use nirf_store::queue::keda_depth_query;
use nirf_store::test_support::{TestDatabase, provision_device};
use nirf_store::{JobQueue, NewJob, SqlStore, Stage, StoreConfig};
use nirf_worker::WorkerConfig;
use serde_json::Value;

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("tests/ sits in the repository")
        .to_path_buf()
}

/// Every YAML document of `path`, as JSON values with merge keys (`<<:`) applied.
fn documents(path: &Path) -> Vec<Value> {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_yaml_ng::Deserializer::from_str(&text)
        .map(|doc| {
            let mut v: serde_yaml_ng::Value = serde::Deserialize::deserialize(doc)
                .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            v.apply_merge()
                .unwrap_or_else(|e| panic!("{}: merge keys: {e}", path.display()));
            serde_json::to_value(v).expect("YAML as JSON")
        })
        .filter(|v| !v.is_null())
        .collect()
}

fn base() -> PathBuf {
    repo().join("deploy/base")
}

/// Every object the kustomization lists, with the file it came from.
fn manifests() -> Vec<(String, Value)> {
    let kustomization = &documents(&base().join("kustomization.yaml"))[0];
    kustomization["resources"]
        .as_array()
        .expect("resources")
        .iter()
        .flat_map(|r| {
            let file = r.as_str().expect("a resource is a file name").to_owned();
            documents(&base().join(&file))
                .into_iter()
                .map(move |d| (file.clone(), d))
        })
        .collect()
}

fn str_of<'a>(v: &'a Value, what: &str) -> &'a str {
    v.as_str()
        .unwrap_or_else(|| panic!("{what}: expected a string, got {v}"))
}

/// Stand-ins for the keys of the `nirf-secrets` Secret, which is created by the operator.
fn secret_placeholders() -> Vec<(String, String)> {
    vec![
        (
            "NIRF__STORE__DATABASE_URL".into(),
            "postgres://nirf:secret@db.example:5432/nirf".into(),
        ),
        (
            "NIRF__OBJECTS__S3_ACCESS_KEY_ID".into(),
            "AKIDEXAMPLE".into(),
        ),
        (
            "NIRF__OBJECTS__S3_SECRET_ACCESS_KEY".into(),
            "secret".into(),
        ),
    ]
}

/// One container as the cluster would start it.
struct Container {
    owner: String,
    command: Vec<String>,
    env: Vec<(String, String)>,
    ports: BTreeMap<String, u16>,
    spec: Value,
    mounts: BTreeMap<String, String>,
}

fn containers(objects: &[(String, Value)]) -> Vec<Container> {
    let mut out = Vec::new();
    for (file, o) in objects {
        let kind = str_of(&o["kind"], "kind");
        if kind != "Deployment" && kind != "Job" {
            continue;
        }
        let name = str_of(&o["metadata"]["name"], "metadata.name");
        let pod = &o["spec"]["template"]["spec"];
        let volumes: BTreeMap<String, String> = pod["volumes"]
            .as_array()
            .map(|vs| {
                vs.iter()
                    .filter_map(|v| {
                        Some((
                            v["name"].as_str()?.to_owned(),
                            v["configMap"]["name"].as_str()?.to_owned(),
                        ))
                    })
                    .collect()
            })
            .unwrap_or_default();
        for c in pod["containers"].as_array().expect("containers") {
            let owner = format!("{file}: {kind}/{name}");
            assert_eq!(c["image"], "nirf", "{owner}: the image kustomize sets");
            let mut env = Vec::new();
            for e in c["env"].as_array().into_iter().flatten() {
                let value = e["value"].as_str().unwrap_or_else(|| {
                    panic!("{owner}: variable {} has no literal value", e["name"])
                });
                env.push((str_of(&e["name"], "env name").to_owned(), value.to_owned()));
            }
            for from in c["envFrom"].as_array().into_iter().flatten() {
                assert_eq!(
                    from["secretRef"]["name"], "nirf-secrets",
                    "{owner}: envFrom takes the nirf-secrets Secret"
                );
                env.extend(secret_placeholders());
            }
            let ports = c["ports"]
                .as_array()
                .into_iter()
                .flatten()
                .map(|p| {
                    (
                        str_of(&p["name"], "port name").to_owned(),
                        p["containerPort"].as_u64().expect("containerPort") as u16,
                    )
                })
                .collect();
            // mount path -> ConfigMap name
            let mounts = c["volumeMounts"]
                .as_array()
                .into_iter()
                .flatten()
                .filter_map(|m| {
                    let map = volumes.get(m["name"].as_str()?)?;
                    Some((m["mountPath"].as_str()?.to_owned(), map.clone()))
                })
                .collect();
            out.push(Container {
                owner,
                command: c["command"]
                    .as_array()
                    .expect("command")
                    .iter()
                    .map(|a| str_of(a, "command").to_owned())
                    .collect(),
                env,
                ports,
                spec: c.clone(),
                mounts,
            });
        }
    }
    out
}

/// The ConfigMaps' files, by map name and key.
fn config_maps(objects: &[(String, Value)]) -> BTreeMap<(String, String), String> {
    let mut out = BTreeMap::new();
    for (_, o) in objects {
        if o["kind"] != "ConfigMap" {
            continue;
        }
        let name = str_of(&o["metadata"]["name"], "ConfigMap name");
        for (k, v) in o["data"].as_object().expect("ConfigMap data") {
            out.insert((name.to_owned(), k.clone()), str_of(v, "data").to_owned());
        }
    }
    out
}

/// The `--config` file a container names, written out from its ConfigMap.
fn config_file(
    c: &Container,
    maps: &BTreeMap<(String, String), String>,
    dir: &Path,
) -> Option<PathBuf> {
    let at = c.command.iter().position(|a| a == "--config")?;
    let path = c
        .command
        .get(at + 1)
        .unwrap_or_else(|| panic!("{}: --config without a path", c.owner));
    let (mount, map) = c
        .mounts
        .iter()
        .find(|(m, _)| path.starts_with(&format!("{m}/")))
        .unwrap_or_else(|| panic!("{}: {path} is on no mounted ConfigMap", c.owner));
    let key = &path[mount.len() + 1..];
    let text = maps
        .get(&(map.clone(), key.to_owned()))
        .unwrap_or_else(|| panic!("{}: ConfigMap {map} has no key {key}", c.owner));
    let local = dir.join(format!("{}-{key}", c.command[0]));
    std::fs::write(&local, text).expect("write the config file");
    Some(local)
}

fn port_of(listen: &str) -> u16 {
    listen
        .rsplit(':')
        .next()
        .and_then(|p| p.parse().ok())
        .unwrap_or_else(|| panic!("listen address {listen} has no port"))
}

/// A probe's port: a number, or the name of one of the container's ports.
fn probe_port(c: &Container, probe: &Value) -> u16 {
    match probe {
        Value::Number(n) => n.as_u64().expect("port") as u16,
        Value::String(name) => *c.ports.get(name).unwrap_or_else(|| {
            panic!(
                "{}: probe names port {name}, which it does not declare",
                c.owner
            )
        }),
        other => panic!("{}: probe port {other}", c.owner),
    }
}

/// What a worker container claims, loaded as the worker would.
fn worker_settings(c: &Container, file: Option<&Path>) -> WorkerConfig {
    let config =
        WorkerConfig::load(file, c.env.clone(), &[]).unwrap_or_else(|e| panic!("{}: {e}", c.owner));
    config
        .validate()
        .unwrap_or_else(|e| panic!("{}: {e:#}", c.owner));
    config
}

/// The files a kustomization in `dir` lists, and the `*.yaml` files beside it.
fn listed_and_on_disk(dir: &Path) -> (BTreeSet<String>, BTreeSet<String>) {
    let kustomization = &documents(&dir.join("kustomization.yaml"))[0];
    let listed = kustomization["resources"]
        .as_array()
        .expect("resources")
        .iter()
        .map(|r| str_of(r, "resource").to_owned())
        .collect();
    let on_disk = std::fs::read_dir(dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".yaml") && n != "kustomization.yaml")
        .collect();
    (listed, on_disk)
}

/// kubernetes-validate, strict, against Kubernetes 1.30, on `files` of `dir`: whether it
/// passed them, and what it printed.
fn validate_strictly(dir: &Path, files: &BTreeSet<String>) -> (bool, String) {
    let python = nirf_tests::python();
    let out = std::process::Command::new(&python)
        .args(["-m", "kubernetes_validate", "--strict", "-k", "1.30.0"])
        .args(files)
        .current_dir(dir)
        .output()
        .unwrap_or_else(|e| panic!("{python}: {e}"));
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    (out.status.success(), text)
}

#[test]
fn every_manifest_is_in_the_kustomization_and_every_listed_file_exists() {
    let (listed, on_disk) = listed_and_on_disk(&base());
    assert_eq!(
        listed, on_disk,
        "kustomization.yaml resources against deploy/base/*.yaml"
    );
    // Every object has a kind and a name, and no two share both.
    let mut seen = BTreeSet::new();
    for (file, o) in manifests() {
        let key = (
            str_of(&o["kind"], &format!("{file}: kind")).to_owned(),
            str_of(&o["metadata"]["name"], &format!("{file}: metadata.name")).to_owned(),
        );
        assert!(seen.insert(key.clone()), "{file}: {key:?} defined twice");
    }
    for kind in ["Deployment", "Service", "ConfigMap", "Job", "ScaledObject"] {
        assert!(
            seen.iter().any(|(k, _)| k == kind),
            "no {kind} in deploy/base"
        );
    }
}

#[test]
fn the_core_objects_pass_the_kubernetes_schemas_strictly() {
    let objects = manifests();
    let mut files: BTreeSet<String> = BTreeSet::new();
    for (file, o) in &objects {
        let api = str_of(&o["apiVersion"], "apiVersion");
        if !api.contains("keda.sh") {
            files.insert(file.clone());
        }
    }
    assert!(files.len() >= 5, "{files:?}");
    let (passed, text) = validate_strictly(&base(), &files);
    assert!(
        passed,
        "kubernetes-validate (scripts/test installs it) refused the manifests:\n{text}"
    );
    // One line per object, each passed.
    let core = objects
        .iter()
        .filter(|(_, o)| !str_of(&o["apiVersion"], "apiVersion").contains("keda.sh"))
        .count();
    assert_eq!(
        text.matches(" passed for resource ").count(),
        core,
        "{text}"
    );
}

#[test]
fn every_container_s_settings_load_validate_and_match_its_ports_and_probes() {
    let objects = manifests();
    let maps = config_maps(&objects);
    let dir = tempfile::tempdir().expect("scratch");
    let all = containers(&objects);
    let mut binaries = BTreeSet::new();
    for c in &all {
        let file = config_file(c, &maps, dir.path());
        let binary = c.command[0].as_str();
        binaries.insert(binary.to_owned());
        match binary {
            "nirf-ingest" => {
                let config = IngestConfig::load(file.as_deref(), c.env.clone(), &[])
                    .unwrap_or_else(|e| panic!("{}: {e}", c.owner));
                config
                    .validate()
                    .unwrap_or_else(|e| panic!("{}: {e:#}", c.owner));
                let grpc = port_of(&config.listen);
                assert_eq!(c.ports.get("grpc"), Some(&grpc), "{}: gRPC port", c.owner);
                assert_eq!(
                    c.ports.get("metrics"),
                    Some(&port_of(&config.metrics_listen)),
                    "{}: metrics port",
                    c.owner
                );
                for probe in ["readinessProbe", "livenessProbe"] {
                    let p = &c.spec[probe]["grpc"]["port"];
                    assert_eq!(
                        probe_port(c, p),
                        grpc,
                        "{}: {probe} on the gRPC port",
                        c.owner
                    );
                }
                assert!(
                    config.objects.url.starts_with("s3://"),
                    "{}: frames go to S3 at scale, got {}",
                    c.owner,
                    config.objects.url
                );
            }
            "nirf-api" => {
                let config = ApiConfig::load(file.as_deref(), c.env.clone(), &[])
                    .unwrap_or_else(|e| panic!("{}: {e}", c.owner));
                config
                    .validate()
                    .unwrap_or_else(|e| panic!("{}: {e:#}", c.owner));
                let http = port_of(&config.listen);
                for probe in ["readinessProbe", "livenessProbe"] {
                    let get = &c.spec[probe]["httpGet"];
                    assert_eq!(get["path"], "/healthz", "{}: {probe} path", c.owner);
                    assert_eq!(
                        probe_port(c, &get["port"]),
                        http,
                        "{}: {probe} port",
                        c.owner
                    );
                }
            }
            "nirf-worker" => {
                let config = worker_settings(c, file.as_deref());
                assert!(
                    config.store.database_url.starts_with("postgres://"),
                    "{}: workers share Postgres",
                    c.owner
                );
                assert!(
                    config.objects.url.starts_with("s3://"),
                    "{}: workers read frames from S3, got {}",
                    c.owner,
                    config.objects.url
                );
            }
            "nirf" => {
                assert_eq!(
                    c.command.get(1).map(String::as_str),
                    Some("migrate"),
                    "{}",
                    c.owner
                );
                assert!(
                    c.env.iter().any(|(k, _)| k == "NIRF__STORE__DATABASE_URL"),
                    "{}: nirf migrate reads the database from NIRF__STORE__DATABASE_URL",
                    c.owner
                );
            }
            other => panic!("{}: unknown binary {other}", c.owner),
        }
    }
    let expected: BTreeSet<String> = ["nirf", "nirf-api", "nirf-ingest", "nirf-worker"]
        .into_iter()
        .map(String::from)
        .collect();
    assert_eq!(binaries, expected, "the binaries the manifests run");
    // The worker pools between them claim every stage, each stage once.
    let mut claimed: Vec<Stage> = all
        .iter()
        .filter(|c| c.command[0] == "nirf-worker")
        .flat_map(|c| worker_settings(c, config_file(c, &maps, dir.path()).as_deref()).stages)
        .collect();
    claimed.sort_by_key(|s| s.as_str());
    let mut every = Stage::ALL.to_vec();
    every.sort_by_key(|s| s.as_str());
    assert_eq!(claimed, every, "stages claimed by the worker pools");
}

fn normalised(sql: &str) -> String {
    sql.split_whitespace().collect::<Vec<_>>().join(" ")
}

/// Each ScaledObject: its target Deployment's container and its (stage, query) triggers.
fn scalers(objects: &[(String, Value)]) -> Vec<(String, Vec<(Stage, String)>)> {
    let all = containers(objects);
    let maps = config_maps(objects);
    let dir = tempfile::tempdir().expect("scratch");
    let mut out = Vec::new();
    for (file, o) in objects {
        if o["kind"] != "ScaledObject" {
            continue;
        }
        let target = str_of(&o["spec"]["scaleTargetRef"]["name"], "scaleTargetRef.name");
        let c = all
            .iter()
            .find(|c| c.owner.ends_with(&format!("Deployment/{target}")))
            .unwrap_or_else(|| panic!("{file}: scaler targets {target}, which no Deployment is"));
        let worker = worker_settings(c, config_file(c, &maps, dir.path()).as_deref());
        let mut triggers = Vec::new();
        for t in o["spec"]["triggers"].as_array().expect("triggers") {
            assert_eq!(t["type"], "postgresql", "{file}: trigger type");
            let meta = &t["metadata"];
            let from = str_of(&meta["connectionFromEnv"], "connectionFromEnv");
            assert!(
                c.env.iter().any(|(k, _)| k == from),
                "{file}: connectionFromEnv {from} is not a variable of {target}"
            );
            assert_eq!(
                from, "NIRF__STORE__DATABASE_URL",
                "{file}: the workers' database"
            );
            let query = str_of(&meta["query"], "query");
            let stage = Stage::ALL
                .into_iter()
                .find(|s| normalised(query) == normalised(&keda_depth_query(*s)))
                .unwrap_or_else(|| {
                    panic!("{file}: the query is no stage's keda_depth_query: {query}")
                });
            let target_value: f64 = str_of(&meta["targetQueryValue"], "targetQueryValue")
                .parse()
                .expect("targetQueryValue is a number");
            assert!(target_value >= 1.0, "{file}: one job per replica at least");
            triggers.push((stage, query.to_owned()));
        }
        let mut scaled: Vec<Stage> = triggers.iter().map(|t| t.0).collect();
        scaled.sort_by_key(|s| s.as_str());
        let mut claims = worker.stages.clone();
        claims.sort_by_key(|s| s.as_str());
        assert_eq!(
            scaled, claims,
            "{file}: {target} scales on the stages its workers claim"
        );
        out.push((target.to_owned(), triggers));
    }
    out
}

#[tokio::test]
async fn each_scaler_counts_on_postgres_the_jobs_the_queue_reports_ready_or_running() {
    let objects = manifests();
    let scalers = scalers(&objects);
    assert!(!scalers.is_empty(), "no ScaledObject");
    let db = TestDatabase::create("deploy").await.expect("test database");
    let store = SqlStore::connect(&StoreConfig {
        database_url: db.url.clone(),
        ..StoreConfig::default()
    })
    .await
    .expect("connect");
    let tenant = provision_device(&store, "acme").await.expect("tenant");
    // Ready, delayed and running jobs in every stage, in different numbers.
    let mut n = 0;
    for (stage, ready, delayed) in [
        (Stage::Train, 3, 1),
        (Stage::Detect, 2, 2),
        (Stage::Mesh, 1, 0),
    ] {
        for k in 0..ready + delayed {
            n += 1;
            store
                .enqueue(
                    &tenant.admin,
                    &NewJob {
                        stage,
                        scan_id: None,
                        payload: serde_json::json!({ "n": n }),
                        dedupe_key: None,
                        max_attempts: None,
                        delay_ms: if k < ready { 0 } else { 3_600_000 },
                    },
                )
                .await
                .expect("enqueue");
        }
    }
    let claimed = store
        .claim("deploy-test", &[Stage::Train], 2)
        .await
        .expect("claim");
    assert_eq!(claimed.len(), 2, "two train jobs running");
    let depths = store.queue_depth().await.expect("queue depth");
    let mut checked = 0;
    for (target, triggers) in &scalers {
        for (stage, query) in triggers {
            let counted: i64 = sqlx::query_scalar(sqlx::AssertSqlSafe(query.clone()))
                .fetch_one(store.pool())
                .await
                .unwrap_or_else(|e| {
                    panic!(
                        "{target}: the {} scaler's query failed: {e}",
                        stage.as_str()
                    )
                });
            let d = depths.iter().find(|d| d.stage == *stage).expect("depth");
            assert_eq!(
                counted,
                d.ready + d.running,
                "{target}: the {} scaler counts ready + running ({d:?})",
                stage.as_str()
            );
            checked += 1;
        }
    }
    // train: 3 ready of which 2 now running -> 1 ready + 2 running; detect: 2; mesh: 1.
    let train = depths
        .iter()
        .find(|d| d.stage == Stage::Train)
        .expect("train");
    assert_eq!((train.ready, train.running, train.scheduled), (1, 2, 1));
    assert_eq!(checked, 3, "a scaler for each stage");
    store.close().await;
    db.drop_database().await.expect("drop");
}

#[test]
fn the_compose_stack_configures_each_service_as_its_loader_reads_it() {
    let compose = &documents(&repo().join("docker-compose.yml"))[0];
    let services = compose["services"].as_object().expect("services");
    let mut ran = BTreeSet::new();
    for (name, s) in services {
        let Some(command) = s["command"].as_array() else {
            continue;
        };
        let command: Vec<&str> = command.iter().map(|a| str_of(a, "command")).collect();
        if s["image"] != "nirf:latest" {
            continue;
        }
        let env: Vec<(String, String)> = s["environment"]
            .as_object()
            .unwrap_or_else(|| panic!("{name}: environment as a map"))
            .iter()
            .map(|(k, v)| (k.clone(), str_of(v, k).to_owned()))
            .collect();
        let published: BTreeSet<u16> = s["ports"]
            .as_array()
            .into_iter()
            .flatten()
            .map(|p| {
                let p = str_of(p, "port");
                p.rsplit(':')
                    .next()
                    .and_then(|x| x.parse().ok())
                    .expect("HOST:CONTAINER")
            })
            .collect();
        let owner = format!("docker-compose.yml: {name}");
        match command[0] {
            "nirf-ingest" => {
                let c =
                    IngestConfig::load(None, env, &[]).unwrap_or_else(|e| panic!("{owner}: {e}"));
                c.validate().unwrap_or_else(|e| panic!("{owner}: {e:#}"));
                assert!(
                    published.contains(&port_of(&c.listen)),
                    "{owner}: gRPC published"
                );
                assert!(
                    published.contains(&port_of(&c.metrics_listen)),
                    "{owner}: metrics published"
                );
            }
            "nirf-api" => {
                let c = ApiConfig::load(None, env, &[]).unwrap_or_else(|e| panic!("{owner}: {e}"));
                c.validate().unwrap_or_else(|e| panic!("{owner}: {e:#}"));
                assert!(
                    published.contains(&port_of(&c.listen)),
                    "{owner}: HTTP published"
                );
            }
            "nirf-worker" => {
                let c =
                    WorkerConfig::load(None, env, &[]).unwrap_or_else(|e| panic!("{owner}: {e}"));
                c.validate().unwrap_or_else(|e| panic!("{owner}: {e:#}"));
                assert_eq!(c.stages, Stage::ALL.to_vec(), "{owner}: claims every stage");
                assert_eq!(c.objects.s3_endpoint.as_deref(), Some("http://minio:9000"));
            }
            "nirf" => {
                assert_eq!(command.get(1), Some(&"migrate"), "{owner}");
                assert!(
                    env.iter().any(|(k, _)| k == "NIRF__STORE__DATABASE_URL"),
                    "{owner}"
                );
            }
            other => panic!("{owner}: unknown binary {other}"),
        }
        ran.insert(command[0].to_owned());
    }
    assert_eq!(ran.len(), 4, "migrate, ingest, worker and api: {ran:?}");
}

#[test]
fn the_evaluation_job_s_objects_are_all_listed_and_pass_the_kubernetes_schemas_strictly() {
    let dir = repo().join("deploy/eval");
    let (listed, on_disk) = listed_and_on_disk(&dir);
    assert_eq!(listed, on_disk, "deploy/eval: resources against *.yaml");
    let kinds: BTreeSet<String> = listed
        .iter()
        .flat_map(|f| documents(&dir.join(f)))
        .map(|o| str_of(&o["kind"], "kind").to_owned())
        .collect();
    assert_eq!(
        kinds,
        BTreeSet::from(["Job".to_owned(), "PersistentVolumeClaim".to_owned()])
    );
    let (passed, text) = validate_strictly(&dir, &listed);
    assert!(
        passed,
        "kubernetes-validate (scripts/test installs it) refused deploy/eval:\n{text}"
    );
    assert_eq!(text.matches(" passed for resource ").count(), 2, "{text}");
}
