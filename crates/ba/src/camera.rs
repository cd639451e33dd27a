//! Camera blocks: the parameter blocks the solver optimises besides the points.
//!
//! A camera block knows how to project a world point to a predicted measurement, with the
//! Jacobians with respect to its own `D`-dimensional tangent space and to the point, and how to
//! apply a tangent-space update. The solver is generic over the block type and monomorphised for
//! it, so the inner loops see fixed-size nalgebra matrices and no dynamic dispatch.

use geometry::PinholeCamera;
use geometry::se3::{left_perturb, point_jacobian, so3_left_jacobian};
use nalgebra::{
    Isometry3, Matrix2, Matrix2x3, Matrix3, Rotation3, SMatrix, SVector, Translation3,
    UnitQuaternion, Vector2, Vector3,
};

/// What a projection yields: the predicted measurement and the depth of the point along the
/// camera's viewing direction (≤ 0 means behind the camera).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Projection {
    pub predicted: Vector2<f64>,
    pub depth: f64,
}

/// A projection with its Jacobians: `camera` is `∂predicted/∂δ` for the block's tangent update
/// `δ` (2×D), `point` is `∂predicted/∂X` for the world point (2×3).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Linearisation<const D: usize> {
    pub projection: Projection,
    pub camera: SMatrix<f64, 2, D>,
    pub point: Matrix2x3<f64>,
}

/// A camera parameter block with a `D`-dimensional tangent space.
///
/// `prepare` is called once per camera per evaluation (rotation matrices, trigonometry) and its
/// result is shared by all the observations of that camera.
pub trait CameraBlock<const D: usize>: Clone + Send + Sync {
    /// Per-evaluation precomputed data (rotation matrix, intrinsics).
    type Prepared: Send + Sync;

    fn prepare(&self) -> Self::Prepared;

    /// Predicted measurement of a world point.
    fn project(prepared: &Self::Prepared, point: &Vector3<f64>) -> Projection;

    /// Predicted measurement and its Jacobians.
    fn linearise(prepared: &Self::Prepared, point: &Vector3<f64>) -> Linearisation<D>;

    /// The block after the tangent-space update `delta`.
    fn retract(&self, delta: &SVector<f64, D>) -> Self;

    /// Squared norm of the block's parameter vector, for the parameter tolerance
    /// (`‖δx‖ ≤ tol · (‖x‖ + tol)`, as Ceres does).
    fn parameter_norm_squared(&self) -> f64;

    /// True when every parameter is finite.
    fn is_finite(&self) -> bool;
}

/// An SE(3) camera pose with fixed pinhole intrinsics, observing undistorted pixel coordinates
/// (`u = fx·x/z + cx`, `v = fy·y/z + cy`; the distortion of `intrinsics` is ignored because
/// keypoints are undistorted before they reach the map, as in ORB-SLAM).
///
/// Tangent: `[ρ; φ]`, updated on the left: `camera_from_world ← exp(δ) · camera_from_world`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseCamera {
    pub camera_from_world: Isometry3<f64>,
    pub intrinsics: PinholeCamera,
}

impl PoseCamera {
    pub fn new(camera_from_world: Isometry3<f64>, intrinsics: PinholeCamera) -> Self {
        Self {
            camera_from_world,
            intrinsics,
        }
    }
}

/// [`PoseCamera`] data shared by all observations of one evaluation.
#[derive(Debug, Clone, Copy)]
pub struct PreparedPose {
    rotation: Matrix3<f64>,
    translation: Vector3<f64>,
    fx: f64,
    fy: f64,
    cx: f64,
    cy: f64,
}

impl CameraBlock<6> for PoseCamera {
    type Prepared = PreparedPose;

    fn prepare(&self) -> PreparedPose {
        PreparedPose {
            rotation: self
                .camera_from_world
                .rotation
                .to_rotation_matrix()
                .into_inner(),
            translation: self.camera_from_world.translation.vector,
            fx: self.intrinsics.fx,
            fy: self.intrinsics.fy,
            cx: self.intrinsics.cx,
            cy: self.intrinsics.cy,
        }
    }

