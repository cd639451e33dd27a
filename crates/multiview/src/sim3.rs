//! Similarity between two keyframes from matched 3D points, for loop verification.
//!
//! [`solve_sim3_ransac`] is ORB-SLAM's `Sim3Solver`: Horn's closed-form absolute orientation with
//! scale ([`horn_sim3`], Horn 1987, unit quaternions) on random triples, inliers by reprojection
//! in *both* keyframes (χ² against [`CHI2_2DOF_99`] in each keyframe's σ), an adaptive iteration
//! count, and a final refit on all inliers. [`umeyama_sim3`] is the SVD form of the same least
//! squares problem (Umeyama 1991), also used for trajectory alignment.

use geometry::{PinholeCamera, Sim3};
use nalgebra::{Matrix3, Matrix4, Point2, Point3, Quaternion, UnitQuaternion, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use thiserror::Error;

use crate::linalg::{largest_eigenvector_4, svd3_sorted};
use crate::ransac::{adaptive_iterations, sample_distinct};
use crate::{CHI2_2DOF_99, project_ideal};

/// ORB-SLAM's loop-closing `Sim3Solver` parameters: 0.99 confidence, 20 inliers, 300 iterations.
pub const DEFAULT_CONFIDENCE: f64 = 0.99;
pub const DEFAULT_MIN_INLIERS: usize = 20;
pub const DEFAULT_MAX_ITERATIONS: usize = 300;
/// A triple whose triangle area is below this fraction of its squared longest side is treated
/// as collinear (the rotation about that line is then undetermined). 1e-6 ≈ a 0.1 mrad angle.
const COLLINEAR_AREA_RATIO: f64 = 1e-6;
/// Horn's closed form needs at least three non-collinear points.
pub const MIN_MATCHES: usize = 3;

/// A 3D–3D match between keyframes a and b: each map point in its keyframe's camera frame
/// (`camera_a_from_world · X_a`), its undistorted keypoint in that keyframe, and the keypoint's σ².
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sim3Match {
    pub point_a: Point3<f64>,
    pub point_b: Point3<f64>,
    pub pixel_a: Point2<f64>,
    pub pixel_b: Point2<f64>,
    pub sigma2_a: f64,
    pub sigma2_b: f64,
}

/// Settings of [`solve_sim3_ransac`]; the defaults are ORB-SLAM's.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sim3Settings {
    pub confidence: f64,
    pub min_inliers: usize,
    pub max_iterations: usize,
    /// Inlier threshold on χ² (σ units) in each keyframe.
    pub chi2_threshold: f64,
    /// Scale fixed to 1 (stereo / RGB-D maps); monocular maps estimate it.
    pub fix_scale: bool,
    pub seed: u64,
}

impl Default for Sim3Settings {
    fn default() -> Self {
        Self {
            confidence: DEFAULT_CONFIDENCE,
            min_inliers: DEFAULT_MIN_INLIERS,
            max_iterations: DEFAULT_MAX_ITERATIONS,
            chi2_threshold: CHI2_2DOF_99,
            fix_scale: false,
            seed: 0,
        }
    }
}

/// An accepted similarity.
#[derive(Debug, Clone, PartialEq)]
pub struct Sim3Result {
    /// Maps points in camera b's frame to camera a's: `p_a = s·R·p_b + t`.
    pub camera_a_from_camera_b: Sim3,
    pub inliers: Vec<bool>,
    pub n_inliers: usize,
    /// RANSAC iterations run.
    pub iterations: usize,
}

