//! The payload types of the services ([`crate::services`]): fixed-size `#[repr(C)]` headers
//! and messages that iceoryx2 moves as they are, and the variable-size messages between
//! tracking and local mapping, encoded with [`crate::wire`].

use iceoryx2::prelude::ZeroCopySend;
use map::StepReport;
use map::{Map, MapParts, MappingInput};
use nalgebra::Isometry3;

use crate::wire::{self, Reader, WireError, Writer};

/// Monotonic clock in nanoseconds (`CLOCK_MONOTONIC`, the same clock in every process of the
/// machine, so stamps taken by different roles can be subtracted).
pub fn now_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; CLOCK_MONOTONIC always exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    (ts.tv_sec as u64) * 1_000_000_000 + ts.tv_nsec as u64
}

/// What a frames sample carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum FrameKind {
    /// An image of `width × height` bytes.
    Image = 0,
    /// The sequence is over (no pixels).
    EndOfStream = 1,
}

/// The user header of a frames sample; the payload is the grey image, rows packed.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("edgeslam2::FrameHeader")]
#[repr(C)]
pub struct FrameHeader {
    pub index: u64,
    pub timestamp: f64,
    pub width: u32,
    pub height: u32,
    /// [`FrameKind`] as a number.
    pub kind: u32,
    pub _reserved: u32,
    /// When the camera published the frame ("image receipt" for latency).
    pub published_ns: u64,
}

impl Default for FrameHeader {
    fn default() -> Self {
        Self {
            index: 0,
            timestamp: 0.0,
            width: 0,
            height: 0,
            kind: FrameKind::Image as u32,
            _reserved: 0,
            published_ns: 0,
        }
    }
}

/// One pose per tracked frame, tracker → control (and the supervisor, and the camera when it
/// paces itself on the tracker).
#[derive(Debug, Clone, Copy, Default, ZeroCopySend)]
#[type_name("edgeslam2::PoseMessage")]
#[repr(C)]
pub struct PoseMessage {
    pub frame_index: u64,
    pub timestamp: f64,
    /// `world_from_camera`: translation then quaternion (i, j, k, w); valid when `tracked`.
    pub world_from_camera: [f64; 7],
    pub tracked: u8,
    /// the tracking state: 0 not initialised, 1 ok, 2 recently lost, 3 lost (`runtime`'s `state_code`).
    pub state: u8,
    /// 1 on the message that ends the run (no pose).
    pub end: u8,
    /// 1 when the pose missed the tracker's deadline (frame published → pose published longer
    /// than `TrackerSettings::deadline_ms`): a late control update.
    pub late: u8,
    pub _reserved: [u8; 4],
    pub tracked_points: u32,
    /// Counter of new world frames under the pose (new map, map replaced by re-initialisation,
    /// merge into another map's frame); control re-anchors its MAVLink NED frame on a change.
    pub map_resets: u16,
    /// Counter of corrections that moved the pose within the same world (loop correction);
    /// control increments MAVLink's `reset_counter` on a change.
    pub corrections: u16,
    /// Frame published by the camera / taken by the tracker / pose published.
    pub frame_published_ns: u64,
    pub received_ns: u64,
    pub published_ns: u64,
    /// The tracker's own time for the frame (`TrackResult::timings.total_ms`).
    pub track_ms: f64,
    /// Time spent waiting for the map lock (locked-map baseline only).
    pub lock_wait_ms: f64,
}

impl PoseMessage {
    pub fn pose(&self) -> Option<Isometry3<f64>> {
        if self.tracked == 0 {
            return None;
        }
        let v = self.world_from_camera;
        let q = nalgebra::Quaternion::new(v[6], v[3], v[4], v[5]);
        Some(Isometry3::from_parts(
            nalgebra::Translation3::new(v[0], v[1], v[2]),
            nalgebra::UnitQuaternion::new_normalize(q),
        ))
    }

    pub fn set_pose(&mut self, pose: &Isometry3<f64>) {
        let t = pose.translation.vector;
        let q = pose.rotation.quaternion().coords;
        self.world_from_camera = [t.x, t.y, t.z, q.x, q.y, q.z, q.w];
        self.tracked = 1;
    }
}

/// The roles of the mobile side.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Role {
    Camera,
    Tracker,
    LocalBa,
    Control,
    /// Map sync with the edge (runs only when the run has an edge).
    Sync,
}

