//! Errors of reading and writing capture bundles: each names the file, the field and what
//! was expected.

use thiserror::Error;

/// Why a bundle (or truth file) could not be read or written.
#[derive(Debug, Error)]
pub enum BundleError {
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file or directory.
        path: String,
        /// What the operating system said.
        #[source]
        source: std::io::Error,
    },
    /// A JSON file does not parse.
    #[error("{file}: invalid JSON at line {line}, column {column}: {message}")]
    Json {
        /// The file.
        file: String,
        /// 1-based line.
        line: usize,
        /// 1-based column.
        column: usize,
        /// What the parser said.
        message: String,
    },
    /// A file parses but a field in it (or a frame file) is not what the format says.
    #[error("{file}: {field}: {message}")]
    Invalid {
        /// The file that holds the problem.
        file: String,
        /// The field, in JSON path notation (`frames[3].pose`), or the frame for frame files.
        field: String,
        /// What was wrong: what was expected and what was found.
        message: String,
    },
}

impl BundleError {
    /// An [`BundleError::Invalid`].
    pub fn invalid(
        file: impl Into<String>,
        field: impl Into<String>,
        message: impl Into<String>,
    ) -> Self {
        Self::Invalid {
            file: file.into(),
            field: field.into(),
            message: message.into(),
        }
    }

    /// An [`BundleError::Io`].
    pub fn io(path: impl Into<String>, source: std::io::Error) -> Self {
        Self::Io {
            path: path.into(),
            source,
        }
    }

    /// The JSON error of `file`, with its position.
    pub fn json(file: impl Into<String>, err: &serde_json::Error) -> Self {
        Self::Json {
            file: file.into(),
            line: err.line(),
            column: err.column(),
            message: err.to_string(),
        }
    }
}

/// Results of bundle operations.
pub type Result<T> = std::result::Result<T, BundleError>;
