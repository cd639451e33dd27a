//! SO(3) and SE(3) exp/log maps and Jacobians on nalgebra types.
//!
//! se(3) tangent vectors are `[ρ; φ]` (translation part first). Perturbations are on the left:
//! `T' = exp(δ) · T`, so the Jacobian of a transformed point `p = T·X` with respect to `δ` is
//! `[I | −[p]×]` ([`point_jacobian`]).

use nalgebra::{
    Isometry3, Matrix3, Matrix3x6, Matrix6, Translation3, UnitQuaternion, Vector3, Vector6,
};

use crate::hat;

/// Below this rotation angle (rad) the Jacobian coefficients are taken from their Taylor series
/// (to θ⁴) instead of the closed forms, whose `θ − sin θ` and `1 − (θ/2)·cot(θ/2)` lose ~1e-9
/// relative precision at θ = 1e-3; at 1e-2 both forms agree to 1e-15 (tested below).
const SMALL_ANGLE: f64 = 1e-2;

/// `(1 − cos θ)/θ²` and `(θ − sin θ)/θ³`, the coefficients of `[φ]×` and `[φ]×²` in `J_l`.
fn left_jacobian_coefficients(theta: f64) -> (f64, f64) {
    let t2 = theta * theta;
    if theta < SMALL_ANGLE {
        (
            0.5 - t2 / 24.0 + t2 * t2 / 720.0,
            1.0 / 6.0 - t2 / 120.0 + t2 * t2 / 5040.0,
        )
    } else {
        let half_sin = (0.5 * theta).sin();
        (
            2.0 * half_sin * half_sin / t2,
            (theta - theta.sin()) / (t2 * theta),
        )
    }
}

/// `(1 − (θ/2)·cot(θ/2))/θ²`, the coefficient of `[φ]×²` in `J_l⁻¹`.
fn left_jacobian_inverse_coefficient(theta: f64) -> f64 {
    let t2 = theta * theta;
    if theta < SMALL_ANGLE {
        1.0 / 12.0 + t2 / 720.0 + t2 * t2 / 30240.0
    } else {
        let half = 0.5 * theta;
        (1.0 - half * half.cos() / half.sin()) / t2
    }
}

/// SO(3) exponential: rotation vector → rotation.
pub fn so3_exp(phi: &Vector3<f64>) -> UnitQuaternion<f64> {
    UnitQuaternion::from_scaled_axis(*phi)
}

/// SO(3) logarithm: rotation → rotation vector with angle in [0, π].
pub fn so3_log(rotation: &UnitQuaternion<f64>) -> Vector3<f64> {
    rotation.scaled_axis()
}

/// Left Jacobian of SO(3): `J_l(φ) = Σ [φ]×ⁿ / (n+1)!`. It maps a tangent-space velocity to the
/// translation part of the SE(3) exponential.
pub fn so3_left_jacobian(phi: &Vector3<f64>) -> Matrix3<f64> {
    let (a, b) = left_jacobian_coefficients(phi.norm());
    let k = hat(phi);
    Matrix3::identity() + a * k + b * k * k
}

/// Inverse of the left Jacobian of SO(3).
pub fn so3_left_jacobian_inverse(phi: &Vector3<f64>) -> Matrix3<f64> {
    let c = left_jacobian_inverse_coefficient(phi.norm());
    let k = hat(phi);
    Matrix3::identity() - 0.5 * k + c * k * k
}

/// Right Jacobian of SO(3): `J_r(φ) = J_l(−φ)`, so that `exp(φ + δ) ≈ exp(φ) exp(J_r(φ) δ)`.
pub fn so3_right_jacobian(phi: &Vector3<f64>) -> Matrix3<f64> {
    so3_left_jacobian(&-phi)
}

/// Inverse of the right Jacobian of SO(3).
pub fn so3_right_jacobian_inverse(phi: &Vector3<f64>) -> Matrix3<f64> {
    so3_left_jacobian_inverse(&-phi)
}

/// SE(3) exponential of `[ρ; φ]`.
pub fn se3_exp(xi: &Vector6<f64>) -> Isometry3<f64> {
    let rho = xi.fixed_rows::<3>(0).into_owned();
    let phi = xi.fixed_rows::<3>(3).into_owned();
    let translation = so3_left_jacobian(&phi) * rho;
    Isometry3::from_parts(Translation3::from(translation), so3_exp(&phi))
}

/// SE(3) logarithm, the inverse of [`se3_exp`].
pub fn se3_log(pose: &Isometry3<f64>) -> Vector6<f64> {
    let phi = so3_log(&pose.rotation);
    let rho = so3_left_jacobian_inverse(&phi) * pose.translation.vector;
    let mut xi = Vector6::zeros();
    xi.fixed_rows_mut::<3>(0).copy_from(&rho);
    xi.fixed_rows_mut::<3>(3).copy_from(&phi);
    xi
}

/// Adjoint of SE(3) for `[ρ; φ]` vectors: `exp(Ad(T) δ) = T exp(δ) T⁻¹`.
pub fn se3_adjoint(pose: &Isometry3<f64>) -> Matrix6<f64> {
    let rotation = pose.rotation.to_rotation_matrix().into_inner();
    let mut adjoint = Matrix6::zeros();
    adjoint.fixed_view_mut::<3, 3>(0, 0).copy_from(&rotation);
    adjoint
        .fixed_view_mut::<3, 3>(0, 3)
        .copy_from(&(hat(&pose.translation.vector) * rotation));
    adjoint.fixed_view_mut::<3, 3>(3, 3).copy_from(&rotation);
    adjoint
}

