//! The JSON messages of a recording (Foxglove's field names where a well-known schema fits).

use std::collections::BTreeMap;

use geometry::PinholeCamera;
use nalgebra::{Isometry3, Point3, Quaternion, Translation3, UnitQuaternion};
use serde::{Deserialize, Serialize};
use serde_json::{Value, json};

/// What is recorded once, first: enough to replay the frames exactly.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SequenceInfo {
    /// The recorded sequence's name (e.g. `synthetic:warehouse-loop`).
    pub name: String,
    pub camera: PinholeCamera,
    pub frame_rate_hz: Option<f64>,
}

/// What tracking did with one frame (`/edgeslam2/frame`, plus `/camera/pose` and `/tf` when a
/// pose is given).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrameStats {
    pub index: usize,
    pub timestamp_s: f64,
    /// `tracking`, `lost`, `initialising`, … (the tracker's own names).
    pub state: String,
    pub tracked_points: usize,
    pub features: usize,
    /// The keyframe made from this frame.
    pub keyframe: Option<u64>,
    pub map_epoch: u64,
    pub latency_ms: f64,
    pub stages_ms: BTreeMap<String, f64>,
    #[serde(skip)]
    pub world_from_camera: Option<Isometry3<f64>>,
}

/// The link to the edge after one frame (`/edgeslam2/sync`): what crossed it so far and what
/// happened since the previous sample.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SyncSample {
    pub index: usize,
    pub timestamp_s: f64,
    pub agent: u32,
    /// Bytes up (mobile → edge) and down since the run started, wire overhead included.
    pub bytes_up: u64,
    pub bytes_down: u64,
    /// Sync events since the previous sample (`stable`, `new_map`, `loop`, `periodic`, …).
    pub sync_events: Vec<String>,
    /// Loop-closing events since the previous sample (`candidate KF12`, `correction applied`,
    /// …).
    pub loop_events: Vec<String>,
}

/// `foxglove.Log` levels.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LogLevel {
    Debug = 1,
    Info = 2,
    Warning = 3,
    Error = 4,
}

/// Log time of a frame: its timestamp in nanoseconds, clamped into `u64`.
pub(crate) fn nanos(timestamp_s: f64) -> u64 {
    if timestamp_s.is_finite() && timestamp_s > 0.0 {
        (timestamp_s * 1e9).round().min(u64::MAX as f64) as u64
    } else {
        0
    }
}

pub(crate) fn time(timestamp_s: f64) -> Value {
    let ns = nanos(timestamp_s);
    json!({"sec": ns / 1_000_000_000, "nsec": ns % 1_000_000_000})
}

pub(crate) fn pose(p: &Isometry3<f64>) -> Value {
    let t = p.translation.vector;
    let q = p.rotation.coords; // x, y, z, w
    json!({
        "position": {"x": t.x, "y": t.y, "z": t.z},
        "orientation": {"x": q[0], "y": q[1], "z": q[2], "w": q[3]},
    })
}

pub(crate) fn sequence(info: &SequenceInfo, images_every: usize, version: u32) -> Value {
    json!({
        "name": info.name,
        "camera": info.camera,
        "frame_rate_hz": info.frame_rate_hz,
        "images_every": images_every,
        "format_version": version,
    })
}

