//! The tracking state machine (ORB-SLAM's `Tracking`), reading the map only through snapshots.

use std::collections::{BTreeMap, BTreeSet};
use std::sync::Arc;
use std::time::Instant;

use features::{FeatureError, GrayView, OrbConfig, OrbExtractor};
use geometry::PinholeCamera;
use map::{
    Keyframe, KeyframeFeatures, KeyframeId, MapPointId, MapSnapshot, MappingInput, PointStatistics,
};
use multiview::{InitSettings, PoseObservation, PoseOptimizationSettings, sigma2_of_octave};
use nalgebra::Isometry3;

use crate::frame::Frame;
use crate::init_worker::{Decided, InitWorker, PickUp, WorkerPlacement};
use crate::initializer::{InitOutcome, InitQualityGate, InitialMap, Initializer};
use crate::relocalization;
use crate::search::{
    ImageBounds, LocalPointQuery, in_frustum, search_keyframe_by_descriptor, search_last_frame,
    search_local_points,
};

/// Smallest parallax (the 50th-largest over the triangulated points, as ORB-SLAM measures it)
/// of an accepted initial pair. ORB-SLAM uses 1°; with the H/F motions compared on the same
/// inliers by Sampson error (multiview), 0.5° initialises earlier without bad maps: KITTI 07
/// first tracked frame 5 → 3 (ATE 0.258 → 0.278 m), ICL-NUIM kt3 35 → 25 (0.011 → 0.015 m),
/// synthetic warehouse loop 2 → 1 (0.206 → 0.194 % of the path), KITTI 06 unchanged.
pub const INIT_MIN_PARALLAX_DEG: f64 = 0.5;
/// Until the map is initialised, frames are extracted with this many times the configured
/// feature count: the initialisation search only matches level-0 features (ORB-SLAM's
/// `mpIniORBextractor` uses 2 × nFeatures for monocular).
const INIT_FEATURE_FACTOR: usize = 2;
/// Search radius (px at level 0) for the motion-model projection search (ORB-SLAM: 15 for
/// monocular), doubled once when too few matches are found.
const MOTION_MODEL_RADIUS: f64 = 15.0;
/// Matches needed before / inliers after pose optimisation when tracking from the last frame
/// (ORB-SLAM: 20 and 10).
const MOTION_MODEL_MIN_MATCHES: usize = 20;
const MIN_POSE_INLIERS: usize = 10;
/// Reference-keyframe tracking: descriptor ratio and matches needed (ORB-SLAM: 0.7 and 15).
const REFERENCE_RATIO: f32 = 0.7;
const REFERENCE_MIN_MATCHES: usize = 15;
/// Local-map search: ratio (0.8), radius factor (1, or 3 just after relocalisation).
const LOCAL_MAP_RATIO: f32 = 0.8;
const LOCAL_MAP_RADIUS: f64 = 1.0;
const LOCAL_MAP_RADIUS_AFTER_RELOCALISATION: f64 = 3.0;
/// Inliers required after tracking the local map (ORB-SLAM: 30, or 50 within a second of a
/// relocalisation).
const LOCAL_MAP_MIN_INLIERS: usize = 30;
const LOCAL_MAP_MIN_INLIERS_AFTER_RELOCALISATION: usize = 50;
/// At most this many keyframes form the local map (ORB-SLAM: 80), each adding its 10 best
/// covisible neighbours.
const MAX_LOCAL_KEYFRAMES: usize = 80;
const LOCAL_NEIGHBOURS: usize = 10;
/// Keyframe decision (ORB-SLAM, monocular): a new keyframe when the frame tracks fewer than 90 %
/// of the reference keyframe's well-observed points and more than 15 in all.
const KEYFRAME_REFERENCE_RATIO: f64 = 0.9;
const KEYFRAME_MIN_INLIERS: usize = 15;
/// No keyframe this many frames after a relocalisation, while the relocalised pose proves
/// itself at the raised inlier threshold. ORB-SLAM waits a whole second (`mMaxFrames`); on the
/// synthetic warehouse loop at 30 Hz the relocalised view leaves the mapped area before that
/// (tracked points 317 -> 56 in 11 frames, then 16 frames lost again), and 5 frames give
/// five consecutive confirmations of the pose.
const KEYFRAME_HOLDOFF_AFTER_RELOCALISATION: usize = 5;
/// Tracking lost with a map of more keyframes than this goes to RECENTLY_LOST (relocalise);
/// a smaller map is thrown away and initialisation starts over (ORB-SLAM3: 10).
const MIN_KEYFRAMES_TO_KEEP_MAP: usize = 10;
/// How long RECENTLY_LOST tries to relocalise before the map is given up (ORB-SLAM3: 5 s).
const RECENTLY_LOST_SECONDS: f64 = 5.0;
/// The initial map is checked against a wider baseline (see [`InitCheck`]) once a tracked frame
/// is this many times as far from the first keyframe as the second keyframe is…
const INIT_CHECK_BASELINE_FACTOR: f64 = 3.0;
/// …or, at the latest, this many seconds after initialisation; each confirmation of a
/// disagreement waits for twice the baseline and another such period. The first check gives up
/// after this many two-view attempts that refuse (each costs an initialisation attempt, ~8 ms);
/// a confirmation is sought on every frame until its period is over.
const INIT_CHECK_SECONDS: f64 = 1.0;
const INIT_CHECK_MAX_ATTEMPTS: usize = 4;
/// A frame re-placed in the replacing map needs this many inliers (the local-map threshold).
const REPLACE_MIN_INLIERS: usize = LOCAL_MAP_MIN_INLIERS;

/// Checking the initial map against the next frames: once tracking has moved well beyond the
/// initial pair, the first keyframe and the current frame are reconstructed again from their
/// own matches (two-view, no map involved). A short-baseline pair can give a map that tracks
/// well and is wrong (a tilted translation, points at the wrong depths: the yard figure-eight
/// of issue 20 starts at 14-27 m error and local BA takes seconds to undo it); the wider pair
/// shows it. When the tracked motion disagrees with the wider pair's beyond the latter's
/// uncertainty, the map is re-initialised from the wider pair and the frames tracked so far
/// are re-placed in it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct InitCheck {
    /// Re-initialise when the translation directions disagree by more than this many standard
    /// deviations of the wider pair's direction (1 px noise)…
    pub sigmas: f64,
    /// …and by more than this many degrees…
    pub min_direction_deg: f64,
    /// …in this many consecutive checks, each at twice the baseline of the one before. A wider
    /// pair can be wrong too (KITTI 07 with 2200 features: frames 0-10 give a translation 20°
    /// off, where the tracked map was within 3°; the epipolar scores of the two motions on the
    /// same matches were within 2 %, on the yard figure-eight of seed 3 too, so they cannot
    /// tell); a second, wider pair that disagrees with the map as well is the evidence.
    pub confirmations: usize,
}

impl Default for InitCheck {
    fn default() -> Self {
        Self {
            sigmas: 3.0,
            min_direction_deg: 2.0,
            confirmations: 2,
        }
    }
}

/// The young map under [`InitCheck`].
#[derive(Clone, Debug)]
struct Probation {
    first_keyframe: KeyframeId,
    /// Baseline of the initial pair (map units).
    baseline: f64,
    direction_std_deg: f64,
    /// Frame index of the second keyframe.
    since: usize,
    /// Frames tracked since (the second keyframe first), with their inlier matches.
    frames: Vec<Frame>,
    attempts: usize,
    /// Checks so far that found the map inconsistent, and the baseline factor and the seconds
    /// after initialisation of the next check.
    strikes: usize,
    next_factor: f64,
    next_seconds: f64,
}

/// An initial-map check whose reconstruction runs on another thread.
struct CheckJob {
    check: DueCheck,
    /// The checked frame (the second keyframe if the check re-initialises).
    frame: Frame,
    handle: std::thread::JoinHandle<Result<InitialMap, InitOutcome>>,
}

