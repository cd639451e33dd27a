//! Motion-only bundle adjustment on synthetic observations with outliers.

mod common;

use common::*;
use multiview::{
    PoseError, PoseObservation, PoseOptimizationSettings, optimize_pose, pose::optimize_pose_into,
};
use nalgebra::Isometry3;
use rand::RngExt;

/// Observations of world points from `camera_from_world` (noise σ = 1.2^octave px) with a
/// fraction of outliers (pixels moved by 10–60 px); returns them with the outlier flags.
fn observations(
    camera_from_world: &Isometry3<f64>,
    n: usize,
    outliers: f64,
    seed: u64,
) -> (Vec<PoseObservation>, Vec<bool>) {
    let camera = camera();
    let mut r = rng(seed);
    let world_from_camera = camera_from_world.inverse();
    let mut result = Vec::new();
    let mut is_outlier = Vec::new();
    for p in general_points(&mut r, n) {
        let world = world_from_camera * p;
        let Some(pixel) = project(&camera, camera_from_world, &world) else {
            continue;
        };
        let octave: i32 = r.random_range(0..4);
        let sigma2 = 1.2f64.powi(2 * octave);
        let outlier = r.random_range(0.0..1.0) < outliers;
        let pixel = if outlier {
            let angle: f64 = r.random_range(0.0..std::f64::consts::TAU);
            let radius: f64 = r.random_range(10.0..60.0);
            pixel + nalgebra::Vector2::new(angle.cos(), angle.sin()) * radius
        } else {
            pixel + pixel_noise(&mut r, sigma2.sqrt())
        };
        result.push(PoseObservation::new(world, pixel, 1.0 / sigma2));
        is_outlier.push(outlier);
    }
    (result, is_outlier)
}

fn truth() -> Isometry3<f64> {
    pose([0.1, 0.2, -0.05], [0.3, 0.1, -0.5])
}

/// A prediction off by ~3° and ~0.2 (the constant-velocity model's typical miss).
fn initial() -> Isometry3<f64> {
    pose([0.03, -0.03, 0.02], [0.1, -0.1, 0.15]) * truth()
}

#[test]
fn recovers_the_pose_and_flags_outliers() {
    let truth = truth();
    for (seed, outliers) in [(1, 0.2), (2, 0.3), (3, 0.4)] {
        let (obs, is_outlier) = observations(&truth, 300, outliers, seed);
        let result = optimize_pose(
            &camera(),
            &initial(),
            &obs,
            &PoseOptimizationSettings::default(),
        )
        .unwrap();
        let (angle, distance) = geometry::se3::pose_distance(&result.camera_from_world, &truth);
        println!(
            "outliers {outliers}: rotation error {:.4}°, translation error {distance:.4}, {} inliers of {}",
            angle.to_degrees(),
            result.n_inliers,
            obs.len()
        );
        assert!(
            angle.to_degrees() < 0.05,
            "rotation error {}°",
            angle.to_degrees()
        );
        assert!(distance < 0.02, "translation error {distance}");
        let flagged = result
            .inliers
            .iter()
            .zip(&is_outlier)
            .filter(|(i, o)| !**i && **o)
            .count();
        let n_outliers = is_outlier.iter().filter(|o| **o).count();
        let false_alarms = result
            .inliers
            .iter()
            .zip(&is_outlier)
            .filter(|(i, o)| !**i && !**o)
            .count();
        assert_eq!(
            flagged, n_outliers,
            "every injected outlier (≥ 10 px off) is flagged"
        );
        // χ²(2) at 95 %: about 5 % of the true observations exceed the threshold.
        assert!(
            false_alarms * 100 <= (obs.len() - n_outliers) * 10,
            "{false_alarms} false alarms"
        );
        assert_eq!(
            result.n_inliers,
            result.inliers.iter().filter(|&&b| b).count()
        );
        for (chi2, inlier) in result.chi2.iter().zip(&result.inliers) {
            assert_eq!(*inlier, *chi2 <= multiview::CHI2_2DOF_95);
        }
    }
}

