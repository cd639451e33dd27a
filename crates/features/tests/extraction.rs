//! Extraction end to end: invariants on a synthetic frame, and epipolar consistency of matches
//! on real KITTI frames (skipped with a message when the datasets are absent).

use std::path::PathBuf;

use features::matching::{MatchConfig, match_descriptors};
use features::{DescribeOrder, GrayImage, OrbConfig, OrbExtractor};
use nalgebra::{Matrix3, Matrix4, Vector3};

#[path = "../benches/common.rs"]
mod common;

#[test]
fn keypoints_are_in_bounds_and_descriptors_reproducible() {
    let img = common::test_frame(640, 480);
    let mut ex = OrbExtractor::new(OrbConfig::default()).unwrap();
    let f = ex.extract(img.view(), None).unwrap();
    assert!(f.len() >= 900 && f.len() <= 1000, "{} features", f.len());
    assert_eq!(f.descriptors.len(), f.len());
    assert_eq!(f.undistorted.len(), f.len());
    for k in &f.keypoints {
        assert!(k.x >= 0.0 && k.y >= 0.0 && k.x < 640.0 && k.y < 480.0);
        assert!((0.0..360.0).contains(&k.angle));
        assert!(k.octave < 8);
        assert!((k.size - 31.0 * 1.2f32.powi(k.octave as i32)).abs() < 1e-3);
    }
    // Describing our own keypoints again gives the same bits (positions round-trip levels).
    let again = ex.describe_keypoints(img.view(), &f.keypoints);
    let same = again
        .iter()
        .zip(&f.descriptors)
        .filter(|(a, b)| a.as_ref() == Some(*b))
        .count();
    assert!(
        same as f32 >= 0.99 * f.len() as f32,
        "{same} of {}",
        f.len()
    );
}

#[test]
fn parallel_levels_and_describe_order_do_not_change_the_result() {
    let img = common::test_frame(640, 480);
    let base = OrbExtractor::new(OrbConfig::default())
        .unwrap()
        .extract(img.view(), None)
        .unwrap();
    for cfg in [
        OrbConfig {
            parallel_levels: true,
            ..OrbConfig::default()
        },
        OrbConfig {
            describe_order: DescribeOrder::AfterFilter,
            ..OrbConfig::default()
        },
    ] {
        let f = OrbExtractor::new(cfg)
            .unwrap()
            .extract(img.view(), None)
            .unwrap();
        assert_eq!(f.keypoints, base.keypoints);
        assert_eq!(f.descriptors, base.descriptors);
    }
}

#[test]
fn adaptive_extraction_finds_more_features_in_low_contrast() {
    let img = common::test_frame(640, 480);
    let flat: Vec<u8> = img
        .as_slice()
        .iter()
        .map(|&v| (128.0 + 0.08 * (v as f32 - 128.0)) as u8)
        .collect();
    let flat = GrayImage::from_vec(flat, 640, 480).unwrap();
    let fixed = OrbExtractor::new(OrbConfig {
        adaptive: None,
        ..OrbConfig::default()
    })
    .unwrap()
    .extract(flat.view(), None)
    .unwrap();
    let (adaptive, outcome) = OrbExtractor::new(OrbConfig::default())
        .unwrap()
        .extract_reporting(flat.view(), None)
        .unwrap();
    assert!(outcome.attempts > 1);
    assert!(
        adaptive.len() > fixed.len() + 100,
        "fixed {} adaptive {}",
        fixed.len(),
        adaptive.len()
    );
    assert!(outcome.config.min_fast_threshold < OrbConfig::default().min_fast_threshold);
}

#[test]
fn undistorted_positions_come_from_the_camera() {
    let img = common::test_frame(640, 480);
    let cam = geometry::PinholeCamera::new(
        640,
        480,
        480.0,
        480.0,
        320.0,
        240.0,
        geometry::Distortion {
            k1: -0.2,
            k2: 0.05,
            p1: 0.0,
            p2: 0.0,
            k3: 0.0,
        },
    )
    .unwrap();
    let f = OrbExtractor::new(OrbConfig::default())
        .unwrap()
        .extract(img.view(), Some(&cam))
        .unwrap();
    assert!(f.len() > 800);
    for (k, u) in f.keypoints.iter().zip(&f.undistorted) {
        let back =
            cam.pixel_of_normalised(&cam.distortion.distort(&cam.normalised_of_pixel(u).unwrap()));
        assert!((back.x - k.x as f64).abs() < 0.05 && (back.y - k.y as f64).abs() < 0.05);
    }
}