/// What a due [`InitCheck`] compares its reconstruction with.
struct DueCheck {
    first_kf: Keyframe,
    /// The tracked motion from the first keyframe to the checked frame.
    camera_from_first: Isometry3<f64>,
    baseline: f64,
    overdue: bool,
}

/// ORB-SLAM's tracking states.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TrackingState {
    NotInitialised,
    Ok,
    RecentlyLost,
    Lost,
}

impl TrackingState {
    pub fn as_str(&self) -> &'static str {
        match self {
            Self::NotInitialised => "NOT_INITIALISED",
            Self::Ok => "OK",
            Self::RecentlyLost => "RECENTLY_LOST",
            Self::Lost => "LOST",
        }
    }
}

/// Tracker configuration.
#[derive(Clone, Debug)]
pub struct TrackerSettings {
    pub camera: PinholeCamera,
    pub orb: OrbConfig,
    /// Hamming thresholds of the motion-model, reference-keyframe and local-map searches
    /// (ORB-SLAM's `TH_HIGH` / `TH_LOW` by default; `features::adaptive` may tighten them).
    /// Initialisation and relocalisation keep ORB-SLAM's constants.
    pub match_distances: features::MatchDistances,
    /// Frames per second of the input; a keyframe is forced at least this often.
    pub frame_rate_hz: f64,
    pub init: InitSettings,
    /// What the initial map must show on top of the two-view geometry's checks.
    pub init_gate: InitQualityGate,
    pub pose_optimization: PoseOptimizationSettings,
    /// Initialise beside tracking: until the map exists, a worker thread extracts each frame
    /// (with the initialisation extractor) and runs the two-view attempt; the tracking thread
    /// only copies the image to it and picks up its decision at the next frame, so every
    /// decision is the one inline initialisation makes (same frames, same map) and neither the
    /// doubled extraction nor the attempt runs on the tracking thread. The second keyframe's
    /// pose is then reported late (in [`TrackResult::late`]). Off: each frame extracts and
    /// attempts inline.
    pub background_init: bool,
    /// With `background_init`: pick the worker's decision up only when it is ready (never wait
    /// on the frame budget). A frame arriving while the worker is still busy is left out of
    /// initialisation; when the worker keeps up with the frame rate (real-time input) the
    /// decisions are those of waiting. Off: wait for it (deterministic for unpaced input).
    pub init_without_waiting: bool,
    /// Relocalisation candidates by bag of words (the embedded default vocabulary), as ORB-SLAM;
    /// off: every keyframe is matched by brute force.
    pub bow_relocalisation: bool,
    /// Check the initial map against the next frames and re-initialise when they disagree (on
    /// by default; `None` switches it off).
    pub init_check: Option<InitCheck>,
    /// A frame whose pose takes longer than this (image in → pose out) is marked
    /// [`TrackResult::missed_deadline`]: for the device's control loop it is a late update.
    pub deadline_ms: f64,
}

/// The default [`TrackerSettings::deadline_ms`]: the per-frame budget of issue 23 (tracking
/// p99 ≤ 10 ms), a third of a 30 Hz frame period.
pub const DEFAULT_DEADLINE_MS: f64 = 10.0;

impl TrackerSettings {
    pub fn new(camera: PinholeCamera, frame_rate_hz: f64) -> Self {
        Self {
            camera,
            orb: OrbConfig::default(),
            match_distances: features::MatchDistances::default(),
            frame_rate_hz,
            init: InitSettings {
                min_parallax_deg: INIT_MIN_PARALLAX_DEG,
                ..InitSettings::default()
            },
            init_gate: InitQualityGate::default(),
            pose_optimization: PoseOptimizationSettings::default(),
            background_init: false,
            init_without_waiting: false,
            bow_relocalisation: true,
            init_check: Some(InitCheck::default()),
            deadline_ms: DEFAULT_DEADLINE_MS,
        }
    }
}

/// Milliseconds per stage of one frame (the paper's Fig. 11 breakdown).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StageTimings {
    pub extraction_ms: f64,
    pub matching_ms: f64,
    pub pose_estimation_ms: f64,
    pub pose_optimisation_ms: f64,
    /// Image in → pose out.
    pub total_ms: f64,
    /// Parts of the stages above, for telling which work makes a slow frame (issue 23):
    /// local-map update and projection search (part of `matching_ms`).
    pub local_map_ms: f64,
    /// Two-view initialisation on this thread: preparing and (inline) solving an attempt, or
    /// joining and adopting a background one (part of `pose_estimation_ms`).
    pub initialisation_ms: f64,
    /// BoW relocalisation attempts (part of `pose_estimation_ms`).
    pub relocalisation_ms: f64,
    /// The initial-map check's two-view reconstruction, when it ran (in none of the above).
    pub init_check_ms: f64,
    /// The keyframe decision and, when taken, building the keyframe (in none of the above).
    pub keyframe_ms: f64,
}

impl StageTimings {
    /// What the frame did beyond the usual tracking: "initialisation", "relocalisation",
    /// "init_check", "keyframe" (`made_keyframe`) or "normal", in that order of precedence.
    pub fn kind(&self, made_keyframe: bool) -> &'static str {
        if self.initialisation_ms > 0.0 {
            "initialisation"
        } else if self.relocalisation_ms > 0.0 {
            "relocalisation"
        } else if self.init_check_ms > 0.0 {
            "init_check"
        } else if made_keyframe {
            "keyframe"
        } else {
            "normal"
        }
    }
}

/// Counts from the stages of one frame, for logs and tuning.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct TrackDiagnostics {
    pub motion_model_matches: usize,
    pub motion_model_inliers: usize,
    pub reference_matches: usize,
    pub reference_inliers: usize,
    pub local_map_points: usize,
    pub local_map_in_view: usize,
    pub local_map_matches: usize,
    pub local_map_inliers: usize,
    pub local_keyframes: usize,
}

/// A frame's pose expressed relative to a keyframe, so it can be re-placed after the keyframe
/// is optimised (ORB-SLAM stores trajectories this way).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RelativePose {
    pub frame_index: usize,
    pub timestamp: f64,
    pub keyframe: KeyframeId,
    pub camera_from_keyframe: Isometry3<f64>,
}

/// What tracking says about one frame.
#[derive(Clone, Debug)]
pub struct TrackResult {
    pub frame_index: usize,
    pub timestamp: f64,
    pub state: TrackingState,
    /// The pose when tracked.
    pub world_from_camera: Option<Isometry3<f64>>,
    /// Map points matched and kept by pose optimisation.
    pub tracked_points: usize,
    pub features: usize,
    /// The keyframe created from this frame.
    pub keyframe: Option<KeyframeId>,
    /// This frame's pose relative to its reference keyframe (tracked frames only), and — on the
    /// frame that initialises — the first frame of the pair, now placed too.
    pub relative: Option<RelativePose>,
    pub initial_frame: Option<RelativePose>,
    /// Earlier frames placed by this frame's processing (the second keyframe of a background
    /// initialisation), with their `world_from_camera`.
    pub late: Vec<(RelativePose, Isometry3<f64>)>,
    /// Earlier frames re-placed in a map that replaced the one they were tracked in (after
    /// [`InitCheck`] re-initialised): these placements supersede the frames' earlier ones. Their
    /// online poses stay as output.
    pub replaced: Vec<RelativePose>,
    /// Tracking wanted a keyframe but local mapping was busy (the pipeline may ask local BA to
    /// stop early, as ORB-SLAM's `InterruptBA`).
    pub keyframe_deferred: bool,
    /// The pose came later than [`TrackerSettings::deadline_ms`] after the image: the
    /// tracker's own time here; a deployment that measures more of the path (the process
    /// deployment: frame published → pose published) may set it from that, and a frame whose
    /// pose was only placed by a later frame ([`TrackResult::late`]) is marked by whoever
    /// records the placement.
    pub missed_deadline: bool,
    pub timings: StageTimings,
    pub diagnostics: TrackDiagnostics,
    /// Epoch of the map snapshot the frame was tracked against.
    pub map_epoch: u64,
    /// A human-readable note when something notable happened (initialisation refused, …).
    pub note: Option<String>,
}

