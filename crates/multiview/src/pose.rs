//! Motion-only bundle adjustment: the camera pose from fixed 3D points and their observations.
//!
//! ORB-SLAM's `Optimizer::PoseOptimization` scheme: [`DEFAULT_ROUNDS`] rounds of
//! [`DEFAULT_ITERATIONS_PER_ROUND`] Levenberg-Marquardt iterations; in each round only the current
//! inliers take part, with a Huber kernel; after each round *every* observation (outliers too) is
//! re-classified by its χ² against [`CHI2_2DOF_95`], so an outlier can come back; the kernel is
//! dropped for the last round. The Jacobian is analytic:
//! `∂π(exp(δ)·T·X)/∂δ = ∂π/∂p · [I | −[p]×]` ([`geometry::se3::point_jacobian`] and
//! [`PinholeCamera::project_undistorted_with_jacobian`]).
//!
//! This is the tracking hot path: [`optimize_pose_into`] allocates nothing (the caller owns the
//! flag and χ² buffers); [`optimize_pose`] allocates only its two output vectors.

use geometry::PinholeCamera;
use nalgebra::{Isometry3, Matrix2x6, Matrix6, Point2, Point3, Vector6};
use thiserror::Error;

use crate::CHI2_2DOF_95;

/// ORB-SLAM's `PoseOptimization`: 4 rounds…
pub const DEFAULT_ROUNDS: usize = 4;
/// …of 10 optimiser iterations each.
pub const DEFAULT_ITERATIONS_PER_ROUND: usize = 10;
/// The Huber kernel is used in the first 3 rounds and dropped in the last (ORB-SLAM:
/// `if(it==2) e->setRobustKernel(0)`).
pub const DEFAULT_ROBUST_ROUNDS: usize = 3;
/// ORB-SLAM stops re-optimising once fewer than 10 observations remain.
pub const DEFAULT_MIN_INLIERS: usize = 10;
/// The fewest observations that constrain a pose (6 DOF, 2 equations each), as ORB-SLAM's
/// `if(nInitialCorrespondences<3) return 0`.
pub const MIN_OBSERVATIONS: usize = 3;

/// χ² charged to an observation whose point falls behind the camera during an iteration, so that
/// steps moving inliers behind the camera are not accepted. Large against the 5.991 threshold
/// (a 1000 σ error), finite so that costs stay comparable.
const BEHIND_CAMERA_CHI2: f64 = 1e6;
/// Points closer to the camera plane than this are not projected (geometry's
/// `MIN_PROJECTION_DEPTH`: below it the Jacobian blows up).
const MIN_DEPTH: f64 = 1e-6;
/// Levenberg-Marquardt: initial damping relative to the largest diagonal entry of JᵀWJ
/// (g2o's `tau = 1e-5`), and at most this many damping increases per iteration (g2o's 10).
const LM_INITIAL_DAMPING: f64 = 1e-5;
const LM_MAX_DAMPING_TRIES: usize = 10;
/// Converged when the update is below 1e-10 (rad or map units), far below any pixel effect, or
/// when an accepted step lowers the cost by less than 1e-10 of it (the next ones would be
/// rejected by rounding, each costing a full pass).
const LM_STEP_TOLERANCE: f64 = 1e-10;
const LM_RELATIVE_COST_TOLERANCE: f64 = 1e-10;

/// One observation of a fixed 3D point: world position, observed undistorted pixel, and 1/σ² of
/// the keypoint's pyramid level.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseObservation {
    pub world: Point3<f64>,
    pub pixel: Point2<f64>,
    pub inv_sigma2: f64,
}

impl PoseObservation {
    pub fn new(world: Point3<f64>, pixel: Point2<f64>, inv_sigma2: f64) -> Self {
        Self {
            world,
            pixel,
            inv_sigma2,
        }
    }
}

/// Settings of [`optimize_pose`]; the defaults are ORB-SLAM's.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseOptimizationSettings {
    pub rounds: usize,
    pub iterations_per_round: usize,
    /// Rounds `0..robust_rounds` use the Huber kernel.
    pub robust_rounds: usize,
    /// Inlier threshold on χ² (σ units).
    pub chi2_threshold: f64,
    /// Huber kernel width on the whitened residual norm √χ².
    pub huber_delta: f64,
    /// Stop the rounds once fewer inliers than this remain.
    pub min_inliers: usize,
}

impl Default for PoseOptimizationSettings {
    fn default() -> Self {
        Self {
            rounds: DEFAULT_ROUNDS,
            iterations_per_round: DEFAULT_ITERATIONS_PER_ROUND,
            robust_rounds: DEFAULT_ROBUST_ROUNDS,
            chi2_threshold: CHI2_2DOF_95,
            huber_delta: CHI2_2DOF_95.sqrt(),
            min_inliers: DEFAULT_MIN_INLIERS,
        }
    }
}

