//! Monocular map initialisation from two views (ORB-SLAM's `Initializer` /
//! `TwoViewReconstruction`, Mur-Artal et al. 2015 §IV).
//!
//! 1. A homography (normalised 4-point DLT) and a fundamental matrix (normalised 8-point) are
//!    searched by RANSAC over the *same* random 8-point sets (the homography uses the first 4),
//!    in parallel (each continuing with sets of its own while an adaptive count asks for more),
//!    each scored with ORB-SLAM's symmetric transfer score
//!    `S = Σ (ρ(χ²_a) + ρ(χ²_b))`, `ρ(χ²) = T_H − χ²` below the model's threshold, 0 above. Each
//!    new best hypothesis is refitted on its inliers while that raises its score (LO-RANSAC; not
//!    in ORB-SLAM, needed at 40 % outliers, see `ransac_model`).
//! 2. The homography is chosen when `S_H / (S_H + S_F) >` [`HOMOGRAPHY_SCORE_RATIO`].
//! 3. The motion is recovered — F → E → 4 (R, t); H → Faugeras' 8 (R, t, n) — and each candidate
//!    is tested by triangulating the inliers (cheirality, reprojection, parallax).
//! 4. The best candidate is accepted only with enough good points, enough parallax and a clear
//!    winner; otherwise an [`InitError`] says why, and tracking retries with a later frame.
//!
//! The scale is that of `‖t‖ = 1`; [`TwoViewReconstruction::scaled_to_median_depth`] applies
//! ORB-SLAM's median-depth normalisation.

use geometry::PinholeCamera;
use nalgebra::{
    Isometry3, Matrix3, Point2, Point3, Rotation3, Translation3, UnitQuaternion, Vector2, Vector3,
};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use thiserror::Error;

use crate::linalg::{Matrix9, Vector9, smallest_eigenvector_9, svd3_sorted};
use crate::ransac::{adaptive_iterations, sample_distinct};
use crate::triangulation::triangulate_normalised;
use crate::{CHI2_1DOF_95, CHI2_2DOF_95, normalised_of_pixel, sigma2_of_octave};

/// ORB-SLAM3's model-selection threshold on `S_H / (S_H + S_F)` (ORB-SLAM2 used 0.40; the paper
/// says 0.45).
pub const HOMOGRAPHY_SCORE_RATIO: f64 = 0.45;
/// ORB-SLAM's RANSAC iteration count for initialisation (`mMaxIterations = 200`).
pub const DEFAULT_RANSAC_ITERATIONS: usize = 200;
/// Upper bound of the adaptive extension. ORB-SLAM stops at 200, which with 40 % outliers
/// (0.6⁸ = 1.7 % clean 8-point sets) leaves a 3 % chance of no clean set at all; the extension
/// reaches 99 % confidence up to ~45 % outliers at this bound.
pub const DEFAULT_MAX_RANSAC_ITERATIONS: usize = 2000;
/// Probability of at least one clean sample the adaptive count aims for.
pub const DEFAULT_RANSAC_CONFIDENCE: f64 = 0.99;
/// Minimal sample sizes: 4-point DLT homography, 8-point fundamental matrix.
const HOMOGRAPHY_SAMPLE_SIZE: usize = 4;
const FUNDAMENTAL_SAMPLE_SIZE: usize = 8;
/// ORB-SLAM's acceptance: at least 50 triangulated points…
pub const DEFAULT_MIN_TRIANGULATED: usize = 50;
/// …that are at least 90 % of the chosen model's inliers…
pub const DEFAULT_MIN_TRIANGULATED_FRACTION: f64 = 0.9;
/// …with a parallax of at least 1° (see [`PARALLAX_RANK`]).
pub const DEFAULT_MIN_PARALLAX_DEG: f64 = 1.0;
/// ORB-SLAM's ORB pyramid scale factor, to turn octaves into σ.
pub const DEFAULT_SCALE_FACTOR: f64 = 1.2;
/// The reported parallax is that of the point ranked 50th by parallax (0-based, largest first),
/// ORB-SLAM's robust statistic: "at least 51 points see this much parallax".
pub const PARALLAX_RANK: usize = 50;
/// Points with a parallax cosine above this (≈ 0.36°) carry no depth information: they count as
/// consistent with a motion even behind a camera, but are not returned as map points (ORB-SLAM's
/// `CheckRT`, 0.99998).
pub const MIN_PARALLAX_COSINE_FOR_DEPTH: f64 = 0.99998;
/// `CheckRT`'s reprojection limit for a triangulated point: 4σ² (a 2σ error).
const CHECK_RT_MAX_SQUARED_ERROR_SIGMAS: f64 = 4.0;
/// F-candidates within 70 % of the best's good-point count make the motion ambiguous (ORB-SLAM).
const FUNDAMENTAL_SIMILAR_FRACTION: f64 = 0.7;
/// An H-candidate with more than 75 % of the best's good points makes it ambiguous (ORB-SLAM).
const HOMOGRAPHY_SECOND_BEST_FRACTION: f64 = 0.75;
/// Faugeras' decomposition needs distinct singular values; ORB-SLAM's ratio limit 1.00001.
const HOMOGRAPHY_SINGULAR_VALUE_RATIO_MIN: f64 = 1.00001;
/// The fewest matches the 8-point algorithm needs.
pub const MIN_MATCHES: usize = 8;
/// Local optimisation: refit on the inliers at most this many times per new best…
/// …and fit this many random subsets of its inliers, of this size (Chum et al. 2003 use 10
/// subsets of ~2× the minimal size).
const LO_SUBSETS: usize = 10;
const LO_SUBSET_SIZE: usize = 16;
const MAX_REFITS: usize = 3;

/// One match between view a and view b: undistorted pixels and the keypoints' pyramid levels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TwoViewMatch {
    pub pixel_a: Point2<f64>,
    pub pixel_b: Point2<f64>,
    pub octave_a: u8,
    pub octave_b: u8,
}

impl TwoViewMatch {
    pub fn new(pixel_a: Point2<f64>, pixel_b: Point2<f64>, octave_a: u8, octave_b: u8) -> Self {
        Self {
            pixel_a,
            pixel_b,
            octave_a,
            octave_b,
        }
    }
}

/// Which two-view model explained the matches.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TwoViewModel {
    Homography,
    Fundamental,
}

/// Settings of [`initialize`]; the defaults are ORB-SLAM's.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InitSettings {
    /// Sample sets shared by both models (ORB-SLAM's 200).
    pub ransac_iterations: usize,
    /// Each model continues with sets of its own while the adaptive count for
    /// `ransac_confidence` asks for more, up to this total.
    pub max_ransac_iterations: usize,
    pub ransac_confidence: f64,
    /// Seed of the RANSAC sample sets.
    pub seed: u64,
    /// Pyramid scale factor (σ = scale_factor^octave px).
    pub scale_factor: f64,
    /// Choose H when `S_H / (S_H + S_F)` exceeds this.
    pub homography_score_ratio: f64,
    pub min_parallax_deg: f64,
    pub min_triangulated: usize,
    pub min_triangulated_fraction: f64,
    /// Search H and F concurrently (rayon with the `rayon` feature, else a scoped thread).
    pub parallel: bool,
    /// Refine the accepted motion by two-view bundle adjustment of its good points.
    pub refine: bool,
}

impl Default for InitSettings {
    fn default() -> Self {
        Self {
            ransac_iterations: DEFAULT_RANSAC_ITERATIONS,
            max_ransac_iterations: DEFAULT_MAX_RANSAC_ITERATIONS,
            ransac_confidence: DEFAULT_RANSAC_CONFIDENCE,
            seed: 0,
            scale_factor: DEFAULT_SCALE_FACTOR,
            homography_score_ratio: HOMOGRAPHY_SCORE_RATIO,
            min_parallax_deg: DEFAULT_MIN_PARALLAX_DEG,
            min_triangulated: DEFAULT_MIN_TRIANGULATED,
            min_triangulated_fraction: DEFAULT_MIN_TRIANGULATED_FRACTION,
            parallel: true,
            refine: true,
        }
    }
}