/// Errors of the tracker: bad settings or an unusable image. Losing track is a state, not an
/// error.
#[derive(Debug, thiserror::Error)]
pub enum TrackerError {
    #[error("features: {0}")]
    Features(#[from] FeatureError),
    #[error(
        "image is {width}x{height} but the calibration says {expected_width}x{expected_height}"
    )]
    ImageSize {
        width: usize,
        height: usize,
        expected_width: u32,
        expected_height: u32,
    },
    #[error("the default vocabulary for relocalisation: {0}")]
    Vocabulary(#[from] features::bow::VocabularyError),
    #[error("bad tracker setting `{field}`: {why}")]
    BadSetting { field: &'static str, why: String },
    #[error("background initialisation: {0}")]
    InitWorker(String),
}

/// The last tracked frame, kept for the motion model.
#[derive(Clone, Debug)]
struct LastFrame {
    frame: Frame,
    reference: KeyframeId,
    camera_from_reference: Isometry3<f64>,
}

/// Monocular tracking. Call [`Tracker::track`] for every frame and [`Tracker::set_snapshot`]
/// whenever local mapping publishes a new map snapshot (between frames).
pub struct Tracker {
    settings: TrackerSettings,
    extractor: OrbExtractor,
    init_extractor: OrbExtractor,
    bounds: ImageBounds,
    state: TrackingState,
    initializer: Initializer,
    /// The worker of [`TrackerSettings::background_init`], started at the first frame that
    /// needs it.
    init_worker: Option<InitWorker>,
    worker_placement: Option<WorkerPlacement>,
    /// Keyframe BoW vectors for relocalisation (with `bow_relocalisation`).
    keyframe_words: Option<relocalization::KeyframeWords>,
    snapshot: MapSnapshot,
    last: Option<LastFrame>,
    /// `camera_from_last`: the motion between the last two tracked frames.
    velocity: Option<Isometry3<f64>>,
    /// The reference keyframe as tracking last knew it (the snapshot may not have it yet).
    reference: Option<Keyframe>,
    last_keyframe_frame: usize,
    last_relocalisation_frame: Option<usize>,
    next_keyframe_id: u64,
    statistics: BTreeMap<MapPointId, (u32, u32)>,
    /// Frame index at which tracking was lost (frame counts, not stamps: some datasets stamp
    /// frames with their index).
    lost_since: Option<usize>,
    local_keyframes: Vec<KeyframeId>,
    local_points: Vec<MapPointId>,
    diagnostics: TrackDiagnostics,
    /// Set by [`Tracker::localise_in`]: track against a fixed map, never emit keyframes, never
    /// give the map up.
    localisation_only: bool,
    /// The young map while [`TrackerSettings::init_check`] watches it.
    probation: Option<Probation>,
    /// Its check running beside tracking (with `background_init`).
    check_job: Option<CheckJob>,
}

impl std::fmt::Debug for Tracker {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Tracker")
            .field("state", &self.state)
            .field("map_epoch", &self.snapshot.epoch())
            .finish_non_exhaustive()
    }
}

impl Tracker {
    pub fn new(settings: TrackerSettings) -> Result<Self, TrackerError> {
        if !(settings.frame_rate_hz.is_finite() && settings.frame_rate_hz > 0.0) {
            return Err(TrackerError::BadSetting {
                field: "frame_rate_hz",
                why: format!("{} is not a positive frame rate", settings.frame_rate_hz),
            });
        }
        if !(settings.deadline_ms.is_finite() && settings.deadline_ms >= 0.0) {
            return Err(TrackerError::BadSetting {
                field: "deadline_ms",
                why: format!("{} is not a deadline in milliseconds", settings.deadline_ms),
            });
        }
        let extractor = OrbExtractor::new(settings.orb.clone())?;
        // At most 2 adaptive attempts for the doubled initialisation count: on ICL-NUIM the
        // default 4 took 10 ms per initialisation frame (those frames are the p95) for 1907
        // features; 2 attempts reach 1921 in 6 ms (same initialisation, frame 25), none 1384 in
        // 2.4 ms (initialises 5 frames later).
        let init_extractor = OrbExtractor::new(OrbConfig {
            n_features: settings.orb.n_features * INIT_FEATURE_FACTOR,
            adaptive: settings
                .orb
                .adaptive
                .clone()
                .map(|a| features::AdaptiveConfig {
                    max_attempts: a.max_attempts.min(2),
                    ..a
                }),
            ..settings.orb.clone()
        })?;
        let bounds = ImageBounds::of(&settings.camera);
        let keyframe_words = if settings.bow_relocalisation {
            Some(relocalization::KeyframeWords::new(
                features::bow::default_vocabulary()?,
            ))
        } else {
            None
        };
        Ok(Self {
            keyframe_words,
            initializer: Initializer::new(settings.init, settings.init_gate),
            init_worker: None,
            worker_placement: None,
            settings,
            extractor,
            init_extractor,
            bounds,
            state: TrackingState::NotInitialised,
            snapshot: MapSnapshot::empty(),
            last: None,
            velocity: None,
            reference: None,
            last_keyframe_frame: 0,
            last_relocalisation_frame: None,
            next_keyframe_id: 0,
            statistics: BTreeMap::new(),
            lost_since: None,
            local_keyframes: Vec::new(),
            local_points: Vec::new(),
            diagnostics: TrackDiagnostics::default(),
            localisation_only: false,
            probation: None,
            check_job: None,
        })
    }

    pub fn state(&self) -> TrackingState {
        self.state
    }

    pub fn settings(&self) -> &TrackerSettings {
        &self.settings
    }

    /// Runs `place` first on the background initialisation worker (when it starts, at the
    /// first frame before a map): a deployment keeps that thread off the tracking core, which
    /// it would otherwise inherit.
    pub fn set_worker_placement(&mut self, place: WorkerPlacement) {
        self.worker_placement = Some(place);
    }

    fn restart_init_worker(&mut self) {
        if let Some(worker) = &mut self.init_worker {
            worker.restart();
        }
    }

    pub fn snapshot(&self) -> &MapSnapshot {
        &self.snapshot
    }

    /// Switches to a newer snapshot of the map being tracked. Snapshots of another map (one
    /// given up after a reset, still in flight) and older epochs are ignored; before
    /// initialisation there is no map to update.
    pub fn set_snapshot(&mut self, snapshot: MapSnapshot) {
        let same_map =
            self.snapshot.origin().is_some() && snapshot.origin() == self.snapshot.origin();
        if same_map && snapshot.epoch() >= self.snapshot.epoch() {
            self.snapshot = snapshot;
        }
    }

    /// Localisation only, against `snapshot` (a map built elsewhere, e.g. decoded from a
    /// submap): the snapshot replaces whatever map the tracker had, the next frame relocalises
    /// (RECENTLY_LOST), and from then on the tracker never creates keyframes (so it emits no
    /// mapping messages) and never gives the map up: a lost frame relocalises again, however
    /// long that takes.
    pub fn localise_in(&mut self, snapshot: MapSnapshot) {
        self.restart_init_worker();
        if let Some(words) = &mut self.keyframe_words {
            // Cached per keyframe id; the new map's keyframes may reuse ids.
            words.clear();
        }
        self.initializer.reset();
        self.snapshot = snapshot;
        self.state = TrackingState::RecentlyLost;
        self.last = None;
        self.velocity = None;
        self.reference = None;
        self.last_relocalisation_frame = None;
        self.statistics.clear();
        self.lost_since = None;
        self.local_keyframes.clear();
        self.local_points.clear();
        self.localisation_only = true;
        self.probation = None;
        self.check_job = None;
    }

