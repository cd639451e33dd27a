//! The edgeslam2 pipeline in one process: [`Slam::track`] runs tracking on a frame and hands
//! its messages to local mapping, which publishes map snapshots back.
//!
//! Two ways to run local mapping:
//! * [`MappingMode::Sequential`]: each message is processed before the next frame is tracked.
//!   Deterministic (same input, same output), the mode of the tests and accuracy figures.
//! * [`MappingMode::Concurrent`]: local mapping runs on its own thread, as on the device; the
//!   tracker picks up the newest snapshot at frame boundaries and never waits for it.
//!
//! The multi-process deployment (roles pinned to cores over iceoryx2) wraps the same crates.
//!
//! [`Slam::finish`] returns the run: per-frame results, the online poses (what a flight
//! controller got), the refined trajectory (each frame re-placed on its reference keyframe's
//! final pose, as ORB-SLAM saves trajectories), the keyframe trajectory and the final map.

pub mod feature_mode;
pub mod run;

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::mpsc;
use std::thread::JoinHandle;

use arc_swap::ArcSwapOption;
use features::GrayView;
use local_ba::{LocalMapper, LocalMappingError, LocalMappingSettings};
use map::{Map, MapSnapshot, MappingInput};
use nalgebra::Isometry3;
use tracker::{RelativePose, TrackResult, Tracker, TrackerError, TrackerSettings};

/// How local mapping runs beside tracking.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MappingMode {
    Sequential,
    Concurrent,
}

impl std::str::FromStr for MappingMode {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "sequential" => Ok(Self::Sequential),
            "concurrent" => Ok(Self::Concurrent),
            other => Err(format!(
                "unknown mapping mode `{other}` (sequential, concurrent)"
            )),
        }
    }
}

#[derive(Clone, Debug)]
pub struct SlamSettings {
    pub tracker: TrackerSettings,
    pub mapping: LocalMappingSettings,
    pub mode: MappingMode,
}

