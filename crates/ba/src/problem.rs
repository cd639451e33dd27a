//! The bundle-adjustment problem: camera blocks, 3-D points and 2-D observations.

use nalgebra::{Vector2, Vector3};

use crate::camera::{BalCamera, CameraBlock, PoseCamera};
use crate::error::BaError;
use crate::robust::RobustKernel;

/// One measurement of point `point` in camera `camera`.
///
/// `information` is the scalar weight `1/σ²` of an isotropic measurement noise (ORB-SLAM uses
/// `1/σ²` of the keypoint's pyramid level); the squared error of the observation is
/// `chi² = information · ‖predicted − measurement‖²`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Observation {
    pub camera: usize,
    pub point: usize,
    pub measurement: Vector2<f64>,
    pub information: f64,
}

/// The error of one observation at the current estimate (see [`Problem::observation_errors`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ObservationError {
    /// `information · ‖predicted − measurement‖²` (no robust kernel).
    pub chi2: f64,
    /// Depth of the point in the camera (≤ 0: behind it).
    pub depth: f64,
}

impl ObservationError {
    /// ORB-SLAM's test after local BA: an outlier has `chi² > chi2_threshold` or depth ≤ 0
    /// (a non-finite chi² is an outlier too).
    pub fn is_outlier(&self, chi2_threshold: f64) -> bool {
        self.chi2.is_nan() || self.chi2 > chi2_threshold || self.depth.is_nan() || self.depth <= 0.0
    }
}

/// A bundle-adjustment problem over camera blocks `C` (tangent dimension `D`) and 3-D points.
///
/// Cameras and points can be fixed (held constant). Gauge: with at least one fixed camera (local
/// BA fixes the border keyframes) the similarity gauge of monocular BA is fixed up to scale,
/// which two fixed cameras with a baseline pin down too; with nothing fixed (BAL, global BA from
/// scratch) the problem has a 7-dimensional null space and the Levenberg–Marquardt damping keeps
/// the normal equations regular, as in Ceres.
#[derive(Debug, Clone)]
pub struct Problem<C, const D: usize> {
    cameras: Vec<C>,
    camera_fixed: Vec<bool>,
    points: Vec<Vector3<f64>>,
    point_fixed: Vec<bool>,
    observations: Vec<Observation>,
}

/// Local and global BA on SE(3) keyframe poses.
pub type PoseProblem = Problem<PoseCamera, 6>;
/// A "Bundle Adjustment in the Large" problem.
pub type BalProblem = Problem<BalCamera, 9>;

impl<C: CameraBlock<D>, const D: usize> Default for Problem<C, D> {
    fn default() -> Self {
        Self::new()
    }
}

impl<C: CameraBlock<D>, const D: usize> Problem<C, D> {
    pub fn new() -> Self {
        Self {
            cameras: Vec::new(),
            camera_fixed: Vec::new(),
            points: Vec::new(),
            point_fixed: Vec::new(),
            observations: Vec::new(),
        }
    }

    /// Adds a camera block and returns its index.
    pub fn add_camera(&mut self, camera: C, fixed: bool) -> usize {
        self.cameras.push(camera);
        self.camera_fixed.push(fixed);
        self.cameras.len() - 1
    }

    /// Adds a point (world coordinates) and returns its index.
    pub fn add_point(&mut self, point: Vector3<f64>, fixed: bool) -> usize {
        self.points.push(point);
        self.point_fixed.push(fixed);
        self.points.len() - 1
    }

    /// Adds an observation; fails if it names a camera or point that does not exist or carries a
    /// non-finite measurement or a non-positive weight.
    pub fn add_observation(
        &mut self,
        camera: usize,
        point: usize,
        measurement: Vector2<f64>,
        information: f64,
    ) -> Result<usize, BaError> {
        let observation = Observation {
            camera,
            point,
            measurement,
            information,
        };
        let index = self.observations.len();
        self.check_observation(index, &observation)?;
        self.observations.push(observation);
        Ok(index)
    }

    fn check_observation(&self, index: usize, o: &Observation) -> Result<(), BaError> {
        if o.camera >= self.cameras.len() {
            return Err(BaError::MissingCamera {
                observation: index,
                camera: o.camera,
                cameras: self.cameras.len(),
            });
        }
        if o.point >= self.points.len() {
            return Err(BaError::MissingPoint {
                observation: index,
                point: o.point,
                points: self.points.len(),
            });
        }
        if !o.measurement.iter().all(|v| v.is_finite()) {
            return Err(BaError::NonFiniteMeasurement { observation: index });
        }
        if !(o.information.is_finite() && o.information > 0.0) {
            return Err(BaError::BadInformation {
                observation: index,
                value: o.information,
            });
        }
        Ok(())
    }

