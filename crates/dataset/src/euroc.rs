//! EuRoC MAV layout (camera 0 only): `mav0/cam0/data.csv` (`#timestamp [ns],filename`),
//! `mav0/cam0/sensor.yaml` (intrinsics, radial-tangential distortion, resolution, rate, `T_BS`),
//! and optionally `mav0/state_groundtruth_estimate0/data.csv` (`timestamp, p_RS_R xyz, q_RS wxyz,
//! ...`), the pose of the body (IMU) frame in the world.

use std::path::{Path, PathBuf};

use geometry::{CalibrationError, Distortion, PinholeCamera};
use nalgebra::{Isometry3, Matrix3, Matrix4, Rotation3, Translation3, UnitQuaternion, Vector3};

use crate::associate::associate;
use crate::images::ImageFiles;
use crate::opencv_yaml::YamlFields;
use crate::text::{
    ROTATION_ORTHONORMALITY_TOLERANCE, check_rotation, data_lines, folder_name, nanoseconds,
    number, pose_from_quaternion, read_text, seconds_of_nanoseconds,
};
use crate::{DatasetError, Sequence};

/// Ground-truth association tolerance for EuRoC, in nanoseconds: half the period of the 200 Hz
/// ground truth. Inside the ground truth's coverage every image has a sample this close (the
/// camera and the IMU-rate estimate share one clock); a larger gap means the ground truth has a
/// hole there, and we would rather say `None` than use a pose from another instant.
pub const EUROC_MAX_DIFFERENCE_NS: i64 = 2_500_000;

/// Distortion model names that mean radial-tangential (Kalibr and OpenCV spellings).
const RADTAN_NAMES: &[&str] = &["radial-tangential", "radtan", "plumb_bob"];

pub(crate) fn open(path: &Path) -> Result<Sequence, DatasetError> {
    let (root, mav0) = locate_mav0(path)?;
    let cam0 = mav0.join("cam0");
    let sensor_path = cam0.join("sensor.yaml");
    let sensor = YamlFields::parse(
        &read_text(&sensor_path, "EuRoC camera calibration")?,
        &sensor_path,
    )?;
    let camera = camera_from_sensor(&sensor, &sensor_path)?;
    let body_from_camera = body_from_sensor(&sensor, &sensor_path)?;
    let frame_rate_hz = sensor.number("rate_hz")?;

    let csv_path = cam0.join("data.csv");
    let text = read_text(&csv_path, "EuRoC image list")?;
    let mut stamps_ns: Vec<i64> = Vec::new();
    let mut paths: Vec<PathBuf> = Vec::new();
    let mut previous: Option<i64> = None;
    for (line, content) in data_lines(&text) {
        let fields: Vec<&str> = content.split(',').map(str::trim).collect();
        if fields.len() != 2 {
            return Err(DatasetError::malformed(
                &csv_path,
                line,
                format!(
                    "expected `timestamp [ns],filename`, found {} fields",
                    fields.len()
                ),
            ));
        }
        let ns = nanoseconds(&csv_path, line, fields[0])?;
        if let Some(previous) = previous
            && ns <= previous
        {
            return Err(DatasetError::malformed(
                &csv_path,
                line,
                format!("timestamp {ns} is not after the previous one ({previous})"),
            ));
        }
        previous = Some(ns);
        let image = cam0.join("data").join(fields[1]);
        if !image.is_file() {
            return Err(DatasetError::ListedImageMissing {
                path: image,
                listed_in: csv_path,
                line,
            });
        }
        stamps_ns.push(ns);
        paths.push(image);
    }
    if paths.is_empty() {
        return Err(DatasetError::NoImages { dir: csv_path });
    }

    let gt_dir = mav0.join("state_groundtruth_estimate0");
    let ground_truth = if gt_dir.is_dir() {
        let (gt_ns, world_from_body) = read_ground_truth(&gt_dir.join("data.csv"))?;
        // Relative to the first image, in integer ns before going to f64, so no precision is lost.
        let origin = stamps_ns[0];
        let relative =
            |ns: &[i64]| -> Vec<f64> { ns.iter().map(|&t| (t - origin) as f64).collect() };
        associate(
            &relative(&stamps_ns),
            &relative(&gt_ns),
            EUROC_MAX_DIFFERENCE_NS as f64,
        )
        .into_iter()
        .map(|m| m.map(|i| world_from_body[i] * body_from_camera))
        .collect()
    } else {
        Vec::new()
    };

    Sequence::new(
        format!("euroc:{}", folder_name(&root)),
        camera,
        frame_rate_hz,
        stamps_ns.into_iter().map(seconds_of_nanoseconds).collect(),
        ground_truth,
        Box::new(ImageFiles::new(paths)),
    )
}

/// Accepts the folder that contains `mav0/`, or `mav0/` itself.
fn locate_mav0(path: &Path) -> Result<(PathBuf, PathBuf), DatasetError> {
    if path.join("mav0").is_dir() {
        return Ok((path.to_path_buf(), path.join("mav0")));
    }
    if path.join("cam0").is_dir() {
        let resolved = std::fs::canonicalize(path).unwrap_or_else(|_| path.to_path_buf());
        let root = resolved
            .parent()
            .map_or(resolved.clone(), Path::to_path_buf);
        return Ok((root, path.to_path_buf()));
    }
    Err(DatasetError::MissingFile {
        path: path.join("mav0"),
        what: "EuRoC mav0 folder",
    })
}

