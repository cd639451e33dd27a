//! Camera pose from 2D–3D correspondences: a P3P minimal solver in RANSAC, for relocalisation.
//!
//! [`solve_p3p`] follows the idea of Lambda Twist (Persson & Nordberg, ECCV 2018): the three
//! distance equations `Λᵀ M_ij Λ = a_ij` in the depths `Λ = (λ1, λ2, λ3)` are combined into two
//! homogeneous conics, a degenerate member of their pencil (a real root of a cubic) factors into
//! two planes through the origin, and on each plane the depth direction is a root of a quadratic;
//! the depths are then polished by Gauss-Newton on the original equations and the pose follows
//! from the three camera-frame points by Kabsch. Up to four solutions.
//!
//! [`solve_pnp_ransac`] draws triples with a deterministic seed, scores every P3P solution by its
//! inlier count (χ² of the reprojection against [`CHI2_2DOF_95`] in each keypoint's σ, ORB-SLAM's
//! `PnPsolver` threshold), stops when the adaptive count for the best inlier ratio is reached, and
//! refines the best pose on its inliers by Levenberg-Marquardt, re-classifying until the inlier set
//! stops growing.

use geometry::PinholeCamera;
use nalgebra::{Isometry3, Matrix3, Point2, Point3, Translation3, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use thiserror::Error;

use crate::linalg::symmetric_eigen_3;
use crate::pose::{DEFAULT_ITERATIONS_PER_ROUND, PoseObservation, classify, levenberg_marquardt};
use crate::ransac::{adaptive_iterations, sample_distinct};
use crate::sim3::{is_collinear, umeyama_sim3};
use crate::{CHI2_2DOF_95, normalised_of_pixel};

/// ORB-SLAM's relocalisation RANSAC: 0.99 confidence, at most 300 iterations, at least 10
/// inliers (`SetRansacParameters(0.99, 10, 300, …)`).
pub const DEFAULT_CONFIDENCE: f64 = 0.99;
pub const DEFAULT_MAX_ITERATIONS: usize = 300;
pub const DEFAULT_MIN_INLIERS: usize = 10;
/// Draw at least this many triples even when the first explains everything: a P3P root can be
/// right on its own three points and still not be the best pose.
pub const DEFAULT_MIN_ITERATIONS: usize = 10;
/// A P3P triple plus one point to tell its up-to-four solutions apart.
pub const MIN_CORRESPONDENCES: usize = 4;
/// Refinement rounds (LM on the inliers, then re-classify); the set stops growing in 1–3.
const REFINE_ROUNDS: usize = 4;
/// Gauss-Newton polish of the P3P depths: quadratic convergence, 1e-15 relative after ≤ 3.
const DEPTH_POLISH_ITERATIONS: usize = 5;
/// Two P3P solutions closer than this (rotation angle in rad plus translation over the scale of
/// the triple) are the same solution found twice.
const DUPLICATE_SOLUTION_TOLERANCE: f64 = 1e-9;
/// Triples whose triangle area is below this fraction of the squared longest side are skipped as
/// collinear (the rotation about the line is then free).
const DEGENERATE_TRIANGLE_RATIO: f64 = 1e-6;

/// One 2D–3D correspondence: a world point, its undistorted keypoint, the keypoint's σ².
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PnpCorrespondence {
    pub world: Point3<f64>,
    pub pixel: Point2<f64>,
    pub sigma2: f64,
}

impl PnpCorrespondence {
    pub fn new(world: Point3<f64>, pixel: Point2<f64>, sigma2: f64) -> Self {
        Self {
            world,
            pixel,
            sigma2,
        }
    }
}

/// Settings of [`solve_pnp_ransac`]; the defaults are ORB-SLAM's.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PnpSettings {
    pub confidence: f64,
    pub min_iterations: usize,
    pub max_iterations: usize,
    pub min_inliers: usize,
    /// Inlier threshold on the reprojection χ² (σ units).
    pub chi2_threshold: f64,
    /// Refine the best pose on its inliers.
    pub refine: bool,
    pub seed: u64,
}

