//! Where the viewer's data comes from: one interface, [`ViewerSource`], for a recording (now)
//! and for live runs (to come).
//!
//! # Live sources (the plug-in point)
//!
//! A live source implements the same trait and appends to its [`RunData`] in
//! [`ViewerSource::poll`], which the viewer calls once per rendered frame:
//!
//! * **a running mobile, device-local (iceoryx2)**: subscribe to the tracker's per-frame results
//!   and the local map's keyframe/point updates (the services the `runtime` crate's roles
//!   publish), push each into [`AgentRun::estimate`], [`AgentRun::latency_ms`],
//!   [`AgentRun::keyframes`] and [`AgentRun::points`] of agent 0;
//! * **an edge (zenoh)**: subscribe to the edge's per-agent map and acknowledgement topics; one
//!   [`AgentRun`] per agent id (the viewer colours each agent in its own colour), sync
//!   messages into [`RunData::sync_events`] and their byte counts into [`RunData::bandwidth`],
//!   loop closures into [`RunData::loop_events`].
//!
//! `poll` must not block (drain what has arrived, return); a live source returns `true` from
//! [`ViewerSource::is_live`] so that the viewer follows the newest time unless the user scrubs
//! back.

use std::path::{Path, PathBuf};

use nalgebra::Isometry3;

use crate::model::{
    AgentId, AgentRun, BandwidthSample, Event, FrameImage, Keyframe, RunData, StampedPose,
};

/// A source of run data for the viewer.
pub trait ViewerSource {
    /// What is shown in the title bar (e.g. `recording out/run.mcap`).
    fn describe(&self) -> String;
    /// Takes in what has arrived since the last call, without blocking; `true` when the data
    /// changed. A recording is read whole when opened and never changes.
    fn poll(&mut self) -> bool;
    /// Everything given so far.
    fn data(&self) -> &RunData;
    /// A live source's data grows while it is shown.
    fn is_live(&self) -> bool;
}

/// Why a source could not be opened.
#[derive(Debug, thiserror::Error)]
pub enum SourceError {
    #[error("{}: no such file", path.display())]
    Missing { path: PathBuf },
    #[error("cannot open the recording {}: {source}", path.display())]
    Recording {
        path: PathBuf,
        #[source]
        source: recording::RecordingError,
    },
}

/// A recording of a run (`mobile run` writes `OUT/run.mcap`), read whole through
/// [`recording::read`]. A damaged file gives what was read before the damage and a warning.
pub struct RecordingSource {
    path: PathBuf,
    data: RunData,
}

