//! `DirectTracker` and `DirectResult`: the direct (photometric) frame-to-keyframe odometry of
//! crate `direct` fed frame by frame from Python, with the keyframe depth the caller has
//! (e.g. `SyntheticSequence.depth(i)`), the GIL released while a frame is tracked.

use std::sync::Mutex;
use std::time::Instant;

use direct::{DirectError, FrameOutcome, GrayF32, Odometry, OdometryConfig};
use geometry::PinholeCamera;
use nalgebra::Isometry3;
use numpy::{PyArray2, PyReadonlyArray2, PyUntypedArray, PyUntypedArrayMethods};
use pyo3::exceptions::{PyRuntimeError, PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::{arrays, sequence, tracking};

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<DirectTracker>()?;
    m.add_class::<DirectResult>()?;
    Ok(())
}

fn direct_error(error: DirectError) -> PyErr {
    PyValueError::new_err(error.to_string())
}

/// A metric depth image (float32 or float64 (H, W), 0 or inf where unknown) as inverse depth.
fn inverse_depth(depth: &Bound<'_, PyAny>, camera: &PinholeCamera) -> PyResult<Vec<f32>> {
    if depth.cast::<PyUntypedArray>().is_err() {
        return Err(PyTypeError::new_err(format!(
            "depth: expected a float (H, W) numpy array or None, got {}",
            depth.get_type().name()?
        )));
    }
    let values: Vec<f32> = if let Ok(a) = depth.extract::<PyReadonlyArray2<'_, f32>>() {
        check_shape(a.shape(), camera)?;
        a.as_array().iter().copied().collect()
    } else if let Ok(a) = depth.extract::<PyReadonlyArray2<'_, f64>>() {
        check_shape(a.shape(), camera)?;
        a.as_array().iter().map(|&z| z as f32).collect()
    } else {
        return Err(PyValueError::new_err(
            "depth: expected a float32 or float64 (H, W) array",
        ));
    };
    direct::inverse_depth_from_depth(&values, camera.width, camera.height).map_err(direct_error)
}

fn check_shape(shape: &[usize], camera: &PinholeCamera) -> PyResult<()> {
    if shape != [camera.height as usize, camera.width as usize] {
        return Err(PyValueError::new_err(format!(
            "depth: shape {} is not the camera's ({}, {})",
            arrays::shape_text(shape),
            camera.height,
            camera.width
        )));
    }
    Ok(())
}

struct State {
    odometry: Odometry,
    /// Whether a first keyframe exists (poses before it are unknown).
    anchored: bool,
    /// The last frame could become the keyframe (`promote`): it was tracked or needs one.
    can_promote: bool,
    keyframes: usize,
}

/// Direct (photometric) frame-to-keyframe visual odometry (crate `direct`): each frame is
/// aligned to the current keyframe by Huber-weighted Gauss–Newton on SE(3) over a 320×240 …
/// 40×30 pyramid; keyframes need a metric depth image.
///
/// `DirectTracker(calibration, *, max_keyframe_age=10, min_overlap=0.7)`: `calibration` a
/// dict `{fx, fy, cx, cy, width, height}` (e.g. `Sequence.camera`; no distortion) or a
/// calibration file. A new keyframe is asked for after `max_keyframe_age` tracked frames or
/// when fewer than `min_overlap` of its points are in view.
///
/// `track(gray, depth=None, *, pose=None)` tracks one uint8 (H, W) frame. When the frame
/// should become a keyframe (the first frame, a failed alignment, or the keyframe getting old)
/// and `depth` is given, it does; `pose` (float64 (4, 4) `world_from_camera`) places a
/// keyframe made from this frame (default: identity for the first, the estimate after).
/// Callers whose depth is expensive pass `depth=None` and call `promote(depth)` when
/// `DirectResult.wants_keyframe` says so. Depth of frames that need no keyframe is ignored.
#[pyclass(module = "edgeslam2", name = "DirectTracker", frozen)]
pub struct DirectTracker {
    state: Mutex<State>,
    camera: PinholeCamera,
    max_keyframe_age: usize,
    min_overlap: f64,
}

impl DirectTracker {
    fn lock(&self) -> PyResult<std::sync::MutexGuard<'_, State>> {
        self.state.lock().map_err(|_| {
            PyRuntimeError::new_err(
                "the direct tracker failed during an earlier call and cannot be used",
            )
        })
    }
}

/// Makes the last frame the keyframe; the first one at `pose`.
fn make_keyframe(
    state: &mut State,
    rho: &[f32],
    pose: Option<Isometry3<f64>>,
) -> Result<(), DirectError> {
    let anchor = if state.anchored {
        pose
    } else {
        Some(pose.unwrap_or_else(Isometry3::identity))
    };
    state.odometry.promote(rho, anchor)?;
    state.anchored = true;
    state.can_promote = false;
    state.keyframes += 1;
    Ok(())
}

