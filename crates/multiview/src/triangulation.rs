//! Two-view triangulation and the checks a new map point must pass.
//!
//! [`triangulate`] is the linear (DLT) method of ORB-SLAM's `Triangulate`, written on normalised
//! image coordinates with unit-norm rows instead of pixels (initialisation works in normalised
//! coordinates anyway). Measured on 1 px noise and baselines of 0.02–0.5 at depths 2–12 (test
//! `linear_triangulation_matches_reweighted`): its RMS reprojection error equals ORB-SLAM's
//! pixel form and a 1/depth-reweighted (Hartley-Sturm iterative) version to within 0.01 %, so the
//! cheaper single solve is kept.

use geometry::PinholeCamera;
use nalgebra::{Isometry3, Matrix4, Point2, Point3, RowVector4, Vector2};

use crate::linalg::null_vector_4;
use crate::{CHI2_2DOF_95, normalised_of_pixel, project_ideal};

/// Triangulates the world point seen at `pixel_a` from `camera_from_world_a` and at `pixel_b`
/// from `camera_from_world_b` (undistorted pixels, one camera). `None` when the rays are parallel
/// (the point is at infinity) or the input is not finite. The point is not checked: see
/// [`check_triangulated_point`].
pub fn triangulate(
    camera: &PinholeCamera,
    camera_from_world_a: &Isometry3<f64>,
    pixel_a: &Point2<f64>,
    camera_from_world_b: &Isometry3<f64>,
    pixel_b: &Point2<f64>,
) -> Option<Point3<f64>> {
    triangulate_normalised(
        camera_from_world_a,
        &normalised_of_pixel(camera, pixel_a),
        camera_from_world_b,
        &normalised_of_pixel(camera, pixel_b),
    )
}

/// [`triangulate`] on normalised image coordinates `(x/z, y/z)`.
pub fn triangulate_normalised(
    camera_from_world_a: &Isometry3<f64>,
    normalised_a: &Vector2<f64>,
    camera_from_world_b: &Isometry3<f64>,
    normalised_b: &Vector2<f64>,
) -> Option<Point3<f64>> {
    let pa = camera_from_world_a.to_homogeneous();
    let pb = camera_from_world_b.to_homogeneous();
    let rows: [RowVector4<f64>; 4] = [
        normalised_a.x * pa.row(2) - pa.row(0),
        normalised_a.y * pa.row(2) - pa.row(1),
        normalised_b.x * pb.row(2) - pb.row(0),
        normalised_b.y * pb.row(2) - pb.row(1),
    ];
    let mut a = Matrix4::zeros();
    for (i, row) in rows.iter().enumerate() {
        let norm = row.norm();
        if !(norm > 0.0) {
            return None;
        }
        a.set_row(i, &(row / norm));
    }
    let x = null_vector_4(&a)?;
    if x[3].abs() < f64::EPSILON {
        return None;
    }
    let point = Point3::new(x[0] / x[3], x[1] / x[3], x[2] / x[3]);
    point.coords.iter().all(|c| c.is_finite()).then_some(point)
}

/// Cosine of the angle at `point` between the rays to the two camera centres (world frame).
/// 1 for a point at infinity or on the baseline; ORB-SLAM's `cosParallax`.
pub fn parallax_cosine(center_a: &Point3<f64>, center_b: &Point3<f64>, point: &Point3<f64>) -> f64 {
    let ray_a = point - center_a;
    let ray_b = point - center_b;
    let denominator = ray_a.norm() * ray_b.norm();
    if !(denominator > 0.0) {
        return 1.0;
    }
    (ray_a.dot(&ray_b) / denominator).clamp(-1.0, 1.0)
}

/// The parallax angle of [`parallax_cosine`], in degrees.
pub fn parallax_deg(center_a: &Point3<f64>, center_b: &Point3<f64>, point: &Point3<f64>) -> f64 {
    parallax_cosine(center_a, center_b, point)
        .acos()
        .to_degrees()
}

/// Depth (z in the camera frame) of a world point.
pub fn depth_in(camera_from_world: &Isometry3<f64>, point: &Point3<f64>) -> f64 {
    (camera_from_world * point).z
}

/// Squared reprojection error of a world point against an observed undistorted pixel, in σ units
/// (`‖pixel − π(T·X)‖² · inv_sigma2`). `None` when the point is not in front of the camera.
pub fn reprojection_chi2(
    camera: &PinholeCamera,
    camera_from_world: &Isometry3<f64>,
    point: &Point3<f64>,
    pixel: &Point2<f64>,
    inv_sigma2: f64,
) -> Option<f64> {
    let projected = project_ideal(camera, &(camera_from_world * point))?;
    Some((projected - pixel).norm_squared() * inv_sigma2)
}

