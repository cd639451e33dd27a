//! Map-aware feature searches (ORB-SLAM's `ORBmatcher`), built on the features crate's grid,
//! Hamming distance and orientation filter.

use features::matching::{Match, filter_by_orientation, hamming};
use features::{Descriptor, KeyPoint};
use geometry::PinholeCamera;
use map::{Keyframe, Map, MapPoint, MapPointId};
use nalgebra::{Isometry3, Point2, Point3};

use crate::frame::Frame;

/// Descriptor distance accepted for projection searches (ORB-SLAM's `TH_HIGH`, of 256 bits).
pub const TH_HIGH: u32 = 100;
/// Descriptor distance accepted for searches without a geometric prior (ORB-SLAM's `TH_LOW`).
pub const TH_LOW: u32 = 50;
/// Map points seen at a grazing angle to their mean viewing direction are not searched: ORB
/// descriptors are not invariant to that much perspective change (ORB-SLAM: cos 60°).
pub const VIEWING_COS_LIMIT: f64 = 0.5;
/// A point is searched only between 0.8 × its minimum and 1.2 × its maximum detection distance
/// (ORB-SLAM's `isInFrustum` margins on the scale-invariance range).
const DISTANCE_MARGIN_LOW: f64 = 0.8;
const DISTANCE_MARGIN_HIGH: f64 = 1.2;

/// The part of the image plane (undistorted pixels) where keypoints can be: for a distorted
/// camera, the bounding box of the undistorted border (ORB-SLAM's `ComputeImageBounds`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ImageBounds {
    pub min_x: f64,
    pub max_x: f64,
    pub min_y: f64,
    pub max_y: f64,
}

impl ImageBounds {
    pub fn of(camera: &PinholeCamera) -> Self {
        let (w, h) = (f64::from(camera.width), f64::from(camera.height));
        if camera.distortion.is_zero() {
            return Self {
                min_x: 0.0,
                max_x: w,
                min_y: 0.0,
                max_y: h,
            };
        }
        let mut bounds = Self {
            min_x: f64::INFINITY,
            max_x: f64::NEG_INFINITY,
            min_y: f64::INFINITY,
            max_y: f64::NEG_INFINITY,
        };
        // Corners and edge midpoints: barrel distortion bulges the edges, not only the corners.
        for (u, v) in [
            (0.0, 0.0),
            (w, 0.0),
            (0.0, h),
            (w, h),
            (w / 2.0, 0.0),
            (w / 2.0, h),
            (0.0, h / 2.0),
            (w, h / 2.0),
        ] {
            if let Some(p) = camera.undistort_pixel(&Point2::new(u, v)) {
                bounds.min_x = bounds.min_x.min(p.x);
                bounds.max_x = bounds.max_x.max(p.x);
                bounds.min_y = bounds.min_y.min(p.y);
                bounds.max_y = bounds.max_y.max(p.y);
            }
        }
        if !bounds.min_x.is_finite() {
            return Self {
                min_x: 0.0,
                max_x: w,
                min_y: 0.0,
                max_y: h,
            };
        }
        bounds
    }

    pub fn contains(&self, p: &Point2<f64>) -> bool {
        p.x >= self.min_x && p.x < self.max_x && p.y >= self.min_y && p.y < self.max_y
    }
}

/// Ideal (undistorted) projection of a world point; `None` behind the camera.
pub fn project(
    camera: &PinholeCamera,
    camera_from_world: &Isometry3<f64>,
    world: &Point3<f64>,
) -> Option<Point2<f64>> {
    multiview::project_ideal(camera, &(camera_from_world * world))
}

/// Where a map point is predicted in a frame, when it is worth searching there.
#[derive(Clone, Copy, Debug)]
pub struct FrustumView {
    pub pixel: Point2<f64>,
    pub octave: u8,
    pub view_cos: f64,
}