/// An accepted two-view reconstruction. View a is the world frame.
#[derive(Debug, Clone, PartialEq)]
pub struct TwoViewReconstruction {
    /// Motion from view a to view b; `‖t‖ = 1` until rescaled.
    pub camera_b_from_a: Isometry3<f64>,
    /// Per match: the triangulated point in frame a, if it passed every check.
    pub points: Vec<Option<Point3<f64>>>,
    /// Per match: inlier of the chosen model.
    pub inliers: Vec<bool>,
    /// Number of `Some` in `points`.
    pub n_triangulated: usize,
    /// Parallax of the [`PARALLAX_RANK`]-th point, degrees.
    pub parallax_deg: f64,
    pub model: TwoViewModel,
    /// `S_H / (S_H + S_F)`.
    pub score_ratio: f64,
}

impl TwoViewReconstruction {
    /// Median depth (z in frame a) of the triangulated points.
    pub fn median_depth(&self) -> Option<f64> {
        let mut depths: Vec<f64> = self.points.iter().flatten().map(|p| p.z).collect();
        if depths.is_empty() {
            return None;
        }
        let middle = depths.len() / 2;
        let (_, median, _) = depths.select_nth_unstable_by(middle, f64::total_cmp);
        Some(*median)
    }

    /// The reconstruction scaled so that the median depth is `target_depth` (ORB-SLAM uses 1).
    /// `None` without points or with a non-positive median depth (a bad initialisation).
    pub fn scaled_to_median_depth(&self, target_depth: f64) -> Option<Self> {
        let median = self.median_depth()?;
        if !(median > 0.0 && target_depth > 0.0 && target_depth.is_finite()) {
            return None;
        }
        let factor = target_depth / median;
        let mut scaled = self.clone();
        scaled.camera_b_from_a.translation.vector *= factor;
        for point in scaled.points.iter_mut().flatten() {
            point.coords *= factor;
        }
        Some(scaled)
    }
}

/// Why two views did not give a map. Every variant is "try again with a later frame".
#[derive(Debug, Clone, PartialEq, Error)]
pub enum InitError {
    #[error("initialisation needs at least {required} matches, got {given}")]
    TooFewMatches { given: usize, required: usize },
    #[error("match {index} is invalid: {what}")]
    InvalidMatch { index: usize, what: &'static str },
    #[error("invalid settings: {what}")]
    InvalidSettings { what: &'static str },
    /// Neither model found any support.
    #[error("neither homography nor fundamental matrix has inliers")]
    NoModel,
    /// The chosen homography has (nearly) equal singular values: pure rotation or a plane at
    /// infinity, no baseline to triangulate from.
    #[error("homography is degenerate (singular values {singular_values:?}): no translation")]
    DegenerateHomography { singular_values: [f64; 3] },
    #[error(
        "{model:?}: best motion triangulates {triangulated} points, needs {required} (of {inliers} inliers)"
    )]
    NotEnoughTriangulated {
        model: TwoViewModel,
        triangulated: usize,
        required: usize,
        inliers: usize,
    },
    #[error("{model:?}: parallax {parallax_deg:.3}° below {required_deg}°")]
    LowParallax {
        model: TwoViewModel,
        parallax_deg: f64,
        required_deg: f64,
    },
    /// Neither model gave an acceptable motion; `preferred` is the one the score ratio chose.
    #[error("homography: {homography}; fundamental: {fundamental}")]
    BothRefused {
        preferred: TwoViewModel,
        homography: Box<InitError>,
        fundamental: Box<InitError>,
    },
    /// Several motions explain the matches about equally well.
    #[error("{model:?}: ambiguous motion, best {best} points with depth, runner-up {second}")]
    Ambiguous {
        model: TwoViewModel,
        best: usize,
        second: usize,
    },
}

/// Per-match data prepared once.
struct Prepared {
    /// Undistorted pixels.
    pixel_a: Vec<Vector2<f64>>,
    pixel_b: Vec<Vector2<f64>>,
    /// Hartley-normalised pixels (for the DLT systems).
    hartley_a: Vec<Vector2<f64>>,
    hartley_b: Vec<Vector2<f64>>,
    normalisation_a: Matrix3<f64>,
    normalisation_b: Matrix3<f64>,
    /// Normalised image coordinates (for triangulation).
    normalised_a: Vec<Vector2<f64>>,
    normalised_b: Vec<Vector2<f64>>,
    inv_sigma2_a: Vec<f64>,
    inv_sigma2_b: Vec<f64>,
    /// `1 / (σ_a² + σ_b²)`: a transfer or epipolar error carries the noise of both keypoints.
    inv_sigma2_pair: Vec<f64>,
    sigma2_a: Vec<f64>,
    sigma2_b: Vec<f64>,
}

/// Estimates the motion between two views and triangulates the matches; see the module doc.
pub fn initialize(
    camera: &PinholeCamera,
    matches: &[TwoViewMatch],
    settings: &InitSettings,
) -> Result<TwoViewReconstruction, InitError> {
    validate(matches, settings)?;
    let data = prepare(camera, matches, settings.scale_factor);
    let n = matches.len();
    let mut rng = ChaCha8Rng::seed_from_u64(settings.seed);
    let sets: Vec<[usize; 8]> = (0..settings.ransac_iterations)
        .map(|_| sample_distinct::<8>(&mut rng, n))
        .collect();

    let extension = |salt: u64| Extension {
        max_iterations: settings
            .max_ransac_iterations
            .max(settings.ransac_iterations),
        confidence: settings.ransac_confidence,
        seed: settings.seed ^ salt,
    };
    let search_h = || find_homography(&data, &sets, extension(0x4855_4e54));
    let search_f = || find_fundamental(&data, &sets, extension(0x4655_4e44));
    let (homography, fundamental) = if settings.parallel {
        join(search_h, search_f)
    } else {
        (search_h(), search_f())
    };
    let total = homography.score + fundamental.score;
    if !(total > 0.0) {
        return Err(InitError::NoModel);
    }
    let score_ratio = homography.score / total;
    let preferred = if score_ratio > settings.homography_score_ratio {
        TwoViewModel::Homography
    } else {
        TwoViewModel::Fundamental
    };
    // Both models are reconstructed and the motions compared on the same data (see
    // `reprojection_score`): on a non-planar scene seen with a small baseline the homography
    // can win the score ratio and still decompose into a wrong motion (translation direction
    // 76–82° off on synthetic pairs 1–2 frames apart, while F's motion was right).
    // Both motions are checked and refined on the union of the two inlier sets, so that they
    // are compared on the same matches.
    let union: Vec<bool> = homography
        .inliers
        .iter()
        .zip(&fundamental.inliers)
        .map(|(&h, &f)| h || f)
        .collect();
    let reconstruct = |model: TwoViewModel, found: &ModelHypothesis| {
        reconstruct_motion(camera, &data, model, found, &union, settings)
    };
    let (h_result, f_result) = (
        reconstruct(TwoViewModel::Homography, &homography),
        reconstruct(TwoViewModel::Fundamental, &fundamental),
    );
    let (model, rotation, translation, chosen) = match (h_result, f_result) {
        (Ok(h), Ok(f)) => {
            let h_score = reprojection_score(camera, &data, &h.0, &h.1);
            let f_score = reprojection_score(camera, &data, &f.0, &f.1);
            if h_score < f_score {
                (TwoViewModel::Homography, h.0, h.1, h.2)
            } else {
                (TwoViewModel::Fundamental, f.0, f.1, f.2)
            }
        }
        // The general model saying the baseline is too small outranks a homography motion: on a
        // planar scene F is degenerate and fails otherwise (ambiguous, too few points), while on
        // a non-planar scene seen from almost one place H's decomposition invents a translation
        // (76° off on the first pair of the synthetic warehouse loop).
        (Ok(_), Err(low @ InitError::LowParallax { .. })) => return Err(low),
        (Ok(h), Err(_)) => (TwoViewModel::Homography, h.0, h.1, h.2),
        (Err(_), Ok(f)) => (TwoViewModel::Fundamental, f.0, f.1, f.2),
        (Err(h), Err(f)) => {
            return Err(InitError::BothRefused {
                preferred,
                homography: Box::new(h),
                fundamental: Box::new(f),
            });
        }
    };
    let chosen = &chosen;
    let points: Vec<Option<Point3<f64>>> = chosen
        .points
        .iter()
        .zip(&chosen.good)
        .map(|(p, &good)| if good { *p } else { None })
        .collect();
    let n_triangulated = points.iter().filter(|p| p.is_some()).count();
    Ok(TwoViewReconstruction {
        camera_b_from_a: Isometry3::from_parts(
            Translation3::from(translation),
            UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(rotation)),
        ),
        points,
        // The matches consistent with the chosen motion (CheckRT), low-parallax ones included.
        inliers: chosen.points.iter().map(Option::is_some).collect(),
        n_triangulated,
        parallax_deg: chosen.parallax_deg,
        model,
        score_ratio,
    })
}