#[test]
fn outliers_come_back_when_they_fit() {
    let truth = truth();
    let (obs, is_outlier) = observations(&truth, 200, 0.0, 4);
    assert!(is_outlier.iter().all(|o| !o));
    // Start with a third of the (good) observations marked as outliers.
    let mut inliers: Vec<bool> = (0..obs.len()).map(|i| i % 3 != 0).collect();
    let mut chi2 = vec![0.0; obs.len()];
    let (pose, n_inliers) = optimize_pose_into(
        &camera(),
        &initial(),
        &obs,
        &PoseOptimizationSettings::default(),
        &mut inliers,
        &mut chi2,
    )
    .unwrap();
    let (angle, distance) = geometry::se3::pose_distance(&pose, &truth);
    // 200 points with σ up to 1.7 px: ~0.05° is the statistical spread; this test is about
    // re-admission, so the bound is looser than in the test above.
    assert!(
        angle.to_degrees() < 0.1 && distance < 0.02,
        "{}° {distance} ({n_inliers} inliers)",
        angle.to_degrees()
    );
    let returned = (0..obs.len()).filter(|i| i % 3 == 0 && inliers[*i]).count();
    let started_out = (0..obs.len()).filter(|i| i % 3 == 0).count();
    assert!(
        returned * 100 >= started_out * 85,
        "{returned} of {started_out} came back"
    );
    assert!(n_inliers * 100 >= obs.len() * 85);
}

#[test]
fn invalid_input_gives_typed_errors() {
    let (obs, _) = observations(&truth(), 50, 0.0, 5);
    let settings = PoseOptimizationSettings::default();
    assert!(matches!(
        optimize_pose(&camera(), &initial(), &obs[..2], &settings),
        Err(PoseError::TooFewObservations {
            given: 2,
            required: 3
        })
    ));
    let mut bad = obs.clone();
    bad[7].pixel.x = f64::NAN;
    assert!(matches!(
        optimize_pose(&camera(), &initial(), &bad, &settings),
        Err(PoseError::InvalidObservation { index: 7, .. })
    ));
    let mut bad = obs.clone();
    bad[1].inv_sigma2 = -1.0;
    assert!(matches!(
        optimize_pose(&camera(), &initial(), &bad, &settings),
        Err(PoseError::InvalidObservation { index: 1, .. })
    ));
    let mut nan_pose = initial();
    nan_pose.translation.vector.x = f64::NAN;
    assert!(matches!(
        optimize_pose(&camera(), &nan_pose, &obs, &settings),
        Err(PoseError::InvalidInitialPose)
    ));
    let mut short = vec![true; 3];
    let mut chi2 = vec![0.0; obs.len()];
    assert!(matches!(
        optimize_pose_into(
            &camera(),
            &initial(),
            &obs,
            &settings,
            &mut short,
            &mut chi2
        ),
        Err(PoseError::BufferLength { given: 3, .. })
    ));
}

#[test]
fn points_behind_the_camera_are_outliers_not_failures() {
    let truth = truth();
    let (mut obs, _) = observations(&truth, 100, 0.0, 6);
    // Move some world points behind the camera.
    let world_from_camera = truth.inverse();
    for o in obs.iter_mut().take(10) {
        let mut p = truth * o.world;
        p.z = -p.z;
        o.world = world_from_camera * p;
    }
    let result = optimize_pose(
        &camera(),
        &initial(),
        &obs,
        &PoseOptimizationSettings::default(),
    )
    .unwrap();
    assert!(result.inliers[..10].iter().all(|i| !i));
    assert!(result.chi2[..10].iter().all(|c| c.is_infinite()));
    let (angle, distance) = geometry::se3::pose_distance(&result.camera_from_world, &truth);
    assert!(angle.to_degrees() < 0.1 && distance < 0.03);
}