#[pymethods]
impl DirectTracker {
    #[new]
    #[pyo3(signature = (calibration, *, max_keyframe_age=10, min_overlap=0.7))]
    fn new(
        calibration: &Bound<'_, PyAny>,
        max_keyframe_age: usize,
        min_overlap: f64,
    ) -> PyResult<Self> {
        let camera = if let Ok(d) = calibration.cast::<PyDict>() {
            tracking::camera_from_dict(d)?
        } else if let Ok(path) = calibration.extract::<std::path::PathBuf>() {
            geometry::load_calibration(&path)
                .map_err(crate::errors::calibration)?
                .camera
        } else {
            return Err(PyTypeError::new_err(format!(
                "calibration: expected a file path or a dict, got {}",
                calibration.get_type().name()?
            )));
        };
        if max_keyframe_age == 0 {
            return Err(PyValueError::new_err("max_keyframe_age must be at least 1"));
        }
        if !(0.0..=1.0).contains(&min_overlap) {
            return Err(PyValueError::new_err(format!(
                "min_overlap = {min_overlap}: expected a fraction in [0, 1]"
            )));
        }
        let config = OdometryConfig {
            max_keyframe_age,
            min_overlap,
            ..OdometryConfig::default()
        };
        // The tracker refuses distortion and odd sizes at the first frame; refuse them now.
        config
            .keyframe
            .pyramid
            .base_size(camera.width, camera.height)
            .map_err(direct_error)?;
        if !camera.distortion.is_zero() {
            return Err(PyValueError::new_err(
                "calibration: the direct tracker takes undistorted images (distortion must be 0)",
            ));
        }
        Ok(Self {
            state: Mutex::new(State {
                odometry: Odometry::new(camera, config),
                anchored: false,
                can_promote: false,
                keyframes: 0,
            }),
            camera,
            max_keyframe_age,
            min_overlap,
        })
    }

    /// Tracks one frame; see the class docstring. Returns a `DirectResult`. ValueError for a
    /// wrong size, dtype or depth value (NaN or negative), TypeError for a non-array.
    #[pyo3(signature = (gray, depth=None, *, pose=None))]
    fn track(
        &self,
        py: Python<'_>,
        gray: &Bound<'_, PyAny>,
        depth: Option<&Bound<'_, PyAny>>,
        pose: Option<PyReadonlyArray2<'_, f64>>,
    ) -> PyResult<DirectResult> {
        let rho = depth.map(|d| inverse_depth(d, &self.camera)).transpose()?;
        let pose = pose
            .map(|p| arrays::isometry_from_matrix(p.as_array(), "pose"))
            .transpose()?;
        let image = arrays::with_gray(gray, "gray", |data, width, height| {
            if (width, height) != (self.camera.width as usize, self.camera.height as usize) {
                return Err(PyValueError::new_err(format!(
                    "gray: {width}x{height} is not the camera's {}x{}",
                    self.camera.width, self.camera.height
                )));
            }
            GrayF32::new(
                width as u32,
                height as u32,
                data.iter().map(|&v| f32::from(v)).collect(),
            )
            .map_err(direct_error)
        })?;
        py.detach(|| -> PyResult<DirectResult> {
            let mut state = self.lock()?;
            let outcome = state.odometry.track(&image).map_err(direct_error)?;
            let timings = state.odometry.last_timings();
            let mut result = DirectResult {
                state: "NOT_INITIALISED",
                world_from_camera: None,
                keyframe: false,
                wants_keyframe: false,
                valid_fraction: None,
                iterations: 0,
                pyramid_ms: timings.pyramid_ms,
                alignment_ms: timings.alignment_ms,
                keyframe_ms: 0.0,
            };
            match outcome {
                FrameOutcome::Tracked {
                    world_from_camera,
                    result: tracked,
                    wants_keyframe,
                } => {
                    result.state = "OK";
                    result.world_from_camera = Some(world_from_camera);
                    result.wants_keyframe = wants_keyframe;
                    result.valid_fraction = Some(tracked.valid_fraction());
                    result.iterations = tracked.levels.iter().map(|l| l.iterations).sum();
                }
                FrameOutcome::NeedsKeyframe { .. } => {
                    if state.anchored {
                        result.state = "LOST";
                    }
                    result.wants_keyframe = true;
                }
            }
            state.can_promote = true;
            if result.wants_keyframe
                && let Some(rho) = &rho
            {
                let first = !state.anchored;
                let start = Instant::now();
                make_keyframe(&mut state, rho, pose).map_err(direct_error)?;
                result.keyframe_ms = start.elapsed().as_secs_f64() * 1e3;
                result.keyframe = true;
                result.wants_keyframe = false;
                if first {
                    result.state = "OK";
                    result.world_from_camera = Some(state.odometry.world_from_camera());
                }
            }
            Ok(result)
        })
    }

