//! `edgeslam2.codec`: the map codec (`map_codec` crate) on plain dicts of numpy arrays.
//!
//! A submap is
//! `{"agent": int, "map": int, "epoch": int,
//!   "keyframes": [{"id": int, "camera_from_world": float64 (4, 4), "keypoints": float32 (N, 2),
//!                  "descriptors": uint8 (N, 32), "point_ids": int64 (N,) (−1 = no map point),
//!                  "covisibility": int64 (M, 2) [other keyframe id, weight] (optional)}],
//!   "points": [{"id": int, "xyz": float32 (3,), "descriptor": uint8 (32,)}]}`.
//!
//! `decode` returns the same shape in the codec's canonical form: features without a map point
//! are gone (streamlining), keyframes and points are sorted by id, a keyframe's features by
//! point id. Keypoints, descriptors, positions and ids round-trip bit for bit; poses go through
//! a unit quaternion, so `camera_from_world` comes back within ~1e-15 of a rotation given as
//! orthonormal.

use map_codec::{
    CodecConfig, CovisibilityEdge, Feature, Keyframe, MapPoint, Precision, QuantisationSteps,
    Submap, TrimConfig,
};
use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};
use numpy::{PyArray1, PyArray2, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::exceptions::{PyKeyError, PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict, PyList};

/// Largest deviation of `RᵀR` from the identity accepted for a pose's rotation block.
const ROTATION_TOLERANCE: f64 = 1e-6;

/// Registers the `codec` submodule on the native module.
pub fn register(parent: &Bound<'_, PyModule>) -> PyResult<()> {
    let m = PyModule::new(parent.py(), "codec")?;
    m.add_function(wrap_pyfunction!(encode, &m)?)?;
    m.add_function(wrap_pyfunction!(decode, &m)?)?;
    m.add_function(wrap_pyfunction!(stats, &m)?)?;
    parent.add_submodule(&m)?;
    Ok(())
}

fn item<'py>(d: &Bound<'py, PyDict>, key: &str, at: &str) -> PyResult<Bound<'py, PyAny>> {
    d.get_item(key)?
        .ok_or_else(|| PyKeyError::new_err(format!("{at}: missing key {key:?}")))
}

fn as_dict<'py>(v: &Bound<'py, PyAny>, at: &str) -> PyResult<Bound<'py, PyDict>> {
    v.cast::<PyDict>()
        .cloned()
        .map_err(|_| PyTypeError::new_err(format!("{at}: expected a dict")))
}

fn int<T: for<'a, 'py> FromPyObject<'a, 'py>>(
    d: &Bound<'_, PyDict>,
    key: &str,
    at: &str,
    what: &str,
) -> PyResult<T> {
    item(d, key, at)?
        .extract::<T>()
        .map_err(|_| PyValueError::new_err(format!("{at}.{key}: expected {what}")))
}

fn array2<'py, T: numpy::Element>(
    v: &Bound<'py, PyAny>,
    at: &str,
    dtype: &str,
    cols: Option<usize>,
) -> PyResult<Bound<'py, PyArray2<T>>> {
    let a = v.cast::<PyArray2<T>>().map_err(|_| {
        PyTypeError::new_err(format!("{at}: expected a 2-D numpy array of {dtype}"))
    })?;
    if let Some(c) = cols
        && a.shape()[1] != c
    {
        return Err(PyValueError::new_err(format!(
            "{at}: expected shape (N, {c}), got {:?}",
            a.shape()
        )));
    }
    Ok(a.clone())
}

fn array1<'py, T: numpy::Element>(
    v: &Bound<'py, PyAny>,
    at: &str,
    dtype: &str,
    len: Option<usize>,
) -> PyResult<Bound<'py, PyArray1<T>>> {
    let a = v.cast::<PyArray1<T>>().map_err(|_| {
        PyTypeError::new_err(format!("{at}: expected a 1-D numpy array of {dtype}"))
    })?;
    if let Some(n) = len
        && a.len() != n
    {
        return Err(PyValueError::new_err(format!(
            "{at}: expected {n} elements, got {}",
            a.len()
        )));
    }
    Ok(a.clone())
}

