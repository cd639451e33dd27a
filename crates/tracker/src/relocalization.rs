//! Relocalisation (ORB-SLAM's `Tracking::Relocalization`): candidate keyframes that look like
//! the frame, descriptor matches to their map points, PnP in RANSAC, pose optimisation, and a
//! guided search for more matches until the pose is well supported.

use std::collections::HashMap;
use std::sync::Arc;

use features::bow::{BowVector, Vocabulary};
use features::matching::knn2;
use geometry::PinholeCamera;
use map::{Keyframe, KeyframeId, Map};
use multiview::{PoseOptimizationSettings, sigma2_of_octave};

use crate::frame::Frame;
use crate::search::{
    ImageBounds, TH_HIGH, TH_LOW, search_keyframe_by_descriptor, search_keyframe_by_projection,
};

/// Candidate keyframes tried per relocalisation attempt (each: descriptor matching, PnP RANSAC,
/// pose optimisation and up to two guided searches).
const MAX_CANDIDATES: usize = 10;
/// Keyframe BoW vectors computed per attempt at most (issue 23: an attempt's cost must not grow
/// with the map). The first attempt in a large map searches the newest keyframes; each later
/// attempt adds older ones, so a map of N keyframes is covered after N / this many frames.
const MAX_NEW_WORDS_PER_ATTEMPT: usize = 16;
/// Descriptor ratio for candidate matching (ORB-SLAM: 0.75) and matches a candidate needs (15).
const CANDIDATE_RATIO: f32 = 0.75;
const MIN_CANDIDATE_MATCHES: usize = 15;
/// Inliers for an accepted relocalisation (ORB-SLAM: 50), and the window sizes and descriptor
/// distances of the two guided searches that try to reach it (10 px / TH_HIGH, then 3 px / 64).
const MIN_RELOCALISATION_INLIERS: usize = 50;
const MIN_PNP_INLIERS: usize = 10;
const GUIDED_RADIUS_WIDE: f64 = 10.0;
const GUIDED_RADIUS_NARROW: f64 = 3.0;
const GUIDED_DISTANCE_NARROW: u32 = 64;
const MIN_INLIERS_FOR_NARROW_SEARCH: usize = 30;

/// Candidate search (ORB-SLAM's `DetectRelocalizationCandidates`): keyframes sharing at least
/// 80 % of the best keyframe's common words are scored, each score accumulated over its 10 best
/// covisible keyframes, and groups above 75 % of the best accumulated score give their best
/// keyframe.
const MIN_COMMON_WORDS_RATIO: f32 = 0.8;
const GROUP_NEIGHBOURS: usize = 10;
const MIN_GROUP_SCORE_RATIO: f32 = 0.75;

/// BoW vectors of the map's keyframes, each computed once, for the candidate search. The tracker
/// keeps them (not the map) because only relocalisation reads them.
#[derive(Debug)]
pub struct KeyframeWords {
    vocabulary: Arc<Vocabulary>,
    vectors: HashMap<KeyframeId, BowVector>,
}

impl KeyframeWords {
    pub fn new(vocabulary: Arc<Vocabulary>) -> Self {
        Self {
            vocabulary,
            vectors: HashMap::new(),
        }
    }

    pub fn clear(&mut self) {
        self.vectors.clear();
    }

    fn words(&self, descriptors: &[features::Descriptor]) -> BowVector {
        self.vocabulary.transform(descriptors, 0).0
    }

    /// Computes the vectors of up to [`MAX_NEW_WORDS_PER_ATTEMPT`] keyframes seen for the first
    /// time, newest first, and forgets culled ones.
    fn update(&mut self, map: &Map) {
        self.vectors.retain(|id, _| map.keyframe(*id).is_some());
        let mut missing: Vec<&Keyframe> = map
            .keyframes()
            .filter(|kf| !self.vectors.contains_key(&kf.id))
            .collect();
        missing.sort_by_key(|k| std::cmp::Reverse(k.id));
        for kf in missing.into_iter().take(MAX_NEW_WORDS_PER_ATTEMPT) {
            let words = self.words(&kf.features.features.descriptors);
            self.vectors.insert(kf.id, words);
        }
    }
}

/// Keyframes that look like the frame by their words, best group first.
pub fn bow_candidates(frame: &Frame, map: &Map, words: &mut KeyframeWords) -> Vec<KeyframeId> {
    words.update(map);
    let query = words.words(&frame.features.features.descriptors);
    let shared: Vec<(KeyframeId, usize)> = words
        .vectors
        .iter()
        .map(|(&id, v)| (id, query.common_words(v)))
        .filter(|&(_, n)| n > 0)
        .collect();
    let Some(max_common) = shared.iter().map(|&(_, n)| n).max() else {
        return Vec::new();
    };
    let min_common = (MIN_COMMON_WORDS_RATIO * max_common as f32) as usize;
    let scores: HashMap<KeyframeId, f32> = shared
        .iter()
        .filter(|&&(_, n)| n > min_common)
        .map(|&(id, _)| (id, query.score(&words.vectors[&id])))
        .collect();
    let mut groups: Vec<(f32, KeyframeId)> = scores
        .iter()
        .map(|(&id, &score)| {
            let (mut total, mut best, mut best_score) = (score, id, score);
            for neighbour in map.covisible_keyframes(id, GROUP_NEIGHBOURS) {
                if let Some(&s) = scores.get(&neighbour) {
                    total += s;
                    if s > best_score {
                        (best, best_score) = (neighbour, s);
                    }
                }
            }
            (total, best)
        })
        .collect();
    let best_total = groups.iter().map(|g| g.0).fold(0.0f32, f32::max);
    groups.retain(|g| g.0 >= MIN_GROUP_SCORE_RATIO * best_total);
    groups.sort_by(|a, b| b.0.total_cmp(&a.0).then(b.1.cmp(&a.1)));
    let mut out: Vec<KeyframeId> = Vec::new();
    for (_, id) in groups {
        if !out.contains(&id) {
            out.push(id);
        }
    }
    out.truncate(MAX_CANDIDATES);
    out
}

