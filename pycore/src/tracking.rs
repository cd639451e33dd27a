//! `Tracker` and `TrackResult`: the monocular pipeline (`slam::Slam`: tracking plus local
//! mapping) fed frame by frame from Python, the GIL released while a frame is tracked.

use std::path::PathBuf;
use std::sync::Mutex;

use features::GrayView;
use geometry::{Distortion, PinholeCamera};
use nalgebra::Isometry3;
use numpy::PyArray2;
use pyo3::exceptions::{PyRuntimeError, PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use slam::{MappingMode, Slam, SlamSettings};
use tracker::{StageTimings, TrackerSettings};

use crate::{arrays, errors, sequence};

/// Frame rate assumed when neither `fps` nor the calibration file gives one (the `mobile`
/// binary's default; it sets how often a keyframe is forced).
pub const DEFAULT_FRAME_RATE_HZ: f64 = 30.0;

/// Upper bound on the `features` setting: ORB-SLAM's largest configurations use 2000–4000
/// per frame; beyond this the value is a typo, and initialisation would extract twice as many.
const MAX_FEATURES: usize = 100_000;

/// Keys of a calibration dict: required, then optional distortion (default 0).
const REQUIRED_KEYS: [&str; 6] = ["fx", "fy", "cx", "cy", "width", "height"];
const DISTORTION_KEYS: [&str; 5] = ["k1", "k2", "p1", "p2", "k3"];

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<Tracker>()?;
    m.add_class::<TrackResult>()?;
    Ok(())
}

fn number<T: for<'a, 'py> FromPyObject<'a, 'py>>(
    d: &Bound<'_, PyDict>,
    key: &str,
    what: &str,
) -> PyResult<Option<T>> {
    match d.get_item(key)? {
        None => Ok(None),
        Some(value) => value.extract::<T>().map(Some).map_err(|_| {
            PyValueError::new_err(format!(
                "calibration[{key:?}] = {}: expected {what}",
                value.repr().map(|r| r.to_string()).unwrap_or_default()
            ))
        }),
    }
}

/// A camera from `{fx, fy, cx, cy, width, height[, k1, k2, p1, p2, k3]}`, validated by
/// `PinholeCamera::new`.
pub fn camera_from_dict(d: &Bound<'_, PyDict>) -> PyResult<PinholeCamera> {
    for key in d.keys() {
        let key: String = key
            .extract()
            .map_err(|_| PyValueError::new_err("calibration dict keys must be strings"))?;
        if !REQUIRED_KEYS.contains(&key.as_str()) && !DISTORTION_KEYS.contains(&key.as_str()) {
            return Err(PyValueError::new_err(format!(
                "calibration: unknown key {key:?} (expected {} and optionally {})",
                REQUIRED_KEYS.join(", "),
                DISTORTION_KEYS.join(", ")
            )));
        }
    }
    let required = |key: &str| -> PyResult<f64> {
        number::<f64>(d, key, "a number")?
            .ok_or_else(|| PyValueError::new_err(format!("calibration: missing key {key:?}")))
    };
    let size = |key: &str| -> PyResult<u32> {
        number::<u32>(d, key, "a positive integer (pixels)")?
            .ok_or_else(|| PyValueError::new_err(format!("calibration: missing key {key:?}")))
    };
    let optional =
        |key: &str| -> PyResult<f64> { Ok(number::<f64>(d, key, "a number")?.unwrap_or(0.0)) };
    let distortion = Distortion {
        k1: optional("k1")?,
        k2: optional("k2")?,
        p1: optional("p1")?,
        p2: optional("p2")?,
        k3: optional("k3")?,
    };
    PinholeCamera::new(
        size("width")?,
        size("height")?,
        required("fx")?,
        required("fy")?,
        required("cx")?,
        required("cy")?,
        distortion,
    )
    .map_err(errors::calibration)
}

struct State {
    /// None once `finish` has run.
    slam: Option<Slam>,
    next_index: usize,
    /// Frames whose pose missed the deadline so far.
    missed_deadlines: usize,
}

