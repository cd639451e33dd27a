//! KITTI odometry layout: `sequences/XX/{image_0/, times.txt, calib.txt}` and
//! `poses/XX.txt` (12 numbers a line: 3×4 row-major camera-0-to-world, i.e. `world_from_camera`).
//! The images are rectified, so the camera has no distortion; its intrinsics come from `P0`.

use std::path::{Path, PathBuf};

use geometry::{CalibrationError, PinholeCamera};
use nalgebra::Isometry3;

use crate::images::{ImageFiles, image_size, list_images};
use crate::text::{
    check_increasing, data_lines, folder_name, number, numbers, pose_from_3x4, read_text,
};
use crate::{DatasetError, Sequence};

/// KITTI's cameras are triggered at 10 Hz (Geiger et al., "Vision meets Robotics", IJRR 2013).
pub const KITTI_FRAME_RATE_HZ: f64 = 10.0;

pub(crate) fn open(
    sequence_dir: &Path,
    ground_truth: Option<&Path>,
) -> Result<Sequence, DatasetError> {
    if !sequence_dir.is_dir() {
        return Err(DatasetError::MissingFile {
            path: sequence_dir.to_path_buf(),
            what: "KITTI sequence folder",
        });
    }
    let sequence = folder_name(sequence_dir);
    let image_dir = sequence_dir.join("image_0");
    let images = list_images(&image_dir)?;
    let Some(first_image) = images.first() else {
        return Err(DatasetError::NoImages { dir: image_dir });
    };

    let times_path = sequence_dir.join("times.txt");
    let text = read_text(&times_path, "KITTI times.txt")?;
    let mut stamps = Vec::new();
    for (line, content) in data_lines(&text) {
        let fields: Vec<&str> = content.split_whitespace().collect();
        if fields.len() != 1 {
            return Err(DatasetError::malformed(
                &times_path,
                line,
                format!("expected 1 number, found {}", fields.len()),
            ));
        }
        stamps.push((line, number(&times_path, line, fields[0])?));
    }
    check_increasing(&times_path, &stamps)?;
    if stamps.len() != images.len() {
        return Err(DatasetError::CountMismatch {
            left: times_path,
            left_count: stamps.len(),
            left_unit: "timestamps",
            right: image_dir,
            right_count: images.len(),
            right_unit: "images",
        });
    }

    let calib_path = sequence_dir.join("calib.txt");
    let (width, height) = image_size(first_image)?;
    let camera = read_p0_camera(&calib_path, width, height)?;

    let default_poses = default_poses_path(sequence_dir, &sequence);
    let poses_path = match ground_truth {
        Some(path) => Some(path.to_path_buf()),
        None => default_poses.filter(|p| p.is_file()),
    };
    let ground_truth = match poses_path {
        Some(path) => {
            let poses = read_kitti_poses(&path)?;
            if poses.len() != stamps.len() {
                return Err(DatasetError::CountMismatch {
                    left: path,
                    left_count: poses.len(),
                    left_unit: "poses",
                    right: times_path,
                    right_count: stamps.len(),
                    right_unit: "timestamps",
                });
            }
            poses.into_iter().map(Some).collect()
        }
        None => Vec::new(),
    };

    Sequence::new(
        format!("kitti:{sequence}"),
        camera,
        Some(KITTI_FRAME_RATE_HZ),
        stamps.into_iter().map(|(_, t)| t).collect(),
        ground_truth,
        Box::new(ImageFiles::new(images)),
    )
}

/// `sequences/XX` → `poses/XX.txt` two levels up.
fn default_poses_path(sequence_dir: &Path, sequence: &str) -> Option<PathBuf> {
    let resolved = std::fs::canonicalize(sequence_dir).ok()?;
    let root = resolved.parent()?.parent()?;
    Some(root.join("poses").join(format!("{sequence}.txt")))
}

/// The camera of `P0` in `calib.txt` (rows `P0: 12 numbers`; unlabelled rows are P0, P1, ...).
fn read_p0_camera(path: &Path, width: u32, height: u32) -> Result<PinholeCamera, DatasetError> {
    let text = read_text(path, "KITTI calib.txt")?;
    let mut first_unlabelled = None;
    let mut p0 = None;
    for (line, content) in data_lines(&text) {
        match content.split_once(':') {
            Some((label, rest)) => {
                if label.trim() == "P0" {
                    p0 = Some((line, rest.trim()));
                    break;
                }
            }
            None => {
                if first_unlabelled.is_none() {
                    first_unlabelled = Some((line, content));
                }
            }
        }
    }
    let Some((line, row)) = p0.or(first_unlabelled) else {
        return Err(CalibrationError::Missing {
            path: path.to_path_buf(),
            field: "P0".to_string(),
        }
        .into());
    };
    let p = numbers(path, line, row, 12)?;
    // P0 = K [I | 0] for the reference camera: fx 0 cx 0 / 0 fy cy 0 / 0 0 1 0.
    PinholeCamera::ideal(width, height, p[0], p[5], p[2], p[6]).map_err(|source| {
        CalibrationError::InFile {
            path: path.to_path_buf(),
            source: Box::new(source),
        }
        .into()
    })
}

/// Reads a KITTI poses file (one 3×4 row-major `world_from_camera` per line).
pub fn read_kitti_poses(path: &Path) -> Result<Vec<Isometry3<f64>>, DatasetError> {
    let text = read_text(path, "KITTI poses")?;
    data_lines(&text)
        .map(|(line, content)| pose_from_3x4(path, line, &numbers(path, line, content, 12)?))
        .collect()
}