/// The optimised pose and the classification of every observation.
#[derive(Debug, Clone, PartialEq)]
pub struct PoseOptimization {
    pub camera_from_world: Isometry3<f64>,
    /// `inliers[i]`: observation `i` has χ² ≤ the threshold at the final pose.
    pub inliers: Vec<bool>,
    pub n_inliers: usize,
    /// χ² (σ units) of every observation at the final pose; `f64::INFINITY` behind the camera.
    pub chi2: Vec<f64>,
}

/// Why a pose could not be optimised.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum PoseError {
    /// Fewer observations than a pose needs.
    #[error("pose optimisation needs at least {required} observations, got {given}")]
    TooFewObservations { given: usize, required: usize },
    /// An observation has a non-finite coordinate or a non-positive/non-finite 1/σ².
    #[error("observation {index} is invalid: {what}")]
    InvalidObservation { index: usize, what: &'static str },
    /// The initial pose is not finite.
    #[error("initial pose is not finite")]
    InvalidInitialPose,
    /// The output buffers do not have one entry per observation.
    #[error("buffers hold {given} entries for {required} observations")]
    BufferLength { given: usize, required: usize },
}

/// Optimises `initial_camera_from_world` against `observations` (ORB-SLAM's scheme, see the
/// module doc). All observations start as inliers.
pub fn optimize_pose(
    camera: &PinholeCamera,
    initial_camera_from_world: &Isometry3<f64>,
    observations: &[PoseObservation],
    settings: &PoseOptimizationSettings,
) -> Result<PoseOptimization, PoseError> {
    let mut inliers = vec![true; observations.len()];
    let mut chi2 = vec![0.0; observations.len()];
    let (camera_from_world, n_inliers) = optimize_pose_into(
        camera,
        initial_camera_from_world,
        observations,
        settings,
        &mut inliers,
        &mut chi2,
    )?;
    Ok(PoseOptimization {
        camera_from_world,
        inliers,
        n_inliers,
        chi2,
    })
}

/// [`optimize_pose`] into caller-owned buffers (one entry per observation); returns the pose and
/// the inlier count. `inliers` is the starting classification: set it all `true` for ORB-SLAM's
/// behaviour, or pass flags from a previous step.
pub fn optimize_pose_into(
    camera: &PinholeCamera,
    initial_camera_from_world: &Isometry3<f64>,
    observations: &[PoseObservation],
    settings: &PoseOptimizationSettings,
    inliers: &mut [bool],
    chi2: &mut [f64],
) -> Result<(Isometry3<f64>, usize), PoseError> {
    validate(observations, initial_camera_from_world)?;
    for len in [inliers.len(), chi2.len()] {
        if len != observations.len() {
            return Err(PoseError::BufferLength {
                given: len,
                required: observations.len(),
            });
        }
    }
    let mut pose = *initial_camera_from_world;
    let mut n_inliers = inliers.iter().filter(|&&b| b).count();
    for round in 0..settings.rounds {
        let kernel = (round < settings.robust_rounds).then_some(settings.huber_delta);
        pose = levenberg_marquardt(
            camera,
            &pose,
            observations,
            inliers,
            kernel,
            settings.iterations_per_round,
        );
        n_inliers = classify(
            camera,
            &pose,
            observations,
            settings.chi2_threshold,
            inliers,
            chi2,
        );
        if n_inliers < settings.min_inliers {
            break;
        }
    }
    Ok((pose, n_inliers))
}

fn validate(observations: &[PoseObservation], pose: &Isometry3<f64>) -> Result<(), PoseError> {
    if observations.len() < MIN_OBSERVATIONS {
        return Err(PoseError::TooFewObservations {
            given: observations.len(),
            required: MIN_OBSERVATIONS,
        });
    }
    for (index, o) in observations.iter().enumerate() {
        if !o.world.coords.iter().all(|c| c.is_finite()) {
            return Err(PoseError::InvalidObservation {
                index,
                what: "3D point is not finite",
            });
        }
        if !(o.pixel.x.is_finite() && o.pixel.y.is_finite()) {
            return Err(PoseError::InvalidObservation {
                index,
                what: "pixel is not finite",
            });
        }
        if !(o.inv_sigma2.is_finite() && o.inv_sigma2 > 0.0) {
            return Err(PoseError::InvalidObservation {
                index,
                what: "1/sigma^2 must be finite and > 0",
            });
        }
    }
    let finite = pose.translation.vector.iter().all(|c| c.is_finite())
        && pose.rotation.coords.iter().all(|c| c.is_finite());
    if !finite {
        return Err(PoseError::InvalidInitialPose);
    }
    Ok(())
}