/// Monocular SLAM fed one grey frame at a time: tracking plus local mapping (`slam::Slam`).
///
/// `Tracker(calibration, *, features=1000, fps=None, mode="sequential", background_init=False,
/// deadline_ms=10.0)`.
/// `calibration` is a calibration file (ORB-SLAM / OpenCV YAML or TOML, as
/// `geometry::load_calibration` reads) or a dict `{fx, fy, cx, cy, width, height[, k1, k2, p1,
/// p2, k3]}` (e.g. `Sequence.camera`).
/// `features`: ORB features per frame. `fps`: the input frame rate (default: the file's, else
/// 30). `mode`: "sequential" (local mapping between frames; deterministic) or "concurrent"
/// (local mapping on its own thread, as on the device). `background_init`: run two-view
/// initialisation on a worker thread, as the `mobile` binary does by default (same decisions
/// and trajectory; the second keyframe's pose then arrives in a later result's `late`).
/// `deadline_ms`: a frame whose pose takes longer (image in → pose out) has
/// `TrackResult.missed_deadline` set and counts in `Tracker.missed_deadlines`; so does a frame
/// whose pose only came in a later result's `late`.
///
/// `track(timestamp, gray)` tracks one frame; `finish()` stops local mapping and returns the
/// refined trajectory.
#[pyclass(module = "edgeslam2", name = "Tracker", frozen)]
pub struct Tracker {
    state: Mutex<State>,
    camera: PinholeCamera,
    frame_rate_hz: f64,
    features: usize,
    mode: MappingMode,
    background_init: bool,
}

impl Tracker {
    fn lock(&self) -> PyResult<std::sync::MutexGuard<'_, State>> {
        self.state.lock().map_err(|_| {
            PyRuntimeError::new_err("the tracker failed during an earlier call and cannot be used")
        })
    }
}

fn finished() -> PyErr {
    PyRuntimeError::new_err("Tracker.finish() was called: create a new Tracker to track more")
}

