//! Each kind of broken input gives its documented error, naming the file (and line).

mod common;

use std::path::{Path, PathBuf};

use common::{FLAT_CALIBRATION, assert_mentions, write, write_grey_png};
use dataset::{
    DatasetError, FrameSource, Sequence, SpecOptions, open_euroc, open_images, open_kitti,
    open_spec, open_tum,
};
use geometry::{CalibrationError, PinholeCamera};

fn tum_dir(dir: &Path) {
    write(&dir.join("camera.yaml"), FLAT_CALIBRATION);
    write(
        &dir.join("rgb.txt"),
        "# timestamp filename\n0.0 rgb/0.png\n0.1 rgb/1.png\n",
    );
    write_grey_png(&dir.join("rgb/0.png"), 8, 6, 0);
    write_grey_png(&dir.join("rgb/1.png"), 8, 6, 0);
    write(
        &dir.join("groundtruth.txt"),
        "# gt\n0.0 0 0 0 0 0 0 1\n0.1 0 0 0 0 0 0 1\n",
    );
}

fn kitti_dir(root: &Path) -> PathBuf {
    let seq = root.join("sequences/00");
    write_grey_png(&seq.join("image_0/000000.png"), 8, 6, 0);
    write_grey_png(&seq.join("image_0/000001.png"), 8, 6, 0);
    write(&seq.join("times.txt"), "0.0\n0.1\n");
    write(
        &seq.join("calib.txt"),
        "P0: 10 0 3.5 0 0 11 2.5 0 0 0 1 0\n",
    );
    write(
        &root.join("poses/00.txt"),
        "1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 0 0 0 1 1\n",
    );
    seq
}

const SENSOR_YAML: &str = "%YAML:1.0\nT_BS:\n  cols: 4\n  rows: 4\n  data: [1.0, 0.0, 0.0, 0.0,\n    0.0, 1.0, 0.0, 0.0,\n    0.0, 0.0, 1.0, 0.0,\n    0.0, 0.0, 0.0, 1.0]\nrate_hz: 20\nresolution: [8, 6]\ncamera_model: pinhole\nintrinsics: [10.0, 10.0, 4.0, 3.0] #fu, fv, cu, cv\ndistortion_model: radial-tangential\ndistortion_coefficients: [0.0, 0.0, 0.0, 0.0]\n";

fn euroc_dir(root: &Path) {
    let cam0 = root.join("mav0/cam0");
    write(&cam0.join("sensor.yaml"), SENSOR_YAML);
    write(
        &cam0.join("data.csv"),
        "#timestamp [ns],filename\n1000,1000.png\n2000,2000.png\n",
    );
    write_grey_png(&cam0.join("data/1000.png"), 8, 6, 0);
    write_grey_png(&cam0.join("data/2000.png"), 8, 6, 0);
}

fn message(err: &DatasetError) -> String {
    err.to_string()
}