impl Role {
    pub const ALL: [Role; 5] = [
        Role::Camera,
        Role::Tracker,
        Role::LocalBa,
        Role::Control,
        Role::Sync,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Role::Camera => "camera",
            Role::Tracker => "tracker",
            Role::LocalBa => "local_ba",
            Role::Control => "control",
            Role::Sync => "sync",
        }
    }

    pub fn code(self) -> u8 {
        self as u8
    }

    pub fn from_code(code: u8) -> Option<Role> {
        Role::ALL.into_iter().find(|r| r.code() == code)
    }
}

impl std::str::FromStr for Role {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Role::ALL
            .into_iter()
            .find(|r| r.name() == s)
            .ok_or_else(|| format!("unknown role `{s}` (camera, tracker, local_ba, control, sync)"))
    }
}

/// Sent by every role a few times a second; the supervisor restarts a role whose heartbeats
/// stop, and the tracker learns from local mapping's that it needs a map to resume from.
#[derive(Debug, Clone, Copy, Default, ZeroCopySend)]
#[type_name("edgeslam2::Heartbeat")]
#[repr(C)]
pub struct Heartbeat {
    pub role: u8,
    /// Local mapping: 1 while it has no map to work on and needs the tracker to resume it.
    pub needs_resume: u8,
    pub _reserved: [u8; 2],
    pub pid: u32,
    pub sent_ns: u64,
    /// Role-specific progress: frames published / tracked, messages processed, poses seen.
    pub progress: u64,
    /// Local mapping: counts its requests for a resume (the tracker answers each once).
    pub resume_request: u64,
}

// ---- tracker → local mapping ----

/// One message of tracking's stream to local mapping.
#[derive(Debug)]
pub enum MapperBody {
    Mapping(MappingInput),
    /// The sequence is over: publish the final map and the run's records.
    Finish,
}

/// A message with its place in tracking's stream (numbered from 1 per tracker session).
#[derive(Debug)]
pub struct Sequenced {
    pub seq: u64,
    pub body: MapperBody,
}

impl Sequenced {
    /// A copy (maps and keyframes are cloned; keyframe features stay shared).
    pub fn duplicate(&self) -> Self {
        let body = match &self.body {
            MapperBody::Mapping(MappingInput::Initial(map)) => {
                MapperBody::Mapping(MappingInput::Initial(map.clone()))
            }
            MapperBody::Mapping(MappingInput::Keyframe {
                keyframe,
                statistics,
            }) => MapperBody::Mapping(MappingInput::Keyframe {
                keyframe: keyframe.clone(),
                statistics: statistics.clone(),
            }),
            MapperBody::Mapping(MappingInput::Reset) => MapperBody::Mapping(MappingInput::Reset),
            MapperBody::Finish => MapperBody::Finish,
        };
        Self {
            seq: self.seq,
            body,
        }
    }
}

/// What the keyframes service carries.
#[derive(Debug)]
pub enum ToMapper {
    Next {
        /// Identifies the tracker process (a restarted tracker starts a new stream).
        session: u64,
        message: Sequenced,
    },
    /// For a (re)started local mapping: the map as of the tracker's newest snapshot (with the
    /// number of the last message it contains), then every message sent after that.
    Resume {
        session: u64,
        base: Option<(u64, Map)>,
        pending: Vec<Sequenced>,
    },
}

const KIND_NEXT: u8 = 1;
const KIND_RESUME: u8 = 2;
const BODY_INITIAL: u8 = 1;
const BODY_KEYFRAME: u8 = 2;
const BODY_RESET: u8 = 3;
const BODY_FINISH: u8 = 4;
const KIND_SNAPSHOT: u8 = 3;
const KIND_STEP: u8 = 4;

fn put_sequenced(w: &mut Writer, m: &Sequenced) {
    w.u64(m.seq);
    match &m.body {
        MapperBody::Mapping(MappingInput::Initial(map)) => {
            w.u8(BODY_INITIAL);
            wire::put_full_map(w, map);
        }
        MapperBody::Mapping(MappingInput::Keyframe {
            keyframe,
            statistics,
        }) => {
            w.u8(BODY_KEYFRAME);
            wire::put_keyframe(w, keyframe);
            wire::put_statistics(w, statistics);
        }
        MapperBody::Mapping(MappingInput::Reset) => w.u8(BODY_RESET),
        MapperBody::Finish => w.u8(BODY_FINISH),
    }
}

