//! New map points by triangulation against covisible keyframes (ORB-SLAM's
//! `CreateNewMapPoints` + `ORBmatcher::SearchForTriangulation`).
//!
//! Candidate pairs are the features of the new keyframe and of a neighbour that observe no map
//! point yet. With a vocabulary ([`BowIndex`]) they are narrowed, as in ORB-SLAM, to features
//! under the same vocabulary node two levels below the root (ORB-SLAM's direct index at
//! `levelsup = 4` of its 6-level tree: ~100 buckets). Without one every unmatched pair is tried:
//! Hamming distance first (four popcounts on 64-bit lanes, the cheapest test), then the epipole
//! and epipolar-line tests on the few pairs below the current best distance. Measured on the
//! synthetic warehouse run of the tests: the exhaustive search spends ~8× the time (17 vs 2 ms
//! median per keyframe) and creates ~40 % more points, more of them wrong (p90 depth error 11 %
//! vs 8 %), so the vocabulary path is the one to use.

use std::collections::HashMap;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use features::bow::{FeatureVector, Vocabulary};
use features::matching::{Match, filter_by_orientation};
use map::{KeyframeFeatures, KeyframeId, Map, MapPointId};
use multiview::{normalised_of_pixel, triangulate_normalised};
use nalgebra::{Isometry3, Matrix3, Point3, Vector3};

use crate::LocalMappingError;
use crate::common::{
    feature_pixel, feature_sigma2, is_positive, lanes, lanes_distance, scene_median_depth,
};
use crate::settings::LocalMappingSettings;

/// ORB-SLAM's direct index buckets features by the vocabulary node this many levels below the
/// root (`levelsup = 4` in its 6-level vocabulary).
pub const DIRECT_INDEX_DEPTH: usize = 2;

/// A vocabulary and the direct index (features by vocabulary node) of each keyframe, computed
/// once per keyframe (ORB-SLAM's `KeyFrame::ComputeBoW`).
#[derive(Clone)]
pub struct BowIndex {
    vocabulary: Arc<Vocabulary>,
    levels_up: usize,
    vectors: HashMap<KeyframeId, FeatureVector>,
}

impl std::fmt::Debug for BowIndex {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        // The vocabulary has ~10^5 nodes: print its shape, not its contents.
        f.debug_struct("BowIndex")
            .field("vocabulary_words", &self.vocabulary.len())
            .field("levels_up", &self.levels_up)
            .field("keyframes", &self.vectors.len())
            .finish()
    }
}

impl BowIndex {
    pub fn new(vocabulary: Arc<Vocabulary>) -> Self {
        let levels_up = vocabulary.depth().saturating_sub(DIRECT_INDEX_DEPTH);
        Self {
            vocabulary,
            levels_up,
            vectors: HashMap::new(),
        }
    }

    pub fn vocabulary(&self) -> &Arc<Vocabulary> {
        &self.vocabulary
    }

    /// Computes the direct index of keyframe `id` if it is not known yet; false when the
    /// keyframe is not in the map.
    pub fn ensure(&mut self, map: &Map, id: KeyframeId) -> bool {
        if self.vectors.contains_key(&id) {
            return true;
        }
        let Some(kf) = map.keyframe(id) else {
            return false;
        };
        let (_, vector) = self
            .vocabulary
            .transform(&kf.features.features.descriptors, self.levels_up);
        self.vectors.insert(id, vector);
        true
    }

    pub fn get(&self, id: KeyframeId) -> Option<&FeatureVector> {
        self.vectors.get(&id)
    }

    /// Forgets the keyframes that are no longer in the map.
    pub fn retain_in(&mut self, map: &Map) {
        self.vectors.retain(|id, _| map.keyframe(*id).is_some());
    }

    pub fn clear(&mut self) {
        self.vectors.clear();
    }
}

