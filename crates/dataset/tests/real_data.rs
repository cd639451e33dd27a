//! The real benchmark folders in the shared datasets (skipped, saying so, when absent). Expected
//! values are copied from the folders' own text files.

use std::path::PathBuf;

use dataset::{
    SpecOptions, open_euroc, open_kitti, open_spec, open_tum, read_tum_trajectory,
    shared_dataset_for_test,
};
use nalgebra::{Quaternion, UnitQuaternion, Vector3};

fn assert_close(actual: &Vector3<f64>, expected: [f64; 3], tolerance: f64) {
    let error = (actual - Vector3::from(expected)).abs().max();
    assert!(error <= tolerance, "{actual:?} vs {expected:?}: {error}");
}

/// Checks a KITTI sequence against its poses file and the `groundtruth.tum` written beside it.
fn check_kitti(folder: &str, sequence: &str, frames: usize, last_stamp: f64) {
    let Some(root) = shared_dataset_for_test(folder) else {
        return;
    };
    let seq = open_kitti(root.join("sequences").join(sequence), None).unwrap();
    assert_eq!(seq.name, format!("kitti:{sequence}"));
    assert_eq!(seq.len(), frames);
    assert_eq!(seq.timestamps[0], 0.0);
    assert_eq!(*seq.timestamps.last().unwrap(), last_stamp);
    let c = seq.camera;
    assert_eq!((c.width, c.height), (1226, 370));
    assert_eq!(
        (c.fx, c.fy, c.cx, c.cy),
        (707.0912, 707.0912, 601.8873, 183.1104)
    );
    assert!(c.distortion.is_zero());
    assert_eq!(seq.ground_truth.len(), frames);
    assert!(seq.ground_truth.iter().all(Option::is_some));

    // Every pose equals its line of the poses file, read here independently: the rotation
    // (made orthonormal by the loader) to the file's 7 significant digits.
    let poses_text = std::fs::read_to_string(root.join(format!("poses/{sequence}.txt"))).unwrap();
    let rows: Vec<Vec<f64>> = poses_text
        .lines()
        .map(|l| l.split_whitespace().map(|v| v.parse().unwrap()).collect())
        .collect();
    assert_eq!(rows.len(), frames);
    for (i, (gt, row)) in seq.ground_truth.iter().zip(&rows).enumerate() {
        let m = gt.unwrap().to_homogeneous();
        for (k, expected) in row.iter().enumerate() {
            let actual = m[(k / 4, k % 4)];
            assert!(
                (actual - expected).abs() < 1e-6,
                "frame {i} entry {k}: {actual} vs {expected}"
            );
        }
    }

    // The TUM copy beside it has the same stamps and translations (6 decimals). In kitti-07 its
    // quaternions were computed from the 7-digit matrices by the diagonal formula (frame 1:
    // qx = sqrt(1 + r00 - r11 - r22) / 2 = sqrt(1e-7) / 2 = 1.58114e-4, as written), which loses
    // precision near identity: up to 1.4e-4 rad from the matrices over the 160 frames (kitti-06's
    // copy agrees to 1.5e-9). Hence a bound on rotation for that file only.
    const TUM_COPY_ROTATION_TOLERANCE_RAD: f64 = 3e-4;
    let (stamps, poses) = read_tum_trajectory(&root.join("groundtruth.tum")).unwrap();
    assert_eq!(stamps.len(), frames);
    let mut worst = 0.0f64;
    for (i, (gt, tum)) in seq.ground_truth.iter().zip(&poses).enumerate() {
        let gt = gt.as_ref().unwrap();
        assert!(
            (stamps[i] - seq.timestamps[i]).abs() < 1e-6,
            "frame {i} stamp"
        );
        assert_close(&gt.translation.vector, tum.translation.vector.into(), 1e-6);
        worst = worst.max(gt.rotation.angle_to(&tum.rotation));
    }
    eprintln!("{folder}: largest rotation difference to groundtruth.tum {worst:.2e} rad");
    assert!(worst < TUM_COPY_ROTATION_TOLERANCE_RAD, "{worst}");

    for index in [0, frames - 1] {
        let frame = seq.frame(index).unwrap();
        assert_eq!(frame.image.dimensions(), (1226, 370));
        assert_eq!(frame.timestamp, seq.timestamps[index]);
    }
}

#[test]
fn kitti_07_first_160() {
    check_kitti("kitti-07-first160", "07", 160, 16.53376);
    let Some(root) = shared_dataset_for_test("kitti-07-first160") else {
        return;
    };
    let seq = open_kitti(root.join("sequences/07"), None).unwrap();
    // poses/07.txt line 2 and line 160.
    let gt1 = seq.ground_truth[1].unwrap();
    assert_close(
        &gt1.translation.vector,
        [-4.596714e-03, -2.001524e-03, 9.154274e-02],
        1e-12,
    );
    let r = gt1.rotation.to_rotation_matrix();
    assert!((r[(0, 2)] - -6.380358e-03).abs() < 1e-6, "{r}");
    let last = seq.ground_truth[159].unwrap();
    assert_close(
        &last.translation.vector,
        [-7.696463e+01, 9.352274e-01, 1.568785e+01],
        1e-9,
    );
    assert_eq!(seq.timestamps[99], 10.29001);
}

