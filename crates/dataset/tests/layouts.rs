//! Hand-made examples of each layout, with exact expected frames, stamps and poses.

mod common;

use std::f64::consts::FRAC_PI_2;
use std::path::Path;

use common::{FLAT_CALIBRATION, write, write_grey_png, write_rgb_png};
use dataset::{SpecOptions, open_euroc, open_images, open_kitti, open_spec, open_tum};
use nalgebra::{Isometry3, UnitQuaternion, Vector3};

fn assert_pose(pose: &Isometry3<f64>, translation: [f64; 3], rotation: UnitQuaternion<f64>) {
    let dt = (pose.translation.vector - Vector3::from(translation)).norm();
    let dr = pose.rotation.angle_to(&rotation);
    assert!(
        dt < 1e-9 && dr < 1e-9,
        "pose {pose} != {translation:?} {rotation}: {dt} {dr}"
    );
}

fn rz(angle: f64) -> UnitQuaternion<f64> {
    UnitQuaternion::from_axis_angle(&Vector3::z_axis(), angle)
}

fn make_tum(dir: &Path) {
    write(&dir.join("camera.yaml"), FLAT_CALIBRATION);
    write(
        &dir.join("rgb.txt"),
        "# color images\n# timestamp filename\n1.000 rgb/1.000.png\n1.033 rgb/1.033.png\n\n1.066 rgb/1.066.png\n",
    );
    write_grey_png(&dir.join("rgb/1.000.png"), 8, 6, 10);
    write_grey_png(&dir.join("rgb/1.033.png"), 8, 6, 20);
    write_rgb_png(&dir.join("rgb/1.066.png"), 8, 6, [100, 150, 200]);
    write(
        &dir.join("groundtruth.txt"),
        "# ground truth trajectory\n# timestamp tx ty tz qx qy qz qw\n\
         0.990 1 2 3 0 0 0 1\n\
         1.050 4 5 6 0 0 0.7071067811865476 0.7071067811865476\n\
         1.500 7 8 9 0 0 0 1\n",
    );
}

#[test]
fn tum_frames_and_associated_ground_truth() {
    let tmp = tempfile::tempdir().unwrap();
    make_tum(tmp.path());
    let seq = open_tum(tmp.path()).unwrap();
    assert_eq!(seq.len(), 3);
    assert_eq!(seq.timestamps, vec![1.0, 1.033, 1.066]);
    assert_eq!(seq.frame_rate_hz, Some(30.0));
    assert_eq!(
        (seq.camera.width, seq.camera.fx, seq.camera.cy),
        (8, 10.0, 2.5)
    );
    assert!(seq.name.starts_with("tum:"), "{}", seq.name);
    // 0.99 ↔ 1.000 (Δ 0.010); 1.05 is nearer to 1.066 (Δ 0.016) than to 1.033 (Δ 0.017), and is
    // used once, so 1.033 gets nothing; 1.5 is too far from everything.
    assert_eq!(seq.ground_truth.len(), 3);
    assert_pose(
        seq.ground_truth[0].as_ref().unwrap(),
        [1.0, 2.0, 3.0],
        rz(0.0),
    );
    assert!(seq.ground_truth[1].is_none());
    assert_pose(
        seq.ground_truth[2].as_ref().unwrap(),
        [4.0, 5.0, 6.0],
        rz(FRAC_PI_2),
    );
    assert!(seq.has_ground_truth());

    let frames: Vec<_> = seq.frames().collect::<Result<_, _>>().unwrap();
    let values: Vec<u8> = frames
        .iter()
        .map(|f| f.image.get_pixel(3, 2).0[0])
        .collect();
    // The RGB frame becomes grey with BT.601: 0.299·100 + 0.587·150 + 0.114·200 = 140.75.
    assert_eq!(values, vec![10, 20, 141]);
    assert_eq!((frames[2].index, frames[2].timestamp), (2, 1.066));
}