impl Default for PnpSettings {
    fn default() -> Self {
        Self {
            confidence: DEFAULT_CONFIDENCE,
            min_iterations: DEFAULT_MIN_ITERATIONS,
            max_iterations: DEFAULT_MAX_ITERATIONS,
            min_inliers: DEFAULT_MIN_INLIERS,
            chi2_threshold: CHI2_2DOF_95,
            refine: true,
            seed: 0,
        }
    }
}

/// The estimated pose and the classification of every correspondence.
#[derive(Debug, Clone, PartialEq)]
pub struct PnpResult {
    pub camera_from_world: Isometry3<f64>,
    pub inliers: Vec<bool>,
    pub n_inliers: usize,
    /// RANSAC iterations (triples drawn).
    pub iterations: usize,
}

/// Why no pose was found.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum PnpError {
    #[error("PnP needs at least {required} correspondences, got {given}")]
    TooFewCorrespondences { given: usize, required: usize },
    #[error("correspondence {index} is invalid: {what}")]
    InvalidCorrespondence { index: usize, what: &'static str },
    #[error("invalid settings: {what}")]
    InvalidSettings { what: &'static str },
    /// All world points on one line: the rotation about it is undetermined.
    #[error("world points are collinear: the pose is not determined")]
    CollinearPoints,
    #[error("best pose has {found} inliers, {required} required")]
    NotEnoughInliers { found: usize, required: usize },
}

/// All poses `camera_from_world` that map the three world points onto the three bearings (unit
/// vectors in the camera frame); at most four. Empty for degenerate input.
pub fn solve_p3p(bearings: &[Vector3<f64>; 3], world: &[Point3<f64>; 3]) -> Vec<Isometry3<f64>> {
    let mut solutions = [Isometry3::identity(); 4];
    let count = p3p(bearings, world, &mut solutions);
    solutions[..count].to_vec()
}

/// Real roots of `c3 x³ + c2 x² + c1 x + c0` (falls back to the quadratic when `c3` vanishes),
/// polished by Newton's method.
fn real_cubic_roots(c3: f64, c2: f64, c1: f64, c0: f64) -> ([f64; 3], usize) {
    let mut roots = [0.0; 3];
    let scale = c3.abs().max(c2.abs()).max(c1.abs()).max(c0.abs());
    if !(scale > 0.0) || !scale.is_finite() {
        return (roots, 0);
    }
    let (c3, c2, c1, c0) = (c3 / scale, c2 / scale, c1 / scale, c0 / scale);
    let mut count = 0;
    if c3.abs() < 1e-12 {
        // Quadratic c2 x² + c1 x + c0.
        if c2.abs() < 1e-12 {
            if c1.abs() > 1e-12 {
                roots[0] = -c0 / c1;
                count = 1;
            }
        } else {
            let discriminant = c1 * c1 - 4.0 * c2 * c0;
            if discriminant >= 0.0 {
                let q = -0.5 * (c1 + c1.signum() * discriminant.sqrt());
                roots[0] = q / c2;
                count = 1;
                if q != 0.0 {
                    roots[1] = c0 / q;
                    count = 2;
                }
            }
        }
    } else {
        let (a, b, c) = (c2 / c3, c1 / c3, c0 / c3);
        let q = (a * a - 3.0 * b) / 9.0;
        let r = (2.0 * a * a * a - 9.0 * a * b + 27.0 * c) / 54.0;
        let q3 = q * q * q;
        if r * r < q3 {
            let theta = (r / q3.sqrt()).clamp(-1.0, 1.0).acos();
            let m = -2.0 * q.sqrt();
            roots = [
                m * (theta / 3.0).cos() - a / 3.0,
                m * ((theta + 2.0 * std::f64::consts::PI) / 3.0).cos() - a / 3.0,
                m * ((theta - 2.0 * std::f64::consts::PI) / 3.0).cos() - a / 3.0,
            ];
            count = 3;
        } else {
            let big_a = -r.signum() * (r.abs() + (r * r - q3).sqrt()).cbrt();
            let big_b = if big_a != 0.0 { q / big_a } else { 0.0 };
            roots[0] = big_a + big_b - a / 3.0;
            count = 1;
        }
    }
    for root in roots.iter_mut().take(count) {
        for _ in 0..2 {
            let value = ((c3 * *root + c2) * *root + c1) * *root + c0;
            let slope = (3.0 * c3 * *root + 2.0 * c2) * *root + c1;
            if slope != 0.0 {
                *root -= value / slope;
            }
        }
    }
    (roots, count)
}

/// `tr(adj(a) · b)` for symmetric 3×3 matrices: the linear coefficient of `det(a + γ b)`.
fn adjugate_trace(a: &Matrix3<f64>, b: &Matrix3<f64>) -> f64 {
    let adj = Matrix3::new(
        a[(1, 1)] * a[(2, 2)] - a[(1, 2)] * a[(2, 1)],
        a[(0, 2)] * a[(2, 1)] - a[(0, 1)] * a[(2, 2)],
        a[(0, 1)] * a[(1, 2)] - a[(0, 2)] * a[(1, 1)],
        a[(1, 2)] * a[(2, 0)] - a[(1, 0)] * a[(2, 2)],
        a[(0, 0)] * a[(2, 2)] - a[(0, 2)] * a[(2, 0)],
        a[(0, 2)] * a[(1, 0)] - a[(0, 0)] * a[(1, 2)],
        a[(1, 0)] * a[(2, 1)] - a[(1, 1)] * a[(2, 0)],
        a[(0, 1)] * a[(2, 0)] - a[(0, 0)] * a[(2, 1)],
        a[(0, 0)] * a[(1, 1)] - a[(0, 1)] * a[(1, 0)],
    );
    (adj * b).trace()
}

/// P3P into `out`; returns the number of solutions.
fn p3p(y: &[Vector3<f64>; 3], x: &[Point3<f64>; 3], out: &mut [Isometry3<f64>; 4]) -> usize {
    let (b12, b13, b23) = (y[0].dot(&y[1]), y[0].dot(&y[2]), y[1].dot(&y[2]));
    let a12 = (x[0] - x[1]).norm_squared();
    let a13 = (x[0] - x[2]).norm_squared();
    let a23 = (x[1] - x[2]).norm_squared();
    if !(a12 > 0.0 && a13 > 0.0 && a23 > 0.0) {
        return 0;
    }
    let m12 = Matrix3::new(1.0, -b12, 0.0, -b12, 1.0, 0.0, 0.0, 0.0, 0.0);
    let m13 = Matrix3::new(1.0, 0.0, -b13, 0.0, 0.0, 0.0, -b13, 0.0, 1.0);
    let m23 = Matrix3::new(0.0, 0.0, 0.0, 0.0, 1.0, -b23, 0.0, -b23, 1.0);
    let equations = [(m12, a12), (m13, a13), (m23, a23)];
    // Λᵀ D Λ = 0 for every solution.
    let d1 = a23 * m12 - a12 * m23;
    let d2 = a23 * m13 - a13 * m23;
    let (roots, n_roots) = real_cubic_roots(
        d2.determinant(),
        adjugate_trace(&d2, &d1),
        adjugate_trace(&d1, &d2),
        d1.determinant(),
    );
    // The degenerate conic of the pencil whose rank-2 structure is cleanest.
    let mut best_conic: Option<(f64, Vector3<f64>, Matrix3<f64>)> = None;
    let mut consider = |conic: Matrix3<f64>| {
        if let Some((values, vectors)) = symmetric_eigen_3(&conic) {
            let largest = values.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            let smallest = values.iter().fold(f64::INFINITY, |m, v| m.min(v.abs()));
            if largest > 0.0 {
                let degeneracy = smallest / largest;
                if best_conic.as_ref().is_none_or(|(d, _, _)| degeneracy < *d) {
                    best_conic = Some((degeneracy, values, vectors));
                }
            }
        }
    };
    for &gamma in &roots[..n_roots] {
        consider(d1 + gamma * d2);
    }
    // γ → ∞ (D2 itself degenerate) is a root the cubic cannot show.
    consider(d2);
    let Some((_, values, vectors)) = best_conic else {
        return 0;
    };
    // Order by |eigenvalue|: e0 spans the null direction, (σa, ea), (σb, eb) the others.
    let mut order = [0usize, 1, 2];
    order.sort_by(|&i, &j| values[i].abs().total_cmp(&values[j].abs()));
    let e0 = vectors.column(order[0]).into_owned();
    let (sigma_a, ea) = (values[order[2]], vectors.column(order[2]).into_owned());
    let (sigma_b, eb) = (values[order[1]], vectors.column(order[1]).into_owned());

    let scale_of_triple = a12.max(a13).max(a23).sqrt();
    let mut count = 0;
    let mut add_direction = |direction: Vector3<f64>, out: &mut [Isometry3<f64>; 4]| {
        if count >= out.len() {
            return;
        }
        let Some(depths) = depths_along(&direction, &equations) else {
            return;
        };
        let Some(pose) = pose_from_depths(y, x, &depths) else {
            return;
        };
        let duplicate = out[..count].iter().any(|other| {
            let (angle, distance) = geometry::se3::pose_distance(other, &pose);
            angle + distance / scale_of_triple < DUPLICATE_SOLUTION_TOLERANCE
        });
        if !duplicate {
            out[count] = pose;
            count += 1;
        }
    };
    if sigma_a * sigma_b < 0.0 {
        let s = (-sigma_b / sigma_a).sqrt();
        for normal in [ea - s * eb, ea + s * eb] {
            let v = normal.cross(&e0);
            let Some(v) = v.try_normalize(f64::EPSILON) else {
                continue;
            };
            // In the plane Λ = α e0 + β v, solve the conic D (the better conditioned of D1, D2).
            let restricted =
                |d: &Matrix3<f64>| (e0.dot(&(d * e0)), e0.dot(&(d * v)), v.dot(&(d * v)));
            let (r1, r2) = (restricted(&d1), restricted(&d2));
            let magnitude = |r: &(f64, f64, f64)| r.0.abs() + r.1.abs() + r.2.abs();
            let (a, b, c) = if magnitude(&r1) > magnitude(&r2) {
                r1
            } else {
                r2
            };
            let discriminant = b * b - a * c;
            if discriminant < 0.0 {
                continue;
            }
            let root = discriminant.sqrt();
            if a.abs() >= c.abs() {
                if a == 0.0 {
                    continue;
                }
                for tau in [(-b + root) / a, (-b - root) / a] {
                    add_direction(tau * e0 + v, out);
                }
            } else {
                for tau in [(-b + root) / c, (-b - root) / c] {
                    add_direction(e0 + tau * v, out);
                }
            }
        }
    } else {
        // The conic's only real points are along its null direction.
        add_direction(e0, out);
    }
    count
}

/// Depths `Λ = k·direction` satisfying the distance equations (sign and scale from the
/// best-conditioned equation), all positive, polished by Gauss-Newton.
fn depths_along(
    direction: &Vector3<f64>,
    equations: &[(Matrix3<f64>, f64); 3],
) -> Option<Vector3<f64>> {
    let (m, a) = equations.iter().max_by(|(m1, a1), (m2, a2)| {
        (direction.dot(&(m1 * direction)) / a1).total_cmp(&(direction.dot(&(m2 * direction)) / a2))
    })?;
    let quadratic = direction.dot(&(m * direction));
    if !(quadratic > 0.0) {
        return None;
    }
    let mut depths = direction * (a / quadratic).sqrt();
    if depths.sum() < 0.0 {
        depths = -depths;
    }
    for _ in 0..DEPTH_POLISH_ITERATIONS {
        let mut jacobian = Matrix3::zeros();
        let mut residual = Vector3::zeros();
        for (row, (m, a)) in equations.iter().enumerate() {
            let m_depths = m * depths;
            residual[row] = depths.dot(&m_depths) - a;
            jacobian.set_row(row, &(2.0 * m_depths).transpose());
        }
        let Some(step) = jacobian.lu().solve(&residual) else {
            break;
        };
        depths -= step;
        if step.norm() <= 1e-15 * depths.norm() {
            break;
        }
    }
    (depths.iter().all(|&d| d > 0.0 && d.is_finite())).then_some(depths)
}

/// The rigid motion taking the world points onto `depth_i · bearing_i`.
fn pose_from_depths(
    y: &[Vector3<f64>; 3],
    x: &[Point3<f64>; 3],
    depths: &Vector3<f64>,
) -> Option<Isometry3<f64>> {
    let in_camera = [
        Point3::from(y[0] * depths[0]),
        Point3::from(y[1] * depths[1]),
        Point3::from(y[2] * depths[2]),
    ];
    let sim = umeyama_sim3(x, &in_camera, false)?;
    Some(Isometry3::from_parts(
        Translation3::from(sim.translation),
        sim.rotation,
    ))
}

fn triangle_is_degenerate(a: &Point3<f64>, b: &Point3<f64>, c: &Point3<f64>) -> bool {
    let (ab, ac, bc) = (b - a, c - a, c - b);
    let longest2 = ab
        .norm_squared()
        .max(ac.norm_squared())
        .max(bc.norm_squared());
    !(ab.cross(&ac).norm() > DEGENERATE_TRIANGLE_RATIO * longest2)
}

/// Inlier count and truncated χ² cost of a pose (no allocation).
fn score(
    camera: &PinholeCamera,
    pose: &Isometry3<f64>,
    observations: &[PoseObservation],
    threshold: f64,
) -> (usize, f64) {
    let mut count = 0;
    let mut cost = 0.0;
    for o in observations {
        let p = pose * o.world;
        let chi2 = if p.z > 0.0 {
            let inv_z = 1.0 / p.z;
            let du = o.pixel.x - (camera.fx * p.x * inv_z + camera.cx);
            let dv = o.pixel.y - (camera.fy * p.y * inv_z + camera.cy);
            (du * du + dv * dv) * o.inv_sigma2
        } else {
            f64::INFINITY
        };
        if chi2 <= threshold {
            count += 1;
            cost += chi2;
        } else {
            cost += threshold;
        }
    }
    (count, cost)
}

fn validate(correspondences: &[PnpCorrespondence], settings: &PnpSettings) -> Result<(), PnpError> {
    if correspondences.len() < MIN_CORRESPONDENCES {
        return Err(PnpError::TooFewCorrespondences {
            given: correspondences.len(),
            required: MIN_CORRESPONDENCES,
        });
    }
    if !(settings.confidence > 0.0 && settings.confidence < 1.0) {
        return Err(PnpError::InvalidSettings {
            what: "confidence must be in (0, 1)",
        });
    }
    if settings.max_iterations == 0 {
        return Err(PnpError::InvalidSettings {
            what: "max_iterations must be > 0",
        });
    }
    for (index, c) in correspondences.iter().enumerate() {
        if !c.world.coords.iter().all(|v| v.is_finite()) {
            return Err(PnpError::InvalidCorrespondence {
                index,
                what: "world point is not finite",
            });
        }
        if !(c.pixel.x.is_finite() && c.pixel.y.is_finite()) {
            return Err(PnpError::InvalidCorrespondence {
                index,
                what: "pixel is not finite",
            });
        }
        if !(c.sigma2.is_finite() && c.sigma2 > 0.0) {
            return Err(PnpError::InvalidCorrespondence {
                index,
                what: "sigma^2 must be finite and > 0",
            });
        }
    }
    Ok(())
}

/// Camera pose from 2D–3D correspondences with outliers; see the module doc.
pub fn solve_pnp_ransac(
    camera: &PinholeCamera,
    correspondences: &[PnpCorrespondence],
    settings: &PnpSettings,
) -> Result<PnpResult, PnpError> {
    validate(correspondences, settings)?;
    let world: Vec<Point3<f64>> = correspondences.iter().map(|c| c.world).collect();
    if is_collinear(&world) {
        return Err(PnpError::CollinearPoints);
    }
    let n = correspondences.len();
    let bearings: Vec<Vector3<f64>> = correspondences
        .iter()
        .map(|c| {
            let m = normalised_of_pixel(camera, &c.pixel);
            Vector3::new(m.x, m.y, 1.0).normalize()
        })
        .collect();
    let observations: Vec<PoseObservation> = correspondences
        .iter()
        .map(|c| PoseObservation::new(c.world, c.pixel, 1.0 / c.sigma2))
        .collect();
    let threshold = settings.chi2_threshold;
    let mut rng = ChaCha8Rng::seed_from_u64(settings.seed);
    let mut solutions = [Isometry3::identity(); 4];
    let mut best: Option<(Isometry3<f64>, usize, f64)> = None;
    let mut iterations = 0;
    while iterations < settings.max_iterations {
        let found = best.as_ref().map_or(0, |b| b.1);
        let needed = adaptive_iterations(
            found as f64 / n as f64,
            3,
            settings.confidence,
            settings.min_iterations,
            settings.max_iterations,
        );
        if iterations >= needed {
            break;
        }
        iterations += 1;
        let [i, j, k] = sample_distinct::<3>(&mut rng, n);
        if triangle_is_degenerate(&world[i], &world[j], &world[k]) {
            continue;
        }
        let count = p3p(
            &[bearings[i], bearings[j], bearings[k]],
            &[world[i], world[j], world[k]],
            &mut solutions,
        );
        for pose in &solutions[..count] {
            let (inliers, cost) = score(camera, pose, &observations, threshold);
            let better = best
                .as_ref()
                .is_none_or(|b| inliers > b.1 || (inliers == b.1 && cost < b.2));
            if better {
                best = Some((*pose, inliers, cost));
            }
        }
    }
    let Some((mut pose, _, _)) = best else {
        return Err(PnpError::NotEnoughInliers {
            found: 0,
            required: settings.min_inliers,
        });
    };
    let mut inliers = vec![false; n];
    let mut chi2 = vec![0.0; n];
    let mut n_inliers = classify(
        camera,
        &pose,
        &observations,
        threshold,
        &mut inliers,
        &mut chi2,
    );
    if settings.refine {
        let mut candidate_inliers = inliers.clone();
        for _ in 0..REFINE_ROUNDS {
            if n_inliers < crate::pose::MIN_OBSERVATIONS {
                break;
            }
            let candidate = levenberg_marquardt(
                camera,
                &pose,
                &observations,
                &inliers,
                None,
                DEFAULT_ITERATIONS_PER_ROUND,
            );
            let count = classify(
                camera,
                &candidate,
                &observations,
                threshold,
                &mut candidate_inliers,
                &mut chi2,
            );
            if count < n_inliers {
                break;
            }
            let grew = count > n_inliers || candidate_inliers != inliers;
            pose = candidate;
            n_inliers = count;
            std::mem::swap(&mut inliers, &mut candidate_inliers);
            if !grew {
                break;
            }
        }
    }
    if n_inliers < settings.min_inliers {
        return Err(PnpError::NotEnoughInliers {
            found: n_inliers,
            required: settings.min_inliers,
        });
    }
    Ok(PnpResult {
        camera_from_world: pose,
        inliers,
        n_inliers,
        iterations,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::UnitQuaternion;

    #[test]
    fn cubic_roots_are_roots() {
        // (x − 1)(x + 2)(x − 3) = x³ − 2x² − 5x + 6.
        let (roots, n) = real_cubic_roots(1.0, -2.0, -5.0, 6.0);
        assert_eq!(n, 3);
        let mut r = roots;
        r.sort_by(f64::total_cmp);
        assert!(
            (r[0] + 2.0).abs() < 1e-12 && (r[1] - 1.0).abs() < 1e-12 && (r[2] - 3.0).abs() < 1e-12
        );
        // x³ + x + 1 has one real root.
        let (roots, n) = real_cubic_roots(1.0, 0.0, 1.0, 1.0);
        assert_eq!(n, 1);
        assert!((roots[0].powi(3) + roots[0] + 1.0).abs() < 1e-12);
        // Degenerate to a quadratic: 2x² − 8 = 0.
        let (roots, n) = real_cubic_roots(0.0, 2.0, 0.0, -8.0);
        assert_eq!(n, 2);
        assert!((roots[0].abs() - 2.0).abs() < 1e-12 && (roots[1].abs() - 2.0).abs() < 1e-12);
    }

    #[test]
    fn adjugate_trace_is_the_linear_coefficient() {
        let a = Matrix3::new(2.0, 0.5, -1.0, 0.5, 3.0, 0.2, -1.0, 0.2, 1.0);
        let b = Matrix3::new(1.0, -0.3, 0.4, -0.3, -2.0, 0.7, 0.4, 0.7, 0.5);
        let h: f64 = 1e-6;
        let numeric = ((a + b * h).determinant() - (a - b * h).determinant()) / (2.0 * h);
        assert!((numeric - adjugate_trace(&a, &b)).abs() < 1e-6);
    }

    #[test]
    fn p3p_contains_the_true_pose() {
        let mut checked = 0;
        for case in 0..200 {
            let f = f64::from(case);
            let truth = Isometry3::from_parts(
                Translation3::new(
                    (f * 0.37).sin(),
                    (f * 0.91).cos() * 0.5,
                    (f * 0.13).sin() * 2.0,
                ),
                UnitQuaternion::from_scaled_axis(Vector3::new(
                    (f * 0.7).sin() * 0.8,
                    (f * 1.3).cos() * 0.8,
                    (f * 0.29).sin() * 0.8,
                )),
            );
            let world_from_camera = truth.inverse();
            let in_camera = [
                Point3::new(
                    (f * 1.7).sin(),
                    (f * 2.3).cos() * 0.7,
                    3.0 + (f * 0.5).sin(),
                ),
                Point3::new(
                    (f * 0.3).cos() * 1.5,
                    (f * 1.1).sin(),
                    5.0 + (f * 0.8).cos(),
                ),
                Point3::new(-(f * 0.9).sin(), -(f * 0.6).cos(), 4.0 + (f * 1.9).sin()),
            ];
            let world = in_camera.map(|p| world_from_camera * p);
            let bearings = in_camera.map(|p| p.coords.normalize());
            let solutions = solve_p3p(&bearings, &world);
            assert!(!solutions.is_empty() && solutions.len() <= 4, "case {case}");
            let best = solutions
                .iter()
                .map(|s| {
                    let (angle, distance) = geometry::se3::pose_distance(s, &truth);
                    angle + distance
                })
                .fold(f64::INFINITY, f64::min);
            assert!(best < 1e-8, "case {case}: {best}");
            // Every solution reproduces the bearings.
            for s in &solutions {
                for (w, b) in world.iter().zip(&bearings) {
                    assert!(
                        ((s * w).coords.normalize() - b).norm() < 1e-8,
                        "case {case}"
                    );
                }
            }
            checked += 1;
        }
        assert_eq!(checked, 200);
    }

    #[test]
    fn p3p_on_degenerate_input_returns_nothing_or_valid_poses() {
        let b = [Vector3::z(), Vector3::z(), Vector3::z()];
        let w = [
            Point3::origin(),
            Point3::origin(),
            Point3::new(1.0, 0.0, 0.0),
        ];
        assert!(solve_p3p(&b, &w).is_empty());
        let nan = [Vector3::new(f64::NAN, 0.0, 1.0), Vector3::z(), Vector3::x()];
        let w = [
            Point3::origin(),
            Point3::new(0.0, 1.0, 0.0),
            Point3::new(1.0, 0.0, 0.0),
        ];
        assert!(solve_p3p(&nan, &w).is_empty());
    }
}
