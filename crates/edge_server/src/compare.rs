//! How two stored maps of one agent differ: what the outage check compares (the edge's map
//! after an outage and a restart against the map of an undisturbed run).

use std::collections::{BTreeMap, BTreeSet};

use map_codec::Submap;
use serde::Serialize;

/// Differences between map `a` and map `b` (ids first; geometry over the shared elements).
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct MapComparison {
    pub keyframes: (usize, usize),
    pub points: (usize, usize),
    /// Ids in one map only (at most the first 20 of each, and how many).
    pub keyframes_only_in_a: Vec<u64>,
    pub keyframes_only_in_b: Vec<u64>,
    pub n_keyframes_only_in_a: usize,
    pub n_keyframes_only_in_b: usize,
    pub n_points_only_in_a: usize,
    pub n_points_only_in_b: usize,
    /// Largest difference of a shared keyframe's camera centre (map units) and orientation
    /// (degrees), and of a shared point's position.
    pub max_keyframe_centre_difference: f64,
    pub max_keyframe_rotation_difference_deg: f64,
    pub max_point_difference: f64,
    /// Shared keyframes whose observed point ids differ.
    pub keyframes_with_other_observations: usize,
}

impl MapComparison {
    /// Same keyframe and point ids and the same observations.
    pub fn same_ids(&self) -> bool {
        self.n_keyframes_only_in_a == 0
            && self.n_keyframes_only_in_b == 0
            && self.n_points_only_in_a == 0
            && self.n_points_only_in_b == 0
            && self.keyframes_with_other_observations == 0
    }
}

pub fn compare_maps(a: &Submap, b: &Submap) -> MapComparison {
    let kb: BTreeMap<u64, &map_codec::Keyframe> = b.keyframes.iter().map(|k| (k.id, k)).collect();
    let ka: BTreeMap<u64, &map_codec::Keyframe> = a.keyframes.iter().map(|k| (k.id, k)).collect();
    let pb: BTreeMap<u64, [f32; 3]> = b.points.iter().map(|p| (p.id, p.position)).collect();
    let pa: BTreeMap<u64, [f32; 3]> = a.points.iter().map(|p| (p.id, p.position)).collect();
    let only = |x: &BTreeMap<u64, _>, y: &BTreeMap<u64, _>| -> Vec<u64> {
        x.keys().filter(|k| !y.contains_key(*k)).copied().collect()
    };
    let (ka_only, kb_only) = (only(&ka, &kb), only(&kb, &ka));
    let mut out = MapComparison {
        keyframes: (a.keyframes.len(), b.keyframes.len()),
        points: (a.points.len(), b.points.len()),
        n_keyframes_only_in_a: ka_only.len(),
        n_keyframes_only_in_b: kb_only.len(),
        keyframes_only_in_a: ka_only.into_iter().take(20).collect(),
        keyframes_only_in_b: kb_only.into_iter().take(20).collect(),
        n_points_only_in_a: pa.keys().filter(|p| !pb.contains_key(*p)).count(),
        n_points_only_in_b: pb.keys().filter(|p| !pa.contains_key(*p)).count(),
        ..MapComparison::default()
    };
    for (id, x) in &ka {
        let Some(y) = kb.get(id) else { continue };
        let (cx, cy) = (
            x.camera_from_world.inverse().translation.vector,
            y.camera_from_world.inverse().translation.vector,
        );
        out.max_keyframe_centre_difference =
            out.max_keyframe_centre_difference.max((cx - cy).norm());
        let angle = x
            .camera_from_world
            .rotation
            .angle_to(&y.camera_from_world.rotation)
            .to_degrees();
        out.max_keyframe_rotation_difference_deg =
            out.max_keyframe_rotation_difference_deg.max(angle);
        let observed = |k: &map_codec::Keyframe| -> BTreeSet<u64> {
            k.features.iter().filter_map(|f| f.point_id).collect()
        };
        if observed(x) != observed(y) {
            out.keyframes_with_other_observations += 1;
        }
    }
    for (id, x) in &pa {
        let Some(y) = pb.get(id) else { continue };
        let d = (0..3)
            .map(|i| f64::from(x[i] - y[i]).powi(2))
            .sum::<f64>()
            .sqrt();
        out.max_point_difference = out.max_point_difference.max(d);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Isometry3, Translation3, UnitQuaternion};

    fn submap(keyframes: &[(u64, f64)], points: &[(u64, f32)]) -> Submap {
        Submap {
            agent_id: 1,
            map_id: 0,
            epoch: 0,
            keyframes: keyframes
                .iter()
                .map(|&(id, x)| map_codec::Keyframe {
                    id,
                    camera_from_world: Isometry3::from_parts(
                        Translation3::new(x, 0.0, 0.0),
                        UnitQuaternion::identity(),
                    ),
                    features: points
                        .iter()
                        .map(|&(p, _)| map_codec::Feature {
                            keypoint: [0.0, 0.0],
                            descriptor: [0; 32],
                            point_id: Some(p),
                        })
                        .collect(),
                    covisibility: Vec::new(),
                })
                .collect(),
            points: points
                .iter()
                .map(|&(id, x)| map_codec::MapPoint {
                    id,
                    position: [x, 0.0, 0.0],
                    descriptor: [0; 32],
                })
                .collect(),
        }
    }

    #[test]
    fn equal_maps_compare_equal_and_differences_are_found() {
        let a = submap(&[(1, 0.0), (2, 1.0)], &[(10, 0.5), (11, 2.0)]);
        let same = compare_maps(&a, &a);
        assert!(same.same_ids());
        assert_eq!(same.max_keyframe_centre_difference, 0.0);
        assert_eq!(same.max_point_difference, 0.0);

        let b = submap(&[(1, 0.0), (2, 1.25), (3, 2.0)], &[(10, 0.5), (12, 2.0)]);
        let d = compare_maps(&a, &b);
        assert!(!d.same_ids());
        assert_eq!(d.keyframes_only_in_b, vec![3]);
        assert_eq!((d.n_points_only_in_a, d.n_points_only_in_b), (1, 1));
        assert_eq!(d.keyframes_with_other_observations, 2);
        assert!((d.max_keyframe_centre_difference - 0.25).abs() < 1e-12);
    }
}
