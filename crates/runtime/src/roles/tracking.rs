//! `tracker`: tracking as a process. The tracking thread takes frames, tracks them, publishes
//! poses and hands its messages for local mapping to the *map link* thread, which runs off
//! the tracker's core and does everything that costs time without being tracking:
//!
//! * encodes and sends the messages to local mapping (keyframes carry their features);
//! * receives snapshots (latest only), re-attaches the keyframe features it keeps by id —
//!   a snapshot on the wire holds poses, covisibility, tree and points, not megabytes of
//!   descriptors — and rebuilds the map; the tracking thread swaps it in at the next frame
//!   boundary without waiting (the double buffer: [`ArcSwapOption`]);
//! * answers a restarted local mapping's resume request with the newest snapshot's map (and
//!   its features) plus every message sent after it;
//! * drops old snapshots (freeing a map takes time too).
//!
//! At the end of the sequence tracking asks local mapping for the final map, assembles the
//! run as the single-process pipeline does and writes the same outputs.

use std::collections::{BTreeMap, HashSet, VecDeque};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use arc_swap::ArcSwapOption;
use features::GrayView;
use iceoryx2::prelude::Service;
use local_ba::StepReport;
use map::{KeyframeFeatures, KeyframeId, Map, MapSnapshot, MappingInput};
use serde_json::json;
use slam::{FrameRecord, SlamRun};
use tracker::{RelativePose, TrackResult, Tracker, TrackerError};

use super::{Pulse, RoleContext, camera};
use crate::RuntimeError;
use crate::isolation;
use crate::journal::{self, Journal, JournalWriter};
use crate::maplock::MapLock;
use crate::options::{MapAccess, MappingSync};
use ipc::messages::{
    FrameKind, MapperBody, PoseMessage, Role, Sequenced, SnapshotMessage, encode_next,
    encode_resume, now_ns,
};
use ipc::services::{Instance, Transport};
use ipc::wire::Writer;

/// How long tracking sleeps waiting for a frame before checking for a stop.
const FRAME_WAIT: Duration = Duration::from_millis(20);
/// The map link polls its inputs this often (its latency only delays map updates).
const LINK_POLL: Duration = Duration::from_millis(2);
/// At the end, how long tracking waits for local mapping's final map (a restarted local
/// mapping has to catch up first).
const FINAL_WAIT: Duration = Duration::from_secs(120);
/// After SIGINT/SIGTERM the run is cut short: wait only briefly.
const FINAL_WAIT_INTERRUPTED: Duration = Duration::from_secs(3);
/// Delayed mapping: frames before the answer to an initial map or a reset counts (local
/// mapping only stores the map: 0.1 ms, plus about 5 ms to move a 1 MB snapshot).
const INITIAL_MAP_DELAY_FRAMES: usize = 1;
/// Sequential mapping: how long tracking waits for a snapshot before going on without it.
const SEQUENTIAL_WAIT: Duration = Duration::from_secs(60);
/// The note of a frame the tracker never received (a restart's own frames say so instead).
const NEVER_ARRIVED: &str = "not tracked: the frame never arrived";
/// A restarted tracker waits this long (from its start) for local mapping's newest snapshot
/// before giving the map up; the snapshot is handed over as soon as local mapping's loop
/// next turns (within its 20 ms wait), and the whole restart must stay under the issue's
/// 0.5 s pose gap.
const RESUME_WAIT: Duration = Duration::from_millis(300);

/// What the run's record says about how it went over processes.
#[derive(Debug, Clone, Default)]
pub struct LinkStats {
    pub snapshots_received: u64,
    pub snapshot_bytes_max: u64,
    pub snapshot_decode_ms: Vec<f64>,
    pub messages_sent: u64,
    pub message_bytes: u64,
    pub resumes_sent: u64,
    pub decode_errors: u64,
    pub foreign_snapshots: u64,
    /// Snapshot publication (local mapping) → swapped in (tracking).
    pub snapshot_age_ms: Vec<f64>,
}

struct Final {
    map: Option<Map>,
    retired: Vec<Map>,
    steps: Vec<(f64, StepReport)>,
}

struct Shared {
    latest: ArcSwapOption<(MapSnapshot, u64)>,
    acked: AtomicU64,
    final_maps: std::sync::Mutex<Option<Final>>,
    stats: std::sync::Mutex<LinkStats>,
    error: std::sync::Mutex<Option<String>>,
}

