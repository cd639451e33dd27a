use std::collections::BTreeSet;
use std::sync::Arc;

use features::{Features, grid::FeatureGrid};
use geometry::PinholeCamera;
use nalgebra::{Isometry3, Point3};

use crate::ids::{KeyframeId, MapPointId};

/// What a keyframe saw: extracted once by tracking, never modified, shared by every snapshot.
#[derive(Debug)]
pub struct KeyframeFeatures {
    pub camera: PinholeCamera,
    pub features: Features,
    /// Grid over the undistorted keypoints for projection-guided search.
    pub grid: FeatureGrid,
}

impl KeyframeFeatures {
    pub fn new(camera: PinholeCamera, features: Features) -> Self {
        let grid = FeatureGrid::from_features(&features);
        Self {
            camera,
            features,
            grid,
        }
    }

    pub fn len(&self) -> usize {
        self.features.len()
    }

    pub fn is_empty(&self) -> bool {
        self.features.is_empty()
    }

    /// `scale_factor^octave`: the size of one pixel of `octave` in level-0 pixels.
    pub fn level_scale(&self, octave: u8) -> f64 {
        f64::from(self.features.scale_factor).powi(i32::from(octave))
    }
}

/// A keyframe in the map.
#[derive(Clone, Debug)]
pub struct Keyframe {
    pub id: KeyframeId,
    /// Index of the source frame in its sequence, and its timestamp (seconds).
    pub frame_index: usize,
    pub timestamp: f64,
    pub camera_from_world: Isometry3<f64>,
    pub features: Arc<KeyframeFeatures>,
    /// Per feature, the map point it observes.
    pub(crate) points: Vec<Option<MapPointId>>,
    /// Covisible keyframes and their weights (shared map points), heaviest first.
    pub(crate) covisible: Vec<(KeyframeId, u32)>,
    pub(crate) parent: Option<KeyframeId>,
    pub(crate) children: BTreeSet<KeyframeId>,
}

impl Keyframe {
    /// A keyframe whose features observe no map point yet.
    pub fn new(
        id: KeyframeId,
        frame_index: usize,
        timestamp: f64,
        camera_from_world: Isometry3<f64>,
        features: Arc<KeyframeFeatures>,
    ) -> Self {
        let n = features.len();
        Self {
            id,
            frame_index,
            timestamp,
            camera_from_world,
            features,
            points: vec![None; n],
            covisible: Vec::new(),
            parent: None,
            children: BTreeSet::new(),
        }
    }

    pub fn world_from_camera(&self) -> Isometry3<f64> {
        self.camera_from_world.inverse()
    }

    /// Camera centre in world coordinates.
    pub fn center(&self) -> Point3<f64> {
        Point3::from(
            self.camera_from_world
                .inverse_transform_vector(&-self.camera_from_world.translation.vector),
        )
    }

    /// The map point observed by feature `index`, if any.
    pub fn point(&self, index: usize) -> Option<MapPointId> {
        self.points.get(index).copied().flatten()
    }

    /// Per feature, the observed map point.
    pub fn points(&self) -> &[Option<MapPointId>] {
        &self.points
    }

    /// Sets the feature → map point associations found by tracking, before the keyframe is
    /// inserted into the map (which turns them into two-way observations). Extra entries are
    /// ignored, missing ones are `None`.
    pub fn set_associations(&mut self, mut points: Vec<Option<MapPointId>>) {
        points.resize(self.features.len(), None);
        self.points = points;
    }

    /// Number of features that observe a map point.
    pub fn tracked_points(&self) -> usize {
        self.points.iter().filter(|p| p.is_some()).count()
    }

    /// Covisible keyframes with weights, heaviest first.
    pub fn covisible(&self) -> &[(KeyframeId, u32)] {
        &self.covisible
    }

    /// The `n` most covisible keyframes.
    pub fn best_covisible(&self, n: usize) -> impl Iterator<Item = KeyframeId> + '_ {
        self.covisible.iter().take(n).map(|&(id, _)| id)
    }

    pub fn covisibility_weight(&self, other: KeyframeId) -> u32 {
        self.covisible
            .iter()
            .find(|&&(id, _)| id == other)
            .map_or(0, |&(_, w)| w)
    }

    pub fn parent(&self) -> Option<KeyframeId> {
        self.parent
    }

    pub fn children(&self) -> &BTreeSet<KeyframeId> {
        &self.children
    }
}