/// Reconstructs the motion of one model: decomposition, ORB-SLAM's `CheckRT` on each
/// candidate, selection, optional refinement.
fn reconstruct_motion(
    camera: &PinholeCamera,
    data: &Prepared,
    model: TwoViewModel,
    found: &ModelHypothesis,
    inliers: &[bool],
    settings: &InitSettings,
) -> Result<(Matrix3<f64>, Vector3<f64>, CheckedMotion), InitError> {
    let inverse_k = inverse_intrinsics(camera);
    let k = camera.k_matrix();
    let candidates = match model {
        TwoViewModel::Homography => motions_from_homography(&(inverse_k * found.matrix * k))
            .map_err(|singular_values| InitError::DegenerateHomography { singular_values })?,
        TwoViewModel::Fundamental => {
            motions_from_essential(&(k.transpose() * found.matrix * k)).ok_or(InitError::NoModel)?
        }
    };
    // Candidates come in pairs (R, t), (R, −t) (both decompositions). Under (R, −t) every match
    // triangulates to the negated point of (R, t) — camera b's DLT rows are unchanged by
    // t → −t, W → −W — so each pair is triangulated once (triangulation was most of an
    // attempt: 2.6 of 4.5 ms per ICL-NUIM initialisation attempt).
    let mut triangulated: Vec<Vec<Option<Point3<f64>>>> = Vec::with_capacity(candidates.len());
    let mut checked: Vec<CheckedMotion> = Vec::with_capacity(candidates.len());
    for (k, (rotation, translation)) in candidates.iter().enumerate() {
        let twin =
            (0..k).find(|&j| candidates[j].0 == *rotation && candidates[j].1 == -translation);
        let points = match twin {
            Some(j) => triangulated[j]
                .iter()
                .map(|p| p.map(|p| Point3::from(-p.coords)))
                .collect(),
            None => triangulate_inliers(data, inliers, rotation, translation),
        };
        checked.push(check_triangulated(
            camera,
            data,
            inliers,
            rotation,
            translation,
            &points,
        ));
        triangulated.push(points);
    }
    let n_inliers = inliers.iter().filter(|&&b| b).count();
    let winner = select_motion(model, &checked, n_inliers, settings)?;
    let (mut rotation, mut translation) = candidates[winner];
    let mut chosen = checked.into_iter().nth(winner).ok_or(InitError::NoModel)?;
    if settings.refine {
        // Refined on the model's own inliers: the union (used above to expose ambiguous
        // decompositions) holds the other model's outliers.
        let own = check_motion(camera, data, &found.inliers, &rotation, &translation);
        let (r, t) = refine_motion(camera, data, &own, &rotation, &translation);
        let refined = check_motion(camera, data, inliers, &r, &t);
        // Keep the refinement unless it loses good points (it should not).
        if refined.n_good >= chosen.n_good {
            (rotation, translation, chosen) = (r, t, refined);
        }
    }
    Ok((rotation, translation, chosen))
}

/// A model-agnostic score of a motion on *all* matches (lower is better): each match costs its
/// squared Sampson (first-order geometric) distance to the motion's epipolar geometry in σ
/// units, truncated at χ²(1 dof, 95 %) (MSAC). Cheirality is `check_motion`'s business: a
/// reprojection score that charges points triangulated behind the cameras punishes the right
/// motion of a tiny-baseline pair (its low-parallax points land on either side) — measured 462
/// for the right motion against 62 for a homography motion 76° off.
fn reprojection_score(
    camera: &PinholeCamera,
    data: &Prepared,
    rotation: &Matrix3<f64>,
    translation: &Vector3<f64>,
) -> f64 {
    let k_inv = inverse_intrinsics(camera);
    let essential = geometry::hat(translation) * rotation;
    let fundamental = k_inv.transpose() * essential * k_inv;
    let mut score = 0.0;
    for i in 0..data.pixel_a.len() {
        let a = Vector3::new(data.pixel_a[i].x, data.pixel_a[i].y, 1.0);
        let b = Vector3::new(data.pixel_b[i].x, data.pixel_b[i].y, 1.0);
        let fa = fundamental * a;
        let ftb = fundamental.transpose() * b;
        let numerator = b.dot(&fa);
        let denominator = fa.x * fa.x + fa.y * fa.y + ftb.x * ftb.x + ftb.y * ftb.y;
        let sigma2 = 0.5 * (data.sigma2_a[i] + data.sigma2_b[i]);
        let cost = if denominator > 0.0 {
            (numerator * numerator / denominator / sigma2).min(CHI2_1DOF_95)
        } else {
            CHI2_1DOF_95
        };
        score += if cost.is_finite() { cost } else { CHI2_1DOF_95 };
    }
    score
}

impl InitError {
    /// The error of the model the score ratio preferred when both were refused, else `self`.
    pub fn primary(&self) -> &InitError {
        match self {
            InitError::BothRefused {
                preferred: TwoViewModel::Homography,
                homography,
                ..
            } => homography,
            InitError::BothRefused { fundamental, .. } => fundamental,
            other => other,
        }
    }

    /// True when the refusal (of either model, when both were refused) is for low parallax:
    /// more baseline will help.
    pub fn is_low_parallax(&self) -> bool {
        match self {
            InitError::LowParallax { .. } => true,
            InitError::BothRefused {
                homography,
                fundamental,
                ..
            } => homography.is_low_parallax() || fundamental.is_low_parallax(),
            _ => false,
        }
    }
}

fn validate(matches: &[TwoViewMatch], settings: &InitSettings) -> Result<(), InitError> {
    if matches.len() < MIN_MATCHES {
        return Err(InitError::TooFewMatches {
            given: matches.len(),
            required: MIN_MATCHES,
        });
    }
    if !(settings.ransac_confidence > 0.0 && settings.ransac_confidence < 1.0) {
        return Err(InitError::InvalidSettings {
            what: "ransac_confidence must be in (0, 1)",
        });
    }
    if settings.ransac_iterations == 0 {
        return Err(InitError::InvalidSettings {
            what: "ransac_iterations must be > 0",
        });
    }
    if !(settings.scale_factor.is_finite() && settings.scale_factor >= 1.0) {
        return Err(InitError::InvalidSettings {
            what: "scale_factor must be finite and >= 1",
        });
    }
    for (index, m) in matches.iter().enumerate() {
        let finite = [m.pixel_a.x, m.pixel_a.y, m.pixel_b.x, m.pixel_b.y]
            .iter()
            .all(|c| c.is_finite());
        if !finite {
            return Err(InitError::InvalidMatch {
                index,
                what: "pixel is not finite",
            });
        }
    }
    Ok(())
}

/// Runs two closures concurrently.
fn join<A, B, RA, RB>(a: A, b: B) -> (RA, RB)
where
    A: FnOnce() -> RA + Send,
    B: FnOnce() -> RB + Send,
    RA: Send,
    RB: Send,
{
    #[cfg(feature = "rayon")]
    {
        rayon::join(a, b)
    }
    #[cfg(not(feature = "rayon"))]
    {
        std::thread::scope(|scope| {
            let handle = scope.spawn(b);
            let ra = a();
            match handle.join() {
                Ok(rb) => (ra, rb),
                Err(panic) => std::panic::resume_unwind(panic),
            }
        })
    }
}

fn inverse_intrinsics(camera: &PinholeCamera) -> Matrix3<f64> {
    Matrix3::new(
        1.0 / camera.fx,
        0.0,
        -camera.cx / camera.fx,
        0.0,
        1.0 / camera.fy,
        -camera.cy / camera.fy,
        0.0,
        0.0,
        1.0,
    )
}

