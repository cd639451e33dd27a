//! What tracking sends to local mapping. The only way back is the published [`MapSnapshot`].
//!
//! [`MapSnapshot`]: crate::MapSnapshot

use crate::ids::MapPointId;
use crate::keyframe::Keyframe;
use crate::map::Map;

/// How often tracking predicted a point in view and how often it matched it, accumulated since
/// the previous message (ORB-SLAM's `IncreaseVisible` / `IncreaseFound`, batched so tracking never
/// writes to the map).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PointStatistics {
    pub point: MapPointId,
    pub visible: u32,
    pub found: u32,
}

/// A message from tracking to local mapping.
#[derive(Debug)]
pub enum MappingInput {
    /// A freshly initialised map (two keyframes and their triangulated points, already bundle
    /// adjusted and scaled); local mapping takes ownership of it.
    Initial(Box<Map>),
    /// A new keyframe with its feature → map point associations, plus the counters of the
    /// frames tracked since the previous message.
    Keyframe {
        keyframe: Box<Keyframe>,
        statistics: Vec<PointStatistics>,
    },
    /// Tracking was lost for good: the current map stops being the active one and mapping
    /// starts over with the next `Initial`.
    Reset,
}
