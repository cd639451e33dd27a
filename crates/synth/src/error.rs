//! The crate's one error type.

use std::path::PathBuf;

/// Errors from parsing a spec, building a sequence or writing it to disk.
#[derive(Debug, thiserror::Error)]
pub enum SynthError {
    /// The spec string is not `<scene>-<trajectory>[?key=value&...]`.
    #[error(
        "synthetic spec `{spec}`: {why} (expected `<scene>-<trajectory>[?key=value&...]`, e.g. `warehouse-loop?frames=300`)"
    )]
    Malformed { spec: String, why: String },
    /// The scene name is not one we build.
    #[error("unknown synthetic scene `{name}` (valid: {valid})")]
    UnknownScene { name: String, valid: String },
    /// The trajectory name is not one we generate.
    #[error("unknown synthetic trajectory `{name}` (valid: {valid})")]
    UnknownTrajectory { name: String, valid: String },
    /// An option after `?` that we do not know.
    #[error("unknown synthetic option `{name}` (valid: {valid})")]
    UnknownOption { name: String, valid: String },
    /// An option given twice.
    #[error("synthetic option `{name}` is given twice")]
    DuplicateOption { name: String },
    /// An option or field whose value is out of range or unparsable.
    #[error("synthetic spec field `{field}` = `{value}` is invalid: {why}")]
    Invalid {
        field: &'static str,
        value: String,
        why: String,
    },
    /// The camera built from the spec was refused by `geometry`.
    #[error("synthetic camera: {0}")]
    Camera(#[from] geometry::CalibrationError),
    /// Writing a file failed.
    #[error("cannot write {path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// Encoding an image failed.
    #[error("cannot write image {path}: {source}")]
    Image {
        path: PathBuf,
        #[source]
        source: image::ImageError,
    },
}