/// χ² (σ units) of one observation at `pose`; `None` behind the camera.
#[inline]
fn observation_chi2(
    camera: &PinholeCamera,
    pose: &Isometry3<f64>,
    o: &PoseObservation,
) -> Option<f64> {
    let p = pose * o.world;
    if p.z <= 0.0 {
        return None;
    }
    let inv_z = 1.0 / p.z;
    let du = o.pixel.x - (camera.fx * p.x * inv_z + camera.cx);
    let dv = o.pixel.y - (camera.fy * p.y * inv_z + camera.cy);
    Some((du * du + dv * dv) * o.inv_sigma2)
}

/// Re-classifies every observation at `pose`; returns the inlier count.
pub(crate) fn classify(
    camera: &PinholeCamera,
    pose: &Isometry3<f64>,
    observations: &[PoseObservation],
    chi2_threshold: f64,
    inliers: &mut [bool],
    chi2: &mut [f64],
) -> usize {
    let mut count = 0;
    for ((o, inlier), e) in observations.iter().zip(inliers).zip(chi2) {
        *e = observation_chi2(camera, pose, o).unwrap_or(f64::INFINITY);
        *inlier = *e <= chi2_threshold;
        count += usize::from(*inlier);
    }
    count
}

/// Huber cost ρ(χ²) and IRLS weight ρ'(χ²) for whitened residual norm √χ² and width δ
/// (plain least squares without a kernel).
#[inline]
fn robust(chi2: f64, kernel: Option<f64>) -> (f64, f64) {
    match kernel {
        Some(delta) if chi2 > delta * delta => {
            let norm = chi2.sqrt();
            (2.0 * delta * norm - delta * delta, delta / norm)
        }
        _ => (chi2, 1.0),
    }
}

/// `∂π(exp(δ)·p)/∂δ` for a camera-frame point `p` in front of the camera, written out: the
/// product `∂π/∂p · [I | −[p]×]` of [`PinholeCamera::project_undistorted_with_jacobian`] and
/// [`geometry::se3::point_jacobian`] (test `closed_form_jacobian_is_the_product`), without the 2×3·3×6 product.
#[inline]
pub(crate) fn projection_pose_jacobian(camera: &PinholeCamera, p: &Point3<f64>) -> Matrix2x6<f64> {
    let inv_z = 1.0 / p.z;
    let (x, y) = (p.x * inv_z, p.y * inv_z);
    let (fx, fy) = (camera.fx, camera.fy);
    Matrix2x6::new(
        fx * inv_z,
        0.0,
        -fx * x * inv_z,
        -fx * x * y,
        fx * (1.0 + x * x),
        -fx * y,
        0.0,
        fy * inv_z,
        -fy * y * inv_z,
        -fy * (1.0 + y * y),
        fy * x * y,
        fy * x,
    )
}

/// Normal equations `JᵀWJ`, `JᵀWr` and the robust cost at `pose` over the flagged observations.
fn normal_equations(
    camera: &PinholeCamera,
    pose: &Isometry3<f64>,
    observations: &[PoseObservation],
    active: &[bool],
    kernel: Option<f64>,
) -> (Matrix6<f64>, Vector6<f64>, f64) {
    // Closed-form Jacobian and the upper triangle accumulated by hand, mirrored at the end:
    // with nalgebra's 2×3·3×6 product and gemm_tr (and no relative-cost stop) the bench
    // `optimize_pose/300` took 1.35 ms, with these 0.24 ms.
    let mut upper = [0.0f64; 21];
    let mut gradient = Vector6::zeros();
    let mut cost = 0.0;
    for (o, _) in observations.iter().zip(active).filter(|(_, a)| **a) {
        let p = pose * o.world;
        if p.z < MIN_DEPTH {
            cost += robust(BEHIND_CAMERA_CHI2, kernel).0;
            continue;
        }
        let inv_z = 1.0 / p.z;
        let du = o.pixel.x - (camera.fx * p.x * inv_z + camera.cx);
        let dv = o.pixel.y - (camera.fy * p.y * inv_z + camera.cy);
        let chi2 = (du * du + dv * dv) * o.inv_sigma2;
        let (rho, weight) = robust(chi2, kernel);
        cost += rho;
        let j = projection_pose_jacobian(camera, &p);
        let w = weight * o.inv_sigma2;
        let mut k = 0;
        for r in 0..6 {
            let (ju, jv) = (w * j[(0, r)], w * j[(1, r)]);
            gradient[r] += ju * du + jv * dv;
            for c in r..6 {
                upper[k] += ju * j[(0, c)] + jv * j[(1, c)];
                k += 1;
            }
        }
    }
    let mut hessian = Matrix6::zeros();
    let mut k = 0;
    for r in 0..6 {
        for c in r..6 {
            hessian[(r, c)] = upper[k];
            hessian[(c, r)] = upper[k];
            k += 1;
        }
    }
    (hessian, gradient, cost)
}

