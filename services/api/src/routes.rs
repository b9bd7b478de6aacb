//! The handlers. Each acts as the caller's principal, so the store enforces the token's
//! tenant and scopes (`scans:read`, `results:read`, `jobs:read`, `tenant:admin`) and audits
//! every read of a result or a mesh.

use std::collections::HashMap;
use std::sync::Arc;

use axum::Json;
use axum::extract::{Path, Query, State};
use axum::http::header;
use axum::response::{IntoResponse, Response};
use nirf_store::model::MeshKind;
use nirf_store::{AuditLog, JobQueue, ScanRepository};
use serde_json::{Value, json};

use crate::auth::{ApiState, Caller};
use crate::error::ApiError;

type Shared = State<Arc<ApiState>>;

/// A query parameter as a whole number in `lo..=hi`, or `default` when absent.
fn number(
    params: &HashMap<String, String>,
    name: &str,
    default: i64,
    lo: i64,
    hi: i64,
) -> Result<i64, ApiError> {
    let Some(raw) = params.get(name) else {
        return Ok(default);
    };
    let n: i64 = raw
        .parse()
        .map_err(|_| ApiError::BadRequest(format!("{name}={raw:?}: expected a whole number")))?;
    if !(lo..=hi).contains(&n) {
        return Err(ApiError::BadRequest(format!(
            "{name}={n}: expected {lo} to {hi}"
        )));
    }
    Ok(n)
}

/// An id from the path.
fn id(raw: &str, what: &str) -> Result<i64, ApiError> {
    raw.parse::<i64>()
        .ok()
        .filter(|n| *n > 0)
        .ok_or_else(|| ApiError::BadRequest(format!("{what} {raw:?}: expected a positive id")))
}

/// `GET /healthz`: the process is up and its database answers.
pub async fn health(State(state): Shared) -> Result<Json<Value>, ApiError> {
    state.store.queue_depth().await?;
    Ok(Json(json!({ "status": "ok" })))
}

/// `GET /openapi.json`: the contract.
pub async fn openapi() -> Response {
    ([(header::CONTENT_TYPE, "application/json")], crate::OPENAPI).into_response()
}

/// `GET /v1/scans?limit=N`: the tenant's latest scans, newest first.
pub async fn list_scans(
    State(state): Shared,
    Caller(p): Caller,
    Query(params): Query<HashMap<String, String>>,
) -> Result<Json<Value>, ApiError> {
    let limit = number(&params, "limit", 100, 1, state.max_page)?;
    let scans = state.store.list_scans(&p, limit).await?;
    Ok(Json(json!({ "scans": scans })))
}

/// `GET /v1/scans/{scan_id}`: one scan, its state and the current stage's progress.
pub async fn scan(
    State(state): Shared,
    Caller(p): Caller,
    Path(scan_id): Path<String>,
) -> Result<Json<Value>, ApiError> {
    let scan = state.store.scan(&p, id(&scan_id, "scan")?).await?;
    Ok(Json(serde_json::to_value(scan).map_err(internal)?))
}

/// `GET /v1/scans/{scan_id}/frames`: the scan's frame rows (index, time, pose, size,
/// checksum, codec; not the payloads).
pub async fn frames(
    State(state): Shared,
    Caller(p): Caller,
    Path(scan_id): Path<String>,
) -> Result<Json<Value>, ApiError> {
    let frames = state.store.frames(&p, id(&scan_id, "scan")?).await?;
    Ok(Json(json!({ "frames": frames })))
}

/// `GET /v1/scans/{scan_id}/result`: the detections (`nirf-detections/1`) and their figures.
pub async fn result(
    State(state): Shared,
    Caller(p): Caller,
    Path(scan_id): Path<String>,
) -> Result<Json<Value>, ApiError> {
    let result = state.store.result(&p, id(&scan_id, "scan")?).await?;
    Ok(Json(serde_json::to_value(result).map_err(internal)?))
}

/// `GET /v1/scans/{scan_id}/meshes/{kind}`: a mesh as binary glTF (`model/gltf-binary`).
pub async fn mesh(
    State(state): Shared,
    Caller(p): Caller,
    Path((scan_id, kind)): Path<(String, String)>,
) -> Result<Response, ApiError> {
    let scan_id = id(&scan_id, "scan")?;
    let kind = MeshKind::parse(&kind).map_err(|_| {
        ApiError::BadRequest(format!(
            "mesh kind {kind:?}: expected reflection_grid or density_surface"
        ))
    })?;
    let mesh = state.store.mesh(&p, scan_id, kind).await?;
    // The stored size bounds the output: a damaged row cannot inflate past it.
    let glb = zstd::bulk::decompress(&mesh.data, mesh.raw_size_bytes.max(0) as usize)
        .map_err(|e| internal(format!("mesh {} of scan {scan_id}: {e}", kind.as_str())))?;
    Ok(([(header::CONTENT_TYPE, "model/gltf-binary")], glb).into_response())
}

/// `GET /v1/jobs/dead`: the tenant's dead jobs with their last errors, newest first.
pub async fn dead_jobs(State(state): Shared, Caller(p): Caller) -> Result<Json<Value>, ApiError> {
    let jobs = state.store.dead_jobs(&p).await?;
    Ok(Json(json!({ "jobs": jobs })))
}

/// `GET /v1/jobs/{job_id}`: one job.
pub async fn job(
    State(state): Shared,
    Caller(p): Caller,
    Path(job_id): Path<String>,
) -> Result<Json<Value>, ApiError> {
    let job = state.store.job(&p, id(&job_id, "job")?).await?;
    Ok(Json(serde_json::to_value(job).map_err(internal)?))
}

/// `GET /v1/audit?after=SEQ&limit=N`: the tenant's audit rows after `after`, in order.
pub async fn audit(
    State(state): Shared,
    Caller(p): Caller,
    Query(params): Query<HashMap<String, String>>,
) -> Result<Json<Value>, ApiError> {
    let after = number(&params, "after", 0, 0, i64::MAX)?;
    let limit = number(&params, "limit", 100, 1, state.max_page)?;
    let rows = state.store.audit_log(&p, after, limit).await?;
    Ok(Json(json!({ "entries": rows })))
}

fn internal(e: impl std::fmt::Display) -> ApiError {
    ApiError::Store(nirf_store::StoreError::Corrupt {
        table: "response",
        message: e.to_string(),
    })
}