/// Hartley normalisation as ORB-SLAM's `Normalize`: centroid to the origin, mean absolute
/// deviation 1 on each axis. Returns the normalised points and the 3×3 transform.
fn hartley_normalise(points: &[Vector2<f64>]) -> (Vec<Vector2<f64>>, Matrix3<f64>) {
    let n = points.len() as f64;
    let mean = points.iter().sum::<Vector2<f64>>() / n;
    let deviation = points
        .iter()
        .map(|p| (p - mean).abs())
        .sum::<Vector2<f64>>()
        / n;
    // Identical coordinates on an axis: leave that axis unscaled rather than divide by zero.
    let scale = deviation.map(|d| if d > 0.0 { 1.0 / d } else { 1.0 });
    let normalised = points
        .iter()
        .map(|p| (p - mean).component_mul(&scale))
        .collect();
    let transform = Matrix3::new(
        scale.x,
        0.0,
        -mean.x * scale.x,
        0.0,
        scale.y,
        -mean.y * scale.y,
        0.0,
        0.0,
        1.0,
    );
    (normalised, transform)
}

fn prepare(camera: &PinholeCamera, matches: &[TwoViewMatch], scale_factor: f64) -> Prepared {
    let pixel_a: Vec<Vector2<f64>> = matches.iter().map(|m| m.pixel_a.coords).collect();
    let pixel_b: Vec<Vector2<f64>> = matches.iter().map(|m| m.pixel_b.coords).collect();
    let (hartley_a, normalisation_a) = hartley_normalise(&pixel_a);
    let (hartley_b, normalisation_b) = hartley_normalise(&pixel_b);
    let sigma2_a: Vec<f64> = matches
        .iter()
        .map(|m| sigma2_of_octave(scale_factor, m.octave_a))
        .collect();
    let sigma2_b: Vec<f64> = matches
        .iter()
        .map(|m| sigma2_of_octave(scale_factor, m.octave_b))
        .collect();
    Prepared {
        normalised_a: matches
            .iter()
            .map(|m| normalised_of_pixel(camera, &m.pixel_a))
            .collect(),
        normalised_b: matches
            .iter()
            .map(|m| normalised_of_pixel(camera, &m.pixel_b))
            .collect(),
        inv_sigma2_a: sigma2_a.iter().map(|s| 1.0 / s).collect(),
        inv_sigma2_pair: sigma2_a
            .iter()
            .zip(&sigma2_b)
            .map(|(a, b)| 1.0 / (a + b))
            .collect(),
        inv_sigma2_b: sigma2_b.iter().map(|s| 1.0 / s).collect(),
        sigma2_a,
        sigma2_b,
        pixel_a,
        pixel_b,
        hartley_a,
        hartley_b,
        normalisation_a,
        normalisation_b,
    }
}

/// The best hypothesis of one model's RANSAC.
struct ModelHypothesis {
    /// H21 (`x_b ~ H x_a`) or F21 (`x_bᵀ F x_a = 0`), in pixels.
    matrix: Matrix3<f64>,
    score: f64,
    inliers: Vec<bool>,
}

fn accumulate(ata: &mut Matrix9, row: &Vector9) {
    ata.ger(1.0, row, row, 1.0);
}

fn matrix_of(v: &Vector9) -> Matrix3<f64> {
    Matrix3::new(v[0], v[1], v[2], v[3], v[4], v[5], v[6], v[7], v[8])
}

/// DLT homography `b ~ H a` from Hartley-normalised points (4 or more).
fn homography_dlt(
    a: &[Vector2<f64>],
    b: &[Vector2<f64>],
    indices: &[usize],
) -> Option<Matrix3<f64>> {
    let mut ata = Matrix9::zeros();
    for &i in indices {
        let (u1, v1, u2, v2) = (a[i].x, a[i].y, b[i].x, b[i].y);
        accumulate(
            &mut ata,
            &Vector9::from_column_slice(&[0.0, 0.0, 0.0, -u1, -v1, -1.0, v2 * u1, v2 * v1, v2]),
        );
        accumulate(
            &mut ata,
            &Vector9::from_column_slice(&[u1, v1, 1.0, 0.0, 0.0, 0.0, -u2 * u1, -u2 * v1, -u2]),
        );
    }
    smallest_eigenvector_9(&ata).map(|h| matrix_of(&h))
}

/// Normalised 8-point fundamental matrix `bᵀ F a = 0` (8 or more points), rank 2 enforced.
/// With `sampson_weights_from`, each equation is divided by the gradient norm of the epipolar
/// constraint under that F, so the least squares approximates Sampson (geometric) distances
/// instead of algebraic ones.
fn fundamental_eight_point(
    a: &[Vector2<f64>],
    b: &[Vector2<f64>],
    indices: &[usize],
    sampson_weights_from: Option<&Matrix3<f64>>,
) -> Option<Matrix3<f64>> {
    let mut ata = Matrix9::zeros();
    for &i in indices {
        let (u1, v1, u2, v2) = (a[i].x, a[i].y, b[i].x, b[i].y);
        let weight = match sampson_weights_from {
            Some(f) => {
                let line_b = f * Vector3::new(u1, v1, 1.0);
                let line_a = f.tr_mul(&Vector3::new(u2, v2, 1.0));
                let gradient2 = line_b.x * line_b.x
                    + line_b.y * line_b.y
                    + line_a.x * line_a.x
                    + line_a.y * line_a.y;
                if !(gradient2 > 0.0) {
                    continue;
                }
                1.0 / gradient2.sqrt()
            }
            None => 1.0,
        };
        accumulate(
            &mut ata,
            &(weight
                * Vector9::from_column_slice(&[
                    u2 * u1,
                    u2 * v1,
                    u2,
                    v2 * u1,
                    v2 * v1,
                    v2,
                    u1,
                    v1,
                    1.0,
                ])),
        );
    }
    let f = matrix_of(&smallest_eigenvector_9(&ata)?);
    let (u, mut s, v) = svd3_sorted(&f)?;
    s[2] = 0.0;
    Some(u * Matrix3::from_diagonal(&s) * v.transpose())
}

/// ORB-SLAM's `CheckHomography` score; writes the inlier flags. ORB-SLAM divides by one σ² = 1
/// px²; here each error is divided by `σ_a² + σ_b²`, its variance when both keypoints are noisy
/// (to first order), so that 5.991 really keeps 95 % of true matches. With ORB-SLAM's single σ,
/// matches whose noise equals σ are kept at only ~78 % (measured, test `true_models_score`).
fn score_homography(data: &Prepared, h_ba: &Matrix3<f64>, inliers: &mut [bool]) -> f64 {
    let Some(h_ab) = h_ba.try_inverse() else {
        inliers.fill(false);
        return 0.0;
    };
    let threshold = CHI2_2DOF_95;
    let mut score = 0.0;
    let transfer = |h: &Matrix3<f64>, p: &Vector2<f64>| {
        let w = h[(2, 0)] * p.x + h[(2, 1)] * p.y + h[(2, 2)];
        let inv_w = 1.0 / w;
        Vector2::new(
            (h[(0, 0)] * p.x + h[(0, 1)] * p.y + h[(0, 2)]) * inv_w,
            (h[(1, 0)] * p.x + h[(1, 1)] * p.y + h[(1, 2)]) * inv_w,
        )
    };
    for (i, inlier) in inliers.iter_mut().enumerate() {
        let (pa, pb) = (&data.pixel_a[i], &data.pixel_b[i]);
        let inv_sigma2 = data.inv_sigma2_pair[i];
        let chi2_a = (pa - transfer(&h_ab, pb)).norm_squared() * inv_sigma2;
        let chi2_b = (pb - transfer(h_ba, pa)).norm_squared() * inv_sigma2;
        // NaN (a point mapped to infinity) fails the comparisons: an outlier.
        let good_a = chi2_a <= threshold;
        let good_b = chi2_b <= threshold;
        if good_a {
            score += threshold - chi2_a;
        }
        if good_b {
            score += threshold - chi2_b;
        }
        *inlier = good_a && good_b;
    }
    score
}

