//! `Sequence`, `SyntheticSequence`, `load_sequence` and `write_synthetic_tum`: the dataset
//! loaders (`dataset` crate, plus `synthetic:` from `synth::open_sequence`) on numpy arrays.
//!
//! A Python `Sequence` is a view (a frame range) of a shared Rust `dataset::Sequence`, so
//! `truncated` is cheap and leaves the original usable. Frames are decoded (or rendered) on
//! demand with the GIL released.

use std::ops::Range;
use std::path::PathBuf;
use std::sync::Arc;

use dataset::SpecOptions;
use nalgebra::Isometry3;
use numpy::ndarray::Array2;
use numpy::{PyArray1, PyArray2, PyArray3};
use pyo3::exceptions::{PyIndexError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::{arrays, errors};

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<Sequence>()?;
    m.add_class::<SyntheticSequence>()?;
    m.add_class::<SequenceIterator>()?;
    m.add_function(wrap_pyfunction!(load_sequence, m)?)?;
    m.add_function(wrap_pyfunction!(write_synthetic_tum, m)?)?;
    Ok(())
}

/// The camera as a dict `{fx, fy, cx, cy, width, height, k1, k2, p1, p2, k3}`.
pub fn camera_dict<'py>(
    py: Python<'py>,
    camera: &geometry::PinholeCamera,
) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("fx", camera.fx)?;
    d.set_item("fy", camera.fy)?;
    d.set_item("cx", camera.cx)?;
    d.set_item("cy", camera.cy)?;
    d.set_item("width", camera.width)?;
    d.set_item("height", camera.height)?;
    let k = &camera.distortion;
    for (name, value) in [
        ("k1", k.k1),
        ("k2", k.k2),
        ("p1", k.p1),
        ("p2", k.p2),
        ("k3", k.k3),
    ] {
        d.set_item(name, value)?;
    }
    Ok(d)
}

/// A sequence of grey frames with its camera, timestamps and (where the dataset has it)
/// ground truth, opened by `edgeslam2.load_sequence`. Frames are decoded when asked for.
///
/// `len(seq)` frames; `seq.frame(i)` is a uint8 (H, W) array; iterating yields
/// `(timestamp, image)`; `seq.truncated(start, stop)` is frames `start..stop` renumbered from 0.
#[pyclass(module = "edgeslam2", name = "Sequence", subclass, frozen)]
pub struct Sequence {
    inner: Arc<dataset::Sequence>,
    /// The frames of `inner` this view covers.
    range: Range<usize>,
}

impl Sequence {
    fn new(inner: dataset::Sequence) -> Self {
        let range = 0..inner.len();
        Self {
            inner: Arc::new(inner),
            range,
        }
    }

    fn len(&self) -> usize {
        self.range.len()
    }

    /// Index into `inner` of frame `index` of this view (negative counts from the end).
    fn resolve(&self, index: isize) -> PyResult<usize> {
        let len = self.len();
        let resolved = if index < 0 {
            len.checked_sub(index.unsigned_abs())
        } else {
            Some(index.unsigned_abs()).filter(|&i| i < len)
        };
        resolved.map(|i| self.range.start + i).ok_or_else(|| {
            PyIndexError::new_err(format!(
                "frame {index} out of range: sequence {} has {len} frames",
                self.inner.name
            ))
        })
    }

    fn ground_truth_poses(&self) -> Option<&[Option<Isometry3<f64>>]> {
        let gt = &self.inner.ground_truth;
        (!gt.is_empty()).then(|| &gt[self.range.clone()])
    }

    fn sub_range(&self, start: isize, stop: isize) -> PyResult<Range<usize>> {
        let bad = || {
            PyValueError::new_err(format!(
                "frame range {start}..{stop} is not inside 0..{} of sequence {}",
                self.len(),
                self.inner.name
            ))
        };
        let (Ok(first), Ok(end)) = (usize::try_from(start), usize::try_from(stop)) else {
            return Err(bad());
        };
        if first > end || end > self.len() {
            return Err(bad());
        }
        Ok(self.range.start + first..self.range.start + end)
    }

    fn decode<'py>(
        &self,
        py: Python<'py>,
        in_inner: usize,
    ) -> PyResult<(f64, Bound<'py, PyArray2<u8>>)> {
        let frame = py
            .detach(|| self.inner.frame(in_inner))
            .map_err(errors::dataset)?;
        let (width, height) = frame.image.dimensions();
        let pixels =
            Array2::from_shape_vec((height as usize, width as usize), frame.image.into_raw())
                .map_err(errors::value)?;
        Ok((frame.timestamp, PyArray2::from_owned_array(py, pixels)))
    }
}

#[pymethods]
impl Sequence {
    fn __len__(&self) -> usize {
        self.len()
    }

    /// `kind:folder`, e.g. `kitti:07`, `synthetic:warehouse-loop`.
    #[getter]
    fn name(&self) -> &str {
        &self.inner.name
    }