pub(crate) fn calibration(camera: &PinholeCamera) -> Value {
    let (fx, fy, cx, cy) = (camera.fx, camera.fy, camera.cx, camera.cy);
    let d = camera.distortion;
    json!({
        "timestamp": time(0.0),
        "frame_id": "camera",
        "width": camera.width,
        "height": camera.height,
        "distortion_model": "plumb_bob",
        "D": [d.k1, d.k2, d.p1, d.p2, d.k3],
        "K": [fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0],
        "R": [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        "P": [fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0],
    })
}

pub(crate) fn frame_input(index: usize, timestamp_s: f64) -> Value {
    json!({"index": index, "timestamp_s": timestamp_s})
}

pub(crate) fn compressed_image(timestamp_s: f64, png_base64: String) -> Value {
    json!({"timestamp": time(timestamp_s), "frame_id": "camera", "data": png_base64, "format": "png"})
}

pub(crate) fn pose_in_frame(timestamp_s: f64, p: &Isometry3<f64>) -> Value {
    json!({"timestamp": time(timestamp_s), "frame_id": "world", "pose": pose(p)})
}

pub(crate) fn frame_transform(timestamp_s: f64, world_from_camera: &Isometry3<f64>) -> Value {
    let t = world_from_camera.translation.vector;
    let q = world_from_camera.rotation.coords;
    json!({
        "timestamp": time(timestamp_s),
        "parent_frame_id": "world",
        "child_frame_id": "camera",
        "translation": {"x": t.x, "y": t.y, "z": t.z},
        "rotation": {"x": q[0], "y": q[1], "z": q[2], "w": q[3]},
    })
}

pub(crate) fn ground_truth(index: usize, timestamp_s: f64, p: &Isometry3<f64>) -> Value {
    let t = p.translation.vector;
    let q = p.rotation.coords;
    json!({
        "index": index,
        "timestamp_s": timestamp_s,
        "translation": [t.x, t.y, t.z],
        "rotation_xyzw": [q[0], q[1], q[2], q[3]],
    })
}

pub(crate) fn ground_truth_from(value: &Value) -> Option<(usize, Isometry3<f64>)> {
    let index = usize::try_from(value.get("index")?.as_u64()?).ok()?;
    let t: Vec<f64> = serde_json::from_value(value.get("translation")?.clone()).ok()?;
    let q: Vec<f64> = serde_json::from_value(value.get("rotation_xyzw")?.clone()).ok()?;
    if t.len() != 3 || q.len() != 4 || t.iter().chain(&q).any(|v| !v.is_finite()) {
        return None;
    }
    let quaternion = Quaternion::new(q[3], q[0], q[1], q[2]);
    if quaternion.norm() < 0.5 {
        return None;
    }
    // Written from a unit quaternion: kept exactly as written unless it is not unit.
    let rotation = if (quaternion.norm() - 1.0).abs() < 1e-9 {
        UnitQuaternion::new_unchecked(quaternion)
    } else {
        UnitQuaternion::new_normalize(quaternion)
    };
    Some((
        index,
        Isometry3::from_parts(Translation3::new(t[0], t[1], t[2]), rotation),
    ))
}

/// A Foxglove `Pose` back (unit quaternion kept as written when it is unit).
pub(crate) fn pose_from(value: &Value) -> Option<Isometry3<f64>> {
    let p = value.get("position")?;
    let o = value.get("orientation")?;
    let f = |v: &Value, k: &str| v.get(k).and_then(Value::as_f64).filter(|x| x.is_finite());
    let quaternion = Quaternion::new(f(o, "w")?, f(o, "x")?, f(o, "y")?, f(o, "z")?);
    if (quaternion.norm() - 1.0).abs() > 1e-6 {
        return None;
    }
    Some(Isometry3::from_parts(
        Translation3::new(f(p, "x")?, f(p, "y")?, f(p, "z")?),
        UnitQuaternion::new_unchecked(quaternion),
    ))
}

pub(crate) fn poses_from(value: &Value) -> Option<Vec<Isometry3<f64>>> {
    value
        .get("poses")?
        .as_array()?
        .iter()
        .map(pose_from)
        .collect()
}

/// A Foxglove `Time` as seconds.
pub(crate) fn seconds_from(value: &Value) -> Option<f64> {
    let sec = value.get("sec")?.as_u64()?;
    let nsec = value.get("nsec")?.as_u64()?;
    Some(sec as f64 + nsec as f64 * 1e-9)
}

pub(crate) fn poses_in_frame(timestamp_s: f64, poses: &[Isometry3<f64>]) -> Value {
    let poses: Vec<Value> = poses.iter().map(pose).collect();
    json!({"timestamp": time(timestamp_s), "frame_id": "world", "poses": poses})
}

/// x, y, z as little-endian f32 (Foxglove's FLOAT32 = 7), 12 bytes per point.
pub(crate) fn point_cloud(timestamp_s: f64, data_base64: String) -> Value {
    json!({
        "timestamp": time(timestamp_s),
        "frame_id": "world",
        "pose": pose(&Isometry3::identity()),
        "point_stride": 12,
        "fields": [
            {"name": "x", "offset": 0, "type": 7},
            {"name": "y", "offset": 4, "type": 7},
            {"name": "z", "offset": 8, "type": 7},
        ],
        "data": data_base64,
    })
}

pub(crate) fn point_bytes(points: &[Point3<f64>]) -> Vec<u8> {
    let mut bytes = Vec::with_capacity(points.len() * 12);
    for p in points {
        for v in [p.x, p.y, p.z] {
            bytes.extend_from_slice(&(v as f32).to_le_bytes());
        }
    }
    bytes
}

pub(crate) fn log(timestamp_s: f64, level: LogLevel, message: &str) -> Value {
    json!({
        "timestamp": time(timestamp_s),
        "level": level as u8,
        "message": message,
        "name": "edgeslam2",
        "file": "",
        "line": 0,
    })
}