#[test]
fn malformed_lines_name_file_and_line() {
    let tmp = tempfile::tempdir().unwrap();
    tum_dir(tmp.path());
    let gt = tmp.path().join("groundtruth.txt");
    write(&gt, "# gt\n0.0 0 0 0 0 0 0 1\n0.1 0 0 0 1\n");
    let err = open_tum(tmp.path()).unwrap_err();
    assert!(
        matches!(err, DatasetError::Malformed { line: 3, .. }),
        "{err:?}"
    );
    assert_eq!(
        message(&err),
        format!("{}:3: expected 8 numbers, found 5", gt.display())
    );

    write(&gt, "0.0 0 0 0 0 0 0 1\n0.1 0 0 zero 0 0 0 1\n");
    assert_mentions(
        &message(&open_tum(tmp.path()).unwrap_err()),
        &["groundtruth.txt:2:", "`zero` is not a finite number"],
    );

    // A quaternion that is not unit.
    write(&gt, "0.0 0 0 0 0 0 0 3\n");
    assert_mentions(
        &message(&open_tum(tmp.path()).unwrap_err()),
        &["groundtruth.txt:1:", "norm 3"],
    );

    tum_dir(tmp.path());
    write(&tmp.path().join("rgb.txt"), "0.0 rgb/0.png extra\n");
    assert_mentions(
        &message(&open_tum(tmp.path()).unwrap_err()),
        &["rgb.txt:1:", "found 3 fields"],
    );

    // Timestamps going backwards.
    write(
        &tmp.path().join("rgb.txt"),
        "0.1 rgb/0.png\n# c\n0.0 rgb/1.png\n",
    );
    assert_mentions(
        &message(&open_tum(tmp.path()).unwrap_err()),
        &["rgb.txt:3:", "not after the previous one"],
    );

    let seq = kitti_dir(tmp.path());
    write(&seq.join("times.txt"), "0.0\n0.1 0.2\n");
    assert_mentions(
        &message(&open_kitti(&seq, None).unwrap_err()),
        &["times.txt:2:", "expected 1 number, found 2"],
    );
    write(&seq.join("times.txt"), "0.0\n0.1\n");
    write(
        &tmp.path().join("poses/00.txt"),
        "1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1\n",
    );
    assert_mentions(
        &message(&open_kitti(&seq, None).unwrap_err()),
        &["poses/00.txt:2:", "expected 12 numbers, found 6"],
    );
    // A 3×4 whose left block is not a rotation.
    write(
        &tmp.path().join("poses/00.txt"),
        "1 0 0 0 0 1 0 0 0 0 1 0\n2 0 0 0 0 1 0 0 0 0 1 0\n",
    );
    assert_mentions(
        &message(&open_kitti(&seq, None).unwrap_err()),
        &["poses/00.txt:2:", "not a rotation matrix"],
    );

    let euroc = tmp.path().join("euroc");
    euroc_dir(&euroc);
    let csv = euroc.join("mav0/cam0/data.csv");
    write(
        &csv,
        "#timestamp [ns],filename\n1000,1000.png\n2000;2000.png\n",
    );
    assert_mentions(
        &message(&open_euroc(&euroc).unwrap_err()),
        &["cam0/data.csv:3:", "found 1 fields"],
    );
    write(&csv, "#timestamp [ns],filename\n1e3,1000.png\n");
    assert_mentions(
        &message(&open_euroc(&euroc).unwrap_err()),
        &[
            "cam0/data.csv:2:",
            "`1e3` is not a timestamp in nanoseconds",
        ],
    );
}

#[test]
fn missing_files_are_named() {
    let tmp = tempfile::tempdir().unwrap();
    let seq = kitti_dir(tmp.path());
    std::fs::remove_file(seq.join("times.txt")).unwrap();
    let err = open_kitti(&seq, None).unwrap_err();
    assert!(matches!(&err, DatasetError::MissingFile { path, .. } if path.ends_with("times.txt")));
    assert_mentions(
        &message(&err),
        &["KITTI times.txt not found", "sequences/00/times.txt"],
    );

    let err = open_kitti(tmp.path().join("sequences/99"), None).unwrap_err();
    assert_mentions(
        &message(&err),
        &["KITTI sequence folder not found", "sequences/99"],
    );

    // An explicit ground-truth file that does not exist.
    let seq = kitti_dir(tmp.path());
    let err = open_kitti(&seq, Some(&tmp.path().join("nope.txt"))).unwrap_err();
    assert_mentions(&message(&err), &["not found", "nope.txt"]);

    let tum = tmp.path().join("tum");
    tum_dir(&tum);
    std::fs::remove_file(tum.join("rgb.txt")).unwrap();
    assert_mentions(
        &message(&open_tum(&tum).unwrap_err()),
        &["not found", "tum/rgb.txt"],
    );

    tum_dir(&tum);
    std::fs::remove_file(tum.join("rgb/1.png")).unwrap();
    let err = open_tum(&tum).unwrap_err();
    assert!(
        matches!(err, DatasetError::ListedImageMissing { line: 3, .. }),
        "{err:?}"
    );
    assert_mentions(&message(&err), &["rgb.txt:3:", "rgb/1.png does not exist"]);

    tum_dir(&tum);
    std::fs::remove_file(tum.join("camera.yaml")).unwrap();
    let err = open_tum(&tum).unwrap_err();
    assert!(matches!(err, DatasetError::NoCalibration { .. }), "{err:?}");
    assert_mentions(
        &message(&err),
        &["camera.yaml, calib.yaml, calibration.toml"],
    );

    let euroc = tmp.path().join("euroc");
    euroc_dir(&euroc);
    std::fs::remove_file(euroc.join("mav0/cam0/sensor.yaml")).unwrap();
    assert_mentions(
        &message(&open_euroc(&euroc).unwrap_err()),
        &["EuRoC camera calibration not found", "cam0/sensor.yaml"],
    );
    assert_mentions(
        &message(&open_euroc(tmp.path().join("empty")).unwrap_err()),
        &["EuRoC mav0 folder not found"],
    );
    // A ground-truth folder without its data.csv.
    euroc_dir(&euroc);
    std::fs::create_dir_all(euroc.join("mav0/state_groundtruth_estimate0")).unwrap();
    assert_mentions(
        &message(&open_euroc(&euroc).unwrap_err()),
        &[
            "EuRoC ground truth not found",
            "state_groundtruth_estimate0/data.csv",
        ],
    );

    let calib = tmp.path().join("cam.yaml");
    write(&calib, FLAT_CALIBRATION);
    std::fs::create_dir_all(tmp.path().join("no_images")).unwrap();
    let err = open_images(tmp.path().join("no_images"), &calib, None).unwrap_err();
    assert!(matches!(err, DatasetError::NoImages { .. }), "{err:?}");
    let err = open_images(tmp.path().join("absent"), &calib, None).unwrap_err();
    assert_mentions(&message(&err), &["image folder not found", "absent"]);
}

