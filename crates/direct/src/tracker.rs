//! Frame-to-keyframe direct alignment: Huber-weighted Gauss–Newton (Levenberg–Marquardt
//! damped) on SE(3), coarse to fine over the pyramid, one streaming pass over the residuals
//! per iteration.
//!
//! Residual of keyframe point `X` (keyframe frame) with intensity `I_k`:
//! `r = I_c(π(T·X)) − I_k`, `T = camera_from_keyframe`. Perturbations are on the left
//! (`T ← exp(δ)·T`, `δ = [ρ; φ]`, as `geometry::se3`), so with `p = T·X`,
//! `∂r/∂δ = ∇I_c · ∂π/∂p · [I | −[p]×]`.

use geometry::se3::left_perturb;
use nalgebra::{Isometry3, Matrix3, Vector3};

use crate::error::DirectError;
use crate::keyframe::{KeyPoint, Keyframe};
use crate::normal::{NormalEquations, ResidualRow};
use crate::pyramid::{Pyramid, PyramidLevel};

/// Solver settings.
#[derive(Debug, Clone, PartialEq)]
pub struct TrackerConfig {
    /// Huber threshold on the photometric residual (grey levels).
    pub huber_delta: f32,
    /// Iterations per level, finest first (the coarse levels are cheap and converge the most).
    pub max_iterations: Vec<usize>,
    /// A level stops when the step is below this (norm of `δ`, metres and radians mixed).
    pub min_step: f64,
    /// Fewer valid residuals than this fraction of a level's points is a tracking failure.
    pub min_valid_fraction: f64,
    /// Points behind or this close to the camera are skipped (m).
    pub min_depth: f32,
}

impl Default for TrackerConfig {
    fn default() -> Self {
        Self {
            huber_delta: 10.0,
            max_iterations: vec![6, 8, 10, 12, 12, 12, 12, 12],
            min_step: 1e-5,
            min_valid_fraction: 0.2,
            min_depth: 0.05,
        }
    }
}

/// The normal equations of one pass plus the robust cost they were built at.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Linearisation {
    pub normal: NormalEquations,
    /// `Σ ρ_Huber(r)` over the valid residuals.
    pub huber_cost: f64,
    pub valid: usize,
}

impl Linearisation {
    pub fn mean_cost(&self) -> f64 {
        if self.valid == 0 {
            f64::INFINITY
        } else {
            self.huber_cost / self.valid as f64
        }
    }
}

/// Per-level outcome.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LevelStats {
    pub level: usize,
    pub iterations: usize,
    pub points: usize,
    pub valid: usize,
    /// Mean Huber cost at the level's final pose.
    pub mean_cost: f64,
}

/// Result of tracking one frame against a keyframe.
#[derive(Debug, Clone, PartialEq)]
pub struct TrackResult {
    pub camera_from_keyframe: Isometry3<f64>,
    /// Coarsest level first, in the order they ran.
    pub levels: Vec<LevelStats>,
}

impl TrackResult {
    /// Fraction of the finest level's points that projected into the frame.
    pub fn valid_fraction(&self) -> f64 {
        self.levels
            .last()
            .map_or(0.0, |l| l.valid as f64 / l.points.max(1) as f64)
    }

    /// Mean Huber cost at the finest level.
    pub fn mean_cost(&self) -> f64 {
        self.levels.last().map_or(f64::INFINITY, |l| l.mean_cost)
    }
}

/// `camera_from_keyframe` in `f32`, for the per-point transform.
#[derive(Debug, Clone, Copy)]
pub struct PoseF32 {
    rotation: [[f32; 3]; 3],
    translation: [f32; 3],
}

impl PoseF32 {
    pub fn new(camera_from_keyframe: &Isometry3<f64>) -> Self {
        let r: Matrix3<f64> = camera_from_keyframe
            .rotation
            .to_rotation_matrix()
            .into_inner();
        let t: Vector3<f64> = camera_from_keyframe.translation.vector;
        Self {
            rotation: std::array::from_fn(|i| std::array::from_fn(|j| r[(i, j)] as f32)),
            translation: std::array::from_fn(|i| t[i] as f32),
        }
    }
}

/// Huber weight `min(1, δ/|r|)` and cost.
#[inline(always)]
fn huber(residual: f32, delta: f32) -> (f32, f32) {
    let a = residual.abs();
    if a <= delta {
        (1.0, 0.5 * residual * residual)
    } else {
        (delta / a, delta * (a - 0.5 * delta))
    }
}