#[test]
fn tum_without_ground_truth_has_an_empty_vector() {
    let tmp = tempfile::tempdir().unwrap();
    make_tum(tmp.path());
    std::fs::remove_file(tmp.path().join("groundtruth.txt")).unwrap();
    let seq = open_tum(tmp.path()).unwrap();
    assert!(seq.ground_truth.is_empty());
    assert!(!seq.has_ground_truth());
}

const SENSOR_YAML: &str = "%YAML:1.0
# General sensor definitions.
sensor_type: camera
comment: test camera (hand-made)

# Sensor extrinsics wrt. the body-frame.
T_BS:
  cols: 4
  rows: 4
  data: [0.0, -1.0, 0.0, 1.0,
         1.0, 0.0, 0.0, 2.0,
         0.0, 0.0, 1.0, 3.0,
         0.0, 0.0, 0.0, 1.0]

# Camera specific definitions.
rate_hz: 20
resolution: [8, 6]
camera_model: pinhole
intrinsics: [10.5, 11.5, 3.25, 2.75] #fu, fv, cu, cv
distortion_model: radial-tangential
distortion_coefficients: [-0.1, 0.01, 0.001, 0.0001]
";

fn make_euroc(root: &Path) {
    let cam0 = root.join("mav0/cam0");
    write(&cam0.join("sensor.yaml"), SENSOR_YAML);
    // Windows line endings, as some EuRoC files have.
    write(
        &cam0.join("data.csv"),
        "#timestamp [ns],filename\r\n1000000000,1000000000.png\r\n1050000000,1050000000.png\r\n1100000000,1100000000.png\r\n",
    );
    for (i, ns) in ["1000000000", "1050000000", "1100000000"]
        .iter()
        .enumerate()
    {
        write_grey_png(&cam0.join(format!("data/{ns}.png")), 8, 6, 40 * i as u8);
    }
    let tail = ",0,0,0,0,0,0,0,0,0";
    write(
        &root.join("mav0/state_groundtruth_estimate0/data.csv"),
        &format!(
            "#timestamp, p_RS_R_x [m], p_RS_R_y [m], p_RS_R_z [m], q_RS_w [], q_RS_x [], q_RS_y [], q_RS_z [], v_RS_R_x [m s^-1], v_RS_R_y [m s^-1], v_RS_R_z [m s^-1], b_w_RS_S_x [rad s^-1], b_w_RS_S_y [rad s^-1], b_w_RS_S_z [rad s^-1], b_a_RS_S_x [m s^-2], b_a_RS_S_y [m s^-2], b_a_RS_S_z [m s^-2]\n\
             999000000,10,0,0,1,0,0,0{tail}\n\
             1047000000,20,0,0,1,0,0,0{tail}\n\
             1053000000,30,0,0,1,0,0,0{tail}\n\
             1100000000,0,0,5,0.7071067811865476,0,0,0.7071067811865476{tail}\n"
        ),
    );
}

#[test]
fn euroc_camera_stamps_and_ground_truth_through_t_bs() {
    let tmp = tempfile::tempdir().unwrap();
    make_euroc(tmp.path());
    for path in [tmp.path().to_path_buf(), tmp.path().join("mav0")] {
        let seq = open_euroc(&path).unwrap();
        assert_eq!(seq.len(), 3);
        assert_eq!(seq.timestamps, vec![1.0, 1.05, 1.1]);
        assert_eq!(seq.frame_rate_hz, Some(20.0));
        let c = seq.camera;
        assert_eq!(
            (c.width, c.height, c.fx, c.fy, c.cx, c.cy),
            (8, 6, 10.5, 11.5, 3.25, 2.75)
        );
        let d = c.distortion;
        assert_eq!(
            (d.k1, d.k2, d.p1, d.p2, d.k3),
            (-0.1, 0.01, 0.001, 0.0001, 0.0)
        );
        assert_eq!(
            seq.name,
            format!("euroc:{}", dataset_folder_name(tmp.path()))
        );
        // world_from_camera = world_from_body · T_BS with T_BS = (Rz(90°), [1 2 3]).
        assert_pose(
            seq.ground_truth[0].as_ref().unwrap(),
            [11.0, 2.0, 3.0],
            rz(FRAC_PI_2),
        );
        // Frame 1 (1.050 s) has samples 3 ms away on both sides: more than half the 200 Hz period.
        assert!(seq.ground_truth[1].is_none());
        // Rz(90°)·[1 2 3] = [-2 1 3], plus [0 0 5].
        assert_pose(
            seq.ground_truth[2].as_ref().unwrap(),
            [-2.0, 1.0, 8.0],
            rz(2.0 * FRAC_PI_2),
        );
        assert_eq!(seq.frame(2).unwrap().image.get_pixel(0, 0).0[0], 80);
    }
}