/// ORB-SLAM's `CheckFundamental` score: epipolar distances against the 1-DOF threshold, scored
/// against the 2-DOF one so that the score is comparable with the homography's.
fn score_fundamental(data: &Prepared, f_ba: &Matrix3<f64>, inliers: &mut [bool]) -> f64 {
    let threshold = CHI2_1DOF_95;
    let score_threshold = CHI2_2DOF_95;
    let mut score = 0.0;
    for (i, inlier) in inliers.iter_mut().enumerate() {
        let (pa, pb) = (&data.pixel_a[i], &data.pixel_b[i]);
        let ha = Vector3::new(pa.x, pa.y, 1.0);
        let hb = Vector3::new(pb.x, pb.y, 1.0);
        let line_b = f_ba * ha;
        let line_a = f_ba.tr_mul(&hb);
        let distance2 = |line: &Vector3<f64>, p: &Vector3<f64>| {
            let numerator = line.dot(p);
            numerator * numerator / (line.x * line.x + line.y * line.y)
        };
        let inv_sigma2 = data.inv_sigma2_pair[i];
        let chi2_b = distance2(&line_b, &hb) * inv_sigma2;
        let chi2_a = distance2(&line_a, &ha) * inv_sigma2;
        let good_a = chi2_a <= threshold;
        let good_b = chi2_b <= threshold;
        if good_a {
            score += score_threshold - chi2_a;
        }
        if good_b {
            score += score_threshold - chi2_b;
        }
        *inlier = good_a && good_b;
    }
    score
}

/// How far each model's RANSAC may continue past the shared sets.
#[derive(Clone, Copy)]
struct Extension {
    max_iterations: usize,
    confidence: f64,
    seed: u64,
}

/// RANSAC over the shared sets, continued with the model's own sets while the adaptive count
/// (from the best inlier ratio so far) asks for more.
fn ransac_model(
    data: &Prepared,
    sets: &[[usize; 8]],
    sample_size: usize,
    extension: Extension,
    fit: impl Fn(&[usize]) -> Option<Matrix3<f64>>,
    refit: impl Fn(&[usize], &Matrix3<f64>) -> Option<Matrix3<f64>>,
    score: impl Fn(&Matrix3<f64>, &mut [bool]) -> f64,
) -> ModelHypothesis {
    let n = data.pixel_a.len();
    let mut best = ModelHypothesis {
        matrix: Matrix3::zeros(),
        score: 0.0,
        inliers: vec![false; n],
    };
    let mut current = vec![false; n];
    let mut indices: Vec<usize> = Vec::with_capacity(n);
    let mut subset: Vec<usize> = Vec::with_capacity(LO_SUBSET_SIZE);
    let mut pool: Vec<usize> = Vec::with_capacity(n);
    let mut rng = ChaCha8Rng::seed_from_u64(extension.seed);
    // LO-RANSAC (Chum et al. 2003): every new best is locally optimised — refits on its inliers
    // and on random larger-than-minimal subsets of them, each kept while it raises the score.
    // Without it a wrong F that outscored the clean but noisy minimal fits won on one of the
    // tests' 40 %-outlier scenes (true F scores 2164, the best found 2101 after 413 sets; 5000
    // sets found 2203).
    let mut try_set = |set: &[usize], best: &mut ModelHypothesis, rng: &mut ChaCha8Rng| -> bool {
        let Some(matrix) = fit(set) else {
            return false;
        };
        let s = score(&matrix, &mut current);
        if !(s > best.score) {
            return false;
        }
        best.score = s;
        best.matrix = matrix;
        std::mem::swap(&mut best.inliers, &mut current);
        let mut refit_inliers = |best: &mut ModelHypothesis, current: &mut Vec<bool>| {
            for _ in 0..MAX_REFITS {
                indices.clear();
                indices.extend((0..n).filter(|&i| best.inliers[i]));
                if indices.len() <= sample_size {
                    break;
                }
                let Some(matrix) = refit(&indices, &best.matrix) else {
                    break;
                };
                let s = score(&matrix, current);
                if !(s > best.score) {
                    break;
                }
                best.score = s;
                best.matrix = matrix;
                std::mem::swap(&mut best.inliers, current);
            }
        };
        refit_inliers(best, &mut current);
        for _ in 0..LO_SUBSETS {
            pool.clear();
            pool.extend((0..n).filter(|&i| best.inliers[i]));
            if pool.len() < 2 * LO_SUBSET_SIZE {
                break;
            }
            subset.clear();
            while subset.len() < LO_SUBSET_SIZE {
                let candidate = pool[rng.random_range(0..pool.len())];
                if !subset.contains(&candidate) {
                    subset.push(candidate);
                }
            }
            let Some(matrix) = refit(&subset, &best.matrix) else {
                continue;
            };
            let s = score(&matrix, &mut current);
            if s > best.score {
                best.score = s;
                best.matrix = matrix;
                std::mem::swap(&mut best.inliers, &mut current);
                refit_inliers(best, &mut current);
            }
        }
        true
    };
    let count = |best: &ModelHypothesis| best.inliers.iter().filter(|&&b| b).count();
    for set in sets {
        try_set(&set[..sample_size], &mut best, &mut rng);
    }
    let mut best_inliers = count(&best);
    let mut iterations = sets.len();
    while iterations < extension.max_iterations {
        let needed = adaptive_iterations(
            best_inliers as f64 / n as f64,
            sample_size,
            extension.confidence,
            0,
            extension.max_iterations,
        );
        if iterations >= needed {
            break;
        }
        let set = sample_distinct::<8>(&mut rng, n);
        if try_set(&set[..sample_size], &mut best, &mut rng) {
            best_inliers = count(&best);
        }
        iterations += 1;
    }
    best
}

fn find_homography(data: &Prepared, sets: &[[usize; 8]], extension: Extension) -> ModelHypothesis {
    let denormalise_b = data
        .normalisation_b
        .try_inverse()
        .unwrap_or_else(Matrix3::zeros);
    ransac_model(
        data,
        sets,
        HOMOGRAPHY_SAMPLE_SIZE,
        extension,
        |indices| {
            let h = homography_dlt(&data.hartley_a, &data.hartley_b, indices)?;
            Some(denormalise_b * h * data.normalisation_a)
        },
        |indices, _| {
            let h = homography_dlt(&data.hartley_a, &data.hartley_b, indices)?;
            Some(denormalise_b * h * data.normalisation_a)
        },
        |h, inliers| score_homography(data, h, inliers),
    )
}

fn find_fundamental(data: &Prepared, sets: &[[usize; 8]], extension: Extension) -> ModelHypothesis {
    ransac_model(
        data,
        sets,
        FUNDAMENTAL_SAMPLE_SIZE,
        extension,
        |indices| {
            let f = fundamental_eight_point(&data.hartley_a, &data.hartley_b, indices, None)?;
            Some(data.normalisation_b.transpose() * f * data.normalisation_a)
        },
        |indices, current| {
            // The current F in Hartley coordinates weighs each row to a Sampson distance.
            let inverse_a = data.normalisation_a.try_inverse()?;
            let inverse_b = data.normalisation_b.try_inverse()?;
            let normalised = inverse_b.transpose() * current * inverse_a;
            let f = fundamental_eight_point(
                &data.hartley_a,
                &data.hartley_b,
                indices,
                Some(&normalised),
            )?;
            Some(data.normalisation_b.transpose() * f * data.normalisation_a)
        },
        |f, inliers| score_fundamental(data, f, inliers),
    )
}

/// A motion candidate (R, t) of view b from view a.
pub(crate) type Motion = (Matrix3<f64>, Vector3<f64>);

/// The four (R, t) of an essential matrix `E = [t]× R` (b from a), ‖t‖ = 1.
pub(crate) fn motions_from_essential(e: &Matrix3<f64>) -> Option<Vec<Motion>> {
    let (u, _, v) = svd3_sorted(e)?;
    let t = u.column(2).normalize();
    let w = Matrix3::new(0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0);
    let proper = |r: Matrix3<f64>| if r.determinant() < 0.0 { -r } else { r };
    let r1 = proper(u * w * v.transpose());
    let r2 = proper(u * w.transpose() * v.transpose());
    Some(vec![(r1, t), (r1, -t), (r2, t), (r2, -t)])
}

