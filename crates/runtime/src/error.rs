//! The crate's error type.

use std::path::PathBuf;

/// Errors of the multi-process mobile side.
#[derive(Debug, thiserror::Error)]
pub enum RuntimeError {
    /// The device-local IPC failed (shared memory, iceoryx2, a message that does not decode).
    #[error(transparent)]
    Ipc(#[from] ipc::IpcError),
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
    /// A CPU budget (`--cpu-budget`) cannot be set up: no cgroup CPU controller, not root, …
    #[error("cpu budget: {0}")]
    Budget(String),
    /// A role failed in a way that stops the run.
    #[error("{role}: {why}")]
    Role { role: &'static str, why: String },
}

impl RuntimeError {
    pub fn os(what: impl Into<String>) -> Self {
        Self::Os {
            what: what.into(),
            source: std::io::Error::last_os_error(),
        }
    }
}

impl From<ipc::wire::WireError> for RuntimeError {
    fn from(e: ipc::wire::WireError) -> Self {
        Self::Ipc(e.into())
    }
}
