//! What the viewer shows, independent of where it comes from: one [`RunData`] per source, with
//! one [`AgentRun`] per agent (a recording of `mobile run` has one; an edge serves several).

use geometry::PinholeCamera;
use nalgebra::{Isometry3, Point3};

/// The agent a piece of data belongs to (the edge's agent id; 0 for a single mobile).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct AgentId(pub u32);

/// A pose at a time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StampedPose {
    pub timestamp_s: f64,
    pub world_from_camera: Isometry3<f64>,
}

/// A keyframe as tracking made it: when, and its pose at that time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Keyframe {
    pub created_s: f64,
    pub world_from_camera: Isometry3<f64>,
}

/// One agent's run.
#[derive(Debug, Clone, PartialEq)]
pub struct AgentRun {
    pub agent: AgentId,
    /// Tracked poses as output at frame time, in the estimate's own (SLAM) frame.
    pub estimate: Vec<StampedPose>,
    /// Ground truth, in its own frame (empty when the source has none).
    pub ground_truth: Vec<StampedPose>,
    /// Keyframes in order of creation, at their pose when made.
    pub keyframes: Vec<Keyframe>,
    /// The final map's keyframes (refined by bundle adjustment), shown from `final_at_s` on.
    pub final_keyframes: Vec<Isometry3<f64>>,
    /// The map points (a recording of `mobile run` holds the final map, written at its end).
    pub points: Vec<Point3<f64>>,
    /// When `final_keyframes` and `points` were recorded (the end of the run).
    pub final_at_s: f64,
    /// Tracking latency per frame: (timestamp, ms).
    pub latency_ms: Vec<(f64, f64)>,
    /// Tracking state per frame: (timestamp, state name, tracked points).
    pub states: Vec<(f64, String, usize)>,
}

impl AgentRun {
    pub fn new(agent: AgentId) -> Self {
        Self {
            agent,
            estimate: Vec::new(),
            ground_truth: Vec::new(),
            keyframes: Vec::new(),
            final_keyframes: Vec::new(),
            points: Vec::new(),
            final_at_s: f64::INFINITY,
            latency_ms: Vec::new(),
            states: Vec::new(),
        }
    }
}

/// A camera frame whose image the source holds (PNG bytes, decoded when shown).
#[derive(Debug, Clone, PartialEq)]
pub struct FrameImage {
    pub agent: AgentId,
    pub index: usize,
    pub timestamp_s: f64,
    pub png: Vec<u8>,
}

/// Something that happened at a time (a log line, a map sync, a loop closure).
#[derive(Debug, Clone, PartialEq)]
pub struct Event {
    pub timestamp_s: f64,
    pub agent: Option<AgentId>,
    pub text: String,
}

/// Bytes per second over the link at a time, per direction.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BandwidthSample {
    pub timestamp_s: f64,
    pub agent: AgentId,
    pub up_bytes_per_s: f64,
    pub down_bytes_per_s: f64,
}

/// Everything a source has given so far.
#[derive(Debug, Clone, PartialEq)]
pub struct RunData {
    /// What is shown (sequence name, file).
    pub title: String,
    pub camera: Option<PinholeCamera>,
    pub agents: Vec<AgentRun>,
    /// Frames with images, in time order.
    pub frames: Vec<FrameImage>,
    /// Seconds between frames (from the frame rate, else from the timestamps).
    pub frame_period_s: f64,
    pub logs: Vec<Event>,
    /// `None`: the source does not carry this channel (shown as "not recorded").
    pub sync_events: Option<Vec<Event>>,
    pub loop_events: Option<Vec<Event>>,
    pub bandwidth: Option<Vec<BandwidthSample>>,
    /// Problems worth telling the user (a damaged file, no ground truth, …).
    pub warnings: Vec<String>,
}

impl RunData {
    pub fn empty(title: impl Into<String>) -> Self {
        Self {
            title: title.into(),
            camera: None,
            agents: Vec::new(),
            frames: Vec::new(),
            frame_period_s: 1.0 / 30.0,
            logs: Vec::new(),
            sync_events: None,
            loop_events: None,
            bandwidth: None,
            warnings: Vec::new(),
        }
    }

    /// First and last time of anything timed (0..0 when there is nothing).
    pub fn time_range(&self) -> (f64, f64) {
        let mut range: Option<(f64, f64)> = None;
        let mut add = |t: f64| {
            if t.is_finite() {
                range = Some(match range {
                    Some((lo, hi)) => (lo.min(t), hi.max(t)),
                    None => (t, t),
                });
            }
        };
        for agent in &self.agents {
            agent.estimate.iter().for_each(|p| add(p.timestamp_s));
            agent.ground_truth.iter().for_each(|p| add(p.timestamp_s));
            agent.latency_ms.iter().for_each(|&(t, _)| add(t));
            add(agent.final_at_s);
        }
        self.frames.iter().for_each(|f| add(f.timestamp_s));
        range.unwrap_or((0.0, 0.0))
    }

    /// The latest frame image of `agent` at or before `t`, if it is at most two frame periods
    /// old (an older image would not be "the current frame").
    pub fn frame_at(&self, agent: AgentId, t: f64) -> Option<&FrameImage> {
        let end = self.frames.partition_point(|f| f.timestamp_s <= t);
        self.frames[..end]
            .iter()
            .rev()
            .find(|f| f.agent == agent)
            .filter(|f| t - f.timestamp_s <= 2.0 * self.frame_period_s + 1e-9)
    }

    /// How many map points in all.
    pub fn point_count(&self) -> usize {
        self.agents.iter().map(|a| a.points.len()).sum()
    }
}
