//! The one mapping of errors to HTTP: a status and a JSON body `{"error": code, "message":
//! text}`. Internal failures are logged and reported without detail.

use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use nirf_store::StoreError;

/// Why a request failed.
#[derive(Debug, thiserror::Error)]
pub enum ApiError {
    /// No token, or one the store does not accept.
    #[error("{0}")]
    Unauthenticated(String),
    /// A query parameter or path segment is malformed.
    #[error("{0}")]
    BadRequest(String),
    /// No such route.
    #[error("no route {0}")]
    NoRoute(String),
    /// What the store said.
    #[error(transparent)]
    Store(#[from] StoreError),
}

impl ApiError {
    fn status_and_code(&self) -> (StatusCode, &'static str) {
        match self {
            ApiError::Unauthenticated(_) => (StatusCode::UNAUTHORIZED, "unauthenticated"),
            ApiError::BadRequest(_) => (StatusCode::BAD_REQUEST, "bad_request"),
            ApiError::NoRoute(_) => (StatusCode::NOT_FOUND, "no_route"),
            ApiError::Store(e) => match e {
                StoreError::NotFound { .. } => (StatusCode::NOT_FOUND, "not_found"),
                StoreError::Unauthenticated(_) => (StatusCode::UNAUTHORIZED, "unauthenticated"),
                StoreError::Forbidden(_) => (StatusCode::FORBIDDEN, "forbidden"),
                StoreError::Invalid { .. } => (StatusCode::BAD_REQUEST, "bad_request"),
                StoreError::Conflict(_) => (StatusCode::CONFLICT, "conflict"),
                _ => (StatusCode::INTERNAL_SERVER_ERROR, "internal"),
            },
        }
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let (status, code) = self.status_and_code();
        let message = if status == StatusCode::INTERNAL_SERVER_ERROR {
            tracing::error!(error = %self, "internal failure");
            "internal storage error".to_string()
        } else {
            self.to_string()
        };
        let mut response = (
            status,
            axum::Json(serde_json::json!({ "error": code, "message": message })),
        )
            .into_response();
        if status == StatusCode::UNAUTHORIZED {
            response
                .headers_mut()
                .insert(header::WWW_AUTHENTICATE, HeaderValue::from_static("Bearer"));
        }
        response
    }
}