#[test]
fn mismatched_counts_name_both_files_and_counts() {
    let tmp = tempfile::tempdir().unwrap();
    let seq = kitti_dir(tmp.path());
    write(&seq.join("times.txt"), "0.0\n0.1\n0.2\n");
    let err = open_kitti(&seq, None).unwrap_err();
    assert_eq!(
        message(&err),
        format!(
            "{} has 3 timestamps but {} has 2 images",
            seq.join("times.txt").display(),
            seq.join("image_0").display()
        )
    );

    write(&seq.join("times.txt"), "0.0\n0.1\n");
    write(
        &tmp.path().join("poses/00.txt"),
        "1 0 0 0 0 1 0 0 0 0 1 0\n",
    );
    let err = open_kitti(&seq, None).unwrap_err();
    assert!(
        matches!(
            err,
            DatasetError::CountMismatch {
                left_count: 1,
                right_count: 2,
                ..
            }
        ),
        "{err:?}"
    );
    assert_mentions(
        &message(&err),
        &["poses/00.txt has 1 poses", "times.txt has 2 timestamps"],
    );

    // Sequence::new refuses ground truth of another length.
    let camera = PinholeCamera::ideal(8, 6, 10.0, 10.0, 4.0, 3.0).unwrap();
    let source = Box::new(dataset::ImageFiles::new(Vec::new()));
    let err = Sequence::new("t", camera, None, vec![0.0, 1.0], vec![None], source).unwrap_err();
    assert_eq!(
        message(&err),
        "sequence t: 2 timestamps but 1 ground-truth entries"
    );
    let source = Box::new(dataset::ImageFiles::new(Vec::new()));
    let err = Sequence::new("t", camera, None, vec![0.0, 0.0], vec![], source).unwrap_err();
    assert!(
        matches!(err, DatasetError::TimestampsNotIncreasing { index: 1, .. }),
        "{err:?}"
    );
}

