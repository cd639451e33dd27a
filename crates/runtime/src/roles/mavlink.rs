//! MAVLink output an autopilot (PX4, ArduPilot) can fuse: `VISION_POSITION_ESTIMATE` (#102) in
//! local NED with the body's FRD attitude, and `HEARTBEAT` (#0) at 1 Hz so that ground stations
//! list the companion computer. Encoded with the `mavlink` crate (the ecosystem's generated
//! `common` dialect), not by hand.
//!
//! Frames:
//! * camera: the tracker's optical frame (x right, y down, z forward); SLAM gives
//!   `world_from_camera` in a world of its own (the first keyframe's camera, arbitrary scale).
//! * body: FRD (x forward, y right, z down); the [`CameraMount`] is `body_from_camera`.
//! * local NED: anchored at the body pose of a map's first tracked frame, taken as level and
//!   heading north (monocular SLAM sees no gravity and no compass: this is the assumption an
//!   integrator must meet by starting level, or correct with the autopilot's own yaw). A new map
//!   is anchored where the old one last saw the vehicle, at its last heading.
//!
//! Positions are in map units: monocular scale is unknown (the report says `"scaled": false`).

use std::fmt;
use std::str::FromStr;

pub use mavlink::dialects::common::MavMessage;
use mavlink::dialects::common::{
    HEARTBEAT_DATA, MavAutopilot, MavModeFlag, MavState, MavType, VISION_POSITION_ESTIMATE_DATA,
};
use mavlink::{MavHeader, Message};
use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion};

/// MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY: the component a VIO/SLAM companion speaks as.
pub const COMPONENT_ID: u8 = 197;

/// `HEARTBEAT` period: MAVLink's microservices expect 1 Hz from every component.
pub const HEARTBEAT_PERIOD_USEC: u64 = 1_000_000;

/// `covariance` when the estimate has no uncertainty to offer: MAVLink's "unknown" is NaN in
/// the first element; every element is NaN so that no number pretends to be known.
pub const UNKNOWN_COVARIANCE: [f32; 21] = [f32::NAN; 21];

/// The camera's optical axes in the body's FRD axes when it looks straight ahead: camera z
/// (forward) is body x, camera x (right) is body y, camera y (down) is body z.
fn frd_from_forward_camera() -> UnitQuaternion<f64> {
    UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(Matrix3::new(
        0.0, 0.0, 1.0, //
        1.0, 0.0, 0.0, //
        0.0, 1.0, 0.0,
    )))
}

/// Where the camera sits on the vehicle: `body_from_camera` (body FRD). Given as the camera's
/// roll, pitch, yaw in degrees relative to a forward-looking camera (FRD conventions: pitch −90
/// looks straight down, yaw 90 looks right) and its offset from the body origin in metres
/// (forward, right, down).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraMount {
    pub roll_pitch_yaw_degrees: [f64; 3],
    pub offset_frd_m: [f64; 3],
}

impl Default for CameraMount {
    /// Forward-looking, level, at the body origin.
    fn default() -> Self {
        Self {
            roll_pitch_yaw_degrees: [0.0; 3],
            offset_frd_m: [0.0; 3],
        }
    }
}

impl CameraMount {
    pub fn body_from_camera(&self) -> Isometry3<f64> {
        let [roll, pitch, yaw] = self.roll_pitch_yaw_degrees.map(f64::to_radians);
        let [x, y, z] = self.offset_frd_m;
        Isometry3::from_parts(
            Translation3::new(x, y, z),
            UnitQuaternion::from_euler_angles(roll, pitch, yaw) * frd_from_forward_camera(),
        )
    }
}

/// `ROLL,PITCH,YAW[,FORWARD,RIGHT,DOWN]` (degrees, metres), as `--camera-mount` takes it.
impl FromStr for CameraMount {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        let values = s
            .split(',')
            .map(|t| {
                t.trim()
                    .parse::<f64>()
                    .ok()
                    .filter(|v| v.is_finite())
                    .ok_or_else(|| format!("`{t}` is not a finite number"))
            })
            .collect::<Result<Vec<_>, _>>()?;
        match values[..] {
            [roll, pitch, yaw] => Ok(Self {
                roll_pitch_yaw_degrees: [roll, pitch, yaw],
                offset_frd_m: [0.0; 3],
            }),
            [roll, pitch, yaw, x, y, z] => Ok(Self {
                roll_pitch_yaw_degrees: [roll, pitch, yaw],
                offset_frd_m: [x, y, z],
            }),
            _ => Err(format!(
                "`{s}`: expected ROLL,PITCH,YAW or ROLL,PITCH,YAW,FORWARD,RIGHT,DOWN (degrees, metres)"
            )),
        }
    }
}