enum Command {
    Send(Sequenced),
    Dispose(MapSnapshot),
    /// A frame's result, for the journal.
    Record(Box<TrackResult>),
}

/// What the map link starts with: a fresh journal, or (a restarted tracker) the stream of
/// the tracker before it, read back from its journal.
struct LinkStart {
    journal: Option<JournalWriter>,
    /// Messages already sent in this session (a restarted tracker's predecessor's).
    sent: Vec<Sequenced>,
}

/// The map link thread and its channels.
struct Link {
    shared: Arc<Shared>,
    commands: mpsc::Sender<Command>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl Link {
    fn spawn<S: Service>(
        instance: Instance,
        session: u64,
        cores: Option<Vec<usize>>,
        fifo: Option<i32>,
        start: LinkStart,
    ) -> Result<Self, RuntimeError> {
        let shared = Arc::new(Shared {
            latest: ArcSwapOption::empty(),
            acked: AtomicU64::new(0),
            final_maps: std::sync::Mutex::new(None),
            stats: std::sync::Mutex::new(LinkStats::default()),
            error: std::sync::Mutex::new(None),
        });
        let (commands, inbox) = mpsc::channel();
        let stop = Arc::new(AtomicBool::new(false));
        // The link must be connected before tracking sends anything: wait for its ports.
        let (ready_tx, ready_rx) = mpsc::channel();
        let thread = {
            let shared = Arc::clone(&shared);
            let stop = Arc::clone(&stop);
            std::thread::Builder::new()
                .name("map_link".into())
                .spawn(move || {
                    // Off the tracker core; normal scheduling unless the supervisor says
                    // otherwise (the tracking thread may be FIFO).
                    let applied = isolation::apply_to_current_thread(cores.as_deref(), fifo);
                    if !applied.errors.is_empty() {
                        eprintln!("tracker: map link placement: {:?}", applied.errors);
                    }
                    let result = link_loop::<S>(
                        &instance, session, &shared, &inbox, &stop, &ready_tx, start,
                    );
                    if let Err(e) = result {
                        let _ = ready_tx.send(Err(e.to_string()));
                        if let Ok(mut slot) = shared.error.lock() {
                            *slot = Some(e.to_string());
                        }
                    }
                })
                .map_err(|source| RuntimeError::Os {
                    what: "starting the map link thread".into(),
                    source,
                })?
        };
        match ready_rx.recv() {
            Ok(Ok(())) => {}
            Ok(Err(why)) => {
                return Err(RuntimeError::Role {
                    role: "tracker",
                    why,
                });
            }
            Err(_) => {
                return Err(RuntimeError::Role {
                    role: "tracker",
                    why: "the map link thread died while starting".into(),
                });
            }
        }
        Ok(Self {
            shared,
            commands,
            stop,
            thread: Some(thread),
        })
    }

    fn send(&self, message: Sequenced) -> Result<(), RuntimeError> {
        self.commands
            .send(Command::Send(message))
            .map_err(|_| self.failure())
    }

    fn dispose(&self, snapshot: MapSnapshot) {
        let _ = self.commands.send(Command::Dispose(snapshot));
    }

    fn journal(&self, result: &TrackResult) {
        let _ = self
            .commands
            .send(Command::Record(Box::new(result.clone())));
    }

    fn failure(&self) -> RuntimeError {
        let why = self
            .shared
            .error
            .lock()
            .ok()
            .and_then(|e| e.clone())
            .unwrap_or_else(|| "the map link thread stopped".into());
        RuntimeError::Role {
            role: "tracker",
            why,
        }
    }

    fn acked(&self) -> u64 {
        self.shared.acked.load(Ordering::Acquire)
    }

    fn take_latest(&self) -> Option<(MapSnapshot, u64)> {
        self.shared
            .latest
            .swap(None)
            .map(|s| (MapSnapshot::clone(&s.0), s.1))
    }

    fn take_final(&self) -> Option<Final> {
        self.shared
            .final_maps
            .lock()
            .ok()
            .and_then(|mut f| f.take())
    }

    fn finish(mut self) -> LinkStats {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
        self.shared
            .stats
            .lock()
            .map(|s| s.clone())
            .unwrap_or_default()
    }
}

impl Drop for Link {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn link_loop<S: Service>(
    instance: &Instance,
    session: u64,
    shared: &Shared,
    inbox: &mpsc::Receiver<Command>,
    stop: &AtomicBool,
    ready: &mpsc::Sender<Result<(), String>>,
    start: LinkStart,
) -> Result<(), RuntimeError> {
    let transport = Transport::<S>::new(instance, "tracker_link")?;
    let outbox = transport.keyframe_sender()?;
    let snapshots = transport.snapshot_receiver()?;
    let heartbeats = transport.heartbeat_receiver()?;
    let _ = ready.send(Ok(()));
    let mut features: BTreeMap<KeyframeId, Arc<KeyframeFeatures>> = BTreeMap::new();
    let mut pending: VecDeque<Sequenced> = VecDeque::new();
    let sent_before = !start.sent.is_empty();
    for message in start.sent {
        remember_features(&message, &mut features);
        pending.push_back(message);
    }
    let mut journal = start.journal;
    // A journal that cannot be written costs the ability to resume, not the run.
    let journal_failed = |journal: &mut Option<JournalWriter>, e: RuntimeError| {
        eprintln!("tracker: journal: {e}; a restarted tracker will start a new map");
        *journal = None;
    };
    // The newest snapshot: the message it answers and local mapping's map after it (`None`:
    // local mapping held no map then, after a reset). A resume starts from there.
    let mut base: Option<(u64, Option<MapSnapshot>)> = None;
    let no_map = Map::new();
    let mut served: HashSet<(u32, u64)> = HashSet::new();
    let mut sent_any = sent_before;
    let mut buf = Vec::new();
    let stats = |f: &mut dyn FnMut(&mut LinkStats)| {
        if let Ok(mut s) = shared.stats.lock() {
            f(&mut s);
        }
    };
    while !stop.load(Ordering::Relaxed) {
        snapshots.wait(LINK_POLL);
        while let Ok(command) = inbox.try_recv() {
            match command {
                Command::Send(message) => {
                    remember_features(&message, &mut features);
                    // Journalled before it is sent: whatever local mapping may have, a
                    // restarted tracker has too.
                    if let Some(j) = journal.as_mut() {
                        j.message(session, &message);
                        if let Err(e) = j.flush() {
                            journal_failed(&mut journal, e);
                        }
                    }
                    let mut w = Writer::reuse(std::mem::take(&mut buf));
                    encode_next(&mut w, session, &message);
                    outbox.send((), &w.buf)?;
                    let n = w.buf.len() as u64;
                    stats(&mut |s| {
                        s.messages_sent += 1;
                        s.message_bytes += n;
                    });
                    buf = w.buf;
                    pending.push_back(message);
                    sent_any = true;
                }
                Command::Dispose(snapshot) => drop(snapshot),
                Command::Record(result) => {
                    if let Some(j) = journal.as_mut() {
                        j.frame(&result);
                    }
                }
            }
        }
        if let Some(j) = journal.as_mut()
            && let Err(e) = j.flush()
        {
            journal_failed(&mut journal, e);
        }
        if let Some(sample) = snapshots.receive_latest()? {
            let start = Instant::now();
            let bytes = sample.payload().len() as u64;
            let decoded = SnapshotMessage::decode(sample.payload());
            drop(sample);
            match decoded {
                Err(e) => {
                    eprintln!("tracker: undecodable snapshot: {e}");
                    stats(&mut |s| s.decode_errors += 1);
                }
                Ok(message) if message.session != session => {
                    stats(&mut |s| s.foreign_snapshots += 1);
                }
                Ok(message) => {
                    let lookup = |id: KeyframeId| features.get(&id).cloned();
                    let rebuild = |parts: map::MapParts| -> Option<Map> {
                        if parts.keyframes.is_empty() {
                            return None;
                        }
                        match Map::from_parts(parts, lookup) {
                            Ok(map) => Some(map),
                            Err(e) => {
                                eprintln!("tracker: snapshot does not fit the keyframes: {e}");
                                None
                            }
                        }
                    };
                    let ack = message.ack;
                    let age_ms = now_ns().saturating_sub(message.published_ns) as f64 * 1e-6;
                    let map = rebuild(message.map);
                    if message.is_final {
                        let retired = message.retired.into_iter().filter_map(rebuild).collect();
                        if let Ok(mut slot) = shared.final_maps.lock() {
                            *slot = Some(Final {
                                map,
                                retired,
                                steps: message.steps,
                            });
                        }
                    } else {
                        // An empty map still acknowledges its messages: forgetting the
                        // acknowledgement would resume local mapping before messages that
                        // are no longer kept (it would then wait for them for ever).
                        base = Some((ack, map.map(MapSnapshot::from_map)));
                        if let Some((_, Some(snapshot))) = &base {
                            // The snapshot before the acknowledgement: a tracker waiting for
                            // `acked` must find the map that goes with it.
                            shared
                                .latest
                                .store(Some(Arc::new((snapshot.clone(), now_ns()))));
                        }
                    }
                    pending.retain(|m| m.seq > ack);
                    shared.acked.fetch_max(ack, Ordering::AcqRel);
                    let ms = start.elapsed().as_secs_f64() * 1e3;
                    stats(&mut |s| {
                        s.snapshots_received += 1;
                        s.snapshot_bytes_max = s.snapshot_bytes_max.max(bytes);
                        s.snapshot_decode_ms.push(ms);
                        s.snapshot_age_ms.push(age_ms);
                    });
                }
            }
        }
        while let Some(beat) = heartbeats.receive()? {
            let wants = beat.role == Role::LocalBa.code() && beat.needs_resume != 0;
            if !wants || !sent_any || served.contains(&(beat.pid, beat.resume_request)) {
                continue;
            }
            served.insert((beat.pid, beat.resume_request));
            let mut w = Writer::reuse(std::mem::take(&mut buf));
            encode_resume(
                &mut w,
                session,
                base.as_ref()
                    .map(|(ack, s)| (*ack, s.as_deref().unwrap_or(&no_map))),
                pending.iter(),
            );
            outbox.send((), &w.buf)?;
            eprintln!(
                "tracker: resumed local_ba (pid {}) after message {} (map of {} keyframes) + {} messages, {} bytes",
                beat.pid,
                base.as_ref().map_or(0, |(ack, _)| *ack),
                base.as_ref()
                    .and_then(|(_, s)| s.as_ref())
                    .map_or(0, |s| s.n_keyframes()),
                pending.len(),
                w.buf.len()
            );
            buf = w.buf;
            stats(&mut |s| s.resumes_sent += 1);
        }
    }
    Ok(())
}

fn remember_features(
    message: &Sequenced,
    features: &mut BTreeMap<KeyframeId, Arc<KeyframeFeatures>>,
) {
    match &message.body {
        MapperBody::Mapping(MappingInput::Initial(map)) => {
            for kf in map.keyframes() {
                features.insert(kf.id, Arc::clone(&kf.features));
            }
        }
        MapperBody::Mapping(MappingInput::Keyframe { keyframe, .. }) => {
            features.insert(keyframe.id, Arc::clone(&keyframe.features));
        }
        _ => {}
    }
}

/// Per-frame timings of the multi-process run (milliseconds).
#[derive(Debug, Clone, Default)]
pub struct FrameLatencies {
    /// Camera published the frame → tracker published its pose.
    pub end_to_end: Vec<f64>,
    /// Tracker took the frame → pose published.
    pub in_tracker: Vec<f64>,
    /// Waiting for the map lock (locked baseline).
    pub lock_wait: Vec<f64>,
}

/// What the tracker role produced (also returned to in-process callers).
#[derive(Debug)]
pub struct TrackerOutcome {
    pub frames: usize,
    pub latencies: FrameLatencies,
    pub link: LinkStats,
    pub final_from_local_ba: bool,
    pub interrupted: bool,
}

pub fn run<S: Service>(ctx: &RoleContext) -> Result<TrackerOutcome, RuntimeError> {
    let o = &ctx.options;
    let sequence = o.open_sequence()?;
    let mut settings = o.tracker_settings(&sequence);
    // Initialisation beside tracking (issue 23): until the map exists a worker thread on the
    // helper cores extracts and attempts each frame; the tracking thread copies the image to
    // it and picks its decision up at the next frame. It waits for that decision (the inline
    // decisions, whatever the timing): the worker has a frame period for ~10 ms of work.
    // Without waiting (`init_without_waiting`, the worker at normal priority) one run under a
    // saturating load gave KITTI 06 5.07 m ATE and ICL-NUIM 80 % tracked (0.28 m and 87.5 %
    // inline).
    settings.background_init = true;
    let mut tracker = Tracker::new(settings)?;
    {
        // SCHED_FIFO below the camera when the tracker is isolated, so that a load on the
        // helper cores does not delay the decision the tracking thread waits for.
        let fifo = match o.isolation {
            isolation::IsolationMode::Isolated => {
                ctx.helper_fifo.or(Some(isolation::LOCAL_BA_FIFO_PRIORITY))
            }
            isolation::IsolationMode::Shared => ctx.helper_fifo,
        };
        let cores = ctx.helper_cores.clone();
        tracker.set_worker_placement(Arc::new(move || {
            let applied = isolation::apply_to_current_thread(cores.as_deref(), fifo);
            if !applied.errors.is_empty() {
                eprintln!(
                    "tracker: initialisation worker placement: {:?}",
                    applied.errors
                );
            }
        }));
    }
    // A spare has done the long part (opening the sequence: 0.5 s for a synthetic one) and
    // waits here to be the tracker.
    if ctx.activate()?.is_none() {
        return Ok(TrackerOutcome {
            frames: 0,
            latencies: FrameLatencies::default(),
            link: LinkStats::default(),
            final_from_local_ba: false,
            interrupted: true,
        });
    }
    let transport = Transport::<S>::new(&o.instance, "tracker")?;
    let poses = transport.pose_sender()?;
    let abort = transport.abort_sender()?;
    let mut pulse = Pulse::new(&transport, Role::Tracker)?;
    let journal_path = journal::path_in(&o.out);
    // A restarted tracker resumes its predecessor's run from the journal (issue 24).
    let previous = if ctx.restarted {
        match Journal::read(&journal_path) {
            Ok(j) => Some(j),
            Err(e) => {
                eprintln!("tracker: restarted without a journal ({e}): starting a new map");
                None
            }
        }
    } else {
        None
    };
    let restart_started = Instant::now();
    let session = previous
        .as_ref()
        .and_then(|j| j.session)
        .unwrap_or_else(|| now_ns() ^ (u64::from(std::process::id()) << 40));
    let journal = match JournalWriter::open(&journal_path, previous.is_none()) {
        Ok(mut j) => {
            if previous.is_none() {
                j.session(session);
            }
            Some(j)
        }
        Err(e) => {
            eprintln!("tracker: no journal ({e}): a restart would start a new map");
            None
        }
    };
    let mut records: Vec<FrameRecord> = Vec::new();
    let mut relative: Vec<RelativePose> = Vec::new();
    let mut sent = 0u64;
    let mut resume_from: Option<KeyframeId> = None;
    let mut journal_frames = 0usize;
    let sent_before = match previous {
        Some(j) => {
            if j.ignored_bytes > 0 {
                eprintln!(
                    "tracker: ignored the journal's last {} bytes (torn by the crash)",
                    j.ignored_bytes
                );
            }
            sent = j.messages.iter().map(|m| m.seq).max().unwrap_or(0);
            if sent > 0 {
                resume_from = Some(j.next_keyframe_id());
            }
            // The records as the loop below made them.
            for result in j.frames {
                push_record(result, &mut records, &mut relative);
            }
            journal_frames = records.len();
            j.messages
        }
        None => Vec::new(),
    };
    let link = Link::spawn::<S>(
        o.instance.clone(),
        session,
        ctx.helper_cores.clone(),
        ctx.helper_fifo,
        LinkStart {
            journal,
            sent: sent_before,
        },
    )?;
    // Subscribe last: the camera starts once it sees this subscriber.
    let frames = transport.frame_receiver()?;
    let lock = match o.map_access {
        MapAccess::Locked => Some(MapLock::open(&o.lock_path())?),
        MapAccess::DoubleBuffer => None,
    };
    // Resuming: the newest snapshot of the map (local mapping's publisher hands it to a new
    // subscriber) with the journalled features re-attached by the map link.
    let mut resume_snapshot = None;
    if resume_from.is_some() {
        while restart_started.elapsed() < RESUME_WAIT && !ctx.stopping(&transport) {
            if let Some((snapshot, _)) = link.take_latest() {
                resume_snapshot = Some(snapshot);
                break;
            }
            pulse.beat(records.len() as u64);
            std::thread::sleep(Duration::from_millis(1));
        }
        if resume_snapshot.is_none() {
            eprintln!(
                "tracker: restarted, but no map snapshot within {RESUME_WAIT:?}: starting a new map"
            );
        }
    }
    let resume_wait_ms = restart_started.elapsed().as_secs_f64() * 1e3;
    let mut resume_note = resume_snapshot
        .as_ref()
        .map(|_| "tracker restarted: relocalising in the map it had");
    let mut resumed_at: Option<usize> = None;
    let mut resumed_in_map = false;
    let mut missed = 0usize;
    let mut latencies = FrameLatencies::default();
    let mut abort_sent_for = 0u64;
    // Delayed mapping: frame count from which the answer to the last messages counts.
    let mut due_at_frame: Option<usize> = None;
    let mut map_resets = 0u16;
    let deadline_ms = tracker.settings().deadline_ms;
    let mut late_poses = 0usize;
    // A restarted tracker takes only the newest of the frames that queued while it started.
    let mut skip_queued = ctx.restarted;
    let interrupted = 'run: loop {
        if ctx.stopping(&transport) {
            break true;
        }
        pulse.beat(records.len() as u64);
        frames.wait(FRAME_WAIT);
        loop {
            let Some(mut sample) = frames.receive()? else {
                break;
            };
            if skip_queued {
                while let Some(newer) = frames.receive()? {
                    if newer.user_header().kind == FrameKind::EndOfStream as u32 {
                        break 'run false;
                    }
                    sample = newer;
                }
                skip_queued = false;
            }
            let received_ns = now_ns();
            let header = *sample.user_header();
            if header.kind == FrameKind::EndOfStream as u32 {
                break 'run false;
            }
            let index = header.index as usize;
            let next = records.last().map_or(0, |r| r.result.frame_index + 1);
            if index < next {
                // Published twice (a restarted camera resumes after the last *posed* frame).
                continue;
            }
            // Frames that never came (published while this tracker was starting, or never
            // published) are recorded as such rather than missing from the run.
            for missing in next..index {
                let why = if resumed_at.is_none() && ctx.restarted {
                    "not tracked: the tracker was restarting"
                } else {
                    NEVER_ARRIVED
                };
                let timestamp = sequence.timestamps.get(missing).copied().unwrap_or(0.0);
                let result = journal::missed_frame(missing, timestamp, why);
                link.journal(&result);
                push_record(result, &mut records, &mut relative);
                missed += 1;
            }
            if let Some(snapshot) = resume_snapshot.take() {
                let next_id = resume_from.unwrap_or(KeyframeId(0));
                eprintln!(
                    "tracker: resuming at frame {index} in map epoch {} ({} keyframes), {} frames from the journal, new keyframes from id {}",
                    snapshot.epoch(),
                    snapshot.n_keyframes(),
                    journal_frames,
                    next_id.0
                );
                tracker.resume_in(snapshot, next_id, index);
                resumed_in_map = true;
            }
            if ctx.restarted && resumed_at.is_none() {
                resumed_at = Some(index);
            }
            let view = GrayView::new(
                sample.payload(),
                header.width as usize,
                header.height as usize,
            )
            .map_err(TrackerError::from)?;
            let lock_start = Instant::now();
            let guard = lock.as_ref().map(|l| l.lock()).transpose()?;
            let lock_wait_ms = lock_start.elapsed().as_secs_f64() * 1e3;
            // Delayed mapping: the answer to the last message counts only once it is due.
            let due = o.mapping != MappingSync::Delayed
                || due_at_frame.is_none_or(|f| records.len() >= f);
            if due && let Some((snapshot, _)) = link.take_latest() {
                let old = tracker.snapshot().clone();
                tracker.set_snapshot(snapshot);
                link.dispose(old);
            }
            let idle = due && link.acked() >= sent;
            let (mut result, messages) = tracker.track(index, header.timestamp, view, idle)?;
            if let Some(note) = resume_note.take() {
                result.note = Some(match result.note.take() {
                    Some(n) => format!("{note}; {n}"),
                    None => note.to_string(),
                });
            }
            // A new map or a re-initialised one: a new world frame under the poses (MAVLink).
            map_resets = map_resets.wrapping_add(u16::from(
                messages.iter().any(|m| matches!(m, MappingInput::Reset)),
            ));
            drop(guard);
            drop(sample);
            let mut pose = PoseMessage {
                frame_index: header.index,
                timestamp: header.timestamp,
                state: state_code(result.state),
                tracked_points: result.tracked_points as u32,
                frame_published_ns: header.published_ns,
                received_ns,
                track_ms: result.timings.total_ms,
                lock_wait_ms,
                map_resets,
                // A tracker that resumed in the map relocalised there: its poses may jump
                // against the ones before the crash (MAVLink's reset_counter). Counts one
                // restart: a second one is not told apart from the first.
                corrections: u16::from(resumed_in_map),
                ..PoseMessage::default()
            };
            if let Some(p) = &result.world_from_camera {
                pose.set_pose(p);
            }
            pose.published_ns = now_ns();
            // Late by the whole path the device sees (camera publication → pose publication),
            // judged at publication time so control and the supervisor get it with the pose.
            let end_to_end_ms = pose.published_ns.saturating_sub(header.published_ns) as f64 * 1e-6;
            let late = result.missed_deadline || end_to_end_ms > deadline_ms;
            pose.late = u8::from(late);
            result.missed_deadline = late;
            late_poses += usize::from(late);
            poses.send(pose)?;
            latencies.end_to_end.push(end_to_end_ms);
            latencies
                .in_tracker
                .push(pose.published_ns.saturating_sub(received_ns) as f64 * 1e-6);
            latencies.lock_wait.push(lock_wait_ms);
            let had_messages = !messages.is_empty();
            if had_messages {
                // An initial map or a reset costs local mapping almost nothing: waiting the
                // keyframe delay for its answer would only keep the next keyframe out (a new
                // two-keyframe map is lost before it, seen on synthetic:warehouse-loop).
                let keyframe = messages
                    .iter()
                    .any(|m| matches!(m, MappingInput::Keyframe { .. }));
                let delay = if keyframe {
                    o.map_delay_frames
                } else {
                    INITIAL_MAP_DELAY_FRAMES
                };
                due_at_frame = Some(records.len() + delay);
            }
            for message in messages {
                sent += 1;
                link.send(Sequenced {
                    seq: sent,
                    body: MapperBody::Mapping(message),
                })?;
            }
            // Stopping local BA early depends on timing: not in the reproducible modes.
            if result.keyframe_deferred
                && o.mapping == MappingSync::Concurrent
                && abort_sent_for != sent
            {
                abort.notify()?;
                abort_sent_for = sent;
            }
            link.journal(&result);
            push_record(result, &mut records, &mut relative);
            pulse.beat(records.len() as u64);
            if o.mapping == MappingSync::Sequential && had_messages {
                let since = Instant::now();
                while link.acked() < sent && since.elapsed() < SEQUENTIAL_WAIT {
                    if ctx.stopping(&transport) {
                        break 'run true;
                    }
                    pulse.beat(records.len() as u64);
                    std::thread::sleep(Duration::from_micros(200));
                }
                if let Some((snapshot, _)) = link.take_latest() {
                    let old = tracker.snapshot().clone();
                    tracker.set_snapshot(snapshot);
                    link.dispose(old);
                }
            }
        }
    };

