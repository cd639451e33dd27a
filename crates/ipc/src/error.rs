//! The crate's error type.

use std::path::PathBuf;

use crate::wire::WireError;

/// Errors of the multi-process mobile side.
#[derive(Debug, thiserror::Error)]
pub enum IpcError {
    /// /dev/shm is missing or read-only: iceoryx2 cannot create shared memory here.
    #[error(
        "no usable shared memory: /dev/shm is missing or not writable (iceoryx2 needs it; \
         in a container run with --ipc=host or mount a tmpfs on /dev/shm), \
         or run the single-process pipeline instead"
    )]
    NoSharedMemory,
    /// An iceoryx2 call failed.
    #[error("iceoryx2: {what}: {why}")]
    Iceoryx { what: String, why: String },
    /// A message could not be decoded.
    #[error("decoding a message: {0}")]
    Wire(#[from] WireError),
    /// An option given to a role or the supervisor is wrong.
    #[error("bad option `{option}`: {why}")]
    BadOption { option: &'static str, why: String },
    /// Opening or reading the sequence.
    #[error("sequence: {0}")]
    Dataset(#[from] dataset::DatasetError),
    #[error("tracking: {0}")]
    Tracker(#[from] tracker::TrackerError),
    #[error("local mapping: {0}")]
    Mapping(#[from] local_ba::LocalMappingError),
    #[error("map: {0}")]
    Map(#[from] map::MapError),
    #[error("writing outputs: {0}")]
    Eval(#[from] eval::EvalError),
    /// A system call (affinity, scheduling, processes, files).
    #[error("{what}: {source}")]
    Os {
        what: String,
        #[source]
        source: std::io::Error,
    },
    /// A file could not be read or written.
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A role failed in a way that stops the run.
    #[error("{role}: {why}")]
    Role { role: &'static str, why: String },
}

impl IpcError {
    pub fn iceoryx(what: impl Into<String>, error: impl std::fmt::Debug) -> Self {
        Self::Iceoryx {
            what: what.into(),
            why: format!("{error:?}"),
        }
    }

    pub fn os(what: impl Into<String>) -> Self {
        Self::Os {
            what: what.into(),
            source: std::io::Error::last_os_error(),
        }
    }
}
