//! The edge's copy of one agent's maps, built from what arrived: submaps merged by id (a later
//! version of a keyframe or point replaces the earlier one), map operations replayed, removals
//! applied. The same type describes a device map ([`MapReplica::from_map`]) so the two can be
//! compared.

use std::collections::BTreeMap;

use map::Map;
use map_codec::{Descriptor, Submap};
use nalgebra::Isometry3;

/// A keyframe as the edge knows it.
#[derive(Clone, Debug, PartialEq)]
pub struct ReplicaKeyframe {
    pub camera_from_world: Isometry3<f64>,
    /// Observed point → the observing feature's keypoint and descriptor.
    pub observations: BTreeMap<u64, ([f32; 2], Descriptor)>,
    /// Every feature of the keyframe, when it arrived whole (map operations send keyframes so;
    /// submaps are streamlined to the observing features).
    pub features: Vec<([f32; 2], Descriptor)>,
}

/// A map point as the edge knows it.
#[derive(Clone, Debug, PartialEq)]
pub struct ReplicaPoint {
    pub position: [f32; 3],
    pub descriptor: Descriptor,
}

/// One map (the agent's active map or one it gave up).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ReplicaMap {
    pub keyframes: BTreeMap<u64, ReplicaKeyframe>,
    pub points: BTreeMap<u64, ReplicaPoint>,
}

/// What the edge holds for one agent: its maps by map id.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct MapReplica {
    pub maps: BTreeMap<u32, ReplicaMap>,
}

/// What applying one message changed.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Applied {
    pub keyframes: usize,
    pub points: usize,
    pub removed: usize,
    /// Operations that named an element the replica does not have (skipped).
    pub skipped: usize,
}

impl ReplicaMap {
    /// Merges a decoded submap: its keyframes and points replace the stored versions.
    pub fn merge_submap(&mut self, submap: &Submap) -> Applied {
        for kf in &submap.keyframes {
            let observations = kf
                .features
                .iter()
                .filter_map(|f| f.point_id.map(|p| (p, (f.keypoint, f.descriptor))))
                .collect();
            let features = self
                .keyframes
                .remove(&kf.id)
                .map(|old| old.features)
                .unwrap_or_default();
            self.keyframes.insert(
                kf.id,
                ReplicaKeyframe {
                    camera_from_world: kf.camera_from_world,
                    observations,
                    features,
                },
            );
        }
        self.merge_points(submap)
    }

    /// Merges a supplement ([`crate::messages::UploadEvent::Supplement`]): its points replace
    /// the stored versions, its keyframes' observations are added to the stored keyframes
    /// (whose poses stay: a supplement carries no news about them). A keyframe the edge lacks
    /// is taken whole.
    pub fn add_observations(&mut self, submap: &Submap) -> Applied {
        for kf in &submap.keyframes {
            let observations = kf
                .features
                .iter()
                .filter_map(|f| f.point_id.map(|p| (p, (f.keypoint, f.descriptor))));
            match self.keyframes.get_mut(&kf.id) {
                Some(held) => held.observations.extend(observations),
                None => {
                    self.keyframes.insert(
                        kf.id,
                        ReplicaKeyframe {
                            camera_from_world: kf.camera_from_world,
                            observations: observations.collect(),
                            features: Vec::new(),
                        },
                    );
                }
            }
        }
        self.merge_points(submap)
    }

    /// The points of `submap` replace the stored versions; what a merge applied.
    fn merge_points(&mut self, submap: &Submap) -> Applied {
        for p in &submap.points {
            self.points.insert(
                p.id,
                ReplicaPoint {
                    position: p.position,
                    descriptor: p.descriptor,
                },
            );
        }
        Applied {
            keyframes: submap.keyframes.len(),
            points: submap.points.len(),
            ..Applied::default()
        }
    }

    /// Removes keyframes and points the device erased.
    pub fn remove(&mut self, keyframes: &[u64], points: &[u64]) -> usize {
        let mut n = 0;
        for k in keyframes {
            n += usize::from(self.keyframes.remove(k).is_some());
        }
        for p in points {
            n += usize::from(self.points.remove(p).is_some());
        }
        n
    }

    /// Observations whose point is not in the map (the point was trimmed from an upload, or
    /// its removal arrived before the observing keyframe's next version).
    pub fn dangling_observations(&self) -> usize {
        self.keyframes
            .values()
            .flat_map(|k| k.observations.keys())
            .filter(|p| !self.points.contains_key(p))
            .count()
    }

    /// The same map without dangling observations and without whole-feature lists: what two
    /// replicas built by different policies are compared on.
    pub fn canonical(&self) -> ReplicaMap {
        let mut out = self.clone();
        for kf in out.keyframes.values_mut() {
            kf.features.clear();
            kf.observations.retain(|p, _| self.points.contains_key(p));
        }
        out
    }

    /// The edge's own loop correction applied to what it holds (so that the device's next
    /// upload of the same values is not news): poses and positions set, fused duplicates'
    /// observations moved to their survivor.
    pub fn apply_correction(&mut self, correction: &map::MapCorrection) {
        for (id, pose) in &correction.keyframes {
            if let Some(kf) = self.keyframes.get_mut(&id.0) {
                kf.camera_from_world = *pose;
            }
        }
        for (id, p) in &correction.points {
            if let Some(point) = self.points.get_mut(&id.0) {
                point.position = [p.x as f32, p.y as f32, p.z as f32];
            }
        }
        for (duplicate, survivor) in &correction.fused {
            self.points.remove(&duplicate.0);
            for kf in self.keyframes.values_mut() {
                if let Some(seen) = kf.observations.remove(&duplicate.0) {
                    kf.observations.entry(survivor.0).or_insert(seen);
                }
            }
        }
    }

    pub fn n_observations(&self) -> usize {
        self.keyframes.values().map(|k| k.observations.len()).sum()
    }
}

impl MapReplica {
    /// A device map as the edge would hold it after receiving all of it, under `map_id`.
    pub fn from_map(map: &Map, map_id: u32) -> ReplicaMap {
        let submap = Submap::from_map(map, 0, map_id, map.epoch());
        let mut r = ReplicaMap::default();
        r.merge_submap(&submap);
        r
    }

    pub fn map_mut(&mut self, map_id: u32) -> &mut ReplicaMap {
        self.maps.entry(map_id).or_default()
    }

    pub fn n_keyframes(&self) -> usize {
        self.maps.values().map(|m| m.keyframes.len()).sum()
    }

    pub fn n_points(&self) -> usize {
        self.maps.values().map(|m| m.points.len()).sum()
    }
}
