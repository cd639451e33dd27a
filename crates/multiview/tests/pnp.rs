//! PnP RANSAC on synthetic scenes with known pose.

mod common;

use common::*;
use multiview::{PnpCorrespondence, PnpError, PnpSettings, solve_pnp_ransac};
use nalgebra::{Isometry3, Point3};
use rand::RngExt;

/// Correspondences of world points seen from `camera_from_world`: noise σ = 1.2^octave px, a
/// fraction of outliers (random pixels). Returns them with the outlier flags.
fn scene(
    camera_from_world: &Isometry3<f64>,
    n: usize,
    outliers: f64,
    seed: u64,
) -> (Vec<PnpCorrespondence>, Vec<bool>) {
    let camera = camera();
    let mut r = rng(seed);
    let world_from_camera = camera_from_world.inverse();
    let mut correspondences = Vec::new();
    let mut is_outlier = Vec::new();
    for p in general_points(&mut r, n) {
        let world = world_from_camera * p;
        let Some(pixel) = project(&camera, camera_from_world, &world) else {
            continue;
        };
        let octave: i32 = r.random_range(0..4);
        let sigma2 = 1.2f64.powi(2 * octave);
        if r.random_range(0.0..1.0) < outliers {
            correspondences.push(PnpCorrespondence::new(
                world,
                random_pixel(&mut r, &camera),
                sigma2,
            ));
            is_outlier.push(true);
        } else {
            let noisy = pixel + pixel_noise(&mut r, sigma2.sqrt());
            correspondences.push(PnpCorrespondence::new(world, noisy, sigma2));
            is_outlier.push(false);
        }
    }
    (correspondences, is_outlier)
}

fn truth() -> Isometry3<f64> {
    pose([0.3, -0.4, 0.1], [0.5, -0.2, 1.0])
}

#[test]
fn recovers_the_pose_with_outliers() {
    let truth = truth();
    for (seed, outliers) in [(1, 0.2), (2, 0.3), (3, 0.4)] {
        let (correspondences, is_outlier) = scene(&truth, 300, outliers, seed);
        let result = solve_pnp_ransac(
            &camera(),
            &correspondences,
            &PnpSettings {
                seed,
                ..Default::default()
            },
        )
        .unwrap();
        let (angle, distance) = geometry::se3::pose_distance(&result.camera_from_world, &truth);
        println!(
            "outliers {outliers}: rotation error {:.4}°, translation error {distance:.4}, {} inliers, {} iterations",
            angle.to_degrees(),
            result.n_inliers,
            result.iterations
        );
        assert!(
            angle.to_degrees() < 0.05,
            "rotation error {}°",
            angle.to_degrees()
        );
        assert!(distance < 0.02, "translation error {distance}");
        let accepted_outliers = result
            .inliers
            .iter()
            .zip(&is_outlier)
            .filter(|(i, o)| **i && **o)
            .count();
        let kept = result
            .inliers
            .iter()
            .zip(&is_outlier)
            .filter(|(i, o)| **i && !**o)
            .count();
        let n_true = is_outlier.iter().filter(|o| !**o).count();
        assert!(
            accepted_outliers <= 2,
            "{accepted_outliers} outliers accepted"
        );
        assert!(kept * 100 >= n_true * 90, "{kept} of {n_true} kept");
        // The adaptive count stops well before the cap at these ratios.
        assert!(result.iterations < 300, "{}", result.iterations);
    }
}

