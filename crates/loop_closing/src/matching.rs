//! Matching a keyframe against map points of another part of the map (or of another map): by
//! bag of words (ORB-SLAM's `SearchByBoW(KF, KF)`) and by projection through a similarity
//! (`SearchByProjection(KF, Scw, …)` and `Fuse(KF, Scw, …)`).

use features::Descriptor;
use features::bow::{FeatureVector, Vocabulary};
use features::matching::{Match, filter_by_orientation, hamming};
use geometry::Sim3;
use map::{Keyframe, KeyframeFeatures, Map, MapPoint, MapPointId};
use nalgebra::{Point2, Point3};

/// ORB-SLAM's direct index buckets features by the vocabulary node this many levels below the
/// root (`levelsup = 4` in its 6-level vocabulary); `local_ba` uses the same depth.
pub const DIRECT_INDEX_DEPTH: usize = 2;
/// ORB-SLAM's descriptor threshold (`ORBmatcher::TH_LOW`).
pub const TH_LOW: u32 = features::matching::TH_LOW;
/// A point is matched only from viewing directions within 60° of its mean one (ORB-SLAM's
/// `viewCos < 0.5` test).
pub const MIN_VIEW_COSINE: f64 = 0.5;

/// The direct index of a keyframe's descriptors.
pub fn feature_vector(vocabulary: &Vocabulary, descriptors: &[Descriptor]) -> FeatureVector {
    let levels_up = vocabulary.depth().saturating_sub(DIRECT_INDEX_DEPTH);
    vocabulary.transform(descriptors, levels_up).1
}

/// Keyframes' direct indexes, computed once each: a keyframe's descriptors never change, and
/// recomputing them for every window keyframe was most of the device's screening time (p50
/// 6.5-8 ms per hint). Entries are checked against the keyframe (feature count and first
/// descriptor) so that an id reused by a new map is recomputed.
#[derive(Clone, Debug, Default)]
pub struct FeatureVectors {
    by_keyframe: std::collections::HashMap<map::KeyframeId, (usize, Descriptor, FeatureVector)>,
}

impl FeatureVectors {
    /// `keyframe`'s direct index, from the cache if it is there.
    pub fn of(&mut self, vocabulary: &Vocabulary, keyframe: &Keyframe) -> &FeatureVector {
        let descriptors = &keyframe.features.features.descriptors;
        let first = descriptors.first().copied().unwrap_or([0; 32]);
        let entry = self
            .by_keyframe
            .entry(keyframe.id)
            .or_insert_with(|| (usize::MAX, first, FeatureVector::default()));
        if entry.0 != descriptors.len() || entry.1 != first {
            *entry = (
                descriptors.len(),
                first,
                feature_vector(vocabulary, descriptors),
            );
        }
        &entry.2
    }

    /// Drops the entries of keyframes `map` no longer has.
    pub fn retain_in(&mut self, map: &Map) {
        self.by_keyframe.retain(|k, _| map.keyframe(*k).is_some());
    }

    pub fn len(&self) -> usize {
        self.by_keyframe.len()
    }

    pub fn is_empty(&self) -> bool {
        self.by_keyframe.is_empty()
    }
}

/// σ² (px²) of a feature's pyramid level; 1 for an index out of range.
pub fn feature_sigma2(features: &KeyframeFeatures, index: usize) -> f64 {
    features.features.keypoints.get(index).map_or(1.0, |k| {
        multiview::sigma2_of_octave(f64::from(features.features.scale_factor), k.octave)
    })
}

/// ORB-SLAM's `SearchByBoW(pKF1, pKF2)`: features of `query` and of `train` that observe map
/// points, compared within the same vocabulary node; a match needs a distance ≤ `TH_LOW` (50) and
/// best < `ratio` × second best, keeps one query per train feature, and the matches must agree
/// on the keypoint rotation. Returns (query feature, train feature) pairs.
pub fn search_by_bow(
    query: &Keyframe,
    query_vector: &FeatureVector,
    train: &Keyframe,
    train_vector: &FeatureVector,
    ratio: f32,
) -> Vec<(usize, usize)> {
    let q = &query.features.features;
    let t = &train.features.features;
    let (a, b) = (&query_vector.0, &train_vector.0);
    let mut best_for_train: Vec<(u32, u32)> = vec![(u32::MAX, u32::MAX); t.len()];
    let (mut i, mut j) = (0, 0);
    while i < a.len() && j < b.len() {
        match a[i].0.cmp(&b[j].0) {
            std::cmp::Ordering::Less => i += 1,
            std::cmp::Ordering::Greater => j += 1,
            std::cmp::Ordering::Equal => {
                for &qi in &a[i].1 {
                    let qi = qi as usize;
                    if query.point(qi).is_none() {
                        continue;
                    }
                    let Some(qd) = q.descriptors.get(qi) else {
                        continue;
                    };
                    let (mut best, mut best_d, mut second_d) = (usize::MAX, u32::MAX, u32::MAX);
                    for &ti in &b[j].1 {
                        let ti = ti as usize;
                        if train.point(ti).is_none() {
                            continue;
                        }
                        let Some(td) = t.descriptors.get(ti) else {
                            continue;
                        };
                        let d = hamming(qd, td);
                        if d < best_d {
                            second_d = best_d;
                            best_d = d;
                            best = ti;
                        } else if d < second_d {
                            second_d = d;
                        }
                    }
                    if best == usize::MAX || best_d > TH_LOW {
                        continue;
                    }
                    if second_d != u32::MAX && best_d as f32 >= ratio * second_d as f32 {
                        continue;
                    }
                    let slot = &mut best_for_train[best];
                    if best_d < slot.1 {
                        *slot = (qi as u32, best_d);
                    }
                }
                i += 1;
                j += 1;
            }
        }
    }
    let matches: Vec<Match> = best_for_train
        .iter()
        .enumerate()
        .filter(|(_, (q, _))| *q != u32::MAX)
        .map(|(ti, &(qi, d))| Match {
            query: qi,
            train: ti as u32,
            distance: d,
        })
        .collect();
    if matches.is_empty() {
        return Vec::new();
    }
    filter_by_orientation(&matches, &q.keypoints, &t.keypoints)
        .into_iter()
        .map(|m| (m.query as usize, m.train as usize))
        .collect()
}