/// ORB-SLAM's `Frame::isInFrustum`: in front, inside the image, within the point's distance
/// range and not at a grazing angle. Predicts the pyramid level it should be detected at.
pub fn in_frustum(
    point: &MapPoint,
    camera: &PinholeCamera,
    bounds: &ImageBounds,
    camera_from_world: &Isometry3<f64>,
    camera_center: &Point3<f64>,
    scale_factor: f64,
    n_levels: usize,
) -> Option<FrustumView> {
    let pixel = project(camera, camera_from_world, &point.position)?;
    if !bounds.contains(&pixel) {
        return None;
    }
    let ray = point.position - camera_center;
    let distance = ray.norm();
    if distance < DISTANCE_MARGIN_LOW * point.min_distance
        || distance > DISTANCE_MARGIN_HIGH * point.max_distance
    {
        return None;
    }
    let view_cos = ray.dot(&point.normal) / distance;
    if view_cos < VIEWING_COS_LIMIT {
        return None;
    }
    Some(FrustumView {
        pixel,
        octave: point.predict_octave(distance, scale_factor, n_levels),
        view_cos,
    })
}

/// Best and second-best candidate of one search.
#[derive(Clone, Copy)]
struct Best2 {
    best: Option<usize>,
    best_distance: u32,
    best_octave: u8,
    second_distance: u32,
    second_octave: u8,
}

impl Best2 {
    fn new() -> Self {
        Self {
            best: None,
            best_distance: u32::MAX,
            best_octave: 0,
            second_distance: u32::MAX,
            second_octave: 0,
        }
    }

    fn offer(&mut self, index: usize, distance: u32, octave: u8) {
        if distance < self.best_distance {
            self.second_distance = self.best_distance;
            self.second_octave = self.best_octave;
            self.best = Some(index);
            self.best_distance = distance;
            self.best_octave = octave;
        } else if distance < self.second_distance {
            self.second_distance = distance;
            self.second_octave = octave;
        }
    }
}

fn octave_window(octave: u8, below: u8, above: u8, n_levels: usize) -> (u8, u8) {
    let top = (n_levels.max(1) - 1) as u8;
    (
        octave.saturating_sub(below),
        octave.saturating_add(above).min(top),
    )
}

/// ORB-SLAM's `SearchForInitialization`: level-0 features of the first frame looked up in a
/// window around where they were last matched; ratio test and orientation consistency.
/// Updates `previous_matched` (the window centres) and returns, per feature of `first`, the
/// matched feature of `second`.
pub fn search_for_initialization(
    first: &Frame,
    second: &Frame,
    previous_matched: &mut [Point2<f64>],
    window: f64,
    ratio: f32,
) -> Vec<Option<usize>> {
    let f1 = &first.features.features;
    let f2 = &second.features.features;
    let mut matches12: Vec<Option<usize>> = vec![None; f1.len()];
    let mut matched_distance = vec![u32::MAX; f2.len()];
    let mut matches21: Vec<Option<usize>> = vec![None; f2.len()];
    let mut candidates = Vec::new();
    for i1 in 0..f1.len() {
        if f1.keypoints[i1].octave > 0 {
            continue;
        }
        let centre = previous_matched[i1];
        second.features.grid.features_in_area_into(
            centre.x as f32,
            centre.y as f32,
            window as f32,
            0,
            0,
            &mut candidates,
        );
        let mut best = Best2::new();
        for &i2 in &candidates {
            let distance = hamming(&f1.descriptors[i1], &f2.descriptors[i2]);
            if matched_distance[i2] <= distance {
                continue;
            }
            best.offer(i2, distance, 0);
        }
        let Some(i2) = best.best else { continue };
        if best.best_distance > TH_LOW
            || (best.best_distance as f32) >= ratio * best.second_distance as f32
        {
            continue;
        }
        if let Some(previous) = matches21[i2] {
            matches12[previous] = None;
        }
        matches12[i1] = Some(i2);
        matches21[i2] = Some(i1);
        matched_distance[i2] = best.best_distance;
    }
    let list: Vec<Match> = matches12
        .iter()
        .enumerate()
        .filter_map(|(i1, m)| {
            m.map(|i2| Match {
                query: i1 as u32,
                train: i2 as u32,
                distance: 0,
            })
        })
        .collect();
    let kept = filter_by_orientation(&list, &f1.keypoints, &f2.keypoints);
    let mut out = vec![None; f1.len()];
    for m in kept {
        out[m.query as usize] = Some(m.train as usize);
        previous_matched[m.query as usize] = f2.undistorted[m.train as usize];
    }
    out
}

