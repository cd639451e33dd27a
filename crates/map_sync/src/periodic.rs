//! The decoupled baseline (Edge-SLAM, edgeSLAM): local mapping on the edge. The mobile sends
//! tracking's every message to local mapping — each new keyframe whole, with every feature —
//! and tracks against the local map the edge sends back every [`PERIODIC_MAP_PERIOD_S`].

use geometry::PinholeCamera;
use local_ba::{LocalMapper, LocalMappingSettings, StepReport};
use map::{KeyframeId, Map, MappingInput};
use map_codec::{CodecConfig, KeypointLattice, Submap};

use crate::messages::{MapUpdate, decode_mapping_input, encode_mapping_input};
use crate::replica::{Applied, MapReplica};
use crate::{Control, EventCounts, PayloadError, SyncError, SyncPolicy, Upload, UploadKind};

/// How often the mobile gets the edge's local map: the range is 2–5 s (Edge-SLAM
/// sends every 5 s); 2 s, the low end, gives the baseline its best accuracy.
pub const PERIODIC_MAP_PERIOD_S: f64 = 2.0;

/// The mobile half: ships mapping input, asks for the local map on time.
#[derive(Debug, Default)]
pub struct PeriodicPolicy {
    map_id: u32,
    newest_keyframe: Option<KeyframeId>,
    next_request: Option<f64>,
    events: EventCounts,
}

impl PeriodicPolicy {
    pub fn new() -> Self {
        Self::default()
    }
}

impl SyncPolicy for PeriodicPolicy {
    fn name(&self) -> &'static str {
        "periodic"
    }

    fn maps_on_device(&self) -> bool {
        false
    }

    fn on_mapping_input(
        &mut self,
        input: &MappingInput,
        now: f64,
    ) -> Result<Vec<Upload>, SyncError> {
        let (keyframes, points) = match input {
            MappingInput::Initial(map) => {
                self.newest_keyframe = map.last_keyframe().map(|k| k.id);
                (map.n_keyframes(), map.n_points())
            }
            MappingInput::Keyframe { keyframe, .. } => {
                self.newest_keyframe = Some(keyframe.id);
                (1, 0)
            }
            MappingInput::Reset => (0, 0),
        };
        let upload = Upload {
            kind: UploadKind::Keyframe,
            payload: encode_mapping_input(self.map_id, input),
            changed_at: now,
            keyframes,
            points,
        };
        if matches!(input, MappingInput::Reset) {
            self.events.new_map += 1;
            self.map_id += 1;
        }
        Ok(vec![upload])
    }

    fn on_mapping_step(
        &mut self,
        _map: &Map,
        _step: &StepReport,
        _now: f64,
    ) -> Result<Vec<Upload>, SyncError> {
        Ok(Vec::new())
    }

    fn on_loop_candidate(
        &mut self,
        _map: &Map,
        _hint: &crate::LoopHint,
        _now: f64,
    ) -> Result<Vec<Upload>, SyncError> {
        // The edge holds the map and detects loops itself.
        Ok(Vec::new())
    }

    fn on_map_retired(&mut self, _retired: &Map, _now: f64) -> Result<Vec<Upload>, SyncError> {
        Ok(Vec::new())
    }

    fn on_frame(&mut self, _map: &Map, now: f64) -> Result<Vec<Upload>, SyncError> {
        let Some(newest) = self.newest_keyframe else {
            return Ok(Vec::new());
        };
        let due = *self.next_request.get_or_insert(now + PERIODIC_MAP_PERIOD_S);
        if now < due {
            return Ok(Vec::new());
        }
        self.next_request = Some(due + PERIODIC_MAP_PERIOD_S);
        self.events.periodic += 1;
        Ok(vec![Upload {
            kind: UploadKind::Control,
            payload: Control::RequestMap {
                newest_keyframe: newest.0,
            }
            .encode(),
            changed_at: now,
            keyframes: 0,
            points: 0,
        }])
    }

    fn finish(&mut self, _map: &Map, _now: f64) -> Result<Vec<Upload>, SyncError> {
        // Every keyframe already went up as it was made.
        Ok(Vec::new())
    }

    fn events(&self) -> EventCounts {
        self.events
    }
}