fn camera_from_sensor(sensor: &YamlFields, path: &Path) -> Result<PinholeCamera, DatasetError> {
    let unsupported = |camera_type: String| -> DatasetError {
        CalibrationError::UnsupportedModel {
            path: path.to_path_buf(),
            camera_type,
        }
        .into()
    };
    if let Some((_, model)) = sensor.scalar("camera_model")
        && !model.eq_ignore_ascii_case("pinhole")
    {
        return Err(unsupported(model.to_string()));
    }
    if let Some((_, model)) = sensor.scalar("distortion_model")
        && !RADTAN_NAMES.iter().any(|n| model.eq_ignore_ascii_case(n))
    {
        return Err(unsupported(format!("distortion {model}")));
    }
    let intrinsics = sensor.numbers("intrinsics", &[4])?;
    let resolution = sensor.numbers("resolution", &[2])?;
    let d = sensor.numbers("distortion_coefficients", &[4, 5])?;
    let size = |value: f64| -> Result<u32, DatasetError> {
        if value.fract() == 0.0 && value > 0.0 && value <= f64::from(u32::MAX) {
            Ok(value as u32)
        } else {
            Err(DatasetError::malformed(
                path,
                sensor.line_of("resolution"),
                format!("`resolution` value {value} is not a positive whole number"),
            ))
        }
    };
    let distortion = Distortion {
        k1: d[0],
        k2: d[1],
        p1: d[2],
        p2: d[3],
        k3: d.get(4).copied().unwrap_or(0.0),
    };
    PinholeCamera::new(
        size(resolution[0])?,
        size(resolution[1])?,
        intrinsics[0],
        intrinsics[1],
        intrinsics[2],
        intrinsics[3],
        distortion,
    )
    .map_err(|source| {
        CalibrationError::InFile {
            path: path.to_path_buf(),
            source: Box::new(source),
        }
        .into()
    })
}

/// `T_BS`: the camera (sensor) frame in the body frame, i.e. `body_from_camera`.
fn body_from_sensor(sensor: &YamlFields, path: &Path) -> Result<Isometry3<f64>, DatasetError> {
    for key in ["T_BS.rows", "T_BS.cols"] {
        if let Some(n) = sensor.number(key)?
            && n != 4.0
        {
            return Err(DatasetError::malformed(
                path,
                sensor.line_of(key),
                format!("`{key}` is {n}, expected 4"),
            ));
        }
    }
    let data = sensor.numbers("T_BS.data", &[16])?;
    let line = sensor.line_of("T_BS.data");
    let m = Matrix4::from_row_slice(&data);
    let bottom = (m.fixed_view::<1, 4>(3, 0) - nalgebra::RowVector4::new(0.0, 0.0, 0.0, 1.0))
        .abs()
        .max();
    if bottom > ROTATION_ORTHONORMALITY_TOLERANCE {
        return Err(DatasetError::malformed(
            path,
            line,
            "`T_BS.data` last row is not [0, 0, 0, 1]",
        ));
    }
    let rotation: Matrix3<f64> = m.fixed_view::<3, 3>(0, 0).into_owned();
    check_rotation(path, line, &rotation)?;
    Ok(Isometry3::from_parts(
        Translation3::from(Vector3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)])),
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix(&rotation)),
    ))
}

/// `state_groundtruth_estimate0/data.csv`: stamps (ns) and `world_from_body` poses.
fn read_ground_truth(path: &Path) -> Result<(Vec<i64>, Vec<Isometry3<f64>>), DatasetError> {
    let text = read_text(path, "EuRoC ground truth")?;
    let mut stamps = Vec::new();
    let mut poses = Vec::new();
    for (line, content) in data_lines(&text) {
        let fields: Vec<&str> = content.split(',').map(str::trim).collect();
        if fields.len() < 8 {
            return Err(DatasetError::malformed(
                path,
                line,
                format!(
                    "expected at least 8 comma-separated values (timestamp, p xyz, q wxyz), found {}",
                    fields.len()
                ),
            ));
        }
        stamps.push(nanoseconds(path, line, fields[0])?);
        let v: Vec<f64> = fields[1..8]
            .iter()
            .map(|f| number(path, line, f))
            .collect::<Result<_, _>>()?;
        poses.push(pose_from_quaternion(
            path,
            line,
            [v[0], v[1], v[2]],
            [v[3], v[4], v[5], v[6]],
        )?);
    }
    Ok((stamps, poses))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_t_bs_from_the_real_sensor_yaml() {
        let Some(dir) = crate::shared_dataset_for_test("euroc-v101-layout-sample") else {
            return;
        };
        let path = dir.join("mav0/cam0/sensor.yaml");
        let sensor = YamlFields::parse(&std::fs::read_to_string(&path).unwrap(), &path).unwrap();
        let body_from_camera = body_from_sensor(&sensor, &path).unwrap();
        let expected = Vector3::new(-0.0216401454975, -0.064676986768, 0.00981073058949);
        assert!((body_from_camera.translation.vector - expected).norm() < 1e-15);
        let r = body_from_camera.rotation.to_rotation_matrix();
        // data row 2: 0.999557249008, 0.0149672133247, 0.025715529948
        assert!((r[(1, 0)] - 0.999557249008).abs() < 1e-6, "{r}");
        assert!((r[(0, 1)] - -0.999880929698).abs() < 1e-6, "{r}");
        assert_eq!(sensor.scalar("camera_model"), Some((18, "pinhole")));
    }
}
