//! `ate` and `tum_rows`: the `eval` crate's absolute trajectory error (evo-compatible
//! association and Umeyama alignment) on numpy arrays.

use eval::{Alignment, Trajectory};
use nalgebra::Isometry3;
use numpy::ndarray::{Array2, ArrayViewD, Axis, Ix2};
use numpy::{PyArray1, PyArray2, PyReadonlyArray1, PyReadonlyArrayDyn, PyUntypedArrayMethods};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::{arrays, errors};

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(ate, m)?)?;
    m.add_function(wrap_pyfunction!(tum_rows, m)?)?;
    Ok(())
}

fn alignment_of(name: &str) -> PyResult<Alignment> {
    match name {
        "sim3" => Ok(Alignment::Sim3),
        "se3" => Ok(Alignment::Se3),
        "none" => Ok(Alignment::None),
        other => Err(PyValueError::new_err(format!(
            "align = {other:?}: expected \"sim3\", \"se3\" or \"none\""
        ))),
    }
}

/// How a pose array is laid out.
enum Layout {
    /// (N, 8) `[t tx ty tz qx qy qz qw]`.
    TumRows,
    /// (N, 4, 4) `world_from_camera` matrices.
    Matrices,
}

fn layout_of(shape: &[usize], name: &str) -> PyResult<Layout> {
    match shape {
        [_, 8] => Ok(Layout::TumRows),
        [_, 4, 4] => Ok(Layout::Matrices),
        _ => Err(PyValueError::new_err(format!(
            "{name}: expected (N, 8) TUM rows [t tx ty tz qx qy qz qw] or (N, 4, 4) pose \
             matrices, got shape {}",
            arrays::shape_text(shape)
        ))),
    }
}

fn tum_trajectory(rows: ArrayViewD<'_, f64>, name: &str) -> PyResult<Trajectory> {
    let mut trajectory = Trajectory::default();
    for (i, row) in rows.axis_iter(Axis(0)).enumerate() {
        let row: Vec<f64> = row.iter().copied().collect();
        let (stamp, pose) = arrays::pose_from_tum_row(&row, &format!("{name}[{i}]"))?;
        trajectory.push(stamp, pose);
    }
    trajectory.validate().map_err(errors::eval)?;
    Ok(trajectory)
}

/// The pose of each matrix, None for an all-NaN matrix (a frame without a pose).
fn matrix_poses(
    matrices: ArrayViewD<'_, f64>,
    name: &str,
) -> PyResult<Vec<Option<Isometry3<f64>>>> {
    matrices
        .axis_iter(Axis(0))
        .enumerate()
        .map(|(i, m)| {
            if m.iter().all(|v| v.is_nan()) {
                return Ok(None);
            }
            let m = m.into_dimensionality::<Ix2>().map_err(errors::value)?;
            arrays::isometry_from_matrix(m, &format!("{name}[{i}]")).map(Some)
        })
        .collect()
}

/// The two trajectories `ate` compares, and for pose matrices the input row of each pose
/// (all-NaN matrices are left out).
fn trajectories(
    est: &PyReadonlyArrayDyn<'_, f64>,
    gt: &PyReadonlyArrayDyn<'_, f64>,
) -> PyResult<(Trajectory, Trajectory, Option<Vec<usize>>)> {
    let (est_view, gt_view) = (est.as_array(), gt.as_array());
    match (layout_of(est.shape(), "est")?, layout_of(gt.shape(), "gt")?) {
        (Layout::TumRows, Layout::TumRows) => Ok((
            tum_trajectory(est_view, "est")?,
            tum_trajectory(gt_view, "gt")?,
            None,
        )),
        (Layout::Matrices, Layout::Matrices) => {
            if est.shape()[0] != gt.shape()[0] {
                return Err(PyValueError::new_err(format!(
                    "est has {} pose matrices but gt has {}: matrices are matched by index, so \
                     the counts must be equal (pass TUM rows to associate by timestamp)",
                    est.shape()[0],
                    gt.shape()[0]
                )));
            }
            let est_poses = matrix_poses(est_view, "est")?;
            let gt_poses = matrix_poses(gt_view, "gt")?;
            // Index stamps: 1 apart, so evo's 0.01 association window pairs equal indices only.
            let (mut e, mut g, mut rows) =
                (Trajectory::default(), Trajectory::default(), Vec::new());
            for (i, pair) in est_poses.iter().zip(&gt_poses).enumerate() {
                if let (Some(est_pose), Some(gt_pose)) = pair {
                    e.push(i as f64, *est_pose);
                    g.push(i as f64, *gt_pose);
                    rows.push(i);
                }
            }
            Ok((e, g, Some(rows)))
        }
        _ => Err(PyValueError::new_err(
            "est and gt must have the same layout: both (N, 8) TUM rows or both (N, 4, 4) matrices",
        )),
    }
}

