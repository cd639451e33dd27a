//! Loop (and merge) verification, after ORB-SLAM3's `DetectCommonRegionsFromBoW`: BoW matches
//! between the query keyframe and the candidate's covisibility window, Sim(3) RANSAC, guided
//! projection matching through the Sim(3), Sim(3) refinement, and a final projection with the
//! refined Sim(3); each stage needs a minimum number of matches or the candidate is rejected.

use std::collections::BTreeSet;

use features::bow::Vocabulary;
use geometry::Sim3;
use map::{Keyframe, KeyframeId, Map, MapPointId};
use multiview::{Sim3Match, Sim3Settings, solve_sim3_ransac};

use crate::Rejection;
use crate::matching::{
    FeatureVectors, TH_LOW, feature_sigma2, points_of, search_by_bow, search_by_projection,
};
use crate::refine::{RefineMatch, refine_sim3};

/// Settings of verification; the defaults are ORB-SLAM3's (`LoopClosing.cc`,
/// `DetectCommonRegionsFromBoW`).
#[derive(Clone, Debug, PartialEq)]
pub struct VerificationSettings {
    /// Covisible keyframes of the candidate matched by BoW with it (`nNumCovisibles = 10`).
    pub window: usize,
    /// BoW matches needed (`nBoWMatches = 20`), with ratio 0.9 (`ORBmatcher matcherBoW(0.9)`).
    pub min_bow_matches: usize,
    pub bow_ratio: f32,
    /// Sim(3) RANSAC: inliers (`nBoWInliers = 15`), iterations (300) and confidence (0.99).
    pub min_ransac_inliers: usize,
    pub ransac_iterations: usize,
    pub ransac_confidence: f64,
    /// Guided projection matching: radius 8 px × level scale, descriptor distance
    /// 1.5 × TH_LOW, matches needed (`nProjMatches = 50`).
    pub projection_radius: f64,
    pub projection_max_distance: u32,
    pub min_projection_matches: usize,
    /// Inliers of the Sim(3) refinement needed (`nSim3Inliers = 20`).
    pub min_refined_inliers: usize,
    /// Projection with the refined Sim(3): radius 5 px, distance TH_LOW, matches needed
    /// (`nProjOptMatches = 80`).
    pub reprojection_radius: f64,
    pub reprojection_max_distance: u32,
    pub min_reprojected_matches: usize,
    /// Monocular maps estimate the scale.
    pub fix_scale: bool,
    /// Refine the scale by reprojection too (ORB-SLAM does). Off: the refinement moves rotation
    /// and translation and keeps the 3-D–3-D RANSAC's scale, because reprojections constrain
    /// a similarity's scale only through the baseline between query and loop keyframe, which
    /// is small where places are recognised; measured on the synthetic ring
    /// (`tests/ring.rs`): true scale 1.390, RANSAC 1.391, reprojection-refined 1.494 (a lower
    /// cost: the maps' own drift is fitted); true 1.062, RANSAC 1.058, refined 1.067; and with
    /// query and loop keyframe at the same spot, refined to 0.14 from 1.06.
    pub refine_scale: bool,
}

impl Default for VerificationSettings {
    fn default() -> Self {
        Self {
            window: 10,
            min_bow_matches: 20,
            bow_ratio: 0.9,
            min_ransac_inliers: 15,
            ransac_iterations: 300,
            ransac_confidence: 0.99,
            projection_radius: 8.0,
            projection_max_distance: TH_LOW * 3 / 2,
            min_projection_matches: 50,
            min_refined_inliers: 20,
            reprojection_radius: 5.0,
            reprojection_max_distance: TH_LOW,
            min_reprojected_matches: 80,
            fix_scale: false,
            refine_scale: false,
        }
    }
}

/// How many matches each stage kept (for reports).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct StageCounts {
    pub bow_matches: usize,
    pub ransac_inliers: usize,
    pub projection_matches: usize,
    pub refined_inliers: usize,
    pub reprojected_matches: usize,
}