/// Faugeras' decomposition of a calibrated homography `A = K⁻¹ H K` into up to 8 (R, t) with
/// ‖t‖ = 1 (Faugeras & Lustman 1988, the form ORB-SLAM uses). `Err(singular values)` when they are
/// too close to separate the solutions.
pub(crate) fn motions_from_homography(a: &Matrix3<f64>) -> Result<Vec<Motion>, [f64; 3]> {
    let Some((u, d, v)) = svd3_sorted(a) else {
        return Err([f64::NAN; 3]);
    };
    let s = u.determinant() * v.determinant();
    let (d1, d2, d3) = (d[0], d[1], d[2]);
    if !(d2 > 0.0
        && d3 > 0.0
        && d1 / d2 >= HOMOGRAPHY_SINGULAR_VALUE_RATIO_MIN
        && d2 / d3 >= HOMOGRAPHY_SINGULAR_VALUE_RATIO_MIN)
    {
        return Err([d1, d2, d3]);
    }
    let v_t = v.transpose();
    let aux1 = ((d1 * d1 - d2 * d2) / (d1 * d1 - d3 * d3)).sqrt();
    let aux3 = ((d2 * d2 - d3 * d3) / (d1 * d1 - d3 * d3)).sqrt();
    let x1 = [aux1, aux1, -aux1, -aux1];
    let x3 = [aux3, -aux3, aux3, -aux3];
    let mut motions = Vec::with_capacity(8);

    // d' = d2 > 0.
    let sin_theta = ((d1 * d1 - d2 * d2) * (d2 * d2 - d3 * d3)).sqrt() / ((d1 + d3) * d2);
    let cos_theta = (d2 * d2 + d1 * d3) / ((d1 + d3) * d2);
    let sin_thetas = [sin_theta, -sin_theta, -sin_theta, sin_theta];
    for i in 0..4 {
        let rp = Matrix3::new(
            cos_theta,
            0.0,
            -sin_thetas[i],
            0.0,
            1.0,
            0.0,
            sin_thetas[i],
            0.0,
            cos_theta,
        );
        let rotation = s * u * rp * v_t;
        let tp = Vector3::new(x1[i], 0.0, -x3[i]) * (d1 - d3);
        motions.push((rotation, (u * tp).normalize()));
    }

    // d' = −d2 < 0.
    let sin_phi = ((d1 * d1 - d2 * d2) * (d2 * d2 - d3 * d3)).sqrt() / ((d1 - d3) * d2);
    let cos_phi = (d1 * d3 - d2 * d2) / ((d1 - d3) * d2);
    let sin_phis = [sin_phi, -sin_phi, -sin_phi, sin_phi];
    for i in 0..4 {
        let rp = Matrix3::new(
            cos_phi,
            0.0,
            sin_phis[i],
            0.0,
            -1.0,
            0.0,
            sin_phis[i],
            0.0,
            -cos_phi,
        );
        let rotation = s * u * rp * v_t;
        let tp = Vector3::new(x1[i], 0.0, x3[i]) * (d1 + d3);
        motions.push((rotation, (u * tp).normalize()));
    }
    Ok(motions)
}

/// A motion candidate after triangulating the inliers.
struct CheckedMotion {
    /// Points consistent with the motion (including low-parallax ones).
    n_good: usize,
    /// Consistent points with enough parallax to have a depth (the `good` ones).
    n_with_depth: usize,
    parallax_deg: f64,
    points: Vec<Option<Point3<f64>>>,
    /// Consistent *and* with enough parallax to keep as a map point.
    good: Vec<bool>,
}

/// ORB-SLAM's `CheckRT`: triangulates every inlier under (R, t) and counts the consistent ones.
fn check_motion(
    camera: &PinholeCamera,
    data: &Prepared,
    inliers: &[bool],
    rotation: &Matrix3<f64>,
    translation: &Vector3<f64>,
) -> CheckedMotion {
    let triangulated = triangulate_inliers(data, inliers, rotation, translation);
    check_triangulated(camera, data, inliers, rotation, translation, &triangulated)
}

/// The DLT triangulation of every inlier under (R, t) (b from a), in view a.
fn triangulate_inliers(
    data: &Prepared,
    inliers: &[bool],
    rotation: &Matrix3<f64>,
    translation: &Vector3<f64>,
) -> Vec<Option<Point3<f64>>> {
    let camera_b_from_a = Isometry3::from_parts(
        Translation3::from(*translation),
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(*rotation)),
    );
    let identity = Isometry3::identity();
    (0..inliers.len())
        .map(|i| {
            if !inliers[i] {
                return None;
            }
            triangulate_normalised(
                &identity,
                &data.normalised_a[i],
                &camera_b_from_a,
                &data.normalised_b[i],
            )
        })
        .collect()
}

/// [`check_motion`] on points already triangulated under (R, t).
fn check_triangulated(
    camera: &PinholeCamera,
    data: &Prepared,
    inliers: &[bool],
    rotation: &Matrix3<f64>,
    translation: &Vector3<f64>,
    triangulated: &[Option<Point3<f64>>],
) -> CheckedMotion {
    let n = inliers.len();
    let mut points = vec![None; n];
    let mut good = vec![false; n];
    let mut cosines = Vec::with_capacity(n);
    let center_b = -(rotation.transpose() * translation);
    // Projection by plain division, also for negative depths, as ORB-SLAM: a low-parallax point
    // behind both cameras still projects where it was seen.
    let reprojection = |p: &Vector3<f64>, pixel: &Vector2<f64>| {
        let inv_z = 1.0 / p.z;
        let du = camera.fx * p.x * inv_z + camera.cx - pixel.x;
        let dv = camera.fy * p.y * inv_z + camera.cy - pixel.y;
        du * du + dv * dv
    };
    for i in (0..n).filter(|&i| inliers[i]) {
        let Some(point) = triangulated.get(i).copied().flatten() else {
            continue;
        };
        let in_a = point.coords;
        let ray_a = in_a;
        let ray_b = in_a - center_b;
        let denominator = ray_a.norm() * ray_b.norm();
        let cosine = if denominator > 0.0 {
            ray_a.dot(&ray_b) / denominator
        } else {
            1.0
        };
        let has_depth = cosine < MIN_PARALLAX_COSINE_FOR_DEPTH;
        if in_a.z <= 0.0 && has_depth {
            continue;
        }
        let in_b = rotation * in_a + translation;
        if in_b.z <= 0.0 && has_depth {
            continue;
        }
        let max_a = CHECK_RT_MAX_SQUARED_ERROR_SIGMAS * data.sigma2_a[i];
        let max_b = CHECK_RT_MAX_SQUARED_ERROR_SIGMAS * data.sigma2_b[i];
        // `!(x <= max)` also rejects NaN from a zero depth.
        if !(reprojection(&in_a, &data.pixel_a[i]) <= max_a)
            || !(reprojection(&in_b, &data.pixel_b[i]) <= max_b)
        {
            continue;
        }
        cosines.push(cosine);
        points[i] = Some(point);
        good[i] = has_depth;
    }
    let parallax_deg = if cosines.is_empty() {
        0.0
    } else {
        // Ascending cosine = descending parallax.
        let rank = PARALLAX_RANK.min(cosines.len() - 1);
        let (_, cosine, _) = cosines.select_nth_unstable_by(rank, f64::total_cmp);
        cosine.clamp(-1.0, 1.0).acos().to_degrees()
    };
    CheckedMotion {
        n_good: cosines.len(),
        n_with_depth: good.iter().filter(|&&g| g).count(),
        parallax_deg,
        points,
        good,
    }
}