/// Whether feature `index` of `frame` already holds a match that should not be overwritten.
fn taken(frame: &Frame, index: usize) -> bool {
    frame.points[index].is_some()
}

/// ORB-SLAM's `SearchByProjection(Frame, LastFrame)`: the last frame's map points projected with
/// the predicted pose, searched within `th × scale^octave` pixels at the last octave ± 1.
/// Returns the number of new matches (orientation-consistent).
pub fn search_last_frame(
    current: &mut Frame,
    last: &Frame,
    map: &Map,
    camera: &PinholeCamera,
    bounds: &ImageBounds,
    th: f64,
    max_distance: u32,
) -> usize {
    let features = &current.features.features;
    let last_features = &last.features.features;
    let scale_factor = current.scale_factor();
    let n_levels = features.n_levels;
    let mut best_for_feature: Vec<(u32, Option<MapPointId>, usize)> =
        vec![(u32::MAX, None, 0); current.len()];
    let mut candidates = Vec::new();
    for (last_index, point) in last.points.iter().enumerate() {
        let Some(id) = point else { continue };
        if last.outliers[last_index] {
            continue;
        }
        let Some(point) = map.resolve(*id).and_then(|id| map.point(id)) else {
            continue;
        };
        let Some(pixel) = project(camera, &current.camera_from_world, &point.position) else {
            continue;
        };
        if !bounds.contains(&pixel) {
            continue;
        }
        let octave = last_features.keypoints[last_index].octave;
        let radius = th * scale_factor.powi(i32::from(octave));
        let (lo, hi) = octave_window(octave, 1, 1, n_levels);
        let best = best_free_in_window(
            current,
            &point.descriptor,
            &pixel,
            radius,
            (lo, hi),
            &mut candidates,
        );
        if let Some(i) = best.best
            && best.best_distance <= max_distance
            && best.best_distance < best_for_feature[i].0
        {
            best_for_feature[i] = (best.best_distance, Some(point.id), last_index);
        }
    }
    let other = &last_features.keypoints;
    assign_orientation_consistent(current, &best_for_feature, other)
}

/// A local map point predicted in view, prepared for [`search_local_points`].
#[derive(Clone, Copy, Debug)]
pub struct LocalPointQuery {
    pub id: MapPointId,
    pub view: FrustumView,
}