#[test]
fn coplanar_points_work() {
    let truth = truth();
    let camera = camera();
    let world_from_camera = truth.inverse();
    let mut r = rng(5);
    let correspondences: Vec<PnpCorrespondence> = planar_points(&mut r, 200)
        .into_iter()
        .filter_map(|p| {
            let world = world_from_camera * p;
            let pixel = project(&camera, &truth, &world)?;
            Some(PnpCorrespondence::new(
                world,
                pixel + pixel_noise(&mut r, 1.0),
                1.0,
            ))
        })
        .collect();
    let result = solve_pnp_ransac(&camera, &correspondences, &PnpSettings::default()).unwrap();
    let (angle, distance) = geometry::se3::pose_distance(&result.camera_from_world, &truth);
    // A plane couples rotation and translation along it, so the error is larger than in 3D;
    // the estimate must still explain the data at least as well as the truth does.
    let cost = |pose: &Isometry3<f64>| -> f64 {
        correspondences
            .iter()
            .map(|c| {
                multiview::reprojection_chi2(&camera, pose, &c.world, &c.pixel, 1.0 / c.sigma2)
                    .unwrap()
            })
            .sum()
    };
    assert!(cost(&result.camera_from_world) <= cost(&truth));
    assert!(
        angle.to_degrees() < 0.3 && distance < 0.03,
        "{}° {distance}",
        angle.to_degrees()
    );
}

#[test]
fn degenerate_inputs_give_typed_errors() {
    let camera = camera();
    let truth = truth();
    let (correspondences, _) = scene(&truth, 50, 0.0, 7);
    let settings = PnpSettings::default();
    assert!(matches!(
        solve_pnp_ransac(&camera, &correspondences[..3], &settings),
        Err(PnpError::TooFewCorrespondences {
            given: 3,
            required: 4
        })
    ));
    assert!(matches!(
        solve_pnp_ransac(&camera, &[], &settings),
        Err(PnpError::TooFewCorrespondences { given: 0, .. })
    ));
    // Collinear world points.
    let world_from_camera = truth.inverse();
    let line: Vec<PnpCorrespondence> = (0..20)
        .filter_map(|i| {
            let world = world_from_camera
                * Point3::new(-1.0 + 0.1 * f64::from(i), 0.05 * f64::from(i), 5.0);
            Some(PnpCorrespondence::new(
                world,
                project(&camera, &truth, &world)?,
                1.0,
            ))
        })
        .collect();
    assert!(line.len() >= 4);
    assert!(matches!(
        solve_pnp_ransac(&camera, &line, &settings),
        Err(PnpError::CollinearPoints)
    ));
    // Identical points are collinear too.
    let same = vec![correspondences[0]; 10];
    assert!(matches!(
        solve_pnp_ransac(&camera, &same, &settings),
        Err(PnpError::CollinearPoints)
    ));
    let mut bad = correspondences.clone();
    bad[4].world.y = f64::INFINITY;
    assert!(matches!(
        solve_pnp_ransac(&camera, &bad, &settings),
        Err(PnpError::InvalidCorrespondence { index: 4, .. })
    ));
    let mut bad = correspondences.clone();
    bad[2].sigma2 = 0.0;
    assert!(matches!(
        solve_pnp_ransac(&camera, &bad, &settings),
        Err(PnpError::InvalidCorrespondence { index: 2, .. })
    ));
    // Pure noise: no pose with enough support, and no panic.
    let mut r = rng(8);
    let noise: Vec<PnpCorrespondence> = correspondences
        .iter()
        .map(|c| PnpCorrespondence::new(c.world, random_pixel(&mut r, &camera), 1.0))
        .collect();
    assert!(matches!(
        solve_pnp_ransac(
            &camera,
            &noise,
            &PnpSettings {
                min_inliers: 15,
                ..Default::default()
            }
        ),
        Err(PnpError::NotEnoughInliers { .. })
    ));
}

#[test]
fn same_seed_same_answer() {
    let (correspondences, _) = scene(&truth(), 200, 0.3, 9);
    let settings = PnpSettings {
        seed: 42,
        ..Default::default()
    };
    let a = solve_pnp_ransac(&camera(), &correspondences, &settings).unwrap();
    let b = solve_pnp_ransac(&camera(), &correspondences, &settings).unwrap();
    assert_eq!(a, b);
}