fn pose_from_matrix(v: &Bound<'_, PyAny>, at: &str) -> PyResult<Isometry3<f64>> {
    let a = array2::<f64>(v, at, "float64", Some(4))?;
    let m = a.readonly();
    let m = m.as_array();
    if m.shape() != [4, 4] {
        return Err(PyValueError::new_err(format!(
            "{at}: expected shape (4, 4), got {:?}",
            m.shape()
        )));
    }
    let r = Matrix3::from_fn(|i, j| m[[i, j]]);
    let t = Vector3::new(m[[0, 3]], m[[1, 3]], m[[2, 3]]);
    let orthonormality = (r.transpose() * r - Matrix3::identity()).amax();
    let bottom_ok = m[[3, 0]] == 0.0 && m[[3, 1]] == 0.0 && m[[3, 2]] == 0.0 && m[[3, 3]] == 1.0;
    if !(orthonormality <= ROTATION_TOLERANCE && r.determinant() > 0.0 && bottom_ok) {
        return Err(PyValueError::new_err(format!(
            "{at}: not a rigid transform (rotation block off by {orthonormality:.2e}, or last row not [0, 0, 0, 1])"
        )));
    }
    let rotation = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
    Ok(Isometry3::from_parts(Translation3::from(t), rotation))
}

fn submap_from_dict(d: &Bound<'_, PyDict>) -> PyResult<Submap> {
    let agent_id = int::<u32>(d, "agent", "submap", "an int in [0, 2^32)")?;
    let map_id = int::<u32>(d, "map", "submap", "an int in [0, 2^32)")?;
    let epoch = int::<u64>(d, "epoch", "submap", "a non-negative int")?;
    let mut keyframes = Vec::new();
    let kfs = item(d, "keyframes", "submap")?;
    for (k, kf) in kfs.try_iter()?.enumerate() {
        let at = format!("keyframes[{k}]");
        let kf = as_dict(&kf?, &at)?;
        let id = int::<u64>(&kf, "id", &at, "a non-negative int")?;
        let camera_from_world = pose_from_matrix(
            &item(&kf, "camera_from_world", &at)?,
            &format!("{at}.camera_from_world"),
        )?;
        let keypoints = array2::<f32>(
            &item(&kf, "keypoints", &at)?,
            &format!("{at}.keypoints"),
            "float32",
            Some(2),
        )?;
        let descriptors = array2::<u8>(
            &item(&kf, "descriptors", &at)?,
            &format!("{at}.descriptors"),
            "uint8",
            Some(32),
        )?;
        let n = keypoints.shape()[0];
        let point_ids = array1::<i64>(
            &item(&kf, "point_ids", &at)?,
            &format!("{at}.point_ids"),
            "int64",
            Some(n),
        )?;
        if descriptors.shape()[0] != n {
            return Err(PyValueError::new_err(format!(
                "{at}: {n} keypoints but {} descriptors",
                descriptors.shape()[0]
            )));
        }
        let (kp, ds, ids) = (
            keypoints.readonly(),
            descriptors.readonly(),
            point_ids.readonly(),
        );
        let (kp, ds, ids) = (kp.as_array(), ds.as_array(), ids.as_array());
        let mut features = Vec::with_capacity(n);
        for i in 0..n {
            let mut descriptor = [0u8; 32];
            for (b, byte) in descriptor.iter_mut().enumerate() {
                *byte = ds[[i, b]];
            }
            let point_id = match ids[i] {
                -1 => None,
                v if v >= 0 => Some(v as u64),
                v => {
                    return Err(PyValueError::new_err(format!(
                        "{at}.point_ids[{i}]: {v} (ids are ≥ 0, −1 means no map point)"
                    )));
                }
            };
            features.push(Feature {
                keypoint: [kp[[i, 0]], kp[[i, 1]]],
                descriptor,
                point_id,
            });
        }
        let mut covisibility = Vec::new();
        if let Some(c) = kf.get_item("covisibility")? {
            let c = array2::<i64>(&c, &format!("{at}.covisibility"), "int64", Some(2))?;
            let c = c.readonly();
            let c = c.as_array();
            for e in 0..c.shape()[0] {
                let (other, weight) = (c[[e, 0]], c[[e, 1]]);
                if other < 0 || !(0..=u32::MAX as i64).contains(&weight) {
                    return Err(PyValueError::new_err(format!(
                        "{at}.covisibility[{e}]: keyframe id {other} and weight {weight} must be ≥ 0 (weight < 2^32)"
                    )));
                }
                covisibility.push(CovisibilityEdge {
                    keyframe_id: other as u64,
                    weight: weight as u32,
                });
            }
        }
        keyframes.push(Keyframe {
            id,
            camera_from_world,
            features,
            covisibility,
        });
    }
    let mut points = Vec::new();
    for (p, point) in item(d, "points", "submap")?.try_iter()?.enumerate() {
        let at = format!("points[{p}]");
        let point = as_dict(&point?, &at)?;
        let id = int::<u64>(&point, "id", &at, "a non-negative int")?;
        let xyz = array1::<f32>(
            &item(&point, "xyz", &at)?,
            &format!("{at}.xyz"),
            "float32",
            Some(3),
        )?;
        let desc = array1::<u8>(
            &item(&point, "descriptor", &at)?,
            &format!("{at}.descriptor"),
            "uint8",
            Some(32),
        )?;
        let (xyz, desc) = (xyz.readonly(), desc.readonly());
        let (xyz, desc) = (xyz.as_array(), desc.as_array());
        let mut descriptor = [0u8; 32];
        for (b, byte) in descriptor.iter_mut().enumerate() {
            *byte = desc[b];
        }
        points.push(MapPoint {
            id,
            position: [xyz[0], xyz[1], xyz[2]],
            descriptor,
        });
    }
    Ok(Submap {
        agent_id,
        map_id,
        epoch,
        keyframes,
        points,
    })
}

