//! Two-view initialisation on synthetic scenes with known motion.

mod common;

use common::*;
use multiview::{InitError, InitSettings, TwoViewMatch, TwoViewModel, initialize};
use nalgebra::{Isometry3, Point3};
use rand::RngExt;

struct Case {
    matches: Vec<TwoViewMatch>,
    /// Ground-truth world points of the matches; `None` for injected outliers.
    truth: Vec<Option<Point3<f64>>>,
}

/// Matches of `points` between the identity pose (view a = world) and `camera_b_from_a`, with
/// Gaussian noise of σ = noise_px · 1.2^octave and a fraction of outliers (random pixels in view b).
fn make_case(
    points: &[Point3<f64>],
    camera_b_from_a: &Isometry3<f64>,
    outlier_fraction: f64,
    noise_px: f64,
    seed: u64,
) -> Case {
    let camera = camera();
    let mut rng = rng(seed);
    let mut case = Case {
        matches: Vec::new(),
        truth: Vec::new(),
    };
    for point in points {
        let (Some(pa), Some(pb)) = (
            project(&camera, &Isometry3::identity(), point),
            project(&camera, camera_b_from_a, point),
        ) else {
            continue;
        };
        let octave_a: u8 = rng.random_range(0..3);
        let octave_b: u8 = rng.random_range(0..3);
        let sigma = |o: u8| noise_px * 1.2f64.powi(i32::from(o));
        let pa = pa + pixel_noise(&mut rng, sigma(octave_a));
        if rng.random_range(0.0..1.0) < outlier_fraction {
            let pb = random_pixel(&mut rng, &camera);
            case.matches
                .push(TwoViewMatch::new(pa, pb, octave_a, octave_b));
            case.truth.push(None);
        } else {
            let pb = pb + pixel_noise(&mut rng, sigma(octave_b));
            case.matches
                .push(TwoViewMatch::new(pa, pb, octave_a, octave_b));
            case.truth.push(Some(*point));
        }
    }
    case
}

/// Checks motion, inlier classification and structure (after fixing the scale) of a success.
fn check_reconstruction(
    case: &Case,
    camera_b_from_a: &Isometry3<f64>,
    expected: TwoViewModel,
    seed: u64,
) {
    let result = initialize(
        &camera(),
        &case.matches,
        &InitSettings {
            seed,
            ..Default::default()
        },
    )
    .unwrap_or_else(|e| panic!("initialisation failed: {e}"));
    assert_eq!(result.model, expected, "score ratio {}", result.score_ratio);
    let rotation_error =
        rotation_error_deg(&result.camera_b_from_a.rotation, &camera_b_from_a.rotation);
    let direction_error = direction_error_deg(
        &result.camera_b_from_a.translation.vector,
        &camera_b_from_a.translation.vector,
    );
    println!(
        "{expected:?}: ratio {:.3}, rotation error {rotation_error:.4}°, direction error {direction_error:.3}°, \
         {} triangulated, parallax {:.2}°",
        result.score_ratio, result.n_triangulated, result.parallax_deg
    );
    if let Ok(raw) = initialize(
        &camera(),
        &case.matches,
        &InitSettings {
            seed,
            refine: false,
            ..Default::default()
        },
    ) {
        println!(
            "  without refinement: rotation error {:.4}°, direction error {:.3}°",
            rotation_error_deg(&raw.camera_b_from_a.rotation, &camera_b_from_a.rotation),
            direction_error_deg(
                &raw.camera_b_from_a.translation.vector,
                &camera_b_from_a.translation.vector
            )
        );
    }
    // At the statistical limit: the estimate explains the inliers at least as well as the truth
    // (the refinement reaches the maximum-likelihood motion), and is close to it.
    let (estimate_cost, truth_cost) = (
        two_view_cost(case, &result.inliers, &result.camera_b_from_a),
        two_view_cost(case, &result.inliers, camera_b_from_a),
    );
    println!(
        "  reprojection cost of the inliers: estimate {estimate_cost:.2}, truth {truth_cost:.2}"
    );
    assert!(
        estimate_cost <= truth_cost * 1.001,
        "{estimate_cost} > {truth_cost}"
    );
    assert!(rotation_error < 0.5, "rotation error {rotation_error}°");
    assert!(
        direction_error < 3.0,
        "translation direction error {direction_error}°"
    );
    assert!((result.camera_b_from_a.translation.vector.norm() - 1.0).abs() < 1e-9);

    // Outliers are not inliers; true matches mostly are.
    let (mut outliers_accepted, mut outliers, mut inliers_kept, mut true_matches) = (0, 0, 0, 0);
    for (truth, &inlier) in case.truth.iter().zip(&result.inliers) {
        if truth.is_some() {
            true_matches += 1;
            inliers_kept += usize::from(inlier);
        } else {
            outliers += 1;
            outliers_accepted += usize::from(inlier);
        }
    }
    // An epipolar constraint cannot reject a random match that falls near its epipolar line
    // (a band of ±2.8σ√2 px around a ~500 px line: ≈ 2–4 % of random pixels).
    assert!(
        outliers_accepted * 100 <= outliers * 6,
        "{outliers_accepted} of {outliers} outliers accepted"
    );
    assert!(
        inliers_kept * 100 >= true_matches * 85,
        "{inliers_kept} of {true_matches} kept"
    );

    // Structure: scale the truth by the baseline and compare.
    let scale = camera_b_from_a.translation.vector.norm();
    let mut relative_errors = Vec::new();
    for (point, truth) in result.points.iter().zip(&case.truth) {
        if let (Some(p), Some(t)) = (point, truth) {
            relative_errors.push((p.coords * scale - t.coords).norm() / t.coords.norm());
        }
    }
    relative_errors.sort_by(f64::total_cmp);
    let median = relative_errors[relative_errors.len() / 2];
    assert!(median < 0.05, "median relative point error {median}");
    assert!(result.n_triangulated >= 50);

    let scaled = result.scaled_to_median_depth(1.0).unwrap();
    assert!((scaled.median_depth().unwrap() - 1.0).abs() < 1e-12);
}

