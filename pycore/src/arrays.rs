//! numpy ↔ Rust conversions shared by the bindings: grey images, 4×4 pose matrices, TUM rows.

use nalgebra::{Isometry3, Matrix3, Matrix4, Quaternion, Translation3, UnitQuaternion, Vector3};
use numpy::ndarray::{Array2, Array3, ArrayView2};
use numpy::{PyArray2, PyArray3, PyReadonlyArray2, PyUntypedArray, PyUntypedArrayMethods};
use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;

/// Largest deviation of `RᵀR` from the identity accepted for the rotation block of a pose
/// matrix. KITTI's ground truth, written with 7 significant digits, is off by up to 1.6e-7
/// (measured on poses/07.txt); 1e-5 leaves room for that and rejects anything that is not a
/// rounded rotation.
pub const ROTATION_TOLERANCE: f64 = 1e-5;

/// Largest deviation of the bottom row of a pose matrix from `[0, 0, 0, 1]`.
const BOTTOM_ROW_TOLERANCE: f64 = 1e-9;

/// `world_from_camera` as a homogeneous 4×4 matrix (row-major in numpy).
pub fn matrix_of(pose: &Isometry3<f64>) -> Matrix4<f64> {
    pose.to_homogeneous()
}

/// One pose as a float64 (4, 4) array.
pub fn pose_array<'py>(py: Python<'py>, pose: &Isometry3<f64>) -> Bound<'py, PyArray2<f64>> {
    let m = matrix_of(pose);
    PyArray2::from_owned_array(py, Array2::from_shape_fn((4, 4), |(r, c)| m[(r, c)]))
}

/// Poses as a float64 (N, 4, 4) array, NaN-filled where a pose is missing.
pub fn poses_array<'py>(
    py: Python<'py>,
    poses: &[Option<Isometry3<f64>>],
) -> Bound<'py, PyArray3<f64>> {
    let mut out = Array3::<f64>::from_elem((poses.len(), 4, 4), f64::NAN);
    for (i, pose) in poses.iter().enumerate() {
        if let Some(pose) = pose {
            let m = matrix_of(pose);
            for r in 0..4 {
                for c in 0..4 {
                    out[(i, r, c)] = m[(r, c)];
                }
            }
        }
    }
    PyArray3::from_owned_array(py, out)
}

/// A rigid pose from a 4×4 matrix; `what` names it in errors. Rotation blocks within
/// [`ROTATION_TOLERANCE`] of orthonormal are projected onto the nearest rotation.
pub fn isometry_from_matrix(m: ArrayView2<'_, f64>, what: &str) -> PyResult<Isometry3<f64>> {
    if m.shape() != [4, 4] {
        return Err(PyValueError::new_err(format!(
            "{what}: expected a 4x4 matrix, got shape {}",
            shape_text(m.shape())
        )));
    }
    if m.iter().any(|v| !v.is_finite()) {
        return Err(PyValueError::new_err(format!(
            "{what}: has non-finite entries"
        )));
    }
    let bottom = [m[(3, 0)], m[(3, 1)], m[(3, 2)], m[(3, 3)] - 1.0];
    if bottom.iter().any(|v| v.abs() > BOTTOM_ROW_TOLERANCE) {
        return Err(PyValueError::new_err(format!(
            "{what}: bottom row is [{} {} {} {}], not [0 0 0 1]",
            m[(3, 0)],
            m[(3, 1)],
            m[(3, 2)],
            m[(3, 3)]
        )));
    }
    let rotation = Matrix3::from_fn(|r, c| m[(r, c)]);
    let deviation = (rotation.transpose() * rotation - Matrix3::identity())
        .abs()
        .max();
    if deviation > ROTATION_TOLERANCE || rotation.determinant() <= 0.0 {
        return Err(PyValueError::new_err(format!(
            "{what}: the 3x3 block is not a rotation (|RᵀR − I| = {deviation:.3e}, det = {:.6}; \
             tolerance {ROTATION_TOLERANCE:e})",
            rotation.determinant()
        )));
    }
    let translation = Vector3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]);
    Ok(Isometry3::from_parts(
        Translation3::from(translation),
        UnitQuaternion::from_matrix(&rotation),
    ))
}