#[derive(Debug, thiserror::Error)]
pub enum SlamError {
    #[error("tracking: {0}")]
    Tracker(#[from] TrackerError),
    #[error("local mapping: {0}")]
    Mapping(#[from] LocalMappingError),
    #[error("the local mapping thread stopped: {0}")]
    MappingThread(String),
}

/// One tracked frame as the run records it.
#[derive(Clone, Debug)]
pub struct FrameRecord {
    pub result: TrackResult,
    /// When `track` received the frame.
    pub received: std::time::Instant,
    /// The pose was output after the frame's own `track` call returned (the second keyframe of
    /// a background initialisation); `result.timings.total_ms` is then receipt → that output.
    pub late: bool,
}

impl FrameRecord {
    /// A record of a result returned just now.
    pub fn new(result: TrackResult) -> Self {
        Self {
            result,
            received: std::time::Instant::now(),
            late: false,
        }
    }
}

/// Gives the earlier frames `result` placed late (the second keyframe of a background
/// initialisation) their pose: in `records`, timed from receipt to now and marked late, and in
/// `relative`. Every loop that records [`TrackResult`]s calls this, or those frames stay
/// unposed in its trajectory.
pub fn place_late_frames(
    result: &TrackResult,
    records: &mut [FrameRecord],
    relative: &mut Vec<RelativePose>,
) {
    // Re-placements in a map that replaced the frames' own (supersede earlier placements).
    relative.extend(result.replaced.iter().copied());
    for (placement, world_from_camera) in &result.late {
        relative.push(*placement);
        if let Some(record) = records
            .iter_mut()
            .rev()
            .find(|r| r.result.frame_index == placement.frame_index)
        {
            record.result.world_from_camera = Some(*world_from_camera);
            record.result.timings.total_ms = record.received.elapsed().as_secs_f64() * 1e3;
            record.late = true;
            // Its own call output no pose: the pose came with a later frame, past any
            // deadline within the frame period.
            record.result.missed_deadline = true;
        }
    }
}

/// Everything a run produced.
#[derive(Debug)]
pub struct SlamRun {
    pub frames: Vec<FrameRecord>,
    /// (frame index, timestamp, world_from_camera) as output at frame time.
    pub online: Vec<(usize, f64, Isometry3<f64>)>,
    /// The same frames re-placed on their reference keyframes' final poses.
    pub refined: Vec<(usize, f64, Isometry3<f64>)>,
    /// (timestamp, world_from_camera) of the final map's keyframes.
    pub keyframes: Vec<(f64, Isometry3<f64>)>,
    pub map: Map,
    /// Maps given up after tracking was lost for good (oldest first).
    pub retired_maps: Vec<Map>,
    /// Milliseconds per local-mapping step (sequential mode: measured; concurrent: too).
    pub mapping_ms: Vec<f64>,
    /// What each local-mapping step did.
    pub mapping_steps: Vec<local_ba::StepReport>,
}

impl SlamRun {
    /// A run from its per-frame records and placements: online poses as output, frames
    /// re-placed on their reference keyframes' final poses (falling back to retired maps),
    /// keyframe trajectory. The in-process pipeline and the multi-process tracker both end here.
    pub fn assemble(
        frames: Vec<FrameRecord>,
        relative: &[RelativePose],
        map: Map,
        retired_maps: Vec<Map>,
        mapping_ms: Vec<f64>,
        mapping_steps: Vec<local_ba::StepReport>,
    ) -> Self {
        let online = frames
            .iter()
            .filter_map(|f| {
                f.result
                    .world_from_camera
                    .map(|pose| (f.result.frame_index, f.result.timestamp, pose))
            })
            .collect();
        let place = |r: &RelativePose| -> Option<Isometry3<f64>> {
            let keyframe_pose = map.keyframe_pose(r.keyframe).or_else(|| {
                retired_maps
                    .iter()
                    .rev()
                    .find_map(|m| m.keyframe_pose(r.keyframe))
            })?;
            Some((r.camera_from_keyframe * keyframe_pose).inverse())
        };
        let mut refined: Vec<(usize, f64, Isometry3<f64>)> = relative
            .iter()
            .filter_map(|r| place(r).map(|pose| (r.frame_index, r.timestamp, pose)))
            .collect();
        // A frame placed twice (re-placed after a re-initialisation) keeps its last placement.
        refined.reverse();
        refined.sort_by_key(|r| r.0);
        refined.dedup_by_key(|r| r.0);
        let keyframes = map
            .keyframes()
            .map(|kf| (kf.timestamp, kf.world_from_camera()))
            .collect();
        Self {
            frames,
            online,
            refined,
            keyframes,
            map,
            retired_maps,
            mapping_ms,
            mapping_steps,
        }
    }
}

enum Mapping {
    Sequential(Box<LocalMapper>),
    Concurrent {
        sender: Option<mpsc::Sender<MappingInput>>,
        latest: Arc<ArcSwapOption<MapSnapshot>>,
        pending: Arc<AtomicUsize>,
        abort: Arc<AtomicBool>,
        worker: Option<JoinHandle<Result<MapperOutcome, LocalMappingError>>>,
    },
}

struct MapperOutcome {
    map: Map,
    retired: Vec<Map>,
    step_ms: Vec<f64>,
    steps: Vec<local_ba::StepReport>,
}

/// Tracking plus local mapping.
pub struct Slam {
    tracker: Tracker,
    mapping: Mapping,
    frames: Vec<FrameRecord>,
    relative: Vec<RelativePose>,
    retired: Vec<Map>,
    mapping_ms: Vec<f64>,
    mapping_steps: Vec<local_ba::StepReport>,
}

impl std::fmt::Debug for Slam {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Slam")
            .field("tracker", &self.tracker)
            .field("frames", &self.frames.len())
            .finish_non_exhaustive()
    }
}

impl Slam {
    pub fn new(settings: SlamSettings) -> Result<Self, SlamError> {
        let tracker = Tracker::new(settings.tracker)?;
        let mapper = LocalMapper::with_checked_settings(settings.mapping)?;
        let mapping = match settings.mode {
            MappingMode::Sequential => Mapping::Sequential(Box::new(mapper)),
            MappingMode::Concurrent => spawn_mapper(mapper),
        };
        Ok(Self {
            tracker,
            mapping,
            frames: Vec::new(),
            relative: Vec::new(),
            retired: Vec::new(),
            mapping_ms: Vec::new(),
            mapping_steps: Vec::new(),
        })
    }

    pub fn tracker(&self) -> &Tracker {
        &self.tracker
    }

    /// Tracks one frame and feeds local mapping.
    pub fn track(
        &mut self,
        frame_index: usize,
        timestamp: f64,
        image: GrayView<'_>,
    ) -> Result<TrackResult, SlamError> {
        let received = std::time::Instant::now();
        let idle = match &self.mapping {
            Mapping::Sequential(_) => true,
            Mapping::Concurrent {
                latest, pending, ..
            } => {
                if let Some(snapshot) = latest.swap(None) {
                    self.tracker.set_snapshot(MapSnapshot::clone(&snapshot));
                }
                pending.load(Ordering::Acquire) == 0
            }
        };
        let (result, messages) = self.tracker.track(frame_index, timestamp, image, idle)?;
        for message in messages {
            self.send(message)?;
        }
        if result.keyframe_deferred
            && let Mapping::Concurrent { abort, .. } = &self.mapping
        {
            abort.store(true, Ordering::Relaxed);
        }
        if let Some(initial) = result.initial_frame {
            self.relative.push(initial);
        }
        if let Some(relative) = result.relative {
            self.relative.push(relative);
        }
        place_late_frames(&result, &mut self.frames, &mut self.relative);
        self.frames.push(FrameRecord {
            result: result.clone(),
            received,
            late: false,
        });
        Ok(result)
    }