    #[inline]
    fn project(p: &PreparedPose, point: &Vector3<f64>) -> Projection {
        let c = p.rotation * point + p.translation;
        let inv_z = 1.0 / c.z;
        Projection {
            predicted: Vector2::new(p.fx * c.x * inv_z + p.cx, p.fy * c.y * inv_z + p.cy),
            depth: c.z,
        }
    }

    #[inline]
    fn linearise(p: &PreparedPose, point: &Vector3<f64>) -> Linearisation<6> {
        let c = p.rotation * point + p.translation;
        let inv_z = 1.0 / c.z;
        let (x, y) = (c.x * inv_z, c.y * inv_z);
        let d_pixel_d_camera_point = Matrix2x3::new(
            p.fx * inv_z,
            0.0,
            -p.fx * x * inv_z,
            0.0,
            p.fy * inv_z,
            -p.fy * y * inv_z,
        );
        Linearisation {
            projection: Projection {
                predicted: Vector2::new(p.fx * x + p.cx, p.fy * y + p.cy),
                depth: c.z,
            },
            camera: d_pixel_d_camera_point * point_jacobian(&c),
            point: d_pixel_d_camera_point * p.rotation,
        }
    }

    fn retract(&self, delta: &SVector<f64, 6>) -> Self {
        Self {
            camera_from_world: left_perturb(&self.camera_from_world, delta),
            intrinsics: self.intrinsics,
        }
    }

    fn parameter_norm_squared(&self) -> f64 {
        self.camera_from_world.translation.vector.norm_squared()
            + self.camera_from_world.rotation.scaled_axis().norm_squared()
    }

    fn is_finite(&self) -> bool {
        let t = &self.camera_from_world.translation.vector;
        let q = &self.camera_from_world.rotation.coords;
        t.iter().chain(q.iter()).all(|v| v.is_finite())
            && [
                self.intrinsics.fx,
                self.intrinsics.fy,
                self.intrinsics.cx,
                self.intrinsics.cy,
            ]
            .iter()
            .all(|v| v.is_finite())
    }
}

/// The "Bundle Adjustment in the Large" camera (Agarwal et al., the BAL page): 9 parameters
/// `[w (angle-axis, 3); t (3); f; k1; k2]`, updated additively (as Ceres's BAL example does).
///
/// `P = R(w)·X + t`, `p = −P/P.z`, `r(p) = 1 + k1‖p‖² + k2‖p‖⁴`, predicted pixel `= f·r(p)·p`.
/// The camera looks down −z, so the depth is `−P.z`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BalCamera {
    pub parameters: SVector<f64, 9>,
}

impl BalCamera {
    pub fn new(parameters: SVector<f64, 9>) -> Self {
        Self { parameters }
    }

    pub fn angle_axis(&self) -> Vector3<f64> {
        self.parameters.fixed_rows::<3>(0).into_owned()
    }

    pub fn translation(&self) -> Vector3<f64> {
        self.parameters.fixed_rows::<3>(3).into_owned()
    }

    pub fn focal(&self) -> f64 {
        self.parameters[6]
    }

    pub fn radial(&self) -> (f64, f64) {
        (self.parameters[7], self.parameters[8])
    }

    /// The camera as an SE(3) `camera_from_world` (for visualisation and alignment).
    pub fn camera_from_world(&self) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::from(self.translation()),
            UnitQuaternion::from_scaled_axis(self.angle_axis()),
        )
    }
}

/// [`BalCamera`] data shared by all observations of one evaluation.
#[derive(Debug, Clone, Copy)]
pub struct PreparedBal {
    rotation: Matrix3<f64>,
    /// `∂(R(w)·X)/∂w = −[R X]× · J_l(w)`; `J_l(w)` is stored here.
    left_jacobian: Matrix3<f64>,
    translation: Vector3<f64>,
    focal: f64,
    k1: f64,
    k2: f64,
}

impl CameraBlock<9> for BalCamera {
    type Prepared = PreparedBal;