    /// Makes the last tracked frame the keyframe with its metric `depth` (float (H, W), 0 or
    /// inf where unknown); `pose` places it (float64 (4, 4) `world_from_camera`; default the
    /// last estimate, identity for the first keyframe). RuntimeError when there is no frame
    /// to promote (none tracked since the last keyframe).
    #[pyo3(signature = (depth, *, pose=None))]
    fn promote(
        &self,
        py: Python<'_>,
        depth: &Bound<'_, PyAny>,
        pose: Option<PyReadonlyArray2<'_, f64>>,
    ) -> PyResult<()> {
        let rho = inverse_depth(depth, &self.camera)?;
        let pose = pose
            .map(|p| arrays::isometry_from_matrix(p.as_array(), "pose"))
            .transpose()?;
        py.detach(|| {
            let mut state = self.lock()?;
            if !state.can_promote {
                return Err(PyRuntimeError::new_err(
                    "promote: no frame since the last keyframe (call track first)",
                ));
            }
            make_keyframe(&mut state, &rho, pose).map_err(direct_error)
        })
    }

    /// The last estimated `world_from_camera` (float64 (4, 4)), None before the first keyframe.
    #[getter]
    fn pose<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyArray2<f64>>>> {
        let state = self.lock()?;
        Ok(state
            .anchored
            .then(|| arrays::pose_array(py, &state.odometry.world_from_camera())))
    }

    /// Keyframes made so far.
    #[getter]
    fn keyframes(&self) -> PyResult<usize> {
        Ok(self.lock()?.keyframes)
    }

    /// The camera as a dict (see `Sequence.camera`).
    #[getter]
    fn camera<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        sequence::camera_dict(py, &self.camera)
    }

    /// A new keyframe is due after this many tracked frames.
    #[getter]
    fn max_keyframe_age(&self) -> usize {
        self.max_keyframe_age
    }

    /// …or when fewer than this fraction of its points are in view.
    #[getter]
    fn min_overlap(&self) -> f64 {
        self.min_overlap
    }

    fn __repr__(&self) -> String {
        format!(
            "<edgeslam2.DirectTracker {}x{}, keyframe every {} frames or below {} overlap>",
            self.camera.width, self.camera.height, self.max_keyframe_age, self.min_overlap
        )
    }
}

/// What the direct tracker made of one frame: `state` ("NOT_INITIALISED" before the first
/// keyframe, "OK", or "LOST" when alignment failed), `pose` (float64 (4, 4)
/// `world_from_camera`, None when not tracked), `keyframe` (a keyframe was made from this
/// frame), `wants_keyframe` (it should be, and no depth was given: call `promote`),
/// `valid_fraction` (keyframe points in view, None when not aligned), `iterations`
/// (Gauss–Newton iterations over all levels), `timings` (ms: pyramid, alignment, keyframe).
#[pyclass(module = "edgeslam2", name = "DirectResult", frozen)]
pub struct DirectResult {
    /// "NOT_INITIALISED" (no keyframe yet), "OK" or "LOST" (alignment failed).
    #[pyo3(get)]
    state: &'static str,
    /// A keyframe was made from this frame.
    #[pyo3(get)]
    keyframe: bool,
    /// A keyframe is due and no depth was given: call `DirectTracker.promote(depth)`.
    #[pyo3(get)]
    wants_keyframe: bool,
    /// Fraction of the keyframe's finest points that projected into this frame; None when
    /// the frame was not aligned.
    #[pyo3(get)]
    valid_fraction: Option<f64>,
    /// Gauss–Newton iterations over all pyramid levels.
    #[pyo3(get)]
    iterations: usize,
    world_from_camera: Option<Isometry3<f64>>,
    pyramid_ms: f64,
    alignment_ms: f64,
    keyframe_ms: f64,
}

#[pymethods]
impl DirectResult {
    /// float64 (4, 4) `world_from_camera`, or None when the frame was not tracked.
    #[getter]
    fn pose<'py>(&self, py: Python<'py>) -> Option<Bound<'py, PyArray2<f64>>> {
        self.world_from_camera
            .as_ref()
            .map(|pose| arrays::pose_array(py, pose))
    }

    /// Milliseconds: pyramid_ms, alignment_ms, keyframe_ms, total_ms (their sum).
    #[getter]
    fn timings<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        d.set_item("pyramid_ms", self.pyramid_ms)?;
        d.set_item("alignment_ms", self.alignment_ms)?;
        d.set_item("keyframe_ms", self.keyframe_ms)?;
        d.set_item(
            "total_ms",
            self.pyramid_ms + self.alignment_ms + self.keyframe_ms,
        )?;
        Ok(d)
    }

    fn __repr__(&self) -> String {
        format!(
            "<edgeslam2.DirectResult {} keyframe={} iterations={}>",
            self.state,
            if self.keyframe { "True" } else { "False" },
            self.iterations
        )
    }
}