/// Why no similarity was found.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum Sim3Error {
    #[error("Sim3 needs at least {required} matches, got {given}")]
    TooFewMatches { given: usize, required: usize },
    #[error("match {index} is invalid: {what}")]
    InvalidMatch { index: usize, what: &'static str },
    #[error("invalid settings: {what}")]
    InvalidSettings { what: &'static str },
    #[error("best similarity has {found} inliers, {required} required")]
    NotEnoughInliers { found: usize, required: usize },
}

/// Centroids and centred coordinates of two point sets of equal length.
fn centred(points: &[Point3<f64>]) -> (Vector3<f64>, impl Iterator<Item = Vector3<f64>> + '_) {
    let centroid = points.iter().map(|p| p.coords).sum::<Vector3<f64>>() / points.len() as f64;
    (centroid, points.iter().map(move |p| p.coords - centroid))
}

/// Least-squares similarity `target ≈ s·R·source + t` by Horn's unit-quaternion method: the
/// rotation is the eigenvector of the largest eigenvalue of Horn's symmetric 4×4 matrix `N`, the
/// scale the least-squares ratio `Σ t'·R s' / Σ |s'|²` (ORB-SLAM's choice; `fix_scale` gives 1).
/// `None` for fewer than 3 points, mismatched lengths, or (nearly) collinear sources.
pub fn horn_sim3(source: &[Point3<f64>], target: &[Point3<f64>], fix_scale: bool) -> Option<Sim3> {
    if source.len() < MIN_MATCHES || source.len() != target.len() || is_collinear(source) {
        return None;
    }
    let (source_centroid, source_centred) = centred(source);
    let (target_centroid, target_centred) = centred(target);
    let mut m = Matrix3::zeros();
    let mut source_spread = 0.0;
    for (s, t) in source_centred.zip(target_centred) {
        m += s * t.transpose();
        source_spread += s.norm_squared();
    }
    let (sxx, sxy, sxz) = (m[(0, 0)], m[(0, 1)], m[(0, 2)]);
    let (syx, syy, syz) = (m[(1, 0)], m[(1, 1)], m[(1, 2)]);
    let (szx, szy, szz) = (m[(2, 0)], m[(2, 1)], m[(2, 2)]);
    let n = Matrix4::new(
        sxx + syy + szz,
        syz - szy,
        szx - sxz,
        sxy - syx,
        syz - szy,
        sxx - syy - szz,
        sxy + syx,
        szx + sxz,
        szx - sxz,
        sxy + syx,
        -sxx + syy - szz,
        syz + szy,
        sxy - syx,
        szx + sxz,
        syz + szy,
        -sxx - syy + szz,
    );
    let q = largest_eigenvector_4(&n)?;
    let rotation = UnitQuaternion::try_new(Quaternion::new(q[0], q[1], q[2], q[3]), 1e-12)?;
    let scale = if fix_scale {
        1.0
    } else {
        let (_, source_centred) = centred(source);
        let (_, target_centred) = centred(target);
        let numerator: f64 = source_centred
            .zip(target_centred)
            .map(|(s, t)| t.dot(&(rotation * s)))
            .sum();
        numerator / source_spread
    };
    if !(scale > 0.0 && scale.is_finite()) {
        return None;
    }
    let translation = target_centroid - scale * (rotation * source_centroid);
    Some(Sim3::new(rotation, translation, scale))
}

/// Least-squares similarity `target ≈ s·R·source + t` by Umeyama's SVD method (with the
/// reflection correction); `with_scale = false` gives the rigid (Kabsch) solution. `None` for
/// fewer than 3 points, mismatched lengths, or a degenerate (collinear) configuration.
pub fn umeyama_sim3(
    source: &[Point3<f64>],
    target: &[Point3<f64>],
    with_scale: bool,
) -> Option<Sim3> {
    if source.len() < MIN_MATCHES || source.len() != target.len() {
        return None;
    }
    let n = source.len() as f64;
    let (source_centroid, source_centred) = centred(source);
    let (target_centroid, target_centred) = centred(target);
    let mut covariance = Matrix3::zeros();
    let mut source_variance = 0.0;
    for (s, t) in source_centred.zip(target_centred) {
        covariance += t * s.transpose();
        source_variance += s.norm_squared();
    }
    covariance /= n;
    source_variance /= n;
    let (u, d, v) = svd3_sorted(&covariance)?;
    if !(d[1] > COLLINEAR_AREA_RATIO * d[0]) || !(source_variance > 0.0) {
        return None;
    }
    let mut signs = Vector3::new(1.0, 1.0, 1.0);
    if u.determinant() * v.determinant() < 0.0 {
        signs[2] = -1.0;
    }
    let rotation_matrix = u * Matrix3::from_diagonal(&signs) * v.transpose();
    let scale = if with_scale {
        d.dot(&signs) / source_variance
    } else {
        1.0
    };
    let rotation = UnitQuaternion::from_matrix(&rotation_matrix);
    let translation = target_centroid - scale * (rotation * source_centroid);
    Some(Sim3::new(rotation, translation, scale))
}

/// True when the points are (nearly) on one line.
pub(crate) fn is_collinear(points: &[Point3<f64>]) -> bool {
    let (_, centred_points) = centred(points);
    let mut scatter = Matrix3::zeros();
    for p in centred_points {
        scatter += p * p.transpose();
    }
    match svd3_sorted(&scatter) {
        // Singular values of the scatter are squared spreads: compare spreads, not squares.
        Some((_, s, _)) => {
            !(s[1].sqrt() > COLLINEAR_AREA_RATIO.sqrt() * s[0].sqrt()) || s[0] == 0.0
        }
        None => true,
    }
}

/// True when the triangle is (nearly) degenerate.
fn triangle_is_degenerate(a: &Point3<f64>, b: &Point3<f64>, c: &Point3<f64>) -> bool {
    let (ab, ac, bc) = (b - a, c - a, c - b);
    let longest2 = ab
        .norm_squared()
        .max(ac.norm_squared())
        .max(bc.norm_squared());
    !(ab.cross(&ac).norm() > COLLINEAR_AREA_RATIO * longest2)
}

/// Finds the similarity between keyframes a and b that makes most matches reproject in both
/// keyframes (ORB-SLAM's `Sim3Solver`); see the module doc. `camera_a` and `camera_b` may be the
/// same camera.
pub fn solve_sim3_ransac(
    camera_a: &PinholeCamera,
    camera_b: &PinholeCamera,
    matches: &[Sim3Match],
    settings: &Sim3Settings,
) -> Result<Sim3Result, Sim3Error> {
    validate(matches, settings)?;
    let n = matches.len();
    let points_a: Vec<Point3<f64>> = matches.iter().map(|m| m.point_a).collect();
    let points_b: Vec<Point3<f64>> = matches.iter().map(|m| m.point_b).collect();
    let mut rng = ChaCha8Rng::seed_from_u64(settings.seed);
    let mut best: Option<(Sim3, usize)> = None;
    let mut best_inliers = vec![false; n];
    let mut current = vec![false; n];
    let mut iterations = 0;
    while iterations < settings.max_iterations {
        let found = best.as_ref().map_or(0, |(_, count)| *count);
        let needed = adaptive_iterations(
            found as f64 / n as f64,
            MIN_MATCHES,
            settings.confidence,
            1,
            settings.max_iterations,
        );
        if iterations >= needed {
            break;
        }
        iterations += 1;
        let [i, j, k] = sample_distinct::<3>(&mut rng, n);
        if triangle_is_degenerate(&points_b[i], &points_b[j], &points_b[k])
            || triangle_is_degenerate(&points_a[i], &points_a[j], &points_a[k])
        {
            continue;
        }
        let Some(a_from_b) = horn_sim3(
            &[points_b[i], points_b[j], points_b[k]],
            &[points_a[i], points_a[j], points_a[k]],
            settings.fix_scale,
        ) else {
            continue;
        };
        let count = classify(
            camera_a,
            camera_b,
            matches,
            &a_from_b,
            settings,
            &mut current,
        );
        if count > found {
            best = Some((a_from_b, count));
            std::mem::swap(&mut best_inliers, &mut current);
        }
    }
    let Some((mut a_from_b, mut count)) = best else {
        return Err(Sim3Error::NotEnoughInliers {
            found: 0,
            required: settings.min_inliers,
        });
    };
    // Refit on all inliers while that keeps at least as many.
    for _ in 0..MAX_REFITS {
        let (source, target): (Vec<Point3<f64>>, Vec<Point3<f64>>) = (0..n)
            .filter(|&i| best_inliers[i])
            .map(|i| (points_b[i], points_a[i]))
            .unzip();
        let Some(refit) = horn_sim3(&source, &target, settings.fix_scale) else {
            break;
        };
        let refit_count = classify(camera_a, camera_b, matches, &refit, settings, &mut current);
        if refit_count < count {
            break;
        }
        let grew = refit_count > count;
        (a_from_b, count) = (refit, refit_count);
        std::mem::swap(&mut best_inliers, &mut current);
        if !grew {
            break;
        }
    }
    if count < settings.min_inliers {
        return Err(Sim3Error::NotEnoughInliers {
            found: count,
            required: settings.min_inliers,
        });
    }
    Ok(Sim3Result {
        camera_a_from_camera_b: a_from_b,
        inliers: best_inliers,
        n_inliers: count,
        iterations,
    })
}

/// Refits on the inliers at most this many times (the inlier set stops growing after 1–2).
const MAX_REFITS: usize = 3;

fn validate(matches: &[Sim3Match], settings: &Sim3Settings) -> Result<(), Sim3Error> {
    if matches.len() < MIN_MATCHES {
        return Err(Sim3Error::TooFewMatches {
            given: matches.len(),
            required: MIN_MATCHES,
        });
    }
    if !(settings.confidence > 0.0 && settings.confidence < 1.0) {
        return Err(Sim3Error::InvalidSettings {
            what: "confidence must be in (0, 1)",
        });
    }
    for (index, m) in matches.iter().enumerate() {
        let coordinates = [
            m.point_a.x,
            m.point_a.y,
            m.point_a.z,
            m.point_b.x,
            m.point_b.y,
            m.point_b.z,
            m.pixel_a.x,
            m.pixel_a.y,
            m.pixel_b.x,
            m.pixel_b.y,
        ];
        if !coordinates.iter().all(|c| c.is_finite()) {
            return Err(Sim3Error::InvalidMatch {
                index,
                what: "coordinate is not finite",
            });
        }
        if !(m.sigma2_a.is_finite()
            && m.sigma2_a > 0.0
            && m.sigma2_b.is_finite()
            && m.sigma2_b > 0.0)
        {
            return Err(Sim3Error::InvalidMatch {
                index,
                what: "sigma^2 must be finite and > 0",
            });
        }
    }
    Ok(())
}

/// Flags the matches that reproject within the threshold in both keyframes; returns the count.
fn classify(
    camera_a: &PinholeCamera,
    camera_b: &PinholeCamera,
    matches: &[Sim3Match],
    a_from_b: &Sim3,
    settings: &Sim3Settings,
    inliers: &mut [bool],
) -> usize {
    let b_from_a = a_from_b.inverse();
    let mut count = 0;
    for (m, inlier) in matches.iter().zip(inliers.iter_mut()) {
        let in_a = a_from_b.transform_point(&m.point_b);
        let in_b = b_from_a.transform_point(&m.point_a);
        let within = |camera: &PinholeCamera, p: &Point3<f64>, pixel: &Point2<f64>, sigma2: f64| {
            project_ideal(camera, p).is_some_and(|projected| {
                (projected - pixel).norm_squared() / sigma2 <= settings.chi2_threshold
            })
        };
        *inlier = within(camera_a, &in_a, &m.pixel_a, m.sigma2_a)
            && within(camera_b, &in_b, &m.pixel_b, m.sigma2_b);
        count += usize::from(*inlier);
    }
    count
}

#[cfg(test)]
mod tests {
    use super::*;

    fn transform() -> Sim3 {
        Sim3::new(
            UnitQuaternion::from_scaled_axis(Vector3::new(0.3, -0.5, 0.2)),
            Vector3::new(1.0, -2.0, 0.5),
            1.7,
        )
    }

    fn cloud() -> Vec<Point3<f64>> {
        (0..20)
            .map(|i| {
                let f = f64::from(i);
                Point3::new(
                    (f * 0.7).sin() * 3.0,
                    (f * 1.3).cos() * 2.0,
                    4.0 + (f * 0.4).sin(),
                )
            })
            .collect()
    }

    #[test]
    fn horn_and_umeyama_recover_an_exact_similarity() {
        let truth = transform();
        let source = cloud();
        let target: Vec<Point3<f64>> = source.iter().map(|p| truth.transform_point(p)).collect();
        for estimate in [
            horn_sim3(&source, &target, false).unwrap(),
            umeyama_sim3(&source, &target, true).unwrap(),
        ] {
            assert!(estimate.rotation.angle_to(&truth.rotation) < 1e-10);
            assert!((estimate.translation - truth.translation).norm() < 1e-9);
            assert!((estimate.scale - truth.scale).abs() < 1e-10);
        }
        // Three points suffice.
        let minimal = horn_sim3(&source[..3], &target[..3], false).unwrap();
        assert!((minimal.scale - truth.scale).abs() < 1e-9);
    }

    #[test]
    fn fixed_scale_gives_the_rigid_part() {
        let mut truth = transform();
        truth.scale = 1.0;
        let source = cloud();
        let target: Vec<Point3<f64>> = source.iter().map(|p| truth.transform_point(p)).collect();
        let horn = horn_sim3(&source, &target, true).unwrap();
        let kabsch = umeyama_sim3(&source, &target, false).unwrap();
        assert_eq!(horn.scale, 1.0);
        assert!(horn.rotation.angle_to(&kabsch.rotation) < 1e-10);
    }

    #[test]
    fn collinear_points_are_refused() {
        let line: Vec<Point3<f64>> = (0..5)
            .map(|i| Point3::new(f64::from(i), 2.0 * f64::from(i), 1.0))
            .collect();
        assert!(horn_sim3(&line, &line, false).is_none());
        assert!(umeyama_sim3(&line, &line, true).is_none());
        assert!(horn_sim3(&line[..2], &line[..2], false).is_none());
    }
}