fn submap_to_dict<'py>(py: Python<'py>, s: &Submap) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("agent", s.agent_id)?;
    d.set_item("map", s.map_id)?;
    d.set_item("epoch", s.epoch)?;
    let kfs = PyList::empty(py);
    for kf in &s.keyframes {
        let k = PyDict::new(py);
        k.set_item("id", kf.id)?;
        let m = kf.camera_from_world.to_homogeneous();
        let rows: Vec<f64> = (0..4)
            .flat_map(|i| (0..4).map(move |j| m[(i, j)]))
            .collect();
        k.set_item(
            "camera_from_world",
            PyArray1::from_vec(py, rows).reshape([4, 4])?,
        )?;
        let n = kf.features.len();
        let kp: Vec<f32> = kf.features.iter().flat_map(|f| f.keypoint).collect();
        let ds: Vec<u8> = kf.features.iter().flat_map(|f| f.descriptor).collect();
        let ids: Vec<i64> = kf
            .features
            .iter()
            .map(|f| f.point_id.map_or(-1, |v| v as i64))
            .collect();
        k.set_item("keypoints", PyArray1::from_vec(py, kp).reshape([n, 2])?)?;
        k.set_item("descriptors", PyArray1::from_vec(py, ds).reshape([n, 32])?)?;
        k.set_item("point_ids", PyArray1::from_vec(py, ids))?;
        let cov: Vec<i64> = kf
            .covisibility
            .iter()
            .flat_map(|e| [e.keyframe_id as i64, e.weight as i64])
            .collect();
        let m = kf.covisibility.len();
        k.set_item("covisibility", PyArray1::from_vec(py, cov).reshape([m, 2])?)?;
        kfs.append(k)?;
    }
    d.set_item("keyframes", kfs)?;
    let pts = PyList::empty(py);
    for p in &s.points {
        let e = PyDict::new(py);
        e.set_item("id", p.id)?;
        e.set_item("xyz", PyArray1::from_slice(py, &p.position))?;
        e.set_item("descriptor", PyArray1::from_slice(py, &p.descriptor))?;
        pts.append(e)?;
    }
    d.set_item("points", pts)?;
    Ok(d)
}