impl fmt::Display for CameraMount {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let [r, p, y] = self.roll_pitch_yaw_degrees;
        let [a, b, c] = self.offset_frd_m;
        write!(f, "{r},{p},{y},{a},{b},{c}")
    }
}

/// The tracker's state as `PoseMessage::state` carries it (`tracking::state_code`).
pub const STATE_NOT_INITIALISED: u8 = 0;

/// One pose as the control role receives it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseInput {
    /// The frame's capture time, microseconds on the companion's boot clock (CLOCK_MONOTONIC).
    pub capture_usec: u64,
    /// `None` when the frame was not tracked.
    pub world_from_camera: Option<Isometry3<f64>>,
    /// The tracker's state code (0 not initialised, 1 ok, 2 recently lost, 3 lost).
    pub state: u8,
    /// Counter of new world frames the tracker applied (a new map, a map replaced by
    /// re-initialisation, a merge into another map's frame): any change re-anchors NED.
    pub map_resets: u16,
    /// Counter of corrections that moved poses within the same world (loop correction): any
    /// change is a jump the autopilot must accept, without re-anchoring.
    pub corrections: u16,
}

/// Why `reset_counter` moved, counted for the report.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub struct ResetCounts {
    pub relocalisations: u32,
    pub new_maps: u32,
    pub corrections: u32,
}

/// One estimate ready to send.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VisionEstimate {
    pub usec: u64,
    pub ned_from_body: Isometry3<f64>,
    pub reset_counter: u8,
}

impl VisionEstimate {
    pub fn message(&self) -> MavMessage {
        let t = self.ned_from_body.translation.vector;
        // nalgebra's (roll, pitch, yaw) is R = Rz(yaw)·Ry(pitch)·Rx(roll): MAVLink's ZYX Euler.
        let (roll, pitch, yaw) = self.ned_from_body.rotation.euler_angles();
        MavMessage::VISION_POSITION_ESTIMATE(VISION_POSITION_ESTIMATE_DATA {
            usec: self.usec,
            x: t.x as f32,
            y: t.y as f32,
            z: t.z as f32,
            roll: roll as f32,
            pitch: pitch as f32,
            yaw: yaw as f32,
            covariance: UNKNOWN_COVARIANCE,
            reset_counter: self.reset_counter,
        })
    }
}

/// Turns the tracker's poses into NED estimates, keeping the anchor and `reset_counter`.
#[derive(Debug, Clone)]
pub struct VisionEstimator {
    body_from_camera: Isometry3<f64>,
    ned_from_world: Option<Isometry3<f64>>,
    last_ned_from_body: Option<Isometry3<f64>>,
    /// The next tracked pose starts a new world (new map or a changed `map_resets`).
    new_world: bool,
    /// Frames went untracked since the last estimate: the next one is a relocalisation.
    gap: bool,
    last_map_resets: Option<u16>,
    last_corrections: Option<u16>,
    correction_pending: bool,
    reset_counter: u8,
    pub resets: ResetCounts,
}

impl VisionEstimator {
    pub fn new(mount: &CameraMount) -> Self {
        Self {
            body_from_camera: mount.body_from_camera(),
            ned_from_world: None,
            last_ned_from_body: None,
            new_world: false,
            gap: false,
            last_map_resets: None,
            last_corrections: None,
            correction_pending: false,
            reset_counter: 0,
            resets: ResetCounts::default(),
        }
    }

    pub fn reset_counter(&self) -> u8 {
        self.reset_counter
    }

    pub fn update(&mut self, input: &PoseInput) -> Option<VisionEstimate> {
        if self
            .last_map_resets
            .is_some_and(|last| last != input.map_resets)
        {
            self.new_world = true;
        }
        self.last_map_resets = Some(input.map_resets);
        if self
            .last_corrections
            .is_some_and(|last| last != input.corrections)
        {
            self.correction_pending = true;
        }
        self.last_corrections = Some(input.corrections);
        if input.state == STATE_NOT_INITIALISED && self.ned_from_world.is_some() {
            // The tracker dropped its map: whatever it tracks next is in a new world.
            self.new_world = true;
        }
        let Some(world_from_camera) = input.world_from_camera else {
            self.gap |= self.last_ned_from_body.is_some();
            return None;
        };
        let camera_from_body = self.body_from_camera.inverse();
        let ned_from_world = match (self.ned_from_world, self.last_ned_from_body) {
            (Some(anchor), Some(_)) if !self.new_world => {
                if self.gap {
                    // A relocalisation: the pose is independent of the track before the gap
                    // (the EKF coasted meanwhile), so the autopilot must take it as a reset.
                    self.resets.relocalisations += 1;
                    self.bump();
                } else if self.correction_pending {
                    self.resets.corrections += 1;
                    self.bump();
                }
                anchor
            }
            (_, last) => {
                // A map's first pose: the body here is level and, for the first map, heading
                // north at the origin; a later map continues from where the last one ended.
                let ned_from_start = match last {
                    Some(last) => {
                        self.resets.new_maps += 1;
                        self.bump();
                        let (_, _, yaw) = last.rotation.euler_angles();
                        Isometry3::from_parts(
                            last.translation,
                            UnitQuaternion::from_euler_angles(0.0, 0.0, yaw),
                        )
                    }
                    None => Isometry3::identity(),
                };
                let anchor = ned_from_start * self.body_from_camera * world_from_camera.inverse();
                self.ned_from_world = Some(anchor);
                anchor
            }
        };
        self.new_world = false;
        self.gap = false;
        self.correction_pending = false;
        let ned_from_body = ned_from_world * world_from_camera * camera_from_body;
        self.last_ned_from_body = Some(ned_from_body);
        Some(VisionEstimate {
            usec: input.capture_usec,
            ned_from_body,
            reset_counter: self.reset_counter,
        })
    }