#[pymethods]
impl Tracker {
    #[new]
    #[pyo3(signature = (calibration, *, features=None, fps=None, mode="sequential", background_init=false, deadline_ms=tracker::DEFAULT_DEADLINE_MS))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        py: Python<'_>,
        calibration: &Bound<'_, PyAny>,
        features: Option<i64>,
        fps: Option<f64>,
        mode: &str,
        background_init: bool,
        deadline_ms: f64,
    ) -> PyResult<Self> {
        let (camera, file_fps) = if let Ok(d) = calibration.cast::<PyDict>() {
            (camera_from_dict(d)?, None)
        } else if let Ok(path) = calibration.extract::<PathBuf>() {
            let loaded = geometry::load_calibration(&path).map_err(errors::calibration)?;
            (loaded.camera, loaded.frame_rate_hz)
        } else {
            return Err(PyTypeError::new_err(format!(
                "calibration: expected a file path or a dict, got {}",
                calibration.get_type().name()?
            )));
        };
        let mode: MappingMode = mode.parse().map_err(errors::value)?;
        let frame_rate_hz = fps.or(file_fps).unwrap_or(DEFAULT_FRAME_RATE_HZ);
        let mut tracker = TrackerSettings::new(camera, frame_rate_hz);
        if let Some(n) = features {
            tracker.orb.n_features = usize::try_from(n)
                .ok()
                .filter(|n| (1..=MAX_FEATURES).contains(n))
                .ok_or_else(|| {
                    PyValueError::new_err(format!(
                        "features = {n}: expected 1..={MAX_FEATURES} ORB features per frame"
                    ))
                })?;
        }
        tracker.background_init = background_init;
        tracker.deadline_ms = deadline_ms;
        let features = tracker.orb.n_features;
        let settings = SlamSettings {
            tracker,
            mapping: local_ba::LocalMappingSettings::default(),
            mode,
        };
        let slam = py.detach(|| Slam::new(settings)).map_err(errors::slam)?;
        Ok(Self {
            state: Mutex::new(State {
                slam: Some(slam),
                next_index: 0,
                missed_deadlines: 0,
            }),
            camera,
            frame_rate_hz,
            features,
            mode,
            background_init,
        })
    }

    /// Tracks one frame: `timestamp` in seconds (increasing), `gray` a uint8 (H, W) array of
    /// the calibration's size (read in place when C-contiguous, else copied once). Returns a
    /// `TrackResult`. ValueError for a wrong size, dtype or number of dimensions, TypeError for
    /// something that is not a numpy array.
    fn track(
        &self,
        py: Python<'_>,
        timestamp: f64,
        gray: &Bound<'_, PyAny>,
    ) -> PyResult<TrackResult> {
        if !timestamp.is_finite() {
            return Err(PyValueError::new_err(format!(
                "timestamp {timestamp} is not a finite number"
            )));
        }
        arrays::with_gray(gray, "gray", |data, width, height| {
            let view = GrayView::new(data, width, height).map_err(errors::value)?;
            let result = py.detach(|| -> PyResult<tracker::TrackResult> {
                let mut state = self.lock()?;
                let index = state.next_index;
                let slam = state.slam.as_mut().ok_or_else(finished)?;
                let result = slam.track(index, timestamp, view).map_err(errors::slam)?;
                state.next_index += 1;
                // A frame placed by this one had no pose from its own call: late too.
                state.missed_deadlines += usize::from(result.missed_deadline) + result.late.len();
                Ok(result)
            })?;
            Ok(TrackResult::from(&result))
        })
    }

    /// Stops local mapping (after it has processed everything sent) and returns the refined
    /// trajectory: float64 (N, 8) TUM rows `[t tx ty tz qx qy qz qw]` (`world_from_camera`),
    /// each tracked frame placed on its reference keyframe's final pose, as ORB-SLAM saves
    /// trajectories. The tracker cannot track afterwards.
    fn finish<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let run = py.detach(|| -> PyResult<slam::SlamRun> {
            let mut state = self.lock()?;
            let slam = state.slam.take().ok_or_else(finished)?;
            slam.finish().map_err(errors::slam)
        })?;
        Ok(arrays::tum_rows(
            py,
            run.refined.iter().map(|&(_, stamp, pose)| (stamp, pose)),
        ))
    }

    /// Frames so far whose pose missed `deadline_ms` (including frames whose pose came only in
    /// a later result's `late`).
    #[getter]
    fn missed_deadlines(&self) -> PyResult<usize> {
        Ok(self.lock()?.missed_deadlines)
    }

    /// The camera as a dict (see `Sequence.camera`).
    #[getter]
    fn camera<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        sequence::camera_dict(py, &self.camera)
    }

    /// The frame rate the tracker assumes (Hz).
    #[getter]
    fn frame_rate_hz(&self) -> f64 {
        self.frame_rate_hz
    }

    /// ORB features extracted per frame.
    #[getter]
    fn features(&self) -> usize {
        self.features
    }

    /// "sequential" or "concurrent".
    #[getter]
    fn mode(&self) -> &'static str {
        mode_name(self.mode)
    }

    /// Whether two-view initialisation runs on a worker thread.
    #[getter]
    fn background_init(&self) -> bool {
        self.background_init
    }

    fn __repr__(&self) -> String {
        format!(
            "<edgeslam2.Tracker {}x{} at {} fps, {} features, {} mapping>",
            self.camera.width,
            self.camera.height,
            self.frame_rate_hz,
            self.features,
            mode_name(self.mode)
        )
    }
}

fn mode_name(mode: MappingMode) -> &'static str {
    match mode {
        MappingMode::Sequential => "sequential",
        MappingMode::Concurrent => "concurrent",
    }
}

