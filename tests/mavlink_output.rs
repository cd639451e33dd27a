//! The control role's MAVLink output as an autopilot reads it (issue 25): the role runs over
//! iceoryx2's in-process services, this test plays the tracker with the ground truth of
//! `synthetic:warehouse-drive` (re-expressed the way monocular SLAM sees it: in the first
//! camera's frame, at an arbitrary scale) plus a 1 m ramp, a forced relocalisation, a loop
//! correction and a new map, and decodes every UDP datagram with the `mavlink` crate's parser.

use std::net::UdpSocket;
use std::path::PathBuf;
use std::sync::atomic::Ordering;
use std::time::Duration;

use iceoryx2::prelude::local;
use ipc::messages::PoseMessage;
use ipc::services::Transport;
use mavlink::dialects::common::{MavMessage, MavType, VISION_POSITION_ESTIMATE_DATA};
use mavlink::{MavlinkReader, MavlinkVersion};
use nalgebra::{Isometry3, Translation3, Vector3};
use runtime::roles::control;
use runtime::roles::mavlink::{COMPONENT_ID, CameraMount};
use runtime::{Instance, RoleContext, RunOptions};

const SPEC: &str = "synthetic:warehouse-drive";
/// The synthetic camera looks 8° down (`synth` layout `pitch_down_degrees`).
const TRUE_MOUNT: &str = "0,-8,0";
/// Monocular scale of the first map and of the new one (map units per metre).
const SCALE_MAP1: f64 = 0.5;
const SCALE_MAP2: f64 = 0.8;
/// The ramp: the vehicle climbs RAMP_M between these frames (world z is up in `synth`).
const RAMP: (usize, usize) = (120, 200);
const RAMP_M: f64 = 1.0;
/// Forced relocalisation: frames untracked (RECENTLY_LOST), then tracked again.
const LOST: (usize, usize) = (260, 275);
/// A loop correction announced through the pose's counter at this frame.
const CORRECTION: usize = 330;
/// New map: frames NOT_INITIALISED, then tracked in a new world.
const NEW_MAP: (usize, usize) = (400, 410);
const FRAME_NS: u64 = 33_333_333;

struct Truth {
    world_from_camera: Vec<Isometry3<f64>>,
}

impl Truth {
    fn new() -> Self {
        let spec = SPEC.parse::<synth::SyntheticSpec>().unwrap();
        let sequence = synth::SyntheticSequence::new(&spec).unwrap();
        assert!(sequence.len() > NEW_MAP.1 + 60, "{} frames", sequence.len());
        let world_from_camera = (0..sequence.len())
            .map(|k| {
                let climb = RAMP_M
                    * ((k.saturating_sub(RAMP.0)) as f64 / (RAMP.1 - RAMP.0) as f64).min(1.0);
                Translation3::new(0.0, 0.0, climb) * sequence.world_from_camera(k)
            })
            .collect();
        Self { world_from_camera }
    }

    /// What SLAM reports: the pose in the frame of camera `origin`, scaled.
    fn slam(&self, k: usize, origin: usize, scale: f64) -> Isometry3<f64> {
        let mut p = self.world_from_camera[origin].inverse() * self.world_from_camera[k];
        p.translation.vector *= scale;
        p
    }

    /// Heading of the optical axis in the (z-up) world, radians anticlockwise.
    fn heading(&self, k: usize) -> f64 {
        let f = self.world_from_camera[k].rotation * Vector3::z();
        f.y.atan2(f.x)
    }

    /// Displacement from frame 0 in metres, as (along the first heading, to its right, down).
    fn ned_metres(&self, k: usize) -> Vector3<f64> {
        let d = self.world_from_camera[k].translation.vector
            - self.world_from_camera[0].translation.vector;
        let h = self.heading(0);
        let (north, west) = (
            Vector3::new(h.cos(), h.sin(), 0.0),
            Vector3::new(-h.sin(), h.cos(), 0.0),
        );
        Vector3::new(d.dot(&north), -d.dot(&west), -d.z)
    }
}

fn wrap(a: f64) -> f64 {
    (a + std::f64::consts::PI).rem_euclid(2.0 * std::f64::consts::PI) - std::f64::consts::PI
}

/// What the listener received for each frame (`None`: nothing for that frame).
struct Received {
    estimates: Vec<Option<VISION_POSITION_ESTIMATE_DATA>>,
    heartbeats: usize,
    counts: control::ControlCounts,
    summary: serde_json::Value,
}

