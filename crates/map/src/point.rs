use std::collections::BTreeMap;

use features::Descriptor;
use nalgebra::{Point3, Vector3};

use crate::ids::{KeyframeId, MapPointId};

/// A triangulated 3-D point and what is known about its observations.
#[derive(Clone, Debug)]
pub struct MapPoint {
    pub id: MapPointId,
    pub position: Point3<f64>,
    /// The observation descriptor with the least median distance to the others.
    pub descriptor: Descriptor,
    /// Mean unit viewing direction (point minus camera centre) over the observations.
    pub normal: Vector3<f64>,
    /// Distances within which the point can be re-detected (ORB's scale invariance).
    pub min_distance: f64,
    pub max_distance: f64,
    /// Observing keyframe → feature index in it.
    pub(crate) observations: BTreeMap<KeyframeId, usize>,
    /// The keyframe that created the point (its observation defines the distance range).
    pub reference_keyframe: KeyframeId,
    pub first_keyframe: KeyframeId,
    /// Frames in whose frustum the point was predicted to be / frames that matched it.
    pub visible: u32,
    pub found: u32,
}

impl MapPoint {
    pub fn observations(&self) -> &BTreeMap<KeyframeId, usize> {
        &self.observations
    }

    pub fn n_observations(&self) -> usize {
        self.observations.len()
    }

    /// `found / visible`, ORB-SLAM's culling criterion.
    pub fn found_ratio(&self) -> f64 {
        if self.visible == 0 {
            1.0
        } else {
            f64::from(self.found) / f64::from(self.visible)
        }
    }

    /// Pyramid level at which a point at `distance` is expected to be detected
    /// (ORB-SLAM's `PredictScale`).
    pub fn predict_octave(&self, distance: f64, scale_factor: f64, n_levels: usize) -> u8 {
        let ratio = self.max_distance / distance.max(f64::MIN_POSITIVE);
        let level = (ratio.ln() / scale_factor.ln()).ceil();
        level.clamp(0.0, (n_levels.max(1) - 1) as f64) as u8
    }
}