/// What tracking said about one frame: `state` ("NOT_INITIALISED", "OK", "RECENTLY_LOST",
/// "LOST"), `pose` (float64 (4, 4) `world_from_camera`, None when not tracked),
/// `tracked_points`, `features`, `keyframe` (id of the keyframe made from this frame, or None),
/// `timings` (ms per stage), `frame_index`, `timestamp`, `note`, `late` (earlier frames this
/// one placed: `[(frame_index, timestamp, pose)]`, with a background initialisation),
/// `missed_deadline` (the pose took longer than the tracker's `deadline_ms`), `kind`.
#[pyclass(module = "edgeslam2", name = "TrackResult", frozen)]
pub struct TrackResult {
    /// Position of the frame in the tracker's input (0-based).
    #[pyo3(get)]
    frame_index: usize,
    /// The timestamp given to `track`.
    #[pyo3(get)]
    timestamp: f64,
    /// "NOT_INITIALISED", "OK", "RECENTLY_LOST" or "LOST".
    #[pyo3(get)]
    state: &'static str,
    /// Map points matched in this frame and kept by pose optimisation.
    #[pyo3(get)]
    tracked_points: usize,
    /// ORB features extracted from the frame.
    #[pyo3(get)]
    features: usize,
    /// Id of the keyframe created from this frame, or None.
    #[pyo3(get)]
    keyframe: Option<u64>,
    /// A human-readable note when something notable happened, else None.
    #[pyo3(get)]
    note: Option<String>,
    /// The pose took longer than the tracker's `deadline_ms` (image in → pose out).
    #[pyo3(get)]
    missed_deadline: bool,
    /// What the frame did beyond the usual tracking: "initialisation", "relocalisation",
    /// "init_check", "keyframe" or "normal".
    #[pyo3(get)]
    kind: &'static str,
    world_from_camera: Option<Isometry3<f64>>,
    /// (frame index, timestamp, world_from_camera) of earlier frames placed by this one.
    late: Vec<(usize, f64, Isometry3<f64>)>,
    timings: StageTimings,
}

impl From<&tracker::TrackResult> for TrackResult {
    fn from(r: &tracker::TrackResult) -> Self {
        Self {
            frame_index: r.frame_index,
            timestamp: r.timestamp,
            state: r.state.as_str(),
            tracked_points: r.tracked_points,
            features: r.features,
            keyframe: r.keyframe.map(|k| k.0),
            note: r.note.clone(),
            missed_deadline: r.missed_deadline,
            kind: r.timings.kind(r.keyframe.is_some()),
            world_from_camera: r.world_from_camera,
            late: r
                .late
                .iter()
                .map(|(placed, pose)| (placed.frame_index, placed.timestamp, *pose))
                .collect(),
            timings: r.timings,
        }
    }
}

#[pymethods]
impl TrackResult {
    /// float64 (4, 4) `world_from_camera`, or None when the frame was not tracked.
    #[getter]
    fn pose<'py>(&self, py: Python<'py>) -> Option<Bound<'py, PyArray2<f64>>> {
        self.world_from_camera
            .as_ref()
            .map(|pose| arrays::pose_array(py, pose))
    }

    /// Earlier frames this frame's processing placed (the second keyframe of a background
    /// initialisation): a list of `(frame_index, timestamp, pose)`, pose a float64 (4, 4)
    /// `world_from_camera`; empty for most frames.
    #[getter]
    fn late<'py>(&self, py: Python<'py>) -> Vec<(usize, f64, Bound<'py, PyArray2<f64>>)> {
        self.late
            .iter()
            .map(|(index, stamp, pose)| (*index, *stamp, arrays::pose_array(py, pose)))
            .collect()
    }

    /// Milliseconds per stage: extraction_ms, matching_ms, pose_estimation_ms,
    /// pose_optimisation_ms, total_ms (image in → pose out), and the parts that tell a slow
    /// frame's work: local_map_ms (of matching), initialisation_ms and relocalisation_ms (of
    /// pose estimation), init_check_ms and keyframe_ms (in none of the four).
    #[getter]
    fn timings<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let t = &self.timings;
        let d = PyDict::new(py);
        d.set_item("extraction_ms", t.extraction_ms)?;
        d.set_item("matching_ms", t.matching_ms)?;
        d.set_item("pose_estimation_ms", t.pose_estimation_ms)?;
        d.set_item("pose_optimisation_ms", t.pose_optimisation_ms)?;
        d.set_item("total_ms", t.total_ms)?;
        d.set_item("local_map_ms", t.local_map_ms)?;
        d.set_item("initialisation_ms", t.initialisation_ms)?;
        d.set_item("relocalisation_ms", t.relocalisation_ms)?;
        d.set_item("init_check_ms", t.init_check_ms)?;
        d.set_item("keyframe_ms", t.keyframe_ms)?;
        Ok(d)
    }

    fn __repr__(&self) -> String {
        format!(
            "<edgeslam2.TrackResult frame {} t={} {} tracked_points={} keyframe={}>",
            self.frame_index,
            self.timestamp,
            self.state,
            self.tracked_points,
            self.keyframe
                .map_or_else(|| "None".to_string(), |k| k.to_string())
        )
    }
}
