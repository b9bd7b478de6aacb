//! The query API for operator dashboards and scripts: HTTP/JSON over the store, every call
//! authenticated with a bearer token and seeing only that token's tenant. Scans and their
//! progress, frame metadata, detection results, meshes (binary glTF), jobs (dead ones with
//! their errors) and the audit log; every read of a result or a mesh is audited by the store.
//! The contract is `openapi.json`, served at `/openapi.json`.
//!
//! # Layout
//! - [`config`]: the settings, [`ApiConfig`].
//! - [`app`]: [`build`] and [`App`] (`port()`, `run_until(shutdown)`), the router.
//! - [`routes`]: the handlers.
//! - [`auth`]: the bearer token of a request, checked against the store.
//! - [`error`]: the one mapping of errors to HTTP responses.

pub mod app;
pub mod auth;
pub mod config;
pub mod error;
pub mod routes;

pub use app::{App, build, router};
pub use config::ApiConfig;

/// The OpenAPI 3.1 document of this API.
pub const OPENAPI: &str = include_str!("openapi.json");
