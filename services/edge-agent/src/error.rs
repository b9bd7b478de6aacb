//! What can stop the agent. Each error says what failed and, where the scan is kept, where.

use crate::source::SourceError;
use crate::spool::SpoolError;

/// Why the agent stopped.
#[derive(Debug, thiserror::Error)]
pub enum AgentError {
    /// The settings are invalid.
    #[error("invalid agent settings: {0}")]
    Config(String),
    /// The source failed.
    #[error(transparent)]
    Source(#[from] SourceError),
    /// The spool failed.
    #[error(transparent)]
    Spool(#[from] SpoolError),
    /// Frame encoding failed.
    #[error("frame {index}: encoding: {message}")]
    Encode {
        /// The frame.
        index: u32,
        /// The codec's message.
        message: String,
    },
    /// The ingest address or certificate is unusable.
    #[error("ingest {url}: {message}")]
    Endpoint {
        /// The address.
        url: String,
        /// What was wrong.
        message: String,
    },
    /// Ingest refused a call; retrying would not help.
    #[error("ingest refused {call} for scan {key}: {code:?}: {message}")]
    Refused {
        /// The call.
        call: &'static str,
        /// The scan's key.
        key: String,
        /// The status code.
        code: tonic::Code,
        /// The status message.
        message: String,
    },
    /// Ingest refused a frame.
    #[error("ingest refused frame {index} of scan {key}: {code:?}: {message}")]
    FrameRefused {
        /// The scan's key.
        key: String,
        /// The frame.
        index: u32,
        /// The status code.
        code: tonic::Code,
        /// Why.
        message: String,
    },
    /// Ingest holds a frame that differs from the spooled one.
    #[error(
        "scan {key}: ingest holds frame {index} with checksum {server}, the spool's is {spooled}"
    )]
    Mismatch {
        /// The scan's key.
        key: String,
        /// The frame.
        index: u32,
        /// The server's checksum.
        server: String,
        /// The spool's checksum.
        spooled: String,
    },
    /// The retries were spent.
    #[error(
        "ingest {url} failed {attempts} times in a row ({last}); scan {key} stays in the spool at {spool}, and the next run of the agent with that spool uploads it"
    )]
    GaveUp {
        /// The address.
        url: String,
        /// The scan's key.
        key: String,
        /// Attempts made.
        attempts: u32,
        /// The last failure.
        last: String,
        /// The spool directory.
        spool: String,
    },
    /// A background task failed.
    #[error("agent task: {0}")]
    Task(String),
}