fn precision(quantisation: Option<&Bound<'_, PyDict>>) -> PyResult<Precision> {
    let Some(q) = quantisation else {
        return Ok(Precision::Lossless);
    };
    let step = |key: &str| -> PyResult<f64> {
        item(q, key, "quantisation")?
            .extract::<f64>()
            .map_err(|_| PyValueError::new_err(format!("quantisation.{key}: expected a float")))
    };
    Ok(Precision::Quantised(QuantisationSteps {
        position_m: step("position_m")?,
        translation_m: step("translation_m")?,
        quaternion: step("quaternion")?,
        keypoint_px: step("keypoint_px")?,
    }))
}

/// encode(submap, *, trim=False, min_points_per_keyframe=40, quantisation=None) -> bytes
///
/// `trim=True` applies map point trimming (paper §III-C; the smaller of the greedy and the LP
/// selection). `quantisation` = {"position_m", "translation_m", "quaternion", "keypoint_px"}
/// switches to the lossy mode (each value within half a step).
#[pyfunction]
#[pyo3(signature = (submap, *, trim = false, min_points_per_keyframe = 40, quantisation = None))]
fn encode<'py>(
    py: Python<'py>,
    submap: &Bound<'py, PyDict>,
    trim: bool,
    min_points_per_keyframe: usize,
    quantisation: Option<&Bound<'py, PyDict>>,
) -> PyResult<Bound<'py, PyBytes>> {
    let s = submap_from_dict(submap)?;
    let config = CodecConfig {
        precision: precision(quantisation)?,
        ..CodecConfig::default()
    };
    let bytes = py
        .detach(|| {
            if trim {
                let t = TrimConfig {
                    min_points_per_keyframe,
                    ..TrimConfig::default()
                };
                map_codec::encode_trimmed(&s, &t, &config).map(|(b, _)| b)
            } else {
                map_codec::encode(&s, &config)
            }
        })
        .map_err(|e| PyValueError::new_err(e.to_string()))?;
    Ok(PyBytes::new(py, &bytes))
}

/// decode(data: bytes) -> submap dict (canonical form; see the module docs).
#[pyfunction]
fn decode<'py>(py: Python<'py>, data: &[u8]) -> PyResult<Bound<'py, PyDict>> {
    let s = py
        .detach(|| map_codec::decode(data))
        .map_err(|e| PyValueError::new_err(e.to_string()))?;
    submap_to_dict(py, &s)
}

/// stats(data: bytes) -> {"total_bytes", "header_bytes", "sections": {name: bytes}, counts, flags}
#[pyfunction]
fn stats<'py>(py: Python<'py>, data: &[u8]) -> PyResult<Bound<'py, PyDict>> {
    let st = map_codec::stats(data).map_err(|e| PyValueError::new_err(e.to_string()))?;
    let d = PyDict::new(py);
    d.set_item("total_bytes", st.total_bytes)?;
    d.set_item("header_bytes", st.header_bytes)?;
    let sections = PyDict::new(py);
    for s in &st.sections {
        sections.set_item(s.name, s.bytes)?;
    }
    d.set_item("sections", sections)?;
    d.set_item("keyframes", st.counts.keyframes)?;
    d.set_item("points", st.counts.points)?;
    d.set_item("observations", st.counts.observations)?;
    d.set_item("covisibility_edges", st.counts.covisibility_edges)?;
    d.set_item("quantised", st.quantised)?;
    d.set_item("trimmed", st.trimmed)?;
    Ok(d)
}
