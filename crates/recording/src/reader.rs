//! Reading a recording back, and replaying its frames as a [`Sequence`].

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use base64::Engine;
use dataset::{DatasetError, FrameSource, Sequence, SpecKind, SpecOptions};
use image::GrayImage;
use nalgebra::{Isometry3, Point3};
use serde_json::Value;

use crate::messages::{
    FrameStats, SequenceInfo, SyncSample, ground_truth_from, pose_from, poses_from, seconds_from,
};
use crate::{RECORDING_FORMAT_VERSION, RecordingError, topics};

/// A frame of a recording whose image was kept (PNG bytes, decoded on demand).
#[derive(Debug, Clone, PartialEq)]
pub struct RecordedFrame {
    pub index: usize,
    pub timestamp_s: f64,
    pub png: Vec<u8>,
}

/// What [`read`] found in a recording.
#[derive(Debug, Clone)]
pub struct Recording {
    pub path: PathBuf,
    pub info: SequenceInfo,
    /// Every frame given to SLAM, in order: index and timestamp.
    pub inputs: Vec<(usize, f64)>,
    /// The frames whose image is in the file, in order.
    pub frames: Vec<RecordedFrame>,
    /// Ground truth by frame index.
    pub ground_truth: BTreeMap<usize, Isometry3<f64>>,
    /// What tracking made of each frame (`/edgeslam2/frame`), with its pose (`/camera/pose`).
    pub stats: Vec<FrameStats>,
    /// The last keyframe poses recorded (`/map/keyframes`; at the end of a run, the final ones).
    pub keyframes: Vec<Isometry3<f64>>,
    /// The last map points recorded (`/map/points`).
    pub points: Vec<Point3<f64>>,
    /// `/log` lines: timestamp (s), level, message.
    pub logs: Vec<(f64, u8, String)>,
    /// `/edgeslam2/sync` samples, in order (empty for a run without an edge).
    pub sync: Vec<SyncSample>,
    /// Messages per topic.
    pub per_topic: BTreeMap<String, u64>,
    /// Where reading stopped early, and why (a truncated or corrupted file); `None` when the
    /// file was read to its end.
    pub damage: Option<String>,
}

