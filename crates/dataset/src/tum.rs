//! TUM RGB-D layout: `rgb.txt` (`timestamp filename`), optional `groundtruth.txt`
//! (`timestamp tx ty tz qx qy qz qw`), `#` comments. The benchmark ships no calibration file, so
//! one is looked for beside them (see [`crate::CALIBRATION_FILE_NAMES`]) or passed explicitly.

use std::path::Path;

use crate::associate::{TUM_MAX_DIFFERENCE_S, associate};
use crate::images::ImageFiles;
use crate::text::{
    check_increasing, data_lines, folder_name, number, numbers, pose_from_quaternion, read_text,
};
use crate::{DatasetError, Sequence, find_calibration};

pub(crate) fn open(
    dir: &Path,
    calibration: Option<&Path>,
    ground_truth: Option<&Path>,
) -> Result<Sequence, DatasetError> {
    if !dir.is_dir() {
        return Err(DatasetError::MissingFile {
            path: dir.to_path_buf(),
            what: "TUM sequence folder",
        });
    }
    let calibration_path = match calibration {
        Some(path) => path.to_path_buf(),
        None => find_calibration(dir)?,
    };
    let calibration = geometry::load_calibration(&calibration_path)?;

    let rgb_path = dir.join("rgb.txt");
    let text = read_text(&rgb_path, "TUM image list")?;
    let mut stamps = Vec::new();
    let mut paths = Vec::new();
    for (line, content) in data_lines(&text) {
        let fields: Vec<&str> = content.split_whitespace().collect();
        if fields.len() != 2 {
            return Err(DatasetError::malformed(
                &rgb_path,
                line,
                format!(
                    "expected `timestamp filename`, found {} fields",
                    fields.len()
                ),
            ));
        }
        stamps.push((line, number(&rgb_path, line, fields[0])?));
        let image = dir.join(fields[1]);
        if !image.is_file() {
            return Err(DatasetError::ListedImageMissing {
                path: image,
                listed_in: rgb_path,
                line,
            });
        }
        paths.push(image);
    }
    if paths.is_empty() {
        return Err(DatasetError::NoImages { dir: rgb_path });
    }
    check_increasing(&rgb_path, &stamps)?;
    let timestamps: Vec<f64> = stamps.iter().map(|&(_, t)| t).collect();

    let default_gt = dir.join("groundtruth.txt");
    let gt_path = match ground_truth {
        Some(path) => Some(path),
        None => default_gt.is_file().then_some(default_gt.as_path()),
    };
    let ground_truth = match gt_path {
        Some(path) => {
            let (gt_stamps, poses) = read_tum_trajectory(path)?;
            associate(&timestamps, &gt_stamps, TUM_MAX_DIFFERENCE_S)
                .into_iter()
                .map(|m| m.map(|i| poses[i]))
                .collect()
        }
        None => Vec::new(),
    };

    Sequence::new(
        format!("tum:{}", folder_name(dir)),
        calibration.camera,
        calibration.frame_rate_hz,
        timestamps,
        ground_truth,
        Box::new(ImageFiles::new(paths)),
    )
}

/// Reads a TUM trajectory file: stamps and `world_from_camera` poses, in file order.
pub fn read_tum_trajectory(
    path: &Path,
) -> Result<(Vec<f64>, Vec<nalgebra::Isometry3<f64>>), DatasetError> {
    let text = read_text(path, "ground-truth trajectory")?;
    let mut stamps = Vec::new();
    let mut poses = Vec::new();
    for (line, content) in data_lines(&text) {
        let v = numbers(path, line, content, 8)?;
        stamps.push(v[0]);
        poses.push(pose_from_quaternion(
            path,
            line,
            [v[1], v[2], v[3]],
            [v[7], v[4], v[5], v[6]],
        )?);
    }
    Ok((stamps, poses))
}