    fn prepare(&self) -> PreparedBal {
        let w = self.angle_axis();
        let (k1, k2) = self.radial();
        PreparedBal {
            rotation: Rotation3::new(w).into_inner(),
            left_jacobian: so3_left_jacobian(&w),
            translation: self.translation(),
            focal: self.focal(),
            k1,
            k2,
        }
    }

    #[inline]
    fn project(p: &PreparedBal, point: &Vector3<f64>) -> Projection {
        let c = p.rotation * point + p.translation;
        let inv_z = -1.0 / c.z;
        let n = Vector2::new(c.x * inv_z, c.y * inv_z);
        let r2 = n.norm_squared();
        let distortion = 1.0 + r2 * (p.k1 + p.k2 * r2);
        Projection {
            predicted: n * (p.focal * distortion),
            depth: -c.z,
        }
    }

    #[inline]
    fn linearise(p: &PreparedBal, point: &Vector3<f64>) -> Linearisation<9> {
        let rotated = p.rotation * point;
        let c = rotated + p.translation;
        let inv_z = -1.0 / c.z;
        let n = Vector2::new(c.x * inv_z, c.y * inv_z);
        let r2 = n.norm_squared();
        let distortion = 1.0 + r2 * (p.k1 + p.k2 * r2);
        let predicted = n * (p.focal * distortion);
        // ∂n/∂c for n = −(x/z, y/z); note inv_z = −1/z.
        let d_n_d_c = Matrix2x3::new(inv_z, 0.0, n.x * inv_z, 0.0, inv_z, n.y * inv_z);
        // ∂pixel/∂n = f·(r·I + n·(∂r/∂n)ᵀ), ∂r/∂n = (2k1 + 4k2‖n‖²)·n.
        let d_r_coefficient = 2.0 * p.k1 + 4.0 * p.k2 * r2;
        let d_pixel_d_n =
            p.focal * (Matrix2::identity() * distortion + n * n.transpose() * d_r_coefficient);
        let d_pixel_d_c = d_pixel_d_n * d_n_d_c;
        let d_c_d_w = -geometry::hat(&rotated) * p.left_jacobian;
        let mut camera = SMatrix::<f64, 2, 9>::zeros();
        camera
            .fixed_view_mut::<2, 3>(0, 0)
            .copy_from(&(d_pixel_d_c * d_c_d_w));
        camera.fixed_view_mut::<2, 3>(0, 3).copy_from(&d_pixel_d_c);
        camera
            .fixed_view_mut::<2, 1>(0, 6)
            .copy_from(&(n * distortion));
        camera
            .fixed_view_mut::<2, 1>(0, 7)
            .copy_from(&(n * (p.focal * r2)));
        camera
            .fixed_view_mut::<2, 1>(0, 8)
            .copy_from(&(n * (p.focal * r2 * r2)));
        Linearisation {
            projection: Projection {
                predicted,
                depth: -c.z,
            },
            camera,
            point: d_pixel_d_c * p.rotation,
        }
    }

    fn retract(&self, delta: &SVector<f64, 9>) -> Self {
        Self {
            parameters: self.parameters + delta,
        }
    }

    fn parameter_norm_squared(&self) -> f64 {
        self.parameters.norm_squared()
    }