    /// Resumes tracking in `snapshot` after the tracking process restarted (issue 24: local
    /// mapping kept the map, the journal the keyframe features): the snapshot replaces whatever
    /// the tracker had and the next frame relocalises, as [`Tracker::localise_in`], but then
    /// tracking goes on as before (keyframes, and a new map if relocalisation fails for
    /// `RECENTLY_LOST_SECONDS` from `first_frame`), numbering new keyframes from
    /// `next_keyframe_id` on (past every id the previous process gave out).
    pub fn resume_in(
        &mut self,
        snapshot: MapSnapshot,
        next_keyframe_id: KeyframeId,
        first_frame: usize,
    ) {
        self.localise_in(snapshot);
        self.localisation_only = false;
        self.lost_since = Some(first_frame);
        self.last_keyframe_frame = first_frame;
        self.next_keyframe_id = self.next_keyframe_id.max(next_keyframe_id.0);
    }

    fn max_frames(&self) -> usize {
        self.settings.frame_rate_hz.round().max(1.0) as usize
    }

    /// Tracks one grey image. `mapping_idle` says whether local mapping has finished with the
    /// previous keyframe (a monocular keyframe is only inserted then, as in ORB-SLAM).
    /// Returns the result and the messages for local mapping.
    pub fn track(
        &mut self,
        frame_index: usize,
        timestamp: f64,
        image: GrayView<'_>,
        mapping_idle: bool,
    ) -> Result<(TrackResult, Vec<MappingInput>), TrackerError> {
        let start = Instant::now();
        let camera = self.settings.camera;
        if image.width() != camera.width as usize || image.height() != camera.height as usize {
            return Err(TrackerError::ImageSize {
                width: image.width(),
                height: image.height(),
                expected_width: camera.width,
                expected_height: camera.height,
            });
        }
        self.diagnostics = TrackDiagnostics::default();
        if self.state == TrackingState::NotInitialised
            && self.settings.background_init
            && let Some(done) =
                self.initialise_beside(frame_index, timestamp, image, mapping_idle, start)?
        {
            return Ok(done);
        }
        let mut timings = StageTimings::default();
        let extractor = if self.state == TrackingState::NotInitialised {
            &mut self.init_extractor
        } else {
            &mut self.extractor
        };
        let features = extractor.extract(image, Some(&camera))?;
        let features = Arc::new(KeyframeFeatures::new(camera, features));
        timings.extraction_ms = ms_since(start);
        let mut frame = Frame::new(frame_index, timestamp, features);
        let mut messages = Vec::new();
        let mut result = self.blank_result(frame_index, timestamp, frame.len(), timings);

        let tracked = match self.state {
            TrackingState::NotInitialised => {
                self.initialise(&mut frame, &mut result, &mut messages)?
            }
            TrackingState::Ok => {
                self.settle_check(&mut result, &mut messages);
                let ok = self.track_ok(&mut frame, &mut result.timings);
                if !ok {
                    self.check_job = None;
                    if self.localisation_only
                        || self.snapshot.n_keyframes() > MIN_KEYFRAMES_TO_KEEP_MAP
                    {
                        self.state = TrackingState::RecentlyLost;
                        self.lost_since = Some(frame_index);
                    } else {
                        self.reset_map(&mut messages, "tracking lost soon after initialisation");
                        result.note = Some("lost with a small map: initialising again".into());
                    }
                }
                ok
            }
            TrackingState::RecentlyLost | TrackingState::Lost => {
                let ok = self.relocalise(&mut frame, &mut result.timings);
                let ok = ok && self.track_local_map(&mut frame, &mut result.timings);
                if ok {
                    self.state = TrackingState::Ok;
                    self.lost_since = None;
                    result.note = Some("relocalised".into());
                } else if self.state == TrackingState::RecentlyLost
                    && !self.localisation_only
                    && frame_index.saturating_sub(self.lost_since.unwrap_or(frame_index)) as f64
                        > RECENTLY_LOST_SECONDS * self.settings.frame_rate_hz
                {
                    self.state = TrackingState::Lost;
                    self.reset_map(&mut messages, "relocalisation failed for too long");
                    result.note = Some("lost: starting a new map".into());
                }
                ok
            }
        };

        if tracked {
            self.after_tracking(&mut frame, mapping_idle, &mut result, &mut messages);
        } else {
            self.velocity = None;
        }
        self.finish_result(&mut result, start);
        Ok((result, messages))
    }

    fn blank_result(
        &self,
        frame_index: usize,
        timestamp: f64,
        features: usize,
        timings: StageTimings,
    ) -> TrackResult {
        TrackResult {
            frame_index,
            timestamp,
            state: self.state,
            world_from_camera: None,
            tracked_points: 0,
            features,
            keyframe: None,
            relative: None,
            initial_frame: None,
            late: Vec::new(),
            replaced: Vec::new(),
            keyframe_deferred: false,
            missed_deadline: false,
            timings,
            diagnostics: TrackDiagnostics::default(),
            map_epoch: self.snapshot.epoch(),
            note: None,
        }
    }

    fn finish_result(&self, result: &mut TrackResult, start: Instant) {
        result.state = self.state;
        result.diagnostics = self.diagnostics;
        result.map_epoch = self.snapshot.epoch();
        result.timings.total_ms = ms_since(start);
        result.missed_deadline = result.timings.total_ms > self.settings.deadline_ms;
    }

    /// One frame before the map exists, with [`TrackerSettings::background_init`]: picks up the
    /// worker's decision on the frame handed over before, then hands this one over (unless the
    /// map now exists: this frame is then extracted and tracked in it, as the frame after an
    /// inline initialisation). `None` when no worker thread could be started: this frame and
    /// the next ones are then initialised inline.
    fn initialise_beside(
        &mut self,
        frame_index: usize,
        timestamp: f64,
        image: GrayView<'_>,
        mapping_idle: bool,
        start: Instant,
    ) -> Result<Option<(TrackResult, Vec<MappingInput>)>, TrackerError> {
        let camera = self.settings.camera;
        if self.init_worker.is_none() {
            let extractor = OrbExtractor::new(self.init_extractor.config().clone())?;
            let initializer = Initializer::new(self.settings.init, self.settings.init_gate);
            match InitWorker::spawn(
                extractor,
                initializer,
                camera,
                self.worker_placement.clone(),
            ) {
                Ok(worker) => self.init_worker = Some(worker),
                Err(_) => {
                    self.settings.background_init = false;
                    return Ok(None);
                }
            }
        }
        let wait = !self.settings.init_without_waiting;
        let Some(worker) = self.init_worker.as_mut() else {
            return Ok(None);
        };
        let picked = worker.pick_up(wait)?;
        let mut messages = Vec::new();
        let mut result = self.blank_result(frame_index, timestamp, 0, StageTimings::default());
        let busy = match picked {
            PickUp::Busy => true,
            PickUp::Idle => false,
            PickUp::Decided(decided) => {
                let Decided {
                    frame: mut second,
                    outcome,
                    had_first,
                    ..
                } = *decided;
                match outcome {
                    Ok(initial) => {
                        self.adopt(initial, &mut second, &mut result, &mut messages);
                        // The second keyframe is the earlier frame (placed late); this frame
                        // gets its own keyframe decision, as after an inline initialisation.
                        result.keyframe = None;
                        let ms = ms_since(start);
                        result.timings.pose_estimation_ms += ms;
                        result.timings.initialisation_ms += ms;
                        let extraction = Instant::now();
                        let features = self.extractor.extract(image, Some(&camera))?;
                        let mut frame = Frame::new(
                            frame_index,
                            timestamp,
                            Arc::new(KeyframeFeatures::new(camera, features)),
                        );
                        result.features = frame.len();
                        result.timings.extraction_ms += ms_since(extraction);
                        if self.track_ok(&mut frame, &mut result.timings) {
                            self.after_tracking(
                                &mut frame,
                                mapping_idle,
                                &mut result,
                                &mut messages,
                            );
                        } else {
                            self.velocity = None;
                            self.reset_map(
                                &mut messages,
                                "tracking lost right after initialisation",
                            );
                            result.note =
                                Some("lost right after initialisation: starting over".into());
                        }
                        self.finish_result(&mut result, start);
                        return Ok(Some((result, messages)));
                    }
                    Err(InitOutcome::Restarted { reason } | InitOutcome::Refused { reason }) => {
                        if had_first {
                            result.note =
                                Some(format!("initialisation (frame {}): {reason}", second.index));
                        }
                    }
                    Err(InitOutcome::Started) => {}
                }
                false
            }
        };
        if busy {
            result.note = Some(
                "initialisation: the worker is still on an earlier frame, this one is left out"
                    .into(),
            );
        } else if let Some(worker) = self.init_worker.as_mut() {
            worker.hand_over(frame_index, timestamp, image, self.next_keyframe_id)?;
        }
        let ms = ms_since(start);
        result.timings.pose_estimation_ms += ms;
        result.timings.initialisation_ms += ms;
        self.finish_result(&mut result, start);
        Ok(Some((result, messages)))
    }

