//! A frame being tracked.

use std::sync::Arc;

use map::{KeyframeFeatures, MapPointId};
use nalgebra::{Isometry3, Point2};

/// The current frame: its features (shared with the keyframe it may become), the map point each
/// feature was matched to, and the pose once estimated.
#[derive(Clone, Debug)]
pub struct Frame {
    pub index: usize,
    pub timestamp: f64,
    pub features: Arc<KeyframeFeatures>,
    /// Per feature, the matched map point.
    pub points: Vec<Option<MapPointId>>,
    /// Per feature, whether pose optimisation rejected its match.
    pub outliers: Vec<bool>,
    pub camera_from_world: Isometry3<f64>,
}

impl Frame {
    pub fn new(index: usize, timestamp: f64, features: Arc<KeyframeFeatures>) -> Self {
        let n = features.len();
        Self {
            index,
            timestamp,
            features,
            points: vec![None; n],
            outliers: vec![false; n],
            camera_from_world: Isometry3::identity(),
        }
    }

    pub fn len(&self) -> usize {
        self.points.len()
    }

    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    pub fn undistorted(&self, index: usize) -> Point2<f64> {
        self.features.features.undistorted[index]
    }

    pub fn octave(&self, index: usize) -> u8 {
        self.features.features.keypoints[index].octave
    }

    pub fn scale_factor(&self) -> f64 {
        f64::from(self.features.features.scale_factor)
    }

    /// Matches that survived pose optimisation.
    pub fn inlier_count(&self) -> usize {
        self.points
            .iter()
            .zip(&self.outliers)
            .filter(|(p, o)| p.is_some() && !**o)
            .count()
    }

    /// Forgets the matches that pose optimisation rejected.
    pub fn drop_outliers(&mut self) {
        for (point, outlier) in self.points.iter_mut().zip(self.outliers.iter_mut()) {
            if *outlier {
                *point = None;
                *outlier = false;
            }
        }
    }

    pub fn clear_matches(&mut self) {
        self.points.iter_mut().for_each(|p| *p = None);
        self.outliers.iter_mut().for_each(|o| *o = false);
    }
}