/// The edge half: one agent's local mapping.
#[derive(Debug)]
pub struct PeriodicEdge {
    agent: u32,
    mapper: LocalMapper,
    map_id: u32,
    retired: Vec<(u32, Map)>,
}

impl PeriodicEdge {
    pub fn new(
        agent: u32,
        settings: LocalMappingSettings,
    ) -> Result<Self, local_ba::LocalMappingError> {
        Ok(Self {
            agent,
            mapper: LocalMapper::with_checked_settings(settings)?,
            map_id: 0,
            retired: Vec::new(),
        })
    }

    /// Runs local mapping on one shipped message. A message local mapping refuses (say, a
    /// keyframe before any initial map) is an error for that message only.
    pub fn apply(&mut self, payload: &[u8]) -> Result<Applied, PayloadError> {
        let (map_id, input) = decode_mapping_input(payload)?;
        let is_reset = matches!(input, MappingInput::Reset);
        let initial = matches!(input, MappingInput::Initial(_));
        self.mapper
            .process(input)
            .map_err(|e| PayloadError::Invalid {
                what: "local mapping on the edge",
                why: e.to_string(),
            })?;
        if let Some(retired) = self.mapper.take_retired_map() {
            self.retired.push((self.map_id, retired));
        }
        if is_reset || initial {
            self.map_id = map_id;
        }
        let step = self.mapper.last_step();
        Ok(Applied {
            keyframes: usize::from(step.keyframe.is_some() || initial),
            points: step.points_created,
            removed: step.points_culled + step.keyframes_culled.len(),
            skipped: 0,
        })
    }

    pub fn map(&self) -> &Map {
        self.mapper.map()
    }

    /// The local map around the newest keyframe — local BA's window (the keyframe, its
    /// covisible keyframes and the keyframes that see their points) — plus the map's origin
    /// keyframe, whose presence makes the mobile's tracker take the rebuilt map as a newer
    /// version of its own map (it follows only snapshots with the same origin).
    pub fn local_map_update(&self, codec: &CodecConfig) -> Result<Option<Vec<u8>>, SyncError> {
        let map = self.mapper.map();
        let Some(newest) = map.last_keyframe().map(|k| k.id) else {
            return Ok(None);
        };
        let mut keyframes = match local_ba::local_window(map, newest) {
            Ok(w) => {
                let mut k = w.local_keyframes;
                k.extend(w.fixed_keyframes);
                k
            }
            Err(_) => vec![newest],
        };
        keyframes.extend(map.origin());
        let submap =
            Submap::from_map_keyframes(map, &keyframes, self.agent, self.map_id, map.epoch());
        let codec = map_codec::encode(&submap, codec)?;
        Ok(Some(
            MapUpdate {
                map_id: self.map_id,
                newest_keyframe: newest.0,
                codec,
            }
            .encode(),
        ))
    }

    /// Every map of the agent as the edge holds it.
    pub fn replica(&self) -> MapReplica {
        let mut r = MapReplica::default();
        for (id, m) in &self.retired {
            r.maps.insert(*id, MapReplica::from_map(m, *id));
        }
        if self.mapper.map().n_keyframes() > 0 {
            r.maps.insert(
                self.map_id,
                MapReplica::from_map(self.mapper.map(), self.map_id),
            );
        }
        r
    }
}

/// Why a down map could not be used.
#[derive(Debug, thiserror::Error)]
pub enum MapUpdateError {
    #[error(transparent)]
    Payload(#[from] PayloadError),
    #[error("rebuilding the map: {0}")]
    Rebuild(#[from] map_codec::ToMapError),
}

/// The mobile's side of a map update: the trackable map it carries.
pub fn rebuild_map_update(
    payload: &[u8],
    camera: &PinholeCamera,
    lattice: KeypointLattice,
) -> Result<(MapUpdate, Map), MapUpdateError> {
    let update = MapUpdate::decode(payload)?;
    let submap = map_codec::decode(&update.codec).map_err(PayloadError::from)?;
    let rebuilt = submap.to_map(camera, lattice)?;
    Ok((update, rebuilt.map))
}
