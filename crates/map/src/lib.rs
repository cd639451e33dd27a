//! The SLAM map model shared by tracking, local mapping, loop detection and sync.
//!
//! * [`Keyframe`]: a pose (`camera_from_world`), its features (shared, immutable once extracted),
//!   and per feature the map point it observes; covisibility weights and spanning-tree links.
//! * [`MapPoint`]: a 3-D position with a representative descriptor, mean viewing direction,
//!   scale-invariance distance range, observation list and found/visible counters.
//! * [`Map`]: owns both and keeps observations two-way (checked by [`Map::check_invariants`],
//!   run after every mutation in debug builds), maintains covisibility and the spanning tree.
//! * [`MapSnapshot`]: an immutable, cheaply shared copy of the map. Local mapping owns the `Map`
//!   and publishes snapshots; tracking reads the newest one and never waits for a lock
//!   (the paper's double map buffering, §III-D). Keyframe features are `Arc`-shared, so a
//!   snapshot copies only poses, associations and points.
//! * [`MapParts`]: the map as plain values without keyframe features ([`Map::to_parts`],
//!   [`Map::from_parts`] re-attaches features by keyframe id), for moving maps between
//!   processes.
//!
//! Ids are assigned by their creators: keyframe ids by tracking (it decides keyframes), map point
//! ids by the map (local mapping and initialisation create points).

mod correction;
mod ids;
mod keyframe;
mod map;
mod mapping_report;
mod messages;
mod parts;
mod point;
mod snapshot;

pub use correction::{CorrectionApplied, MapCorrection};
pub use ids::{KeyframeId, MapPointId};
pub use keyframe::{Keyframe, KeyframeFeatures};
pub use map::{CulledKeyframe, MIN_COVISIBILITY_WEIGHT, Map, MapError};
pub use mapping_report::{BaReport, StageTimes, StepReport};
pub use messages::{MappingInput, PointStatistics};
pub use parts::{KeyframeParts, MapParts, PointParts};
pub use point::MapPoint;
pub use snapshot::MapSnapshot;

/// Monocular map points with fewer observations than this are removed (ORB-SLAM's
/// `MapPoint::EraseObservation`: a monocular point needs two views to be triangulated).
pub const MIN_POINT_OBSERVATIONS: usize = 2;