fn decode(bytes: &[u8]) -> MavMessage {
    let (header, message) = MavlinkReader::new(bytes)
        .read_message::<MavMessage>(MavlinkVersion::V2)
        .expect("every datagram is one valid MAVLink 2 frame");
    assert_eq!(header.component_id, COMPONENT_ID);
    message
}

fn out_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("mavlink_{name}_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

/// Drives the control role with `truth` and the scripted events; returns what came out.
fn run(truth: &Truth, mount: &str, name: &str) -> Received {
    let listener = UdpSocket::bind("127.0.0.1:0").unwrap();
    listener
        .set_read_timeout(Some(Duration::from_secs(20)))
        .unwrap();
    let out = out_dir(name);
    let mut options = RunOptions::new(SPEC, &out);
    options.instance = Instance::new(format!("mav{name}{}", std::process::id())).unwrap();
    options.mavlink = Some(listener.local_addr().unwrap());
    options.camera_mount = mount.parse::<CameraMount>().unwrap();
    options.quiet = true;
    let ctx = RoleContext::new(options.clone());
    let transport = Transport::<local::Service>::new(&options.instance, "test-tracker").unwrap();
    let poses = transport.pose_sender().unwrap();
    let role = {
        let ctx = ctx.clone();
        std::thread::spawn(move || control::run::<local::Service>(&ctx))
    };
    let mut buffer = [0u8; 512];
    let mut heartbeats = 0;
    let receive = |buffer: &mut [u8; 512]| -> MavMessage {
        let n = listener.recv(buffer).expect("a datagram from control");
        decode(&buffer[..n])
    };
    // Control's first HEARTBEAT comes from inside its loop: its pose subscriber is up.
    match receive(&mut buffer) {
        MavMessage::HEARTBEAT(h) => {
            assert_eq!(h.mavtype, MavType::MAV_TYPE_ONBOARD_CONTROLLER);
            heartbeats += 1;
        }
        other => panic!("first message {other:?}"),
    }
    let mut estimates = Vec::new();
    for k in 0..truth.world_from_camera.len() {
        let mut pose = PoseMessage {
            frame_index: k as u64,
            timestamp: k as f64 / 30.0,
            state: 1,
            frame_published_ns: 1_000_000_000 + k as u64 * FRAME_NS,
            corrections: u16::from(k >= CORRECTION),
            ..PoseMessage::default()
        };
        let lost = (LOST.0..LOST.1).contains(&k);
        let not_initialised = (NEW_MAP.0..NEW_MAP.1).contains(&k);
        if lost {
            pose.state = 2;
        } else if not_initialised {
            pose.state = 0;
        } else if k < NEW_MAP.0 {
            pose.set_pose(&truth.slam(k, 0, SCALE_MAP1));
        } else {
            pose.set_pose(&truth.slam(k, NEW_MAP.1, SCALE_MAP2));
        }
        poses.send(pose).unwrap();
        if pose.tracked == 0 {
            estimates.push(None);
            continue;
        }
        // Lock step: the next pose once this one's estimate is out.
        loop {
            match receive(&mut buffer) {
                MavMessage::VISION_POSITION_ESTIMATE(v) => {
                    estimates.push(Some(v));
                    break;
                }
                MavMessage::HEARTBEAT(_) => heartbeats += 1,
                other => panic!("unexpected {other:?}"),
            }
        }
    }
    ctx.stop.store(true, Ordering::Relaxed);
    let counts = role.join().unwrap().unwrap();
    let summary = control::mavlink_summary(&out).expect("control wrote mavlink.json");
    let _ = std::fs::remove_dir_all(&out);
    Received {
        estimates,
        heartbeats,
        counts,
        summary,
    }
}

fn position(v: &VISION_POSITION_ESTIMATE_DATA) -> Vector3<f64> {
    Vector3::new(v.x.into(), v.y.into(), v.z.into())
}

#[test]
fn default_mount_forward_is_north() {
    let truth = Truth::new();
    let got = run(&truth, "0,0,0", "default");
    // Over the first straight-ish second and over the whole first map, NED north is the
    // forward distance (the 8° camera pitch that the default mount ignores costs cos 8°).
    for k in [30, 100, LOST.0 - 1] {
        let v = got.estimates[k].as_ref().expect("tracked");
        let expected = SCALE_MAP1 * truth.ned_metres(k);
        let p = position(v);
        println!("frame {k}: NED {p:?}, truth (scaled) {expected:?}");
        assert!(expected.x > 0.5 * SCALE_MAP1, "the drive goes forward");
        assert!(
            p.x > 0.95 * expected.x && p.x < 1.02 * expected.x,
            "north {} for {} forward",
            p.x,
            expected.x
        );
        assert!(
            (p.y - expected.y).abs() < 0.05 * expected.x,
            "east {} vs {}",
            p.y,
            expected.y
        );
    }
    assert!(got.heartbeats >= 1);
}

#[test]
fn true_mount_ned_frames_yaw_covariance_and_resets() {
    let truth = Truth::new();
    let got = run(&truth, TRUE_MOUNT, "true");
    let tracked: Vec<(usize, &VISION_POSITION_ESTIMATE_DATA)> = got
        .estimates
        .iter()
        .enumerate()
        .filter_map(|(k, v)| v.as_ref().map(|v| (k, v)))
        .collect();
    assert_eq!(
        tracked.len(),
        truth.world_from_camera.len() - (LOST.1 - LOST.0) - (NEW_MAP.1 - NEW_MAP.0)
    );
    let (mut yaw_min, mut yaw_max) = (f64::MAX, f64::MIN);
    for &(k, v) in &tracked {
        assert_eq!(
            v.usec,
            (1_000_000_000 + k as u64 * FRAME_NS) / 1000,
            "capture time"
        );
        assert!(v.covariance[0].is_nan(), "unknown covariance is NaN-first");
        if k >= NEW_MAP.0 {
            continue;
        }
        // Position: the scaled metres in NED (z down: the ramp goes negative).
        let expected = SCALE_MAP1 * truth.ned_metres(k);
        let p = position(v);
        let travelled = SCALE_MAP1 * truth.ned_metres(k).xy().norm();
        assert!(
            (p - expected).norm() < 0.05 + 0.04 * travelled,
            "frame {k}: NED {p:?} vs {expected:?}"
        );
        // Yaw: NED yaw is clockwise from above, the z-up world's heading anticlockwise.
        let expected_yaw = -wrap(truth.heading(k) - truth.heading(0));
        assert!(
            wrap(f64::from(v.yaw) - expected_yaw).abs() < 2.5_f64.to_radians(),
            "frame {k}: yaw {} vs {}",
            v.yaw,
            expected_yaw
        );
        assert!(
            f64::from(v.roll).abs() < 4f64.to_radians()
                && f64::from(v.pitch).abs() < 4f64.to_radians()
        );
        yaw_min = yaw_min.min(expected_yaw);
        yaw_max = yaw_max.max(expected_yaw);
    }
    assert!(
        (yaw_max - yaw_min).to_degrees() > 15.0,
        "the drive turns (yaw {yaw_min:.2}..{yaw_max:.2} rad)"
    );
    // The ramp: z is down, so climbing 1 m makes z go down by the scaled metre.
    let z = |k: usize| f64::from(got.estimates[k].as_ref().expect("tracked").z);
    let climb = z(RAMP.1) - z(RAMP.0);
    assert!(
        (climb + SCALE_MAP1 * RAMP_M).abs() < 0.2 * SCALE_MAP1 * RAMP_M,
        "climbing {RAMP_M} m moved z by {climb} (scale {SCALE_MAP1})"
    );
    // reset_counter: 0 until the relocalisation, then +1 at it, at the correction, at the map.
    let counter = |k: usize| got.estimates[k].as_ref().expect("tracked").reset_counter;
    assert_eq!(counter(LOST.0 - 1), 0);
    assert_eq!(counter(LOST.1), 1, "relocalisation");
    assert_eq!(counter(CORRECTION - 1), 1);
    assert_eq!(counter(CORRECTION), 2, "correction counter");
    assert_eq!(counter(NEW_MAP.0 - 1), 2);
    assert_eq!(counter(NEW_MAP.1), 3, "new map");
    assert_eq!(counter(truth.world_from_camera.len() - 1), 3);
    // The new map continues from the last pose of the old one, at its heading.
    let before = position(got.estimates[NEW_MAP.0 - 1].as_ref().unwrap());
    let after = position(got.estimates[NEW_MAP.1].as_ref().unwrap());
    assert!((after - before).norm() < 1e-4, "{before:?} -> {after:?}");
    let last = got.estimates.last().unwrap().as_ref().unwrap();
    assert!(
        position(last).x > after.x,
        "north still grows after the new map"
    );
    // What control says about it.
    assert_eq!(got.counts.reset_counter, 3);
    assert_eq!(got.counts.mavlink_sent, tracked.len() as u64);
    assert!(got.heartbeats >= 1 && got.counts.heartbeats_sent >= got.heartbeats as u64);
    assert_eq!(got.summary["scaled"], serde_json::json!(false));
    assert_eq!(got.summary["resets"]["relocalisations"], 1);
    assert_eq!(got.summary["resets"]["corrections"], 1);
    assert_eq!(got.summary["resets"]["new_maps"], 1);
}