/// Where a map point lands in a keyframe seen through `camera_from_world` (a similarity: the
/// keyframe's corrected pose), if it is in front, inside the image, within its scale-invariance
/// distance range and seen within 60° of its mean viewing direction; with the predicted octave.
pub fn project_point(
    keyframe: &Keyframe,
    camera_from_world: &Sim3,
    point: &MapPoint,
) -> Option<(Point2<f64>, u8)> {
    let features = &keyframe.features;
    let f = &features.features;
    let in_camera = camera_from_world.transform_point(&point.position);
    if in_camera.z.is_nan() || in_camera.z <= 0.0 {
        return None;
    }
    let pixel = multiview::project_ideal(&features.camera, &in_camera)?;
    if !(pixel.x >= 0.0 && pixel.y >= 0.0 && pixel.x < f.width as f64 && pixel.y < f.height as f64)
    {
        return None;
    }
    // Camera centre in the world: the point of the world that maps to the camera origin.
    let center: Point3<f64> = camera_from_world
        .inverse()
        .transform_point(&Point3::origin());
    let ray = point.position - center;
    let distance = ray.norm();
    // ORB-SLAM widens the range by 20 % each way here (`0.8f * minDistance`, `1.2f * max`).
    if !(distance >= 0.8 * point.min_distance && distance <= 1.2 * point.max_distance) {
        return None;
    }
    if ray.dot(&point.normal) < MIN_VIEW_COSINE * distance {
        return None;
    }
    let octave = point.predict_octave(distance, f64::from(f.scale_factor), f.n_levels);
    Some((pixel, octave))
}

/// ORB-SLAM's `SearchByProjection(pKF, Scw, vpPoints, vpMatched, th, ratioHamming)`: each point
/// not matched yet is projected into `keyframe` through `camera_from_world` and matched to the
/// nearest free feature by descriptor (distance ≤ `max_distance`) within `radius` × the level
/// scale. `matched[feature]` holds the match per feature of `keyframe` (extended in place);
/// returns how many were added.
pub fn search_by_projection(
    keyframe: &Keyframe,
    camera_from_world: &Sim3,
    points: &[&MapPoint],
    matched: &mut [Option<MapPointId>],
    radius: f64,
    max_distance: u32,
) -> usize {
    let features = &keyframe.features;
    let f = &features.features;
    let scale = f64::from(f.scale_factor);
    let already: std::collections::BTreeSet<MapPointId> =
        matched.iter().flatten().copied().collect();
    let mut candidates = Vec::new();
    let mut added = 0;
    for point in points {
        if already.contains(&point.id) {
            continue;
        }
        let Some((pixel, octave)) = project_point(keyframe, camera_from_world, point) else {
            continue;
        };
        let r = radius * scale.powi(i32::from(octave));
        features.grid.features_in_area_into(
            pixel.x as f32,
            pixel.y as f32,
            r as f32,
            octave.saturating_sub(1),
            octave.saturating_add(1),
            &mut candidates,
        );
        let mut best: Option<(usize, u32)> = None;
        for &index in &candidates {
            if matched.get(index).is_none_or(|m| m.is_some()) {
                continue;
            }
            let Some(d) = f.descriptors.get(index) else {
                continue;
            };
            let distance = hamming(&point.descriptor, d);
            if best.is_none_or(|(_, b)| distance < b) {
                best = Some((index, distance));
            }
        }
        if let Some((index, distance)) = best
            && distance <= max_distance
        {
            matched[index] = Some(point.id);
            added += 1;
        }
    }
    added
}

/// The live points of keyframes `ids` of `map`, each once, in id order.
pub fn points_of<'a>(map: &'a Map, ids: &[map::KeyframeId]) -> Vec<&'a MapPoint> {
    let mut set = std::collections::BTreeSet::new();
    for &id in ids {
        if let Some(kf) = map.keyframe(id) {
            set.extend(kf.points().iter().flatten().copied());
        }
    }
    set.into_iter().filter_map(|p| map.point(p)).collect()
}
