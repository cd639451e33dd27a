//! Geometric solvers of the monocular SLAM core.
//!
//! What tracking, relocalisation and loop verification need from multiple-view geometry, after
//! ORB-SLAM2/3's algorithms (Mur-Artal et al. 2015/2017, Campos et al. 2021) but written anew:
//!
//! * [`triangulation`]: linear triangulation of a match seen from two poses, and the checks
//!   ORB-SLAM applies to new points (parallax, depth in both views, reprojection error in σ).
//! * [`initialize`] (module [`two_view`]): monocular map initialisation from two frames.
//!   Homography (normalised 4-point DLT) and fundamental matrix (normalised 8-point) are searched
//!   in parallel RANSAC over the same random sets, scored with ORB-SLAM's symmetric transfer χ²
//!   scores, one is chosen by the score ratio `S_H / (S_H + S_F)`, the motion is recovered
//!   (E → 4 candidates, H → Faugeras' 8) and accepted only with enough well-triangulated points,
//!   enough parallax and a clear winner; otherwise a typed [`InitError`] says why, so that tracking
//!   retries with the next frame.
//! * [`solve_pnp_ransac`] (module [`pnp`]): camera pose from 2D–3D matches, a P3P minimal solver in
//!   RANSAC with an adaptive iteration count and a final Gauss-Newton refinement on the inliers.
//! * [`optimize_pose`] (module [`pose`]): motion-only bundle adjustment as in ORB-SLAM's
//!   `Optimizer::PoseOptimization` (4 rounds of Levenberg-Marquardt, Huber kernel, χ² outlier
//!   classification that lets outliers come back). Allocation-free apart from its outputs.
//! * [`solve_sim3_ransac`] and [`umeyama_sim3`] (module [`sim3`]): similarity between two
//!   keyframes from matched 3D points (Horn's closed form in RANSAC, inliers by reprojection in
//!   both keyframes, as ORB-SLAM's `Sim3Solver`), for loop verification.
//!
//! Conventions:
//! * Pixels are *undistorted* ideal pinhole pixels (tracking undistorts keypoints first); only the
//!   intrinsics `fx fy cx cy` of the [`geometry::PinholeCamera`] are used, never its distortion.
//! * Each observation carries σ² of its keypoint's pyramid level (σ = scale_factor^octave px,
//!   see [`sigma2_of_octave`]), so every χ² threshold below is in σ units.
//! * Poses are `camera_from_world: Isometry3<f64>`; se(3) = `[ρ; φ]` with left perturbations, as in
//!   [`geometry::se3`].
//! * Every random choice comes from a ChaCha generator seeded by the caller's settings: the same
//!   input and seed give the same answer.

// `!(x > 0.0)` is used on purpose throughout: unlike `x <= 0.0` it also rejects NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

mod ransac;

pub mod pnp;
pub mod pose;
pub mod sim3;
pub mod triangulation;
pub mod two_view;

mod linalg;

pub use triangulation::{
    PointCheckLimits, PointRejection, PointView, camera_center, check_triangulated_point, depth_in,
    parallax_cosine, parallax_deg, reprojection_chi2, triangulate, triangulate_normalised,
};

pub use pnp::{PnpCorrespondence, PnpError, PnpResult, PnpSettings, solve_p3p, solve_pnp_ransac};
pub use pose::{
    PoseError, PoseObservation, PoseOptimization, PoseOptimizationSettings, optimize_pose,
    optimize_pose_into,
};
pub use sim3::{
    Sim3Error, Sim3Match, Sim3Result, Sim3Settings, horn_sim3, solve_sim3_ransac, umeyama_sim3,
};

pub use two_view::{
    InitError, InitSettings, TwoViewMatch, TwoViewModel, TwoViewReconstruction, initialize,
};

use geometry::PinholeCamera;
use nalgebra::{Point2, Point3, Vector2};

/// χ² quantile, 1 degree of freedom, 95 %: an epipolar point-to-line distance has one degree of
/// freedom (ORB-SLAM's fundamental-matrix inlier threshold).
pub const CHI2_1DOF_95: f64 = 3.841;
/// χ² quantile, 2 degrees of freedom, 95 %: a pixel reprojection or transfer error (ORB-SLAM's
/// homography, PnP and pose-optimisation threshold).
pub const CHI2_2DOF_95: f64 = 5.991;
/// χ² quantile, 2 degrees of freedom, 99 %: ORB-SLAM's `Sim3Solver` reprojection threshold.
pub const CHI2_2DOF_99: f64 = 9.210;

/// σ² (px²) of a keypoint detected at pyramid level `octave` with the given scale factor between
/// levels: σ = scale_factor^octave, as ORB-SLAM's `mvLevelSigma2`.
pub fn sigma2_of_octave(scale_factor: f64, octave: u8) -> f64 {
    scale_factor.powi(2 * i32::from(octave))
}

/// Ideal pinhole normalised coordinates `((u − cx)/fx, (v − cy)/fy)` of an undistorted pixel.
pub fn normalised_of_pixel(camera: &PinholeCamera, pixel: &Point2<f64>) -> Vector2<f64> {
    Vector2::new(
        (pixel.x - camera.cx) / camera.fx,
        (pixel.y - camera.cy) / camera.fy,
    )
}

/// Ideal pinhole projection (no distortion) of a point in the camera frame; `None` at or behind
/// the camera plane (callers decide what depth is plausible; this only refuses what cannot be
/// divided).
pub fn project_ideal(camera: &PinholeCamera, point_in_camera: &Point3<f64>) -> Option<Point2<f64>> {
    if point_in_camera.z <= 0.0 || !point_in_camera.z.is_finite() {
        return None;
    }
    let inv_z = 1.0 / point_in_camera.z;
    Some(Point2::new(
        camera.fx * point_in_camera.x * inv_z + camera.cx,
        camera.fy * point_in_camera.y * inv_z + camera.cy,
    ))
}

#[cfg(test)]
pub(crate) fn hat_matrix(v: &nalgebra::Vector3<f64>) -> nalgebra::Matrix3<f64> {
    geometry::hat(v)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sigma_grows_with_octave() {
        assert_eq!(sigma2_of_octave(1.2, 0), 1.0);
        assert!((sigma2_of_octave(1.2, 2) - 1.2f64.powi(4)).abs() < 1e-12);
    }

    #[test]
    fn ideal_projection_inverts_normalisation() {
        let camera = PinholeCamera::ideal(640, 480, 500.0, 510.0, 320.0, 240.0).unwrap();
        let pixel = project_ideal(&camera, &Point3::new(0.3, -0.2, 2.0)).unwrap();
        let n = normalised_of_pixel(&camera, &pixel);
        assert!((n - Vector2::new(0.15, -0.1)).norm() < 1e-12);
        assert!(project_ideal(&camera, &Point3::new(0.0, 0.0, -1.0)).is_none());
    }
}