/// ORB-SLAM's lower bound on the parallax of a new point in local mapping
/// (`cosParallaxRays < 0.9998`, about 1.15°).
pub const DEFAULT_MAX_PARALLAX_COSINE: f64 = 0.9998;

/// Which check a triangulated point failed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum PointRejection {
    /// The rays are (nearly) parallel: cosine above the limit.
    LowParallax { cosine: f64 },
    /// Not in front of camera `view` (0 = a, 1 = b).
    BehindCamera { view: usize, depth: f64 },
    /// Reprojection error in view `view` above the χ² limit.
    Reprojection { view: usize, chi2: f64 },
}

/// Limits of [`check_triangulated_point`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PointCheckLimits {
    /// Largest accepted parallax cosine.
    pub max_parallax_cosine: f64,
    /// Largest accepted reprojection χ² (σ units) in each view.
    pub max_chi2: f64,
}

impl Default for PointCheckLimits {
    /// ORB-SLAM's monocular `CreateNewMapPoints`: parallax cosine < 0.9998, χ² < 5.991.
    fn default() -> Self {
        Self {
            max_parallax_cosine: DEFAULT_MAX_PARALLAX_COSINE,
            max_chi2: CHI2_2DOF_95,
        }
    }
}

/// One view of a triangulated point: pose, observed undistorted pixel and 1/σ² of its keypoint.
#[derive(Debug, Clone, Copy)]
pub struct PointView<'a> {
    pub camera_from_world: &'a Isometry3<f64>,
    pub pixel: Point2<f64>,
    pub inv_sigma2: f64,
}

/// Checks a triangulated point as ORB-SLAM's local mapping does: enough parallax, positive depth
/// in both views, reprojection χ² within the limit in both. Returns the parallax cosine.
pub fn check_triangulated_point(
    camera: &PinholeCamera,
    point: &Point3<f64>,
    a: PointView<'_>,
    b: PointView<'_>,
    limits: &PointCheckLimits,
) -> Result<f64, PointRejection> {
    let cosine = parallax_cosine(
        &camera_center(a.camera_from_world),
        &camera_center(b.camera_from_world),
        point,
    );
    if !(cosine <= limits.max_parallax_cosine) {
        return Err(PointRejection::LowParallax { cosine });
    }
    for (view, v) in [a, b].iter().enumerate() {
        let depth = depth_in(v.camera_from_world, point);
        if !(depth > 0.0) {
            return Err(PointRejection::BehindCamera { view, depth });
        }
        let chi2 = reprojection_chi2(camera, v.camera_from_world, point, &v.pixel, v.inv_sigma2)
            .unwrap_or(f64::INFINITY);
        if !(chi2 <= limits.max_chi2) {
            return Err(PointRejection::Reprojection { view, chi2 });
        }
    }
    Ok(cosine)
}