fn dataset_folder_name(path: &Path) -> String {
    std::fs::canonicalize(path)
        .unwrap()
        .file_name()
        .unwrap()
        .to_string_lossy()
        .into_owned()
}

const KITTI_CALIB: &str = "P0: 10 0 3.5 0 0 11 2.5 0 0 0 1 0\nP1: 10 0 3.5 -5 0 11 2.5 0 0 0 1 0\n";

/// `root/sequences/05` with three 8×6 frames and `root/poses/05.txt`.
fn make_kitti(root: &Path) -> std::path::PathBuf {
    let seq = root.join("sequences/05");
    for i in 0..3 {
        write_grey_png(&seq.join(format!("image_0/{i:06}.png")), 8, 6, 50 * i as u8);
    }
    write(
        &seq.join("times.txt"),
        "0.000000e+00\n1.000000e-01\n2.000000e-01\n",
    );
    write(&seq.join("calib.txt"), KITTI_CALIB);
    write(
        &root.join("poses/05.txt"),
        "1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 0 0 0 1 1\n0 -1 0 1 1 0 0 2 0 0 1 3",
    );
    seq
}

#[test]
fn kitti_frames_camera_and_poses() {
    let tmp = tempfile::tempdir().unwrap();
    let seq_dir = make_kitti(tmp.path());
    let seq = open_kitti(&seq_dir, None).unwrap();
    assert_eq!(seq.name, "kitti:05");
    assert_eq!(seq.len(), 3);
    assert_eq!(seq.timestamps, vec![0.0, 0.1, 0.2]);
    assert_eq!(seq.frame_rate_hz, Some(10.0));
    let c = seq.camera;
    assert_eq!(
        (c.width, c.height, c.fx, c.fy, c.cx, c.cy),
        (8, 6, 10.0, 11.0, 3.5, 2.5)
    );
    assert!(c.distortion.is_zero());
    assert_pose(seq.ground_truth[0].as_ref().unwrap(), [0.0; 3], rz(0.0));
    assert_pose(
        seq.ground_truth[1].as_ref().unwrap(),
        [0.0, 0.0, 1.0],
        rz(0.0),
    );
    assert_pose(
        seq.ground_truth[2].as_ref().unwrap(),
        [1.0, 2.0, 3.0],
        rz(FRAC_PI_2),
    );
    let values: Vec<u8> = seq
        .frames()
        .map(|f| f.unwrap().image.get_pixel(7, 5).0[0])
        .collect();
    assert_eq!(values, vec![0, 50, 100]);
}

#[test]
fn kitti_bare_calibration_rows_and_explicit_ground_truth() {
    let tmp = tempfile::tempdir().unwrap();
    let seq_dir = make_kitti(tmp.path());
    // Unlabelled rows: the first is P0.
    write(
        &seq_dir.join("calib.txt"),
        "12 0 3.5 0 0 13 2.5 0 0 0 1 0\n10 0 3.5 -5 0 11 2.5 0 0 0 1 0\n",
    );
    let gt = tmp.path().join("other.txt");
    write(
        &gt,
        "1 0 0 5 0 1 0 0 0 0 1 0\n1 0 0 6 0 1 0 0 0 0 1 0\n1 0 0 7 0 1 0 0 0 0 1 0\n",
    );
    let seq = open_kitti(&seq_dir, Some(&gt)).unwrap();
    assert_eq!((seq.camera.fx, seq.camera.fy), (12.0, 13.0));
    assert_pose(
        seq.ground_truth[2].as_ref().unwrap(),
        [7.0, 0.0, 0.0],
        rz(0.0),
    );

    // No poses file anywhere: no ground truth.
    std::fs::remove_dir_all(tmp.path().join("poses")).unwrap();
    let seq = open_kitti(&seq_dir, None).unwrap();
    assert!(seq.ground_truth.is_empty());
}

