//! Solver behaviour on synthetic local-BA windows with known ground truth.

use ba::synthetic::{SyntheticWindow, WindowConfig, local_window, synthetic_intrinsics};
use ba::{
    BaError, CHI2_2DOF_95, HUBER_DELTA_MONOCULAR, LinearSolver, PoseCamera, PoseProblem,
    RobustKernel, SolverOptions, Termination, solve,
};
use geometry::se3::pose_distance;
use nalgebra::{Isometry3, Vector2, Vector3};

fn noiseless(local: usize, fixed: usize) -> WindowConfig {
    WindowConfig {
        local_keyframes: local,
        fixed_keyframes: fixed,
        points_per_keyframe: 60,
        outlier_fraction: 0.0,
        pixel_sigma: 0.0,
        ..WindowConfig::default()
    }
}

/// Largest rotation (rad) and translation (m) error of the cameras, and largest point error (m).
fn errors(window: &SyntheticWindow) -> (f64, f64, f64) {
    let (mut rotation, mut translation) = (0.0f64, 0.0f64);
    for (camera, truth) in window.problem.cameras().iter().zip(&window.true_cameras) {
        let (r, t) = pose_distance(&camera.camera_from_world, truth);
        rotation = rotation.max(r);
        translation = translation.max(t);
    }
    let point = window
        .problem
        .points()
        .iter()
        .zip(&window.true_points)
        .map(|(p, t)| (p - t).norm())
        .fold(0.0, f64::max);
    (rotation, translation, point)
}

#[test]
fn recovers_ground_truth_from_a_perturbed_start() {
    for linear_solver in [LinearSolver::Dense, LinearSolver::Sparse] {
        let mut window = local_window(&noiseless(10, 2), 7).unwrap();
        let (r0, t0, p0) = errors(&window);
        assert!(r0 > 1e-3 && t0 > 5e-3 && p0 > 0.05, "start is perturbed");
        let options = SolverOptions {
            linear_solver,
            max_iterations: 100,
            ..SolverOptions::default()
        };
        let summary = solve(&mut window.problem, &options).unwrap();
        assert_eq!(summary.dense, linear_solver == LinearSolver::Dense);
        assert!(summary.termination.converged(), "{summary:?}");
        assert!(
            summary.final_cost < 1e-12 * summary.initial_cost,
            "{summary:?}"
        );
        let (r, t, p) = errors(&window);
        assert!(
            r < 1e-7 && t < 1e-7 && p < 1e-6,
            "{linear_solver:?}: {r} {t} {p}"
        );
    }
}

#[test]
fn fixed_cameras_stay_put() {
    let mut window = local_window(&noiseless(6, 3), 11).unwrap();
    let before: Vec<Isometry3<f64>> = window
        .problem
        .cameras()
        .iter()
        .map(|c| c.camera_from_world)
        .collect();
    solve(&mut window.problem, &SolverOptions::default()).unwrap();
    for (k, camera) in window.problem.cameras().iter().enumerate() {
        let moved = camera.camera_from_world != before[k];
        assert_eq!(moved, !window.problem.is_camera_fixed(k), "camera {k}");
    }
}

#[test]
fn fixed_points_give_pose_only_optimisation() {
    let mut window = local_window(&noiseless(4, 0), 5).unwrap();
    for (j, truth) in window.true_points.clone().iter().enumerate() {
        *window.problem.point_mut(j).unwrap() = *truth;
        window.problem.set_point_fixed(j, true);
    }
    solve(&mut window.problem, &SolverOptions::default()).unwrap();
    let (r, t, p) = errors(&window);
    assert!(r < 1e-8 && t < 1e-8, "{r} {t}");
    assert_eq!(p, 0.0);
}

#[test]
fn huber_downweights_injected_outliers() {
    let config = WindowConfig {
        local_keyframes: 12,
        fixed_keyframes: 3,
        points_per_keyframe: 150,
        outlier_fraction: 0.08,
        ..WindowConfig::default()
    };
    let solve_with = |robust| {
        let mut window = local_window(&config, 21).unwrap();
        let options = SolverOptions {
            robust,
            ..SolverOptions::default()
        };
        solve(&mut window.problem, &options).unwrap();
        window
    };
    let plain = solve_with(RobustKernel::None);
    let huber = solve_with(RobustKernel::Huber {
        delta: HUBER_DELTA_MONOCULAR,
    });
    let (plain_r, plain_t, _) = errors(&plain);
    let (huber_r, huber_t, _) = errors(&huber);
    assert!(
        huber_t < 0.5 * plain_t && huber_r < 0.5 * plain_r,
        "huber {huber_r} rad {huber_t} m, plain {plain_r} rad {plain_t} m"
    );

    // ORB-SLAM's outlier test after the robust solve finds the injected outliers.
    let flagged = huber.problem.outliers(CHI2_2DOF_95);
    let injected = huber.outlier.iter().filter(|&&o| o).count();
    let found = flagged.iter().filter(|&&k| huber.outlier[k]).count();
    let false_alarms = flagged.len() - found;
    let inliers = huber.outlier.len() - injected;
    assert!(
        found as f64 >= 0.9 * injected as f64,
        "found {found} of {injected}"
    );
    // chi² of 2 DoF exceeds 5.991 for 5 % of true inliers.
    assert!(
        (false_alarms as f64) < 0.07 * inliers as f64,
        "{false_alarms} of {inliers} inliers flagged"
    );

    // Dropping them and solving again without the kernel gives the plain-LS accuracy of a
    // clean problem.
    let mut cleaned = huber.clone();
    let flagged: std::collections::HashSet<usize> = flagged.into_iter().collect();
    cleaned
        .problem
        .retain_observations(|k, _| !flagged.contains(&k));
    assert_eq!(
        cleaned.problem.observations().len(),
        huber.outlier.len() - flagged.len()
    );
    solve(&mut cleaned.problem, &SolverOptions::default()).unwrap();
    let (clean_r, clean_t, _) = errors(&cleaned);
    assert!(clean_t < 0.5 * plain_t && clean_r < 0.5 * plain_r);
}