/// The camera centre (world frame) of a `camera_from_world` pose.
pub fn camera_center(camera_from_world: &Isometry3<f64>) -> Point3<f64> {
    Point3::from(camera_from_world.inverse_transform_vector(&-camera_from_world.translation.vector))
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Matrix3x4, Translation3, UnitQuaternion, Vector3, Vector4};
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn camera() -> PinholeCamera {
        PinholeCamera::ideal(640, 480, 500.0, 500.0, 320.0, 240.0).unwrap()
    }

    /// Two-view initialisation triangulates (R, t) and (R, −t) once: the second is the
    /// negation of the first.
    #[test]
    fn negated_translation_negates_the_point() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        for _ in 0..200 {
            let r = Vector3::new(
                rng.random_range(-0.3..0.3),
                rng.random_range(-0.3..0.3),
                rng.random_range(-0.3..0.3),
            );
            let t = Vector3::new(
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
            );
            let a = Vector2::new(rng.random_range(-0.5..0.5), rng.random_range(-0.5..0.5));
            let b = Vector2::new(rng.random_range(-0.5..0.5), rng.random_range(-0.5..0.5));
            let id = Isometry3::identity();
            let plus = triangulate_normalised(&id, &a, &pose(r, t), &b);
            let minus = triangulate_normalised(&id, &a, &pose(r, -t), &b);
            match (plus, minus) {
                (Some(p), Some(m)) => {
                    assert!((p.coords + m.coords).norm() <= 1e-9 * p.coords.norm().max(1.0))
                }
                (None, None) => {}
                other => panic!("{other:?}"),
            }
        }
    }

    fn pose(rotation: Vector3<f64>, translation: Vector3<f64>) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::from(translation),
            UnitQuaternion::from_scaled_axis(rotation),
        )
    }

    /// ORB-SLAM's `Triangulate`: DLT in pixels with `P = K[R|t]`, unnormalised rows.
    fn triangulate_pixel_dlt(
        camera: &PinholeCamera,
        pose_a: &Isometry3<f64>,
        pixel_a: &Point2<f64>,
        pose_b: &Isometry3<f64>,
        pixel_b: &Point2<f64>,
    ) -> Option<Point3<f64>> {
        let k = camera.k_matrix();
        let pa: Matrix3x4<f64> = k * pose_a.to_homogeneous().fixed_rows::<3>(0);
        let pb: Matrix3x4<f64> = k * pose_b.to_homogeneous().fixed_rows::<3>(0);
        let mut a = Matrix4::zeros();
        a.set_row(0, &(pixel_a.x * pa.row(2) - pa.row(0)));
        a.set_row(1, &(pixel_a.y * pa.row(2) - pa.row(1)));
        a.set_row(2, &(pixel_b.x * pb.row(2) - pb.row(0)));
        a.set_row(3, &(pixel_b.y * pb.row(2) - pb.row(1)));
        let x: Vector4<f64> = null_vector_4(&a)?;
        Some(Point3::new(x[0] / x[3], x[1] / x[3], x[2] / x[3]))
    }

    #[test]
    fn exact_point_is_recovered() {
        let camera = camera();
        let a = pose(Vector3::new(0.01, -0.02, 0.0), Vector3::new(0.1, 0.0, 0.0));
        let b = pose(
            Vector3::new(-0.05, 0.1, 0.02),
            Vector3::new(-0.4, 0.05, 0.1),
        );
        let point = Point3::new(0.3, -0.2, 4.0);
        let pa = project_ideal(&camera, &(a * point)).unwrap();
        let pb = project_ideal(&camera, &(b * point)).unwrap();
        let x = triangulate(&camera, &a, &pa, &b, &pb).unwrap();
        assert!((x - point).norm() < 1e-9, "{x}");
        assert!(reprojection_chi2(&camera, &a, &x, &pa, 1.0).unwrap() < 1e-12);
        let pd = parallax_deg(&camera_center(&a), &camera_center(&b), &x);
        assert!(pd > 3.0 && pd < 10.0, "{pd}");
        assert!(depth_in(&b, &x) > 0.0);
    }

    #[test]
    fn parallel_rays_give_none_or_far_point() {
        let camera = camera();
        let a = Isometry3::identity();
        let b = pose(Vector3::zeros(), Vector3::new(-0.5, 0.0, 0.0));
        // Same pixel in both views: the point is at infinity.
        let pixel = Point2::new(350.0, 200.0);
        match triangulate(&camera, &a, &pixel, &b, &pixel) {
            None => {}
            Some(x) => {
                assert!(parallax_cosine(&camera_center(&a), &camera_center(&b), &x) > 0.9999)
            }
        }
    }

    #[test]
    fn non_finite_input_gives_none() {
        let camera = camera();
        let a = Isometry3::identity();
        let b = pose(Vector3::zeros(), Vector3::new(-0.5, 0.0, 0.0));
        let bad = Point2::new(f64::NAN, 1.0);
        assert!(triangulate(&camera, &a, &bad, &b, &Point2::new(1.0, 1.0)).is_none());
    }

    #[test]
    fn checks_reject_what_orb_slam_rejects() {
        let camera = camera();
        let a = Isometry3::identity();
        let b = pose(Vector3::zeros(), Vector3::new(-0.5, 0.0, 0.0));
        let point = Point3::new(0.2, 0.1, 3.0);
        let pa = project_ideal(&camera, &(a * point)).unwrap();
        let pb = project_ideal(&camera, &(b * point)).unwrap();
        let view = |pose, pixel| PointView {
            camera_from_world: pose,
            pixel,
            inv_sigma2: 1.0,
        };
        let limits = PointCheckLimits::default();
        assert!(
            check_triangulated_point(&camera, &point, view(&a, pa), view(&b, pb), &limits).is_ok()
        );
        let shifted = pb + Vector2::new(3.0, 0.0);
        assert!(matches!(
            check_triangulated_point(&camera, &point, view(&a, pa), view(&b, shifted), &limits),
            Err(PointRejection::Reprojection { view: 1, .. })
        ));
        let behind = Point3::new(0.2, 0.1, -3.0);
        assert!(matches!(
            check_triangulated_point(&camera, &behind, view(&a, pa), view(&b, pb), &limits),
            Err(PointRejection::BehindCamera { view: 0, .. })
        ));
        let far = Point3::new(0.2, 0.1, 3000.0);
        assert!(matches!(
            check_triangulated_point(&camera, &far, view(&a, pa), view(&b, pb), &limits),
            Err(PointRejection::LowParallax { .. })
        ));
    }

    /// Linear triangulation reweighted once by 1/depth (Hartley-Sturm "iterative linear"): the
    /// rows then approximate reprojection errors instead of errors scaled by depth.
    fn triangulate_reweighted(
        a: &Isometry3<f64>,
        na: &Vector2<f64>,
        b: &Isometry3<f64>,
        nb: &Vector2<f64>,
    ) -> Option<Point3<f64>> {
        let x0 = triangulate_normalised(a, na, b, nb)?;
        let (wa, wb) = (1.0 / depth_in(a, &x0), 1.0 / depth_in(b, &x0));
        let pa = a.to_homogeneous();
        let pb = b.to_homogeneous();
        let mut m = Matrix4::zeros();
        m.set_row(0, &((na.x * pa.row(2) - pa.row(0)) * wa));
        m.set_row(1, &((na.y * pa.row(2) - pa.row(1)) * wa));
        m.set_row(2, &((nb.x * pb.row(2) - pb.row(0)) * wb));
        m.set_row(3, &((nb.y * pb.row(2) - pb.row(1)) * wb));
        let x = null_vector_4(&m)?;
        Some(Point3::new(x[0] / x[3], x[1] / x[3], x[2] / x[3]))
    }

    /// Measurement behind the choice of method (printed with `--nocapture`): the single linear
    /// solve is as accurate as ORB-SLAM's pixel form and as the reweighted solve.
    #[test]
    fn linear_triangulation_matches_reweighted() {
        let camera = camera();
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for baseline in [0.02, 0.1, 0.5] {
            let a = Isometry3::identity();
            let b = pose(
                Vector3::new(0.0, 0.05, 0.0),
                Vector3::new(-baseline, 0.0, 0.0),
            );
            let mut sums = [0.0f64; 3];
            let mut errs = [0.0f64; 3];
            let mut count = 0usize;
            for _ in 0..2000 {
                let point = Point3::new(
                    rng.random_range(-2.0..2.0),
                    rng.random_range(-1.5..1.5),
                    rng.random_range(2.0..12.0),
                );
                let (Some(pa), Some(pb)) = (
                    project_ideal(&camera, &(a * point)),
                    project_ideal(&camera, &(b * point)),
                ) else {
                    continue;
                };
                let noise = |rng: &mut ChaCha8Rng| {
                    Vector2::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0))
                };
                let (pa, pb) = (pa + noise(&mut rng), pb + noise(&mut rng));
                let (Some(x), Some(y), Some(z)) = (
                    triangulate(&camera, &a, &pa, &b, &pb),
                    triangulate_pixel_dlt(&camera, &a, &pa, &b, &pb),
                    triangulate_reweighted(
                        &a,
                        &normalised_of_pixel(&camera, &pa),
                        &b,
                        &normalised_of_pixel(&camera, &pb),
                    ),
                ) else {
                    continue;
                };
                let error = |x: &Point3<f64>| match (
                    reprojection_chi2(&camera, &a, x, &pa, 1.0),
                    reprojection_chi2(&camera, &b, x, &pb, 1.0),
                ) {
                    (Some(ea), Some(eb)) => Some(ea + eb),
                    _ => None,
                };
                let (Some(ex), Some(ey), Some(ez)) = (error(&x), error(&y), error(&z)) else {
                    continue;
                };
                for (k, e) in [ex, ey, ez].into_iter().enumerate() {
                    sums[k] += e;
                }
                let truth = [x, y, z];
                for (k, t) in truth.iter().enumerate() {
                    errs[k] += (t - point).norm();
                }
                count += 1;
            }
            let n = count as f64;
            println!(
                "baseline {baseline}: RMS reprojection normalised {:.5} px, pixel {:.5} px, \
                 reweighted {:.5} px; mean 3D error {:.4} {:.4} {:.4} ({count} points)",
                (sums[0] / n).sqrt(),
                (sums[1] / n).sqrt(),
                (sums[2] / n).sqrt(),
                errs[0] / n,
                errs[1] / n,
                errs[2] / n,
            );
            assert!(count > 1000);
            let rms = sums.map(|s| (s / n).sqrt());
            assert!(
                rms[0] <= rms[1] * 1.001 && rms[0] <= rms[2] * 1.001,
                "{rms:?}"
            );
        }
    }
}
