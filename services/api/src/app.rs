//! The API as a runnable thing: `build(config)` opens the store and binds the port;
//! `run_until(shutdown)` serves until the future resolves.

use std::future::Future;
use std::sync::Arc;
use std::time::Instant;

use anyhow::Context;
use axum::Router;
use axum::extract::{MatchedPath, Request};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use nirf_store::SqlStore;
use tokio::net::TcpListener;

use crate::auth::ApiState;
use crate::config::ApiConfig;
use crate::error::ApiError;
use crate::routes;

/// A built API, bound and ready to serve.
pub struct App {
    listener: TcpListener,
    router: Router,
    port: u16,
}

/// The routes over `state`.
pub fn router(state: ApiState) -> Router {
    Router::new()
        .route("/healthz", get(routes::health))
        .route("/openapi.json", get(routes::openapi))
        .route("/v1/scans", get(routes::list_scans))
        .route("/v1/scans/{scan_id}", get(routes::scan))
        .route("/v1/scans/{scan_id}/frames", get(routes::frames))
        .route("/v1/scans/{scan_id}/result", get(routes::result))
        .route("/v1/scans/{scan_id}/meshes/{kind}", get(routes::mesh))
        .route("/v1/jobs/dead", get(routes::dead_jobs))
        .route("/v1/jobs/{job_id}", get(routes::job))
        .route("/v1/audit", get(routes::audit))
        .fallback(|request: Request| async move {
            ApiError::NoRoute(format!("{} {}", request.method(), request.uri().path()))
                .into_response()
        })
        .layer(middleware::from_fn(log_request))
        .with_state(Arc::new(state))
}

/// One structured line per request: method, route, status, milliseconds (never headers).
async fn log_request(request: Request, next: Next) -> Response {
    let started = Instant::now();
    let method = request.method().clone();
    let route = request
        .extensions()
        .get::<MatchedPath>()
        .map(|m| m.as_str().to_string())
        .unwrap_or_else(|| request.uri().path().to_string());
    let response = next.run(request).await;
    tracing::info!(%method, route, status = response.status().as_u16(), ms = started.elapsed().as_secs_f64() * 1e3, "request");
    response
}

/// Validates the config, opens (and migrates) the store, binds the port.
pub async fn build(config: ApiConfig) -> anyhow::Result<App> {
    config.validate().context("invalid api settings")?;
    let store = SqlStore::connect(&config.store)
        .await
        .context("opening the store")?;
    let listener = TcpListener::bind(&config.listen)
        .await
        .with_context(|| format!("binding {}", config.listen))?;
    let port = listener
        .local_addr()
        .context("reading the bound address")?
        .port();
    tracing::info!(port, "api bound");
    Ok(App {
        listener,
        router: router(ApiState {
            store,
            max_page: config.max_page,
        }),
        port,
    })
}

impl App {
    /// The port it listens on.
    pub fn port(&self) -> u16 {
        self.port
    }

    /// Serves until `shutdown` resolves.
    pub async fn run_until(
        self,
        shutdown: impl Future<Output = ()> + Send + 'static,
    ) -> anyhow::Result<()> {
        axum::serve(self.listener, self.router)
            .with_graceful_shutdown(shutdown)
            .await
            .context("serving HTTP")
    }
}
