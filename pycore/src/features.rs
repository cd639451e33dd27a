//! `edgeslam2.features`: ORB extraction and Hamming matching (`features` crate) on numpy arrays,
//! in shapes that drop into code written for `cv2.ORB_create().detectAndCompute` and
//! `cv2.BFMatcher(cv2.NORM_HAMMING)`:
//!
//! * `extract(gray, n_features=1000, scale_factor=1.2, n_levels=8, fast_threshold=20,
//!   min_fast_threshold=7, adaptive=True)` → `(keypoints float32 (N, 5) [x, y, size, angle,
//!   octave], descriptors uint8 (N, 32))`; `gray` is a uint8 (H, W) array, read without a copy
//!   when its rows are contiguous.
//! * `match(d1, d2, ratio=0.8, cross_check=False, max_distance=256)` → int32 (M, 3)
//!   `[query index, train index, Hamming distance]` (cv2's `DMatch.queryIdx/trainIdx/distance`).
//!
//! The GIL is released while Rust works.

use std::cell::RefCell;

use features::matching::{MatchConfig, match_descriptors};
use features::{Descriptor, GrayView, OrbConfig, OrbExtractor};
use numpy::ndarray::Array2;
use numpy::{PyArray2, PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

/// Registers the `features` submodule on the native module.
pub fn register(parent: &Bound<'_, PyModule>) -> PyResult<()> {
    let m = PyModule::new(parent.py(), "features")?;
    m.add_function(wrap_pyfunction!(extract, &m)?)?;
    m.add_function(wrap_pyfunction!(match_descriptors_py, &m)?)?;
    parent.add_submodule(&m)?;
    Ok(())
}

thread_local! {
    /// The last extractor of this thread, reused while the settings stay the same (it owns the
    /// pyramid buffers).
    static EXTRACTOR: RefCell<Option<OrbExtractor>> = const { RefCell::new(None) };
}

type KeypointsAndDescriptors<'py> = (Bound<'py, PyArray2<f32>>, Bound<'py, PyArray2<u8>>);

#[pyfunction]
#[pyo3(signature = (gray, n_features=1000, scale_factor=1.2, n_levels=8, fast_threshold=20,
                    min_fast_threshold=7, adaptive=true))]
#[allow(clippy::too_many_arguments)]
fn extract<'py>(
    py: Python<'py>,
    gray: PyReadonlyArray2<'py, u8>,
    n_features: usize,
    scale_factor: f32,
    n_levels: usize,
    fast_threshold: u8,
    min_fast_threshold: u8,
    adaptive: bool,
) -> PyResult<KeypointsAndDescriptors<'py>> {
    let shape = gray.shape();
    let (height, width) = (shape[0], shape[1]);
    let mut config = OrbConfig {
        n_features,
        scale_factor,
        n_levels,
        fast_threshold,
        min_fast_threshold,
        ..OrbConfig::default()
    };
    if !adaptive {
        config.adaptive = None;
    }
    config
        .validate()
        .map_err(|e| PyValueError::new_err(e.to_string()))?;
    // Zero-copy for C-contiguous arrays (a frame, or a numpy view of one); anything else is
    // copied once into packed rows.
    let copied;
    let data: &[u8] = match gray.as_slice() {
        Ok(s) => s,
        Err(_) => {
            copied = gray
                .as_array()
                .as_standard_layout()
                .into_owned()
                .into_raw_vec_and_offset()
                .0;
            &copied
        }
    };
    let stride = width;
    let view = GrayView::with_stride(data, width, height, stride)
        .map_err(|e| PyValueError::new_err(e.to_string()))?;
    let features = py
        .detach(|| {
            EXTRACTOR.with(|cell| {
                let mut slot = cell.borrow_mut();
                let reuse = slot.as_ref().is_some_and(|ex| ex.config() == &config);
                if !reuse {
                    *slot = Some(OrbExtractor::new(config.clone())?);
                }
                match slot.as_mut() {
                    Some(ex) => ex.extract(view, None),
                    None => unreachable!("set just above"),
                }
            })
        })
        .map_err(|e| PyValueError::new_err(e.to_string()))?;
    let n = features.len();
    let mut kp = Array2::<f32>::zeros((n, 5));
    for (mut row, k) in kp.rows_mut().into_iter().zip(&features.keypoints) {
        row[0] = k.x;
        row[1] = k.y;
        row[2] = k.size;
        row[3] = k.angle;
        row[4] = k.octave as f32;
    }
    let desc = Array2::from_shape_vec((n, 32), features.descriptors.concat())
        .map_err(|e| PyValueError::new_err(e.to_string()))?;
    Ok((
        PyArray2::from_owned_array(py, kp),
        PyArray2::from_owned_array(py, desc),
    ))
}

fn descriptors_of(array: &PyReadonlyArray2<'_, u8>, name: &str) -> PyResult<Vec<Descriptor>> {
    let shape = array.shape();
    if shape[1] != 32 {
        return Err(PyValueError::new_err(format!(
            "{name}: expected uint8 (N, 32) ORB descriptors, got (N, {})",
            shape[1]
        )));
    }
    let view = array.as_array();
    Ok(view
        .rows()
        .into_iter()
        .map(|r| std::array::from_fn(|i| r[i]))
        .collect())
}

#[pyfunction]
#[pyo3(name = "match", signature = (d1, d2, ratio=0.8, cross_check=false, max_distance=256))]
fn match_descriptors_py<'py>(
    py: Python<'py>,
    d1: PyReadonlyArray2<'py, u8>,
    d2: PyReadonlyArray2<'py, u8>,
    ratio: f32,
    cross_check: bool,
    max_distance: u32,
) -> PyResult<Bound<'py, PyArray2<i32>>> {
    if !(ratio > 0.0 && ratio <= 1.0) {
        return Err(PyValueError::new_err(format!(
            "ratio {ratio} is not in (0, 1]"
        )));
    }
    let (a, b) = (descriptors_of(&d1, "d1")?, descriptors_of(&d2, "d2")?);
    let config = MatchConfig {
        ratio,
        cross_check,
        max_distance,
    };
    let matches = py.detach(|| match_descriptors(&a, &b, &config));
    let mut out = Array2::<i32>::zeros((matches.len(), 3));
    for (mut row, m) in out.rows_mut().into_iter().zip(&matches) {
        row[0] = m.query as i32;
        row[1] = m.train as i32;
        row[2] = m.distance as i32;
    }
    Ok(PyArray2::from_owned_array(py, out))
}
