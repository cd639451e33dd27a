//! One conformance suite, run against every sync policy on the same sequence with an edge in
//! memory: every map element reaches the edge by the end of the run, and nothing goes up twice
//! without having changed in between.

use dataset::{Sequence, SpecOptions};
use features::GrayView;
use map_sync::event::{EventConfig, EventPolicy};
use map_sync::testing::MemoryEdge;
use map_sync::{MapReplica, POLICY_NAMES, SyncPolicy, SyncedSlam, policy_by_name};

/// 200 frames of a drive through the warehouse: long enough for stable submaps (Event 2) and
/// for the periodic map requests, short enough for CI.
const SPEC: &str = "synthetic:warehouse-drive?frames=200";

fn sequence() -> Sequence {
    synth::open_sequence(SPEC, &SpecOptions::default()).expect("synthetic sequence")
}

struct Outcome {
    run: slam::SlamRun,
    edge: MemoryEdge,
    events: map_sync::EventCounts,
    keyframes_made: Vec<u64>,
}

/// Runs the pipeline; `loop_at` fires Event 1 at that frame.
fn run(sequence: &Sequence, policy: Box<dyn SyncPolicy>, loop_at: Option<usize>) -> Outcome {
    let tracker =
        tracker::TrackerSettings::new(sequence.camera, sequence.frame_rate_hz.unwrap_or(30.0));
    let mut slam = SyncedSlam::new(
        tracker,
        local_ba::LocalMappingSettings::default(),
        policy,
        MemoryEdge::new(1),
    )
    .unwrap();
    let mut keyframes_made = Vec::new();
    for index in 0..sequence.len() {
        let frame = sequence.frame(index).unwrap();
        let view = GrayView::from_image(&frame.image).unwrap();
        let result = slam.track(frame.index, frame.timestamp, view).unwrap();
        keyframes_made.extend(result.keyframe.map(|k| k.0));
        if loop_at == Some(index) {
            let hint = map_sync::LoopHint {
                query: map::KeyframeId(keyframes_made.last().copied().unwrap_or(0)),
                candidates: Vec::new(),
                camera: sequence.camera,
            };
            slam.loop_candidate(&hint).unwrap();
        }
    }
    let events = slam.policy().events();
    let (run, edge) = slam.finish().unwrap();
    Outcome {
        run,
        edge,
        events,
        keyframes_made,
    }
}

fn untrimmed_policy(name: &str) -> Box<dyn SyncPolicy> {
    if name == "event" {
        // Trimming leaves points out on purpose; the conformance check is on everything.
        return Box::new(EventPolicy::new(
            1,
            EventConfig {
                trim: None,
                ..EventConfig::default()
            },
        ));
    }
    policy_by_name(name, 1).unwrap()
}

/// The device's maps (retired ones first, by the order they were given up) as the edge should
/// hold them.
fn device_maps(run: &slam::SlamRun) -> MapReplica {
    let mut r = MapReplica::default();
    for (id, m) in run.retired_maps.iter().enumerate() {
        r.maps
            .insert(id as u32, MapReplica::from_map(m, id as u32).canonical());
    }
    let id = run.retired_maps.len() as u32;
    if run.map.n_keyframes() > 0 {
        r.maps
            .insert(id, MapReplica::from_map(&run.map, id).canonical());
    }
    r
}

fn check_policy(name: &str, sequence: &Sequence) {
    let o = run(sequence, untrimmed_policy(name), None);
    let edge = &o.edge;
    assert!(edge.errors.is_empty(), "{name}: {:?}", edge.errors);
    assert!(
        edge.redundant.is_empty(),
        "{name}: {} elements uploaded again unchanged, first {:?}",
        edge.redundant.len(),
        &edge.redundant[..edge.redundant.len().min(5)]
    );
    assert!(!edge.uploads.is_empty(), "{name}: nothing uploaded");
    eprintln!(
        "{name}: {} uploads, {} bytes, {} keyframes in the final map, events {:?}",
        edge.uploads.len(),
        edge.bytes(),
        o.run.map.n_keyframes(),
        o.events
    );
    if name == "periodic" {
        // Mapping ran on the edge: every keyframe tracking made went up once, and came back.
        for k in &o.keyframes_made {
            assert!(
                edge.shipped_keyframes.contains(k),
                "{name}: keyframe {k} never went up"
            );
        }
        assert!(edge.map_updates_sent > 0, "{name}: no local map came back");
        assert!(edge.maps().n_keyframes() > 0);
        return;
    }
    let device = device_maps(&o.run);
    let held: MapReplica = MapReplica {
        maps: edge
            .maps()
            .maps
            .iter()
            .filter(|(_, m)| !m.keyframes.is_empty() || !m.points.is_empty())
            .map(|(id, m)| (*id, m.canonical()))
            .collect(),
    };
    assert_eq!(
        held.maps.keys().collect::<Vec<_>>(),
        device.maps.keys().collect::<Vec<_>>(),
        "{name}: map ids"
    );
    for (id, d) in &device.maps {
        let e = &held.maps[id];
        assert_eq!(
            e.keyframes.keys().collect::<Vec<_>>(),
            d.keyframes.keys().collect::<Vec<_>>(),
            "{name}: map {id} keyframe ids"
        );
        assert_eq!(
            e.points.keys().collect::<Vec<_>>(),
            d.points.keys().collect::<Vec<_>>(),
            "{name}: map {id} point ids"
        );
        for (k, kf) in &d.keyframes {
            assert_eq!(&e.keyframes[k], kf, "{name}: map {id} keyframe {k}");
        }
        assert_eq!(e.points, d.points, "{name}: map {id} points");
    }
}

#[test]
fn every_policy_delivers_everything_once() {
    let sequence = sequence();
    for name in POLICY_NAMES {
        check_policy(name, &sequence);
    }
}

