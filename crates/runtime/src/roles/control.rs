//! `control`: the flight-control stand-in. Consumes poses at frame rate, logs them to
//! `control_poses.csv` in the output folder and, when given an address, emits MAVLink over UDP
//! (loopback by default): `VISION_POSITION_ESTIMATE` in local NED / FRD for each tracked pose
//! and `HEARTBEAT` at 1 Hz ([`mavlink`]). What it sent is summarised in `mavlink.json`, which
//! the supervisor copies into `report.json`.

use std::io::Write as _;
use std::net::{SocketAddr, UdpSocket};
use std::path::Path;
use std::time::{Duration, Instant};

use iceoryx2::prelude::Service;
use serde_json::json;

use super::{Pulse, RoleContext, mavlink};
use crate::RuntimeError;
use ipc::messages::{PoseMessage, Role};
use ipc::services::Transport;

/// MAVLink system id of the vehicle.
const SYSTEM_ID: u8 = 1;

/// The summary control writes beside the pose log.
pub const MAVLINK_SUMMARY_FILE: &str = "mavlink.json";

/// What control saw.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub struct ControlCounts {
    pub poses: u64,
    pub tracked: u64,
    pub mavlink_sent: u64,
    pub heartbeats_sent: u64,
    /// MAVLink's `reset_counter` at the end (before wrapping at 256).
    pub reset_counter: u8,
    pub resets: mavlink::ResetCounts,
}

/// The control role's view of a pose.
pub fn pose_input(p: &PoseMessage) -> mavlink::PoseInput {
    mavlink::PoseInput {
        // The camera's publication time is the capture time on this machine's boot clock.
        capture_usec: p.frame_published_ns / 1000,
        world_from_camera: p.pose(),
        state: p.state,
        map_resets: p.map_resets,
        corrections: p.corrections,
    }
}

/// The MAVLink side of control: estimator, framing and the socket.
struct MavlinkLink {
    socket: UdpSocket,
    address: SocketAddr,
    estimator: mavlink::VisionEstimator,
    framer: mavlink::MavlinkFramer,
    last_heartbeat: Option<Instant>,
}

impl MavlinkLink {
    fn send(&mut self, message: &mavlink::MavMessage) -> Result<bool, RuntimeError> {
        let frame = self.framer.frame(message).map_err(|e| RuntimeError::Role {
            role: "control",
            why: format!("encoding MAVLink {}: {e}", mavlink::message_name(message)),
        })?;
        // Nobody listening on loopback is fine: UDP, fire and forget.
        Ok(self.socket.send_to(&frame, self.address).is_ok())
    }

    fn heartbeat_due(&mut self) -> bool {
        let due = self
            .last_heartbeat
            .is_none_or(|t| t.elapsed() >= Duration::from_micros(mavlink::HEARTBEAT_PERIOD_USEC));
        if due {
            self.last_heartbeat = Some(Instant::now());
        }
        due
    }
}

/// `mavlink.json`: what went out and in which frames, so that a reader of the report knows
/// the positions are unscaled.
fn write_summary(
    out: &Path,
    address: Option<SocketAddr>,
    mount: &mavlink::CameraMount,
    counts: &ControlCounts,
) -> Result<(), RuntimeError> {
    let path = out.join(MAVLINK_SUMMARY_FILE);
    let summary = json!({
        "address": address.map(|a| a.to_string()),
        "messages": ["VISION_POSITION_ESTIMATE", "HEARTBEAT"],
        "position_frame": "local NED, origin and north at the body pose of the first map's first tracked frame (assumed level)",
        "attitude_frame": "FRD body, ZYX Euler angles from NED",
        "camera_mount": {
            "roll_pitch_yaw_degrees": mount.roll_pitch_yaw_degrees,
            "offset_frd_m": mount.offset_frd_m,
        },
        "scaled": false,
        "position_units": "map units (monocular: metric scale unknown)",
        "covariance": "unknown (NaN)",
        "usec": "frame capture time, CLOCK_MONOTONIC (time since boot)",
        "vision_position_estimates_sent": counts.mavlink_sent,
        "heartbeats_sent": counts.heartbeats_sent,
        "reset_counter": counts.reset_counter,
        "resets": {
            "relocalisations": counts.resets.relocalisations,
            "new_maps": counts.resets.new_maps,
            "corrections": counts.resets.corrections,
        },
    });
    let text = serde_json::to_string_pretty(&summary).map_err(|e| RuntimeError::Role {
        role: "control",
        why: format!("writing {}: {e}", path.display()),
    })?;
    std::fs::write(&path, text).map_err(|source| RuntimeError::Io { path, source })
}