    fn is_finite(&self) -> bool {
        self.parameters.iter().all(|v| v.is_finite())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use geometry::se3::se3_exp;
    use nalgebra::Vector6;

    /// Central differences with step `h` of the prediction w.r.t. the camera tangent and the
    /// point, compared with the analytic Jacobians.
    fn check_jacobians<C: CameraBlock<D>, const D: usize>(camera: &C, point: &Vector3<f64>) {
        let h = 1e-6;
        let analytic = C::linearise(&camera.prepare(), point);
        let plain = C::project(&camera.prepare(), point);
        assert!((analytic.projection.predicted - plain.predicted).norm() < 1e-12);
        let scale = analytic.camera.abs().max().max(analytic.point.abs().max());
        for k in 0..D {
            let mut delta = SVector::<f64, D>::zeros();
            delta[k] = h;
            let plus = C::project(&camera.retract(&delta).prepare(), point).predicted;
            delta[k] = -h;
            let minus = C::project(&camera.retract(&delta).prepare(), point).predicted;
            let numeric = (plus - minus) / (2.0 * h);
            let error = (numeric - analytic.camera.column(k)).norm();
            assert!(
                error < 1e-6 * scale.max(1.0),
                "camera column {k}: numeric {numeric} analytic {} (error {error})",
                analytic.camera.column(k)
            );
        }
        let prepared = camera.prepare();
        for k in 0..3 {
            let mut offset = Vector3::zeros();
            offset[k] = h;
            let plus = C::project(&prepared, &(point + offset)).predicted;
            let minus = C::project(&prepared, &(point - offset)).predicted;
            let numeric = (plus - minus) / (2.0 * h);
            let error = (numeric - analytic.point.column(k)).norm();
            assert!(
                error < 1e-6 * scale.max(1.0),
                "point column {k}: numeric {numeric} analytic {} (error {error})",
                analytic.point.column(k)
            );
        }
    }

    fn pinhole() -> PinholeCamera {
        PinholeCamera::ideal(640, 480, 458.0, 457.0, 320.5, 241.0).unwrap()
    }

    #[test]
    fn pose_camera_jacobians_match_finite_differences() {
        let poses = [
            Vector6::new(0.1, -0.2, 0.3, 0.05, -0.1, 0.2),
            Vector6::new(-1.0, 0.5, 2.0, 1.2, 0.4, -0.9),
            Vector6::zeros(),
        ];
        for xi in poses {
            let camera = PoseCamera::new(se3_exp(&xi), pinhole());
            let world_from_camera = camera.camera_from_world.inverse();
            for local in [
                Vector3::new(0.3, -0.2, 3.0),
                Vector3::new(-1.5, 1.0, 6.0),
                Vector3::new(0.0, 0.0, 0.8),
            ] {
                let world = (world_from_camera * nalgebra::Point3::from(local)).coords;
                check_jacobians(&camera, &world);
            }
        }
    }

    #[test]
    fn bal_camera_jacobians_match_finite_differences() {
        let cameras = [
            [0.01, -0.02, 0.03, 0.1, -0.2, -0.5, 500.0, -0.2, 0.05],
            [1.1, 0.5, -0.7, 2.0, 1.0, -3.0, 800.0, 0.1, -0.02],
            // Zero rotation: the small-angle branch of the left Jacobian.
            [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 400.0, 0.0, 0.0],
            [1e-5, 2e-5, -1e-5, 0.3, 0.2, 0.1, 600.0, -0.3, 0.1],
        ];
        for parameters in cameras {
            let camera = BalCamera::new(SVector::from_row_slice(&parameters));
            let camera_to_world = camera.camera_from_world().inverse();
            for local in [
                Vector3::new(0.3, -0.2, -3.0),
                Vector3::new(-1.5, 1.0, -6.0),
                Vector3::new(0.1, 0.2, -1.0),
            ] {
                let world = (camera_to_world * nalgebra::Point3::from(local)).coords;
                let projection = BalCamera::project(&camera.prepare(), &world);
                assert!(projection.depth > 0.0, "{projection:?}");
                check_jacobians(&camera, &world);
            }
        }
    }

    #[test]
    fn bal_projection_follows_the_bal_definition() {
        // Identity rotation, no translation: P = X, p = −X.xy/X.z.
        let camera = BalCamera::new(SVector::from_row_slice(&[
            0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 100.0, 0.1, 0.01,
        ]));
        let projection = BalCamera::project(&camera.prepare(), &Vector3::new(1.0, 2.0, -4.0));
        let p = Vector2::new(0.25, 0.5);
        let r2 = p.norm_squared();
        let expected: Vector2<f64> = p * (100.0 * (1.0 + 0.1 * r2 + 0.01 * r2 * r2));
        assert!((projection.predicted - expected).norm() < 1e-12);
        assert_eq!(projection.depth, 4.0);
    }
}
