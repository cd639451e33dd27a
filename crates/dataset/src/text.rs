//! Line-oriented text files: reading, numbers with file:line errors, poses.

use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Matrix3, Quaternion, Rotation3, Translation3, UnitQuaternion, Vector3};

use crate::DatasetError;

/// Written quaternions are unit to their printed precision (6 digits in the TUM/ICL files, so
/// |q| - 1 ~ 1e-6). A norm off by more than this means the numbers are not a rotation (wrong
/// columns, a typo), which normalising would hide.
pub(crate) const QUATERNION_NORM_TOLERANCE: f64 = 1e-2;

/// Same idea for rotation matrices: KITTI prints 7 significant digits (|RᵀR - I| ~ 1e-6); a
/// swapped or mistyped entry gives an error of order 1.
pub(crate) const ROTATION_ORTHONORMALITY_TOLERANCE: f64 = 1e-3;

/// Reads a whole text file; an absent file becomes [`DatasetError::MissingFile`].
pub(crate) fn read_text(path: &Path, what: &'static str) -> Result<String, DatasetError> {
    std::fs::read_to_string(path).map_err(|source| DatasetError::from_io(path, what, source))
}

/// Non-empty, non-comment lines with their 1-based line numbers, trimmed (CR too).
pub(crate) fn data_lines(text: &str) -> impl Iterator<Item = (usize, &str)> {
    text.lines()
        .enumerate()
        .map(|(i, line)| (i + 1, line.trim()))
        .filter(|(_, line)| !line.is_empty() && !line.starts_with('#'))
}

/// Parses one field as a finite number.
pub(crate) fn number(path: &Path, line: usize, field: &str) -> Result<f64, DatasetError> {
    match field.parse::<f64>() {
        Ok(value) if value.is_finite() => Ok(value),
        _ => Err(DatasetError::malformed(
            path,
            line,
            format!("`{field}` is not a finite number"),
        )),
    }
}

/// Parses a whitespace-separated line of exactly `expected` numbers.
pub(crate) fn numbers(
    path: &Path,
    line: usize,
    text: &str,
    expected: usize,
) -> Result<Vec<f64>, DatasetError> {
    let fields: Vec<&str> = text.split_whitespace().collect();
    if fields.len() != expected {
        return Err(DatasetError::malformed(
            path,
            line,
            format!("expected {expected} numbers, found {}", fields.len()),
        ));
    }
    fields.iter().map(|f| number(path, line, f)).collect()
}

/// Parses a non-negative integer nanosecond stamp (EuRoC).
pub(crate) fn nanoseconds(path: &Path, line: usize, field: &str) -> Result<i64, DatasetError> {
    let field = field.trim();
    if !field.is_empty()
        && field.bytes().all(|b| b.is_ascii_digit())
        && let Ok(value) = field.parse::<i64>()
    {
        return Ok(value);
    }
    Err(DatasetError::malformed(
        path,
        line,
        format!("`{field}` is not a timestamp in nanoseconds"),
    ))
}

/// Nanoseconds to seconds with a single rounding (whole seconds are exact in f64).
pub(crate) fn seconds_of_nanoseconds(ns: i64) -> f64 {
    const NS_PER_S: i64 = 1_000_000_000;
    ns.div_euclid(NS_PER_S) as f64 + ns.rem_euclid(NS_PER_S) as f64 * 1e-9
}

/// A pose from a translation and a quaternion `(w, x, y, z)` read from `path:line`.
pub(crate) fn pose_from_quaternion(
    path: &Path,
    line: usize,
    translation: [f64; 3],
    [w, x, y, z]: [f64; 4],
) -> Result<Isometry3<f64>, DatasetError> {
    let q = Quaternion::new(w, x, y, z);
    let norm = q.norm();
    if (norm - 1.0).abs() > QUATERNION_NORM_TOLERANCE {
        return Err(DatasetError::malformed(
            path,
            line,
            format!("quaternion has norm {norm}, expected 1"),
        ));
    }
    Ok(Isometry3::from_parts(
        Translation3::from(Vector3::from(translation)),
        UnitQuaternion::from_quaternion(q),
    ))
}

