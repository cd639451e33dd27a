//! Timestamp association and Umeyama alignment, matching evo (`evo.core.sync`,
//! `evo.core.geometry.umeyama_alignment`) so that our numbers equal `evo_ape`'s.

use geometry::Sim3;
use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::{EvalError, Trajectory};

/// evo's default `--t_max_diff`: poses further apart in time than this are not associated.
pub const EVO_DEFAULT_MAX_DT: f64 = 0.01;

/// Relative rank threshold of the Umeyama cross-covariance: the second singular value must
/// exceed this fraction of the first. evo's only test is an absolute one (`σ₂ > f64::EPSILON`,
/// kept too), which lets numerically collinear metre-scale points through. Measured σ₂/σ₁ of the
/// ground-truth positions: exactly collinear points in floating point 7e-17..2e-16; KITTI 06's
/// 5 s straight drive 6e-6; KITTI 07 1e-2; ICL-NUIM kt3 7e-2.
pub const UMEYAMA_RANK_RATIO: f64 = 1e-12;

/// How an estimate is brought into the ground truth frame before errors are measured.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Alignment {
    /// Similarity (rotation, translation, scale): monocular estimates, `evo_ape -as`.
    #[default]
    Sim3,
    /// Rigid (rotation, translation): metric estimates, `evo_ape -a`.
    Se3,
    /// Compare as given.
    None,
}

/// Pairs `(estimate index, ground truth index)` of poses close in time, as evo's
/// `associate_trajectories(ground_truth, estimate, max_diff)` with nearest-time sync.
///
/// evo walks the trajectory with fewer poses (the estimate when both are equally long) and gives
/// each of its stamps the nearest stamp of the other within `max_dt` (a tie goes to the earlier
/// one). The pairs come in the order of the walked trajectory, and a pose of the longer one can
/// be used by several pairs. When the longer trajectory's stamps are not sorted the nearest is
/// found by linear search (first minimum), as evo does.
pub fn associate(est: &Trajectory, gt: &Trajectory, max_dt: f64) -> Vec<(usize, usize)> {
    let est_longer = est.stamps.len() > gt.stamps.len();
    let (short, long) = if est_longer {
        (&gt.stamps, &est.stamps)
    } else {
        (&est.stamps, &gt.stamps)
    };
    let matches = match_stamps(short, long, max_dt);
    if est_longer {
        matches.into_iter().map(|(g, e)| (e, g)).collect()
    } else {
        matches
    }
}

/// `(index into short, index into long)` as evo's `matching_time_indices`.
fn match_stamps(short: &[f64], long: &[f64], max_dt: f64) -> Vec<(usize, usize)> {
    let mut matches = Vec::new();
    let (Some(&first), Some(&last)) = (long.first(), long.last()) else {
        return matches;
    };
    let sorted = long.windows(2).all(|w| w[1] >= w[0]);
    for (i, &stamp) in short.iter().enumerate() {
        if !sorted {
            let mut best: Option<(usize, f64)> = None;
            for (j, &other) in long.iter().enumerate() {
                let diff = (other - stamp).abs();
                if best.is_none_or(|(_, d)| diff < d) {
                    best = Some((j, diff));
                }
            }
            if let Some((j, diff)) = best
                && diff <= max_dt
            {
                matches.push((i, j));
            }
            continue;
        }
        if stamp < first - max_dt || stamp > last + max_dt {
            continue;
        }
        // First index whose stamp is greater than `stamp` (numpy searchsorted side="right"),
        // clamped to the last.
        let upper = long.partition_point(|&s| s <= stamp).min(long.len() - 1);
        let diff_upper = long[upper] - stamp;
        let diff_lower = if upper > 0 {
            stamp - long[upper - 1]
        } else {
            f64::INFINITY
        };
        if diff_upper <= max_dt && diff_upper < diff_lower {
            matches.push((i, upper));
        } else if diff_lower <= max_dt && diff_lower <= diff_upper {
            matches.push((i, upper - 1));
        }
    }
    matches
}