#[test]
fn corrupt_images_are_errors_naming_the_file() {
    let tmp = tempfile::tempdir().unwrap();
    tum_dir(tmp.path());
    let bad = tmp.path().join("rgb/1.png");
    std::fs::write(&bad, b"this is not a png at all, just garbage bytes").unwrap();
    // Opening is lazy: only the frame that is decoded fails.
    let seq = open_tum(tmp.path()).unwrap();
    assert!(seq.frame(0).is_ok());
    let err = seq.frame(1).unwrap_err();
    assert!(matches!(err, DatasetError::ImageDecode { .. }), "{err:?}");
    assert_mentions(&message(&err), &["cannot decode image", "rgb/1.png"]);

    // A real PNG cut in half.
    let good = std::fs::read(tmp.path().join("rgb/0.png")).unwrap();
    std::fs::write(&bad, &good[..good.len() / 2]).unwrap();
    let err = seq.frame(1).unwrap_err();
    assert_mentions(&message(&err), &["cannot decode image", "rgb/1.png"]);

    // PNG signature followed by garbage.
    let mut fake = b"\x89PNG\r\n\x1a\n".to_vec();
    fake.extend(std::iter::repeat_n(0xAB, 100));
    std::fs::write(&bad, &fake).unwrap();
    assert_mentions(&message(&seq.frame(1).unwrap_err()), &["rgb/1.png"]);

    // KITTI reads the first image's header at open (for the size), so it fails there.
    let kitti = kitti_dir(&tmp.path().join("k"));
    std::fs::write(kitti.join("image_0/000000.png"), b"garbage").unwrap();
    assert_mentions(
        &message(&open_kitti(&kitti, None).unwrap_err()),
        &["cannot decode image", "000000.png"],
    );

    // An image of another size than the camera's.
    write_grey_png(&bad, 4, 4, 0);
    let err = seq.frame(1).unwrap_err();
    assert!(matches!(err, DatasetError::ImageSize { .. }), "{err:?}");
    assert_mentions(&message(&err), &["rgb/1.png is 4x4 but the camera is 8x6"]);
}

#[test]
fn missing_calibration_fields_are_named() {
    let tmp = tempfile::tempdir().unwrap();
    tum_dir(tmp.path());
    write(
        &tmp.path().join("camera.yaml"),
        &FLAT_CALIBRATION.replace("fx: 10.0\n", ""),
    );
    let err = open_tum(tmp.path()).unwrap_err();
    assert!(
        matches!(&err, DatasetError::Calibration(CalibrationError::Missing { field, .. }) if field == "fx"),
        "{err:?}"
    );
    assert_mentions(&message(&err), &["camera.yaml", "missing field `fx`"]);

    let euroc = tmp.path().join("euroc");
    euroc_dir(&euroc);
    let sensor = euroc.join("mav0/cam0/sensor.yaml");
    write(
        &sensor,
        &SENSOR_YAML.replace("intrinsics: [10.0, 10.0, 4.0, 3.0] #fu, fv, cu, cv\n", ""),
    );
    assert_mentions(
        &message(&open_euroc(&euroc).unwrap_err()),
        &["sensor.yaml", "missing field `intrinsics`"],
    );
    write(
        &sensor,
        &SENSOR_YAML.replace("[10.0, 10.0, 4.0, 3.0]", "[10.0, 10.0, 4.0]"),
    );
    assert_mentions(
        &message(&open_euroc(&euroc).unwrap_err()),
        &["sensor.yaml:12:", "`intrinsics` has 3 values, expected 4"],
    );
    write(
        &sensor,
        &SENSOR_YAML.replace("    0.0, 0.0, 0.0, 1.0]", "    0.0, 0.0, 0.0]"),
    );
    assert_mentions(
        &message(&open_euroc(&euroc).unwrap_err()),
        &["sensor.yaml:5:", "`T_BS.data` has 15 values, expected 16"],
    );
    write(&sensor, &SENSOR_YAML.replace("pinhole", "omni"));
    assert_mentions(
        &message(&open_euroc(&euroc).unwrap_err()),
        &["unsupported camera type `omni`"],
    );
    write(
        &sensor,
        &SENSOR_YAML.replace("intrinsics: [10.0,", "intrinsics: [-10.0,"),
    );
    assert_mentions(
        &message(&open_euroc(&euroc).unwrap_err()),
        &["sensor.yaml", "fx"],
    );

    let seq = kitti_dir(&tmp.path().join("k"));
    write(
        &seq.join("calib.txt"),
        "P1: 10 0 3.5 0 0 11 2.5 0 0 0 1 0\n",
    );
    assert_mentions(
        &message(&open_kitti(&seq, None).unwrap_err()),
        &["calib.txt", "missing field `P0`"],
    );
    write(&seq.join("calib.txt"), "P0: 10 0 3.5 0 0 11 2.5 0 0 0 1\n");
    assert_mentions(
        &message(&open_kitti(&seq, None).unwrap_err()),
        &["calib.txt:1:", "expected 12 numbers, found 11"],
    );
    // A principal point outside the 8×6 image.
    write(&seq.join("calib.txt"), "P0: 10 0 30 0 0 11 2.5 0 0 0 1 0\n");
    assert_mentions(
        &message(&open_kitti(&seq, None).unwrap_err()),
        &["calib.txt", "cx"],
    );
}