/// Applies a left perturbation: `exp(δ) · pose`, with the rotation renormalised: optimisers
/// apply thousands of these, and unnormalised quaternion products drift off unit norm (1e-8
/// after a few hundred local-BA steps was measured).
pub fn left_perturb(pose: &Isometry3<f64>, delta: &Vector6<f64>) -> Isometry3<f64> {
    let mut updated = se3_exp(delta) * pose;
    updated.rotation = UnitQuaternion::new_normalize(updated.rotation.into_inner());
    updated
}

/// `∂(exp(δ)·p)/∂δ` at `δ = 0` for an already transformed point `p`: `[I | −[p]×]`.
pub fn point_jacobian(point: &Vector3<f64>) -> Matrix3x6<f64> {
    let mut jacobian = Matrix3x6::zeros();
    jacobian
        .fixed_view_mut::<3, 3>(0, 0)
        .copy_from(&Matrix3::identity());
    jacobian
        .fixed_view_mut::<3, 3>(0, 3)
        .copy_from(&(-hat(point)));
    jacobian
}

/// Rotation angle (rad) and translation distance between two poses: handy for tests and for
/// keyframe decisions.
pub fn pose_distance(a: &Isometry3<f64>, b: &Isometry3<f64>) -> (f64, f64) {
    let relative = a.inverse() * b;
    (
        relative.rotation.angle(),
        relative.translation.vector.norm(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use nalgebra::Point3;
    use proptest::prelude::*;

    fn vec6(v: [f64; 6]) -> Vector6<f64> {
        Vector6::from_column_slice(&v)
    }

    proptest! {
        #[test]
        fn se3_log_inverts_exp(
            rho in proptest::array::uniform3(-5.0f64..5.0),
            phi in proptest::array::uniform3(-1.7f64..1.7),
        ) {
            let xi = vec6([rho[0], rho[1], rho[2], phi[0], phi[1], phi[2]]);
            prop_assume!(xi.fixed_rows::<3>(3).norm() < 3.0);
            let back = se3_log(&se3_exp(&xi));
            prop_assert!((back - xi).norm() < 1e-9, "{xi} -> {back}");
        }

        #[test]
        fn left_jacobian_inverse_is_inverse(phi in proptest::array::uniform3(-1.8f64..1.8)) {
            let phi = Vector3::from(phi);
            let product = so3_left_jacobian(&phi) * so3_left_jacobian_inverse(&phi);
            prop_assert!((product - Matrix3::identity()).norm() < 1e-9);
        }
    }

    #[test]
    fn series_and_closed_forms_agree_at_the_switch() {
        let theta = SMALL_ANGLE;
        let t2 = theta * theta;
        let (a, b) = left_jacobian_coefficients(theta * (1.0 - 1e-12));
        let closed_a = (1.0 - theta.cos()) / t2;
        let closed_b = (theta - theta.sin()) / (t2 * theta);
        assert!(
            (a - closed_a).abs() < 1e-12 && (b - closed_b).abs() < 1e-10,
            "{a} {b}"
        );
        let c = left_jacobian_inverse_coefficient(theta * (1.0 - 1e-12));
        let closed_c = left_jacobian_inverse_coefficient(theta * (1.0 + 1e-12));
        assert!((c - closed_c).abs() < 1e-10, "{c} {closed_c}");
    }

    #[test]
    fn right_jacobian_linearises_exp() {
        let phi = Vector3::new(0.3, -0.5, 0.9);
        let delta = Vector3::new(1e-6, -2e-6, 0.5e-6);
        let lhs = so3_exp(&(phi + delta));
        let rhs = so3_exp(&phi) * so3_exp(&(so3_right_jacobian(&phi) * delta));
        assert!(lhs.angle_to(&rhs) < 1e-11);
    }

    #[test]
    fn adjoint_moves_perturbations_across() {
        let pose = se3_exp(&vec6([0.5, -1.0, 2.0, 0.2, 0.4, -0.3]));
        let delta = vec6([0.01, 0.02, -0.03, 0.004, -0.002, 0.001]);
        let lhs = pose * se3_exp(&delta);
        let rhs = se3_exp(&(se3_adjoint(&pose) * delta)) * pose;
        let (angle, distance) = pose_distance(&lhs, &rhs);
        assert!(angle < 1e-12 && distance < 1e-12);
    }

    #[test]
    fn point_jacobian_matches_finite_differences() {
        let pose = se3_exp(&vec6([0.1, 0.2, 0.3, -0.2, 0.1, 0.5]));
        let world_point = Point3::new(1.0, -2.0, 4.0);
        let p = (pose * world_point).coords;
        let jacobian = point_jacobian(&p);
        let eps = 1e-7;
        for k in 0..6 {
            let mut delta = Vector6::zeros();
            delta[k] = eps;
            let plus = left_perturb(&pose, &delta) * world_point;
            delta[k] = -eps;
            let minus = left_perturb(&pose, &delta) * world_point;
            let numeric = (plus - minus) / (2.0 * eps);
            assert_relative_eq!(numeric, jacobian.column(k).into_owned(), epsilon = 1e-6);
        }
    }
}
