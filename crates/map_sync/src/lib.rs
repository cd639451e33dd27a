//! Map synchronisation between one agent and the edge: *when* the mobile sends *what* of its
//! map. The policies sit behind one trait, [`SyncPolicy`], fed by what local mapping and
//! tracking do; each returns [`Upload`]s (payload bytes and a message kind) that the caller puts
//! on the network:
//!
//! * [`EventPolicy`] — the paper's event-responsive sync (§III-B): Event 1 (a loop candidate,
//!   [`SyncPolicy::on_loop_candidate`]) uploads every element not yet synced; Event 2 keeps an
//!   LRU queue of keyframes (new keyframes and those local BA touched go to the front; those
//!   untouched for [`COOL_DOWN_STEPS`] mapping steps move to the stable submap) and uploads the
//!   stable submap once it holds more than [`STABLE_SUBMAP_KEYFRAMES`] keyframes; Event 3 (the
//!   map given up after tracking was lost for good) uploads the old map's unsynced elements.
//!   Uploads are `map_codec` submaps, trimmed (§III-C).
//! * [`PeriodicPolicy`] — the Edge-SLAM / edgeSLAM baseline: local mapping runs on the edge
//!   ([`PeriodicEdge`]); the mobile ships every keyframe whole and tracks against the local map
//!   the edge sends back every [`PERIODIC_MAP_PERIOD_S`].
//! * [`MapitPolicy`] — SwarmMap's Mapit (§3.2): a log of typed map operations, aggregated
//!   (overwritten ops keep the last, stackable ops merge, unique ops are kept) and pushed every
//!   [`MAPIT_PERIOD_S`]; the edge replays it ([`mapit::apply`]).
//! * [`NonePolicy`] — everything on the mobile; the final map goes up once at the end.
//!
//! The edge's half of the protocol is here too: [`MapReplica`] (the agent's maps as the edge
//! knows them) and [`apply_upload`]. Time is the sequence's (frame timestamps, seconds), so a
//! run is reproducible whatever the machine's speed.
//!
//! What counts as "changed": a keyframe's pose or point associations, a point's position (as
//! sent, f32) or descriptor. A point goes up with every keyframe upload that observes it (the
//! codec codes a point's observation descriptors together), otherwise only when it changed.

pub mod event;
pub mod fingerprint;
pub mod mapit;
pub mod messages;
pub mod network;
pub mod periodic;
pub mod pipeline;
pub mod replica;
pub mod testing;
mod wire;

use std::fmt;

use local_ba::StepReport;
use map::{Map, MappingInput};

pub use event::{COOL_DOWN_STEPS, EventPolicy, STABLE_SUBMAP_KEYFRAMES};
pub use mapit::{MAPIT_PERIOD_S, MapOp, MapitPolicy};
pub use messages::{Control, LoopCorrection, MapUpdate, SubmapUpload, UploadEvent};
pub use periodic::{PERIODIC_MAP_PERIOD_S, PeriodicEdge, PeriodicPolicy};
pub use pipeline::{PipelineError, SyncLink, SyncedSlam};
pub use replica::{Applied, MapReplica, ReplicaMap};

/// Why a payload was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum PayloadError {
    #[error("{what}: input ends at byte {at}, {needed} more needed")]
    Truncated {
        what: &'static str,
        at: usize,
        needed: usize,
    },
    #[error(
        "{what}: payload version {got}, this build reads {}",
        messages::PAYLOAD_VERSION
    )]
    Version { what: &'static str, got: u8 },
    #[error("{what}: {why}")]
    Invalid { what: &'static str, why: String },
    #[error("submap: {0}")]
    Codec(#[from] map_codec::DecodeError),
}

/// Why an upload could not be built.
#[derive(Debug, thiserror::Error)]
pub enum SyncError {
    #[error("encoding a submap: {0}")]
    Encode(#[from] map_codec::EncodeError),
}

/// The kind of message an upload travels as (the network names them the same).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum UploadKind {
    Submap,
    Keyframe,
    MapOps,
    Control,
}

/// One message for the edge.
#[derive(Clone, PartialEq)]
pub struct Upload {
    pub kind: UploadKind,
    pub payload: Vec<u8>,
    /// Sequence time (s) of the oldest change this message carries (the start of its map
    /// update delay).
    pub changed_at: f64,
    /// Keyframes and points it carries (for logs and the conformance tests).
    pub keyframes: usize,
    pub points: usize,
}

impl fmt::Debug for Upload {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Upload")
            .field("kind", &self.kind)
            .field("bytes", &self.payload.len())
            .field("changed_at", &self.changed_at)
            .field("keyframes", &self.keyframes)
            .field("points", &self.points)
            .finish()
    }
}

/// What the mobile's loop detector found, for the edge to verify.
#[derive(Clone, Debug, PartialEq)]
pub struct LoopHint {
    pub query: map::KeyframeId,
    /// Best first.
    pub candidates: Vec<map::KeyframeId>,
    pub camera: geometry::PinholeCamera,
}

/// How often each event fired.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct EventCounts {
    pub loop_candidates: u64,
    pub stable: u64,
    pub new_map: u64,
    pub final_uploads: u64,
    pub periodic: u64,
}

/// A sync policy. Calls arrive in the order things happen on the device; `now` is the
/// sequence time (s) of the frame being processed. Everything a call returns goes to the edge
/// in order.
pub trait SyncPolicy: Send {
    /// `event`, `periodic`, `mapit` or `none`.
    fn name(&self) -> &'static str;

    /// Whether local mapping runs on the device (every policy but `periodic`).
    fn maps_on_device(&self) -> bool {
        true
    }

