//! The data brought into one display frame: each agent's estimate Sim(3)-aligned to its
//! ground truth (as `evo_ape -as` does, through `eval::ate`), the extent of the scene and the
//! up direction the orbit camera turns around.

use eval::{Alignment, LatencyStats, Trajectory};
use geometry::Sim3;
use nalgebra::{Isometry3, Point3, UnitQuaternion, Vector3};

use crate::model::{AgentId, RunData, StampedPose};

/// A camera pose in the display frame (after the alignment; `scale` is the alignment's, for
/// sizing the camera's frustum like the rest of the estimate).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DisplayPose {
    pub timestamp_s: f64,
    pub position: Vector3<f64>,
    pub rotation: UnitQuaternion<f64>,
}

impl DisplayPose {
    fn new(timestamp_s: f64, world_from_camera: &Isometry3<f64>, gt_from_est: &Sim3) -> Self {
        Self {
            timestamp_s,
            position: gt_from_est
                .transform_point(&Point3::from(world_from_camera.translation.vector))
                .coords,
            rotation: gt_from_est.rotation * world_from_camera.rotation,
        }
    }
}

/// One agent in the display frame.
#[derive(Debug, Clone)]
pub struct SceneAgent {
    pub agent: AgentId,
    pub estimate: Vec<DisplayPose>,
    pub ground_truth: Vec<DisplayPose>,
    pub keyframes: Vec<DisplayPose>,
    pub final_keyframes: Vec<DisplayPose>,
    pub points: Vec<[f32; 3]>,
    pub final_at_s: f64,
    /// `Some` when the estimate was aligned to ground truth: ATE RMSE in ground-truth units.
    pub ate_rmse: Option<f64>,
    pub scale: f64,
    pub latency: LatencyStats,
}

/// Everything in one frame, with its extent.
#[derive(Debug, Clone)]
pub struct Scene {
    pub agents: Vec<SceneAgent>,
    pub center: Vector3<f64>,
    /// Half the diagonal of the trajectories' bounding box (at least a small positive value).
    pub radius: f64,
    /// The direction shown as up (the normal of the trajectories' best-fit plane, turned to
    /// the cameras' up side).
    pub up: Vector3<f64>,
    /// What could not be done (an alignment that failed, …).
    pub notes: Vec<String>,
}

fn trajectory(poses: &[StampedPose]) -> Option<Trajectory> {
    Trajectory::new(
        poses.iter().map(|p| p.timestamp_s).collect(),
        poses.iter().map(|p| p.world_from_camera).collect(),
    )
    .ok()
}

/// The ground-truth-from-estimate similarity of an agent, when it can be had.
fn alignment(
    estimate: &[StampedPose],
    ground_truth: &[StampedPose],
) -> Result<(Sim3, f64), String> {
    if ground_truth.is_empty() {
        return Err("no ground truth".into());
    }
    let (Some(est), Some(gt)) = (trajectory(estimate), trajectory(ground_truth)) else {
        return Err("invalid trajectory".into());
    };
    eval::ate(&est, &gt, Alignment::Sim3)
        .map(|r| (r.alignment, r.rmse))
        .map_err(|e| e.to_string())
}

