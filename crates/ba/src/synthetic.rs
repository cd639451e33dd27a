//! Synthetic local-BA windows with known ground truth: scene points in front of a short camera
//! path, observed over feature tracks of a few keyframes each, with ORB-SLAM-like pyramid-level
//! noise, a fraction of gross outliers and a perturbed starting point.

use geometry::PinholeCamera;
use geometry::se3::se3_exp;
use nalgebra::{Isometry3, Point3, Vector2, Vector3, Vector6};
use rand::{Rng, RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::camera::PoseCamera;
use crate::error::BaError;
use crate::problem::PoseProblem;

/// ORB-SLAM's pyramid: 8 levels, scale factor 1.2; the pixel noise at level `l` is `1.2^l`
/// pixels and the information `1/1.2^(2l)`.
const PYRAMID_LEVELS: i32 = 8;
const PYRAMID_SCALE: f64 = 1.2;

/// How to build a window.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WindowConfig {
    /// Keyframes optimised by the BA.
    pub local_keyframes: usize,
    /// Keyframes at the start of the path that see window points but are held fixed.
    pub fixed_keyframes: usize,
    /// New scene points per keyframe.
    pub points_per_keyframe: usize,
    /// Longest feature track (keyframes observing a point), at least 2.
    pub max_track_length: usize,
    /// Fraction of observations replaced by gross outliers (10–40 px off).
    pub outlier_fraction: f64,
    /// Noise of the level-0 keypoints, pixels.
    pub pixel_sigma: f64,
    /// Perturbation of the starting estimate: keyframe translation (m) and rotation (rad)
    /// standard deviations, and point position (m).
    pub pose_translation_sigma: f64,
    pub pose_rotation_sigma: f64,
    pub point_sigma: f64,
}

impl Default for WindowConfig {
    fn default() -> Self {
        Self {
            local_keyframes: 15,
            fixed_keyframes: 3,
            points_per_keyframe: 300,
            max_track_length: 8,
            outlier_fraction: 0.02,
            pixel_sigma: 1.0,
            pose_translation_sigma: 0.01,
            pose_rotation_sigma: 0.005,
            point_sigma: 0.03,
        }
    }
}

/// A window, its ground truth and which observations are the injected outliers.
#[derive(Debug, Clone)]
pub struct SyntheticWindow {
    pub problem: PoseProblem,
    pub true_cameras: Vec<Isometry3<f64>>,
    pub true_points: Vec<Vector3<f64>>,
    /// Whether each observation (in problem order) is a gross outlier.
    pub outlier: Vec<bool>,
}

/// The calibration of the synthetic camera (a VGA camera like EuRoC's).
pub fn synthetic_intrinsics() -> PinholeCamera {
    PinholeCamera {
        width: 640,
        height: 480,
        fx: 458.0,
        fy: 457.0,
        cx: 320.0,
        cy: 240.0,
        distortion: geometry::Distortion::default(),
    }
}

fn gaussian(rng: &mut impl Rng) -> f64 {
    // Box–Muller; rand_distr is not a workspace dependency and one normal is all we need.
    let u1: f64 = rng.random::<f64>().max(f64::MIN_POSITIVE);
    let u2: f64 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

fn gaussian3(rng: &mut impl Rng, sigma: f64) -> Vector3<f64> {
    Vector3::new(gaussian(rng), gaussian(rng), gaussian(rng)) * sigma
}

/// Builds a window; the same seed gives the same window. Fails only for a configuration with
/// non-finite noise levels (the observation it would add is named).
pub fn local_window(config: &WindowConfig, seed: u64) -> Result<SyntheticWindow, BaError> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let intrinsics = synthetic_intrinsics();
    let n_keyframes = config.fixed_keyframes + config.local_keyframes;
    // A forward-and-sideways walk, 8 cm between keyframes, slowly yawing.
    let true_cameras: Vec<Isometry3<f64>> = (0..n_keyframes)
        .map(|k| {
            let s = k as f64;
            let world_from_camera = se3_exp(&Vector6::new(
                0.06 * s,
                0.01 * (0.7 * s).sin(),
                0.05 * s,
                0.005 * (0.5 * s).cos(),
                0.015 * s,
                0.0,
            ));
            world_from_camera.inverse()
        })
        .collect();

    let mut problem = PoseProblem::new();
    let mut start_cameras = Vec::with_capacity(n_keyframes);
    for (k, truth) in true_cameras.iter().enumerate() {
        let fixed = k < config.fixed_keyframes;
        let estimate = if fixed {
            *truth
        } else {
            let mut xi = Vector6::zeros();
            xi.fixed_rows_mut::<3>(0)
                .copy_from(&gaussian3(&mut rng, config.pose_translation_sigma));
            xi.fixed_rows_mut::<3>(3)
                .copy_from(&gaussian3(&mut rng, config.pose_rotation_sigma));
            se3_exp(&xi) * truth
        };
        start_cameras.push(estimate);
        problem.add_camera(PoseCamera::new(estimate, intrinsics), fixed);
    }

    let mut true_points = Vec::new();
    let mut outlier = Vec::new();
    let n_points = config.points_per_keyframe * n_keyframes;
    let max_track = config.max_track_length.max(2);
    while true_points.len() < n_points {
        // A point first seen by keyframe `first`, tracked over the next `length` keyframes.
        let first = rng.random_range(0..n_keyframes);
        let length = rng.random_range(2..=max_track).min(n_keyframes - first);
        if length < 2 {
            continue;
        }
        let pixel = Vector2::new(
            rng.random_range(20.0..f64::from(intrinsics.width) - 20.0),
            rng.random_range(20.0..f64::from(intrinsics.height) - 20.0),
        );
        let depth = rng.random_range(2.0..12.0);
        let bearing = Vector3::new(
            (pixel.x - intrinsics.cx) / intrinsics.fx,
            (pixel.y - intrinsics.cy) / intrinsics.fy,
            1.0,
        );
        let world = true_cameras[first].inverse() * Point3::from(bearing * depth);
        let visible: Vec<(usize, Vector2<f64>)> = (first..first + length)
            .filter_map(|k| {
                let c = true_cameras[k] * world;
                let p = intrinsics.project(&c)?;
                intrinsics
                    .contains(&p, 1.0)
                    .then_some((k, Vector2::new(p.x, p.y)))
            })
            .collect();
        if visible.len() < 2 {
            continue;
        }
        let start = world.coords + gaussian3(&mut rng, config.point_sigma);
        let index = problem.add_point(start, false);
        true_points.push(world.coords);
        for (k, clean) in visible {
            let level = rng.random_range(0..PYRAMID_LEVELS);
            let level_scale = PYRAMID_SCALE.powi(level);
            let sigma = config.pixel_sigma * level_scale;
            let is_outlier = rng.random::<f64>() < config.outlier_fraction;
            let measurement = if is_outlier {
                let angle = rng.random_range(0.0..std::f64::consts::TAU);
                let distance = rng.random_range(10.0..40.0);
                clean + Vector2::new(angle.cos(), angle.sin()) * distance
            } else {
                clean + Vector2::new(gaussian(&mut rng), gaussian(&mut rng)) * sigma
            };
            // ORB-SLAM weighs a keypoint by 1/σ² of its level (σ = 1.2^level), whatever the
            // actual noise.
            problem.add_observation(k, index, measurement, 1.0 / (level_scale * level_scale))?;
            outlier.push(is_outlier);
        }
    }
    Ok(SyntheticWindow {
        problem,
        true_cameras,
        true_points,
        outlier,
    })
}
