//! `mobile run --record`: the run as an MCAP recording (see the `recording` crate), fed from
//! the tracking loop's progress callback; the writer runs on its own thread.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use recording::{FrameStats, LogLevel, RecordOptions, Recorder, RecordingSummary, SequenceInfo};

/// Where to record: `--record FILE`, `--record off`, or by default `OUT/run.mcap`.
pub fn path(record: Option<&str>, out: &Path) -> Option<PathBuf> {
    match record {
        Some("off") => None,
        Some(file) => Some(PathBuf::from(file)),
        None => Some(out.join("run.mcap")),
    }
}

/// A recording in progress. A failure of the recorder stops the recording (with the error kept
/// for the end of the run), never the run.
pub struct RunRecorder {
    recorder: Option<Recorder>,
    error: Option<anyhow::Error>,
    keyframes: Vec<nalgebra::Isometry3<f64>>,
}

impl RunRecorder {
    pub fn create(path: &Path, sequence: &dataset::Sequence, images_every: usize) -> Result<Self> {
        let info = SequenceInfo {
            name: sequence.name.clone(),
            camera: sequence.camera,
            frame_rate_hz: sequence.frame_rate_hz,
        };
        let options = RecordOptions {
            images_every,
            ..RecordOptions::default()
        };
        let recorder = Recorder::create(path, &info, options)
            .with_context(|| format!("starting the recording {}", path.display()))?;
        Ok(Self {
            recorder: Some(recorder),
            error: None,
            keyframes: Vec::new(),
        })
    }

    /// One frame and what tracking made of it.
    pub fn frame(
        &mut self,
        sequence: &dataset::Sequence,
        frame: &dataset::Frame,
        result: &tracker::TrackResult,
    ) {
        let t = &result.timings;
        let stats = FrameStats {
            index: frame.index,
            timestamp_s: frame.timestamp,
            state: result.state.as_str().to_string(),
            tracked_points: result.tracked_points,
            features: result.features,
            keyframe: result.keyframe.map(|k| k.0),
            map_epoch: result.map_epoch,
            latency_ms: t.total_ms,
            stages_ms: [
                ("extraction", t.extraction_ms),
                ("matching", t.matching_ms),
                ("pose_estimation", t.pose_estimation_ms),
                ("pose_optimisation", t.pose_optimisation_ms),
            ]
            .into_iter()
            .map(|(k, v)| (k.to_string(), v))
            .collect(),
            world_from_camera: result.world_from_camera,
        };
        let new_keyframe = match (result.keyframe, result.world_from_camera) {
            (Some(_), Some(pose)) => Some(pose),
            _ => None,
        };
        self.frame_stats(sequence, frame, stats, new_keyframe, result.note.clone());
    }

    /// One frame with its statistics, whichever tracker made them; `new_keyframe` is the pose
    /// of the keyframe made from it (the recording's keyframe list grows by it).
    pub fn frame_stats(
        &mut self,
        sequence: &dataset::Sequence,
        frame: &dataset::Frame,
        stats: FrameStats,
        new_keyframe: Option<nalgebra::Isometry3<f64>>,
        note: Option<String>,
    ) {
        let ground_truth = sequence.ground_truth.get(frame.index).copied().flatten();
        if let Some(pose) = new_keyframe {
            self.keyframes.push(pose);
        }
        let keyframes = new_keyframe.map(|_| self.keyframes.clone());
        self.with(|r| {
            r.frame(frame.index, frame.timestamp, &frame.image, ground_truth)?;
            r.stats(stats)?;
            if let Some(poses) = keyframes {
                r.keyframes(frame.timestamp, poses)?;
            }
            if let Some(note) = note {
                r.log(frame.timestamp, LogLevel::Info, note)?;
            }
            Ok(())
        });
    }

    /// The final map (refined keyframe poses and points), the frame errors, and the summary.
    pub fn finish(
        self,
        run: &slam::SlamRun,
        errors: &[slam::run::FrameError],
    ) -> Result<Option<RecordingSummary>> {
        let end = run.online.last().map_or(0.0, |&(_, t, _)| t);
        let keyframes: Vec<_> = run.keyframes.iter().map(|&(_, pose)| pose).collect();
        let points: Vec<_> = run.map.points().map(|p| p.position).collect();
        let messages: Vec<String> = errors
            .iter()
            .map(|e| format!("frame {}: {}", e.index, e.error))
            .collect();
        self.finish_with(end, keyframes, points, messages)
    }

    /// Ends the recording with the final keyframe poses, map points and error messages at
    /// time `end` (s), and returns its summary.
    pub fn finish_with(
        mut self,
        end: f64,
        keyframes: Vec<nalgebra::Isometry3<f64>>,
        points: Vec<nalgebra::Point3<f64>>,
        messages: Vec<String>,
    ) -> Result<Option<RecordingSummary>> {
        self.with(|r| {
            r.keyframes(end, keyframes)?;
            r.points(end, points)?;
            for message in messages {
                r.log(end, LogLevel::Error, message)?;
            }
            Ok(())
        });
        let summary = match self.recorder.take() {
            Some(recorder) => match recorder.finish() {
                Ok(summary) => Some(summary),
                Err(e) => {
                    self.error.get_or_insert(e.into());
                    None
                }
            },
            None => None,
        };
        match self.error {
            Some(e) => Err(e.context("the recording stopped")),
            None => Ok(summary),
        }
    }

    /// The link to the edge after a frame (runs with `--edge`).
    pub fn sync(&mut self, sample: recording::SyncSample) {
        self.with(|r| r.sync(sample));
    }

    fn with(&mut self, f: impl FnOnce(&mut Recorder) -> Result<(), recording::RecordingError>) {
        if let Some(recorder) = self.recorder.as_mut()
            && let Err(e) = f(recorder)
        {
            self.error = Some(e.into());
            self.recorder = None;
        }
    }
}

/// The line `mobile run` prints about its recording.
pub fn summary_line(r: &RecordingSummary) -> String {
    format!(
        "recording           {} ({:.1} MB, {} messages{})",
        r.path.display(),
        r.bytes as f64 / 1e6,
        r.messages,
        r.mb_per_minute()
            .map_or(String::new(), |m| format!(", {m:.0} MB per minute"))
    )
}