/// ORB-SLAM's `SearchByProjection(Frame, vpMapPoints, th)`: local map points predicted in view,
/// searched at their predicted octave (and one below) within a radius that grows with the
/// viewing angle; ratio test when best and second best are on the same level. A feature keeps
/// the closest point that claims it. Returns the number of new matches.
pub fn search_local_points(
    frame: &mut Frame,
    queries: &[LocalPointQuery],
    map: &Map,
    th: f64,
    ratio: f32,
    max_distance: u32,
) -> usize {
    let features = &frame.features.features;
    let scale_factor = frame.scale_factor();
    let n_levels = features.n_levels;
    let mut best_for_feature: Vec<(u32, Option<MapPointId>)> = vec![(u32::MAX, None); frame.len()];
    let mut candidates = Vec::new();
    for query in queries {
        let Some(point) = map.point(query.id) else {
            continue;
        };
        // ORB-SLAM's RadiusByViewingCos: nearly frontal views are searched tighter.
        let base = if query.view.view_cos > 0.998 {
            2.5
        } else {
            4.0
        };
        let radius = th * base * scale_factor.powi(i32::from(query.view.octave));
        let (lo, hi) = octave_window(query.view.octave, 1, 0, n_levels);
        frame.features.grid.features_in_area_into(
            query.view.pixel.x as f32,
            query.view.pixel.y as f32,
            radius as f32,
            lo,
            hi,
            &mut candidates,
        );
        let mut best = Best2::new();
        for &i in &candidates {
            if taken(frame, i) {
                continue;
            }
            best.offer(
                i,
                hamming(&point.descriptor, &features.descriptors[i]),
                features.keypoints[i].octave,
            );
        }
        let Some(i) = best.best else { continue };
        if best.best_distance > max_distance {
            continue;
        }
        if best.best_octave == best.second_octave
            && best.second_distance != u32::MAX
            && best.best_distance as f32 > ratio * best.second_distance as f32
        {
            continue;
        }
        if best.best_distance < best_for_feature[i].0 {
            best_for_feature[i] = (best.best_distance, Some(point.id));
        }
    }
    let mut n = 0;
    for (i, (_, point)) in best_for_feature.into_iter().enumerate() {
        if point.is_some() {
            frame.points[i] = point;
            frame.outliers[i] = false;
            n += 1;
        }
    }
    n
}

/// Matches a keyframe's map-point features against a frame by descriptor only (used where
/// ORB-SLAM matches by bag of words: tracking the reference keyframe, relocalisation):
/// nearest neighbour with ratio test and `max_distance`, one frame feature per point,
/// orientation-consistent. Only features not matched yet are considered. Returns the number of
/// matches written into `frame`.
pub fn search_keyframe_by_descriptor(
    frame: &mut Frame,
    keyframe: &Keyframe,
    map: &Map,
    ratio: f32,
    max_distance: u32,
) -> usize {
    let kf_features = &keyframe.features.features;
    let features = &frame.features.features;
    let mut queries = Vec::new();
    let mut query_points = Vec::new();
    for (index, point) in keyframe.points().iter().enumerate() {
        if let Some(id) = point.and_then(|p| map.resolve(p))
            && map.point(id).is_some()
        {
            queries.push(kf_features.descriptors[index]);
            query_points.push((index, id));
        }
    }
    let free: Vec<usize> = (0..frame.len()).filter(|&i| !taken(frame, i)).collect();
    let train: Vec<features::Descriptor> = free.iter().map(|&i| features.descriptors[i]).collect();
    let nearest = features::matching::knn2(&queries, &train);
    let mut best_for_feature: Vec<(u32, usize)> = vec![(u32::MAX, usize::MAX); frame.len()];
    for (q, n) in nearest.iter().enumerate() {
        if n.best == u32::MAX || n.best_distance > max_distance {
            continue;
        }
        if n.second != u32::MAX && n.best_distance as f32 >= ratio * n.second_distance as f32 {
            continue;
        }
        let i = free[n.best as usize];
        if n.best_distance < best_for_feature[i].0 {
            best_for_feature[i] = (n.best_distance, q);
        }
    }
    let list: Vec<Match> = best_for_feature
        .iter()
        .enumerate()
        .filter(|(_, (d, _))| *d != u32::MAX)
        .map(|(i, &(d, q))| Match {
            query: i as u32,
            train: query_points[q].0 as u32,
            distance: d,
        })
        .collect();
    let kept = filter_by_orientation(&list, &features.keypoints, &kf_features.keypoints);
    for m in &kept {
        let i = m.query as usize;
        let q = best_for_feature[i].1;
        frame.points[i] = Some(query_points[q].1);
        frame.outliers[i] = false;
    }
    kept.len()
}

