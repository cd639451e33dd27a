//! Monocular tracking for edgeslam2, in the ORB-SLAM family.
//!
//! [`Tracker::track`] takes a grey image and returns the camera pose and the tracking state
//! (`NOT_INITIALISED` / `OK` / `RECENTLY_LOST` / `LOST`), plus messages for local mapping
//! (the initial map, new keyframes with their point statistics, a reset). It reads the map only
//! through the [`map::MapSnapshot`] local mapping publishes ([`Tracker::set_snapshot`]), so it
//! never waits for a lock and never writes to the map (the paper's delay-deterministic tracking,
//! §III-D).
//!
//! Per frame: ORB extraction (features crate) → motion-model projection search against the last
//! frame, or descriptor matching against the reference keyframe → pose optimisation (multiview)
//! → local-map projection search → pose optimisation → keyframe decision. Initialisation is
//! two-view (H/F in parallel RANSAC, triangulation, global BA, median depth 1); relocalisation is
//! candidate keyframes → matches → PnP RANSAC → optimisation → guided search.

mod frame;
mod init_worker;
mod initializer;
mod relocalization;
pub mod search;
mod tracker;

pub use frame::Frame;
pub use init_worker::WorkerPlacement;
pub use initializer::{
    InitOutcome, InitQuality, InitQualityGate, InitialMap, Initializer, global_bundle_adjustment,
    relative_pose_uncertainty,
};
pub use tracker::{
    DEFAULT_DEADLINE_MS, InitCheck, RelativePose, StageTimings, TrackDiagnostics, TrackResult,
    Tracker, TrackerError, TrackerSettings, TrackingState,
};
