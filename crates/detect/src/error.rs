//! The detector's errors.

use thiserror::Error;

/// What can go wrong in detection.
#[derive(Debug, Error)]
pub enum DetectError {
    /// A bundle could not be read.
    #[error(transparent)]
    Bundle(#[from] nirf_tof::BundleError),
    /// The field failed.
    #[error(transparent)]
    Field(#[from] nirf_field::FieldError),
    /// The data hold no usable screen.
    #[error("no screen: {0}")]
    NoScreen(String),
    /// A model does not belong to the scan it is asked about.
    #[error("model does not match the scan: {0}")]
    ModelMismatch(String),
    /// Bad geometry (degenerate points, bad sizes).
    #[error("geometry: {0}")]
    Geometry(String),
    /// A bad setting or argument.
    #[error("invalid {field}: {reason}")]
    Invalid {
        /// The setting.
        field: String,
        /// What was wrong.
        reason: String,
    },
}

/// Results of this crate.
pub type Result<T> = std::result::Result<T, DetectError>;