#[test]
fn max_iterations_is_respected() {
    let mut window = local_window(&noiseless(10, 2), 3).unwrap();
    let options = SolverOptions {
        max_iterations: 1,
        ..SolverOptions::default()
    };
    let summary = solve(&mut window.problem, &options).unwrap();
    assert_eq!(summary.iterations, 1);
    assert_eq!(summary.termination, Termination::MaxIterations);
    assert!(summary.final_cost < summary.initial_cost);
}

#[test]
fn threads_give_the_same_answer() {
    let config = WindowConfig {
        points_per_keyframe: 80,
        ..WindowConfig::default()
    };
    let mut one = local_window(&config, 9).unwrap();
    let mut two = one.clone();
    let single = solve(&mut one.problem, &SolverOptions::default()).unwrap();
    let options = SolverOptions {
        threads: 2,
        ..SolverOptions::default()
    };
    let parallel = solve(&mut two.problem, &options).unwrap();
    assert_eq!(single.iterations, parallel.iterations);
    let relative = (single.final_cost - parallel.final_cost).abs() / single.final_cost;
    assert!(
        relative < 1e-9,
        "{} vs {}",
        single.final_cost,
        parallel.final_cost
    );
}

fn tiny_problem() -> PoseProblem {
    let mut problem = PoseProblem::new();
    problem.add_camera(
        PoseCamera::new(Isometry3::identity(), synthetic_intrinsics()),
        false,
    );
    problem.add_point(Vector3::new(0.1, 0.2, 4.0), false);
    problem
}

#[test]
fn bad_input_is_an_error_naming_the_index() {
    let mut problem = tiny_problem();
    problem
        .add_observation(0, 0, Vector2::new(330.0, 260.0), 1.0)
        .unwrap();
    match problem.add_observation(3, 0, Vector2::new(1.0, 2.0), 1.0) {
        Err(BaError::MissingCamera {
            observation: 1,
            camera: 3,
            cameras: 1,
        }) => {}
        other => panic!("{other:?}"),
    }
    match problem.add_observation(0, 5, Vector2::new(1.0, 2.0), 1.0) {
        Err(BaError::MissingPoint {
            observation: 1,
            point: 5,
            points: 1,
        }) => {}
        other => panic!("{other:?}"),
    }
    assert!(matches!(
        problem.add_observation(0, 0, Vector2::new(f64::NAN, 2.0), 1.0),
        Err(BaError::NonFiniteMeasurement { observation: 1 })
    ));
    assert!(matches!(
        problem.add_observation(0, 0, Vector2::new(1.0, 2.0), 0.0),
        Err(BaError::BadInformation { observation: 1, .. })
    ));
    assert_eq!(problem.observations().len(), 1);

    let mut non_finite = problem.clone();
    non_finite.add_point(Vector3::new(0.0, f64::INFINITY, 1.0), false);
    let error = solve(&mut non_finite, &SolverOptions::default()).unwrap_err();
    assert!(
        matches!(error, BaError::NonFinitePoint { point: 1 }),
        "{error}"
    );
    assert!(error.to_string().contains("point 1"));

    let mut bad_camera = problem.clone();
    bad_camera
        .camera_mut(0)
        .unwrap()
        .camera_from_world
        .translation
        .vector
        .x = f64::NAN;
    assert!(matches!(
        solve(&mut bad_camera, &SolverOptions::default()),
        Err(BaError::NonFiniteCamera { camera: 0 })
    ));

    // A point on the camera plane has no projection.
    let mut zero_depth = problem.clone();
    let p = zero_depth.add_point(Vector3::new(1.0, 1.0, 0.0), false);
    zero_depth
        .add_observation(0, p, Vector2::new(1.0, 2.0), 1.0)
        .unwrap();
    match solve(&mut zero_depth, &SolverOptions::default()) {
        Err(BaError::NonFiniteInitialResidual {
            observation: 1,
            camera: 0,
            point: 1,
        }) => {}
        other => panic!("{other:?}"),
    }

    let options = SolverOptions {
        robust: RobustKernel::Huber { delta: -1.0 },
        ..SolverOptions::default()
    };
    assert!(matches!(
        solve(&mut problem.clone(), &options),
        Err(BaError::BadOption { name: "robust", .. })
    ));
}

#[test]
fn outlier_test_flags_points_behind_the_camera() {
    let mut problem = tiny_problem();
    let behind = problem.add_point(Vector3::new(0.0, 0.0, -3.0), false);
    // Exactly the projection of the point behind the camera: chi² = 0, depth < 0.
    problem
        .add_observation(0, behind, Vector2::new(320.0, 240.0), 1.0)
        .unwrap();
    problem
        .add_observation(
            0,
            0,
            Vector2::new(320.0 + 458.0 * 0.025, 240.0 + 457.0 * 0.05),
            1.0,
        )
        .unwrap();
    let errors = problem.observation_errors();
    assert!(errors[0].chi2 < 1e-20 && errors[0].depth < 0.0);
    assert!(errors[1].chi2 < 1e-20 && errors[1].depth > 0.0);
    assert_eq!(problem.outliers(CHI2_2DOF_95), vec![0]);
}