    /// A message tracking sends to local mapping (before local mapping, if on the device,
    /// processes it).
    fn on_mapping_input(
        &mut self,
        _input: &MappingInput,
        _now: f64,
    ) -> Result<Vec<Upload>, SyncError> {
        Ok(Vec::new())
    }

    /// After a local-mapping step on the device: `map` is the map after it.
    fn on_mapping_step(
        &mut self,
        map: &Map,
        step: &StepReport,
        now: f64,
    ) -> Result<Vec<Upload>, SyncError>;

    /// Event 1: the loop detector found candidates in `map` (`hint`: which, for the edge).
    fn on_loop_candidate(
        &mut self,
        map: &Map,
        hint: &LoopHint,
        now: f64,
    ) -> Result<Vec<Upload>, SyncError>;

    /// Event 3: `retired` stopped being the active map (tracking lost, relocalisation failed).
    fn on_map_retired(&mut self, retired: &Map, now: f64) -> Result<Vec<Upload>, SyncError>;

    /// Once per frame, after tracking (timers).
    fn on_frame(&mut self, _map: &Map, _now: f64) -> Result<Vec<Upload>, SyncError> {
        Ok(Vec::new())
    }

    /// The run ends: whatever the edge does not have yet.
    fn finish(&mut self, map: &Map, now: f64) -> Result<Vec<Upload>, SyncError>;

    fn events(&self) -> EventCounts;
}

/// The policy named `name` for agent `agent`.
pub fn policy_by_name(name: &str, agent: u32) -> Option<Box<dyn SyncPolicy>> {
    Some(match name {
        "event" => Box::new(EventPolicy::new(agent, event::EventConfig::default())),
        "periodic" => Box::new(PeriodicPolicy::new()),
        "mapit" => Box::new(MapitPolicy::new()),
        "none" => Box::new(NonePolicy::new(agent)),
        _ => return None,
    })
}

/// The names [`policy_by_name`] knows.
pub const POLICY_NAMES: [&str; 4] = ["event", "periodic", "mapit", "none"];

/// Applies one upload to the edge's replica (submap and map-op uploads; keyframes belong to
/// [`PeriodicEdge`], control to the session).
pub fn apply_upload(
    replica: &mut MapReplica,
    kind: UploadKind,
    payload: &[u8],
) -> Result<Applied, PayloadError> {
    match kind {
        UploadKind::Submap => {
            let upload = SubmapUpload::decode(payload)?;
            let submap = map_codec::decode(&upload.codec)?;
            let map = replica.map_mut(upload.map_id);
            let mut applied = if upload.event == messages::UploadEvent::Supplement {
                map.add_observations(&submap)
            } else {
                map.merge_submap(&submap)
            };
            applied.removed = map.remove(&upload.removed_keyframes, &upload.removed_points);
            Ok(applied)
        }
        UploadKind::MapOps => mapit::apply(replica, payload),
        UploadKind::Keyframe | UploadKind::Control => Err(PayloadError::Invalid {
            what: "upload",
            why: format!("{kind:?} messages do not change the replica"),
        }),
    }
}

/// `none`: the final map (and any map given up) once, at the end, untrimmed.
#[derive(Debug)]
pub struct NonePolicy {
    agent: u32,
    map_id: u32,
    retired: Vec<(u32, Map, f64)>,
    first_change: Option<f64>,
    events: EventCounts,
}

impl NonePolicy {
    pub fn new(agent: u32) -> Self {
        Self {
            agent,
            map_id: 0,
            retired: Vec::new(),
            first_change: None,
            events: EventCounts::default(),
        }
    }

    fn whole(&self, map: &Map, map_id: u32, changed_at: f64) -> Result<Upload, SyncError> {
        let submap = map_codec::Submap::from_map(map, self.agent, map_id, map.epoch());
        let codec = map_codec::encode(&submap, &map_codec::CodecConfig::default())?;
        Ok(Upload {
            kind: UploadKind::Submap,
            payload: SubmapUpload {
                event: UploadEvent::Final,
                map_id,
                removed_keyframes: Vec::new(),
                removed_points: Vec::new(),
                codec,
            }
            .encode(),
            changed_at,
            keyframes: submap.keyframes.len(),
            points: submap.points.len(),
        })
    }
}

impl SyncPolicy for NonePolicy {
    fn name(&self) -> &'static str {
        "none"
    }

    fn on_mapping_step(
        &mut self,
        _map: &Map,
        _step: &StepReport,
        now: f64,
    ) -> Result<Vec<Upload>, SyncError> {
        self.first_change.get_or_insert(now);
        Ok(Vec::new())
    }

    fn on_loop_candidate(
        &mut self,
        _map: &Map,
        _hint: &LoopHint,
        _now: f64,
    ) -> Result<Vec<Upload>, SyncError> {
        Ok(Vec::new())
    }

    fn on_map_retired(&mut self, retired: &Map, now: f64) -> Result<Vec<Upload>, SyncError> {
        self.retired.push((
            self.map_id,
            retired.clone(),
            self.first_change.unwrap_or(now),
        ));
        self.map_id += 1;
        self.first_change = None;
        Ok(Vec::new())
    }

    fn finish(&mut self, map: &Map, now: f64) -> Result<Vec<Upload>, SyncError> {
        let mut out = Vec::new();
        for (id, m, at) in std::mem::take(&mut self.retired) {
            out.push(self.whole(&m, id, at)?);
            self.events.final_uploads += 1;
        }
        if map.n_keyframes() > 0 {
            out.push(self.whole(map, self.map_id, self.first_change.unwrap_or(now))?);
            self.events.final_uploads += 1;
        }
        Ok(out)
    }

    fn events(&self) -> EventCounts {
        self.events
    }
}