#[test]
fn bad_specs_and_ranges() {
    let err = open_spec("synthetic:loop?seed=1", &SpecOptions::default()).unwrap_err();
    assert!(matches!(&err, DatasetError::UnknownKind { kind, .. } if kind == "synthetic"));
    assert_eq!(
        message(&err),
        "unknown sequence kind `synthetic` in `synthetic:loop?seed=1` (known kinds: tum, euroc, kitti, images)"
    );
    assert_mentions(
        &message(&open_spec("/data/kitti", &SpecOptions::default()).unwrap_err()),
        &["expected KIND:PATH"],
    );
    assert_mentions(
        &message(&open_spec("kitti:", &SpecOptions::default()).unwrap_err()),
        &["path after `:` is empty"],
    );
    let options = SpecOptions {
        frame_rate_hz: Some(10.0),
        ..SpecOptions::default()
    };
    assert_mentions(
        &message(&open_spec("kitti:/x", &options).unwrap_err()),
        &["option `frame_rate_hz` does not apply to `kitti`"],
    );

    let tmp = tempfile::tempdir().unwrap();
    let seq = open_kitti(kitti_dir(tmp.path()), None).unwrap();
    let err = seq.frame(2).unwrap_err();
    assert_eq!(
        message(&err),
        "frame 2 out of range: sequence kitti:00 has 2 frames"
    );
    let err = seq.truncated(1..3).unwrap_err();
    assert_eq!(
        message(&err),
        "frame range 1..3 is not inside 0..2 of sequence kitti:00"
    );

    // Image folders with non-numeric names and no frame rate anywhere.
    let calib = tmp.path().join("cam.yaml");
    write(&calib, &FLAT_CALIBRATION.replace("fps: 30\n", ""));
    write_grey_png(&tmp.path().join("f/a.png"), 8, 6, 0);
    let err = open_images(tmp.path().join("f"), &calib, None).unwrap_err();
    assert!(matches!(err, DatasetError::NoFrameRate { .. }), "{err:?}");
    assert!(open_images(tmp.path().join("f"), &calib, Some(0.0)).is_err());
    // Two names giving the same stamp.
    write_grey_png(&tmp.path().join("g/1.png"), 8, 6, 0);
    write_grey_png(&tmp.path().join("g/01.png"), 8, 6, 0);
    let err = open_images(tmp.path().join("g"), &calib, None).unwrap_err();
    assert_mentions(&message(&err), &["01.png", "1.png", "same timestamp 1"]);
}

/// A source that always fails, to check errors pass through `frame` unchanged.
struct Broken;

impl FrameSource for Broken {
    fn load(&self, index: usize) -> Result<image::GrayImage, DatasetError> {
        Err(DatasetError::FrameOutOfRange {
            name: "broken".to_string(),
            index,
            len: 0,
        })
    }
}

#[test]
fn source_errors_pass_through() {
    let camera = PinholeCamera::ideal(8, 6, 10.0, 10.0, 4.0, 3.0).unwrap();
    let seq = Sequence::new("b", camera, None, vec![0.0], vec![], Box::new(Broken)).unwrap();
    assert_mentions(&message(&seq.frame(0).unwrap_err()), &["sequence broken"]);
    assert_eq!(seq.describe_frame(0), "frame 0");
}
