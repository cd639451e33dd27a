//! Recordings of runs as MCAP files that Foxglove opens without a plugin, and replay of a
//! recording as a [`dataset::Sequence`] (`mcap:FILE`).
//!
//! A recording holds, as JSON messages with JSON-schema schemas (`schemas/`):
//!
//! | topic | schema | what |
//! |---|---|---|
//! | `/edgeslam2/sequence` | `edgeslam2.Sequence` | name, exact camera, frame rate (first message) |
//! | `/camera/calibration` | `foxglove.CameraCalibration` | the same camera, for Foxglove |
//! | `/edgeslam2/frame_input` | `edgeslam2.FrameInput` | frame index and exact timestamp (f64) |
//! | `/camera/image` | `foxglove.CompressedImage` | the frame, lossless PNG (grey) |
//! | `/groundtruth/pose`, `/edgeslam2/groundtruth` | `foxglove.PoseInFrame`, `edgeslam2.GroundTruth` | ground truth, for viewing and exact |
//! | `/camera/pose`, `/tf` | `foxglove.PoseInFrame`, `foxglove.FrameTransform` | the tracked `world_from_camera` |
//! | `/edgeslam2/frame` | `edgeslam2.FrameStats` | tracking state, matches, latency per stage |
//! | `/map/keyframes` | `foxglove.PosesInFrame` | keyframe poses, as they grow and at the end |
//! | `/map/points` | `foxglove.PointCloud` | map points (x, y, z as f32) |
//! | `/log` | `foxglove.Log` | notes of the run |
//! | `/edgeslam2/sync` | `edgeslam2.SyncSample` | runs with an edge: bytes over the link so far, sync and loop events, per frame |
//!
//! A frame's `/edgeslam2/frame_input` and `/camera/image` messages carry the frame index as
//! their MCAP sequence number; log times are the frame timestamps in nanoseconds (clamped at 0).
//!
//! [`Recorder`] writes on a thread of its own, so the caller (the tracking loop) only clones
//! what it hands over. [`read`] reads a file linearly and stops at the first damage (a
//! truncated or corrupted file) with [`Recording::damage`] saying where; [`open_sequence`]
//! replays the frames read up to there.

mod error;
mod messages;
mod reader;
mod writer;

pub use error::RecordingError;
pub use messages::{FrameStats, LogLevel, SequenceInfo, SyncSample};
pub use reader::{MCAP, RecordedFrame, Recording, open_sequence, read};
pub use writer::{RecordOptions, Recorder, RecordingSummary};

/// Version of the project channels' layout, in `edgeslam2.Sequence`; a recording of another
/// version is refused by [`read`].
pub const RECORDING_FORMAT_VERSION: u32 = 1;

/// Topics and schemas, shared by the writer and the reader.
pub mod topics {
    pub const SEQUENCE: &str = "/edgeslam2/sequence";
    pub const CALIBRATION: &str = "/camera/calibration";
    pub const FRAME_INPUT: &str = "/edgeslam2/frame_input";
    pub const IMAGE: &str = "/camera/image";
    pub const GROUND_TRUTH_POSE: &str = "/groundtruth/pose";
    pub const GROUND_TRUTH: &str = "/edgeslam2/groundtruth";
    pub const POSE: &str = "/camera/pose";
    pub const TF: &str = "/tf";
    pub const FRAME: &str = "/edgeslam2/frame";
    pub const KEYFRAMES: &str = "/map/keyframes";
    pub const POINTS: &str = "/map/points";
    pub const LOG: &str = "/log";
    pub const SYNC: &str = "/edgeslam2/sync";
}

/// `(schema name, JSON schema)` of every schema a recording uses.
pub const SCHEMAS: &[(&str, &str)] = &[
    (
        "edgeslam2.Sequence",
        include_str!("../schemas/edgeslam2.Sequence.json"),
    ),
    (
        "edgeslam2.FrameInput",
        include_str!("../schemas/edgeslam2.FrameInput.json"),
    ),
    (
        "edgeslam2.GroundTruth",
        include_str!("../schemas/edgeslam2.GroundTruth.json"),
    ),
    (
        "edgeslam2.FrameStats",
        include_str!("../schemas/edgeslam2.FrameStats.json"),
    ),
    (
        "edgeslam2.SyncSample",
        include_str!("../schemas/edgeslam2.SyncSample.json"),
    ),
    (
        "foxglove.CameraCalibration",
        include_str!("../schemas/foxglove.CameraCalibration.json"),
    ),
    (
        "foxglove.CompressedImage",
        include_str!("../schemas/foxglove.CompressedImage.json"),
    ),
    (
        "foxglove.FrameTransform",
        include_str!("../schemas/foxglove.FrameTransform.json"),
    ),
    ("foxglove.Log", include_str!("../schemas/foxglove.Log.json")),
    (
        "foxglove.PointCloud",
        include_str!("../schemas/foxglove.PointCloud.json"),
    ),
    (
        "foxglove.PoseInFrame",
        include_str!("../schemas/foxglove.PoseInFrame.json"),
    ),
    (
        "foxglove.PosesInFrame",
        include_str!("../schemas/foxglove.PosesInFrame.json"),
    ),
];

/// Topic → schema name.
pub const CHANNELS: &[(&str, &str)] = &[
    (topics::SEQUENCE, "edgeslam2.Sequence"),
    (topics::CALIBRATION, "foxglove.CameraCalibration"),
    (topics::FRAME_INPUT, "edgeslam2.FrameInput"),
    (topics::IMAGE, "foxglove.CompressedImage"),
    (topics::GROUND_TRUTH_POSE, "foxglove.PoseInFrame"),
    (topics::GROUND_TRUTH, "edgeslam2.GroundTruth"),
    (topics::POSE, "foxglove.PoseInFrame"),
    (topics::TF, "foxglove.FrameTransform"),
    (topics::FRAME, "edgeslam2.FrameStats"),
    (topics::KEYFRAMES, "foxglove.PosesInFrame"),
    (topics::POINTS, "foxglove.PointCloud"),
    (topics::LOG, "foxglove.Log"),
    (topics::SYNC, "edgeslam2.SyncSample"),
];