/// Triangulates new points between `current` and its best covisible keyframes; returns the
/// points created. With `bow`, candidate matches share a vocabulary node; without, all
/// unmatched pairs are tried. Stops between neighbours when `abort` is set (a newer keyframe
/// waits).
pub fn create_new_points(
    map: &mut Map,
    current: KeyframeId,
    settings: &LocalMappingSettings,
    mut bow: Option<&mut BowIndex>,
    abort: &AtomicBool,
) -> Result<Vec<MapPointId>, LocalMappingError> {
    let neighbours = map.covisible_keyframes(current, settings.triangulation_neighbours);
    let mut created = Vec::new();
    for (n, &neighbour) in neighbours.iter().enumerate() {
        if n > 0 && abort.load(Ordering::Relaxed) {
            break;
        }
        let (Some(kf1), Some(kf2)) = (map.keyframe(current), map.keyframe(neighbour)) else {
            continue;
        };
        let baseline = (kf2.center() - kf1.center()).norm();
        let Some(median_depth) = scene_median_depth(map, kf2) else {
            continue;
        };
        if !is_positive(median_depth) || baseline / median_depth < settings.min_baseline_depth_ratio
        {
            continue;
        }
        let view1 = View {
            camera_from_world: kf1.camera_from_world,
            features: Arc::clone(&kf1.features),
            unmatched: unmatched(kf1.points()),
        };
        let view2 = View {
            camera_from_world: kf2.camera_from_world,
            features: Arc::clone(&kf2.features),
            unmatched: unmatched(kf2.points()),
        };
        let mut by_node = None;
        if let Some(index) = bow.as_deref_mut()
            && index.ensure(map, current)
            && index.ensure(map, neighbour)
            && let (Some(a), Some(b)) = (index.get(current), index.get(neighbour))
        {
            by_node = Some(common_nodes(a, b));
        }
        let buckets =
            by_node.unwrap_or_else(|| vec![(view1.unmatched.clone(), view2.unmatched.clone())]);
        let matches = search_for_triangulation(&view1, &view2, &buckets, settings);
        for m in matches {
            let (i1, i2) = (m.query as usize, m.train as usize);
            if let Some(point) = triangulate_match(&view1, i1, &view2, i2, settings) {
                created.push(map.create_point(point, &[(current, i1), (neighbour, i2)])?);
            }
        }
    }
    Ok(created)
}

/// Pairs of feature lists (view 1, view 2) within which matches are sought.
type Buckets = Vec<(Vec<usize>, Vec<usize>)>;

/// The features of both views under each vocabulary node they share.
fn common_nodes(a: &FeatureVector, b: &FeatureVector) -> Buckets {
    let (a, b) = (&a.0, &b.0);
    let (mut i, mut j) = (0, 0);
    let mut buckets = Vec::new();
    while i < a.len() && j < b.len() {
        match a[i].0.cmp(&b[j].0) {
            std::cmp::Ordering::Less => i += 1,
            std::cmp::Ordering::Greater => j += 1,
            std::cmp::Ordering::Equal => {
                let list = |l: &[u32]| l.iter().map(|&k| k as usize).collect();
                buckets.push((list(&a[i].1), list(&b[j].1)));
                i += 1;
                j += 1;
            }
        }
    }
    buckets
}

/// One keyframe of a triangulation pair, copied out of the map so the map can be mutated.
struct View {
    camera_from_world: Isometry3<f64>,
    features: Arc<KeyframeFeatures>,
    unmatched: Vec<usize>,
}

fn unmatched(points: &[Option<MapPointId>]) -> Vec<usize> {
    points
        .iter()
        .enumerate()
        .filter(|(_, p)| p.is_none())
        .map(|(i, _)| i)
        .collect()
}

/// The fundamental matrix `F21` on undistorted pixels: `p2ᵀ F21 p1 = 0`.
fn fundamental(view1: &View, view2: &View) -> Matrix3<f64> {
    let camera2_from_camera1 = view2.camera_from_world * view1.camera_from_world.inverse();
    let rotation = camera2_from_camera1
        .rotation
        .to_rotation_matrix()
        .into_inner();
    let essential = geometry::hat(&camera2_from_camera1.translation.vector) * rotation;
    let k1_inv = inverse_intrinsics(&view1.features.camera);
    let k2_inv = inverse_intrinsics(&view2.features.camera);
    k2_inv.transpose() * essential * k1_inv
}

fn inverse_intrinsics(camera: &geometry::PinholeCamera) -> Matrix3<f64> {
    Matrix3::new(
        1.0 / camera.fx,
        0.0,
        -camera.cx / camera.fx,
        0.0,
        1.0 / camera.fy,
        -camera.cy / camera.fy,
        0.0,
        0.0,
        1.0,
    )
}