/// A verified loop or merge: the query keyframe, the candidate keyframe (in the candidate's
/// map), the similarity between them and the query's matches to the candidate map's points.
#[derive(Clone, Debug, PartialEq)]
pub struct VerifiedLoop {
    pub query: KeyframeId,
    pub candidate: KeyframeId,
    /// Maps candidate-camera points into the query camera.
    pub query_from_candidate: Sim3,
    /// The query keyframe's pose in the candidate map's world: `S_qc · T_cw`.
    pub corrected_query_from_world: Sim3,
    /// (query feature, candidate-map point) of the final projection.
    pub matches: Vec<(usize, MapPointId)>,
    /// The candidate and its covisible keyframes whose points were projected.
    pub window: Vec<KeyframeId>,
    pub counts: StageCounts,
}

/// Verifies a loop candidate inside one map.
pub fn verify_loop_candidate(
    map: &Map,
    query: KeyframeId,
    candidate: KeyframeId,
    vocabulary: &Vocabulary,
    settings: &VerificationSettings,
) -> Result<VerifiedLoop, Rejection> {
    verify(map, query, map, candidate, true, vocabulary, settings)
}

/// Verifies that `query` of `active` sees the place of `candidate` of `other` (a merge).
pub fn verify_merge_candidate(
    active: &Map,
    query: KeyframeId,
    other: &Map,
    candidate: KeyframeId,
    vocabulary: &Vocabulary,
    settings: &VerificationSettings,
) -> Result<VerifiedLoop, Rejection> {
    verify(active, query, other, candidate, false, vocabulary, settings)
}

/// Tries the candidates in order; the first that passes is returned, otherwise every
/// candidate's rejection.
pub fn verify_loop(
    map: &Map,
    query: KeyframeId,
    candidates: &[KeyframeId],
    vocabulary: &Vocabulary,
    settings: &VerificationSettings,
) -> Result<VerifiedLoop, Vec<(KeyframeId, Rejection)>> {
    let mut rejections = Vec::new();
    for &candidate in candidates {
        match verify_loop_candidate(map, query, candidate, vocabulary, settings) {
            Ok(verified) => return Ok(verified),
            Err(rejection) => rejections.push((candidate, rejection)),
        }
    }
    Err(rejections)
}

/// The cheaper first half of [`verify_loop`] on the device's own map: BoW matching and the
/// Sim(3) RANSAC (stages 1 and 2; most of its time is the window keyframes' BoW vectors:
/// p50 6.5-8 ms, max 35 ms per hint in `mobile run --edge spawn` on warehouse-loop, -figure8,
/// -drive, 2026-12-25).
/// Returns the candidates that pass, in order, with their counts, and every rejection. A loop
/// hint whose candidates all fail here would be rejected by the full verification too, so the
/// device need not upload the map for it.
/// `vectors` keeps the keyframes' direct indexes from one hint to the next.
pub fn screen_loop(
    map: &Map,
    query: KeyframeId,
    candidates: &[KeyframeId],
    vocabulary: &Vocabulary,
    settings: &VerificationSettings,
    vectors: &mut FeatureVectors,
) -> Screening {
    let mut screening = Screening::default();
    for &candidate in candidates {
        match coarse(
            map, query, map, candidate, true, vocabulary, settings, vectors,
        ) {
            Ok(c) => screening.passed.push((candidate, c.counts)),
            Err(rejection) => screening.rejected.push((candidate, rejection)),
        }
    }
    screening
}

/// What [`screen_loop`] made of a hint's candidates.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Screening {
    /// Candidates that passed stages 1 and 2, in the hint's order, with their counts.
    pub passed: Vec<(KeyframeId, StageCounts)>,
    pub rejected: Vec<(KeyframeId, Rejection)>,
}

fn pose_is_finite(kf: &Keyframe) -> bool {
    let pose = &kf.camera_from_world;
    pose.translation.vector.iter().all(|v| v.is_finite())
        && pose.rotation.coords.iter().all(|v| v.is_finite())
}

