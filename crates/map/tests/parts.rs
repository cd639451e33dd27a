//! `Map::to_parts` / `Map::from_parts`: a map taken apart and rebuilt with its keyframe
//! features re-attached by id is the same map; inconsistent parts are refused.

use std::collections::BTreeMap;
use std::sync::Arc;

use features::{Features, KeyPoint};
use geometry::PinholeCamera;
use map::{Keyframe, KeyframeFeatures, KeyframeId, Map, MapError, MapPointId, MapSnapshot};
use nalgebra::{Isometry3, Point2, Point3, Translation3, UnitQuaternion};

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

/// Four keyframes sharing points, one fusion and one erased keyframe, so that every part of
/// the map (covisibility, tree, replacements, culled chain) is populated.
fn busy_map() -> (
    Map,
    BTreeMap<KeyframeId, Arc<KeyframeFeatures>>,
    Vec<MapPointId>,
) {
    let mut map = Map::new();
    let mut store = BTreeMap::new();
    for id in 0..4u64 {
        let f = features(40, id as u8);
        store.insert(KeyframeId(id), Arc::clone(&f));
        let pose = Isometry3::from_parts(
            Translation3::new(id as f64 * 0.1, 0.0, 0.0),
            UnitQuaternion::identity(),
        );
        map.insert_keyframe(Keyframe::new(
            KeyframeId(id),
            id as usize,
            id as f64,
            pose,
            f,
        ))
        .unwrap();
    }
    let mut points = Vec::new();
    for i in 0..30 {
        let obs: Vec<(KeyframeId, usize)> = (0..4u64)
            .filter(|k| !(i + *k as usize).is_multiple_of(4) || i < 10)
            .map(|k| (KeyframeId(k), i))
            .collect();
        points.push(
            map.create_point(Point3::new(i as f64, 0.5, 5.0), &obs)
                .unwrap(),
        );
    }
    for id in 0..4 {
        map.update_connections(KeyframeId(id)).unwrap();
    }
    map.add_point_statistics(points[3], 7, 5);
    map.replace_point(points[20], points[12]).unwrap();
    map.erase_keyframe(KeyframeId(3)).unwrap();
    let _ = map.snapshot();
    map.check_invariants().unwrap();
    (map, store, points)
}

#[test]
fn rebuilt_map_equals_the_original() {
    let (map, store, points) = busy_map();
    let parts = map.to_parts();
    assert_eq!(parts.keyframes.len(), 3);
    assert_eq!(parts.culled.len(), 1);
    assert_eq!(parts.replaced.len(), 1);
    let rebuilt = Map::from_parts(parts.clone(), |id| store.get(&id).cloned()).unwrap();
    assert_eq!(rebuilt.to_parts(), parts);
    assert_eq!(rebuilt.epoch(), map.epoch());
    assert_eq!(rebuilt.origin(), map.origin());
    for kf in map.keyframes() {
        let other = rebuilt.keyframe(kf.id).unwrap();
        assert_eq!(other.points(), kf.points());
        assert_eq!(other.covisible(), kf.covisible());
        assert_eq!(other.parent(), kf.parent());
        assert_eq!(other.children(), kf.children());
        assert!(Arc::ptr_eq(&other.features, &kf.features));
    }
    for p in map.points() {
        let q = rebuilt.point(p.id).unwrap();
        assert_eq!(q.observations(), p.observations());
        assert_eq!((q.visible, q.found), (p.visible, p.found));
    }
    assert_eq!(rebuilt.resolve(points[20]), Some(points[12]));
    assert_eq!(
        rebuilt.keyframe_pose(KeyframeId(3)),
        map.keyframe_pose(KeyframeId(3))
    );
    // New points keep getting fresh ids after the round trip.
    let mut a = map.clone();
    let mut b = rebuilt;
    let obs = [(KeyframeId(0), 35), (KeyframeId(1), 35)];
    assert_eq!(
        a.create_point(Point3::new(0.0, 0.0, 4.0), &obs).unwrap(),
        b.create_point(Point3::new(0.0, 0.0, 4.0), &obs).unwrap()
    );
    let snapshot = MapSnapshot::from_map(b);
    assert_eq!(snapshot.epoch(), map.epoch());
}

#[test]
fn inconsistent_parts_are_refused() {
    let (map, store, _) = busy_map();
    let lookup = |id: KeyframeId| store.get(&id).cloned();
    // A keyframe whose features the reader does not have.
    let missing = Map::from_parts(map.to_parts(), |id| {
        (id != KeyframeId(1)).then(|| store[&id].clone())
    });
    assert_eq!(
        missing.unwrap_err(),
        MapError::UnknownKeyframe(KeyframeId(1))
    );
    // An observation beyond the keyframe's features.
    let mut parts = map.to_parts();
    parts.points[0].observations[0].1 = 40;
    assert!(matches!(
        Map::from_parts(parts, lookup),
        Err(MapError::FeatureOutOfRange { index: 40, .. })
    ));
    // Two points on one feature.
    let mut parts = map.to_parts();
    let taken = parts.points[1].observations[0];
    parts.points[0].observations[0] = taken;
    assert!(matches!(
        Map::from_parts(parts, lookup),
        Err(MapError::ObservationConflict { .. })
    ));
    // Covisibility that is not symmetric.
    let mut parts = map.to_parts();
    parts.keyframes[0].covisible[0].1 += 1;
    assert!(matches!(
        Map::from_parts(parts, lookup),
        Err(MapError::Invariant(_))
    ));
    // A point id the map could hand out again.
    let mut parts = map.to_parts();
    parts.next_point_id = 0;
    assert!(matches!(
        Map::from_parts(parts, lookup),
        Err(MapError::Invariant(_))
    ));
    // A parent that is not in the map.
    let mut parts = map.to_parts();
    parts.keyframes[1].parent = Some(KeyframeId(77));
    assert_eq!(
        Map::from_parts(parts, lookup).unwrap_err(),
        MapError::UnknownKeyframe(KeyframeId(77))
    );
}