    /// The camera as a dict `{fx, fy, cx, cy, width, height, k1, k2, p1, p2, k3}` (pixels;
    /// radial-tangential distortion), accepted as is by `edgeslam2.Tracker`.
    #[getter]
    fn camera<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        camera_dict(py, &self.inner.camera)
    }

    /// Nominal frame rate from the dataset's metadata (Hz), or None when it states none.
    #[getter]
    fn frame_rate_hz(&self) -> Option<f64> {
        self.inner.frame_rate_hz
    }

    /// float64 (N,) frame timestamps, as the dataset writes them (seconds; ICL-NUIM: frame
    /// indices).
    #[getter]
    fn timestamps<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        PyArray1::from_slice(py, &self.inner.timestamps[self.range.clone()])
    }

    /// float64 (N, 4, 4) `world_from_camera` per frame, NaN-filled for frames without a
    /// ground-truth pose; None when the dataset has no ground truth.
    #[getter]
    fn ground_truth<'py>(&self, py: Python<'py>) -> Option<Bound<'py, PyArray3<f64>>> {
        self.ground_truth_poses()
            .map(|poses| arrays::poses_array(py, poses))
    }

    /// Frame `index` (negative counts from the end) as a uint8 (H, W) array. IndexError when
    /// out of range; ValueError / OSError when the image cannot be read.
    fn frame<'py>(&self, py: Python<'py>, index: isize) -> PyResult<Bound<'py, PyArray2<u8>>> {
        let in_inner = self.resolve(index)?;
        Ok(self.decode(py, in_inner)?.1)
    }

    /// Frames `start..stop` as a new sequence, renumbered from 0 (timestamps kept). The
    /// original stays usable; both share the decoder.
    fn truncated(slf: &Bound<'_, Self>, start: isize, stop: isize) -> PyResult<Py<PyAny>> {
        let this = slf.get();
        let view = Sequence {
            inner: Arc::clone(&this.inner),
            range: this.sub_range(start, stop)?,
        };
        let py = slf.py();
        match slf.cast::<SyntheticSequence>() {
            Ok(synthetic) => {
                let extra = SyntheticSequence {
                    synthetic: Arc::clone(&synthetic.get().synthetic),
                };
                let init = PyClassInitializer::from(view).add_subclass(extra);
                Ok(Py::new(py, init)?.into_any())
            }
            Err(_) => Ok(Py::new(py, view)?.into_any()),
        }
    }

    fn __iter__(slf: &Bound<'_, Self>) -> SequenceIterator {
        SequenceIterator {
            sequence: slf.clone().unbind(),
            next: 0,
        }
    }

    fn __repr__(&self) -> String {
        let c = &self.inner.camera;
        format!(
            "<edgeslam2.Sequence {} ({} frames, {}x{}, ground truth: {})>",
            self.inner.name,
            self.len(),
            c.width,
            c.height,
            if self.ground_truth_poses().is_some() {
                "yes"
            } else {
                "no"
            }
        )
    }
}

/// Iterator over a sequence's frames: yields `(timestamp, uint8 (H, W) image)`.
#[pyclass(module = "edgeslam2")]
pub struct SequenceIterator {
    sequence: Py<Sequence>,
    next: usize,
}

#[pymethods]
impl SequenceIterator {
    fn __iter__(slf: PyRef<'_, Self>) -> PyRef<'_, Self> {
        slf
    }

    fn __next__<'py>(
        &mut self,
        py: Python<'py>,
    ) -> PyResult<Option<(f64, Bound<'py, PyArray2<u8>>)>> {
        let sequence = self.sequence.get();
        if self.next >= sequence.len() {
            return Ok(None);
        }
        let in_inner = sequence.range.start + self.next;
        self.next += 1;
        sequence.decode(py, in_inner).map(Some)
    }

    fn __length_hint__(&self) -> usize {
        self.sequence.get().len().saturating_sub(self.next)
    }
}

/// A synthetic sequence (`edgeslam2.synthetic`, or `load_sequence("synthetic:…")`): a
/// `Sequence` with exact ground truth, plus the generator's own facts about its path.
#[pyclass(module = "edgeslam2", name = "SyntheticSequence", extends = Sequence, frozen)]
pub struct SyntheticSequence {
    synthetic: Arc<synth::SyntheticSequence>,
}

fn base<'a>(slf: &'a Bound<'_, SyntheticSequence>) -> &'a Sequence {
    slf.as_super().get()
}

#[pymethods]
impl SyntheticSequence {
    /// The canonical spec, e.g. `warehouse-loop?frames=150` (only non-default options).
    #[getter]
    fn spec(&self) -> String {
        self.synthetic.spec().to_string()
    }

    /// Length of the ground-truth path over this sequence's frames (m).
    #[getter]
    fn path_length(slf: &Bound<'_, Self>) -> f64 {
        let view = base(slf);
        let synthetic = &slf.get().synthetic;
        view.range
            .clone()
            .zip(view.range.clone().skip(1))
            .map(|(a, b)| {
                (synthetic.world_from_camera(b).translation.vector
                    - synthetic.world_from_camera(a).translation.vector)
                    .norm()
            })
            .sum()
    }

