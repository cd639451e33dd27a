//! The crate's error type.

use std::path::PathBuf;

/// Everything that can go wrong while reading, evaluating or writing.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A malformed line in a trajectory file (line numbers start at 1).
    #[error("{path}:{line}: {message}")]
    Parse {
        path: PathBuf,
        line: usize,
        message: String,
    },
    #[error("{path}: {source}")]
    Json {
        path: PathBuf,
        #[source]
        source: serde_json::Error,
    },
    /// Fewer associated poses than the metric needs.
    #[error(
        "only {matched} poses matched between estimate and ground truth (need at least {required}; max time difference {max_dt} s)"
    )]
    TooFewMatches {
        matched: usize,
        required: usize,
        max_dt: f64,
    },
    /// The point sets do not determine an alignment (all points equal or collinear).
    #[error("degenerate geometry: {0}")]
    Degenerate(String),
    /// Inputs that violate a precondition (lengths differ, NaN values, zero delta...).
    #[error("invalid input: {0}")]
    InvalidInput(String),
    #[error("plotting {path}: {message}")]
    Plot { path: PathBuf, message: String },
}
