//! The tracker's journal (issue 24): what a restarted tracker needs to resume in place and
//! that lives nowhere else. Local mapping keeps the map, and its newest snapshot stays in
//! shared memory; but a snapshot carries no keyframe features (the tracker re-attaches its
//! own), and the run's per-frame records exist only in the tracking process until the end.
//! So the tracker's map link appends, off the tracker core, every message it sends to local
//! mapping (keyframes with their features, in their wire form) and every frame's result to
//! one file; a restarted tracker reads it back, rebuilds the newest snapshot with those
//! features, continues the same message stream (same session, next number) and writes one
//! report over the whole run.
//!
//! Records are `[kind u8][length u32 LE][payload]`, appended and handed to the kernel
//! (`write(2)`) after every batch, so a SIGKILL loses at most what was still queued; a torn
//! last record (killed mid-write) is ignored on reading.

use std::fs::File;
use std::io::Write as _;
use std::path::{Path, PathBuf};

use map::KeyframeId;
use nalgebra::Isometry3;
use tracker::{RelativePose, StageTimings, TrackDiagnostics, TrackResult, TrackingState};

use crate::RuntimeError;
use ipc::messages::{Sequenced, ToMapper, encode_next};
use ipc::wire::{Reader, WireError, Writer, get_pose, put_pose};

const KIND_SESSION: u8 = 1;
const KIND_MESSAGE: u8 = 2;
const KIND_FRAME: u8 = 3;
/// Kind and length before each payload.
const RECORD_HEAD: usize = 5;

/// Where the tracker of a run writing to `out` keeps its journal.
pub fn path_in(out: &Path) -> PathBuf {
    out.join("tracker_journal.bin")
}

/// Appends records; the bytes go to the kernel at every [`JournalWriter::flush`].
#[derive(Debug)]
pub struct JournalWriter {
    path: PathBuf,
    file: File,
    buf: Vec<u8>,
    scratch: Vec<u8>,
}

impl JournalWriter {
    /// Starts a fresh journal (a first tracker) or appends to one (a restarted tracker).
    pub fn open(path: &Path, fresh: bool) -> Result<Self, RuntimeError> {
        let file = std::fs::OpenOptions::new()
            .create(true)
            .append(!fresh)
            .write(true)
            .truncate(fresh)
            .open(path)
            .map_err(|source| RuntimeError::Io {
                path: path.to_path_buf(),
                source,
            })?;
        Ok(Self {
            path: path.to_path_buf(),
            file,
            buf: Vec::new(),
            scratch: Vec::new(),
        })
    }

    fn record(&mut self, kind: u8, payload: &[u8]) {
        self.buf.push(kind);
        self.buf.extend_from_slice(
            &u32::try_from(payload.len())
                .unwrap_or(u32::MAX)
                .to_le_bytes(),
        );
        self.buf.extend_from_slice(payload);
    }

    pub fn session(&mut self, session: u64) {
        self.record(KIND_SESSION, &session.to_le_bytes());
    }

    /// A message to local mapping, as it goes on the wire.
    pub fn message(&mut self, session: u64, message: &Sequenced) {
        let mut w = Writer::reuse(std::mem::take(&mut self.scratch));
        encode_next(&mut w, session, message);
        self.record(KIND_MESSAGE, &w.buf);
        self.scratch = w.buf;
    }

    pub fn frame(&mut self, result: &TrackResult) {
        let mut w = Writer::reuse(std::mem::take(&mut self.scratch));
        put_result(&mut w, result);
        self.record(KIND_FRAME, &w.buf);
        self.scratch = w.buf;
    }

    /// Hands what was recorded to the kernel (survives the process being killed).
    pub fn flush(&mut self) -> Result<(), RuntimeError> {
        if self.buf.is_empty() {
            return Ok(());
        }
        self.file
            .write_all(&self.buf)
            .map_err(|source| RuntimeError::Io {
                path: self.path.clone(),
                source,
            })?;
        self.buf.clear();
        Ok(())
    }
}

/// Reads a journal while the tracker writes it (the sync role takes keyframe features from
/// it: snapshots carry none): each [`JournalTail::poll`] returns the messages recorded since
/// the last one. A record still being written is read at the next poll.
#[derive(Debug)]
pub struct JournalTail {
    path: PathBuf,
    /// Bytes of the file consumed (whole records).
    offset: u64,
    pending: Vec<u8>,
}