fn data_dir() -> PathBuf {
    std::env::var_os("EDGESLAM2_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/datasets")
        })
}

fn load(path: &std::path::Path) -> GrayImage {
    let img = image::open(path).unwrap().to_luma8();
    let (w, h) = img.dimensions();
    GrayImage::from_vec(img.into_raw(), w as usize, h as usize).unwrap()
}

/// Ratio-test matches between consecutive KITTI 07 frames agree with the ground-truth epipolar
/// geometry (Sampson error < 2 px) for at least 95 % of matches (OpenCV's ORB reaches 98.4 % on
/// these frames, ours as much; see scripts/features_vs_opencv.py).
#[test]
fn kitti_matches_are_epipolar_consistent() {
    let base = data_dir().join("kitti-07-first160");
    let images = base.join("sequences/07/image_0");
    if !images.is_dir() {
        eprintln!(
            "skipping: {} not found (set EDGESLAM2_DATA)",
            images.display()
        );
        return;
    }
    let calib = std::fs::read_to_string(base.join("sequences/07/calib.txt")).unwrap();
    let p0: Vec<f64> = calib
        .lines()
        .find(|l| l.starts_with("P0:"))
        .unwrap()
        .split_whitespace()
        .skip(1)
        .map(|v| v.parse().unwrap())
        .collect();
    let k = Matrix3::new(
        p0[0], p0[1], p0[2], p0[4], p0[5], p0[6], p0[8], p0[9], p0[10],
    );
    let poses: Vec<Matrix4<f64>> = std::fs::read_to_string(base.join("poses/07.txt"))
        .unwrap()
        .lines()
        .map(|l| {
            let v: Vec<f64> = l.split_whitespace().map(|x| x.parse().unwrap()).collect();
            Matrix4::new(
                v[0], v[1], v[2], v[3], v[4], v[5], v[6], v[7], v[8], v[9], v[10], v[11], 0.0, 0.0,
                0.0, 1.0,
            )
        })
        .collect();
    let mut ex = OrbExtractor::new(OrbConfig::default()).unwrap();
    let frames: Vec<_> = (0..6)
        .map(|i| {
            ex.extract(load(&images.join(format!("{i:06}.png"))).view(), None)
                .unwrap()
        })
        .collect();
    let (mut inliers, mut total) = (0, 0);
    for i in 0..5 {
        let b_from_a = poses[i + 1].try_inverse().unwrap() * poses[i];
        let r = b_from_a.fixed_view::<3, 3>(0, 0).into_owned();
        let t: Vector3<f64> = b_from_a.fixed_view::<3, 1>(0, 3).into_owned();
        let kinv = k.try_inverse().unwrap();
        let f = kinv.transpose() * t.cross_matrix() * r * kinv;
        let m = match_descriptors(
            &frames[i].descriptors,
            &frames[i + 1].descriptors,
            &MatchConfig::default(),
        );
        for x in &m {
            let pa = &frames[i].keypoints[x.query as usize];
            let pb = &frames[i + 1].keypoints[x.train as usize];
            let xa = Vector3::new(pa.x as f64, pa.y as f64, 1.0);
            let xb = Vector3::new(pb.x as f64, pb.y as f64, 1.0);
            let fxa = f * xa;
            let ftxb = f.transpose() * xb;
            let e = xb.dot(&fxa).abs()
                / (fxa.x * fxa.x + fxa.y * fxa.y + ftxb.x * ftxb.x + ftxb.y * ftxb.y).sqrt();
            inliers += (e < 2.0) as usize;
            total += 1;
        }
    }
    let fraction = inliers as f64 / total as f64;
    assert!(total > 2000, "{total} matches over 5 pairs");
    assert!(
        fraction >= 0.95,
        "{:.1} % of {total} matches are epipolar-consistent",
        100.0 * fraction
    );
}