#[test]
fn kitti_06_first_51() {
    // poses/06.txt has no newline after its 51st line.
    check_kitti("kitti-06-first51", "06", 51, 5.195994);
}

#[test]
fn icl_nuim_living_room_kt3() {
    let Some(dir) = shared_dataset_for_test("icl-nuim-livingroom-kt3-noisy-first200") else {
        return;
    };
    let seq = open_tum(&dir).unwrap();
    assert_eq!(seq.len(), 200);
    // Frame indices as stamps, kept as written.
    assert_eq!(seq.timestamps[0], 0.0);
    assert_eq!(seq.timestamps[199], 199.0);
    assert_eq!(seq.frame_rate_hz, Some(30.0));
    let c = seq.camera;
    assert_eq!(
        (c.width, c.height, c.fx, c.fy, c.cx, c.cy),
        (640, 480, 481.2, 480.0, 319.5, 239.5)
    );
    assert_eq!(seq.ground_truth.len(), 200);
    assert!(seq.ground_truth[0].is_none());
    assert_eq!(seq.ground_truth.iter().filter(|g| g.is_some()).count(), 199);

    // groundtruth.txt: "50 0.0485418 0.00345445 -0.0441382 -0.00577817 0.0819118 0.0200273 0.996422"
    let gt50 = seq.ground_truth[50].unwrap();
    assert_close(
        &gt50.translation.vector,
        [0.0485418, 0.00345445, -0.0441382],
        1e-12,
    );
    let q50 = UnitQuaternion::from_quaternion(Quaternion::new(
        0.996422,
        -0.00577817,
        0.0819118,
        0.0200273,
    ));
    assert!(gt50.rotation.angle_to(&q50) < 1e-12);
    // "199 0.962149 -0.0960667 0.409492 -0.00048437 0.197706 0.0114863 0.980194"
    let gt199 = seq.ground_truth[199].unwrap();
    assert_close(
        &gt199.translation.vector,
        [0.962149, -0.0960667, 0.409492],
        1e-12,
    );
    let q199 = UnitQuaternion::from_quaternion(Quaternion::new(
        0.980194,
        -0.00048437,
        0.197706,
        0.0114863,
    ));
    assert!(gt199.rotation.angle_to(&q199) < 1e-12);

    // RGB PNGs decode to grey at the camera's size.
    let frame = seq.frame(0).unwrap();
    assert_eq!(frame.image.dimensions(), (640, 480));
    let frame = seq.frame(199).unwrap();
    assert_eq!(frame.timestamp, 199.0);
}

#[test]
fn euroc_v101_layout_sample() {
    let Some(dir) = shared_dataset_for_test("euroc-v101-layout-sample") else {
        return;
    };
    let seq = open_euroc(&dir).unwrap();
    assert_eq!(seq.name, "euroc:euroc-v101-layout-sample");
    assert_eq!(seq.len(), 10);
    let c = seq.camera;
    assert_eq!((c.width, c.height), (752, 480));
    assert_eq!(
        (c.fx, c.fy, c.cx, c.cy),
        (458.654, 457.296, 367.215, 248.375)
    );
    let d = c.distortion;
    assert_eq!(
        (d.k1, d.k2, d.p1, d.p2, d.k3),
        (-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05, 0.0)
    );
    assert_eq!(seq.frame_rate_hz, Some(20.0));
    // data.csv: 1403715273262142976 ... 1403715273712143104 ns.
    assert_eq!(seq.timestamps[0], 1_403_715_273.0 + 0.262_142_976);
    assert_eq!(seq.timestamps[9], 1_403_715_273.0 + 0.712_143_104);
    assert!(
        seq.ground_truth.is_empty(),
        "the sample has no ground truth"
    );
    for frame in seq.frames() {
        assert_eq!(frame.unwrap().image.dimensions(), (752, 480));
    }
    // mav0 itself works too.
    assert_eq!(open_euroc(dir.join("mav0")).unwrap().len(), 10);
}

#[test]
fn specs_open_the_real_folders() {
    let Some(root) =
        shared_dataset_for_test("kitti-07-first160").and_then(|d| d.parent().map(PathBuf::from))
    else {
        return;
    };
    let cases = [
        ("kitti", "kitti-07-first160/sequences/07", 160),
        ("kitti", "kitti-06-first51/sequences/06", 51),
        ("tum", "icl-nuim-livingroom-kt3-noisy-first200", 200),
        ("euroc", "euroc-v101-layout-sample", 10),
    ];
    for (kind, folder, frames) in cases {
        let spec = format!("{kind}:{}", root.join(folder).display());
        let seq = open_spec(&spec, &SpecOptions::default()).unwrap();
        assert_eq!(seq.len(), frames, "{spec}");
    }
    // "frames 0-159" of a longer run, as the experiments say it.
    let seq = open_spec(
        &format!(
            "kitti:{}",
            root.join("kitti-07-first160/sequences/07").display()
        ),
        &SpecOptions::default(),
    )
    .unwrap()
    .truncated(0..100)
    .unwrap();
    assert_eq!(seq.len(), 100);
}