impl JournalTail {
    pub fn new(path: &Path) -> Self {
        Self {
            path: path.to_path_buf(),
            offset: 0,
            pending: Vec::new(),
        }
    }

    /// The messages appended since the last call (none while the file does not exist yet).
    pub fn poll(&mut self) -> Result<Vec<Sequenced>, RuntimeError> {
        use std::io::{Read as _, Seek as _, SeekFrom};
        let io = |source| RuntimeError::Io {
            path: self.path.clone(),
            source,
        };
        let mut file = match File::open(&self.path) {
            Ok(f) => f,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
            Err(e) => return Err(io(e)),
        };
        let read_from = self.offset + self.pending.len() as u64;
        file.seek(SeekFrom::Start(read_from)).map_err(io)?;
        file.read_to_end(&mut self.pending).map_err(io)?;
        let mut out = Vec::new();
        let mut pos = 0;
        while self.pending.len() - pos >= RECORD_HEAD {
            let kind = self.pending[pos];
            let mut len = [0u8; 4];
            len.copy_from_slice(&self.pending[pos + 1..pos + RECORD_HEAD]);
            let len = u32::from_le_bytes(len) as usize;
            let Some(payload) = self.pending.get(pos + RECORD_HEAD..pos + RECORD_HEAD + len) else {
                break;
            };
            if kind == KIND_MESSAGE {
                match ToMapper::decode(payload) {
                    Ok(ToMapper::Next { message, .. }) => out.push(message),
                    Ok(ToMapper::Resume { .. }) => {}
                    Err(e) => eprintln!("journal: an undecodable message skipped: {e}"),
                }
            }
            pos += RECORD_HEAD + len;
        }
        self.pending.drain(..pos);
        self.offset += pos as u64;
        Ok(out)
    }
}

/// What a journal holds, in order.
#[derive(Debug, Default)]
pub struct Journal {
    /// The session of the message stream (the first tracker's).
    pub session: Option<u64>,
    pub messages: Vec<Sequenced>,
    pub frames: Vec<TrackResult>,
    /// Bytes of a torn or undecodable tail that were ignored.
    pub ignored_bytes: usize,
}