    fn reset_map(&mut self, messages: &mut Vec<MappingInput>, _why: &str) {
        messages.push(MappingInput::Reset);
        self.restart_init_worker();
        if let Some(words) = &mut self.keyframe_words {
            words.clear();
        }
        self.state = TrackingState::NotInitialised;
        self.initializer.reset();
        self.snapshot = MapSnapshot::empty();
        self.last = None;
        self.velocity = None;
        self.reference = None;
        self.statistics.clear();
        self.lost_since = None;
        self.local_keyframes.clear();
        self.local_points.clear();
        self.probation = None;
        self.check_job = None;
    }

    /// One frame before the map exists, initialised inline. Returns true when the frame itself
    /// was tracked (never: an inline initialisation makes the frame the second keyframe).
    fn initialise(
        &mut self,
        frame: &mut Frame,
        result: &mut TrackResult,
        messages: &mut Vec<MappingInput>,
    ) -> Result<bool, TrackerError> {
        let start = Instant::now();
        let first_before = self.initializer.has_first_frame();
        let attempt = match self.initializer.prepare(frame) {
            Ok(attempt) => attempt,
            Err(InitOutcome::Restarted { reason } | InitOutcome::Refused { reason }) => {
                if first_before {
                    result.note = Some(format!("initialisation: {reason}"));
                }
                let ms = ms_since(start);
                result.timings.pose_estimation_ms += ms;
                result.timings.initialisation_ms += ms;
                return Ok(false);
            }
            Err(InitOutcome::Started) => {
                let ms = ms_since(start);
                result.timings.pose_estimation_ms += ms;
                result.timings.initialisation_ms += ms;
                return Ok(false);
            }
        };
        let next_id = self.next_keyframe_id;
        let outcome = attempt.solve(next_id);
        Ok(self.finish_inline(frame, outcome, result, messages, start))
    }

    fn finish_inline(
        &mut self,
        frame: &mut Frame,
        outcome: Result<InitialMap, InitOutcome>,
        result: &mut TrackResult,
        messages: &mut Vec<MappingInput>,
        start: Instant,
    ) -> bool {
        self.initializer.settle(frame, &outcome);
        let ms = ms_since(start);
        result.timings.pose_estimation_ms += ms;
        result.timings.initialisation_ms += ms;
        match outcome {
            Ok(initial) => {
                self.adopt(initial, frame, result, messages);
                // The frame is the second keyframe: its pose is the map's, nothing to track.
                let inliers = frame.inlier_count();
                result.world_from_camera = Some(frame.camera_from_world.inverse());
                result.tracked_points = inliers;
                if let Some(relative) = result.late.pop() {
                    result.relative = Some(relative.0);
                }
                false
            }
            Err(InitOutcome::Restarted { reason } | InitOutcome::Refused { reason }) => {
                result.note = Some(format!("initialisation: {reason}"));
                false
            }
            Err(InitOutcome::Started) => false,
        }
    }

    /// Installs an initial map whose second keyframe is `second` (the current frame when
    /// initialisation ran inline, an earlier frame when it ran in the background: that frame's
    /// pose is then reported late, in `result.late`).
    fn adopt(
        &mut self,
        initial: InitialMap,
        second: &mut Frame,
        result: &mut TrackResult,
        messages: &mut Vec<MappingInput>,
    ) {
        let mut map = initial.map;
        self.next_keyframe_id += 2;
        let snapshot = map.snapshot();
        let first_kf = snapshot.keyframe(initial.first).cloned();
        self.reference = snapshot.keyframe(initial.second).cloned();
        self.snapshot = snapshot;
        messages.push(MappingInput::Initial(Box::new(map)));
        second.points = initial.second_points;
        second.outliers = vec![false; second.points.len()];
        second.camera_from_world = initial.second_camera_from_world;
        self.state = TrackingState::Ok;
        self.velocity = None;
        self.last_keyframe_frame = second.index;
        result.keyframe = Some(initial.second);
        let placement = RelativePose {
            frame_index: second.index,
            timestamp: second.timestamp,
            keyframe: initial.second,
            camera_from_keyframe: Isometry3::identity(),
        };
        result
            .late
            .push((placement, second.camera_from_world.inverse()));
        if let Some(kf) = &first_kf {
            result.initial_frame = Some(RelativePose {
                frame_index: kf.frame_index,
                timestamp: kf.timestamp,
                keyframe: kf.id,
                camera_from_keyframe: Isometry3::identity(),
            });
        }
        result.note = Some(format!(
            "initialised with {} map points (keyframes at frames {} and {}; {})",
            self.snapshot.n_points(),
            first_kf.as_ref().map_or(0, |k| k.frame_index),
            second.index,
            initial.quality
        ));
        self.last = Some(LastFrame {
            frame: second.clone(),
            reference: initial.second,
            camera_from_reference: Isometry3::identity(),
        });
        self.probation = self.settings.init_check.map(|_| Probation {
            first_keyframe: initial.first,
            baseline: initial.second_camera_from_world.translation.vector.norm(),
            direction_std_deg: initial.quality.direction_std_deg,
            since: second.index,
            frames: vec![second.clone()],
            attempts: 0,
            strikes: 0,
            next_factor: INIT_CHECK_BASELINE_FACTOR,
            next_seconds: INIT_CHECK_SECONDS,
        });
    }

    /// The reference keyframe: the snapshot's version when it has it (it carries the points
    /// local mapping added), else tracking's own copy.
    fn reference_keyframe(&self) -> Option<Keyframe> {
        let reference = self.reference.as_ref()?;
        Some(
            self.snapshot
                .keyframe(reference.id)
                .cloned()
                .unwrap_or_else(|| reference.clone()),
        )
    }

    fn track_ok(&mut self, frame: &mut Frame, timings: &mut StageTimings) -> bool {
        // Re-place the last frame on its (possibly re-optimised) reference keyframe.
        if let Some(last) = self.last.as_mut()
            && let Some(reference_pose) = self.snapshot.keyframe_pose(last.reference)
        {
            last.frame.camera_from_world = last.camera_from_reference * reference_pose;
        }
        let recently_relocalised = self
            .last_relocalisation_frame
            .is_some_and(|r| frame.index < r + 2);
        let mut ok = false;
        if self.velocity.is_some() && !recently_relocalised {
            ok = self.track_with_motion_model(frame, timings);
        }
        if !ok {
            ok = self.track_reference_keyframe(frame, timings);
        }
        ok && self.track_local_map(frame, timings)
    }

    fn optimise_frame_pose(&self, frame: &mut Frame, timings: &mut StageTimings) -> usize {
        let start = Instant::now();
        let scale_factor = frame.scale_factor();
        let mut observations = Vec::new();
        let mut indices = Vec::new();
        for (i, point) in frame.points.iter().enumerate() {
            let Some(point) = point.and_then(|p| self.snapshot.point(p)) else {
                continue;
            };
            let inv_sigma2 = 1.0 / sigma2_of_octave(scale_factor, frame.octave(i));
            observations.push(PoseObservation::new(
                point.position,
                frame.undistorted(i),
                inv_sigma2,
            ));
            indices.push(i);
        }
        let n = match multiview::optimize_pose(
            &self.settings.camera,
            &frame.camera_from_world,
            &observations,
            &self.settings.pose_optimization,
        ) {
            Ok(optimised) => {
                frame.camera_from_world = optimised.camera_from_world;
                for (k, &i) in indices.iter().enumerate() {
                    frame.outliers[i] = !optimised.inliers[k];
                }
                optimised.n_inliers
            }
            Err(_) => 0,
        };
        // Matches to points the snapshot does not know (culled since) are dropped.
        for (i, point) in frame.points.iter_mut().enumerate() {
            if point.is_some_and(|p| self.snapshot.point(p).is_none()) {
                *point = None;
                frame.outliers[i] = false;
            }
        }
        timings.pose_optimisation_ms += ms_since(start);
        n
    }