/// ORB-SLAM's `SearchForTriangulation`: within each bucket, for each unmatched feature of view
/// 1 the closest unmatched, unclaimed feature of view 2 within the Hamming limit that is away
/// from the epipole and near the epipolar line; then the rotation consistency filter.
fn search_for_triangulation(
    view1: &View,
    view2: &View,
    buckets: &Buckets,
    settings: &LocalMappingSettings,
) -> Vec<Match> {
    let f1 = &view1.features.features;
    let f2 = &view2.features.features;
    let f21 = fundamental(view1, view2);
    // The epipole in view 2: the projection of camera 1's centre.
    let center1 = multiview::camera_center(&view1.camera_from_world);
    let epipole =
        multiview::project_ideal(&view2.features.camera, &(view2.camera_from_world * center1));
    let scale2 = f64::from(f2.scale_factor);

    let mut free1 = vec![false; f1.len()];
    for &i in &view1.unmatched {
        free1[i] = true;
    }
    // Unmatched features of view 2 away from the epipole, with their descriptor lanes.
    let mut candidates2: Vec<Option<[u64; 4]>> = vec![None; f2.len()];
    for &i in &view2.unmatched {
        let near_epipole = epipole.is_some_and(|e| {
            let d = f2.undistorted[i] - e;
            let octave = f2.keypoints[i].octave;
            d.norm_squared() < settings.epipole_exclusion_px2 * scale2.powi(i32::from(octave))
        });
        if !near_epipole {
            candidates2[i] = Some(lanes(&f2.descriptors[i]));
        }
    }
    let mut claimed = vec![false; f2.len()];
    let mut matches = Vec::new();
    for (list1, list2) in buckets {
        for &i1 in list1 {
            if !free1.get(i1).copied().unwrap_or(false) {
                continue;
            }
            let d1 = lanes(&f1.descriptors[i1]);
            let p1 = f1.undistorted[i1];
            let line = f21 * Vector3::new(p1.x, p1.y, 1.0);
            let line_norm2 = line.x * line.x + line.y * line.y;
            if !is_positive(line_norm2) {
                continue;
            }
            let mut best: Option<(usize, u32)> = None;
            for &i2 in list2 {
                let Some(Some(d2)) = candidates2.get(i2) else {
                    continue;
                };
                if claimed[i2] {
                    continue;
                }
                let distance = lanes_distance(&d1, d2);
                if distance > settings.triangulation_max_distance
                    || best.is_some_and(|(_, b)| distance >= b)
                {
                    continue;
                }
                let p2 = f2.undistorted[i2];
                let residual = line.x * p2.x + line.y * p2.y + line.z;
                let distance2 = residual * residual / line_norm2;
                if distance2 < settings.epipolar_chi2 * feature_sigma2(&view2.features, i2) {
                    best = Some((i2, distance));
                }
            }
            if let Some((i2, distance)) = best {
                claimed[i2] = true;
                matches.push(Match {
                    query: i1 as u32,
                    train: i2 as u32,
                    distance,
                });
            }
        }
    }
    if settings.check_orientation {
        filter_by_orientation(&matches, &f1.keypoints, &f2.keypoints)
    } else {
        matches
    }
}

/// Triangulates one match and applies ORB-SLAM's checks: ray parallax, positive depth and
/// reprojection χ² in both views, and scale consistency between the two detections.
fn triangulate_match(
    view1: &View,
    i1: usize,
    view2: &View,
    i2: usize,
    settings: &LocalMappingSettings,
) -> Option<Point3<f64>> {
    let (c1, c2) = (&view1.features.camera, &view2.features.camera);
    let (p1, p2) = (
        feature_pixel(&view1.features, i1),
        feature_pixel(&view2.features, i2),
    );
    let (n1, n2) = (normalised_of_pixel(c1, &p1), normalised_of_pixel(c2, &p2));
    // Parallax of the viewing rays, checked before triangulating (cheaper, and the linear
    // solve is unstable for nearly parallel rays).
    let ray1 = view1
        .camera_from_world
        .inverse_transform_vector(&Vector3::new(n1.x, n1.y, 1.0));
    let ray2 = view2
        .camera_from_world
        .inverse_transform_vector(&Vector3::new(n2.x, n2.y, 1.0));
    let cosine = ray1.dot(&ray2) / (ray1.norm() * ray2.norm());
    if !(cosine > 0.0 && cosine < settings.max_parallax_cosine) {
        return None;
    }
    let point =
        triangulate_normalised(&view1.camera_from_world, &n1, &view2.camera_from_world, &n2)?;
    for (camera, pose, pixel, features, index) in [
        (c1, &view1.camera_from_world, &p1, &view1.features, i1),
        (c2, &view2.camera_from_world, &p2, &view2.features, i2),
    ] {
        if !is_positive(multiview::depth_in(pose, &point)) {
            return None;
        }
        let inv_sigma2 = 1.0 / feature_sigma2(features, index);
        let chi2 = multiview::reprojection_chi2(camera, pose, &point, pixel, inv_sigma2)?;
        if chi2.is_nan() || chi2 > settings.reprojection_chi2 {
            return None;
        }
    }
    // Scale consistency: the distance ratio of the two views must agree with the ratio of
    // their detection scales (ORB-SLAM's `ratioDist` vs `ratioOctave`).
    let dist1 = (point - multiview::camera_center(&view1.camera_from_world)).norm();
    let dist2 = (point - multiview::camera_center(&view2.camera_from_world)).norm();
    if !(is_positive(dist1) && is_positive(dist2)) {
        return None;
    }
    let scale = f64::from(view1.features.features.scale_factor);
    let octave1 = view1.features.features.keypoints[i1].octave;
    let octave2 = view2.features.features.keypoints[i2].octave;
    let ratio_distance = dist2 / dist1;
    let ratio_octave = scale.powi(i32::from(octave1) - i32::from(octave2));
    let factor = settings.scale_consistency_factor * scale;
    if ratio_distance * factor < ratio_octave || ratio_distance > ratio_octave * factor {
        return None;
    }
    Some(point)
}