/// Sum of squared reprojection errors (σ units) of the true matches among `inliers`, each
/// triangulated under `motion` (scale-free: ‖t‖ is normalised).
fn two_view_cost(case: &Case, inliers: &[bool], motion: &Isometry3<f64>) -> f64 {
    let camera = camera();
    let mut motion = *motion;
    motion.translation.vector = motion.translation.vector.normalize();
    let identity = Isometry3::identity();
    let mut total = 0.0;
    for ((m, &inlier), truth) in case.matches.iter().zip(inliers).zip(&case.truth) {
        if !inlier || truth.is_none() {
            continue;
        }
        let Some(x) = multiview::triangulate(&camera, &identity, &m.pixel_a, &motion, &m.pixel_b)
        else {
            continue;
        };
        let inv_a = 1.0 / multiview::sigma2_of_octave(1.2, m.octave_a);
        let inv_b = 1.0 / multiview::sigma2_of_octave(1.2, m.octave_b);
        total += multiview::reprojection_chi2(&camera, &identity, &x, &m.pixel_a, inv_a)
            .unwrap_or(1e3)
            + multiview::reprojection_chi2(&camera, &motion, &x, &m.pixel_b, inv_b).unwrap_or(1e3);
    }
    total
}

const GENERAL_MOTION: ([f64; 3], [f64; 3]) = ([0.02, -0.08, 0.01], [-0.7, 0.1, 0.15]);

#[test]
fn general_scene_selects_fundamental_and_recovers_motion() {
    let motion = pose(GENERAL_MOTION.0, GENERAL_MOTION.1);
    for (seed, outliers) in [(1, 0.2), (2, 0.3), (3, 0.4)] {
        let points = general_points(&mut rng(seed), 400);
        let case = make_case(&points, &motion, outliers, 1.0, seed + 100);
        check_reconstruction(&case, &motion, TwoViewModel::Fundamental, seed);
    }
}

const PLANAR_MOTION: ([f64; 3], [f64; 3]) = ([0.03, -0.06, 0.02], [-0.8, 0.05, 0.1]);

/// On a plane every F of the family `[e']×H` fits as well as H, and F's 1-DOF errors score
/// higher, so `S_H/(S_H+S_F)` sits near 0.45 when the keypoint noise equals the assumed σ and
/// rises towards 0.5 as the noise falls below it (ORB-SLAM's setting: σ = 1 px at octave 0,
/// FAST corners are better than that). This test pins the dependence down (print with
/// `--nocapture`); the selection test below uses 0.5 px.
#[test]
fn planar_score_ratio_rises_as_noise_falls_below_sigma() {
    let motion = pose(PLANAR_MOTION.0, PLANAR_MOTION.1);
    let mut previous = 0.0;
    for noise in [1.0, 0.7, 0.5, 0.3] {
        let mut ratios = Vec::new();
        for seed in 50..54 {
            let points = planar_points(&mut rng(seed), 400);
            let case = make_case(&points, &motion, 0.2, noise, seed);
            match initialize(
                &camera(),
                &case.matches,
                &InitSettings {
                    seed,
                    ..Default::default()
                },
            ) {
                Ok(r) => ratios.push(r.score_ratio),
                Err(e) => println!("  noise {noise}: {e}"),
            }
        }
        let mean = ratios.iter().sum::<f64>() / ratios.len().max(1) as f64;
        println!(
            "planar scene, noise {noise} px: mean S_H/(S_H+S_F) {mean:.3} over {} successes",
            ratios.len()
        );
        if noise <= 0.5 {
            assert_eq!(ratios.len(), 4);
            assert!(mean > previous);
        }
        previous = previous.max(mean);
    }
}

