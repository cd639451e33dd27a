//! Recording → replay: exact frames, timestamps, camera and ground truth; damaged files replay
//! up to the damage or are refused with an error, never a panic.

use geometry::{Distortion, PinholeCamera};
use image::GrayImage;
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion};
use recording::{
    FrameStats, LogLevel, RecordOptions, Recorder, RecordingError, SequenceInfo, SyncSample,
    open_sequence, read,
};

const WIDTH: u32 = 320;
const HEIGHT: u32 = 240;

fn info() -> SequenceInfo {
    SequenceInfo {
        name: "test:noise".into(),
        camera: PinholeCamera::new(
            WIDTH,
            HEIGHT,
            301.25,
            299.5,
            160.125,
            119.875,
            Distortion::default(),
        )
        .unwrap(),
        frame_rate_hz: Some(30.0),
    }
}

/// Noise images (incompressible, so a recording of 24 frames spans several 1 MB chunks).
fn image(index: usize) -> GrayImage {
    let mut state = 0x9E37_79B9_7F4A_7C15u64 ^ (index as u64).wrapping_mul(0x2545_F491_4F6C_DD1D);
    GrayImage::from_fn(WIDTH, HEIGHT, |_, _| {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        image::Luma([(state >> 56) as u8])
    })
}

fn timestamp(index: usize) -> f64 {
    // Not representable in decimal with few digits: checks the f64 round trip.
    1_403_636_579.763_555_6 + index as f64 / 30.0 + 1e-7 / 3.0
}

fn ground_truth(index: usize) -> Isometry3<f64> {
    let a = index as f64 * 0.1;
    Isometry3::from_parts(
        Translation3::new(a.cos() / 3.0, a.sin() / 7.0, a / 11.0),
        UnitQuaternion::from_euler_angles(a / 3.0, -a / 5.0, a / 7.0),
    )
}

fn record(path: &std::path::Path, frames: usize, options: RecordOptions) {
    let mut recorder = Recorder::create(path, &info(), options).unwrap();
    for i in 0..frames {
        recorder
            .frame(i, timestamp(i), &image(i), Some(ground_truth(i)))
            .unwrap();
        recorder
            .stats(FrameStats {
                index: i,
                timestamp_s: timestamp(i),
                state: "tracking".into(),
                tracked_points: 100 + i,
                features: 1000,
                keyframe: (i % 5 == 0).then_some(i as u64 / 5),
                map_epoch: i as u64,
                latency_ms: 5.5,
                stages_ms: [("extract".to_string(), 3.25)].into_iter().collect(),
                world_from_camera: Some(ground_truth(i)),
            })
            .unwrap();
        recorder
            .sync(SyncSample {
                index: i,
                timestamp_s: timestamp(i),
                agent: 3,
                bytes_up: 1000 * i as u64,
                bytes_down: 10 * i as u64,
                sync_events: if i == 4 {
                    vec!["stable".into()]
                } else {
                    Vec::new()
                },
                loop_events: if i == 9 {
                    vec!["candidate KF2".into()]
                } else {
                    Vec::new()
                },
            })
            .unwrap();
        if i % 5 == 0 {
            recorder
                .keyframes(
                    timestamp(i),
                    (0..=i / 5).map(|k| ground_truth(5 * k)).collect(),
                )
                .unwrap();
        }
    }
    recorder
        .points(timestamp(frames - 1), vec![Point3::new(1.0, 2.0, 3.0); 10])
        .unwrap();
    recorder
        .log(timestamp(frames - 1), LogLevel::Info, "done")
        .unwrap();
    let summary = recorder.finish().unwrap();
    let every = options.images_every;
    let images = if every == 0 {
        0
    } else {
        frames.div_ceil(every)
    };
    assert_eq!(summary.per_topic["/camera/image"], images as u64);
    assert_eq!(summary.per_topic["/camera/pose"], frames as u64);
    assert!(summary.bytes > 0);
}