    if !interrupted {
        // The sequence is over: frames after the last one that came never will.
        let next = records.last().map_or(0, |r| r.result.frame_index + 1);
        for missing in next..sequence.len() {
            let timestamp = sequence.timestamps.get(missing).copied().unwrap_or(0.0);
            let result = journal::missed_frame(missing, timestamp, NEVER_ARRIVED);
            push_record(result, &mut records, &mut relative);
            missed += 1;
        }
    }
    // Frames the camera could not read say why.
    let unreadable = camera::read_unreadable(&o.out);
    for record in &mut records {
        let r = &mut record.result;
        if r.note.as_deref() == Some(NEVER_ARRIVED)
            && let Some(why) = unreadable.get(&r.frame_index)
        {
            r.note = Some(format!("not tracked: the camera could not read it: {why}"));
        }
    }
    sent += 1;
    link.send(Sequenced {
        seq: sent,
        body: MapperBody::Finish,
    })?;
    let wait = if interrupted {
        FINAL_WAIT_INTERRUPTED
    } else {
        FINAL_WAIT
    };
    let since = Instant::now();
    let mut final_maps = None;
    while since.elapsed() < wait {
        if let Some(f) = link.take_final() {
            final_maps = Some(f);
            break;
        }
        if !interrupted && ctx.stopping(&transport) {
            break;
        }
        pulse.beat(records.len() as u64);
        std::thread::sleep(Duration::from_millis(5));
    }
    let final_from_local_ba = final_maps.as_ref().is_some_and(|f| f.map.is_some());
    if !final_from_local_ba {
        eprintln!("tracker: no final map from local_ba; using the last snapshot");
    }
    let (map, retired, steps) = match final_maps {
        Some(Final {
            map: Some(map),
            retired,
            steps,
        }) => (map, retired, steps),
        Some(Final { retired, steps, .. }) => (Map::clone(tracker.snapshot()), retired, steps),
        None => (Map::clone(tracker.snapshot()), Vec::new(), Vec::new()),
    };
    let stats = link.finish();
    let frames_tracked = records.len();
    let run = assemble_run(records, &relative, map, retired, steps);
    let mode = format!("multiprocess-{}-{}", o.mapping.name(), o.map_access.name());
    let mut evaluation = slam::run::evaluate(&run, &sequence, &[], &mode);
    // A run that tracked nothing says why (issue 24: every image corrupt ended without a
    // report).
    let failure = run.online.is_empty().then(|| {
        let first = unreadable
            .iter()
            .next()
            .map_or(String::new(), |(i, why)| format!(" (frame {i}: {why})"));
        if !unreadable.is_empty() {
            format!(
                "no frame was tracked: the camera could not read {} of {} frames{first}",
                unreadable.len(),
                sequence.len()
            )
        } else if missed == sequence.len() {
            format!(
                "no frame was tracked: none of {} frames arrived",
                sequence.len()
            )
        } else {
            format!(
                "no frame was tracked: {} of {} frames arrived, none was posed",
                sequence.len() - missed,
                sequence.len()
            )
        }
    });
    if let Some(why) = &failure {
        eprintln!("tracker: {why}");
    }
    let stage = |v: &[f64]| {
        let s = eval::LatencyStats::from_samples(v);
        json!({"mean": s.mean, "p50": s.p50, "p95": s.p95, "p99": s.p99, "max": s.max})
    };
    evaluation.report.extra.insert(
        "multiprocess".into(),
        json!({
            "pacing": o.pacing.name(),
            "mapping": o.mapping.name(),
            "map_access": o.map_access.name(),
            "latency_end_to_end_ms": stage(&latencies.end_to_end),
            "latency_in_tracker_ms": stage(&latencies.in_tracker),
            "lock_wait_ms": stage(&latencies.lock_wait),
            "deadline_ms": deadline_ms,
            "late_poses": late_poses,
            "snapshot_age_ms": stage(&stats.snapshot_age_ms),
            "snapshot_decode_ms": stage(&stats.snapshot_decode_ms),
            "snapshots_received": stats.snapshots_received,
            "snapshot_bytes_max": stats.snapshot_bytes_max,
            "messages_to_local_ba": stats.messages_sent,
            "message_bytes_to_local_ba": stats.message_bytes,
            "resumes_sent": stats.resumes_sent,
            "decode_errors": stats.decode_errors,
            "final_map_from_local_ba": final_from_local_ba,
            "interrupted": interrupted,
            "frames_not_received": missed,
            "frames_unreadable": unreadable.len(),
            "failure": failure,
            "restart": ctx.restarted.then(|| json!({
                "frames_from_journal": journal_frames,
                "resumed_in_map": resumed_in_map,
                "resumed_at_frame": resumed_at,
                "resume_wait_ms": resume_wait_ms,
                "frames_missed": missed,
            })),
        }),
    );
    slam::run::write_outputs(&o.out, &run, &evaluation)?;
    // The run's outputs are written: nothing is left to resume.
    let _ = std::fs::remove_file(&journal_path);
    let end = PoseMessage {
        end: 1,
        frame_index: sequence.len() as u64,
        published_ns: now_ns(),
        ..PoseMessage::default()
    };
    poses.send(end)?;
    Ok(TrackerOutcome {
        frames: frames_tracked,
        latencies,
        link: stats,
        final_from_local_ba,
        interrupted,
    })
}

/// Adds a frame's result to the run as the tracking loop does (its placements, and the earlier
/// frames it placed late).
fn push_record(
    result: TrackResult,
    records: &mut Vec<FrameRecord>,
    relative: &mut Vec<RelativePose>,
) {
    if let Some(initial) = result.initial_frame {
        relative.push(initial);
    }
    if let Some(r) = result.relative {
        relative.push(r);
    }
    slam::place_late_frames(&result, records, relative);
    records.push(FrameRecord::new(result));
}

/// The run as [`slam::Slam::finish`] assembles it.
pub fn assemble_run(
    frames: Vec<FrameRecord>,
    relative: &[RelativePose],
    map: Map,
    retired: Vec<Map>,
    steps: Vec<(f64, StepReport)>,
) -> SlamRun {
    let (mapping_ms, mapping_steps) = steps.into_iter().unzip();
    SlamRun::assemble(frames, relative, map, retired, mapping_ms, mapping_steps)
}

/// Tracking states on the wire (`tracker::TrackingState`).
fn state_code(state: tracker::TrackingState) -> u8 {
    match state {
        tracker::TrackingState::NotInitialised => 0,
        tracker::TrackingState::Ok => 1,
        tracker::TrackingState::RecentlyLost => 2,
        tracker::TrackingState::Lost => 3,
    }
}
