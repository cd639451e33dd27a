//! A loop correction computed elsewhere (the edge) applied to the map local mapping owns: the
//! corrected poses and positions are set, everything the correction does not name follows its
//! reference, and the duplicates the correction fused are fused here too. This is how
//! ORB-SLAM applies a global BA that ran while mapping went on (`RunGlobalBundleAdjustment`):
//! keyframes created since the edge's copy move with their spanning-tree parent, points with
//! their reference keyframe.

use std::collections::{BTreeMap, BTreeSet};

use nalgebra::{Isometry3, Point3};

use crate::ids::{KeyframeId, MapPointId};
use crate::map::{Map, MapError};

/// What the edge sends back after correcting a loop.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct MapCorrection {
    /// Corrected `camera_from_world` of every keyframe the edge had.
    pub keyframes: BTreeMap<KeyframeId, Isometry3<f64>>,
    /// Corrected positions of the points the edge had.
    pub points: BTreeMap<MapPointId, Point3<f64>>,
    /// (duplicate, survivor): points the correction fused.
    pub fused: Vec<(MapPointId, MapPointId)>,
}

/// What applying a correction changed.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct CorrectionApplied {
    pub keyframes_set: usize,
    /// Keyframes the correction did not name, moved with their spanning-tree parent.
    pub keyframes_moved: usize,
    /// Keyframes with no corrected ancestor (left where they were).
    pub keyframes_unmoved: usize,
    pub points_set: usize,
    /// Points the correction did not name, moved with their reference keyframe.
    pub points_moved: usize,
    pub points_fused: usize,
    /// Entries naming keyframes or points this map does not have (culled since the upload).
    pub skipped: usize,
}

fn finite_pose(pose: &Isometry3<f64>) -> bool {
    pose.translation.vector.iter().all(|v| v.is_finite())
        && pose.rotation.coords.iter().all(|v| v.is_finite())
}

impl Map {
    /// Applies `correction`; see the module documentation. A correction with a non-finite pose
    /// or position is refused whole, with the map unchanged.
    pub fn apply_correction(
        &mut self,
        correction: &MapCorrection,
    ) -> Result<CorrectionApplied, MapError> {
        if let Some((id, _)) = correction.keyframes.iter().find(|(_, p)| !finite_pose(p)) {
            return Err(MapError::Invariant(format!(
                "the correction's pose of {id} is not finite"
            )));
        }
        if let Some((id, _)) = correction
            .points
            .iter()
            .find(|(_, p)| !p.coords.iter().all(|v| v.is_finite()))
        {
            return Err(MapError::Invariant(format!(
                "the correction's position of {id} is not finite"
            )));
        }
        let mut applied = CorrectionApplied::default();
        let before: BTreeMap<KeyframeId, Isometry3<f64>> = self
            .keyframes()
            .map(|kf| (kf.id, kf.camera_from_world))
            .collect();
        // New poses: named keyframes first, then the others from their parents, in as many
        // passes as the tree is deep (parents usually have lower ids: one pass).
        let mut after: BTreeMap<KeyframeId, Isometry3<f64>> = BTreeMap::new();
        for (&id, pose) in &correction.keyframes {
            if before.contains_key(&id) {
                after.insert(id, *pose);
                applied.keyframes_set += 1;
            } else {
                applied.skipped += 1;
            }
        }
        loop {
            let mut progress = false;
            for (&id, old) in &before {
                if after.contains_key(&id) {
                    continue;
                }
                let Some(parent) = self.keyframe(id).and_then(|kf| kf.parent()) else {
                    continue;
                };
                let (Some(parent_old), Some(parent_new)) =
                    (before.get(&parent), after.get(&parent))
                else {
                    continue;
                };
                let camera_from_parent = old * parent_old.inverse();
                after.insert(id, camera_from_parent * parent_new);
                applied.keyframes_moved += 1;
                progress = true;
            }
            if !progress {
                break;
            }
        }
        applied.keyframes_unmoved = before.len() - after.len();
        for (&id, pose) in &after {
            self.set_keyframe_pose(id, *pose)?;
        }
        // Points: named ones set, the rest through their reference keyframe's motion.
        let point_ids: Vec<MapPointId> = self.points().map(|p| p.id).collect();
        for id in point_ids {
            let Some(point) = self.point(id) else {
                continue;
            };
            let position = if let Some(p) = correction.points.get(&id) {
                applied.points_set += 1;
                *p
            } else {
                let reference = point.reference_keyframe;
                let (Some(old), Some(new)) = (before.get(&reference), after.get(&reference)) else {
                    continue;
                };
                applied.points_moved += 1;
                new.inverse() * (old * point.position)
            };
            self.set_point_position(id, position)?;
        }
        applied.skipped += correction
            .points
            .keys()
            .filter(|id| self.point(**id).is_none())
            .count();
        // Fusions, then the covisibility of every keyframe whose observations changed.
        let mut touched: BTreeSet<KeyframeId> = BTreeSet::new();
        for &(duplicate, survivor) in &correction.fused {
            let (Some(d), Some(s)) = (self.resolve(duplicate), self.resolve(survivor)) else {
                applied.skipped += 1;
                continue;
            };
            if d == s {
                continue;
            }
            if let (Some(a), Some(b)) = (self.point(d), self.point(s)) {
                touched.extend(a.observations().keys());
                touched.extend(b.observations().keys());
            }
            self.replace_point(d, s)?;
            applied.points_fused += 1;
        }
        for id in touched {
            if self.keyframe(id).is_some() {
                self.update_connections(id)?;
            }
        }
        self.debug_check();
        Ok(applied)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn refuses_non_finite_and_leaves_the_map_unchanged() {
        let mut map = Map::new();
        let mut c = MapCorrection::default();
        c.points
            .insert(MapPointId(3), Point3::new(f64::NAN, 0.0, 0.0));
        assert!(map.apply_correction(&c).is_err());
        let mut c = MapCorrection::default();
        let mut pose = Isometry3::identity();
        pose.translation.vector.x = f64::INFINITY;
        c.keyframes.insert(KeyframeId(0), pose);
        assert!(map.apply_correction(&c).is_err());
        assert_eq!(map.n_keyframes(), 0);
    }
}