#[allow(clippy::too_many_arguments)]
fn verify(
    query_map: &Map,
    query: KeyframeId,
    candidate_map: &Map,
    candidate: KeyframeId,
    same_map: bool,
    vocabulary: &Vocabulary,
    settings: &VerificationSettings,
) -> Result<VerifiedLoop, Rejection> {
    let coarse = coarse(
        query_map,
        query,
        candidate_map,
        candidate,
        same_map,
        vocabulary,
        settings,
        &mut FeatureVectors::default(),
    )?;
    fine(coarse, settings)
}

/// What stages 1 and 2 (BoW matching, Sim(3) RANSAC) leave for the rest.
struct Coarse<'a> {
    query: KeyframeId,
    query_map: &'a Map,
    query_kf: &'a Keyframe,
    candidate_map: &'a Map,
    reference_id: KeyframeId,
    reference: &'a Keyframe,
    excluded: BTreeSet<KeyframeId>,
    own_points: BTreeSet<MapPointId>,
    query_from_reference: Sim3,
    counts: StageCounts,
}

#[allow(clippy::too_many_arguments)]
fn coarse<'a>(
    query_map: &'a Map,
    query: KeyframeId,
    candidate_map: &'a Map,
    candidate: KeyframeId,
    same_map: bool,
    vocabulary: &Vocabulary,
    settings: &VerificationSettings,
    vectors: &mut FeatureVectors,
) -> Result<Coarse<'a>, Rejection> {
    let query_kf = query_map
        .keyframe(query)
        .ok_or(Rejection::UnknownKeyframe(query))?;
    let candidate_kf = candidate_map
        .keyframe(candidate)
        .ok_or(Rejection::UnknownKeyframe(candidate))?;
    if same_map && query == candidate {
        return Err(Rejection::CandidateIsQuery(query));
    }
    if !pose_is_finite(query_kf) || !pose_is_finite(candidate_kf) {
        return Err(Rejection::NonFinite("a keyframe pose"));
    }
    // Inside one map the query's own neighbourhood is no loop: its keyframes and the points the
    // query already sees are left out.
    let excluded: BTreeSet<KeyframeId> = if same_map {
        query_map
            .covisible_keyframes(query, usize::MAX)
            .into_iter()
            .chain(std::iter::once(query))
            .collect()
    } else {
        BTreeSet::new()
    };
    if excluded.contains(&candidate) {
        return Err(Rejection::CandidateIsCovisible(candidate));
    }
    let own_points: BTreeSet<MapPointId> = if same_map {
        query_kf.points().iter().flatten().copied().collect()
    } else {
        BTreeSet::new()
    };
    let mut counts = StageCounts::default();

    // 1. BoW matches with the candidate and its best covisible keyframes.
    let window: Vec<KeyframeId> = std::iter::once(candidate)
        .chain(candidate_map.covisible_keyframes(candidate, settings.window))
        .filter(|k| !excluded.contains(k))
        .collect();
    let query_vector = vectors.of(vocabulary, query_kf).clone();
    let n_query = query_kf.features.len();
    // Per query feature: (loop point, window keyframe, its feature index).
    let mut bow: Vec<Option<(MapPointId, KeyframeId, usize)>> = vec![None; n_query];
    let mut used = BTreeSet::new();
    let mut per_keyframe: Vec<(KeyframeId, usize)> = Vec::new();
    for &k in &window {
        let Some(kf) = candidate_map.keyframe(k) else {
            continue;
        };
        let vector = vectors.of(vocabulary, kf);
        let mut n = 0;
        for (qi, ti) in search_by_bow(query_kf, &query_vector, kf, vector, settings.bow_ratio) {
            let Some(point) = kf.point(ti) else { continue };
            if bow[qi].is_some() || own_points.contains(&point) || !used.insert(point) {
                continue;
            }
            bow[qi] = Some((point, k, ti));
            n += 1;
        }
        per_keyframe.push((k, n));
    }
    counts.bow_matches = bow.iter().flatten().count();
    if counts.bow_matches < settings.min_bow_matches {
        return Err(Rejection::TooFewBowMatches {
            found: counts.bow_matches,
            required: settings.min_bow_matches,
        });
    }
    // The Sim(3) is estimated against the window keyframe with the most matches (ORB-SLAM3's
    // `pMostBoWMatchesKF`).
    let reference_id = per_keyframe
        .iter()
        .max_by_key(|&&(k, n)| (n, std::cmp::Reverse(k)))
        .map_or(candidate, |&(k, _)| k);
    let reference = candidate_map
        .keyframe(reference_id)
        .ok_or(Rejection::UnknownKeyframe(reference_id))?;
    if !pose_is_finite(reference) {
        return Err(Rejection::NonFinite("a keyframe pose"));
    }

    // 2. Sim(3) RANSAC on the 3-D–3-D matches.
    let query_camera = &query_kf.features.camera;
    let reference_camera = &reference.features.camera;
    let mut sim3_matches = Vec::new();
    for (qi, entry) in bow.iter().enumerate() {
        let Some((point, k, ti)) = *entry else {
            continue;
        };
        let (Some(own), Some(loop_point), Some(kf)) = (
            query_kf.point(qi).and_then(|p| query_map.point(p)),
            candidate_map.point(point),
            candidate_map.keyframe(k),
        ) else {
            continue;
        };
        let point_a = query_kf.camera_from_world * own.position;
        let point_b = reference.camera_from_world * loop_point.position;
        let Some(pixel_b) = multiview::project_ideal(reference_camera, &point_b) else {
            continue;
        };
        let Some(&pixel_a) = query_kf.features.features.undistorted.get(qi) else {
            continue;
        };
        sim3_matches.push(Sim3Match {
            point_a,
            point_b,
            pixel_a,
            pixel_b,
            sigma2_a: feature_sigma2(&query_kf.features, qi),
            sigma2_b: feature_sigma2(&kf.features, ti),
        });
    }
    let ransac = Sim3Settings {
        confidence: settings.ransac_confidence,
        min_inliers: settings.min_ransac_inliers,
        max_iterations: settings.ransac_iterations,
        fix_scale: settings.fix_scale,
        seed: query.0 ^ (candidate.0 << 20),
        ..Sim3Settings::default()
    };
    let solved = solve_sim3_ransac(query_camera, reference_camera, &sim3_matches, &ransac)
        .map_err(Rejection::Sim3)?;
    counts.ransac_inliers = solved.n_inliers;
    let query_from_reference = solved.camera_a_from_camera_b;
    check_similarity(&query_from_reference)?;
    Ok(Coarse {
        query,
        query_map,
        query_kf,
        candidate_map,
        reference_id,
        reference,
        excluded,
        own_points,
        query_from_reference,
        counts,
    })
}