    fn track_with_motion_model(&mut self, frame: &mut Frame, timings: &mut StageTimings) -> bool {
        let (Some(last), Some(velocity)) = (self.last.as_ref(), self.velocity) else {
            return false;
        };
        let start = Instant::now();
        frame.clear_matches();
        frame.camera_from_world = velocity * last.frame.camera_from_world;
        let camera = self.settings.camera;
        let mut n = search_last_frame(
            frame,
            &last.frame,
            &self.snapshot,
            &camera,
            &self.bounds,
            MOTION_MODEL_RADIUS,
            self.settings.match_distances.high,
        );
        if n < MOTION_MODEL_MIN_MATCHES {
            frame.clear_matches();
            n = search_last_frame(
                frame,
                &last.frame,
                &self.snapshot,
                &camera,
                &self.bounds,
                2.0 * MOTION_MODEL_RADIUS,
                self.settings.match_distances.high,
            );
        }
        timings.matching_ms += ms_since(start);
        self.diagnostics.motion_model_matches = n;
        if n < MOTION_MODEL_MIN_MATCHES {
            return false;
        }
        let inliers = self.optimise_frame_pose(frame, timings);
        self.diagnostics.motion_model_inliers = inliers;
        frame.drop_outliers();
        inliers >= MIN_POSE_INLIERS
    }

    fn track_reference_keyframe(&mut self, frame: &mut Frame, timings: &mut StageTimings) -> bool {
        let (Some(reference), Some(last)) = (self.reference_keyframe(), self.last.as_ref()) else {
            return false;
        };
        let start = Instant::now();
        frame.clear_matches();
        let n = search_keyframe_by_descriptor(
            frame,
            &reference,
            &self.snapshot,
            REFERENCE_RATIO,
            self.settings.match_distances.low,
        );
        timings.matching_ms += ms_since(start);
        self.diagnostics.reference_matches = n;
        if n < REFERENCE_MIN_MATCHES {
            return false;
        }
        frame.camera_from_world = last.frame.camera_from_world;
        let inliers = self.optimise_frame_pose(frame, timings);
        self.diagnostics.reference_inliers = inliers;
        frame.drop_outliers();
        inliers >= MIN_POSE_INLIERS
    }

    /// ORB-SLAM's `UpdateLocalKeyFrames` + `UpdateLocalPoints`.
    fn update_local_map(&mut self, frame: &Frame) {
        let snapshot = &self.snapshot;
        let mut counts: BTreeMap<KeyframeId, usize> = BTreeMap::new();
        for point in frame.points.iter().flatten() {
            if let Some(p) = snapshot.point(*point) {
                for kf in p.observations().keys() {
                    *counts.entry(*kf).or_default() += 1;
                }
            }
        }
        let mut ordered: Vec<(KeyframeId, usize)> = counts.into_iter().collect();
        ordered.sort_by(|a, b| b.1.cmp(&a.1).then(a.0.cmp(&b.0)));
        let mut local: Vec<KeyframeId> = ordered.iter().map(|&(k, _)| k).collect();
        let mut included: BTreeSet<KeyframeId> = local.iter().copied().collect();
        let first_order = local.clone();
        for kf_id in first_order {
            if local.len() >= MAX_LOCAL_KEYFRAMES {
                break;
            }
            let Some(kf) = snapshot.keyframe(kf_id) else {
                continue;
            };
            for neighbour in snapshot.covisible_keyframes(kf_id, LOCAL_NEIGHBOURS) {
                if included.insert(neighbour) {
                    local.push(neighbour);
                    break;
                }
            }
            for &child in kf.children() {
                if included.insert(child) {
                    local.push(child);
                    break;
                }
            }
            if let Some(parent) = kf.parent()
                && included.insert(parent)
            {
                local.push(parent);
            }
        }
        // The keyframe sharing most points becomes the reference.
        if let Some(&(best, _)) = ordered.first()
            && let Some(kf) = snapshot.keyframe(best)
        {
            self.reference = Some(kf.clone());
        }
        let mut points = Vec::new();
        let mut seen = BTreeSet::new();
        for kf_id in &local {
            if let Some(kf) = snapshot.keyframe(*kf_id) {
                for point in kf.points().iter().flatten() {
                    if seen.insert(*point) {
                        points.push(*point);
                    }
                }
            }
        }
        self.local_keyframes = local;
        self.local_points = points;
    }

    fn track_local_map(&mut self, frame: &mut Frame, timings: &mut StageTimings) -> bool {
        let start = Instant::now();
        self.update_local_map(frame);
        let camera = self.settings.camera;
        let center = multiview::camera_center(&frame.camera_from_world);
        let scale_factor = frame.scale_factor();
        let n_levels = frame.features.features.n_levels;
        let already: BTreeSet<MapPointId> = frame.points.iter().flatten().copied().collect();
        for point in &already {
            self.statistics.entry(*point).or_default().0 += 1;
        }
        let mut queries = Vec::new();
        for &id in &self.local_points {
            if already.contains(&id) {
                continue;
            }
            let Some(point) = self.snapshot.point(id) else {
                continue;
            };
            if let Some(view) = in_frustum(
                point,
                &camera,
                &self.bounds,
                &frame.camera_from_world,
                &center,
                scale_factor,
                n_levels,
            ) {
                self.statistics.entry(id).or_default().0 += 1;
                queries.push(LocalPointQuery { id, view });
            }
        }
        let recently_relocalised = self
            .last_relocalisation_frame
            .is_some_and(|r| frame.index < r + 2);
        let radius = if recently_relocalised {
            LOCAL_MAP_RADIUS_AFTER_RELOCALISATION
        } else {
            LOCAL_MAP_RADIUS
        };
        self.diagnostics.local_keyframes = self.local_keyframes.len();
        self.diagnostics.local_map_points = self.local_points.len();
        self.diagnostics.local_map_in_view = queries.len();
        self.diagnostics.local_map_matches = search_local_points(
            frame,
            &queries,
            &self.snapshot,
            radius,
            LOCAL_MAP_RATIO,
            self.settings.match_distances.high,
        );
        let ms = ms_since(start);
        timings.matching_ms += ms;
        timings.local_map_ms += ms;
        self.optimise_frame_pose(frame, timings);
        let mut inliers = 0;
        for (i, point) in frame.points.iter().enumerate() {
            if let Some(point) = point
                && !frame.outliers[i]
            {
                self.statistics.entry(*point).or_default().1 += 1;
                inliers += 1;
            }
        }
        self.diagnostics.local_map_inliers = inliers;
        let required = if self
            .last_relocalisation_frame
            .is_some_and(|r| frame.index < r + self.max_frames())
        {
            LOCAL_MAP_MIN_INLIERS_AFTER_RELOCALISATION
        } else {
            LOCAL_MAP_MIN_INLIERS
        };
        inliers >= required
    }

    fn relocalise(&mut self, frame: &mut Frame, timings: &mut StageTimings) -> bool {
        let start = Instant::now();
        let found = relocalization::relocalise(
            frame,
            &self.snapshot,
            &self.settings.camera,
            &self.bounds,
            &self.settings.pose_optimization,
            self.keyframe_words.as_mut(),
        );
        let ms = ms_since(start);
        timings.pose_estimation_ms += ms;
        timings.relocalisation_ms += ms;
        match found {
            Some(reference) => {
                self.last_relocalisation_frame = Some(frame.index);
                self.reference = self.snapshot.keyframe(reference).cloned();
                true
            }
            None => false,
        }
    }