#[test]
fn truncated_keeps_a_sub_range_renumbered() {
    let tmp = tempfile::tempdir().unwrap();
    let seq = open_kitti(make_kitti(tmp.path()), None).unwrap();
    let part = seq.truncated(1..3).unwrap();
    assert_eq!(part.len(), 2);
    assert_eq!(part.timestamps, vec![0.1, 0.2]);
    assert_pose(
        part.ground_truth[0].as_ref().unwrap(),
        [0.0, 0.0, 1.0],
        rz(0.0),
    );
    let frame = part.frame(0).unwrap();
    assert_eq!(
        (
            frame.index,
            frame.timestamp,
            frame.image.get_pixel(0, 0).0[0]
        ),
        (0, 0.1, 50)
    );
    let part = part.truncated(1..2).unwrap();
    assert_eq!(part.frame(0).unwrap().image.get_pixel(0, 0).0[0], 100);
    let empty = part.truncated(0..0).unwrap();
    assert!(empty.is_empty() && empty.frames().next().is_none());
}

#[test]
fn image_folder_numeric_stems_are_stamps_in_value_order() {
    let tmp = tempfile::tempdir().unwrap();
    let calib = tmp.path().join("cam.yaml");
    write(&calib, FLAT_CALIBRATION);
    let dir = tmp.path().join("frames");
    for (name, value) in [("10.png", 1), ("9.png", 2), ("100.png", 3), ("1.5.png", 4)] {
        write_grey_png(&dir.join(name), 8, 6, value);
    }
    write(&dir.join("notes.txt"), "not an image");
    let seq = open_images(&dir, &calib, None).unwrap();
    assert_eq!(seq.timestamps, vec![1.5, 9.0, 10.0, 100.0]);
    let values: Vec<u8> = seq
        .frames()
        .map(|f| f.unwrap().image.get_pixel(0, 0).0[0])
        .collect();
    assert_eq!(values, vec![4, 2, 1, 3]);
    assert!(seq.ground_truth.is_empty());
    assert_eq!(seq.name, "images:frames");

    let ns_dir = tmp.path().join("ns");
    write_grey_png(&ns_dir.join("1403715273262142976.png"), 8, 6, 0);
    write_grey_png(&ns_dir.join("1403715273312143104.png"), 8, 6, 0);
    let seq = open_images(&ns_dir, &calib, None).unwrap();
    assert_eq!(
        seq.timestamps,
        vec![
            1_403_715_273.0 + 0.262_142_976,
            1_403_715_273.0 + 0.312_143_104
        ]
    );
}

#[test]
fn image_folder_named_frames_use_the_frame_rate() {
    let tmp = tempfile::tempdir().unwrap();
    let calib = tmp.path().join("cam.yaml");
    write(&calib, FLAT_CALIBRATION); // fps: 30
    for (name, value) in [("frame10.png", 10), ("frame9.png", 9), ("frame1.jpg", 1)] {
        let path = tmp.path().join("f").join(name);
        if name.ends_with(".jpg") {
            std::fs::create_dir_all(path.parent().unwrap()).unwrap();
            image::GrayImage::from_pixel(8, 6, image::Luma([value]))
                .save(&path)
                .unwrap();
        } else {
            write_grey_png(&path, 8, 6, value);
        }
    }
    let dir = tmp.path().join("f");
    let seq = open_images(&dir, &calib, Some(4.0)).unwrap();
    assert_eq!(seq.timestamps, vec![0.0, 0.25, 0.5]);
    assert_eq!(seq.frame_rate_hz, Some(4.0));
    let first = seq.frame(0).unwrap().image.get_pixel(0, 0).0[0];
    assert!(first.abs_diff(1) <= 2, "JPEG frame1 first, got {first}");
    assert_eq!(seq.frame(2).unwrap().image.get_pixel(0, 0).0[0], 10);
    let seq = open_images(&dir, &calib, None).unwrap();
    assert_eq!(seq.timestamps[2], 2.0 / 30.0);
}

