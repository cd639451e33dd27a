use std::collections::hash_map::DefaultHasher;
use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::hash::BuildHasherDefault;

use features::Descriptor;
use features::matching::hamming;
use nalgebra::{Isometry3, Point3, Vector3};

use crate::MIN_POINT_OBSERVATIONS;
use crate::ids::{KeyframeId, MapPointId};
use crate::keyframe::Keyframe;
use crate::point::MapPoint;
use crate::snapshot::MapSnapshot;

/// Keyframes sharing at least this many map points are covisibility neighbours
/// (ORB-SLAM's `KeyFrame::UpdateConnections` threshold).
pub const MIN_COVISIBILITY_WEIGHT: u32 = 15;

/// How many snapshots a point replacement is remembered for, so that a reader that skipped
/// snapshots can still follow a fused point to its survivor. Tracking holds point ids for a
/// frame or two; 64 snapshots are minutes of mapping.
const REPLACEMENT_MEMORY_EPOCHS: u64 = 64;

/// Deterministic hashing: iteration order must not change between runs (reproducible tracking).
type DetHashMap<K, V> = HashMap<K, V, BuildHasherDefault<DefaultHasher>>;

/// Errors from map operations. A failed operation leaves the map unchanged.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum MapError {
    /// The keyframe id is not (or no longer) in the map.
    #[error("unknown keyframe {0}")]
    UnknownKeyframe(KeyframeId),
    /// The map point id is not (or no longer) in the map.
    #[error("unknown map point {0}")]
    UnknownPoint(MapPointId),
    /// A keyframe with this id is already in the map.
    #[error("keyframe {0} is already in the map")]
    DuplicateKeyframe(KeyframeId),
    /// A feature index beyond the keyframe's features.
    #[error("{keyframe} has {len} features, index {index} is out of range")]
    FeatureOutOfRange {
        keyframe: KeyframeId,
        index: usize,
        len: usize,
    },
    /// The feature already observes another point, or the point is already seen by this keyframe.
    #[error("{keyframe} feature {index} cannot observe {point}: {why}")]
    ObservationConflict {
        keyframe: KeyframeId,
        index: usize,
        point: MapPointId,
        why: &'static str,
    },
    /// A point needs at least two observations.
    #[error("a map point needs at least {MIN_POINT_OBSERVATIONS} observations, got {0}")]
    TooFewObservations(usize),
    /// The first keyframe fixes the map's frame and is never erased.
    #[error("the origin keyframe {0} cannot be erased")]
    OriginKeyframe(KeyframeId),
    /// A broken invariant (a bug): observation not two-way, asymmetric covisibility, …
    #[error("map invariant broken: {0}")]
    Invariant(String),
}

/// An erased keyframe's pose relative to its spanning-tree parent at the time it was erased.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CulledKeyframe {
    pub parent: KeyframeId,
    pub camera_from_parent: Isometry3<f64>,
}

/// The map: keyframes and map points with two-way observations, covisibility and spanning tree.
#[derive(Clone, Debug, Default)]
pub struct Map {
    keyframes: BTreeMap<KeyframeId, Keyframe>,
    points: DetHashMap<MapPointId, MapPoint>,
    next_point_id: u64,
    origin: Option<KeyframeId>,
    /// Fused point → survivor, and the epoch of the fusion.
    replaced: BTreeMap<MapPointId, (MapPointId, u64)>,
    /// Where erased keyframes were relative to their parent when erased, so that the frames
    /// that referred to them can still be placed (ORB-SLAM's `mTcp` chain).
    culled: BTreeMap<KeyframeId, CulledKeyframe>,
    epoch: u64,
}

impl Map {
    pub fn new() -> Self {
        Self::default()
    }

    // ---- reading ----

    pub fn keyframe(&self, id: KeyframeId) -> Option<&Keyframe> {
        self.keyframes.get(&id)
    }

    pub fn point(&self, id: MapPointId) -> Option<&MapPoint> {
        self.points.get(&id)
    }

    pub fn keyframes(&self) -> impl Iterator<Item = &Keyframe> {
        self.keyframes.values()
    }