impl RecordingSource {
    pub fn open(path: impl AsRef<Path>) -> Result<Self, SourceError> {
        let path = path.as_ref().to_path_buf();
        if !path.exists() {
            return Err(SourceError::Missing { path });
        }
        let recording = recording::read(&path).map_err(|source| SourceError::Recording {
            path: path.clone(),
            source,
        })?;
        Ok(Self {
            data: run_data(&recording),
            path,
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }
}

impl ViewerSource for RecordingSource {
    fn describe(&self) -> String {
        format!("recording {}", self.path.display())
    }

    fn poll(&mut self) -> bool {
        false
    }

    fn data(&self) -> &RunData {
        &self.data
    }

    fn is_live(&self) -> bool {
        false
    }
}

/// A source that holds data given to it (tests, benches, and a base for live sources).
pub struct StaticSource {
    pub description: String,
    pub data: RunData,
}

impl ViewerSource for StaticSource {
    fn describe(&self) -> String {
        self.description.clone()
    }

    fn poll(&mut self) -> bool {
        false
    }

    fn data(&self) -> &RunData {
        &self.data
    }

    fn is_live(&self) -> bool {
        false
    }
}

/// Bandwidth (the byte counters' rate between consecutive samples) and the events of a
/// recording's `/edgeslam2/sync` samples.
fn sync_series(
    samples: &[recording::SyncSample],
    agent: AgentId,
) -> (Vec<BandwidthSample>, Vec<Event>, Vec<Event>) {
    let mut bandwidth = Vec::new();
    let mut sync_events = Vec::new();
    let mut loop_events = Vec::new();
    for pair in samples.windows(2) {
        let (a, b) = (&pair[0], &pair[1]);
        let dt = b.timestamp_s - a.timestamp_s;
        if dt > 0.0 && dt.is_finite() {
            bandwidth.push(BandwidthSample {
                timestamp_s: b.timestamp_s,
                agent,
                up_bytes_per_s: b.bytes_up.saturating_sub(a.bytes_up) as f64 / dt,
                down_bytes_per_s: b.bytes_down.saturating_sub(a.bytes_down) as f64 / dt,
            });
        }
    }
    for sample in samples {
        let event = |text: &String| Event {
            timestamp_s: sample.timestamp_s,
            agent: Some(agent),
            text: text.clone(),
        };
        sync_events.extend(sample.sync_events.iter().map(event));
        loop_events.extend(sample.loop_events.iter().map(event));
    }
    (bandwidth, sync_events, loop_events)
}

/// The viewer's picture of a recording (one agent: `mobile run` records one).
pub fn run_data(recording: &recording::Recording) -> RunData {
    let agent_id = AgentId(0);
    let mut data = RunData::empty(recording.info.name.clone());
    data.camera = Some(recording.info.camera);
    data.frame_period_s = recording
        .info
        .frame_rate_hz
        .filter(|hz| hz.is_finite() && *hz > 0.0)
        .map(|hz| 1.0 / hz)
        .or_else(|| median_step(recording.inputs.iter().map(|&(_, t)| t)))
        .unwrap_or(1.0 / 30.0);

    let mut agent = AgentRun::new(agent_id);
    let timestamps: std::collections::BTreeMap<usize, f64> =
        recording.inputs.iter().copied().collect();
    for stat in &recording.stats {
        agent.latency_ms.push((stat.timestamp_s, stat.latency_ms));
        agent
            .states
            .push((stat.timestamp_s, stat.state.clone(), stat.tracked_points));
        if let Some(pose) = stat.world_from_camera {
            agent.estimate.push(StampedPose {
                timestamp_s: stat.timestamp_s,
                world_from_camera: pose,
            });
            if stat.keyframe.is_some() {
                agent.keyframes.push(Keyframe {
                    created_s: stat.timestamp_s,
                    world_from_camera: pose,
                });
            }
        }
    }
    agent.ground_truth = recording
        .ground_truth
        .iter()
        .filter_map(|(index, pose)| {
            timestamps.get(index).map(|&t| StampedPose {
                timestamp_s: t,
                world_from_camera: *pose,
            })
        })
        .collect();
    agent.final_keyframes = recording.keyframes.clone();
    agent.points = recording.points.clone();
    // The final map is written after the last frame; with no frames, at time 0.
    agent.final_at_s = recording
        .stats
        .last()
        .map(|s| s.timestamp_s)
        .or_else(|| recording.inputs.last().map(|&(_, t)| t))
        .unwrap_or(0.0);
    data.frames = recording
        .frames
        .iter()
        .map(|f| FrameImage {
            agent: agent_id,
            index: f.index,
            timestamp_s: f.timestamp_s,
            png: f.png.clone(),
        })
        .collect();
    data.frames
        .sort_by(|a, b| a.timestamp_s.total_cmp(&b.timestamp_s));
    data.logs = recording
        .logs
        .iter()
        .map(|(t, _level, text)| Event {
            timestamp_s: *t,
            agent: Some(agent_id),
            text: text.clone(),
        })
        .collect();
    // Only runs with an edge record `/edgeslam2/sync`; without it the sync, loop and
    // bandwidth rows stay None ("not recorded"), never an empty series.
    if !recording.sync.is_empty() {
        let (bandwidth, sync_events, loop_events) = sync_series(&recording.sync, agent_id);
        data.bandwidth = Some(bandwidth);
        data.sync_events = Some(sync_events);
        data.loop_events = Some(loop_events);
    }
    if let Some(damage) = &recording.damage {
        data.warnings.push(format!(
            "the file is damaged ({damage}): showing the {} frames read before the damage",
            recording.stats.len()
        ));
    }
    if agent.ground_truth.is_empty() {
        data.warnings.push(
            "no ground truth in the recording: the estimate is shown in its own frame".into(),
        );
    }
    if recording.points.is_empty() {
        data.warnings
            .push("no map points in the recording (they are written at the end of a run)".into());
    }
    if agent.estimate.is_empty() {
        data.warnings
            .push("no tracked pose in the recording".into());
    }
    data.agents.push(agent);
    data
}

fn median_step(times: impl Iterator<Item = f64>) -> Option<f64> {
    let times: Vec<f64> = times.collect();
    let mut steps: Vec<f64> = times
        .windows(2)
        .map(|w| w[1] - w[0])
        .filter(|d| d.is_finite() && *d > 0.0)
        .collect();
    if steps.is_empty() {
        return None;
    }
    steps.sort_by(f64::total_cmp);
    Some(steps[steps.len() / 2])
}

/// `world_from_camera` of the pose at or before `t` (the latest one), if any.
pub fn pose_at(poses: &[StampedPose], t: f64) -> Option<Isometry3<f64>> {
    let end = poses.partition_point(|p| p.timestamp_s <= t);
    end.checked_sub(1).map(|i| poses[i].world_from_camera)
}