/// ORB-SLAM's `SearchByProjection(Frame, KeyFrame, found, th, ORBdist)` for relocalisation: the
/// keyframe's points not yet matched, projected with the frame's pose. Returns new matches.
pub fn search_keyframe_by_projection(
    frame: &mut Frame,
    keyframe: &Keyframe,
    map: &Map,
    camera: &PinholeCamera,
    bounds: &ImageBounds,
    th: f64,
    max_distance: u32,
) -> usize {
    let features = &frame.features.features;
    let scale_factor = frame.scale_factor();
    let n_levels = features.n_levels;
    let center = multiview::camera_center(&frame.camera_from_world);
    let already: std::collections::BTreeSet<MapPointId> =
        frame.points.iter().flatten().copied().collect();
    let mut best_for_feature: Vec<(u32, Option<MapPointId>, usize)> =
        vec![(u32::MAX, None, 0); frame.len()];
    let mut candidates = Vec::new();
    for (kf_index, point) in keyframe.points().iter().enumerate() {
        let Some(point) = point
            .and_then(|p| map.resolve(p))
            .and_then(|p| map.point(p))
        else {
            continue;
        };
        if already.contains(&point.id) {
            continue;
        }
        let Some(pixel) = project(camera, &frame.camera_from_world, &point.position) else {
            continue;
        };
        if !bounds.contains(&pixel) {
            continue;
        }
        let distance = (point.position - center).norm();
        if distance < DISTANCE_MARGIN_LOW * point.min_distance
            || distance > DISTANCE_MARGIN_HIGH * point.max_distance
        {
            continue;
        }
        let octave = point.predict_octave(distance, scale_factor, n_levels);
        let radius = th * scale_factor.powi(i32::from(octave));
        let (lo, hi) = octave_window(octave, 1, 1, n_levels);
        let best = best_free_in_window(
            frame,
            &point.descriptor,
            &pixel,
            radius,
            (lo, hi),
            &mut candidates,
        );
        if let Some(i) = best.best
            && best.best_distance <= max_distance
            && best.best_distance < best_for_feature[i].0
        {
            best_for_feature[i] = (best.best_distance, Some(point.id), kf_index);
        }
    }
    let other = &keyframe.features.features.keypoints;
    assign_orientation_consistent(frame, &best_for_feature, other)
}

/// Best and second-best (ratio-test input) of the features of `frame` inside the `radius` window
/// around `pixel` at octaves `lo..=hi` that hold no match yet, by Hamming distance to
/// `descriptor`.
fn best_free_in_window(
    frame: &Frame,
    descriptor: &Descriptor,
    pixel: &Point2<f64>,
    radius: f64,
    (lo, hi): (u8, u8),
    candidates: &mut Vec<usize>,
) -> Best2 {
    frame.features.grid.features_in_area_into(
        pixel.x as f32,
        pixel.y as f32,
        radius as f32,
        lo,
        hi,
        candidates,
    );
    let descriptors = &frame.features.features.descriptors;
    let mut best = Best2::new();
    for &i in candidates.iter() {
        if taken(frame, i) {
            continue;
        }
        best.offer(i, hamming(descriptor, &descriptors[i]), 0);
    }
    best
}

/// Keeps the orientation-consistent (30-bin histogram) part of the per-feature best matches
/// `(distance, point, index in the other view)` and assigns their points to `frame`; returns
/// how many.
fn assign_orientation_consistent(
    frame: &mut Frame,
    best_for_feature: &[(u32, Option<MapPointId>, usize)],
    other_keypoints: &[KeyPoint],
) -> usize {
    let list: Vec<Match> = best_for_feature
        .iter()
        .enumerate()
        .filter(|(_, (_, p, _))| p.is_some())
        .map(|(i, &(d, _, k))| Match {
            query: i as u32,
            train: k as u32,
            distance: d,
        })
        .collect();
    let kept = filter_by_orientation(&list, &frame.features.features.keypoints, other_keypoints);
    for m in &kept {
        let i = m.query as usize;
        frame.points[i] = best_for_feature[i].1;
        frame.outliers[i] = false;
    }
    kept.len()
}
