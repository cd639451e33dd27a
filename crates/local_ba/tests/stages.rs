//! The stages and the message handling on small hand-built maps whose answers are known.

use std::sync::Arc;

use features::{Features, KeyPoint};
use geometry::PinholeCamera;
use local_ba::{
    LocalMapper, LocalMappingError, LocalMappingSettings, RecentPoint, cull_keyframes,
    cull_recent_points,
};
use map::{Keyframe, KeyframeFeatures, KeyframeId, Map, MapPointId, MappingInput};
use nalgebra::{Isometry3, Point2, Point3, Translation3, UnitQuaternion};

const POINTS: usize = 50;

fn camera() -> PinholeCamera {
    PinholeCamera::ideal(640, 480, 500.0, 500.0, 319.5, 239.5).unwrap()
}

/// A keyframe at x = `id`·0.1 m looking down +z whose feature `i` sees world point `i` of
/// [`world_point`], detected at `octave`.
fn keyframe(id: u64, octave: u8) -> Keyframe {
    let camera_from_world = Isometry3::from_parts(
        Translation3::new(-(id as f64) * 0.1, 0.0, 0.0),
        UnitQuaternion::identity(),
    );
    let keypoints: Vec<KeyPoint> = (0..POINTS)
        .map(|i| {
            let p = camera_from_world * world_point(i);
            KeyPoint {
                x: (500.0 * p.x / p.z + 319.5) as f32,
                y: (500.0 * p.y / p.z + 239.5) as f32,
                size: 31.0,
                angle: 0.0,
                octave,
                response: 1.0,
            }
        })
        .collect();
    let undistorted = keypoints
        .iter()
        .map(|k| Point2::new(f64::from(k.x), f64::from(k.y)))
        .collect();
    let descriptors = (0..POINTS)
        .map(|i| {
            let mut d = [0u8; 32];
            d[i % 32] = i as u8;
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
    Keyframe::new(
        KeyframeId(id),
        id as usize,
        id as f64,
        camera_from_world,
        Arc::new(KeyframeFeatures::new(camera(), features)),
    )
}

fn world_point(i: usize) -> Point3<f64> {
    Point3::new(
        (i % 10) as f64 * 0.4 - 1.8,
        (i / 10) as f64 * 0.4 - 0.8,
        6.0,
    )
}

/// `octaves.len()` keyframes that all see the same points.
fn shared_map(octaves: &[u8]) -> Map {
    let mut map = Map::new();
    for (id, &octave) in octaves.iter().enumerate() {
        map.insert_keyframe(keyframe(id as u64, octave)).unwrap();
    }
    let ids: Vec<KeyframeId> = map.keyframe_ids().collect();
    for i in 0..POINTS {
        let observations: Vec<(KeyframeId, usize)> = ids.iter().map(|&k| (k, i)).collect();
        map.create_point(world_point(i), &observations).unwrap();
    }
    for k in ids {
        map.update_connections(k).unwrap();
    }
    map
}

#[test]
fn redundant_keyframes_are_culled_in_order_but_never_the_origin() {
    let mut map = shared_map(&[0, 0, 0, 0, 0]);
    let culled = cull_keyframes(&mut map, KeyframeId(4), &LocalMappingSettings::default()).unwrap();
    // KF1: every point seen by 4 others → redundant. KF2: by KF0, KF3, KF4 → redundant. KF3:
    // its points now have 3 observations, not more than 3 → kept. KF0 is the origin.
    assert_eq!(culled, vec![KeyframeId(1), KeyframeId(2)]);
    assert!(map.keyframe(KeyframeId(0)).is_some());
    map.check_invariants().unwrap();
}

#[test]
fn observers_at_coarser_scales_do_not_make_a_keyframe_redundant() {
    // KF1 sees the points at octave 0, the others two levels coarser: they cannot stand in
    // for it. The others see each other at the same scale, so KF2 and KF3 can go.
    let mut map = shared_map(&[2, 0, 2, 2, 2, 2]);
    let culled = cull_keyframes(&mut map, KeyframeId(5), &LocalMappingSettings::default()).unwrap();
    assert!(!culled.contains(&KeyframeId(1)), "{culled:?}");
    assert!(culled.contains(&KeyframeId(2)), "{culled:?}");
    assert!(map.keyframe(KeyframeId(0)).is_some());
}

#[test]
fn culling_is_off_above_full_redundancy() {
    let mut map = shared_map(&[0, 0, 0, 0, 0]);
    let settings = LocalMappingSettings {
        keyframe_redundancy: 1.0,
        ..LocalMappingSettings::default()
    };
    assert!(
        cull_keyframes(&mut map, KeyframeId(4), &settings)
            .unwrap()
            .is_empty()
    );
}

#[test]
fn recent_points_are_culled_by_found_ratio_and_observations() {
    let mut map = Map::new();
    for id in 0..3 {
        map.insert_keyframe(keyframe(id, 0)).unwrap();
    }
    let (k0, k1, k2) = (KeyframeId(0), KeyframeId(1), KeyframeId(2));
    let rarely_found = map
        .create_point(world_point(0), &[(k0, 0), (k1, 0)])
        .unwrap();
    let two_views = map
        .create_point(world_point(1), &[(k0, 1), (k1, 1)])
        .unwrap();
    let three_views = map
        .create_point(world_point(2), &[(k0, 2), (k1, 2), (k2, 2)])
        .unwrap();
    // Tracking predicted it in 10 frames and found it in none: 1/11 < 0.25.
    map.add_point_statistics(rarely_found, 10, 0);
    let settings = LocalMappingSettings::default();
    let mut recent: Vec<RecentPoint> = [rarely_found, two_views, three_views]
        .into_iter()
        .map(|point| RecentPoint {
            point,
            created_at: 1,
        })
        .collect();
    let ids = |r: &[RecentPoint]| -> Vec<MapPointId> { r.iter().map(|r| r.point).collect() };

    // One keyframe later only the found ratio applies.
    assert_eq!(
        cull_recent_points(&mut map, &mut recent, 2, &settings).unwrap(),
        1
    );
    assert!(map.point(rarely_found).is_none());
    assert_eq!(ids(&recent), vec![two_views, three_views]);
    // Two keyframes later a point must be seen by three keyframes.
    assert_eq!(
        cull_recent_points(&mut map, &mut recent, 3, &settings).unwrap(),
        1
    );
    assert!(map.point(two_views).is_none());
    assert_eq!(ids(&recent), vec![three_views]);
    // Three keyframes later a surviving point leaves probation.
    assert_eq!(
        cull_recent_points(&mut map, &mut recent, 4, &settings).unwrap(),
        0
    );
    assert!(recent.is_empty());
    assert!(map.point(three_views).is_some());
    map.check_invariants().unwrap();
}

#[test]
fn messages_follow_the_map_lifecycle() {
    let mut mapper = LocalMapper::new(LocalMappingSettings::default());
    // A keyframe before any map is refused.
    let early = MappingInput::Keyframe {
        keyframe: Box::new(keyframe(7, 0)),
        statistics: Vec::new(),
    };
    assert!(matches!(
        mapper.process(early),
        Err(LocalMappingError::NotInitialised(KeyframeId(7)))
    ));
    // An initial map is taken over and published as it is.
    let snapshot = mapper
        .process(MappingInput::Initial(Box::new(shared_map(&[0, 0]))))
        .unwrap()
        .unwrap();
    assert_eq!(snapshot.n_keyframes(), 2);
    assert_eq!(snapshot.n_points(), POINTS);
    assert_eq!(mapper.map().n_points(), POINTS);
    // A keyframe id sent twice is a map error, and the map stays as it was.
    let duplicate = MappingInput::Keyframe {
        keyframe: Box::new(keyframe(1, 0)),
        statistics: Vec::new(),
    };
    assert!(matches!(
        mapper.process(duplicate),
        Err(LocalMappingError::Map(map::MapError::DuplicateKeyframe(_)))
    ));
    mapper.map().check_invariants().unwrap();
    // A reset publishes nothing and hands the old map to whoever uploads it.
    assert!(mapper.process(MappingInput::Reset).unwrap().is_none());
    assert_eq!(mapper.map().n_keyframes(), 0);
    let retired = mapper.take_retired_map().unwrap();
    assert_eq!(retired.n_points(), POINTS);
    assert!(mapper.take_retired_map().is_none());
}

#[test]
fn a_new_keyframe_gets_associations_statistics_and_connections() {
    let mut mapper = LocalMapper::new(LocalMappingSettings::default());
    mapper
        .process(MappingInput::Initial(Box::new(shared_map(&[0, 0]))))
        .unwrap();
    let point_ids: Vec<MapPointId> = {
        let kf = mapper.map().keyframe(KeyframeId(0)).unwrap();
        kf.points().iter().map(|p| p.unwrap()).collect()
    };
    let mut kf = keyframe(2, 0);
    kf.set_associations(point_ids.iter().map(|&p| Some(p)).collect());
    let statistics = vec![map::PointStatistics {
        point: point_ids[0],
        visible: 3,
        found: 2,
    }];
    mapper
        .process(MappingInput::Keyframe {
            keyframe: Box::new(kf),
            statistics,
        })
        .unwrap()
        .unwrap();
    let map = mapper.map();
    map.check_invariants().unwrap();
    let report = mapper.last_step();
    assert_eq!(report.keyframe, Some(KeyframeId(2)));
    assert_eq!(report.associations_dropped, 0);
    let new = map.keyframe(KeyframeId(2)).unwrap();
    assert_eq!(new.tracked_points(), POINTS);
    assert_eq!(new.covisibility_weight(KeyframeId(0)), POINTS as u32);
    let p = map.point(point_ids[0]).unwrap();
    assert_eq!((p.visible, p.found), (1 + 3, 1 + 2));
    assert_eq!(p.n_observations(), 3);
    // Three keyframes: local BA ran, with the origin held fixed.
    let ba = report.ba.as_ref().unwrap();
    assert!(ba.fixed_keyframes.contains(&KeyframeId(0)));
    assert!(ba.local_keyframes.contains(&KeyframeId(2)));
}

#[test]
fn bad_settings_are_named() {
    let cases = [
        LocalMappingSettings {
            fusion_radius_px: 0.0,
            ..LocalMappingSettings::default()
        },
        LocalMappingSettings {
            ba_threads: 0,
            ..LocalMappingSettings::default()
        },
        LocalMappingSettings {
            max_parallax_cosine: 2.0,
            ..LocalMappingSettings::default()
        },
    ];
    let fields = ["fusion_radius_px", "ba_threads", "max_parallax_cosine"];
    for (settings, field) in cases.into_iter().zip(fields) {
        match LocalMapper::with_checked_settings(settings) {
            Err(LocalMappingError::BadSetting { field: f, .. }) => assert_eq!(f, field),
            other => panic!("{field}: expected a bad-setting error, got {other:?}"),
        }
    }
    assert!(LocalMapper::with_checked_settings(LocalMappingSettings::default()).is_ok());
}

#[test]
fn the_mapper_can_move_to_its_own_thread() {
    fn assert_send<T: Send + 'static>() {}
    assert_send::<LocalMapper>();
    let vocabulary = features::bow::Vocabulary::load(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../fixtures/vocabulary/edgeslam2-k10-l5.voc"
    ))
    .unwrap();
    let mapper =
        LocalMapper::with_vocabulary(LocalMappingSettings::default(), Arc::new(vocabulary));
    // Logging the mapper prints the vocabulary's shape, not its 10^5 nodes.
    assert!(format!("{mapper:?}").len() < 2000);
}