    /// ORB-SLAM's `NeedNewKeyFrame` for a monocular camera.
    fn needs_keyframe(&self, frame: &Frame, inliers: usize, mapping_idle: bool) -> (bool, bool) {
        let n_keyframes = self.snapshot.n_keyframes();
        let max_frames = self.max_frames();
        if self
            .last_relocalisation_frame
            .is_some_and(|r| frame.index < r + KEYFRAME_HOLDOFF_AFTER_RELOCALISATION)
            && n_keyframes > max_frames
        {
            return (false, false);
        }
        let min_observations = if n_keyframes <= 2 { 2 } else { 3 };
        let reference_matches = self.reference_keyframe().map_or(0, |kf| {
            kf.points()
                .iter()
                .flatten()
                .filter(|p| {
                    self.snapshot
                        .point(**p)
                        .is_some_and(|p| p.n_observations() >= min_observations)
                })
                .count()
        });
        let waited_long = frame.index >= self.last_keyframe_frame + max_frames;
        let few_tracked = (inliers as f64) < reference_matches as f64 * KEYFRAME_REFERENCE_RATIO
            && inliers > KEYFRAME_MIN_INLIERS;
        let wanted = (waited_long || mapping_idle) && few_tracked;
        if wanted && !mapping_idle {
            return (false, true);
        }
        (wanted, false)
    }

    fn after_tracking(
        &mut self,
        frame: &mut Frame,
        mapping_idle: bool,
        result: &mut TrackResult,
        messages: &mut Vec<MappingInput>,
    ) {
        if let Some(last) = &self.last {
            // Motion per frame: when frames were skipped (a background initialisation, a dropped
            // frame) the motion since the last tracked frame is spread evenly over the gap.
            let motion = frame.camera_from_world * last.frame.camera_from_world.inverse();
            let gap = frame.index.saturating_sub(last.frame.index).max(1);
            self.velocity = Some(if gap == 1 {
                motion
            } else {
                geometry::se3::se3_exp(&(geometry::se3::se3_log(&motion) / gap as f64))
            });
        }
        if self.check_initial_map(frame, result, messages) {
            return;
        }
        let inliers = frame.inlier_count();
        result.world_from_camera = Some(frame.camera_from_world.inverse());
        result.tracked_points = inliers;
        let keyframe_start = Instant::now();
        if result.keyframe.is_none() && !self.localisation_only {
            let (wanted, deferred) = self.needs_keyframe(frame, inliers, mapping_idle);
            result.keyframe_deferred = deferred;
            if wanted {
                let id = KeyframeId(self.next_keyframe_id);
                self.next_keyframe_id += 1;
                let mut keyframe = Keyframe::new(
                    id,
                    frame.index,
                    frame.timestamp,
                    frame.camera_from_world,
                    Arc::clone(&frame.features),
                );
                // Outlier matches go along: local BA decides about them (ORB-SLAM does the same).
                keyframe.set_associations(frame.points.clone());
                self.reference = Some(keyframe.clone());
                self.last_keyframe_frame = frame.index;
                let statistics = std::mem::take(&mut self.statistics)
                    .into_iter()
                    .map(|(point, (visible, found))| PointStatistics {
                        point,
                        visible,
                        found,
                    })
                    .collect();
                messages.push(MappingInput::Keyframe {
                    keyframe: Box::new(keyframe),
                    statistics,
                });
                result.keyframe = Some(id);
            }
        }
        result.timings.keyframe_ms += ms_since(keyframe_start);
        frame.drop_outliers();
        let (reference, reference_pose) = match &self.reference {
            Some(kf) => (
                kf.id,
                self.snapshot
                    .keyframe_pose(kf.id)
                    .unwrap_or(kf.camera_from_world),
            ),
            None => (KeyframeId(0), Isometry3::identity()),
        };
        let camera_from_reference = frame.camera_from_world * reference_pose.inverse();
        result.relative = Some(RelativePose {
            frame_index: frame.index,
            timestamp: frame.timestamp,
            keyframe: reference,
            camera_from_keyframe: camera_from_reference,
        });
        self.last = Some(LastFrame {
            frame: frame.clone(),
            reference,
            camera_from_reference,
        });
        if let Some(probation) = &mut self.probation {
            probation.frames.push(frame.clone());
        }
    }

    /// [`InitCheck`] on a tracked frame. Returns true when the map was re-initialised with this
    /// frame as its second keyframe (`result` then says so and the frame needs nothing more).
    /// With [`TrackerSettings::background_init`] and
    /// [`TrackerSettings::init_without_waiting`] the check's reconstruction runs on another
    /// thread and its decision is applied at the next frame ([`Tracker::settle_check`]); this
    /// then returns false.
    fn check_initial_map(
        &mut self,
        frame: &mut Frame,
        result: &mut TrackResult,
        messages: &mut Vec<MappingInput>,
    ) -> bool {
        if self.check_job.is_some() {
            return false;
        }
        let Some((check, attempt)) = self.due_check(frame) else {
            return false;
        };
        let next_id = self.next_keyframe_id;
        // Beside tracking only without waiting: waiting, its decision would land a frame
        // later than inline, and a re-initialisation one frame later made the synthetic
        // family worse (yard-loop seed 1 0.144 → 0.227 % of the path, warehouse-loop seed 3
        // 0.163 → 0.233 %, yard-figure8 seed 3 0.182 → 0.280 %).
        if self.settings.background_init && self.settings.init_without_waiting {
            let place = self.worker_placement.clone();
            let spawned = std::thread::Builder::new()
                .name("initial-map check".into())
                .spawn(move || {
                    if let Some(place) = place {
                        place();
                    }
                    attempt.solve(next_id)
                });
            if let Ok(handle) = spawned {
                self.check_job = Some(CheckJob {
                    check,
                    frame: frame.clone(),
                    handle,
                });
                return false;
            }
            // No thread to be had: the check is not made this time (it is due again next
            // frame, inline then).
            self.settings.background_init = false;
            return false;
        }
        let check_start = Instant::now();
        let wider = attempt.solve(next_id);
        result.timings.init_check_ms += ms_since(check_start);
        self.decide_check(frame, check, wider, result, messages)
    }

    /// Picks up the check started at the previous frame, before `result`'s frame is tracked
    /// (waiting for it unless [`TrackerSettings::init_without_waiting`]: then a check not yet
    /// back counts as one that could not reconstruct). When it re-initialised
    /// the map, the checked frame is the second keyframe, placed late, and `result`'s frame is
    /// then tracked in the new map.
    fn settle_check(&mut self, result: &mut TrackResult, messages: &mut Vec<MappingInput>) {
        let Some(job) = self.check_job.take() else {
            return;
        };
        let start = Instant::now();
        let CheckJob {
            check,
            mut frame,
            handle,
        } = job;
        let wider = if self.settings.init_without_waiting && !handle.is_finished() {
            // Not back by the next frame: counted as a check that could not reconstruct (the
            // thread finishes on its own). A decision that lands frames later would re-place
            // the map on a pair the tracking has long left; this bounds it to one frame.
            Err(InitOutcome::Refused {
                reason: "the initial-map check was not back by the next frame".into(),
            })
        } else {
            handle.join().unwrap_or_else(|_| {
                Err(InitOutcome::Restarted {
                    reason: "the initial-map check's thread panicked".into(),
                })
            })
        };
        if let Some(probation) = &mut self.probation {
            // The checked frame is the new second keyframe if it comes to that, not a frame to
            // re-place.
            probation.frames.retain(|f| f.index != frame.index);
        }
        let reinitialised = self.decide_check(&mut frame, check, wider, result, messages);
        if reinitialised {
            if let (Some(relative), Some(pose)) =
                (result.relative.take(), result.world_from_camera.take())
            {
                result.late.push((relative, pose));
            }
            result.tracked_points = 0;
            // This frame gets its own keyframe decision, as after a background initialisation.
            result.keyframe = None;
            self.velocity = None;
        }
        result.timings.init_check_ms += ms_since(start);
    }