    /// Checks every camera, point and observation; the solver calls this first.
    pub fn validate(&self) -> Result<(), BaError> {
        if let Some(camera) = self.cameras.iter().position(|c| !c.is_finite()) {
            return Err(BaError::NonFiniteCamera { camera });
        }
        if let Some(point) = self
            .points
            .iter()
            .position(|p| !p.iter().all(|v| v.is_finite()))
        {
            return Err(BaError::NonFinitePoint { point });
        }
        for (index, o) in self.observations.iter().enumerate() {
            self.check_observation(index, o)?;
        }
        Ok(())
    }

    pub fn cameras(&self) -> &[C] {
        &self.cameras
    }

    pub fn points(&self) -> &[Vector3<f64>] {
        &self.points
    }

    pub fn observations(&self) -> &[Observation] {
        &self.observations
    }

    pub fn camera(&self, index: usize) -> Option<&C> {
        self.cameras.get(index)
    }

    pub fn point(&self, index: usize) -> Option<&Vector3<f64>> {
        self.points.get(index)
    }

    pub fn camera_mut(&mut self, index: usize) -> Option<&mut C> {
        self.cameras.get_mut(index)
    }

    pub fn point_mut(&mut self, index: usize) -> Option<&mut Vector3<f64>> {
        self.points.get_mut(index)
    }

    pub fn is_camera_fixed(&self, index: usize) -> bool {
        self.camera_fixed.get(index).copied().unwrap_or(false)
    }

    pub fn is_point_fixed(&self, index: usize) -> bool {
        self.point_fixed.get(index).copied().unwrap_or(false)
    }

    /// Fixes or frees a camera; ignored for an index out of range.
    pub fn set_camera_fixed(&mut self, index: usize, fixed: bool) {
        if let Some(flag) = self.camera_fixed.get_mut(index) {
            *flag = fixed;
        }
    }

    /// Fixes or frees a point; ignored for an index out of range.
    pub fn set_point_fixed(&mut self, index: usize, fixed: bool) {
        if let Some(flag) = self.point_fixed.get_mut(index) {
            *flag = fixed;
        }
    }

    pub(crate) fn fixed_flags(&self) -> (&[bool], &[bool]) {
        (&self.camera_fixed, &self.point_fixed)
    }

    pub(crate) fn parameters_mut(&mut self) -> (&mut [C], &mut [Vector3<f64>]) {
        (&mut self.cameras, &mut self.points)
    }

    /// Removes the observations whose index `keep` rejects (e.g. the outliers found by
    /// [`Problem::outliers`]); indices of the remaining observations shift down.
    pub fn retain_observations(&mut self, mut keep: impl FnMut(usize, &Observation) -> bool) {
        let mut index = 0;
        self.observations.retain(|o| {
            let kept = keep(index, o);
            index += 1;
            kept
        });
    }

    /// Per-observation chi² and depth at the current estimate, in observation order.
    pub fn observation_errors(&self) -> Vec<ObservationError> {
        let prepared: Vec<C::Prepared> = self.cameras.iter().map(|c| c.prepare()).collect();
        self.observations
            .iter()
            .map(|o| {
                let projection = C::project(&prepared[o.camera], &self.points[o.point]);
                ObservationError {
                    chi2: o.information * (projection.predicted - o.measurement).norm_squared(),
                    depth: projection.depth,
                }
            })
            .collect()
    }

    /// Indices of the observations that fail ORB-SLAM's outlier test
    /// ([`ObservationError::is_outlier`]).
    pub fn outliers(&self, chi2_threshold: f64) -> Vec<usize> {
        self.observation_errors()
            .iter()
            .enumerate()
            .filter(|(_, e)| e.is_outlier(chi2_threshold))
            .map(|(i, _)| i)
            .collect()
    }

    /// Ceres-convention cost `½ Σ ρ(chi²)` at the current estimate.
    pub fn cost(&self, kernel: RobustKernel) -> f64 {
        self.observation_errors()
            .iter()
            .map(|e| 0.5 * kernel.rho(e.chi2))
            .sum()
    }
}