    fn send(&mut self, message: MappingInput) -> Result<(), SlamError> {
        match &mut self.mapping {
            Mapping::Sequential(mapper) => {
                let start = std::time::Instant::now();
                let snapshot = mapper.process(message)?;
                self.mapping_ms.push(start.elapsed().as_secs_f64() * 1e3);
                self.mapping_steps.push(mapper.last_step().clone());
                if let Some(retired) = mapper.take_retired_map() {
                    self.retired.push(retired);
                }
                if let Some(snapshot) = snapshot {
                    self.tracker.set_snapshot(snapshot);
                }
                Ok(())
            }
            Mapping::Concurrent {
                sender,
                pending,
                abort,
                ..
            } => {
                if matches!(message, MappingInput::Keyframe { .. })
                    && pending.load(Ordering::Acquire) > 0
                {
                    abort.store(true, Ordering::Relaxed);
                }
                pending.fetch_add(1, Ordering::AcqRel);
                let sender = sender
                    .as_ref()
                    .ok_or_else(|| SlamError::MappingThread("already finished".into()))?;
                sender
                    .send(message)
                    .map_err(|_| SlamError::MappingThread("channel closed".into()))
            }
        }
    }

    /// Stops local mapping (after it has processed everything sent) and returns the run.
    pub fn finish(mut self) -> Result<SlamRun, SlamError> {
        let (map, mut retired, mut mapping_ms, mut steps) = match self.mapping {
            Mapping::Sequential(mapper) => {
                (mapper.map().clone(), Vec::new(), Vec::new(), Vec::new())
            }
            Mapping::Concurrent {
                ref mut sender,
                ref mut worker,
                ..
            } => {
                drop(sender.take());
                let outcome = worker
                    .take()
                    .ok_or_else(|| SlamError::MappingThread("already finished".into()))?
                    .join()
                    .map_err(|_| SlamError::MappingThread("local mapping panicked".into()))??;
                (outcome.map, outcome.retired, outcome.step_ms, outcome.steps)
            }
        };
        self.retired.append(&mut retired);
        self.mapping_ms.append(&mut mapping_ms);
        self.mapping_steps.append(&mut steps);
        Ok(SlamRun::assemble(
            self.frames,
            &self.relative,
            map,
            self.retired,
            self.mapping_ms,
            self.mapping_steps,
        ))
    }
}

fn spawn_mapper(mut mapper: LocalMapper) -> Mapping {
    let settings = mapper.settings().clone();
    let (sender, receiver) = mpsc::channel::<MappingInput>();
    let latest = Arc::new(ArcSwapOption::<MapSnapshot>::empty());
    let pending = Arc::new(AtomicUsize::new(0));
    let abort = mapper.abort_flag();
    let worker = {
        let latest = Arc::clone(&latest);
        let pending = Arc::clone(&pending);
        std::thread::Builder::new()
            .name("local_mapping".into())
            .spawn(move || {
                let mut retired = Vec::new();
                let mut step_ms = Vec::new();
                let mut steps = Vec::new();
                for message in receiver {
                    let start = std::time::Instant::now();
                    let published = mapper.process(message);
                    step_ms.push(start.elapsed().as_secs_f64() * 1e3);
                    steps.push(mapper.last_step().clone());
                    pending.fetch_sub(1, Ordering::AcqRel);
                    if let Some(map) = mapper.take_retired_map() {
                        retired.push(map);
                    }
                    if let Some(snapshot) = published? {
                        latest.store(Some(Arc::new(snapshot)));
                    }
                }
                Ok(MapperOutcome {
                    map: mapper.map().clone(),
                    retired,
                    step_ms,
                    steps,
                })
            })
    };
    match worker {
        Ok(worker) => Mapping::Concurrent {
            sender: Some(sender),
            latest,
            pending,
            abort,
            worker: Some(worker),
        },
        // Without a thread, map sequentially rather than not at all.
        Err(_) => Mapping::Sequential(Box::new(LocalMapper::new(settings))),
    }
}
