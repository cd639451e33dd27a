use std::path::PathBuf;

use map::MapError;

/// Errors of local mapping. A map error means a bug or a message that does not fit the map
/// (e.g. a keyframe id sent twice); the map is left consistent either way.
#[derive(Debug, thiserror::Error)]
pub enum LocalMappingError {
    /// A keyframe arrived before the initial map (or after a reset).
    #[error("keyframe {0} arrived before any initial map")]
    NotInitialised(map::KeyframeId),
    /// A map operation failed.
    #[error(transparent)]
    Map(#[from] MapError),
    /// The local bundle adjustment could not be set up or solved.
    #[error("local BA at keyframe {keyframe}: {source}")]
    Ba {
        keyframe: map::KeyframeId,
        #[source]
        source: ba::BaError,
    },
    /// A local-BA window could not be written to the dump directory.
    #[error("cannot dump the local-BA window to {path}: {source}")]
    WindowDump {
        path: PathBuf,
        #[source]
        source: ba::BaError,
    },
    /// A setting out of range.
    #[error("bad local-mapping setting `{field}`: {reason}")]
    BadSetting { field: &'static str, reason: String },
    /// `bow_triangulation` asked for the embedded default vocabulary and it did not decode.
    #[error("the default vocabulary for BoW triangulation: {0}")]
    Vocabulary(#[from] features::bow::VocabularyError),
}