/// Up to `iterations` Levenberg-Marquardt iterations on the flagged observations; returns the
/// pose with the lowest cost seen.
pub(crate) fn levenberg_marquardt(
    camera: &PinholeCamera,
    initial: &Isometry3<f64>,
    observations: &[PoseObservation],
    active: &[bool],
    kernel: Option<f64>,
    iterations: usize,
) -> Isometry3<f64> {
    let mut pose = *initial;
    let (mut hessian, mut gradient, mut cost) =
        normal_equations(camera, &pose, observations, active, kernel);
    let max_diagonal = hessian.diagonal().max();
    if !(max_diagonal > 0.0) {
        return pose;
    }
    let mut damping = LM_INITIAL_DAMPING * max_diagonal;
    for _ in 0..iterations {
        let mut converged = true;
        for _ in 0..LM_MAX_DAMPING_TRIES {
            let mut damped = hessian;
            for k in 0..6 {
                damped[(k, k)] += damping;
            }
            let Some(cholesky) = damped.cholesky() else {
                damping *= 10.0;
                continue;
            };
            let step = cholesky.solve(&gradient);
            if step.norm() < LM_STEP_TOLERANCE {
                break;
            }
            let candidate = geometry::se3::left_perturb(&pose, &step);
            let (h, g, c) = normal_equations(camera, &candidate, observations, active, kernel);
            if c < cost {
                // Converged once a step no longer buys a relative 1e-10 of the cost.
                converged = cost - c <= LM_RELATIVE_COST_TOLERANCE * cost;
                (pose, hessian, gradient, cost) = (candidate, h, g, c);
                damping = (damping / 10.0).max(f64::MIN_POSITIVE);
                break;
            }
            damping *= 10.0;
        }
        if converged {
            break;
        }
    }
    pose
}

#[cfg(test)]
mod tests {
    use super::*;
    use geometry::se3::{left_perturb, point_jacobian};
    use nalgebra::{Matrix2x3, Translation3, UnitQuaternion, Vector3};

    #[test]
    fn jacobian_matches_finite_differences() {
        let camera = PinholeCamera::ideal(640, 480, 520.0, 510.0, 320.0, 240.0).unwrap();
        let pose = Isometry3::from_parts(
            Translation3::new(0.1, -0.2, 0.3),
            UnitQuaternion::from_scaled_axis(Vector3::new(0.1, 0.2, -0.1)),
        );
        let world = Point3::new(0.5, 0.3, 3.0);
        let p = pose * world;
        let (_, d_projection): (_, Matrix2x3<f64>) =
            camera.project_undistorted_with_jacobian(&p).unwrap();
        let jacobian = d_projection * point_jacobian(&p.coords);
        let eps = 1e-7;
        for k in 0..6 {
            let mut delta = Vector6::zeros();
            delta[k] = eps;
            let plus = crate::project_ideal(&camera, &(left_perturb(&pose, &delta) * world));
            delta[k] = -eps;
            let minus = crate::project_ideal(&camera, &(left_perturb(&pose, &delta) * world));
            let numeric = (plus.unwrap() - minus.unwrap()) / (2.0 * eps);
            assert!((numeric - jacobian.column(k)).norm() < 1e-4, "{k}");
        }
    }

    #[test]
    fn closed_form_jacobian_is_the_product() {
        let camera = PinholeCamera::ideal(640, 480, 520.0, 510.0, 320.0, 240.0).unwrap();
        let p = Point3::new(0.4, -0.7, 2.5);
        let (_, d_projection) = camera.project_undistorted_with_jacobian(&p).unwrap();
        let product = d_projection * point_jacobian(&p.coords);
        assert!((product - projection_pose_jacobian(&camera, &p)).norm() < 1e-9);
    }

    #[test]
    fn huber_is_continuous_at_delta() {
        let delta = CHI2_2DOF_95.sqrt();
        let (below, _) = robust(delta * delta * (1.0 - 1e-12), Some(delta));
        let (above, w) = robust(delta * delta * (1.0 + 1e-12), Some(delta));
        assert!((below - above).abs() < 1e-9);
        assert!((w - 1.0).abs() < 1e-9);
    }
}