#[test]
fn planar_scene_selects_homography_and_recovers_motion() {
    let motion = pose(PLANAR_MOTION.0, PLANAR_MOTION.1);
    for (seed, outliers) in [(4, 0.2), (5, 0.3), (6, 0.4)] {
        let points = planar_points(&mut rng(seed), 400);
        let case = make_case(&points, &motion, outliers, 0.5, seed + 100);
        check_reconstruction(&case, &motion, TwoViewModel::Homography, seed);
    }
}

#[test]
fn pure_rotation_is_refused() {
    let motion = pose([0.02, 0.1, -0.03], [0.0, 0.0, 0.0]);
    for seed in 10..14 {
        let points = general_points(&mut rng(seed), 400);
        let case = make_case(&points, &motion, 0.2, 1.0, seed);
        let result = initialize(
            &camera(),
            &case.matches,
            &InitSettings {
                seed,
                ..Default::default()
            },
        );
        println!(
            "pure rotation: {:?}",
            result.as_ref().map(|r| r.parallax_deg)
        );
        let result = result.as_ref().map_err(InitError::primary);
        assert!(
            matches!(
                result,
                Err(InitError::LowParallax { .. }
                    | InitError::DegenerateHomography { .. }
                    | InitError::NotEnoughTriangulated { .. }
                    | InitError::Ambiguous { .. })
            ),
            "{result:?}"
        );
    }
}

#[test]
fn tiny_baseline_is_refused_for_low_parallax() {
    // 2 cm of baseline at depths of 4–10: parallax ≈ 0.1–0.3°.
    let motion = pose([0.01, -0.02, 0.0], [-0.02, 0.0, 0.005]);
    for seed in 20..24 {
        let points = general_points(&mut rng(seed), 400);
        let case = make_case(&points, &motion, 0.2, 1.0, seed);
        let result = initialize(
            &camera(),
            &case.matches,
            &InitSettings {
                seed,
                ..Default::default()
            },
        );
        assert!(
            result
                .as_ref()
                .err()
                .is_some_and(InitError::is_low_parallax),
            "{result:?}"
        );
    }
}

#[test]
fn invalid_input_gives_typed_errors() {
    let motion = pose(GENERAL_MOTION.0, GENERAL_MOTION.1);
    let points = general_points(&mut rng(30), 400);
    let case = make_case(&points, &motion, 0.0, 1.0, 30);
    let settings = InitSettings::default();
    assert!(matches!(
        initialize(&camera(), &case.matches[..7], &settings),
        Err(InitError::TooFewMatches {
            given: 7,
            required: 8
        })
    ));
    let mut bad = case.matches.clone();
    bad[3].pixel_b.x = f64::NAN;
    assert!(matches!(
        initialize(&camera(), &bad, &settings),
        Err(InitError::InvalidMatch { index: 3, .. })
    ));
    // All matches identical: no model, no panic.
    let same = vec![case.matches[0]; 100];
    assert!(initialize(&camera(), &same, &settings).is_err());
    // Pure noise: refused, no panic.
    let mut r = rng(31);
    let noise: Vec<TwoViewMatch> = (0..300)
        .map(|_| {
            TwoViewMatch::new(
                random_pixel(&mut r, &camera()),
                random_pixel(&mut r, &camera()),
                0,
                0,
            )
        })
        .collect();
    assert!(initialize(&camera(), &noise, &settings).is_err());
}

#[test]
fn same_seed_same_answer_parallel_or_not() {
    let motion = pose(GENERAL_MOTION.0, GENERAL_MOTION.1);
    let points = general_points(&mut rng(40), 400);
    let case = make_case(&points, &motion, 0.3, 0.7, 40);
    let parallel = initialize(
        &camera(),
        &case.matches,
        &InitSettings {
            seed: 9,
            ..Default::default()
        },
    )
    .unwrap();
    let sequential = initialize(
        &camera(),
        &case.matches,
        &InitSettings {
            seed: 9,
            parallel: false,
            ..Default::default()
        },
    )
    .unwrap();
    assert_eq!(parallel, sequential);
}