/// Absolute trajectory error (translation part) of `est` against `gt`, after `align`
/// ("sim3": similarity, as `evo_ape -as`; "se3": rigid, `-a`; "none").
///
/// Both arrays are float64 (N, 8) TUM rows `[t tx ty tz qx qy qz qw]` (associated by
/// timestamp as evo does: nearest stamp within 0.01, walking the shorter trajectory) or both
/// are (N, 4, 4) `world_from_camera` matrices of the same length (matched by index; pairs
/// where either matrix is all NaN are skipped). Returns a dict: rmse, mean, median, std, min,
/// max, matched, scale, alignment (float64 (4, 4) `[sR t; 0 1]` taking the estimate's world
/// into the ground truth's), errors (float64 (matched,)), pairs (int64 (matched, 2)
/// `[est index, gt index]`).
#[pyfunction]
#[pyo3(signature = (est, gt, align="sim3"))]
fn ate<'py>(
    py: Python<'py>,
    est: PyReadonlyArrayDyn<'py, f64>,
    gt: PyReadonlyArrayDyn<'py, f64>,
    align: &str,
) -> PyResult<Bound<'py, PyDict>> {
    let alignment = alignment_of(align)?;
    let (est_trajectory, gt_trajectory, input_rows) = trajectories(&est, &gt)?;
    let result = py
        .detach(|| eval::ate(&est_trajectory, &gt_trajectory, alignment))
        .map_err(errors::eval)?;
    let d = PyDict::new(py);
    d.set_item("rmse", result.rmse)?;
    d.set_item("mean", result.mean)?;
    d.set_item("median", result.median)?;
    d.set_item("std", result.std)?;
    d.set_item("min", result.min)?;
    d.set_item("max", result.max)?;
    d.set_item("matched", result.matched)?;
    d.set_item("scale", result.alignment.scale)?;
    let m = result.alignment.to_homogeneous();
    d.set_item(
        "alignment",
        PyArray2::from_owned_array(py, Array2::from_shape_fn((4, 4), |(r, c)| m[(r, c)])),
    )?;
    d.set_item("errors", PyArray1::from_vec(py, result.errors))?;
    let input_row = |i: usize| input_rows.as_ref().map_or(i, |rows| rows[i]);
    let mut pairs = Array2::<i64>::zeros((result.pairs.len(), 2));
    for (mut row, &(e, g)) in pairs.rows_mut().into_iter().zip(&result.pairs) {
        row[0] = input_row(e) as i64;
        row[1] = input_row(g) as i64;
    }
    d.set_item("pairs", PyArray2::from_owned_array(py, pairs))?;
    Ok(d)
}

/// float64 (N, 4, 4) `world_from_camera` matrices and their float64 (N,) timestamps as
/// (M, 8) TUM rows `[t tx ty tz qx qy qz qw]`, leaving out all-NaN matrices (frames without a
/// pose), e.g. `tum_rows(seq.timestamps, seq.ground_truth)`.
#[pyfunction]
fn tum_rows<'py>(
    py: Python<'py>,
    timestamps: PyReadonlyArray1<'py, f64>,
    poses: PyReadonlyArrayDyn<'py, f64>,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let shape = poses.shape();
    if !matches!(shape, [_, 4, 4]) {
        return Err(PyValueError::new_err(format!(
            "poses: expected (N, 4, 4) matrices, got shape {}",
            arrays::shape_text(shape)
        )));
    }
    let stamps = timestamps.as_array();
    if stamps.len() != shape[0] {
        return Err(PyValueError::new_err(format!(
            "{} timestamps but {} poses",
            stamps.len(),
            shape[0]
        )));
    }
    if let Some(i) = stamps.iter().position(|t| !t.is_finite()) {
        return Err(PyValueError::new_err(format!(
            "timestamps[{i}] is {}, not a finite number",
            stamps[i]
        )));
    }
    let kept: Vec<(f64, Isometry3<f64>)> = stamps
        .iter()
        .zip(matrix_poses(poses.as_array(), "poses")?)
        .filter_map(|(&t, pose)| pose.map(|p| (t, p)))
        .collect();
    Ok(arrays::tum_rows(py, kept.into_iter()))
}
