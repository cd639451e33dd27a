//! The map taken apart into plain values and put back together, for moving maps between
//! processes. Keyframe features are not part of it: they are immutable and shared, so a reader
//! that already holds them (tracking created every keyframe) re-attaches them by id instead of
//! receiving megabytes per snapshot.

use std::collections::BTreeMap;
use std::sync::Arc;

use features::Descriptor;
use nalgebra::{Isometry3, Point3, Vector3};

use crate::ids::{KeyframeId, MapPointId};
use crate::keyframe::{Keyframe, KeyframeFeatures};
use crate::map::{CulledKeyframe, Map, MapError};
use crate::point::MapPoint;

/// A keyframe without its features. Its feature → point slots are not stored: they are the
/// points' observations seen from the other side and are rebuilt from them.
#[derive(Clone, Debug, PartialEq)]
pub struct KeyframeParts {
    pub id: KeyframeId,
    pub frame_index: usize,
    pub timestamp: f64,
    pub camera_from_world: Isometry3<f64>,
    /// Covisible keyframes and weights, heaviest first.
    pub covisible: Vec<(KeyframeId, u32)>,
    /// Spanning-tree parent (children are rebuilt from the parents).
    pub parent: Option<KeyframeId>,
}

/// A map point with its observations (keyframe, feature index).
#[derive(Clone, Debug, PartialEq)]
pub struct PointParts {
    pub id: MapPointId,
    pub position: Point3<f64>,
    pub descriptor: Descriptor,
    pub normal: Vector3<f64>,
    pub min_distance: f64,
    pub max_distance: f64,
    pub observations: Vec<(KeyframeId, usize)>,
    pub reference_keyframe: KeyframeId,
    pub first_keyframe: KeyframeId,
    pub visible: u32,
    pub found: u32,
}

/// Everything of a [`Map`] but the keyframe features.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct MapParts {
    pub keyframes: Vec<KeyframeParts>,
    pub points: Vec<PointParts>,
    pub next_point_id: u64,
    pub origin: Option<KeyframeId>,
    /// Fused point → (survivor, epoch of the fusion).
    pub replaced: Vec<(MapPointId, MapPointId, u64)>,
    pub culled: Vec<(KeyframeId, CulledKeyframe)>,
    pub epoch: u64,
}

impl Map {
    /// The map as plain values, without keyframe features (see [`Map::from_parts`]).
    pub fn to_parts(&self) -> MapParts {
        let keyframes = self
            .keyframes()
            .map(|kf| KeyframeParts {
                id: kf.id,
                frame_index: kf.frame_index,
                timestamp: kf.timestamp,
                camera_from_world: kf.camera_from_world,
                covisible: kf.covisible.clone(),
                parent: kf.parent,
            })
            .collect();
        let mut points: Vec<PointParts> = self
            .points()
            .map(|p| PointParts {
                id: p.id,
                position: p.position,
                descriptor: p.descriptor,
                normal: p.normal,
                min_distance: p.min_distance,
                max_distance: p.max_distance,
                observations: p.observations.iter().map(|(&k, &i)| (k, i)).collect(),
                reference_keyframe: p.reference_keyframe,
                first_keyframe: p.first_keyframe,
                visible: p.visible,
                found: p.found,
            })
            .collect();
        points.sort_unstable_by_key(|p| p.id);
        let (next_point_id, origin, replaced, culled, epoch) = self.bookkeeping();
        MapParts {
            keyframes,
            points,
            next_point_id,
            origin,
            replaced: replaced.iter().map(|(&o, &(s, e))| (o, s, e)).collect(),
            culled: culled.iter().map(|(&k, &c)| (k, c)).collect(),
            epoch,
        }
    }

    /// Rebuilds a map from its parts; `features` gives each keyframe's features by id. Fails
    /// when a keyframe's features are missing or the parts do not form a consistent map
    /// (checked with [`Map::check_invariants`]), so untrusted parts cannot yield a broken map.
    pub fn from_parts(
        parts: MapParts,
        mut features: impl FnMut(KeyframeId) -> Option<Arc<KeyframeFeatures>>,
    ) -> Result<Map, MapError> {
        let mut keyframes: BTreeMap<KeyframeId, Keyframe> = BTreeMap::new();
        for kf in &parts.keyframes {
            let f = features(kf.id).ok_or(MapError::UnknownKeyframe(kf.id))?;
            let mut keyframe =
                Keyframe::new(kf.id, kf.frame_index, kf.timestamp, kf.camera_from_world, f);
            keyframe.covisible = kf.covisible.clone();
            keyframe.parent = kf.parent;
            if keyframes.insert(kf.id, keyframe).is_some() {
                return Err(MapError::DuplicateKeyframe(kf.id));
            }
        }
        for kf in &parts.keyframes {
            if let Some(parent) = kf.parent {
                let p = keyframes
                    .get_mut(&parent)
                    .ok_or(MapError::UnknownKeyframe(parent))?;
                p.children.insert(kf.id);
            }
        }
        let mut points = Vec::with_capacity(parts.points.len());
        for p in parts.points {
            for &(keyframe, index) in &p.observations {
                let kf = keyframes
                    .get_mut(&keyframe)
                    .ok_or(MapError::UnknownKeyframe(keyframe))?;
                let len = kf.points.len();
                match kf.points.get_mut(index) {
                    None => {
                        return Err(MapError::FeatureOutOfRange {
                            keyframe,
                            index,
                            len,
                        });
                    }
                    Some(Some(_)) => {
                        return Err(MapError::ObservationConflict {
                            keyframe,
                            index,
                            point: p.id,
                            why: "two points observed by the same feature",
                        });
                    }
                    Some(slot) => *slot = Some(p.id),
                }
            }
            points.push(MapPoint {
                id: p.id,
                position: p.position,
                descriptor: p.descriptor,
                normal: p.normal,
                min_distance: p.min_distance,
                max_distance: p.max_distance,
                observations: p.observations.into_iter().collect(),
                reference_keyframe: p.reference_keyframe,
                first_keyframe: p.first_keyframe,
                visible: p.visible,
                found: p.found,
            });
        }
        let map = Map::assemble(
            keyframes,
            points,
            parts.next_point_id,
            parts.origin,
            parts
                .replaced
                .into_iter()
                .map(|(o, s, e)| (o, (s, e)))
                .collect(),
            parts.culled.into_iter().collect(),
            parts.epoch,
        )?;
        map.check_invariants()?;
        Ok(map)
    }
}