fn get_sequenced(r: &mut Reader<'_>) -> Result<Sequenced, WireError> {
    let seq = r.u64("message number")?;
    let body = match r.u8("message body")? {
        BODY_INITIAL => {
            MapperBody::Mapping(MappingInput::Initial(Box::new(wire::get_full_map(r)?)))
        }
        BODY_KEYFRAME => {
            let keyframe = Box::new(wire::get_keyframe(r)?);
            let statistics = wire::get_statistics(r)?;
            MapperBody::Mapping(MappingInput::Keyframe {
                keyframe,
                statistics,
            })
        }
        BODY_RESET => MapperBody::Mapping(MappingInput::Reset),
        BODY_FINISH => MapperBody::Finish,
        other => {
            return Err(WireError::BadValue {
                field: "message body",
                why: format!("unknown kind {other}"),
            });
        }
    };
    Ok(Sequenced { seq, body })
}

/// Writes a [`ToMapper::Next`] without owning the message (the tracker keeps it for resumes).
pub fn encode_next(w: &mut Writer, session: u64, message: &Sequenced) {
    w.header(KIND_NEXT);
    w.u64(session);
    put_sequenced(w, message);
}

/// Writes a [`ToMapper::Resume`] from borrowed parts.
pub fn encode_resume<'a>(
    w: &mut Writer,
    session: u64,
    base: Option<(u64, &Map)>,
    pending: impl ExactSizeIterator<Item = &'a Sequenced>,
) {
    w.header(KIND_RESUME);
    w.u64(session);
    match base {
        Some((ack, map)) => {
            w.u8(1);
            w.u64(ack);
            wire::put_full_map(w, map);
        }
        None => w.u8(0),
    }
    w.len(pending.len());
    for m in pending {
        put_sequenced(w, m);
    }
}

impl ToMapper {
    pub fn encode(&self, w: &mut Writer) {
        match self {
            ToMapper::Next { session, message } => encode_next(w, *session, message),
            ToMapper::Resume {
                session,
                base,
                pending,
            } => encode_resume(
                w,
                *session,
                base.as_ref().map(|(ack, map)| (*ack, map)),
                pending.iter(),
            ),
        }
    }

    pub fn decode(bytes: &[u8]) -> Result<Self, WireError> {
        let mut r = Reader::new(bytes);
        let message = match r.header()? {
            KIND_NEXT => ToMapper::Next {
                session: r.u64("session")?,
                message: get_sequenced(&mut r)?,
            },
            KIND_RESUME => {
                let session = r.u64("session")?;
                let base = if r.bool("resume base flag")? {
                    let ack = r.u64("resume base message")?;
                    Some((ack, wire::get_full_map(&mut r)?))
                } else {
                    None
                };
                let n = r.len("resume pending messages", 9)?;
                let mut pending = Vec::with_capacity(n);
                for _ in 0..n {
                    pending.push(get_sequenced(&mut r)?);
                }
                ToMapper::Resume {
                    session,
                    base,
                    pending,
                }
            }
            other => {
                return Err(WireError::BadValue {
                    field: "message kind",
                    why: format!("{other} is not a message to local mapping"),
                });
            }
        };
        r.finish()?;
        Ok(message)
    }
}

// ---- local mapping → tracker ----

/// A map snapshot without keyframe features (the tracker re-attaches its own), latest only.
/// The final one of a run also carries the maps given up on the way and the step records.
#[derive(Debug, Clone)]
pub struct SnapshotMessage {
    /// The tracker session and the number of its last message this map contains.
    pub session: u64,
    pub ack: u64,
    pub is_final: bool,
    pub map: MapParts,
    pub retired: Vec<MapParts>,
    /// Milliseconds and report of each local-mapping step (final message only).
    pub steps: Vec<(f64, StepReport)>,
    /// When local mapping published it.
    pub published_ns: u64,
}

impl SnapshotMessage {
    pub fn encode(&self, w: &mut Writer) {
        w.header(KIND_SNAPSHOT);
        w.u64(self.session);
        w.u64(self.ack);
        w.bool(self.is_final);
        w.u64(self.published_ns);
        wire::put_map_parts(w, &self.map);
        w.len(self.retired.len());
        for m in &self.retired {
            wire::put_map_parts(w, m);
        }
        w.len(self.steps.len());
        for (ms, s) in &self.steps {
            w.f64(*ms);
            wire::put_step(w, s);
        }
    }

