//! Rust errors as Python exceptions, keeping the Rust error text: a missing file is
//! `FileNotFoundError`, another I/O failure `OSError`, a frame index past the end `IndexError`,
//! a broken pipeline thread `RuntimeError`, and bad input of any other kind `ValueError`.

use dataset::DatasetError;
use geometry::CalibrationError;
use pyo3::PyErr;
use pyo3::exceptions::{
    PyFileNotFoundError, PyIndexError, PyOSError, PyRuntimeError, PyValueError,
};
use slam::SlamError;

fn io_error(error: &std::io::Error, text: String) -> PyErr {
    if error.kind() == std::io::ErrorKind::NotFound {
        PyFileNotFoundError::new_err(text)
    } else {
        PyOSError::new_err(text)
    }
}

pub fn calibration(error: CalibrationError) -> PyErr {
    let text = error.to_string();
    match &error {
        CalibrationError::Io { source, .. } => io_error(source, text),
        _ => PyValueError::new_err(text),
    }
}

pub fn dataset(error: DatasetError) -> PyErr {
    let text = error.to_string();
    match &error {
        DatasetError::MissingFile { .. }
        | DatasetError::ListedImageMissing { .. }
        | DatasetError::NoCalibration { .. } => PyFileNotFoundError::new_err(text),
        DatasetError::Io { source, .. } => io_error(source, text),
        DatasetError::Calibration(CalibrationError::Io { source, .. }) => io_error(source, text),
        DatasetError::FrameOutOfRange { .. } => PyIndexError::new_err(text),
        _ => PyValueError::new_err(text),
    }
}

pub fn synth(error: synth::SynthError) -> PyErr {
    let text = error.to_string();
    match &error {
        synth::SynthError::Io { source, .. } => io_error(source, text),
        // Encoding a rendered frame cannot fail on its own: this is the file system refusing.
        synth::SynthError::Image { .. } => PyOSError::new_err(text),
        _ => PyValueError::new_err(text),
    }
}

pub fn eval(error: eval::EvalError) -> PyErr {
    let text = error.to_string();
    match &error {
        eval::EvalError::Io { source, .. } => io_error(source, text),
        _ => PyValueError::new_err(text),
    }
}

pub fn slam(error: SlamError) -> PyErr {
    let text = error.to_string();
    match &error {
        SlamError::Tracker(_) => PyValueError::new_err(text),
        SlamError::Mapping(_) | SlamError::MappingThread(_) => PyRuntimeError::new_err(text),
    }
}

pub fn value(error: impl std::fmt::Display) -> PyErr {
    PyValueError::new_err(error.to_string())
}