    /// `(revisit frame, first-pass frame)` pairs where the path passes over an earlier part
    /// again (both inside this sequence, in its frame numbers); empty for drives and agents.
    #[getter]
    fn revisits(slf: &Bound<'_, Self>) -> Vec<(usize, usize)> {
        let range = base(slf).range.clone();
        slf.get()
            .synthetic
            .revisits()
            .into_iter()
            .filter(|(revisit, first)| range.contains(revisit) && range.contains(first))
            .map(|(revisit, first)| (revisit - range.start, first - range.start))
            .collect()
    }

    /// The exact `world_from_camera` of frame `index` as a float64 (4, 4) array.
    fn world_from_camera<'py>(
        slf: &Bound<'py, Self>,
        index: isize,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let in_inner = base(slf).resolve(index)?;
        let pose = slf.get().synthetic.world_from_camera(in_inner);
        Ok(arrays::pose_array(slf.py(), &pose))
    }

    /// The renderer's metric depth of frame `index` (z along the optical axis, metres) as a
    /// float32 (H, W) array, inf where no surface is: the keyframe depth `DirectTracker` takes.
    fn depth<'py>(slf: &Bound<'py, Self>, index: isize) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let in_inner = base(slf).resolve(index)?;
        let synthetic = slf.get().synthetic.clone();
        let depth = slf.py().detach(|| synthetic.render_depth(in_inner));
        let (width, height) = depth.dimensions();
        let values = Array2::from_shape_vec((height as usize, width as usize), depth.into_raw())
            .map_err(errors::value)?;
        Ok(PyArray2::from_owned_array(slf.py(), values))
    }

    fn __repr__(slf: &Bound<'_, Self>) -> String {
        let view = base(slf);
        format!(
            "<edgeslam2.SyntheticSequence {} ({} frames, {}x{} at {} fps)>",
            view.inner.name,
            view.len(),
            view.inner.camera.width,
            view.inner.camera.height,
            slf.get().synthetic.frame_rate_hz()
        )
    }
}

const SYNTHETIC_PREFIX: &str = "synthetic:";

fn synthetic_spec(text: &str) -> PyResult<synth::SyntheticSpec> {
    let rest = text.strip_prefix(SYNTHETIC_PREFIX).unwrap_or(text);
    rest.parse().map_err(|e: synth::SynthError| {
        errors::dataset(dataset::DatasetError::BadSpec {
            spec: format!("{SYNTHETIC_PREFIX}{rest}"),
            why: e.to_string(),
        })
    })
}

/// Opens a sequence spec: `synthetic:<scene>-<trajectory>[?options]`, `tum:PATH`,
/// `euroc:PATH`, `kitti:PATH` or `images:PATH`. `calibration` (tum, images),
/// `ground_truth` (tum, kitti) and `fps` (images) override what the folder says; an option
/// that does not apply to the kind is a ValueError. Missing files raise FileNotFoundError.
#[pyfunction]
#[pyo3(signature = (spec, calibration=None, ground_truth=None, fps=None))]
fn load_sequence(
    py: Python<'_>,
    spec: &str,
    calibration: Option<PathBuf>,
    ground_truth: Option<PathBuf>,
    fps: Option<f64>,
) -> PyResult<Py<PyAny>> {
    let options = SpecOptions {
        calibration,
        ground_truth,
        frame_rate_hz: fps,
    };
    let is_synthetic = spec.trim_start().starts_with(SYNTHETIC_PREFIX);
    let (sequence, synthetic) = py.detach(|| -> PyResult<_> {
        let sequence = synth::open_sequence(spec, &options).map_err(errors::dataset)?;
        // The generator's own view, for the path facts (it shares the scene with the one
        // inside `sequence`; building it costs the trajectory spline only).
        let synthetic = if is_synthetic {
            let parsed = synthetic_spec(spec.trim_start())?;
            Some(synth::SyntheticSequence::new(&parsed).map_err(errors::synth)?)
        } else {
            None
        };
        Ok((sequence, synthetic))
    })?;
    let view = Sequence::new(sequence);
    match synthetic {
        Some(synthetic) => {
            let init = PyClassInitializer::from(view).add_subclass(SyntheticSequence {
                synthetic: Arc::new(synthetic),
            });
            Ok(Py::new(py, init)?.into_any())
        }
        None => Ok(Py::new(py, view)?.into_any()),
    }
}

/// Renders a synthetic spec to `directory` in the TUM RGB-D layout (`rgb/NNNNNN.png`,
/// `rgb.txt`, `groundtruth.txt`, `camera.yaml`, `synthetic.txt`), readable back with
/// `load_sequence("tum:" + directory)`.
#[pyfunction]
fn write_synthetic_tum(py: Python<'_>, spec: &str, directory: PathBuf) -> PyResult<()> {
    let parsed = synthetic_spec(spec)?;
    py.detach(|| {
        let sequence = synth::SyntheticSequence::new(&parsed).map_err(errors::synth)?;
        sequence.write_tum(&directory).map_err(errors::synth)
    })
}
