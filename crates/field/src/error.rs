//! Errors of building and training a field.

use thiserror::Error;

/// Why a field could not be built, trained, queried or loaded.
#[derive(Debug, Error)]
pub enum FieldError {
    /// The bundle could not be read.
    #[error(transparent)]
    Bundle(#[from] nirf_tof::BundleError),
    /// The bundle holds nothing to train on, or disagrees with itself.
    #[error("{0}")]
    Data(String),
    /// A checkpoint could not be written or read.
    #[error("checkpoint {path}: {message}")]
    Checkpoint {
        /// The checkpoint directory or file.
        path: String,
        /// What went wrong.
        message: String,
    },
}

/// Results of field operations.
pub type Result<T> = std::result::Result<T, FieldError>;