#[test]
fn event_policy_fires_its_events_and_trims() {
    let sequence = sequence();
    let o = run(&sequence, policy_by_name("event", 1).unwrap(), Some(120));
    assert_eq!(o.events.loop_candidates, 1);
    assert!(
        o.events.stable >= 1,
        "no stable submap upload: {:?}",
        o.events
    );
    assert!(o.edge.errors.is_empty(), "{:?}", o.edge.errors);
    assert!(
        o.edge.redundant.is_empty(),
        "{:?}",
        &o.edge.redundant[..o.edge.redundant.len().min(5)]
    );
    // Trimmed: every keyframe is on the edge with its pose; points are a subset of the device's; every keyframe keeps at least the trimming floor of its points (or all).
    let device = device_maps(&o.run);
    let floor = map_codec::TrimConfig::default().min_points_per_keyframe;
    let held = o.edge.maps();
    for (id, d) in &device.maps {
        let e = held.maps[id].canonical();
        assert_eq!(
            e.keyframes.keys().collect::<Vec<_>>(),
            d.keyframes.keys().collect::<Vec<_>>()
        );
        for (k, kf) in &d.keyframes {
            let ek = &e.keyframes[k];
            assert_eq!(ek.camera_from_world, kf.camera_from_world, "keyframe {k}");
            let kept = ek.observations.len();
            assert!(
                kept >= floor.min(kf.observations.len()),
                "keyframe {k} keeps {kept} of {} points",
                kf.observations.len()
            );
        }
        // (A point trimmed from its last upload may be an older version on the edge.)
        for p in e.points.keys() {
            assert!(d.points.contains_key(p), "point {p} is not on the device");
        }
        assert!(e.points.len() < d.points.len(), "trimming left nothing out");
    }
    // Untrimmed, the same run costs more bytes.
    let full = run(&sequence, untrimmed_policy("event"), Some(120));
    assert!(o.edge.bytes() < full.edge.bytes());
}

/// 150 frames with the event policy under `loop_upload`, then a loop hint from the newest
/// keyframe to the first; returns the edge and the hint.
fn hint_after_150_frames(
    sequence: &Sequence,
    loop_upload: map_sync::event::LoopUpload,
) -> (SyncedSlam<MemoryEdge>, map_sync::LoopHint, usize) {
    let tracker =
        tracker::TrackerSettings::new(sequence.camera, sequence.frame_rate_hz.unwrap_or(30.0));
    let policy = EventPolicy::new(
        1,
        EventConfig {
            loop_upload,
            ..EventConfig::default()
        },
    );
    let mut slam = SyncedSlam::new(
        tracker,
        local_ba::LocalMappingSettings::default(),
        Box::new(policy),
        MemoryEdge::new(1),
    )
    .unwrap();
    let mut keyframes_made = Vec::new();
    for index in 0..150 {
        let frame = sequence.frame(index).unwrap();
        let view = GrayView::from_image(&frame.image).unwrap();
        let result = slam.track(frame.index, frame.timestamp, view).unwrap();
        keyframes_made.extend(result.keyframe);
    }
    let hint = map_sync::LoopHint {
        query: *keyframes_made.last().expect("keyframes"),
        candidates: vec![keyframes_made[0]],
        camera: sequence.camera,
    };
    let before = slam.link().uploads.len();
    slam.loop_candidate(&hint).unwrap();
    let edge = slam.link();
    assert!(edge.errors.is_empty(), "{:?}", edge.errors);
    assert!(
        edge.redundant.is_empty(),
        "{:?}",
        &edge.redundant[..edge.redundant.len().min(5)]
    );
    let uploads = edge.uploads.len() - before;
    (slam, hint, uploads)
}

/// Keyframes of the device's map whose points are all on the edge, and those that are not.
fn complete_on_edge(slam: &SyncedSlam<MemoryEdge>) -> (Vec<map::KeyframeId>, Vec<map::KeyframeId>) {
    let device = slam.device_map().expect("a map");
    let held = &slam.link().replica.maps[&0];
    device.keyframes().map(|kf| kf.id).partition(|id| {
        let kf = device.keyframe(*id).unwrap();
        let on_edge = &held.keyframes[&id.0];
        kf.points()
            .iter()
            .flatten()
            .filter(|p| device.point(**p).is_some())
            .all(|p| on_edge.observations.contains_key(&p.0) && held.points.contains_key(&p.0))
    })
}

#[test]
fn a_loop_hint_sends_what_trimming_left_out() {
    let sequence = sequence();
    // Windows: the trimmed upload of everything, the untrimmed windows, the hint itself.
    let (slam, hint, uploads) = hint_after_150_frames(
        &sequence,
        map_sync::event::LoopUpload::verification_windows(),
    );
    assert_eq!(uploads, 3, "uploads for one hint");
    let windows = map_sync::event::verification_window(slam.device_map().unwrap(), &hint, 10);
    assert!(windows.contains(&hint.query) && windows.contains(&hint.candidates[0]));
    let (complete, trimmed) = complete_on_edge(&slam);
    for k in &windows {
        assert!(
            complete.contains(k),
            "{k}: window keyframe still trimmed on the edge"
        );
    }
    assert!(
        !trimmed.is_empty(),
        "no keyframe outside the windows was trimmed"
    );

    // Map: every keyframe complete on the edge after the hint.
    let (slam, _, uploads) = hint_after_150_frames(&sequence, map_sync::event::LoopUpload::Map);
    assert_eq!(uploads, 3, "uploads for one hint");
    let (_, trimmed) = complete_on_edge(&slam);
    assert!(trimmed.is_empty(), "{trimmed:?} still trimmed on the edge");
}