    /// Whether the check is due at `frame`, and the two-view attempt it makes.
    fn due_check(&mut self, frame: &Frame) -> Option<(DueCheck, crate::initializer::InitAttempt)> {
        let (Some(_), Some(probation)) = (self.settings.init_check, self.probation.as_ref()) else {
            return None;
        };
        let Some(first_pose) = self.snapshot.keyframe_pose(probation.first_keyframe) else {
            self.probation = None;
            return None;
        };
        let camera_from_first = frame.camera_from_world * first_pose.inverse();
        let baseline = camera_from_first.translation.vector.norm();
        let overdue = frame.index as f64
            >= probation.since as f64 + probation.next_seconds * self.settings.frame_rate_hz;
        if !(overdue || baseline >= probation.next_factor * probation.baseline) {
            return None;
        }
        let Some(first_kf) = self.snapshot.keyframe(probation.first_keyframe).cloned() else {
            self.probation = None;
            return None;
        };
        // The first keyframe's features and this frame's, matched through the map points the
        // frame tracked that the first keyframe observes.
        let pairs: Vec<(usize, usize)> = frame
            .points
            .iter()
            .zip(&frame.outliers)
            .enumerate()
            .filter_map(|(j, (point, &outlier))| {
                let point = self.snapshot.point((*point)?)?;
                (!outlier)
                    .then(|| point.observations().get(&probation.first_keyframe).copied())
                    .flatten()
                    .map(|i| (i, j))
            })
            .collect();
        let first = Frame::new(
            first_kf.frame_index,
            first_kf.timestamp,
            Arc::clone(&first_kf.features),
        );
        let attempt = crate::initializer::InitAttempt::from_pairs(
            &first,
            frame,
            pairs,
            InitSettings {
                scale_factor: frame.scale_factor(),
                seed: frame.index as u64,
                parallel: false,
                ..self.settings.init
            },
        );
        Some((
            DueCheck {
                first_kf,
                camera_from_first,
                baseline,
                overdue,
            },
            attempt,
        ))
    }

    /// What the check's reconstruction `wider` of the first keyframe and `frame` means.
    /// Returns true when the map was re-initialised with `frame` as its second keyframe.
    fn decide_check(
        &mut self,
        frame: &mut Frame,
        due: DueCheck,
        wider: Result<InitialMap, InitOutcome>,
        result: &mut TrackResult,
        messages: &mut Vec<MappingInput>,
    ) -> bool {
        let DueCheck {
            first_kf,
            camera_from_first,
            baseline,
            overdue,
        } = due;
        let Some(check) = self.settings.init_check else {
            return false;
        };
        let Some(probation) = self.probation.as_mut() else {
            return false;
        };
        probation.attempts += 1;
        let wider = match wider {
            Ok(wider) => wider,
            Err(_) => {
                // After a strike the confirmation is sought on every frame until it is due.
                if overdue
                    || (probation.strikes == 0 && probation.attempts >= INIT_CHECK_MAX_ATTEMPTS)
                {
                    self.probation = None;
                }
                return false;
            }
        };
        let tracked = camera_from_first.translation.vector;
        let two_view = wider.second_camera_from_world.translation.vector;
        let disagreement = tracked.angle(&two_view).to_degrees();
        let sigma = wider.quality.direction_std_deg;
        let inconsistent = disagreement > check.min_direction_deg.max(check.sigmas * sigma)
            && sigma < probation.direction_std_deg;
        let note = format!(
            "initial map checked at frame {} against keyframe {} (frame {}): translation directions {disagreement:.2}° apart; wider pair {}",
            frame.index, first_kf.id, first_kf.frame_index, wider.quality
        );
        if !inconsistent {
            self.probation = None;
            result.note = Some(note);
            return false;
        }
        let Some(probation) = self.probation.as_mut() else {
            return false;
        };
        probation.strikes += 1;
        if probation.strikes < check.confirmations {
            // Ask again with a wider pair.
            probation.next_factor = 2.0 * baseline / probation.baseline;
            probation.next_seconds += INIT_CHECK_SECONDS;
            result.note = Some(format!("{note}: to be confirmed"));
            return false;
        }
        let Some(probation) = self.probation.take() else {
            return false;
        };
        self.reinitialise(frame, &first_kf, probation, wider, result, messages);
        result.note = Some(format!("{note}: re-initialised"));
        true
    }

    /// Replaces the map by `wider` (the first keyframe's frame and `frame`) and re-places the
    /// frames tracked in the replaced map.
    fn reinitialise(
        &mut self,
        frame: &mut Frame,
        first_kf: &Keyframe,
        probation: Probation,
        wider: InitialMap,
        result: &mut TrackResult,
        messages: &mut Vec<MappingInput>,
    ) {
        let old = std::mem::replace(&mut self.snapshot, MapSnapshot::empty());
        messages.push(MappingInput::Reset);
        if let Some(words) = &mut self.keyframe_words {
            words.clear();
        }
        self.statistics.clear();
        self.local_keyframes.clear();
        self.local_points.clear();
        let new_first = wider.first;
        let camera_from_new_first = wider.second_camera_from_world;
        // The first keyframe's features → the replacing map's points.
        let new_points: Vec<Option<MapPointId>> = wider
            .map
            .keyframe(new_first)
            .map(|kf| kf.points().to_vec())
            .unwrap_or_default();
        let mut late = Vec::new();
        let span = frame.index.saturating_sub(first_kf.frame_index).max(1) as f64;
        let motion = geometry::se3::se3_log(&camera_from_new_first);
        for kept in &probation.frames {
            let mut observations = Vec::new();
            for (j, point) in kept.points.iter().enumerate() {
                let new_point = point
                    .and_then(|p| old.point(p))
                    .and_then(|p| p.observations().get(&first_kf.id).copied())
                    .and_then(|i| new_points.get(i).copied().flatten())
                    .and_then(|p| wider.map.point(p));
                if let Some(new_point) = new_point {
                    let inv_sigma2 = 1.0 / sigma2_of_octave(kept.scale_factor(), kept.octave(j));
                    observations.push(PoseObservation::new(
                        new_point.position,
                        kept.undistorted(j),
                        inv_sigma2,
                    ));
                }
            }
            // Start from the motion spread evenly over the frames (smooth motion).
            let fraction = kept.index.saturating_sub(first_kf.frame_index) as f64 / span;
            let guess = geometry::se3::se3_exp(&(motion * fraction));
            let Ok(optimised) = multiview::optimize_pose(
                &self.settings.camera,
                &guess,
                &observations,
                &self.settings.pose_optimization,
            ) else {
                continue;
            };
            if optimised.n_inliers >= REPLACE_MIN_INLIERS {
                late.push(RelativePose {
                    frame_index: kept.index,
                    timestamp: kept.timestamp,
                    keyframe: new_first,
                    camera_from_keyframe: optimised.camera_from_world,
                });
            }
        }
        late.push(RelativePose {
            frame_index: first_kf.frame_index,
            timestamp: first_kf.timestamp,
            keyframe: new_first,
            camera_from_keyframe: Isometry3::identity(),
        });
        self.adopt(wider, frame, result, messages);
        self.probation = None;
        // `adopt` placed this frame late and the first frame as the initial one; this frame is
        // placed now, the first frame is among the re-placed ones.
        result.late.clear();
        result.initial_frame = None;
        result.replaced = late;
        result.world_from_camera = Some(frame.camera_from_world.inverse());
        result.tracked_points = frame.inlier_count();
        result.relative = Some(RelativePose {
            frame_index: frame.index,
            timestamp: frame.timestamp,
            keyframe: result.keyframe.unwrap_or(new_first),
            camera_from_keyframe: Isometry3::identity(),
        });
    }
}

fn ms_since(start: Instant) -> f64 {
    start.elapsed().as_secs_f64() * 1e3
}