/// Stages 3 to 5: guided projection, Sim(3) refinement, projection again.
fn fine(coarse: Coarse<'_>, settings: &VerificationSettings) -> Result<VerifiedLoop, Rejection> {
    let Coarse {
        query,
        query_map,
        query_kf,
        candidate_map,
        reference_id,
        reference,
        excluded,
        own_points,
        mut query_from_reference,
        mut counts,
    } = coarse;
    let n_query = query_kf.features.len();
    let query_camera = &query_kf.features.camera;
    let reference_camera = &reference.features.camera;

    // 3. Guided projection of the window's points through the Sim(3).
    let projection_window: Vec<KeyframeId> = std::iter::once(reference_id)
        .chain(candidate_map.covisible_keyframes(reference_id, settings.window))
        .filter(|k| !excluded.contains(k))
        .collect();
    let loop_points: Vec<&map::MapPoint> = points_of(candidate_map, &projection_window)
        .into_iter()
        .filter(|p| !own_points.contains(&p.id))
        .collect();
    let reference_from_world = Sim3::from_isometry(&reference.camera_from_world);
    let mut matched: Vec<Option<MapPointId>> = vec![None; n_query];
    counts.projection_matches = search_by_projection(
        query_kf,
        &(query_from_reference * reference_from_world),
        &loop_points,
        &mut matched,
        settings.projection_radius,
        settings.projection_max_distance,
    );
    if counts.projection_matches < settings.min_projection_matches {
        return Err(Rejection::TooFewProjectionMatches {
            found: counts.projection_matches,
            required: settings.min_projection_matches,
        });
    }

    // 4. Sim(3) refinement on those matches.
    let refine_matches: Vec<RefineMatch> = matched
        .iter()
        .enumerate()
        .filter_map(|(qi, m)| {
            let point = candidate_map.point((*m)?)?;
            let reverse = query_kf
                .point(qi)
                .and_then(|p| query_map.point(p))
                .zip(point.observations().get(&reference_id))
                .and_then(|(own, &fi)| {
                    let pixel = *reference.features.features.undistorted.get(fi)?;
                    Some((
                        query_kf.camera_from_world * own.position,
                        pixel,
                        feature_sigma2(&reference.features, fi),
                    ))
                });
            Some(RefineMatch {
                point_in_candidate: reference.camera_from_world * point.position,
                query_pixel: *query_kf.features.features.undistorted.get(qi)?,
                query_sigma2: feature_sigma2(&query_kf.features, qi),
                reverse,
            })
        })
        .collect();
    let refined = refine_sim3(
        query_camera,
        reference_camera,
        &refine_matches,
        &query_from_reference,
        settings.fix_scale || !settings.refine_scale,
    )
    .ok_or(Rejection::RefinementFailed)?;
    counts.refined_inliers = refined.n_inliers;
    if counts.refined_inliers < settings.min_refined_inliers {
        return Err(Rejection::TooFewRefinedInliers {
            found: counts.refined_inliers,
            required: settings.min_refined_inliers,
        });
    }
    query_from_reference = refined.query_from_candidate;
    check_similarity(&query_from_reference)?;

    // 5. Projection again with the refined Sim(3), tighter.
    let corrected = query_from_reference * reference_from_world;
    let mut final_matches: Vec<Option<MapPointId>> = vec![None; n_query];
    counts.reprojected_matches = search_by_projection(
        query_kf,
        &corrected,
        &loop_points,
        &mut final_matches,
        settings.reprojection_radius,
        settings.reprojection_max_distance,
    );
    if counts.reprojected_matches < settings.min_reprojected_matches {
        return Err(Rejection::TooFewReprojectedMatches {
            found: counts.reprojected_matches,
            required: settings.min_reprojected_matches,
        });
    }
    Ok(VerifiedLoop {
        query,
        candidate: reference_id,
        query_from_candidate: query_from_reference,
        corrected_query_from_world: corrected,
        matches: final_matches
            .iter()
            .enumerate()
            .filter_map(|(qi, m)| m.map(|p| (qi, p)))
            .collect(),
        window: projection_window,
        counts,
    })
}

/// Monocular scale drift over one loop is a few tens of percent at worst; a similarity scaling
/// by more than this factor (or a non-finite one) is a wrong match, not a loop.
pub const MAX_SCALE_RATIO: f64 = 10.0;

fn check_similarity(s: &Sim3) -> Result<(), Rejection> {
    let finite = s.translation.iter().all(|v| v.is_finite())
        && s.rotation.coords.iter().all(|v| v.is_finite())
        && s.scale.is_finite();
    if !finite {
        return Err(Rejection::NonFinite("the similarity"));
    }
    if !(s.scale > 1.0 / MAX_SCALE_RATIO && s.scale < MAX_SCALE_RATIO) {
        return Err(Rejection::ImplausibleScale(s.scale));
    }
    Ok(())
}