pub fn prepare(data: &RunData) -> Scene {
    let mut notes = Vec::new();
    let mut agents = Vec::new();
    for run in &data.agents {
        let (gt_from_est, ate_rmse) = match alignment(&run.estimate, &run.ground_truth) {
            Ok((sim3, rmse)) => (sim3, Some(rmse)),
            Err(why) => {
                if !run.ground_truth.is_empty() {
                    notes.push(format!(
                        "agent {}: not aligned to ground truth ({why}); shown in its own frame",
                        run.agent.0
                    ));
                }
                (Sim3::identity(), None)
            }
        };
        let identity = Sim3::identity();
        let show = |poses: &[StampedPose], sim3: &Sim3| -> Vec<DisplayPose> {
            poses
                .iter()
                .map(|p| DisplayPose::new(p.timestamp_s, &p.world_from_camera, sim3))
                .collect()
        };
        let points = run
            .points
            .iter()
            .map(|p| {
                let q = gt_from_est.transform_point(p);
                [q.x as f32, q.y as f32, q.z as f32]
            })
            .collect();
        let samples: Vec<f64> = run.latency_ms.iter().map(|&(_, ms)| ms).collect();
        agents.push(SceneAgent {
            agent: run.agent,
            estimate: show(&run.estimate, &gt_from_est),
            // Ground truth is the display frame.
            ground_truth: show(&run.ground_truth, &identity),
            keyframes: run
                .keyframes
                .iter()
                .map(|k| DisplayPose::new(k.created_s, &k.world_from_camera, &gt_from_est))
                .collect(),
            final_keyframes: run
                .final_keyframes
                .iter()
                .map(|k| DisplayPose::new(run.final_at_s, k, &gt_from_est))
                .collect(),
            points,
            final_at_s: run.final_at_s,
            ate_rmse,
            scale: gt_from_est.scale,
            latency: LatencyStats::from_samples(&samples),
        });
    }
    let positions: Vec<Vector3<f64>> = agents
        .iter()
        .flat_map(|a| {
            a.estimate
                .iter()
                .chain(&a.ground_truth)
                .chain(&a.final_keyframes)
        })
        .map(|p| p.position)
        .filter(|p| p.iter().all(|v| v.is_finite()))
        .collect();
    let (center, radius) = extent(&positions, &agents);
    let up = up_direction(&agents, &positions);
    Scene {
        agents,
        center,
        radius,
        up,
        notes,
    }
}

/// Centre and half-diagonal of the trajectories' box; with no trajectory, of the points'.
fn extent(positions: &[Vector3<f64>], agents: &[SceneAgent]) -> (Vector3<f64>, f64) {
    let from_points: Vec<Vector3<f64>>;
    let positions = if positions.is_empty() {
        from_points = agents
            .iter()
            .flat_map(|a| a.points.iter())
            .map(|p| Vector3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2])))
            .filter(|p| p.iter().all(|v| v.is_finite()))
            .collect();
        &from_points
    } else {
        positions
    };
    let Some(first) = positions.first() else {
        return (Vector3::zeros(), 1.0);
    };
    let (lo, hi) = positions
        .iter()
        .fold((*first, *first), |(lo, hi), p| (lo.inf(p), hi.sup(p)));
    let radius = ((hi - lo).norm() / 2.0).max(1e-3);
    ((lo + hi) / 2.0, radius)
}

/// Normal of the best-fit plane of the positions (a robot or a car moves roughly in a plane),
/// pointing to the cameras' up side (camera −y); the cameras' mean up when the positions do not
/// span a plane.
fn up_direction(agents: &[SceneAgent], positions: &[Vector3<f64>]) -> Vector3<f64> {
    let camera_up: Vector3<f64> = agents
        .iter()
        .flat_map(|a| a.estimate.iter().chain(&a.ground_truth))
        .map(|p| p.rotation * -Vector3::y())
        .sum();
    let camera_up = camera_up
        .try_normalize(1e-9)
        .unwrap_or_else(|| -Vector3::y());
    if positions.len() < 3 {
        return camera_up;
    }
    let n = positions.len() as f64;
    let mean = positions.iter().sum::<Vector3<f64>>() / n;
    let covariance = positions
        .iter()
        .map(|p| (p - mean) * (p - mean).transpose())
        .sum::<nalgebra::Matrix3<f64>>()
        / n;
    let eigen = covariance.symmetric_eigen();
    let mut order = [0usize, 1, 2];
    order.sort_by(|&a, &b| eigen.eigenvalues[a].total_cmp(&eigen.eigenvalues[b]));
    let (smallest, middle) = (eigen.eigenvalues[order[0]], eigen.eigenvalues[order[1]]);
    // A line or a point has no plane: keep the cameras' up.
    if middle.is_nan() || middle <= 0.0 || smallest > 0.5 * middle {
        return camera_up;
    }
    let normal = eigen.eigenvectors.column(order[0]).into_owned();
    if normal.dot(&camera_up) < 0.0 {
        -normal
    } else {
        normal
    }
}
