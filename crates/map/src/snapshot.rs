use std::ops::Deref;
use std::sync::Arc;

use crate::map::Map;

/// An immutable copy of the map at one epoch, shared by reference counting. Readers (tracking)
/// hold one for as long as they like; the writer (local mapping) keeps mutating its own `Map`
/// and publishes the next snapshot — nobody waits for anybody.
#[derive(Clone, Debug)]
pub struct MapSnapshot(Arc<Map>);

impl MapSnapshot {
    pub(crate) fn new(map: Map) -> Self {
        Self(Arc::new(map))
    }

    /// Wraps a map received from elsewhere (another process) as it is, epoch unchanged.
    pub fn from_map(map: Map) -> Self {
        Self(Arc::new(map))
    }

    /// The empty map of a system that has not initialised yet.
    pub fn empty() -> Self {
        Self(Arc::new(Map::new()))
    }
}

impl Deref for MapSnapshot {
    type Target = Map;
    fn deref(&self) -> &Map {
        &self.0
    }
}