    fn bump(&mut self) {
        // An 8-bit counter on the wire: receivers look for a change, so wrapping is fine.
        self.reset_counter = self.reset_counter.wrapping_add(1);
    }
}

/// The companion's `HEARTBEAT`: an onboard controller, not an autopilot, active.
pub fn heartbeat() -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

/// Frames messages for one component, with its own sequence number.
#[derive(Debug, Clone)]
pub struct MavlinkFramer {
    system_id: u8,
    sequence: u8,
}

impl MavlinkFramer {
    pub fn new(system_id: u8) -> Self {
        Self {
            system_id,
            sequence: 0,
        }
    }

    /// One MAVLink 2 frame of `message`.
    pub fn frame(
        &mut self,
        message: &MavMessage,
    ) -> Result<Vec<u8>, mavlink::error::MessageWriteError> {
        let header = MavHeader {
            system_id: u32::from(self.system_id),
            component_id: COMPONENT_ID,
            sequence: self.sequence,
        };
        self.sequence = self.sequence.wrapping_add(1);
        let mut bytes = Vec::with_capacity(mavlink::consts::MAX_FRAME_SIZE);
        mavlink::write_v2_msg(&mut bytes, header, message)?;
        Ok(bytes)
    }
}

/// The message name, for logs and counts.
pub fn message_name(message: &MavMessage) -> &'static str {
    message.message_name()
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::{MavlinkReader, MavlinkVersion};
    use nalgebra::Vector3;
    use std::f64::consts::FRAC_PI_2;

    fn decode(bytes: &[u8]) -> (MavHeader, MavMessage) {
        MavlinkReader::new(bytes)
            .read_message::<MavMessage>(MavlinkVersion::V2)
            .expect("a valid MAVLink 2 frame")
    }

    fn tracked(usec: u64, world_from_camera: Isometry3<f64>) -> PoseInput {
        PoseInput {
            capture_usec: usec,
            world_from_camera: Some(world_from_camera),
            state: 1,
            map_resets: 0,
            corrections: 0,
        }
    }

    #[test]
    fn mount_parses_and_prints_back() {
        let m: CameraMount = "0, -30, 0, 0.1, 0, 0.05".parse().unwrap();
        assert_eq!(m.roll_pitch_yaw_degrees, [0.0, -30.0, 0.0]);
        assert_eq!(m.offset_frd_m, [0.1, 0.0, 0.05]);
        assert_eq!(m.to_string().parse::<CameraMount>().unwrap(), m);
        assert_eq!(
            "0,0,0".parse::<CameraMount>().unwrap(),
            CameraMount::default()
        );
        assert!("0,0".parse::<CameraMount>().is_err());
        assert!("0,nan,0".parse::<CameraMount>().is_err());
    }

    #[test]
    fn default_mount_maps_the_optical_axis_to_forward() {
        let body_from_camera = CameraMount::default().body_from_camera();
        let forward = body_from_camera.rotation * Vector3::z();
        let right = body_from_camera.rotation * Vector3::x();
        let down = body_from_camera.rotation * Vector3::y();
        assert!((forward - Vector3::x()).norm() < 1e-12);
        assert!((right - Vector3::y()).norm() < 1e-12);
        assert!((down - Vector3::z()).norm() < 1e-12);
        // Looking straight down: the optical axis is body down, image up is body forward.
        let down_looking: CameraMount = "0,-90,0".parse().unwrap();
        let r = down_looking.body_from_camera().rotation;
        assert!((r * Vector3::z() - Vector3::z()).norm() < 1e-12);
        assert!((r * -Vector3::y() - Vector3::x()).norm() < 1e-12);
    }

    #[test]
    fn a_tilted_mount_still_reports_a_level_body_on_a_level_drive() {
        // Camera pitched 20° down on a level car going forward 1 unit.
        let mount: CameraMount = "0,-20,0,0.3,0,-0.1".parse().unwrap();
        let body_from_camera = mount.body_from_camera();
        let world_from_body = |x: f64| Isometry3::translation(x, 0.0, 0.0);
        let mut estimator = VisionEstimator::new(&mount);
        let mut last = None;
        for (k, x) in [0.0, 0.5, 1.0].into_iter().enumerate() {
            let world_from_camera = world_from_body(x) * body_from_camera;
            last = estimator.update(&tracked(k as u64, world_from_camera));
        }
        let e = last.unwrap();
        let t = e.ned_from_body.translation.vector;
        assert!((t - Vector3::new(1.0, 0.0, 0.0)).norm() < 1e-9, "{t}");
        assert!(e.ned_from_body.rotation.angle() < 1e-9);
    }

    #[test]
    fn frames_decode_with_the_mavlink_parser() {
        let mut framer = MavlinkFramer::new(1);
        let estimate = VisionEstimate {
            usec: 123_456,
            ned_from_body: Isometry3::from_parts(
                Translation3::new(1.0, -2.0, 0.5),
                UnitQuaternion::from_euler_angles(0.0, 0.0, FRAC_PI_2),
            ),
            reset_counter: 3,
        };
        let bytes = framer.frame(&estimate.message()).unwrap();
        let (header, message) = decode(&bytes);
        assert_eq!(
            (header.system_id, header.component_id, header.sequence),
            (1, COMPONENT_ID, 0)
        );
        let MavMessage::VISION_POSITION_ESTIMATE(v) = message else {
            panic!("decoded {message:?}");
        };
        assert_eq!(v.usec, 123_456);
        assert_eq!((v.x, v.y, v.z), (1.0, -2.0, 0.5));
        assert!((v.yaw - std::f32::consts::FRAC_PI_2).abs() < 1e-6);
        assert!(v.covariance[0].is_nan());
        assert_eq!(v.reset_counter, 3);
        let (header, message) = decode(&framer.frame(&heartbeat()).unwrap());
        assert_eq!(header.sequence, 1);
        let MavMessage::HEARTBEAT(h) = message else {
            panic!("decoded {message:?}");
        };
        assert_eq!(h.mavtype, MavType::MAV_TYPE_ONBOARD_CONTROLLER);
        assert_eq!(h.autopilot, MavAutopilot::MAV_AUTOPILOT_INVALID);
    }

    #[test]
    fn new_map_reanchors_at_the_last_pose_and_counts() {
        let mut estimator = VisionEstimator::new(&CameraMount::default());
        // Forward 2 m, heading 0, in map 1 (world = first camera).
        let map1 = |x: f64| Isometry3::translation(0.0, 0.0, x);
        estimator.update(&tracked(0, map1(0.0)));
        let before = estimator.update(&tracked(1, map1(2.0))).unwrap();
        assert!((before.ned_from_body.translation.vector.x - 2.0).abs() < 1e-9);
        // The tracker drops its map, then initialises one whose world is somewhere else.
        let lost = PoseInput {
            world_from_camera: None,
            state: STATE_NOT_INITIALISED,
            ..tracked(2, Isometry3::identity())
        };
        assert!(estimator.update(&lost).is_none());
        // Map 2's world is unrelated to map 1's (another origin, other axes).
        let map2 = Isometry3::new(Vector3::new(5.0, 1.0, 0.0), Vector3::new(0.3, 0.2, -0.5));
        let first = estimator.update(&tracked(3, map2)).unwrap();
        assert_eq!(first.reset_counter, 1);
        assert_eq!(estimator.resets.new_maps, 1);
        assert!(
            (first.ned_from_body.translation.vector - Vector3::new(2.0, 0.0, 0.0)).norm() < 1e-9
        );
        let next = estimator.update(&tracked(4, map2 * Isometry3::translation(0.0, 0.0, 1.0)));
        let next = next.unwrap();
        assert_eq!(next.reset_counter, 1, "steady tracking does not count");
        assert!(
            (next.ned_from_body.translation.vector - Vector3::new(3.0, 0.0, 0.0)).norm() < 1e-9
        );
    }

    #[test]
    fn counter_inputs_count_once_each() {
        let mut estimator = VisionEstimator::new(&CameraMount::default());
        let mut input = tracked(0, Isometry3::identity());
        assert_eq!(estimator.update(&input).unwrap().reset_counter, 0);
        input.corrections = 1;
        assert_eq!(estimator.update(&input).unwrap().reset_counter, 1);
        assert_eq!(estimator.update(&input).unwrap().reset_counter, 1);
        input.map_resets = 1;
        assert_eq!(estimator.update(&input).unwrap().reset_counter, 2);
        assert_eq!(
            estimator.resets,
            ResetCounts {
                relocalisations: 0,
                new_maps: 1,
                corrections: 1
            }
        );
    }
}
