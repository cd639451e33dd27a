//! Map bookkeeping: observations stay two-way, covisibility symmetric, the spanning tree intact,
//! under random sequences of operations.

use std::sync::Arc;

use features::{Features, KeyPoint};
use geometry::PinholeCamera;
use map::{Keyframe, KeyframeFeatures, KeyframeId, Map, MapError, MapPointId};
use nalgebra::{Isometry3, Point2, Point3, Translation3, UnitQuaternion};
use proptest::prelude::*;

fn features(n: usize, seed: u8) -> Arc<KeyframeFeatures> {
    let camera = PinholeCamera::ideal(640, 480, 500.0, 500.0, 320.0, 240.0).unwrap();
    let keypoints: Vec<KeyPoint> = (0..n)
        .map(|i| KeyPoint {
            x: (i * 7 % 640) as f32,
            y: (i * 13 % 480) as f32,
            size: 31.0,
            angle: 0.0,
            octave: (i % 3) as u8,
            response: 1.0,
        })
        .collect();
    let undistorted = keypoints
        .iter()
        .map(|k| Point2::new(f64::from(k.x), f64::from(k.y)))
        .collect();
    let descriptors = (0..n)
        .map(|i| {
            let mut d = [0u8; 32];
            d[i % 32] = seed ^ (i as u8);
            d
        })
        .collect();
    let features = Features {
        keypoints,
        undistorted,
        descriptors,
        scale_factor: 1.2,
        n_levels: 8,
        width: 640,
        height: 480,
    };
    Arc::new(KeyframeFeatures::new(camera, features))
}

fn keyframe(id: u64, n: usize) -> Keyframe {
    let pose = Isometry3::from_parts(
        Translation3::new(id as f64 * 0.1, 0.0, 0.0),
        UnitQuaternion::identity(),
    );
    Keyframe::new(
        KeyframeId(id),
        id as usize,
        id as f64,
        pose,
        features(n, id as u8),
    )
}

/// Three keyframes sharing points: 0–1 share 20, 1–2 share 20, 0–2 share 10.
fn small_map() -> (Map, Vec<MapPointId>) {
    let mut map = Map::new();
    for id in 0..3 {
        map.insert_keyframe(keyframe(id, 40)).unwrap();
    }
    let mut points = Vec::new();
    for i in 0..20 {
        let mut obs = vec![(KeyframeId(0), i), (KeyframeId(1), i)];
        if i < 10 {
            obs.push((KeyframeId(2), i));
        }
        points.push(
            map.create_point(Point3::new(i as f64, 0.0, 5.0), &obs)
                .unwrap(),
        );
    }
    for i in 20..30 {
        let obs = [(KeyframeId(1), i), (KeyframeId(2), i)];
        points.push(
            map.create_point(Point3::new(i as f64, 1.0, 5.0), &obs)
                .unwrap(),
        );
    }
    for id in 0..3 {
        map.update_connections(KeyframeId(id)).unwrap();
    }
    map.check_invariants().unwrap();
    (map, points)
}

#[test]
fn covisibility_and_spanning_tree() {
    let (map, _) = small_map();
    let kf1 = map.keyframe(KeyframeId(1)).unwrap();
    assert_eq!(kf1.covisibility_weight(KeyframeId(0)), 20);
    assert_eq!(kf1.covisibility_weight(KeyframeId(2)), 20);
    assert_eq!(
        map.keyframe(KeyframeId(0))
            .unwrap()
            .covisibility_weight(KeyframeId(2)),
        10
    );
    assert_eq!(
        map.keyframe(KeyframeId(0)).unwrap().parent(),
        None,
        "origin has no parent"
    );
    assert_eq!(kf1.parent(), Some(KeyframeId(0)));
    // Weight 10 < 15: only the strongest link counts as a neighbour for keyframe 0... which is 1.
    assert_eq!(
        map.covisible_keyframes(KeyframeId(0), 10),
        vec![KeyframeId(1)]
    );
}

#[test]
fn erasing_a_keyframe_repairs_the_tree_and_drops_weak_points() {
    let (mut map, points) = small_map();
    assert_eq!(
        map.erase_keyframe(KeyframeId(0)),
        Err(MapError::OriginKeyframe(KeyframeId(0)))
    );
    map.erase_keyframe(KeyframeId(1)).unwrap();
    map.check_invariants().unwrap();
    // Points 0..10 were seen by 0,1,2: they survive with two views; 10..20 (0,1) and 20..30 (1,2)
    // are left with one view and go.
    assert_eq!(map.n_points(), 10);
    assert!(map.point(points[5]).is_some() && map.point(points[15]).is_none());
    assert_eq!(
        map.keyframe(KeyframeId(2)).unwrap().parent(),
        Some(KeyframeId(0))
    );
}

