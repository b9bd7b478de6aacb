//! The one mapping of errors to gRPC statuses.

use nirf_store::StoreError;
use nirf_tof::codec::CodecError;
use tonic::{Code, Status};

/// The status for a store error. Internal failures are logged and reported without detail.
pub fn store_status(e: StoreError) -> Status {
    match e {
        StoreError::NotFound { .. } => Status::not_found(e.to_string()),
        StoreError::Unauthenticated(_) => Status::unauthenticated(e.to_string()),
        StoreError::Forbidden(_) => Status::permission_denied(e.to_string()),
        StoreError::Conflict(_) => Status::failed_precondition(e.to_string()),
        StoreError::Invalid { .. } => Status::invalid_argument(e.to_string()),
        StoreError::MeshTooLarge { .. } => Status::resource_exhausted(e.to_string()),
        StoreError::LeaseLost { .. } => Status::aborted(e.to_string()),
        other => {
            tracing::error!(error = %other, "store failure");
            Status::internal("internal storage error")
        }
    }
}

/// The status for a payload the codec refused.
pub fn codec_status(e: &CodecError) -> Status {
    match e {
        CodecError::TooLarge(_) => Status::resource_exhausted(e.to_string()),
        _ => Status::invalid_argument(e.to_string()),
    }
}

/// A frame's result code as carried in `FrameResult.code`.
pub fn code_number(code: Code) -> i32 {
    code as i32
}