/// Keyframes that share most descriptors with the frame, best first (brute force over every
/// keyframe: the search without a vocabulary).
pub fn candidates(frame: &Frame, map: &Map) -> Vec<KeyframeId> {
    let descriptors = &frame.features.features.descriptors;
    let mut scored: Vec<(usize, KeyframeId)> = map
        .keyframes()
        .map(|kf| {
            let mapped: Vec<features::Descriptor> = kf
                .points()
                .iter()
                .enumerate()
                .filter(|(_, p)| p.is_some())
                .map(|(i, _)| kf.features.features.descriptors[i])
                .collect();
            let good = knn2(&mapped, descriptors)
                .iter()
                .filter(|n| {
                    n.best != u32::MAX
                        && n.best_distance <= TH_LOW
                        && (n.second == u32::MAX
                            || (n.best_distance as f32)
                                < CANDIDATE_RATIO * n.second_distance as f32)
                })
                .count();
            (good, kf.id)
        })
        .filter(|&(good, _)| good >= MIN_CANDIDATE_MATCHES)
        .collect();
    scored.sort_by(|a, b| b.0.cmp(&a.0).then(b.1.cmp(&a.1)));
    scored
        .into_iter()
        .take(MAX_CANDIDATES)
        .map(|(_, id)| id)
        .collect()
}

/// Tries to relocalise `frame` in `map`; on success the frame holds its pose and inlier matches
/// and the keyframe it was relocalised against is returned.
pub fn relocalise(
    frame: &mut Frame,
    map: &Map,
    camera: &PinholeCamera,
    bounds: &ImageBounds,
    pose_settings: &PoseOptimizationSettings,
    words: Option<&mut KeyframeWords>,
) -> Option<KeyframeId> {
    if frame.is_empty() || map.n_keyframes() == 0 {
        return None;
    }
    let candidates = match words {
        Some(words) => bow_candidates(frame, map, words),
        None => candidates(frame, map),
    };
    for candidate in candidates {
        let keyframe: &Keyframe = map.keyframe(candidate)?;
        frame.clear_matches();
        let n = search_keyframe_by_descriptor(frame, keyframe, map, CANDIDATE_RATIO, TH_LOW);
        if n < MIN_CANDIDATE_MATCHES {
            continue;
        }
        let scale_factor = frame.scale_factor();
        let mut correspondences = Vec::new();
        let mut indices = Vec::new();
        for (i, point) in frame.points.iter().enumerate() {
            if let Some(p) = point.and_then(|p| map.point(p)) {
                correspondences.push(multiview::PnpCorrespondence::new(
                    p.position,
                    frame.undistorted(i),
                    sigma2_of_octave(scale_factor, frame.octave(i)),
                ));
                indices.push(i);
            }
        }
        let settings = multiview::PnpSettings {
            seed: frame.index as u64,
            ..multiview::PnpSettings::default()
        };
        let Ok(pnp) = multiview::solve_pnp_ransac(camera, &correspondences, &settings) else {
            continue;
        };
        for (k, &i) in indices.iter().enumerate() {
            if !pnp.inliers[k] {
                frame.points[i] = None;
            }
        }
        frame.camera_from_world = pnp.camera_from_world;
        let mut good = optimise(frame, map, camera, pose_settings);
        if good < MIN_PNP_INLIERS {
            continue;
        }
        frame.drop_outliers();
        if good < MIN_RELOCALISATION_INLIERS {
            let added = search_keyframe_by_projection(
                frame,
                keyframe,
                map,
                camera,
                bounds,
                GUIDED_RADIUS_WIDE,
                TH_HIGH,
            );
            if good + added >= MIN_RELOCALISATION_INLIERS {
                good = optimise(frame, map, camera, pose_settings);
                if good > MIN_INLIERS_FOR_NARROW_SEARCH && good < MIN_RELOCALISATION_INLIERS {
                    frame.drop_outliers();
                    let added = search_keyframe_by_projection(
                        frame,
                        keyframe,
                        map,
                        camera,
                        bounds,
                        GUIDED_RADIUS_NARROW,
                        GUIDED_DISTANCE_NARROW,
                    );
                    if good + added >= MIN_RELOCALISATION_INLIERS {
                        good = optimise(frame, map, camera, pose_settings);
                    }
                }
                frame.drop_outliers();
            }
        }
        if good >= MIN_RELOCALISATION_INLIERS {
            return Some(candidate);
        }
    }
    frame.clear_matches();
    None
}

fn optimise(
    frame: &mut Frame,
    map: &Map,
    camera: &PinholeCamera,
    settings: &PoseOptimizationSettings,
) -> usize {
    let scale_factor = frame.scale_factor();
    let mut observations = Vec::new();
    let mut indices = Vec::new();
    for (i, point) in frame.points.iter().enumerate() {
        if let Some(p) = point.and_then(|p| map.point(p)) {
            observations.push(multiview::PoseObservation::new(
                p.position,
                frame.undistorted(i),
                1.0 / sigma2_of_octave(scale_factor, frame.octave(i)),
            ));
            indices.push(i);
        }
    }
    match multiview::optimize_pose(camera, &frame.camera_from_world, &observations, settings) {
        Ok(result) => {
            frame.camera_from_world = result.camera_from_world;
            for (k, &i) in indices.iter().enumerate() {
                frame.outliers[i] = !result.inliers[k];
            }
            result.n_inliers
        }
        Err(_) => 0,
    }
}