#[test]
fn fusion_moves_observations_and_is_resolvable() {
    let (mut map, points) = small_map();
    // Point 25 (kf 1, 2) fused into point 15 (kf 0, 1): kf 1 sees both, so its 25-observation goes;
    // kf 2's moves over.
    map.replace_point(points[25], points[15]).unwrap();
    map.check_invariants().unwrap();
    let survivor = map.point(points[15]).unwrap();
    assert_eq!(survivor.n_observations(), 3);
    assert_eq!(map.resolve(points[25]), Some(points[15]));
    let snapshot = map.snapshot();
    assert_eq!(snapshot.resolve(points[25]), Some(points[15]));
    map.erase_point(points[15]).unwrap();
    assert_eq!(map.resolve(points[25]), None);
}

#[test]
fn conflicting_observations_are_refused_and_change_nothing() {
    let (mut map, points) = small_map();
    let before = map.n_points();
    let err = map
        .add_observation(points[0], KeyframeId(2), 35)
        .unwrap_err();
    assert!(matches!(err, MapError::ObservationConflict { .. }), "{err}");
    let err = map.create_point(Point3::origin(), &[(KeyframeId(0), 0), (KeyframeId(2), 39)]);
    assert!(matches!(err, Err(MapError::ObservationConflict { .. })));
    let err = map.create_point(
        Point3::origin(),
        &[(KeyframeId(0), 99), (KeyframeId(2), 39)],
    );
    assert!(matches!(err, Err(MapError::FeatureOutOfRange { .. })));
    assert_eq!(map.n_points(), before);
    map.check_invariants().unwrap();
}

#[test]
fn inserted_keyframe_associations_become_observations() {
    let (mut map, points) = small_map();
    let kf = keyframe(3, 40);
    let fused_away = points[29];
    map.erase_point(fused_away).unwrap();
    let mut associations = vec![None; 40];
    associations[0] = Some(points[0]);
    associations[1] = Some(fused_away); // gone: dropped
    associations[2] = Some(points[0]); // duplicate: dropped
    let kf = keyframe_with(kf, associations);
    let dropped = map.insert_keyframe(kf).unwrap();
    assert_eq!(dropped, 2);
    assert_eq!(map.point(points[0]).unwrap().n_observations(), 4);
    map.check_invariants().unwrap();
}

fn keyframe_with(kf: Keyframe, associations: Vec<Option<MapPointId>>) -> Keyframe {
    let mut kf = kf;
    kf.set_associations(associations);
    kf
}

#[test]
fn snapshot_is_unaffected_by_later_changes() {
    let (mut map, points) = small_map();
    let snapshot = map.snapshot();
    map.erase_point(points[0]).unwrap();
    map.set_point_position(points[1], Point3::new(9.0, 9.0, 9.0))
        .unwrap();
    assert!(snapshot.point(points[0]).is_some());
    assert_eq!(
        snapshot.point(points[1]).unwrap().position,
        Point3::new(1.0, 0.0, 5.0)
    );
    assert!(map.epoch() > 0 && snapshot.epoch() == map.epoch());
}

#[test]
fn distance_range_follows_the_reference_octave() {
    let (map, points) = small_map();
    // Point 1 is feature 1 of keyframe 0 (octave 1), at distance sqrt(1 + 25) from its centre.
    let p = map.point(points[1]).unwrap();
    let distance = (1.0f64 + 25.0).sqrt();
    // The scale factor is an f32 (1.2f32 = 1.2000000477).
    let scale = f64::from(1.2f32);
    assert!((p.max_distance - distance * scale).abs() < 1e-9);
    assert!((p.min_distance - distance * scale / scale.powi(7)).abs() < 1e-9);
    assert_eq!(p.predict_octave(distance, scale, 8), 1);
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]
    #[test]
    fn random_operations_keep_invariants(ops in proptest::collection::vec((0u8..5, 0usize..1000, 0usize..1000), 1..120)) {
        let (mut map, _) = small_map();
        let mut next_kf = 3;
        for (op, a, b) in ops {
            let kfs: Vec<KeyframeId> = map.keyframe_ids().collect();
            let pts: Vec<MapPointId> = map.points().map(|p| p.id).collect();
            let kf_a = kfs[a % kfs.len()];
            let kf_b = kfs[b % kfs.len()];
            match op {
                0 => {
                    map.insert_keyframe(keyframe(next_kf, 40)).unwrap();
                    next_kf += 1;
                }
                1 => {
                    let _ = map.create_point(Point3::new(1.0, 2.0, 3.0), &[(kf_a, a % 40), (kf_b, b % 40)]);
                }
                2 if !pts.is_empty() => {
                    let _ = map.replace_point(pts[a % pts.len()], pts[b % pts.len()]);
                }
                3 if !pts.is_empty() => {
                    let _ = map.erase_observation(pts[a % pts.len()], kf_b);
                }
                4 => {
                    let _ = map.erase_keyframe(kf_a);
                }
                _ => {}
            }
            let chosen = map.keyframe_ids().nth(a % map.n_keyframes());
            if let Some(kf) = chosen {
                map.update_connections(kf).unwrap();
            }
            prop_assert!(map.check_invariants().is_ok(), "{:?}", map.check_invariants());
        }
    }
}