/// Two-view bundle adjustment of the accepted motion and its good points: Levenberg-Marquardt on
/// the reprojection errors in both views (Huber kernel), the points eliminated by the Schur
/// complement. The scale gauge is fixed by renormalising ‖t‖ = 1 after every step. Returns the
/// refined (R, t).
fn refine_motion(
    camera: &PinholeCamera,
    data: &Prepared,
    checked: &CheckedMotion,
    rotation: &Matrix3<f64>,
    translation: &Vector3<f64>,
) -> (Matrix3<f64>, Vector3<f64>) {
    let indices: Vec<usize> = (0..checked.good.len())
        .filter(|&i| checked.good[i] && checked.points[i].is_some())
        .collect();
    let mut points: Vec<Vector3<f64>> = indices
        .iter()
        .filter_map(|&i| checked.points[i].map(|p| p.coords))
        .collect();
    let mut pose = Isometry3::from_parts(
        Translation3::from(*translation),
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(*rotation)),
    );
    if indices.len() < crate::pose::MIN_OBSERVATIONS {
        return (*rotation, *translation);
    }
    let delta = CHI2_2DOF_95.sqrt();
    let problem = TwoViewProblem {
        camera,
        data,
        indices: &indices,
        huber_delta: delta,
    };
    let mut cost = problem.cost(&pose, &points);
    let mut damping = None;
    let mut candidate_points = points.clone();
    let mut point_steps = vec![Vector3::zeros(); points.len()];
    for _ in 0..REFINE_ITERATIONS {
        let system = problem.linearise(&pose, &points);
        let lambda = *damping.get_or_insert(LM_INITIAL_DAMPING_TWO_VIEW * system.max_diagonal);
        let mut accepted = false;
        let mut lambda_try = lambda;
        for _ in 0..LM_MAX_DAMPING_TRIES_TWO_VIEW {
            let Some(pose_step) = system.solve(lambda_try, &mut point_steps) else {
                lambda_try *= 10.0;
                continue;
            };
            let mut candidate = geometry::se3::se3_exp(&pose_step) * pose;
            for ((c, p), step) in candidate_points.iter_mut().zip(&points).zip(&point_steps) {
                *c = p + step;
            }
            let norm = candidate.translation.vector.norm();
            if !(norm > 0.0 && norm.is_finite()) {
                lambda_try *= 10.0;
                continue;
            }
            candidate.translation.vector /= norm;
            for c in candidate_points.iter_mut() {
                *c /= norm;
            }
            let candidate_cost = problem.cost(&candidate, &candidate_points);
            if candidate_cost < cost {
                pose = candidate;
                std::mem::swap(&mut points, &mut candidate_points);
                let improvement = cost - candidate_cost;
                cost = candidate_cost;
                damping = Some((lambda_try / 10.0).max(f64::MIN_POSITIVE));
                accepted = improvement > REFINE_RELATIVE_TOLERANCE * cost;
                break;
            }
            lambda_try *= 10.0;
        }
        if !accepted {
            break;
        }
    }
    (
        pose.rotation.to_rotation_matrix().into_inner(),
        pose.translation.vector,
    )
}

/// Levenberg-Marquardt iterations of the two-view refinement (converges in 3–6 on the tests'
/// scenes), damping as in pose optimisation, and the relative cost decrease below which it stops.
const REFINE_ITERATIONS: usize = 15;
const LM_INITIAL_DAMPING_TWO_VIEW: f64 = 1e-5;
const LM_MAX_DAMPING_TRIES_TWO_VIEW: usize = 10;
const REFINE_RELATIVE_TOLERANCE: f64 = 1e-9;

/// The two-view reprojection problem over the good matches.
struct TwoViewProblem<'a> {
    camera: &'a PinholeCamera,
    data: &'a Prepared,
    indices: &'a [usize],
    huber_delta: f64,
}

/// Reduced normal equations: the pose block and, per point, the blocks needed to eliminate it.
struct TwoViewSystem {
    pose_hessian: nalgebra::Matrix6<f64>,
    pose_gradient: nalgebra::Vector6<f64>,
    point_hessians: Vec<Matrix3<f64>>,
    point_gradients: Vec<Vector3<f64>>,
    couplings: Vec<nalgebra::Matrix6x3<f64>>,
    max_diagonal: f64,
}

impl TwoViewProblem<'_> {
    fn huber(&self, chi2: f64) -> (f64, f64) {
        let d = self.huber_delta;
        if chi2 > d * d {
            let norm = chi2.sqrt();
            (2.0 * d * norm - d * d, d / norm)
        } else {
            (chi2, 1.0)
        }
    }

    fn cost(&self, pose: &Isometry3<f64>, points: &[Vector3<f64>]) -> f64 {
        let mut cost = 0.0;
        for (&i, x) in self.indices.iter().zip(points) {
            let in_b = pose * Point3::from(*x);
            for (p, pixel, inv_sigma2) in [
                (
                    Point3::from(*x),
                    &self.data.pixel_a[i],
                    self.data.inv_sigma2_a[i],
                ),
                (in_b, &self.data.pixel_b[i], self.data.inv_sigma2_b[i]),
            ] {
                let chi2 = match crate::project_ideal(self.camera, &p) {
                    Some(projected) => (projected.coords - pixel).norm_squared() * inv_sigma2,
                    None => BEHIND_CAMERA_CHI2_TWO_VIEW,
                };
                cost += self.huber(chi2).0;
            }
        }
        cost
    }

    fn linearise(&self, pose: &Isometry3<f64>, points: &[Vector3<f64>]) -> TwoViewSystem {
        let n = points.len();
        let mut system = TwoViewSystem {
            pose_hessian: nalgebra::Matrix6::zeros(),
            pose_gradient: nalgebra::Vector6::zeros(),
            point_hessians: vec![Matrix3::zeros(); n],
            point_gradients: vec![Vector3::zeros(); n],
            couplings: vec![nalgebra::Matrix6x3::zeros(); n],
            max_diagonal: 0.0,
        };
        let rotation = pose.rotation.to_rotation_matrix().into_inner();
        for (k, (&i, x)) in self.indices.iter().zip(points).enumerate() {
            let in_a = Point3::from(*x);
            if let Some((projected, d_projection)) =
                self.camera.project_undistorted_with_jacobian(&in_a)
            {
                let residual = self.data.pixel_a[i] - projected.coords;
                let chi2 = residual.norm_squared() * self.data.inv_sigma2_a[i];
                let w = self.huber(chi2).1 * self.data.inv_sigma2_a[i];
                system.point_hessians[k] += w * d_projection.transpose() * d_projection;
                system.point_gradients[k] += w * d_projection.transpose() * residual;
            }
            let in_b = pose * in_a;
            if let Some((projected, d_projection)) =
                self.camera.project_undistorted_with_jacobian(&in_b)
            {
                let residual = self.data.pixel_b[i] - projected.coords;
                let chi2 = residual.norm_squared() * self.data.inv_sigma2_b[i];
                let w = self.huber(chi2).1 * self.data.inv_sigma2_b[i];
                let d_pose = d_projection * geometry::se3::point_jacobian(&in_b.coords);
                let d_point = d_projection * rotation;
                system.pose_hessian += w * d_pose.transpose() * d_pose;
                system.pose_gradient += w * d_pose.transpose() * residual;
                system.point_hessians[k] += w * d_point.transpose() * d_point;
                system.point_gradients[k] += w * d_point.transpose() * residual;
                system.couplings[k] += w * d_pose.transpose() * d_point;
            }
        }
        system.max_diagonal = system
            .point_hessians
            .iter()
            .map(|h| h.diagonal().max())
            .fold(system.pose_hessian.diagonal().max(), f64::max);
        system
    }
}

impl TwoViewSystem {
    /// Solves the damped system by eliminating the points; writes the point steps and returns the
    /// pose step. `None` when a block is not positive definite.
    fn solve(
        &self,
        lambda: f64,
        point_steps: &mut [Vector3<f64>],
    ) -> Option<nalgebra::Vector6<f64>> {
        let mut schur = self.pose_hessian + nalgebra::Matrix6::identity() * lambda;
        let mut rhs = self.pose_gradient;
        let mut inverses = Vec::with_capacity(self.point_hessians.len());
        for ((h, g), w) in self
            .point_hessians
            .iter()
            .zip(&self.point_gradients)
            .zip(&self.couplings)
        {
            let inverse = (h + Matrix3::identity() * lambda).try_inverse()?;
            let w_inverse = w * inverse;
            schur -= w_inverse * w.transpose();
            rhs -= w_inverse * g;
            inverses.push(inverse);
        }
        let pose_step = schur.cholesky()?.solve(&rhs);
        for (k, step) in point_steps.iter_mut().enumerate() {
            *step =
                inverses[k] * (self.point_gradients[k] - self.couplings[k].transpose() * pose_step);
        }
        Some(pose_step)
    }
}

/// χ² charged to a point behind a camera during refinement (as in pose optimisation).
const BEHIND_CAMERA_CHI2_TWO_VIEW: f64 = 1e6;

