//! The bearer token of a request (`authorization: Bearer nirf_<lookup>_<secret>`), checked
//! against the store: the principal every handler acts as. Tokens are never logged.

use std::sync::Arc;

use axum::extract::FromRequestParts;
use axum::http::header;
use axum::http::request::Parts;
use nirf_store::{Principal, SqlStore, TenancyRepository};

use crate::error::ApiError;

/// The authenticated caller.
#[derive(Debug, Clone)]
pub struct Caller(pub Principal);

/// What handlers share: the store and the page limit.
#[derive(Clone)]
pub struct ApiState {
    /// The database.
    pub store: SqlStore,
    /// The most rows one list call returns.
    pub max_page: i64,
}

impl FromRequestParts<Arc<ApiState>> for Caller {
    type Rejection = ApiError;

    async fn from_request_parts(
        parts: &mut Parts,
        state: &Arc<ApiState>,
    ) -> Result<Self, Self::Rejection> {
        let value = parts
            .headers
            .get(header::AUTHORIZATION)
            .ok_or_else(|| {
                ApiError::Unauthenticated("no authorization header, expected Bearer <token>".into())
            })?
            .to_str()
            .map_err(|_| {
                ApiError::Unauthenticated("the authorization header is not text".into())
            })?;
        let token = value.strip_prefix("Bearer ").ok_or_else(|| {
            ApiError::Unauthenticated("the authorization header is not Bearer <token>".into())
        })?;
        let principal = state.store.authenticate(token.trim()).await?;
        Ok(Caller(principal))
    }
}
