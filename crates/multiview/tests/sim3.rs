//! Sim(3) RANSAC between two keyframes with known relative similarity.

mod common;

use common::*;
use geometry::Sim3;
use multiview::{Sim3Error, Sim3Match, Sim3Settings, solve_sim3_ransac};
use nalgebra::{Point3, UnitQuaternion, Vector3};
use rand::RngExt;

fn truth() -> Sim3 {
    // Keyframe b's map is 1.3× keyframe a's (scale drift), rotated and shifted.
    Sim3::new(
        UnitQuaternion::from_scaled_axis(Vector3::new(0.05, -0.2, 0.03)),
        Vector3::new(0.6, -0.1, 0.2),
        1.3,
    )
}

/// Matches of points seen by both keyframes: 3D points with 1 % depth noise (they were
/// triangulated), pixels with 1 px noise, a fraction of wrong matches (another point's b side).
fn matches(a_from_b: &Sim3, outliers: f64, seed: u64) -> (Vec<Sim3Match>, Vec<bool>) {
    let camera = camera();
    let b_from_a = a_from_b.inverse();
    let mut r = rng(seed);
    let mut visible = Vec::new();
    for p in general_points(&mut r, 400) {
        let in_b = b_from_a.transform_point(&p);
        if in_b.z > 0.5 && project(&camera, &nalgebra::Isometry3::identity(), &in_b).is_some() {
            visible.push((p, in_b));
        }
    }
    let mut result = Vec::new();
    let mut is_outlier = Vec::new();
    let n = visible.len();
    for k in 0..n {
        let (pa, pb) = visible[k];
        let noisy = |p: Point3<f64>, r: &mut rand_chacha::ChaCha8Rng| {
            Point3::from(p.coords * (1.0 + 0.01 * gaussian(r)))
        };
        let pixel_a = project(&camera, &nalgebra::Isometry3::identity(), &pa).unwrap()
            + pixel_noise(&mut r, 1.0);
        let pixel_b = project(&camera, &nalgebra::Isometry3::identity(), &pb).unwrap()
            + pixel_noise(&mut r, 1.0);
        let outlier = r.random_range(0.0..1.0) < outliers;
        let (point_b, pixel_b) = if outlier {
            let other = visible[(k + 1 + r.random_range(0..n - 1)) % n].1;
            (
                other,
                project(&camera, &nalgebra::Isometry3::identity(), &other).unwrap(),
            )
        } else {
            (pb, pixel_b)
        };
        result.push(Sim3Match {
            point_a: noisy(pa, &mut r),
            point_b: noisy(point_b, &mut r),
            pixel_a,
            pixel_b,
            sigma2_a: 1.0,
            sigma2_b: 1.0,
        });
        is_outlier.push(outlier);
    }
    (result, is_outlier)
}

#[test]
fn recovers_the_similarity_with_outliers() {
    let truth = truth();
    for (seed, outliers) in [(1, 0.2), (2, 0.3), (3, 0.4)] {
        let (m, is_outlier) = matches(&truth, outliers, seed);
        let result = solve_sim3_ransac(
            &camera(),
            &camera(),
            &m,
            &Sim3Settings {
                seed,
                ..Default::default()
            },
        )
        .unwrap();
        let estimate = result.camera_a_from_camera_b;
        let angle = estimate.rotation.angle_to(&truth.rotation).to_degrees();
        let scale_error = (estimate.scale / truth.scale - 1.0).abs();
        let translation_error =
            (estimate.translation - truth.translation).norm() / truth.translation.norm();
        println!(
            "outliers {outliers}: rotation {angle:.3}°, scale {scale_error:.4}, translation {translation_error:.4}, {} inliers of {}, {} iterations",
            result.n_inliers,
            m.len(),
            result.iterations
        );
        assert!(angle < 0.3, "rotation error {angle}°");
        assert!(scale_error < 0.01, "scale error {scale_error}");
        assert!(
            translation_error < 0.05,
            "translation error {translation_error}"
        );
        let accepted = result
            .inliers
            .iter()
            .zip(&is_outlier)
            .filter(|(i, o)| **i && **o)
            .count();
        let n_true = is_outlier.iter().filter(|o| !**o).count();
        let kept = result
            .inliers
            .iter()
            .zip(&is_outlier)
            .filter(|(i, o)| **i && !**o)
            .count();
        assert!(accepted <= 2, "{accepted} wrong matches accepted");
        assert!(kept * 100 >= n_true * 60, "{kept} of {n_true} kept");
    }
}

#[test]
fn fixed_scale_recovers_a_rigid_motion() {
    let mut rigid = truth();
    rigid.scale = 1.0;
    let (m, _) = matches(&rigid, 0.3, 4);
    let settings = Sim3Settings {
        fix_scale: true,
        ..Default::default()
    };
    let result = solve_sim3_ransac(&camera(), &camera(), &m, &settings).unwrap();
    assert_eq!(result.camera_a_from_camera_b.scale, 1.0);
    assert!(
        result
            .camera_a_from_camera_b
            .rotation
            .angle_to(&rigid.rotation)
            .to_degrees()
            < 0.3
    );
    // The scaled truth does not fit with the scale fixed at 1: few matches reproject.
    let (scaled, _) = matches(&truth(), 0.0, 4);
    match solve_sim3_ransac(&camera(), &camera(), &scaled, &settings) {
        Err(Sim3Error::NotEnoughInliers { .. }) => {}
        Ok(r) => assert!(
            r.n_inliers * 2 < scaled.len(),
            "{} of {}",
            r.n_inliers,
            scaled.len()
        ),
        Err(e) => panic!("{e}"),
    }
}

#[test]
fn invalid_input_gives_typed_errors() {
    let (m, _) = matches(&truth(), 0.0, 5);
    let settings = Sim3Settings::default();
    assert!(matches!(
        solve_sim3_ransac(&camera(), &camera(), &m[..2], &settings),
        Err(Sim3Error::TooFewMatches {
            given: 2,
            required: 3
        })
    ));
    let mut bad = m.clone();
    bad[3].point_b.z = f64::NAN;
    assert!(matches!(
        solve_sim3_ransac(&camera(), &camera(), &bad, &settings),
        Err(Sim3Error::InvalidMatch { index: 3, .. })
    ));
    // All matches the same point: no similarity, no panic.
    let same = vec![m[0]; 30];
    assert!(matches!(
        solve_sim3_ransac(&camera(), &camera(), &same, &settings),
        Err(Sim3Error::NotEnoughInliers { .. })
    ));
}