/// ORB-SLAM's acceptance rules for the candidates of `model`; returns the winner's index.
fn select_motion(
    model: TwoViewModel,
    checked: &[CheckedMotion],
    n_inliers: usize,
    settings: &InitSettings,
) -> Result<usize, InitError> {
    let mut order: Vec<usize> = (0..checked.len()).collect();
    order.sort_by(|&i, &j| checked[j].n_good.cmp(&checked[i].n_good));
    let best = order[0];
    let best_good = checked[best].n_good;
    let required = settings
        .min_triangulated
        .max((settings.min_triangulated_fraction * n_inliers as f64).ceil() as usize);
    if best_good < required {
        return Err(InitError::NotEnoughTriangulated {
            model,
            triangulated: best_good,
            required,
            inliers: n_inliers,
        });
    }
    // Low parallax is checked before ambiguity: it is the usual cause of ambiguity, and the
    // more useful reason to report.
    if !(checked[best].parallax_deg >= settings.min_parallax_deg) {
        return Err(InitError::LowParallax {
            model,
            parallax_deg: checked[best].parallax_deg,
            required_deg: settings.min_parallax_deg,
        });
    }
    // Ambiguity is judged on the points with depth only. ORB-SLAM counts low-parallax points for
    // every candidate, which they fit whatever their depth sign; on planar scenes Faugeras' "twin"
    // solution (lower parallax) then collects them: on 12 plane/motion pairs (0.5 px noise) that
    // rule refused 11; this one refuses 7, the genuine twins whose points all lie in front of
    // both cameras under either solution.
    let with_depth = checked[best].n_with_depth;
    let second_with_depth = order[1..]
        .iter()
        .map(|&i| checked[i].n_with_depth)
        .max()
        .unwrap_or(0);
    let (best_votes, second_votes) = if with_depth >= second_with_depth {
        (with_depth, second_with_depth)
    } else {
        // The most consistent candidate is not the one with most depth support: ambiguous.
        (with_depth, second_with_depth.max(with_depth))
    };
    let ambiguous = match model {
        TwoViewModel::Fundamental => {
            second_votes as f64 > FUNDAMENTAL_SIMILAR_FRACTION * best_votes as f64
        }
        TwoViewModel::Homography => {
            second_votes as f64 >= HOMOGRAPHY_SECOND_BEST_FRACTION * best_votes as f64
        }
    };
    if ambiguous {
        return Err(InitError::Ambiguous {
            model,
            best: best_votes,
            second: second_votes,
        });
    }
    Ok(best)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::project_ideal;

    fn camera() -> PinholeCamera {
        PinholeCamera::ideal(640, 480, 500.0, 500.0, 319.5, 239.5).unwrap()
    }

    fn motion() -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(-0.8, 0.05, 0.1),
            UnitQuaternion::from_scaled_axis(Vector3::new(0.03, -0.06, 0.02)),
        )
    }

    fn exact_matches(points: &[Point3<f64>], b_from_a: &Isometry3<f64>) -> Vec<TwoViewMatch> {
        let camera = camera();
        points
            .iter()
            .filter_map(|p| {
                let pa = project_ideal(&camera, p)?;
                let pb = project_ideal(&camera, &(b_from_a * p))?;
                Some(TwoViewMatch::new(pa, pb, 0, 0))
            })
            .collect()
    }

    fn grid(planar: bool) -> Vec<Point3<f64>> {
        let mut points = Vec::new();
        for i in 0..12 {
            for j in 0..9 {
                let x = -3.0 + 0.5 * f64::from(i);
                let y = -2.0 + 0.5 * f64::from(j);
                let z = if planar {
                    6.0 + 0.3 * x - 0.2 * y
                } else {
                    5.0 + f64::from((i * 7 + j * 3) % 5)
                };
                points.push(Point3::new(x, y, z));
            }
        }
        points
    }

    #[test]
    fn exact_homography_transfers_exactly() {
        let b_from_a = motion();
        let matches = exact_matches(&grid(true), &b_from_a);
        let data = prepare(&camera(), &matches, 1.2);
        let hn = homography_dlt(&data.hartley_a, &data.hartley_b, &[0, 11, 50, 100]).unwrap();
        let h = data.normalisation_b.try_inverse().unwrap() * hn * data.normalisation_a;
        let mut inliers = vec![false; matches.len()];
        let score = score_homography(&data, &h, &mut inliers);
        assert!(inliers.iter().all(|&b| b));
        assert!(
            (score - 2.0 * CHI2_2DOF_95 * matches.len() as f64).abs() < 1e-6,
            "{score}"
        );
    }

    #[test]
    fn exact_fundamental_has_zero_epipolar_error() {
        let b_from_a = motion();
        let matches = exact_matches(&grid(false), &b_from_a);
        let data = prepare(&camera(), &matches, 1.2);
        let spread = [0, 11, 23, 37, 50, 64, 81, 100];
        let fnorm =
            fundamental_eight_point(&data.hartley_a, &data.hartley_b, &spread, None).unwrap();
        let f = data.normalisation_b.transpose() * fnorm * data.normalisation_a;
        let mut inliers = vec![false; matches.len()];
        let score = score_fundamental(&data, &f, &mut inliers);
        assert!(inliers.iter().all(|&b| b));
        assert!(
            (score - 2.0 * CHI2_2DOF_95 * matches.len() as f64).abs() < 1e-6,
            "{score}"
        );
    }

    fn check_decomposition(candidates: &[Motion], truth: &Isometry3<f64>) {
        let r_true = truth.rotation.to_rotation_matrix().into_inner();
        let t_true = truth.translation.vector.normalize();
        let found = candidates
            .iter()
            .any(|(r, t)| (r - r_true).norm() < 1e-9 && (t - t_true).norm() < 1e-9);
        assert!(found, "{candidates:?}");
    }

    #[test]
    fn essential_decomposition_contains_the_truth() {
        let b_from_a = motion();
        let r = b_from_a.rotation.to_rotation_matrix().into_inner();
        let e = crate::hat_matrix(&b_from_a.translation.vector) * r;
        check_decomposition(&motions_from_essential(&e).unwrap(), &b_from_a);
    }

    #[test]
    fn homography_decomposition_contains_the_truth() {
        let b_from_a = motion();
        let r = b_from_a.rotation.to_rotation_matrix().into_inner();
        // Plane nᵀX = d in frame a: z − 0.3x + 0.2y = 6.
        let n = Vector3::new(-0.3, 0.2, 1.0);
        let d = 6.0;
        let a = r + b_from_a.translation.vector * n.transpose() / d;
        check_decomposition(&motions_from_homography(&a).unwrap(), &b_from_a);
    }

    /// With keypoint noise equal to the assumed σ in both images, the true models keep about
    /// 90 % of the matches (95 % per direction) once errors are divided by σ_a² + σ_b². With
    /// ORB-SLAM's single σ the same data kept 78 % (measured while choosing).
    #[test]
    fn true_models_keep_most_matches_at_nominal_noise() {
        use rand::RngExt;
        let camera = camera();
        let b_from_a = motion();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut gaussian = move || {
            let u1: f64 = rng.random_range(f64::EPSILON..1.0);
            let u2: f64 = rng.random_range(0.0..1.0);
            (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
        };
        let mut matches = Vec::new();
        for i in 0..400 {
            let x = -3.0 + 6.0 * f64::from(i * 37 % 400) / 400.0;
            let y = -2.2 + 4.4 * f64::from(i * 91 % 400) / 400.0;
            let p = Point3::new(x, y, 6.0 + 0.3 * x - 0.2 * y);
            let (Some(pa), Some(pb)) = (
                project_ideal(&camera, &p),
                project_ideal(&camera, &(b_from_a * p)),
            ) else {
                continue;
            };
            if camera.contains(&pa, 0.0) && camera.contains(&pb, 0.0) {
                let noise_a = Vector2::new(gaussian(), gaussian());
                let noise_b = Vector2::new(gaussian(), gaussian());
                matches.push(TwoViewMatch::new(pa + noise_a, pb + noise_b, 0, 0));
            }
        }
        let data = prepare(&camera, &matches, 1.2);
        let r = b_from_a.rotation.to_rotation_matrix().into_inner();
        let k = camera.k_matrix();
        let inverse_k = inverse_intrinsics(&camera);
        let n = Vector3::new(-0.3, 0.2, 1.0);
        let h = k * (r + b_from_a.translation.vector * n.transpose() / 6.0) * inverse_k;
        let f =
            inverse_k.transpose() * crate::hat_matrix(&b_from_a.translation.vector) * r * inverse_k;
        let mut inliers = vec![false; matches.len()];
        score_homography(&data, &h, &mut inliers);
        let kept_h = inliers.iter().filter(|&&b| b).count() as f64 / matches.len() as f64;
        score_fundamental(&data, &f, &mut inliers);
        let kept_f = inliers.iter().filter(|&&b| b).count() as f64 / matches.len() as f64;
        assert!(matches.len() > 300);
        assert!(
            kept_h > 0.85 && kept_f > 0.85,
            "H keeps {kept_h}, F keeps {kept_f}"
        );
    }
}