impl Journal {
    pub fn read(path: &Path) -> Result<Self, RuntimeError> {
        let bytes = std::fs::read(path).map_err(|source| RuntimeError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Ok(Self::parse(&bytes))
    }

    /// Every whole record; reading stops at the first torn or undecodable one.
    pub fn parse(bytes: &[u8]) -> Self {
        let mut journal = Journal::default();
        let mut pos = 0;
        while bytes.len() - pos >= RECORD_HEAD {
            let kind = bytes[pos];
            let mut len = [0u8; 4];
            len.copy_from_slice(&bytes[pos + 1..pos + RECORD_HEAD]);
            let len = u32::from_le_bytes(len) as usize;
            let Some(payload) = bytes.get(pos + RECORD_HEAD..pos + RECORD_HEAD + len) else {
                break;
            };
            if journal.take(kind, payload).is_err() {
                break;
            }
            pos += RECORD_HEAD + len;
        }
        journal.ignored_bytes = bytes.len() - pos;
        journal
    }

    fn take(&mut self, kind: u8, payload: &[u8]) -> Result<(), WireError> {
        match kind {
            KIND_SESSION => {
                let mut r = Reader::new(payload);
                self.session = Some(r.u64("journal session")?);
                r.finish()
            }
            KIND_MESSAGE => match ToMapper::decode(payload)? {
                ToMapper::Next { session, message } => {
                    self.session.get_or_insert(session);
                    self.messages.push(message);
                    Ok(())
                }
                ToMapper::Resume { .. } => Err(WireError::BadValue {
                    field: "journal message",
                    why: "a resume is never journalled".into(),
                }),
            },
            KIND_FRAME => {
                let mut r = Reader::new(payload);
                self.frames.push(get_result(&mut r)?);
                r.finish()
            }
            other => Err(WireError::BadValue {
                field: "journal record",
                why: format!("unknown kind {other}"),
            }),
        }
    }

    /// One past the largest keyframe id the journalled messages hold: where a restarted
    /// tracker numbers on (ids stay unique across the restart).
    pub fn next_keyframe_id(&self) -> KeyframeId {
        let mut next = 0;
        for m in &self.messages {
            if let ipc::messages::MapperBody::Mapping(input) = &m.body {
                match input {
                    map::MappingInput::Initial(map) => {
                        for kf in map.keyframes() {
                            next = next.max(kf.id.0 + 1);
                        }
                    }
                    map::MappingInput::Keyframe { keyframe, .. } => {
                        next = next.max(keyframe.id.0 + 1);
                    }
                    map::MappingInput::Reset => {}
                }
            }
        }
        KeyframeId(next)
    }
}

fn state_code(state: TrackingState) -> u8 {
    match state {
        TrackingState::NotInitialised => 0,
        TrackingState::Ok => 1,
        TrackingState::RecentlyLost => 2,
        TrackingState::Lost => 3,
    }
}

fn state_of(code: u8) -> Result<TrackingState, WireError> {
    Ok(match code {
        0 => TrackingState::NotInitialised,
        1 => TrackingState::Ok,
        2 => TrackingState::RecentlyLost,
        3 => TrackingState::Lost,
        other => {
            return Err(WireError::BadValue {
                field: "tracking state",
                why: format!("unknown state {other}"),
            });
        }
    })
}

fn put_option_pose(w: &mut Writer, pose: Option<&Isometry3<f64>>) {
    w.bool(pose.is_some());
    if let Some(p) = pose {
        put_pose(w, p);
    }
}

fn get_option_pose(r: &mut Reader<'_>) -> Result<Option<Isometry3<f64>>, WireError> {
    Ok(if r.bool("pose flag")? {
        Some(get_pose(r, "pose")?)
    } else {
        None
    })
}

fn put_relative(w: &mut Writer, p: &RelativePose) {
    w.usize(p.frame_index);
    w.f64(p.timestamp);
    w.u64(p.keyframe.0);
    put_pose(w, &p.camera_from_keyframe);
}

/// Bytes of one [`put_relative`].
const RELATIVE_BYTES: usize = 8 + 8 + 8 + 7 * 8;

fn get_relative(r: &mut Reader<'_>) -> Result<RelativePose, WireError> {
    Ok(RelativePose {
        frame_index: r.usize("relative frame")?,
        timestamp: r.f64("relative timestamp")?,
        keyframe: KeyframeId(r.u64("relative keyframe")?),
        camera_from_keyframe: get_pose(r, "camera_from_keyframe")?,
    })
}

fn put_option_relative(w: &mut Writer, p: Option<&RelativePose>) {
    w.bool(p.is_some());
    if let Some(p) = p {
        put_relative(w, p);
    }
}

fn get_option_relative(r: &mut Reader<'_>) -> Result<Option<RelativePose>, WireError> {
    Ok(if r.bool("relative flag")? {
        Some(get_relative(r)?)
    } else {
        None
    })
}

fn put_result(w: &mut Writer, t: &TrackResult) {
    w.usize(t.frame_index);
    w.f64(t.timestamp);
    w.u8(state_code(t.state));
    put_option_pose(w, t.world_from_camera.as_ref());
    w.usize(t.tracked_points);
    w.usize(t.features);
    w.bool(t.keyframe.is_some());
    w.u64(t.keyframe.map_or(0, |k| k.0));
    put_option_relative(w, t.relative.as_ref());
    put_option_relative(w, t.initial_frame.as_ref());
    w.len(t.late.len());
    for (p, pose) in &t.late {
        put_relative(w, p);
        put_pose(w, pose);
    }
    w.len(t.replaced.len());
    for p in &t.replaced {
        put_relative(w, p);
    }
    w.bool(t.keyframe_deferred);
    w.bool(t.missed_deadline);
    let s = &t.timings;
    for v in [
        s.extraction_ms,
        s.matching_ms,
        s.pose_estimation_ms,
        s.pose_optimisation_ms,
        s.total_ms,
        s.local_map_ms,
        s.initialisation_ms,
        s.relocalisation_ms,
        s.init_check_ms,
        s.keyframe_ms,
    ] {
        w.f64(v);
    }
    let d = &t.diagnostics;
    for v in [
        d.motion_model_matches,
        d.motion_model_inliers,
        d.reference_matches,
        d.reference_inliers,
        d.local_map_points,
        d.local_map_in_view,
        d.local_map_matches,
        d.local_map_inliers,
        d.local_keyframes,
    ] {
        w.usize(v);
    }
    w.u64(t.map_epoch);
    let note = t.note.as_deref().unwrap_or("");
    w.len(note.len());
    w.bytes(note.as_bytes());
}

fn get_result(r: &mut Reader<'_>) -> Result<TrackResult, WireError> {
    let frame_index = r.usize("frame index")?;
    let timestamp = r.f64("timestamp")?;
    let state = state_of(r.u8("tracking state")?)?;
    let world_from_camera = get_option_pose(r)?;
    let tracked_points = r.usize("tracked points")?;
    let features = r.usize("features")?;
    let has_keyframe = r.bool("keyframe flag")?;
    let keyframe = KeyframeId(r.u64("keyframe")?);
    let relative = get_option_relative(r)?;
    let initial_frame = get_option_relative(r)?;
    let n = r.len("late frames", RELATIVE_BYTES + 7 * 8)?;
    let mut late = Vec::with_capacity(n);
    for _ in 0..n {
        let p = get_relative(r)?;
        late.push((p, get_pose(r, "late pose")?));
    }
    let n = r.len("replaced frames", RELATIVE_BYTES)?;
    let mut replaced = Vec::with_capacity(n);
    for _ in 0..n {
        replaced.push(get_relative(r)?);
    }
    let keyframe_deferred = r.bool("keyframe deferred")?;
    let missed_deadline = r.bool("missed deadline")?;
    let timings = StageTimings {
        extraction_ms: r.f64("extraction ms")?,
        matching_ms: r.f64("matching ms")?,
        pose_estimation_ms: r.f64("pose estimation ms")?,
        pose_optimisation_ms: r.f64("pose optimisation ms")?,
        total_ms: r.f64("total ms")?,
        local_map_ms: r.f64("local map ms")?,
        initialisation_ms: r.f64("initialisation ms")?,
        relocalisation_ms: r.f64("relocalisation ms")?,
        init_check_ms: r.f64("init check ms")?,
        keyframe_ms: r.f64("keyframe ms")?,
    };
    let diagnostics = TrackDiagnostics {
        motion_model_matches: r.usize("diagnostics")?,
        motion_model_inliers: r.usize("diagnostics")?,
        reference_matches: r.usize("diagnostics")?,
        reference_inliers: r.usize("diagnostics")?,
        local_map_points: r.usize("diagnostics")?,
        local_map_in_view: r.usize("diagnostics")?,
        local_map_matches: r.usize("diagnostics")?,
        local_map_inliers: r.usize("diagnostics")?,
        local_keyframes: r.usize("diagnostics")?,
    };
    let map_epoch = r.u64("map epoch")?;
    let n = r.len("note", 1)?;
    let note = String::from_utf8_lossy(r.bytes(n, "note")?).into_owned();
    Ok(TrackResult {
        frame_index,
        timestamp,
        state,
        world_from_camera,
        tracked_points,
        features,
        keyframe: has_keyframe.then_some(keyframe),
        relative,
        initial_frame,
        late,
        replaced,
        keyframe_deferred,
        missed_deadline,
        timings,
        diagnostics,
        map_epoch,
        note: (!note.is_empty()).then_some(note),
    })
}

/// The record of a frame the tracker never saw or could not take: it arrived while the
/// tracker was restarting (or was lost in between), so it has no pose.
pub fn missed_frame(frame_index: usize, timestamp: f64, why: &str) -> TrackResult {
    TrackResult {
        frame_index,
        timestamp,
        state: TrackingState::Lost,
        world_from_camera: None,
        tracked_points: 0,
        features: 0,
        keyframe: None,
        relative: None,
        initial_frame: None,
        late: Vec::new(),
        replaced: Vec::new(),
        keyframe_deferred: false,
        missed_deadline: false,
        timings: StageTimings::default(),
        diagnostics: TrackDiagnostics::default(),
        map_epoch: 0,
        note: Some(why.into()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ipc::messages::MapperBody;
    use map::MappingInput;
    use nalgebra::{Translation3, UnitQuaternion};

    fn result(index: usize) -> TrackResult {
        let pose = Isometry3::from_parts(
            Translation3::new(1.0, -2.0, 0.5),
            UnitQuaternion::from_euler_angles(0.1, 0.2, -0.3),
        );
        let relative = RelativePose {
            frame_index: index,
            timestamp: index as f64 / 30.0,
            keyframe: KeyframeId(4),
            camera_from_keyframe: pose,
        };
        let mut r = missed_frame(index, index as f64 / 30.0, "");
        r.state = TrackingState::Ok;
        r.world_from_camera = Some(pose.inverse());
        r.tracked_points = 312;
        r.features = 1000;
        r.keyframe = Some(KeyframeId(9));
        r.relative = Some(relative);
        r.late = vec![(relative, pose)];
        r.replaced = vec![relative, relative];
        r.timings.total_ms = 12.5;
        r.timings.init_check_ms = 2.25;
        r.timings.keyframe_ms = 0.5;
        r.missed_deadline = true;
        r.diagnostics.local_map_inliers = 300;
        r.map_epoch = 17;
        r.note = Some("relocalised".into());
        r
    }

    #[test]
    fn records_come_back_and_a_torn_tail_is_ignored() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("j.bin");
        let mut w = JournalWriter::open(&path, true).unwrap();
        w.session(42);
        w.frame(&result(0));
        w.message(
            42,
            &Sequenced {
                seq: 1,
                body: MapperBody::Mapping(MappingInput::Reset),
            },
        );
        w.frame(&result(1));
        w.flush().unwrap();
        drop(w);
        // A restarted tracker appends.
        let mut w = JournalWriter::open(&path, false).unwrap();
        w.frame(&missed_frame(2, 2.0 / 30.0, "tracker restarting"));
        w.flush().unwrap();
        let whole = std::fs::read(&path).unwrap();
        let j = Journal::parse(&whole);
        assert_eq!(j.session, Some(42));
        assert_eq!(j.messages.len(), 1);
        assert_eq!(j.messages[0].seq, 1);
        assert_eq!(j.frames.len(), 3);
        assert_eq!(j.ignored_bytes, 0);
        let (a, b) = (&j.frames[1], result(1));
        assert_eq!(a.frame_index, b.frame_index);
        assert_eq!(a.state, b.state);
        assert_eq!(a.world_from_camera, b.world_from_camera);
        assert_eq!(a.keyframe, b.keyframe);
        assert_eq!(a.relative, b.relative);
        assert_eq!(a.late, b.late);
        assert_eq!(a.replaced, b.replaced);
        assert_eq!(a.timings, b.timings);
        assert_eq!(a.missed_deadline, b.missed_deadline);
        assert_eq!(a.diagnostics, b.diagnostics);
        assert_eq!(a.note, b.note);
        assert_eq!(j.frames[2].world_from_camera, None);
        assert_eq!(j.next_keyframe_id(), KeyframeId(0));
        // Killed in the middle of the last record: everything before it is kept.
        let torn = Journal::parse(&whole[..whole.len() - 3]);
        assert_eq!(torn.frames.len(), 2);
        assert!(torn.ignored_bytes > 0);
        // Garbage is not a journal, and does not panic.
        let junk = Journal::parse(&[7, 1, 0, 0, 0, 9, 9, 9]);
        assert!(junk.frames.is_empty() && junk.session.is_none());
    }

    #[test]
    fn a_tail_reads_messages_as_they_are_appended() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("j.bin");
        let mut tail = JournalTail::new(&path);
        assert!(tail.poll().unwrap().is_empty(), "no journal yet");
        let reset = |seq| Sequenced {
            seq,
            body: MapperBody::Mapping(MappingInput::Reset),
        };
        let mut w = JournalWriter::open(&path, true).unwrap();
        w.session(5);
        w.message(5, &reset(1));
        w.frame(&result(0));
        w.flush().unwrap();
        let got = tail.poll().unwrap();
        assert_eq!(got.iter().map(|m| m.seq).collect::<Vec<_>>(), vec![1]);
        // A record the tracker is still writing is read once it is whole.
        let other = dir.path().join("k.bin");
        let mut k = JournalWriter::open(&other, true).unwrap();
        k.message(5, &reset(2));
        k.flush().unwrap();
        let record = std::fs::read(&other).unwrap();
        let append = |bytes: &[u8]| {
            use std::io::Write as _;
            let mut f = std::fs::OpenOptions::new()
                .append(true)
                .open(&path)
                .unwrap();
            f.write_all(bytes).unwrap();
        };
        append(&record[..record.len() / 2]);
        assert!(tail.poll().unwrap().is_empty());
        append(&record[record.len() / 2..]);
        let got = tail.poll().unwrap();
        assert_eq!(got.iter().map(|m| m.seq).collect::<Vec<_>>(), vec![2]);
        assert!(tail.poll().unwrap().is_empty(), "nothing new");
    }
}