/// Least-squares similarity `dst ≈ s R src + t` (Umeyama 1991), `s = 1` unless `with_scale`.
///
/// Same estimator as evo's `umeyama_alignment`: means, variance of `src` and cross-covariance
/// divided by `n`, `R = U S Vᵀ` with `S = diag(1, 1, -1)` when `det U · det V < 0`, and
/// `s = tr(D S) / σ²_src`. Errors when the inputs differ in length, hold non-finite values, or
/// span less than a plane-worth of directions (fewer than 3 points, all equal, or collinear; see
/// [`UMEYAMA_RANK_RATIO`]).
pub fn umeyama(
    src: &[Vector3<f64>],
    dst: &[Vector3<f64>],
    with_scale: bool,
) -> Result<Sim3, EvalError> {
    if src.len() != dst.len() {
        return Err(EvalError::InvalidInput(format!(
            "umeyama: {} source points but {} destination points",
            src.len(),
            dst.len()
        )));
    }
    if src.len() < 3 {
        return Err(EvalError::Degenerate(format!(
            "umeyama needs at least 3 point pairs, got {}",
            src.len()
        )));
    }
    if src
        .iter()
        .chain(dst)
        .any(|p| !p.iter().all(|v| v.is_finite()))
    {
        return Err(EvalError::InvalidInput(
            "umeyama: non-finite coordinates".into(),
        ));
    }
    let n = src.len() as f64;
    let mean_src = src.iter().sum::<Vector3<f64>>() / n;
    let mean_dst = dst.iter().sum::<Vector3<f64>>() / n;
    let variance_src = src
        .iter()
        .map(|p| (p - mean_src).norm_squared())
        .sum::<f64>()
        / n;
    let covariance = src
        .iter()
        .zip(dst)
        .map(|(s, d)| (d - mean_dst) * (s - mean_src).transpose())
        .sum::<Matrix3<f64>>()
        / n;

    // Through a dynamic matrix on purpose: nalgebra's `Matrix3::svd` takes a special path (an
    // eigendecomposition of CᵀC, McAdams et al.) that squares the condition number. On KITTI 06
    // (σ = 121, 1.3e-3, 1.3e-4) it moved the rotation by 1e-7 rad and the translation by 1e-5 m
    // against LAPACK (evo); the general Golub–Kahan SVD agrees to ~1e-12. `svd` sorts the
    // singular values in descending order.
    let svd = nalgebra::DMatrix::from_column_slice(3, 3, covariance.as_slice()).svd(true, true);
    let (Some(u), Some(v_t)) = (
        svd.u.map(|u| u.fixed_view::<3, 3>(0, 0).into_owned()),
        svd.v_t.map(|v| v.fixed_view::<3, 3>(0, 0).into_owned()),
    ) else {
        return Err(EvalError::Degenerate(
            "umeyama: SVD did not converge".into(),
        ));
    };
    let d = svd.singular_values;
    if d.len() != 3 {
        return Err(EvalError::Degenerate(format!(
            "umeyama: SVD returned {} singular values",
            d.len()
        )));
    }
    let d = Vector3::new(d[0], d[1], d[2]);
    if d[1] <= f64::EPSILON || d[1] <= UMEYAMA_RANK_RATIO * d[0] {
        return Err(EvalError::Degenerate(format!(
            "umeyama: points are collinear or coincide (cross-covariance singular values {:.3e}, \
             {:.3e}, {:.3e})",
            d[0], d[1], d[2]
        )));
    }
    let mut s = Vector3::new(1.0, 1.0, 1.0);
    if u.determinant() * v_t.determinant() < 0.0 {
        s.z = -1.0;
    }
    let rotation = u * Matrix3::from_diagonal(&s) * v_t;
    let scale = if with_scale {
        d.dot(&s) / variance_src
    } else {
        1.0
    };
    let translation = mean_dst - scale * (rotation * mean_src);
    Ok(Sim3::new(
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(rotation)),
        translation,
        scale,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Isometry3;

    fn cloud() -> Vec<Vector3<f64>> {
        (0..40)
            .map(|i| {
                let a = i as f64 * 0.37;
                Vector3::new(
                    a.cos() * 3.0 + 0.1 * a,
                    a.sin() * 2.0,
                    (2.0 * a).sin() * 0.5,
                )
            })
            .collect()
    }

    fn known() -> Sim3 {
        Sim3::new(
            UnitQuaternion::from_euler_angles(0.4, -1.1, 2.7),
            Vector3::new(10.0, -3.0, 0.25),
            0.37,
        )
    }

    #[test]
    fn recovers_known_sim3_exactly() {
        let src = cloud();
        let truth = known();
        let dst: Vec<_> = src
            .iter()
            .map(|p| truth.scale * (truth.rotation * p) + truth.translation)
            .collect();
        let est = umeyama(&src, &dst, true).unwrap();
        assert!((est.scale - truth.scale).abs() < 1e-12, "{}", est.scale);
        assert!(est.rotation.angle_to(&truth.rotation) < 1e-12);
        assert!((est.translation - truth.translation).norm() < 1e-12);
    }

    #[test]
    fn se3_case_recovers_rigid_motion_and_ignores_scale() {
        let src = cloud();
        let rigid = Sim3 {
            scale: 1.0,
            ..known()
        };
        let dst: Vec<_> = src
            .iter()
            .map(|p| rigid.rotation * p + rigid.translation)
            .collect();
        let est = umeyama(&src, &dst, false).unwrap();
        assert_eq!(est.scale, 1.0);
        assert!(est.rotation.angle_to(&rigid.rotation) < 1e-12);
        assert!((est.translation - rigid.translation).norm() < 1e-12);
        // With a scaled destination the SE(3) fit keeps scale 1 but still finds the rotation.
        let scaled: Vec<_> = dst.iter().map(|p| 2.0 * p).collect();
        let est = umeyama(&src, &scaled, false).unwrap();
        assert_eq!(est.scale, 1.0);
        assert!(est.rotation.angle_to(&rigid.rotation) < 1e-12);
    }

    #[test]
    fn planar_points_and_reflection_case_give_a_rotation() {
        // Planar source: the third singular value is zero, det fix must still give det R = +1.
        let src: Vec<_> = (0..10)
            .map(|i| Vector3::new(i as f64, (i * i) as f64 * 0.1, 0.0))
            .collect();
        let truth = known();
        let dst: Vec<_> = src
            .iter()
            .map(|p| truth.scale * (truth.rotation * p) + truth.translation)
            .collect();
        let est = umeyama(&src, &dst, true).unwrap();
        assert!(est.rotation.angle_to(&truth.rotation) < 1e-10);
        assert!((est.scale - truth.scale).abs() < 1e-12);
        // A mirrored destination has no proper-rotation fit; the result is still a rotation.
        let mirrored: Vec<_> = cloud()
            .iter()
            .map(|p| Vector3::new(-p.x, p.y, p.z))
            .collect();
        let est = umeyama(&cloud(), &mirrored, false).unwrap();
        let r = est.rotation.to_rotation_matrix().into_inner();
        assert!((r.determinant() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn straight_drive_with_reflected_lateral_noise_keeps_full_precision() {
        // The shape of KITTI 06: a 50 m line with centimetre lateral spread, along no axis, and a
        // cross-covariance with det U · det V < 0 (the smallest lateral direction mirrored, as
        // uncorrelated noise does), so R depends on the third singular vectors. The symmetric
        // point set makes the covariance exactly diagonal locally and the best rotation exactly
        // `truth`. Measured: 4.7e-11 rad with the general SVD, 3.2e-6 rad with `Matrix3::svd`.
        let heading = UnitQuaternion::from_euler_angles(0.2, 0.5, -0.8);
        let mut local = Vec::new();
        for i in 0..25 {
            for (sx, sy, sz) in [
                (1.0, 1.0, 1.0),
                (1.0, 1.0, -1.0),
                (1.0, -1.0, 1.0),
                (1.0, -1.0, -1.0),
                (-1.0, 1.0, 1.0),
                (-1.0, 1.0, -1.0),
                (-1.0, -1.0, 1.0),
                (-1.0, -1.0, -1.0),
            ] {
                local.push(Vector3::new(
                    sx * (2.0 * i as f64 + 1.0),
                    sy * 0.05,
                    sz * 0.02,
                ));
            }
        }
        let src: Vec<_> = local.iter().map(|p| heading * p).collect();
        let truth = known();
        let dst: Vec<_> = local
            .iter()
            .map(|p| {
                let mirrored = Vector3::new(p.x, p.y, -p.z);
                truth.scale * (truth.rotation * (heading * mirrored)) + truth.translation
            })
            .collect();
        let est = umeyama(&src, &dst, true).unwrap();
        let angle = est.rotation.angle_to(&truth.rotation);
        assert!(angle < 1e-9, "rotation off by {angle:e} rad");
    }

    #[test]
    fn degenerate_inputs_are_errors() {
        let line: Vec<_> = (0..10)
            .map(|i| Vector3::new(1.0, 2.0, 3.0) * i as f64)
            .collect();
        assert!(matches!(
            umeyama(&line, &line, true),
            Err(EvalError::Degenerate(_))
        ));
        let same = vec![Vector3::new(1.0, 1.0, 1.0); 5];
        assert!(matches!(
            umeyama(&same, &same, true),
            Err(EvalError::Degenerate(_))
        ));
        let two = &cloud()[..2];
        assert!(matches!(
            umeyama(two, two, true),
            Err(EvalError::Degenerate(_))
        ));
        assert!(matches!(
            umeyama(&cloud(), &cloud()[..5], true),
            Err(EvalError::InvalidInput(_))
        ));
        let mut nan = cloud();
        nan[3].y = f64::NAN;
        assert!(matches!(
            umeyama(&nan, &cloud(), true),
            Err(EvalError::InvalidInput(_))
        ));
    }

    fn traj(stamps: &[f64]) -> Trajectory {
        Trajectory {
            stamps: stamps.to_vec(),
            poses: vec![Isometry3::identity(); stamps.len()],
        }
    }

    #[test]
    fn association_follows_evo() {
        let gt = traj(&[0.0, 0.1, 0.2, 0.3, 0.4]);
        // est shorter: walk est; 0.205 → 0.2; 0.5 outside; 0.312 out of 0.01.
        let est = traj(&[-0.005, 0.205, 0.312, 0.5]);
        assert_eq!(associate(&est, &gt, 0.01), vec![(0, 0), (1, 2)]);
        // est longer: walk gt, pairs ordered by gt, est poses may repeat.
        let est = traj(&[0.0, 0.001, 0.099, 0.2, 0.21, 0.3999, 0.5, 0.6]);
        assert_eq!(
            associate(&est, &gt, 0.01),
            vec![(0, 0), (2, 1), (3, 2), (5, 4)]
        );
        // A tie goes to the earlier stamp (exact binary fractions make the tie exact).
        let gt = traj(&[0.0, 0.25, 0.5]);
        let est = traj(&[0.125, 0.375]);
        assert_eq!(associate(&est, &gt, 0.2), vec![(0, 0), (1, 1)]);
        // Equal lengths: walk the estimate; one gt pose may serve two estimates.
        let est = traj(&[0.0, 0.01, 0.5]);
        assert_eq!(associate(&est, &gt, 0.02), vec![(0, 0), (1, 0), (2, 2)]);
        // Unsorted longer trajectory: linear search.
        let gt = traj(&[0.3, 0.1, 0.2, 0.0]);
        let est = traj(&[0.0, 0.2]);
        assert_eq!(associate(&est, &gt, 0.01), vec![(0, 3), (1, 2)]);
        assert!(associate(&est, &traj(&[]), 0.01).is_empty());
    }

    #[test]
    fn alignment_serde_names() {
        assert_eq!(serde_json::to_string(&Alignment::Sim3).unwrap(), "\"sim3\"");
        assert_eq!(serde_json::to_string(&Alignment::Se3).unwrap(), "\"se3\"");
        assert_eq!(
            serde_json::from_str::<Alignment>("\"none\"").unwrap(),
            Alignment::None
        );
    }
}