/// A pose from a TUM row `[t tx ty tz qx qy qz qw]`, checked as eval's TUM reader checks a line.
pub fn pose_from_tum_row(row: &[f64], what: &str) -> PyResult<(f64, Isometry3<f64>)> {
    let &[stamp, tx, ty, tz, qx, qy, qz, qw] = row else {
        return Err(PyValueError::new_err(format!(
            "{what}: expected 8 values (t tx ty tz qx qy qz qw), got {}",
            row.len()
        )));
    };
    if row.iter().any(|v| !v.is_finite()) {
        return Err(PyValueError::new_err(format!(
            "{what}: has non-finite values"
        )));
    }
    let quaternion = Quaternion::new(qw, qx, qy, qz);
    let norm = quaternion.norm();
    if (norm - 1.0).abs() > eval::QUATERNION_NORM_TOLERANCE {
        return Err(PyValueError::new_err(format!(
            "{what}: quaternion (qx qy qz qw) = ({qx} {qy} {qz} {qw}) has norm {norm}, not 1 \
             (tolerance {})",
            eval::QUATERNION_NORM_TOLERANCE
        )));
    }
    Ok((
        stamp,
        Isometry3::from_parts(
            Translation3::new(tx, ty, tz),
            UnitQuaternion::from_quaternion(quaternion),
        ),
    ))
}

/// `(stamp, world_from_camera)` pairs as float64 (N, 8) TUM rows.
pub fn tum_rows<'py>(
    py: Python<'py>,
    poses: impl ExactSizeIterator<Item = (f64, Isometry3<f64>)>,
) -> Bound<'py, PyArray2<f64>> {
    let mut out = Array2::<f64>::zeros((poses.len(), 8));
    for (mut row, (stamp, pose)) in out.rows_mut().into_iter().zip(poses) {
        let t = pose.translation.vector;
        let q = pose.rotation.coords; // [x, y, z, w]
        for (slot, value) in row
            .iter_mut()
            .zip([stamp, t.x, t.y, t.z, q.x, q.y, q.z, q.w])
        {
            *slot = value;
        }
    }
    PyArray2::from_owned_array(py, out)
}

/// A shape as Python prints it: `(480, 640)`, `(3,)`.
pub fn shape_text(shape: &[usize]) -> String {
    match shape {
        [n] => format!("({n},)"),
        _ => {
            let dims: Vec<String> = shape.iter().map(usize::to_string).collect();
            format!("({})", dims.join(", "))
        }
    }
}

/// Describes an array's dtype and shape for error messages.
fn describe(array: &Bound<'_, PyUntypedArray>) -> String {
    let dtype = array
        .dtype()
        .str()
        .map(|s| s.to_string())
        .unwrap_or_else(|_| "?".into());
    format!("{dtype} array of shape {}", shape_text(array.shape()))
}

/// A grey image handed to `f` as packed rows `(data, width, height)`: the numpy buffer itself
/// when the array is C-contiguous, else one copy (as `np.ascontiguousarray` would make).
/// `TypeError` for something that is not a numpy array, `ValueError` for the wrong dtype or
/// number of dimensions.
pub fn with_gray<R>(
    image: &Bound<'_, PyAny>,
    name: &str,
    f: impl FnOnce(&[u8], usize, usize) -> PyResult<R>,
) -> PyResult<R> {
    let Ok(untyped) = image.cast::<PyUntypedArray>() else {
        return Err(PyTypeError::new_err(format!(
            "{name}: expected a uint8 (H, W) numpy array, got {}",
            image.get_type().name()?
        )));
    };
    let Ok(array) = image.extract::<PyReadonlyArray2<'_, u8>>() else {
        return Err(PyValueError::new_err(format!(
            "{name}: expected a uint8 (H, W) grey image, got a {}",
            describe(untyped)
        )));
    };
    let shape = array.shape();
    let (height, width) = (shape[0], shape[1]);
    match array.as_slice() {
        Ok(data) => f(data, width, height),
        Err(_) => {
            let packed = array
                .as_array()
                .as_standard_layout()
                .into_owned()
                .into_raw_vec_and_offset()
                .0;
            f(&packed, width, height)
        }
    }
}