/// Reads every message of `path` in file order, stopping at the first damage.
pub fn read(path: impl AsRef<Path>) -> Result<Recording, RecordingError> {
    let path = path.as_ref().to_path_buf();
    let bytes = std::fs::read(&path).map_err(|source| RecordingError::Io {
        what: "read",
        path: path.clone(),
        source,
    })?;
    // Chunk CRCs checked: a corrupted chunk is damage, not messages of garbage.
    let stream = mcap::MessageStream::new_with_options(
        &bytes,
        mcap::read::Options::ValidateChunkCrcs.into(),
    )
    .map_err(|source| RecordingError::Mcap {
        path: path.clone(),
        source,
    })?;
    let base64 = base64::engine::general_purpose::STANDARD;
    let mut info: Option<SequenceInfo> = None;
    let mut inputs = Vec::new();
    let mut images: BTreeMap<u32, Vec<u8>> = BTreeMap::new();
    let mut ground_truth = BTreeMap::new();
    let mut per_topic: BTreeMap<String, u64> = BTreeMap::new();
    let mut stats = Vec::new();
    let mut poses: BTreeMap<u32, Isometry3<f64>> = BTreeMap::new();
    let mut keyframes = Vec::new();
    let mut points = Vec::new();
    let mut logs = Vec::new();
    let mut sync = Vec::new();
    let mut damage = None;
    for (position, message) in stream.enumerate() {
        let message = match message {
            Ok(message) => message,
            Err(source) if position == 0 => {
                return Err(RecordingError::Mcap { path, source });
            }
            Err(e) => {
                damage = Some(format!("after {position} messages: {e}"));
                break;
            }
        };
        let topic = message.channel.topic.as_str();
        *per_topic.entry(topic.to_string()).or_default() += 1;
        let bad = |why: String| RecordingError::BadMessage {
            path: path.clone(),
            topic: topic.to_string(),
            index: position,
            why,
        };
        if !matches!(
            topic,
            topics::SEQUENCE
                | topics::FRAME_INPUT
                | topics::IMAGE
                | topics::GROUND_TRUTH
                | topics::FRAME
                | topics::POSE
                | topics::KEYFRAMES
                | topics::POINTS
                | topics::LOG
                | topics::SYNC
        ) {
            continue;
        }
        let value: Value =
            serde_json::from_slice(&message.data).map_err(|e| bad(format!("not JSON: {e}")))?;
        match topic {
            topics::SEQUENCE => {
                let version = value
                    .get("format_version")
                    .and_then(Value::as_u64)
                    .ok_or_else(|| bad("no format_version".into()))?;
                if version != u64::from(RECORDING_FORMAT_VERSION) {
                    return Err(RecordingError::Version {
                        path,
                        found: version,
                        expected: RECORDING_FORMAT_VERSION,
                    });
                }
                let parsed: SequenceInfo = serde_json::from_value(value)
                    .map_err(|e| bad(format!("sequence description: {e}")))?;
                parsed
                    .camera
                    .validate()
                    .map_err(|e| bad(format!("camera: {e}")))?;
                info = Some(parsed);
            }
            topics::FRAME_INPUT => {
                let index = value
                    .get("index")
                    .and_then(Value::as_u64)
                    .and_then(|i| usize::try_from(i).ok())
                    .ok_or_else(|| bad("no frame index".into()))?;
                let timestamp_s = value
                    .get("timestamp_s")
                    .and_then(Value::as_f64)
                    .filter(|t| t.is_finite())
                    .ok_or_else(|| bad("no finite timestamp_s".into()))?;
                inputs.push((index, timestamp_s));
            }
            topics::IMAGE => {
                let data = value
                    .get("data")
                    .and_then(Value::as_str)
                    .ok_or_else(|| bad("no image data".into()))?;
                if value.get("format").and_then(Value::as_str) != Some("png") {
                    return Err(bad("image format is not png".into()));
                }
                let png = base64
                    .decode(data)
                    .map_err(|e| bad(format!("image data is not base64: {e}")))?;
                images.insert(message.sequence, png);
            }
            topics::GROUND_TRUTH => {
                let (index, pose) =
                    ground_truth_from(&value).ok_or_else(|| bad("bad ground truth".into()))?;
                ground_truth.insert(index, pose);
            }
            topics::FRAME => {
                let parsed: FrameStats =
                    serde_json::from_value(value).map_err(|e| bad(format!("frame stats: {e}")))?;
                stats.push(parsed);
            }
            topics::POSE => {
                let pose = value
                    .get("pose")
                    .and_then(pose_from)
                    .ok_or_else(|| bad("bad pose".into()))?;
                poses.insert(message.sequence, pose);
            }
            topics::KEYFRAMES => {
                keyframes = poses_from(&value).ok_or_else(|| bad("bad poses".into()))?;
            }
            topics::POINTS => {
                points = points_from(&value, &base64).map_err(bad)?;
            }
            topics::LOG => {
                let text = value.get("message").and_then(Value::as_str).unwrap_or("");
                let level = value.get("level").and_then(Value::as_u64).unwrap_or(0);
                let t = value.get("timestamp").and_then(seconds_from).unwrap_or(0.0);
                logs.push((t, u8::try_from(level).unwrap_or(0), text.to_string()));
            }
            topics::SYNC => {
                let parsed: SyncSample =
                    serde_json::from_value(value).map_err(|e| bad(format!("sync sample: {e}")))?;
                sync.push(parsed);
            }
            _ => {}
        }
    }
    let info = info.ok_or_else(|| RecordingError::NotARecording {
        path: path.clone(),
        why: format!("no {} message", topics::SEQUENCE),
    })?;
    let frames = inputs
        .iter()
        .filter_map(|&(index, timestamp_s)| {
            let seq = u32::try_from(index).ok()?;
            images.remove(&seq).map(|png| RecordedFrame {
                index,
                timestamp_s,
                png,
            })
        })
        .collect();
    for stat in &mut stats {
        stat.world_from_camera = u32::try_from(stat.index)
            .ok()
            .and_then(|seq| poses.get(&seq).copied());
    }
    Ok(Recording {
        path,
        info,
        inputs,
        frames,
        ground_truth,
        stats,
        keyframes,
        points,
        logs,
        sync,
        per_topic,
        damage,
    })
}

/// x, y, z as f32 at offsets 0, 4, 8 (what the writer writes), any stride ≥ 12.
fn points_from(
    value: &Value,
    base64: &base64::engine::GeneralPurpose,
) -> Result<Vec<Point3<f64>>, String> {
    let stride = value
        .get("point_stride")
        .and_then(Value::as_u64)
        .and_then(|s| usize::try_from(s).ok())
        .filter(|&s| s >= 12)
        .ok_or("point_stride below 12")?;
    let data = value
        .get("data")
        .and_then(Value::as_str)
        .ok_or("no point data")?;
    let bytes = base64
        .decode(data)
        .map_err(|e| format!("point data is not base64: {e}"))?;
    if bytes.len() % stride != 0 {
        return Err(format!(
            "{} bytes of points are not a multiple of the stride {stride}",
            bytes.len()
        ));
    }
    Ok(bytes
        .chunks_exact(stride)
        .map(|p| {
            let f =
                |at: usize| f64::from(f32::from_le_bytes([p[at], p[at + 1], p[at + 2], p[at + 3]]));
            Point3::new(f(0), f(4), f(8))
        })
        .collect())
}

