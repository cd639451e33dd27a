//! Typed errors of the codec.

use thiserror::Error;

/// A submap that cannot be put on the wire as given.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum ModelError {
    /// Two keyframes or two map points share an id.
    #[error("duplicate {what} id {id}")]
    DuplicateId { what: &'static str, id: u64 },
    /// A feature names a map point that is not part of the submap.
    #[error(
        "keyframe {keyframe_id} feature {feature_index} observes map point {point_id}, which is not in the submap"
    )]
    UnknownPoint {
        keyframe_id: u64,
        feature_index: usize,
        point_id: u64,
    },
    /// A keyframe has two features observing the same map point.
    #[error("keyframe {keyframe_id} observes map point {point_id} twice")]
    DuplicateObservation { keyframe_id: u64, point_id: u64 },
}

/// Encoding failures.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum EncodeError {
    #[error(transparent)]
    Model(#[from] ModelError),
    /// A value does not fit the quantisation grid (|value / step| must stay below 2^31).
    #[error("{field} value {value} does not fit a quantisation step of {step}")]
    QuantisationRange {
        field: &'static str,
        value: f64,
        step: f64,
    },
    /// A quantisation step that is not finite and positive.
    #[error("quantisation step for {field} must be finite and > 0, got {step}")]
    InvalidStep { field: &'static str, step: f64 },
    /// The submap has more elements than the format can count (2^32 - 1 per kind).
    #[error("too many {what}: {count}")]
    TooLarge { what: &'static str, count: usize },
    /// The entropy coder refused a symbol; cannot happen with the models of this crate.
    #[error("entropy coder failed in section {section}")]
    EntropyCoder { section: &'static str },
    /// Trimming LP failed to solve.
    #[error("trimming LP: {0}")]
    Lp(String),
}

/// What went wrong while decoding.
#[derive(Debug, Error, Clone, PartialEq, Eq)]
pub enum DecodeErrorKind {
    #[error("input ends early (needed {needed} more bytes)")]
    Truncated { needed: usize },
    #[error("not a map_codec container (bad magic)")]
    BadMagic,
    #[error("unsupported format version {0}")]
    UnsupportedVersion(u16),
    #[error("checksum mismatch (stored {stored:#010x}, computed {computed:#010x})")]
    ChecksumMismatch { stored: u32, computed: u32 },
    #[error("section table: {0}")]
    BadSectionTable(&'static str),
    #[error("required section missing")]
    MissingSection,
    #[error("varint longer than 10 bytes or overflowing 64 bits")]
    BadVarint,
    #[error("value {value} out of range for {field}")]
    OutOfRange { field: &'static str, value: u64 },
    #[error(
        "declared counts need about {needed} bytes of memory; {allowed} allowed for this input size"
    )]
    TooLarge { needed: u64, allowed: u64 },
    #[error("entropy-coded data is invalid")]
    InvalidEntropyData,
    #[error("{0} trailing bytes after the last field")]
    TrailingBytes(usize),
    #[error("observation tree of a map point is not a tree")]
    BadTree,
    #[error("ids are not strictly increasing")]
    UnsortedIds,
    #[error("inconsistent counts: {0}")]
    Inconsistent(&'static str),
}

/// A decoding failure, naming the section and the byte offset (from the start of the input)
/// where it was detected. For entropy-coded sections the offset is the section start.
#[derive(Debug, Error, Clone, PartialEq, Eq)]
#[error("map_codec decode error in section {section} at byte {offset}: {kind}")]
pub struct DecodeError {
    pub section: &'static str,
    pub offset: usize,
    pub kind: DecodeErrorKind,
}