    pub fn decode(bytes: &[u8]) -> Result<Self, WireError> {
        let mut r = Reader::new(bytes);
        let kind = r.header()?;
        if kind != KIND_SNAPSHOT {
            return Err(WireError::BadValue {
                field: "message kind",
                why: format!("{kind} is not a map snapshot"),
            });
        }
        let session = r.u64("session")?;
        let ack = r.u64("acknowledged message")?;
        let is_final = r.bool("final flag")?;
        let published_ns = r.u64("published at")?;
        let map = wire::get_map_parts(&mut r)?;
        let n = r.len("retired maps", 17)?;
        let mut retired = Vec::with_capacity(n);
        for _ in 0..n {
            retired.push(wire::get_map_parts(&mut r)?);
        }
        let n = r.len("step records", 8)?;
        let mut steps = Vec::with_capacity(n);
        for _ in 0..n {
            let ms = r.f64("step milliseconds")?;
            steps.push((ms, wire::get_step(&mut r)?));
        }
        r.finish()?;
        Ok(Self {
            session,
            ack,
            is_final,
            map,
            retired,
            steps,
            published_ns,
        })
    }
}

// ---- local mapping → sync ----

/// One local-mapping step, for the sync role (its policy's `on_mapping_step`): the map after
/// it comes as the snapshot (latest only), so this record says which step it was and what the
/// step did. Records are queued, not latest-only: a sync role slower than local mapping merges
/// them onto the newest map rather than losing them.
#[derive(Debug, Clone)]
pub struct StepRecord {
    /// The tracker session and the number of the message the step processed (the snapshot's
    /// `ack` once it contains the step).
    pub session: u64,
    pub ack: u64,
    /// Local mapping's process and its count of steps (from 1 per process): a gap in the
    /// count is a record the sync role never saw.
    pub mapper_pid: u32,
    pub number: u64,
    /// Sequence time (s) of the frame whose message the step processed.
    pub timestamp: f64,
    pub step: StepReport,
    /// The map this step gave up (tracking lost for good), without keyframe features.
    pub retired: Option<MapParts>,
    pub published_ns: u64,
}

impl StepRecord {
    pub fn encode(&self, w: &mut Writer) {
        w.header(KIND_STEP);
        w.u64(self.session);
        w.u64(self.ack);
        w.u32(self.mapper_pid);
        w.u64(self.number);
        w.f64(self.timestamp);
        w.u64(self.published_ns);
        wire::put_step(w, &self.step);
        match &self.retired {
            Some(parts) => {
                w.bool(true);
                wire::put_map_parts(w, parts);
            }
            None => w.bool(false),
        }
    }

    pub fn decode(bytes: &[u8]) -> Result<Self, WireError> {
        let mut r = Reader::new(bytes);
        let kind = r.header()?;
        if kind != KIND_STEP {
            return Err(WireError::BadValue {
                field: "message kind",
                why: format!("{kind} is not a step record"),
            });
        }
        let session = r.u64("session")?;
        let ack = r.u64("step message")?;
        let mapper_pid = r.u32("local mapping pid")?;
        let number = r.u64("step number")?;
        let timestamp = r.f64("step timestamp")?;
        let published_ns = r.u64("published at")?;
        let step = wire::get_step(&mut r)?;
        let retired = if r.bool("retired map flag")? {
            Some(wire::get_map_parts(&mut r)?)
        } else {
            None
        };
        r.finish()?;
        Ok(Self {
            session,
            ack,
            mapper_pid,
            number,
            timestamp,
            step,
            retired,
            published_ns,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use map::KeyframeId;

    #[test]
    fn step_records_round_trip_and_bad_bytes_are_refused() {
        let record = StepRecord {
            session: 9,
            ack: 31,
            mapper_pid: 4242,
            number: 17,
            timestamp: 3.25,
            step: StepReport {
                keyframe: Some(KeyframeId(12)),
                points_created: 80,
                keyframes_culled: vec![KeyframeId(3)],
                n_keyframes: 20,
                n_points: 1500,
                ..StepReport::default()
            },
            retired: Some(MapParts::default()),
            published_ns: 77,
        };
        let mut w = Writer::reuse(Vec::new());
        record.encode(&mut w);
        let back = StepRecord::decode(&w.buf).unwrap();
        assert_eq!(
            (back.session, back.ack, back.mapper_pid, back.number),
            (9, 31, 4242, 17)
        );
        assert_eq!(back.timestamp, 3.25);
        assert_eq!(back.published_ns, 77);
        assert_eq!(back.step, record.step);
        assert!(back.retired.is_some_and(|p| p.keyframes.is_empty()));
        for cut in 0..w.buf.len() {
            assert!(StepRecord::decode(&w.buf[..cut]).is_err(), "cut at {cut}");
        }
        // Another message kind is not a step record.
        let mut other = w.buf.clone();
        // The header is magic (u32), version (u16), kind (u8).
        other[6] = KIND_SNAPSHOT;
        assert!(StepRecord::decode(&other).is_err());
    }
}