struct RecordedFrames {
    path: PathBuf,
    frames: Vec<RecordedFrame>,
    width: u32,
    height: u32,
}

impl FrameSource for RecordedFrames {
    fn load(&self, index: usize) -> Result<GrayImage, DatasetError> {
        let frame = self
            .frames
            .get(index)
            .ok_or_else(|| DatasetError::FrameOutOfRange {
                index,
                name: self.path.display().to_string(),
                len: self.frames.len(),
            })?;
        let image = image::load_from_memory_with_format(&frame.png, image::ImageFormat::Png)
            .map_err(|source| DatasetError::ImageDecode {
                path: PathBuf::from(self.describe(index)),
                source,
            })?
            .into_luma8();
        if image.width() != self.width || image.height() != self.height {
            return Err(DatasetError::ImageSize {
                frame: self.describe(index),
                found_width: image.width(),
                found_height: image.height(),
                width: self.width,
                height: self.height,
            });
        }
        Ok(image)
    }

    fn describe(&self, index: usize) -> String {
        match self.frames.get(index) {
            Some(frame) => format!("{} frame {}", self.path.display(), frame.index),
            None => format!("{} frame #{index}", self.path.display()),
        }
    }
}

/// Replays a recording: the frames whose images it holds, with their exact timestamps, camera
/// and ground truth. A damaged file replays up to the damage, with a warning on stderr; a
/// recording that kept only some frames' images (`images_every` > 1) is refused, since SLAM on
/// a subset would not be a replay.
pub fn open_sequence(path: impl AsRef<Path>) -> Result<Sequence, RecordingError> {
    let recording = read(path)?;
    let path = recording.path.clone();
    if let Some(damage) = &recording.damage {
        eprintln!(
            "warning: {} is damaged ({damage}); replaying the {} frames before the damage",
            path.display(),
            recording.frames.len()
        );
    }
    let complete = recording.frames.len();
    let expected = match &recording.damage {
        // Inputs whose image chunk was lost with the damage are not a gap in the recording.
        Some(_) => complete,
        None => recording.inputs.len(),
    };
    if complete == 0 || complete < expected {
        return Err(RecordingError::NotReplayable {
            path,
            why: format!(
                "{} of its {} frames have their image (record with images for every frame)",
                complete,
                recording.inputs.len()
            ),
        });
    }
    // Frames must be a prefix of the inputs, in order, for the replay to be the run.
    let prefix = recording.inputs[..complete]
        .iter()
        .zip(&recording.frames)
        .all(|(input, frame)| input.0 == frame.index);
    if !prefix {
        return Err(RecordingError::NotReplayable {
            path,
            why: "its images are not the first frames it was given, in order".into(),
        });
    }
    let timestamps: Vec<f64> = recording.frames.iter().map(|f| f.timestamp_s).collect();
    let ground_truth = if recording.ground_truth.is_empty() {
        Vec::new()
    } else {
        recording
            .frames
            .iter()
            .map(|f| recording.ground_truth.get(&f.index).copied())
            .collect()
    };
    let camera = recording.info.camera;
    let source = RecordedFrames {
        path: path.clone(),
        frames: recording.frames,
        width: camera.width,
        height: camera.height,
    };
    Sequence::new(
        recording.info.name,
        camera,
        recording.info.frame_rate_hz,
        timestamps,
        ground_truth,
        Box::new(source),
    )
    .map_err(|e| RecordingError::NotReplayable {
        path,
        why: e.to_string(),
    })
}

fn open_spec(rest: &str, options: &SpecOptions) -> Result<Sequence, DatasetError> {
    if options != &SpecOptions::default() {
        return Err(DatasetError::BadSpec {
            spec: format!("mcap:{rest}"),
            why: "a recording carries its own calibration, ground truth and timestamps".into(),
        });
    }
    open_sequence(rest).map_err(|e| DatasetError::Extension {
        kind: "mcap",
        source: Box::new(e),
    })
}

/// `mcap:FILE` for [`dataset::open_spec_with`]: replays a recording.
pub const MCAP: SpecKind = SpecKind {
    name: "mcap",
    open: open_spec,
};
