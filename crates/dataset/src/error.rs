//! The one error type of the crate. Every variant that comes from a file names it (and the line,
//! where there is one), so a user can open the file and fix it.

use std::path::PathBuf;

use geometry::CalibrationError;

/// Errors from opening a sequence or loading its frames.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    /// A file or folder the layout requires does not exist.
    #[error("{what} not found: {path}")]
    MissingFile { path: PathBuf, what: &'static str },

    /// An image named by an index file (rgb.txt, data.csv) does not exist.
    #[error("{listed_in}:{line}: image {path} does not exist")]
    ListedImageMissing {
        path: PathBuf,
        listed_in: PathBuf,
        line: usize,
    },

    /// Any other I/O failure.
    #[error("cannot read {path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },

    /// A line of a text file that does not have the expected shape.
    #[error("{path}:{line}: {message}")]
    Malformed {
        path: PathBuf,
        line: usize,
        message: String,
    },

    /// Two parts of a layout disagree on the number of frames.
    #[error("{left} has {left_count} {left_unit} but {right} has {right_count} {right_unit}")]
    CountMismatch {
        left: PathBuf,
        left_count: usize,
        left_unit: &'static str,
        right: PathBuf,
        right_count: usize,
        right_unit: &'static str,
    },

    /// [`crate::Sequence::new`] was given per-frame vectors of different lengths.
    #[error("sequence {name}: {expected} timestamps but {found} {what}")]
    LengthMismatch {
        name: String,
        what: &'static str,
        expected: usize,
        found: usize,
    },

    /// Frame timestamps must be finite and strictly increasing.
    #[error(
        "sequence {name}: timestamp {current} of frame {index} is not after the previous one ({previous})"
    )]
    TimestampsNotIncreasing {
        name: String,
        index: usize,
        previous: f64,
        current: f64,
    },

    /// Two images of a folder whose names give the same timestamp (`1.png`, `01.png`).
    #[error("{first} and {second} have the same timestamp {stamp}")]
    SameTimestamp {
        first: PathBuf,
        second: PathBuf,
        stamp: f64,
    },

    /// An image file that is corrupt, truncated or in a format we cannot read.
    #[error("cannot decode image {path}: {source}")]
    ImageDecode {
        path: PathBuf,
        #[source]
        source: image::ImageError,
    },

    /// An image whose size differs from the camera's.
    #[error("{frame} is {found_width}x{found_height} but the camera is {width}x{height}")]
    ImageSize {
        frame: String,
        found_width: u32,
        found_height: u32,
        width: u32,
        height: u32,
    },

    /// A calibration file that is missing a field, has a bad value, or an unsupported model.
    #[error(transparent)]
    Calibration(#[from] CalibrationError),

    /// A folder without any of the calibration files we look for.
    #[error("no calibration in {dir}: looked for {tried} (or pass one explicitly)")]
    NoCalibration { dir: PathBuf, tried: String },

    /// A folder without images.
    #[error("no images in {dir}")]
    NoImages { dir: PathBuf },

    /// File names are not timestamps and no frame rate is known.
    #[error(
        "{dir}: image names are not all numbers, so timestamps need a frame rate (none given, none in the calibration)"
    )]
    NoFrameRate { dir: PathBuf },

    /// `frame(index)` past the end.
    #[error("frame {index} out of range: sequence {name} has {len} frames")]
    FrameOutOfRange {
        name: String,
        index: usize,
        len: usize,
    },

    /// `truncated(range)` with a range outside the sequence.
    #[error("frame range {start}..{end} is not inside 0..{len} of sequence {name}")]
    BadRange {
        name: String,
        start: usize,
        end: usize,
        len: usize,
    },

    /// A `kind:PATH` spec whose kind we do not know.
    #[error("unknown sequence kind `{kind}` in `{spec}` (known kinds: {known})")]
    UnknownKind {
        spec: String,
        kind: String,
        known: String,
    },

    /// An error from a kind outside this crate (see [`crate::SpecKind`]) or a custom
    /// [`crate::FrameSource`].
    #[error("{kind}: {source}")]
    Extension {
        kind: &'static str,
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },

    /// A spec that cannot be read at all, or an option that does not apply to its kind.
    #[error("bad sequence spec `{spec}`: {why}")]
    BadSpec { spec: String, why: String },
}

impl DatasetError {
    /// Maps an I/O error to [`DatasetError::MissingFile`] when the file is absent.
    pub(crate) fn from_io(
        path: &std::path::Path,
        what: &'static str,
        source: std::io::Error,
    ) -> Self {
        if source.kind() == std::io::ErrorKind::NotFound {
            Self::MissingFile {
                path: path.to_path_buf(),
                what,
            }
        } else {
            Self::Io {
                path: path.to_path_buf(),
                source,
            }
        }
    }

    pub(crate) fn malformed(
        path: &std::path::Path,
        line: usize,
        message: impl Into<String>,
    ) -> Self {
        Self::Malformed {
            path: path.to_path_buf(),
            line,
            message: message.into(),
        }
    }
}