#[test]
fn erased_keyframe_pose_follows_its_parent() {
    let (mut map, _) = small_map();
    let before = map.keyframe(KeyframeId(2)).unwrap().camera_from_world;
    // Keyframe 2's parent is 1 (strongest older neighbour); erase 2 and move 1: 2 moves with it.
    assert_eq!(
        map.keyframe(KeyframeId(2)).unwrap().parent(),
        Some(KeyframeId(1))
    );
    map.erase_keyframe(KeyframeId(2)).unwrap();
    assert_eq!(map.keyframe_pose(KeyframeId(2)), Some(before));
    let shift = Isometry3::translation(0.0, 1.0, 0.0);
    let kf1 = map.keyframe(KeyframeId(1)).unwrap().camera_from_world;
    map.set_keyframe_pose(KeyframeId(1), kf1 * shift).unwrap();
    let after = map.keyframe_pose(KeyframeId(2)).unwrap();
    let expected = before * kf1.inverse() * kf1 * shift;
    assert!((after.translation.vector - expected.translation.vector).norm() < 1e-12);
    assert_eq!(map.keyframe_pose(KeyframeId(99)), None);
}

#[test]
fn a_correction_moves_unnamed_keyframes_with_their_parent_and_points_with_their_reference() {
    use map::MapCorrection;
    let (mut map, points) = small_map();
    // The edge had keyframes 0 and 1 and point 0; keyframe 2 and the other points are newer.
    let shift = Isometry3::from_parts(Translation3::new(0.0, 0.5, 0.0), UnitQuaternion::identity());
    let mut correction = MapCorrection::default();
    for id in [0, 1] {
        let pose = map.keyframe(KeyframeId(id)).unwrap().camera_from_world;
        correction.keyframes.insert(KeyframeId(id), pose * shift);
    }
    correction
        .points
        .insert(points[0], Point3::new(7.0, 7.0, 7.0));
    // Points 1 and 2 are duplicates the edge fused.
    correction.fused.push((points[2], points[1]));
    correction
        .keyframes
        .insert(KeyframeId(99), Isometry3::identity());
    let parent = map.keyframe(KeyframeId(2)).unwrap().parent().unwrap();
    let kf2_from_parent = map.keyframe(KeyframeId(2)).unwrap().camera_from_world
        * map.keyframe(parent).unwrap().camera_from_world.inverse();
    let p5 = map.point(points[5]).unwrap();
    let reference = p5.reference_keyframe;
    let p5_in_reference = map.keyframe(reference).unwrap().camera_from_world * p5.position;

    let applied = map.apply_correction(&correction).unwrap();
    map.check_invariants().unwrap();
    assert_eq!(applied.keyframes_set, 2);
    assert_eq!(applied.keyframes_moved, 1);
    assert_eq!(applied.skipped, 1, "keyframe 99 is not in the map");
    assert_eq!(applied.points_set, 1);
    assert_eq!(applied.points_fused, 1);
    assert_eq!(
        map.point(points[0]).unwrap().position,
        Point3::new(7.0, 7.0, 7.0)
    );
    assert!(map.point(points[2]).is_none());
    assert_eq!(map.resolve(points[2]), Some(points[1]));
    // Keyframe 2 kept its pose relative to its parent; point 5 its place in its reference.
    let kf2 = map.keyframe(KeyframeId(2)).unwrap().camera_from_world;
    let now_from_parent = kf2 * map.keyframe(parent).unwrap().camera_from_world.inverse();
    assert!(
        (now_from_parent.translation.vector - kf2_from_parent.translation.vector).norm() < 1e-12
    );
    let p5 = map.point(points[5]).unwrap();
    let now_in_reference = map.keyframe(reference).unwrap().camera_from_world * p5.position;
    assert!((now_in_reference - p5_in_reference).norm() < 1e-12);
    // …and it moved: the correction shifted the world by 0.5 m.
    assert!((kf2.translation.vector.y - 0.5).abs() < 1e-9);
}
