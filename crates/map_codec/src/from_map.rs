//! Submaps of a SLAM map (`map::Map`, feature `map`): what a client uploads.
//!
//! A submap holds the chosen keyframes (pose, covisibility edges as the map has them, and their
//! features), the map points those keyframes observe, and only the observations made by the
//! chosen keyframes. Positions become f32 (the wire type); everything else is copied.

use std::collections::BTreeSet;

use map::{KeyframeId, Map};

use crate::model::{CovisibilityEdge, Feature, Keyframe, MapPoint, Submap};

impl Submap {
    /// The whole map as a submap.
    pub fn from_map(map: &Map, agent_id: u32, map_id: u32, epoch: u64) -> Submap {
        let all: Vec<KeyframeId> = map.keyframe_ids().collect();
        Submap::from_map_keyframes(map, &all, agent_id, map_id, epoch)
    }

    /// The keyframes `keyframes` of `map` (ids that are not in the map are skipped) and the
    /// points they observe. Features that observe no point are kept: [`Submap::streamlined`]
    /// drops them, and the raw baseline is measured after that.
    pub fn from_map_keyframes(
        map: &Map,
        keyframes: &[KeyframeId],
        agent_id: u32,
        map_id: u32,
        epoch: u64,
    ) -> Submap {
        let chosen: BTreeSet<KeyframeId> = keyframes
            .iter()
            .copied()
            .filter(|id| map.keyframe(*id).is_some())
            .collect();
        let mut observed = BTreeSet::new();
        let mut out_keyframes = Vec::with_capacity(chosen.len());
        for &id in &chosen {
            let Some(kf) = map.keyframe(id) else { continue };
            let f = &kf.features.features;
            let features = f
                .keypoints
                .iter()
                .zip(&f.descriptors)
                .enumerate()
                .map(|(i, (kp, d))| {
                    // A point id only if the map still has that point (two-way observation).
                    let point_id = kf.point(i).filter(|p| map.point(*p).is_some()).map(|p| p.0);
                    if let Some(p) = point_id {
                        observed.insert(p);
                    }
                    Feature {
                        keypoint: [kp.x, kp.y],
                        descriptor: *d,
                        point_id,
                    }
                })
                .collect();
            let covisibility = kf
                .covisible()
                .iter()
                .map(|&(other, weight)| CovisibilityEdge {
                    keyframe_id: other.0,
                    weight,
                })
                .collect();
            out_keyframes.push(Keyframe {
                id: id.0,
                camera_from_world: kf.camera_from_world,
                features,
                covisibility,
            });
        }
        let points = observed
            .iter()
            .filter_map(|&id| map.point(map::MapPointId(id)))
            .map(|p| MapPoint {
                id: p.id.0,
                position: [
                    p.position.x as f32,
                    p.position.y as f32,
                    p.position.z as f32,
                ],
                descriptor: p.descriptor,
            })
            .collect();
        Submap {
            agent_id,
            map_id,
            epoch,
            keyframes: out_keyframes,
            points,
        }
    }
}