/// A pose from a 3×4 row-major `[R | t]` read from `path:line`.
pub(crate) fn pose_from_3x4(
    path: &Path,
    line: usize,
    m: &[f64],
) -> Result<Isometry3<f64>, DatasetError> {
    let rotation = Matrix3::new(m[0], m[1], m[2], m[4], m[5], m[6], m[8], m[9], m[10]);
    let translation = Vector3::new(m[3], m[7], m[11]);
    check_rotation(path, line, &rotation)?;
    Ok(Isometry3::from_parts(
        Translation3::from(translation),
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix(&rotation)),
    ))
}

/// Refuses a matrix that is not a rotation (to within the printed precision).
pub(crate) fn check_rotation(
    path: &Path,
    line: usize,
    rotation: &Matrix3<f64>,
) -> Result<(), DatasetError> {
    let error = (rotation.transpose() * rotation - Matrix3::identity())
        .abs()
        .max();
    let det = rotation.determinant();
    if error > ROTATION_ORTHONORMALITY_TOLERANCE || det <= 0.0 {
        return Err(DatasetError::malformed(
            path,
            line,
            format!("not a rotation matrix (|RᵀR - I| = {error:.2e}, det = {det:.4})"),
        ));
    }
    Ok(())
}

/// Errors unless the stamps (each with its line) are strictly increasing.
pub(crate) fn check_increasing(path: &Path, stamps: &[(usize, f64)]) -> Result<(), DatasetError> {
    for pair in stamps.windows(2) {
        let ((_, previous), (line, current)) = (pair[0], pair[1]);
        if current <= previous {
            return Err(DatasetError::malformed(
                path,
                line,
                format!("timestamp {current} is not after the previous one ({previous})"),
            ));
        }
    }
    Ok(())
}

/// Name of the last component of a path, resolving `.` and `..` when needed.
pub(crate) fn folder_name(path: &Path) -> String {
    let resolved: PathBuf = std::fs::canonicalize(path).unwrap_or_else(|_| path.to_path_buf());
    resolved
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| resolved.display().to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nanoseconds_convert_with_one_rounding() {
        let s = seconds_of_nanoseconds(1_403_715_273_262_142_976);
        assert_eq!(s, 1_403_715_273.0 + 0.262_142_976);
        assert_eq!(seconds_of_nanoseconds(1_500_000_000), 1.5);
    }

    #[test]
    fn number_errors_name_file_and_line() {
        let err = numbers(Path::new("f.txt"), 7, "1 2 x", 3).unwrap_err();
        assert_eq!(err.to_string(), "f.txt:7: `x` is not a finite number");
        let err = numbers(Path::new("f.txt"), 3, "1 2", 3).unwrap_err();
        assert_eq!(err.to_string(), "f.txt:3: expected 3 numbers, found 2");
        assert!(numbers(Path::new("f.txt"), 1, "1 nan 2", 3).is_err());
        assert!(nanoseconds(Path::new("f.txt"), 1, "-5").is_err());
        assert!(nanoseconds(Path::new("f.txt"), 1, "1.5e9").is_err());
    }

    #[test]
    fn poses_refuse_non_rotations() {
        let p = Path::new("p.txt");
        assert!(pose_from_quaternion(p, 1, [0.0; 3], [2.0, 0.0, 0.0, 0.0]).is_err());
        let identity = [1.0, 0.0, 0.0, 1.0, 0.0, 1.0, 0.0, 2.0, 0.0, 0.0, 1.0, 3.0];
        let pose = pose_from_3x4(p, 1, &identity).unwrap();
        assert_eq!(pose.translation.vector, Vector3::new(1.0, 2.0, 3.0));
        let mut reflected = identity;
        reflected[10] = -1.0;
        let err = pose_from_3x4(p, 4, &reflected).unwrap_err();
        assert!(
            err.to_string().starts_with("p.txt:4: not a rotation"),
            "{err}"
        );
    }

    #[test]
    fn comments_and_blank_lines_are_skipped() {
        let lines: Vec<_> = data_lines("# c\n\n1 2\r\n  # d\n3\n").collect();
        assert_eq!(lines, vec![(3, "1 2"), (5, "3")]);
    }
}