/// The row of one keyframe point at `pose`, with its Huber cost, or `None` when it projects
/// outside the frame's interpolation interior or too close to the camera.
#[inline(always)]
pub fn residual_row(
    point: &KeyPoint,
    frame: &PyramidLevel,
    pose: &PoseF32,
    huber_delta: f32,
    min_depth: f32,
) -> Option<(ResidualRow, f32)> {
    let [x, y, z] = point.point_in_keyframe;
    let r = &pose.rotation;
    let t = &pose.translation;
    let px = r[0][0] * x + r[0][1] * y + r[0][2] * z + t[0];
    let py = r[1][0] * x + r[1][1] * y + r[1][2] * z + t[1];
    let pz = r[2][0] * x + r[2][1] * y + r[2][2] * z + t[2];
    // Also rejects NaN.
    if pz.is_nan() || pz <= min_depth {
        return None;
    }
    let c = &frame.camera;
    let inv_z = 1.0 / pz;
    let u = c.fx * px * inv_z + c.cx;
    let v = c.fy * py * inv_z + c.cy;
    let [intensity, gx, gy] = frame.sample(u, v)?;
    let residual = intensity - point.intensity;
    let (weight, cost) = huber(residual, huber_delta);
    // a = ∇I · ∂π/∂p; J = [a, p × a].
    let a0 = gx * c.fx * inv_z;
    let a1 = gy * c.fy * inv_z;
    let a2 = -(a0 * px + a1 * py) * inv_z;
    let jacobian = [
        a0,
        a1,
        a2,
        py * a2 - pz * a1,
        pz * a0 - px * a2,
        px * a1 - py * a0,
    ];
    Some((
        ResidualRow {
            jacobian: jacobian.map(f64::from),
            residual: f64::from(residual),
            weight: f64::from(weight),
        },
        cost,
    ))
}

/// One streaming pass: every point's residual, weight and Jacobian straight into the 21 + 6
/// accumulators (no per-point storage).
pub fn linearise(
    points: &[KeyPoint],
    frame: &PyramidLevel,
    camera_from_keyframe: &Isometry3<f64>,
    config: &TrackerConfig,
) -> Linearisation {
    let pose = PoseF32::new(camera_from_keyframe);
    let mut normal = NormalEquations::default();
    let mut huber_cost = 0.0f64;
    for point in points {
        if let Some((row, cost)) =
            residual_row(point, frame, &pose, config.huber_delta, config.min_depth)
        {
            normal.add(&row.jacobian, row.residual, row.weight);
            huber_cost += f64::from(cost);
        }
    }
    Linearisation {
        valid: normal.count,
        normal,
        huber_cost,
    }
}

/// Aligns `frame` to `keyframe`, coarse to fine, from `initial_camera_from_keyframe` (e.g. the
/// last frame's pose, or a constant-velocity prediction).
pub fn track(
    keyframe: &Keyframe,
    frame: &Pyramid,
    initial_camera_from_keyframe: &Isometry3<f64>,
    config: &TrackerConfig,
) -> Result<TrackResult, DirectError> {
    let levels = keyframe.pyramid.levels.len();
    if frame.levels.len() != levels {
        return Err(DirectError::InvalidParameter(format!(
            "frame pyramid has {} levels, keyframe {levels}",
            frame.levels.len()
        )));
    }
    for (k, f) in keyframe.pyramid.levels.iter().zip(&frame.levels) {
        if k.camera != f.camera {
            return Err(DirectError::SizeMismatch {
                what: "frame pyramid level",
                got_width: f.camera.width,
                got_height: f.camera.height,
                width: k.camera.width,
                height: k.camera.height,
            });
        }
    }
    let mut camera_from_keyframe = *initial_camera_from_keyframe;
    let mut stats = Vec::with_capacity(levels);
    for level in (0..levels).rev() {
        let points = &keyframe.points[level];
        let frame_level = &frame.levels[level];
        let max_iterations = config.max_iterations.get(level).copied().unwrap_or(10);
        let mut current = linearise(points, frame_level, &camera_from_keyframe, config);
        let min_valid = (config.min_valid_fraction * points.len() as f64).ceil() as usize;
        if current.valid < min_valid.max(6) {
            // A coarse level with few points says little; only the finest may fail.
            if level == 0 || points.len() >= 50 {
                return Err(DirectError::TooFewResiduals {
                    level,
                    valid: current.valid,
                    selected: points.len(),
                });
            }
            continue;
        }
        let mut lambda = 0.0f64;
        let mut iterations = 0;
        while iterations < max_iterations {
            iterations += 1;
            let Some(step) = current.normal.solve(lambda) else {
                return Err(DirectError::Singular);
            };
            let candidate_pose = left_perturb(&camera_from_keyframe, &step);
            let candidate = linearise(points, frame_level, &candidate_pose, config);
            if candidate.valid >= min_valid.max(6) && candidate.mean_cost() < current.mean_cost() {
                camera_from_keyframe = candidate_pose;
                current = candidate;
                lambda = if lambda < 1e-3 { 0.0 } else { lambda * 0.25 };
                if step.norm() < config.min_step {
                    break;
                }
            } else {
                // Rejected: damp harder; a tiny rejected step means converged.
                if step.norm() < config.min_step {
                    break;
                }
                lambda = if lambda == 0.0 { 1e-2 } else { lambda * 8.0 };
            }
        }
        stats.push(LevelStats {
            level,
            iterations,
            points: points.len(),
            valid: current.valid,
            mean_cost: current.mean_cost(),
        });
    }
    Ok(TrackResult {
        camera_from_keyframe,
        levels: stats,
    })
}