/// `mavlink.json` of the run in `out`, if control wrote one (for `report.json`).
pub fn mavlink_summary(out: &Path) -> Option<serde_json::Value> {
    let text = std::fs::read_to_string(out.join(MAVLINK_SUMMARY_FILE)).ok()?;
    serde_json::from_str(&text).ok()
}

pub fn run<S: Service>(ctx: &RoleContext) -> Result<ControlCounts, RuntimeError> {
    let o = &ctx.options;
    let transport = Transport::<S>::new(&o.instance, "control")?;
    let poses = transport.pose_receiver()?;
    let mut pulse = Pulse::new(&transport, Role::Control)?;
    std::fs::create_dir_all(&o.out).map_err(|source| RuntimeError::Io {
        path: o.out.clone(),
        source,
    })?;
    let log_path = o.out.join("control_poses.csv");
    let file = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&log_path)
        .map_err(|source| RuntimeError::Io {
            path: log_path.clone(),
            source,
        })?;
    let mut log = std::io::BufWriter::new(file);
    let io = |source| RuntimeError::Io {
        path: log_path.clone(),
        source,
    };
    if log.get_ref().metadata().map(|m| m.len()).unwrap_or(0) == 0 {
        writeln!(log, "frame,timestamp,state,tx,ty,tz,qx,qy,qz,qw,latency_ms").map_err(io)?;
    }
    let mut link = match o.mavlink {
        Some(address) => {
            let bind = if address.is_ipv4() {
                "0.0.0.0:0"
            } else {
                "[::]:0"
            };
            let socket = UdpSocket::bind(bind).map_err(|source| RuntimeError::Os {
                what: "binding the MAVLink UDP socket".into(),
                source,
            })?;
            // Said once per run, on stderr even with --quiet: an autopilot would fly on it.
            eprintln!(
                "control: warning: MAVLink to {address} carries UNSCALED positions (monocular map units, not metres); \
                 NED is anchored at the first tracked pose, taken as level and heading north; camera mount {}",
                o.camera_mount
            );
            Some(MavlinkLink {
                socket,
                address,
                estimator: mavlink::VisionEstimator::new(&o.camera_mount),
                framer: mavlink::MavlinkFramer::new(SYSTEM_ID),
                last_heartbeat: None,
            })
        }
        None => None,
    };
    let mut counts = ControlCounts::default();
    while !ctx.stopping(&transport) {
        pulse.beat(counts.poses);
        if let Some(link) = &mut link
            && link.heartbeat_due()
            && link.send(&mavlink::heartbeat())?
        {
            counts.heartbeats_sent += 1;
        }
        poses.wait(Duration::from_millis(50));
        while let Some(p) = poses.receive()? {
            if p.end != 0 {
                log.flush().map_err(io)?;
                continue;
            }
            counts.poses += 1;
            let latency = (p.published_ns.saturating_sub(p.frame_published_ns)) as f64 * 1e-6;
            let v = p.world_from_camera;
            writeln!(
                log,
                "{},{},{},{},{},{},{},{},{},{},{latency:.3}",
                p.frame_index, p.timestamp, p.state, v[0], v[1], v[2], v[3], v[4], v[5], v[6]
            )
            .map_err(io)?;
            if p.tracked != 0 {
                counts.tracked += 1;
            }
            if let Some(link) = &mut link
                && let Some(estimate) = link.estimator.update(&pose_input(&p))
                && link.send(&estimate.message())?
            {
                counts.mavlink_sent += 1;
            }
        }
    }
    log.flush().map_err(io)?;
    if let Some(link) = &link {
        counts.reset_counter = link.estimator.reset_counter();
        counts.resets = link.estimator.resets;
    }
    write_summary(&o.out, o.mavlink, &o.camera_mount, &counts)?;
    Ok(counts)
}