    pub fn keyframe_ids(&self) -> impl Iterator<Item = KeyframeId> + '_ {
        self.keyframes.keys().copied()
    }

    pub fn points(&self) -> impl Iterator<Item = &MapPoint> {
        self.points.values()
    }

    pub fn n_keyframes(&self) -> usize {
        self.keyframes.len()
    }

    pub fn n_points(&self) -> usize {
        self.points.len()
    }

    pub fn origin(&self) -> Option<KeyframeId> {
        self.origin
    }

    pub fn last_keyframe(&self) -> Option<&Keyframe> {
        self.keyframes.values().next_back()
    }

    /// Increases with every published snapshot.
    pub fn epoch(&self) -> u64 {
        self.epoch
    }

    /// The current `camera_from_world` of keyframe `id`, following the parent chain when it was
    /// erased. `None` when neither it nor any ancestor is known.
    pub fn keyframe_pose(&self, id: KeyframeId) -> Option<Isometry3<f64>> {
        let mut camera_from_current = Isometry3::identity();
        let mut current = id;
        for _ in 0..=self.culled.len() {
            if let Some(kf) = self.keyframes.get(&current) {
                return Some(camera_from_current * kf.camera_from_world);
            }
            let culled = self.culled.get(&current)?;
            camera_from_current *= culled.camera_from_parent;
            current = culled.parent;
        }
        None
    }

    /// Follows fusions: the point that now stands for `id`, or `None` if it was culled.
    pub fn resolve(&self, id: MapPointId) -> Option<MapPointId> {
        let mut current = id;
        // Replacement chains are short and acyclic (a survivor is always a live point when
        // recorded); the bound only guards against a bug turning into an endless loop.
        for _ in 0..=self.replaced.len() {
            if self.points.contains_key(&current) {
                return Some(current);
            }
            current = self.replaced.get(&current)?.0;
        }
        None
    }

    /// The counters and histories [`crate::MapParts`] carries besides keyframes and points.
    #[allow(clippy::type_complexity)]
    pub(crate) fn bookkeeping(
        &self,
    ) -> (
        u64,
        Option<KeyframeId>,
        &BTreeMap<MapPointId, (MapPointId, u64)>,
        &BTreeMap<KeyframeId, CulledKeyframe>,
        u64,
    ) {
        (
            self.next_point_id,
            self.origin,
            &self.replaced,
            &self.culled,
            self.epoch,
        )
    }

    /// A map from already linked keyframes and points ([`Map::from_parts`] checks the
    /// invariants afterwards); rejects duplicate point ids, ids at or above `next_point_id`
    /// and an origin that is not a keyframe.
    pub(crate) fn assemble(
        keyframes: BTreeMap<KeyframeId, Keyframe>,
        points: Vec<MapPoint>,
        next_point_id: u64,
        origin: Option<KeyframeId>,
        replaced: BTreeMap<MapPointId, (MapPointId, u64)>,
        culled: BTreeMap<KeyframeId, CulledKeyframe>,
        epoch: u64,
    ) -> Result<Self, MapError> {
        if let Some(origin) = origin
            && !keyframes.contains_key(&origin)
        {
            return Err(MapError::UnknownKeyframe(origin));
        }
        let mut by_id = DetHashMap::default();
        for p in points {
            let id = p.id;
            if id.0 >= next_point_id {
                return Err(MapError::Invariant(format!(
                    "{id} is not below the next point id {next_point_id}"
                )));
            }
            if by_id.insert(id, p).is_some() {
                return Err(MapError::Invariant(format!("{id} appears twice")));
            }
        }
        Ok(Self {
            keyframes,
            points: by_id,
            next_point_id,
            origin,
            replaced,
            culled,
            epoch,
        })
    }

    // ---- building ----

    /// Inserts a keyframe. Its feature → point associations (from tracking) become two-way
    /// observations; associations to points that no longer exist (culled or fused meanwhile) are
    /// resolved through fusions or dropped. Returns how many associations were dropped.
    pub fn insert_keyframe(&mut self, mut keyframe: Keyframe) -> Result<usize, MapError> {
        let id = keyframe.id;
        if self.keyframes.contains_key(&id) {
            return Err(MapError::DuplicateKeyframe(id));
        }
        let n = keyframe.features.len();
        keyframe.points.resize(n, None);
        keyframe.covisible.clear();
        keyframe.parent = None;
        keyframe.children.clear();
        let mut dropped = 0;
        let mut seen = BTreeSet::new();
        for slot in keyframe.points.iter_mut() {
            let Some(point) = *slot else { continue };
            match self.resolve(point) {
                Some(live) if seen.insert(live) => *slot = Some(live),
                _ => {
                    *slot = None;
                    dropped += 1;
                }
            }
        }
        let associations: Vec<(usize, MapPointId)> = keyframe
            .points
            .iter()
            .enumerate()
            .filter_map(|(i, p)| p.map(|p| (i, p)))
            .collect();
        self.keyframes.insert(id, keyframe);
        if self.origin.is_none() {
            self.origin = Some(id);
        }
        for (index, point) in associations {
            if let Some(p) = self.points.get_mut(&point) {
                p.observations.insert(id, index);
            }
            self.update_point(point);
        }
        self.debug_check();
        Ok(dropped)
    }

    /// Creates a map point from two or more observations; the first is its reference keyframe.
    pub fn create_point(
        &mut self,
        position: Point3<f64>,
        observations: &[(KeyframeId, usize)],
    ) -> Result<MapPointId, MapError> {
        if observations.len() < MIN_POINT_OBSERVATIONS {
            return Err(MapError::TooFewObservations(observations.len()));
        }
        let id = MapPointId(self.next_point_id);
        let mut seen = BTreeSet::new();
        for &(keyframe, index) in observations {
            self.check_free_slot(keyframe, index, id)?;
            if !seen.insert(keyframe) {
                return Err(MapError::ObservationConflict {
                    keyframe,
                    index,
                    point: id,
                    why: "a keyframe observes a point at most once",
                });
            }
        }
        self.next_point_id += 1;
        let (reference, reference_index) = observations[0];
        let descriptor = self.keyframes[&reference].features.features.descriptors[reference_index];
        self.points.insert(
            id,
            MapPoint {
                id,
                position,
                descriptor,
                normal: Vector3::zeros(),
                min_distance: 0.0,
                max_distance: 0.0,
                observations: observations.iter().copied().collect(),
                reference_keyframe: reference,
                first_keyframe: reference,
                visible: 1,
                found: 1,
            },
        );
        for &(keyframe, index) in observations {
            if let Some(kf) = self.keyframes.get_mut(&keyframe) {
                kf.points[index] = Some(id);
            }
        }
        self.update_point(id);
        self.debug_check();
        Ok(id)
    }

    /// Adds the observation of `point` by feature `index` of `keyframe`.
    pub fn add_observation(
        &mut self,
        point: MapPointId,
        keyframe: KeyframeId,
        index: usize,
    ) -> Result<(), MapError> {
        let p = self
            .points
            .get(&point)
            .ok_or(MapError::UnknownPoint(point))?;
        if p.observations.contains_key(&keyframe) {
            return Err(MapError::ObservationConflict {
                keyframe,
                index,
                point,
                why: "the keyframe already observes this point",
            });
        }
        self.check_free_slot(keyframe, index, point)?;
        if let Some(kf) = self.keyframes.get_mut(&keyframe) {
            kf.points[index] = Some(point);
        }
        if let Some(p) = self.points.get_mut(&point) {
            p.observations.insert(keyframe, index);
        }
        self.update_point(point);
        self.debug_check();
        Ok(())
    }

    /// Removes one observation; a point left with too few observations is removed.
    pub fn erase_observation(
        &mut self,
        point: MapPointId,
        keyframe: KeyframeId,
    ) -> Result<(), MapError> {
        let p = self
            .points
            .get_mut(&point)
            .ok_or(MapError::UnknownPoint(point))?;
        let Some(index) = p.observations.remove(&keyframe) else {
            return Ok(());
        };
        let remaining = p.observations.len();
        if p.reference_keyframe == keyframe
            && let Some(&first) = p.observations.keys().next()
        {
            p.reference_keyframe = first;
        }
        if let Some(kf) = self.keyframes.get_mut(&keyframe) {
            kf.points[index] = None;
        }
        if remaining < MIN_POINT_OBSERVATIONS {
            self.erase_point(point)?;
        } else {
            self.update_point(point);
        }
        self.debug_check();
        Ok(())
    }

    /// Removes a point and all its observations.
    pub fn erase_point(&mut self, point: MapPointId) -> Result<(), MapError> {
        let p = self
            .points
            .remove(&point)
            .ok_or(MapError::UnknownPoint(point))?;
        for (keyframe, index) in p.observations {
            if let Some(kf) = self.keyframes.get_mut(&keyframe) {
                kf.points[index] = None;
            }
        }
        Ok(())
    }

    /// Fuses `old` into `survivor` (ORB-SLAM's `MapPoint::Replace`): observations of `old` move to
    /// `survivor` unless the keyframe already sees `survivor`, in which case they are dropped.
    pub fn replace_point(&mut self, old: MapPointId, survivor: MapPointId) -> Result<(), MapError> {
        if old == survivor {
            return Ok(());
        }
        if !self.points.contains_key(&survivor) {
            return Err(MapError::UnknownPoint(survivor));
        }
        let old_point = self
            .points
            .remove(&old)
            .ok_or(MapError::UnknownPoint(old))?;
        let survivor_point = self
            .points
            .get_mut(&survivor)
            .ok_or(MapError::UnknownPoint(survivor))?;
        survivor_point.visible += old_point.visible;
        survivor_point.found += old_point.found;
        for (keyframe, index) in old_point.observations {
            let Some(kf) = self.keyframes.get_mut(&keyframe) else {
                continue;
            };
            match survivor_point.observations.entry(keyframe) {
                std::collections::btree_map::Entry::Vacant(slot) => {
                    slot.insert(index);
                    kf.points[index] = Some(survivor);
                }
                std::collections::btree_map::Entry::Occupied(_) => kf.points[index] = None,
            }
        }
        self.replaced.insert(old, (survivor, self.epoch));
        self.update_point(survivor);
        self.debug_check();
        Ok(())
    }

    /// Removes a keyframe (keyframe culling): its observations go (points left with too few
    /// are removed), its covisibility links go, and its children are re-attached to the
    /// spanning tree as ORB-SLAM's `KeyFrame::SetBadFlag` does.
    pub fn erase_keyframe(&mut self, id: KeyframeId) -> Result<(), MapError> {
        if Some(id) == self.origin {
            return Err(MapError::OriginKeyframe(id));
        }
        let keyframe = self
            .keyframes
            .get(&id)
            .ok_or(MapError::UnknownKeyframe(id))?;
        let observed: Vec<MapPointId> = keyframe.points.iter().flatten().copied().collect();
        let neighbours: Vec<KeyframeId> = keyframe.covisible.iter().map(|&(k, _)| k).collect();
        let children: BTreeSet<KeyframeId> = keyframe.children.clone();
        let parent = keyframe.parent;
        let camera_from_world = keyframe.camera_from_world;
        for point in observed {
            // The point may already be gone if an earlier erase in this loop removed it.
            if self.points.contains_key(&point) {
                self.erase_observation(point, id)?;
            }
        }
        for neighbour in neighbours {
            if let Some(kf) = self.keyframes.get_mut(&neighbour) {
                kf.covisible.retain(|&(k, _)| k != id);
            }
        }
        // Spanning tree repair: repeatedly attach the child with the strongest covisibility link
        // to a parent candidate; a re-attached child becomes a candidate itself.
        let mut candidates: BTreeSet<KeyframeId> = parent.into_iter().collect();
        let mut orphans = children;
        loop {
            let mut best: Option<(u32, KeyframeId, KeyframeId)> = None;
            for &child in &orphans {
                let Some(kf) = self.keyframes.get(&child) else {
                    continue;
                };
                for &(neighbour, weight) in &kf.covisible {
                    if candidates.contains(&neighbour) && best.is_none_or(|(w, _, _)| weight > w) {
                        best = Some((weight, child, neighbour));
                    }
                }
            }
            let Some((_, child, new_parent)) = best else {
                break;
            };
            self.set_parent(child, Some(new_parent));
            candidates.insert(child);
            orphans.remove(&child);
        }
        for child in orphans {
            self.set_parent(child, parent);
        }
        if let Some(parent) = parent
            && let Some(kf) = self.keyframes.get_mut(&parent)
        {
            kf.children.remove(&id);
        }
        if let Some(parent_id) = parent
            && let Some(parent_kf) = self.keyframes.get(&parent_id)
        {
            let camera_from_parent = camera_from_world * parent_kf.camera_from_world.inverse();
            self.culled.insert(
                id,
                CulledKeyframe {
                    parent: parent_id,
                    camera_from_parent,
                },
            );
        }
        self.keyframes.remove(&id);
        self.debug_check();
        Ok(())
    }

    /// Recomputes the covisibility weights of `id` from shared map points (both directions) and,
    /// on its first connection, attaches it to the spanning tree under its strongest neighbour.
    pub fn update_connections(&mut self, id: KeyframeId) -> Result<(), MapError> {
        let keyframe = self
            .keyframes
            .get(&id)
            .ok_or(MapError::UnknownKeyframe(id))?;
        let mut counts: BTreeMap<KeyframeId, u32> = BTreeMap::new();
        for point in keyframe.points.iter().flatten() {
            if let Some(p) = self.points.get(point) {
                for &other in p.observations.keys() {
                    if other != id {
                        *counts.entry(other).or_default() += 1;
                    }
                }
            }
        }
        let previous: Vec<KeyframeId> = keyframe.covisible.iter().map(|&(k, _)| k).collect();
        let mut covisible: Vec<(KeyframeId, u32)> = counts.iter().map(|(&k, &w)| (k, w)).collect();
        sort_by_weight(&mut covisible);
        for old in previous {
            if !counts.contains_key(&old)
                && let Some(kf) = self.keyframes.get_mut(&old)
            {
                kf.covisible.retain(|&(k, _)| k != id);
            }
        }
        for &(other, weight) in &covisible {
            if let Some(kf) = self.keyframes.get_mut(&other) {
                match kf.covisible.iter_mut().find(|(k, _)| *k == id) {
                    Some(entry) => entry.1 = weight,
                    None => kf.covisible.push((id, weight)),
                }
                sort_by_weight(&mut kf.covisible);
            }
        }
        let needs_parent = Some(id) != self.origin && self.keyframes[&id].parent.is_none();
        // The parent is the strongest *older* neighbour: keyframes are connected when inserted,
        // when all their neighbours are older, so this is ORB-SLAM's rule, and it keeps the
        // spanning tree acyclic whatever order connections are updated in.
        let strongest = covisible.iter().map(|&(k, _)| k).find(|&k| k < id);
        if let Some(kf) = self.keyframes.get_mut(&id) {
            kf.covisible = covisible;
        }
        if needs_parent && strongest.is_some() {
            self.set_parent(id, strongest);
        }
        self.debug_check();
        Ok(())
    }

    /// The covisibility neighbours of `id` (weight ≥ [`MIN_COVISIBILITY_WEIGHT`], or the single
    /// strongest one when none reaches it), heaviest first, at most `n`.
    pub fn covisible_keyframes(&self, id: KeyframeId, n: usize) -> Vec<KeyframeId> {
        let Some(kf) = self.keyframes.get(&id) else {
            return Vec::new();
        };
        let strong: Vec<KeyframeId> = kf
            .covisible
            .iter()
            .take_while(|&&(_, w)| w >= MIN_COVISIBILITY_WEIGHT)
            .take(n)
            .map(|&(k, _)| k)
            .collect();
        if strong.is_empty() {
            kf.covisible
                .iter()
                .take(1.min(n))
                .map(|&(k, _)| k)
                .collect()
        } else {
            strong
        }
    }

    // ---- optimisation results and counters ----

    pub fn set_keyframe_pose(
        &mut self,
        id: KeyframeId,
        camera_from_world: Isometry3<f64>,
    ) -> Result<(), MapError> {
        let kf = self
            .keyframes
            .get_mut(&id)
            .ok_or(MapError::UnknownKeyframe(id))?;
        // Optimisers compose many small rotations; renormalising here keeps the quaternion
        // unit (1e-8 drift seen after a few hundred local-BA steps) for everyone downstream.
        let mut pose = camera_from_world;
        pose.rotation = nalgebra::UnitQuaternion::new_normalize(pose.rotation.into_inner());
        kf.camera_from_world = pose;
        Ok(())
    }

    /// Moves a point; its viewing direction and distance range follow.
    pub fn set_point_position(
        &mut self,
        id: MapPointId,
        position: Point3<f64>,
    ) -> Result<(), MapError> {
        let p = self.points.get_mut(&id).ok_or(MapError::UnknownPoint(id))?;
        p.position = position;
        self.update_normal_and_depth(id);
        Ok(())
    }

    /// Adds tracking's counters: frames that predicted the point in view, frames that matched it.
    pub fn add_point_statistics(&mut self, id: MapPointId, visible: u32, found: u32) {
        if let Some(live) = self.resolve(id)
            && let Some(p) = self.points.get_mut(&live)
        {
            p.visible = p.visible.saturating_add(visible);
            p.found = p.found.saturating_add(found);
        }
    }

    /// Recomputes a point's descriptor, viewing direction and distance range (after its
    /// observations or position changed).
    pub fn update_point(&mut self, id: MapPointId) {
        self.update_descriptor(id);
        self.update_normal_and_depth(id);
    }

    /// Freezes the current state into an immutable snapshot and starts the next epoch.
    pub fn snapshot(&mut self) -> MapSnapshot {
        self.epoch += 1;
        let epoch = self.epoch;
        self.replaced
            .retain(|_, &mut (_, at)| at + REPLACEMENT_MEMORY_EPOCHS >= epoch);
        MapSnapshot::new(self.clone())
    }

    /// Checks that every observation is two-way, covisibility is symmetric and the spanning tree
    /// is consistent. O(map size): run in tests and, via `debug_check`, in debug builds.
    pub fn check_invariants(&self) -> Result<(), MapError> {
        let broken = |what: String| Err(MapError::Invariant(what));
        for kf in self.keyframes.values() {
            if kf.points.len() != kf.features.len() {
                return broken(format!(
                    "{} has {} slots for {} features",
                    kf.id,
                    kf.points.len(),
                    kf.features.len()
                ));
            }
            for (index, point) in kf.points.iter().enumerate() {
                let Some(point) = point else { continue };
                match self.points.get(point) {
                    None => {
                        return broken(format!(
                            "{} feature {index} points at missing {point}",
                            kf.id
                        ));
                    }
                    Some(p) if p.observations.get(&kf.id) != Some(&index) => {
                        return broken(format!(
                            "{} feature {index} → {point}, but not back",
                            kf.id
                        ));
                    }
                    _ => {}
                }
            }
            for &(other, weight) in &kf.covisible {
                let back = self
                    .keyframes
                    .get(&other)
                    .map(|o| o.covisibility_weight(kf.id));
                if back != Some(weight) {
                    return broken(format!(
                        "covisibility {}–{other} is {weight} one way, {back:?} back",
                        kf.id
                    ));
                }
            }
            if let Some(parent) = kf.parent {
                match self.keyframes.get(&parent) {
                    Some(p) if p.children.contains(&kf.id) => {}
                    _ => {
                        return broken(format!(
                            "{} has parent {parent} that does not list it",
                            kf.id
                        ));
                    }
                }
            }
            let mut ancestor = kf.parent;
            for _ in 0..self.keyframes.len() {
                ancestor = ancestor
                    .and_then(|a| self.keyframes.get(&a))
                    .and_then(|a| a.parent);
            }
            if ancestor.is_some() {
                return broken(format!("the spanning tree above {} has a cycle", kf.id));
            }
            for child in &kf.children {
                if self.keyframes.get(child).and_then(|c| c.parent) != Some(kf.id) {
                    return broken(format!(
                        "{} lists child {child} whose parent differs",
                        kf.id
                    ));
                }
            }
        }
        for p in self.points.values() {
            if p.observations.len() < MIN_POINT_OBSERVATIONS {
                return broken(format!(
                    "{} has {} observations",
                    p.id,
                    p.observations.len()
                ));
            }
            for (&keyframe, &index) in &p.observations {
                if self.keyframes.get(&keyframe).and_then(|kf| kf.point(index)) != Some(p.id) {
                    return broken(format!(
                        "{} observed by {keyframe}[{index}], but not back",
                        p.id
                    ));
                }
            }
            if !p.observations.contains_key(&p.reference_keyframe) {
                return broken(format!(
                    "{} reference {} does not observe it",
                    p.id, p.reference_keyframe
                ));
            }
        }
        Ok(())
    }

    // ---- internals ----

    pub(crate) fn debug_check(&self) {
        #[cfg(debug_assertions)]
        if let Err(e) = self.check_invariants() {
            panic!("{e}");
        }
    }

    fn check_free_slot(
        &self,
        keyframe: KeyframeId,
        index: usize,
        point: MapPointId,
    ) -> Result<(), MapError> {
        let kf = self
            .keyframes
            .get(&keyframe)
            .ok_or(MapError::UnknownKeyframe(keyframe))?;
        match kf.points.get(index) {
            None => Err(MapError::FeatureOutOfRange {
                keyframe,
                index,
                len: kf.points.len(),
            }),
            Some(Some(other)) if *other != point => Err(MapError::ObservationConflict {
                keyframe,
                index,
                point,
                why: "the feature already observes another point",
            }),
            _ => Ok(()),
        }
    }

    fn set_parent(&mut self, child: KeyframeId, parent: Option<KeyframeId>) {
        let old = self.keyframes.get(&child).and_then(|kf| kf.parent);
        if let Some(old) = old
            && let Some(kf) = self.keyframes.get_mut(&old)
        {
            kf.children.remove(&child);
        }
        if let Some(kf) = self.keyframes.get_mut(&child) {
            kf.parent = parent;
        }
        if let Some(parent) = parent
            && let Some(kf) = self.keyframes.get_mut(&parent)
        {
            kf.children.insert(child);
        }
    }

    /// ORB-SLAM's `ComputeDistinctiveDescriptors`: the observation descriptor with the least
    /// median Hamming distance to the other observations.
    fn update_descriptor(&mut self, id: MapPointId) {
        let Some(p) = self.points.get(&id) else {
            return;
        };
        let descriptors: Vec<Descriptor> = p
            .observations
            .iter()
            .filter_map(|(k, &i)| {
                self.keyframes
                    .get(k)
                    .and_then(|kf| kf.features.features.descriptors.get(i).copied())
            })
            .collect();
        if descriptors.is_empty() {
            return;
        }
        let n = descriptors.len();
        let mut best = (u32::MAX, 0);
        let mut row = vec![0u32; n];
        for i in 0..n {
            for (j, d) in row.iter_mut().enumerate() {
                *d = hamming(&descriptors[i], &descriptors[j]);
            }
            row.sort_unstable();
            let median = row[(n - 1) / 2];
            if median < best.0 {
                best = (median, i);
            }
        }
        if let Some(p) = self.points.get_mut(&id) {
            p.descriptor = descriptors[best.1];
        }
    }

    /// ORB-SLAM's `UpdateNormalAndDepth`: mean viewing direction, and the distance range in which
    /// the point's reference observation can be re-detected over the pyramid.
    fn update_normal_and_depth(&mut self, id: MapPointId) {
        let Some(p) = self.points.get(&id) else {
            return;
        };
        let mut normal = Vector3::zeros();
        for keyframe in p.observations.keys() {
            if let Some(kf) = self.keyframes.get(keyframe) {
                let ray = p.position - kf.center();
                let norm = ray.norm();
                if norm > 0.0 {
                    normal += ray / norm;
                }
            }
        }
        let Some(reference) = self.keyframes.get(&p.reference_keyframe) else {
            return;
        };
        let Some(&index) = p.observations.get(&p.reference_keyframe) else {
            return;
        };
        let distance = (p.position - reference.center()).norm();
        let octave = reference.features.features.keypoints[index].octave;
        let scale = f64::from(reference.features.features.scale_factor);
        let top = reference.features.features.n_levels.max(1) - 1;
        let max_distance = distance * scale.powi(i32::from(octave));
        let min_distance = max_distance / scale.powi(top as i32);
        if let Some(p) = self.points.get_mut(&id) {
            let n = normal.norm();
            p.normal = if n > 0.0 { normal / n } else { normal };
            p.max_distance = max_distance;
            p.min_distance = min_distance;
        }
    }
}

fn sort_by_weight(list: &mut [(KeyframeId, u32)]) {
    // Heaviest first; ties by id so the order is deterministic.
    list.sort_unstable_by(|a, b| b.1.cmp(&a.1).then(a.0.cmp(&b.0)));
}