#[test]
fn replay_gives_back_the_exact_frames_timestamps_camera_and_ground_truth() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("run.mcap");
    record(&path, 24, RecordOptions::default());
    let recording = read(&path).unwrap();
    assert!(recording.damage.is_none(), "{:?}", recording.damage);
    assert_eq!(recording.per_topic["/map/points"], 1);
    assert_eq!(recording.per_topic["/log"], 1);
    assert_eq!(recording.per_topic["/map/keyframes"], 5);
    assert_eq!(recording.stats.len(), 24);
    assert_eq!(recording.stats[7].tracked_points, 107);
    assert_eq!(recording.stats[7].stages_ms["extract"], 3.25);
    let pose = recording.stats[7].world_from_camera.unwrap();
    assert_eq!(pose.translation.vector, ground_truth(7).translation.vector);
    assert_eq!(recording.keyframes.len(), 5);
    assert_eq!(recording.points, vec![Point3::new(1.0, 2.0, 3.0); 10]);
    assert_eq!(recording.logs.len(), 1);
    assert_eq!(recording.logs[0].2, "done");
    assert_eq!(recording.sync.len(), 24);
    assert_eq!(recording.sync[9].bytes_up, 9000);
    assert_eq!(recording.sync[9].agent, 3);
    assert_eq!(recording.sync[4].sync_events, vec!["stable".to_string()]);
    assert_eq!(
        recording.sync[9].loop_events,
        vec!["candidate KF2".to_string()]
    );
    let sequence = open_sequence(&path).unwrap();
    assert_eq!(sequence.name, "test:noise");
    assert_eq!(sequence.camera, info().camera);
    assert_eq!(sequence.frame_rate_hz, Some(30.0));
    assert_eq!(sequence.len(), 24);
    for i in 0..24 {
        assert_eq!(sequence.timestamps[i].to_bits(), timestamp(i).to_bits());
        let gt = sequence.ground_truth[i].unwrap();
        let expected = ground_truth(i);
        assert_eq!(gt.translation.vector, expected.translation.vector);
        assert_eq!(gt.rotation.coords, expected.rotation.coords);
        assert_eq!(sequence.frame(i).unwrap().image, image(i));
    }
}

#[test]
fn spec_kind_opens_a_recording_and_refuses_options() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("run.mcap");
    record(&path, 3, RecordOptions::default());
    let spec = format!("mcap:{}", path.display());
    let sequence = dataset::open_spec_with(&spec, &Default::default(), &[recording::MCAP]).unwrap();
    assert_eq!(sequence.len(), 3);
    let options = dataset::SpecOptions {
        frame_rate_hz: Some(10.0),
        ..Default::default()
    };
    let error = dataset::open_spec_with(&spec, &options, &[recording::MCAP]).unwrap_err();
    assert!(error.to_string().contains("carries its own"), "{error}");
}

#[test]
fn truncated_recordings_replay_up_to_the_damage_or_are_refused_never_a_panic() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("run.mcap");
    record(&path, 24, RecordOptions::default());
    let bytes = std::fs::read(&path).unwrap();
    let cut = dir.path().join("cut.mcap");
    let mut replayed_part = false;
    for fraction in [0.0, 0.001, 0.01, 0.2, 0.45, 0.6, 0.75, 0.9, 0.99, 0.999] {
        let n = (bytes.len() as f64 * fraction) as usize;
        std::fs::write(&cut, &bytes[..n]).unwrap();
        match open_sequence(&cut) {
            Ok(sequence) => {
                // A cut in the summary section at the end loses no frame.
                replayed_part |= sequence.len() < 24;
                for i in 0..sequence.len() {
                    assert_eq!(sequence.frame(i).unwrap().image, image(i));
                    assert_eq!(sequence.timestamps[i].to_bits(), timestamp(i).to_bits());
                }
                let recording = read(&cut).unwrap();
                assert!(
                    recording.damage.is_some(),
                    "cut at {n}: damage not reported"
                );
            }
            Err(error) => {
                // Too little left: a clear refusal naming the file.
                assert!(error.to_string().contains("cut.mcap"), "{error}");
            }
        }
    }
    assert!(
        replayed_part,
        "no cut of a multi-chunk recording replayed part of its frames"
    );
}

#[test]
fn corrupted_recordings_are_refused_or_cut_never_a_panic() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("run.mcap");
    record(&path, 6, RecordOptions::default());
    let bytes = std::fs::read(&path).unwrap();
    let bad = dir.path().join("bad.mcap");
    let mut state = 12345u64;
    for _ in 0..200 {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        let mut corrupted = bytes.clone();
        let at = (state >> 33) as usize % corrupted.len();
        corrupted[at] ^= 1 << ((state >> 29) & 7);
        std::fs::write(&bad, &corrupted).unwrap();
        if let Ok(sequence) = open_sequence(&bad) {
            // Whatever replays must decode or fail with an error, frame by frame.
            for i in 0..sequence.len() {
                let _ = sequence.frame(i);
            }
        }
    }
    std::fs::write(&bad, b"not an mcap file at all").unwrap();
    assert!(matches!(
        open_sequence(&bad),
        Err(RecordingError::Mcap { .. })
    ));
    assert!(matches!(
        open_sequence(dir.path().join("missing.mcap")),
        Err(RecordingError::Io { .. })
    ));
}

#[test]
fn a_recording_without_every_frame_is_not_replayed() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("sparse.mcap");
    record(
        &path,
        6,
        RecordOptions {
            images_every: 2,
            ..RecordOptions::default()
        },
    );
    let error = open_sequence(&path).unwrap_err();
    assert!(
        matches!(error, RecordingError::NotReplayable { .. }),
        "{error}"
    );
    assert!(error.to_string().contains("3 of its 6 frames"), "{error}");
}