#[test]
fn open_spec_dispatches_by_kind_with_options() {
    let tmp = tempfile::tempdir().unwrap();
    let kitti = make_kitti(tmp.path());
    let seq = open_spec(
        &format!("kitti:{}", kitti.display()),
        &SpecOptions::default(),
    )
    .unwrap();
    assert_eq!((seq.name.as_str(), seq.len()), ("kitti:05", 3));

    let tum = tmp.path().join("tum");
    make_tum(&tum);
    let other_calib = tmp.path().join("other.toml");
    write(
        &other_calib,
        "width = 8\nheight = 6\nfx = 20.0\nfy = 20.0\ncx = 4.0\ncy = 3.0\n",
    );
    let options = SpecOptions {
        calibration: Some(other_calib),
        ..SpecOptions::default()
    };
    let seq = open_spec(&format!("tum:{}", tum.display()), &options).unwrap();
    assert_eq!((seq.camera.fx, seq.frame_rate_hz), (20.0, None));

    let euroc = tmp.path().join("euroc");
    make_euroc(&euroc);
    let seq = open_spec(
        &format!("euroc:{}", euroc.display()),
        &SpecOptions::default(),
    )
    .unwrap();
    assert_eq!((seq.name.as_str(), seq.len()), ("euroc:euroc", 3));

    // images: the folder's own calibration file is used when none is given.
    let images = tmp.path().join("imgs");
    write_grey_png(&images.join("a.png"), 8, 6, 0);
    write_grey_png(&images.join("b.png"), 8, 6, 0);
    write(&images.join("calib.yaml"), FLAT_CALIBRATION);
    let options = SpecOptions {
        frame_rate_hz: Some(2.0),
        ..SpecOptions::default()
    };
    let seq = open_spec(&format!("images:{}", images.display()), &options).unwrap();
    assert_eq!(seq.timestamps, vec![0.0, 0.5]);
}

/// A kind defined outside the crate: a flat 8×6 sequence whose length is the text after `flat:`.
fn open_flat(
    rest: &str,
    _options: &SpecOptions,
) -> Result<dataset::Sequence, dataset::DatasetError> {
    struct Flat;
    impl dataset::FrameSource for Flat {
        fn load(&self, index: usize) -> Result<image::GrayImage, dataset::DatasetError> {
            Ok(image::GrayImage::from_pixel(
                8,
                6,
                image::Luma([index as u8]),
            ))
        }
    }
    let frames: usize = rest.parse().map_err(|e| dataset::DatasetError::Extension {
        kind: "flat",
        source: Box::new(e),
    })?;
    let camera = geometry::PinholeCamera::ideal(8, 6, 10.0, 10.0, 4.0, 3.0).unwrap();
    let stamps = (0..frames).map(|i| i as f64).collect();
    dataset::Sequence::new("flat", camera, Some(1.0), stamps, vec![], Box::new(Flat))
}

#[test]
fn open_spec_with_takes_kinds_from_outside() {
    let flat = dataset::SpecKind {
        name: "flat",
        open: open_flat,
    };
    let options = SpecOptions::default();
    let seq = dataset::open_spec_with("flat:4", &options, &[flat]).unwrap();
    assert_eq!(seq.len(), 4);
    assert_eq!(seq.frame(3).unwrap().image.get_pixel(0, 0).0[0], 3);
    let err = dataset::open_spec_with("flat:x", &options, &[flat]).unwrap_err();
    assert!(err.to_string().starts_with("flat: invalid digit"), "{err}");
    let err = dataset::open_spec_with("round:1", &options, &[flat]).unwrap_err();
    assert!(
        err.to_string()
            .ends_with("(known kinds: tum, euroc, kitti, images, flat)"),
        "{err}"
    );
    // Without it, `flat` is unknown.
    assert!(open_spec("flat:4", &options).is_err());
}
