//! `sync`: map sync with the edge as a process (issue 21 item 4), pinned with the roles that
//! are not tracking. It runs one [`SyncPolicy`] over what local mapping does and sends the
//! policy's uploads to the edge through the same [`NetworkLink`] and link emulator as the
//! in-process pipeline (`map_sync::pipeline`):
//!
//! * the map after each local-mapping step is local mapping's snapshot (latest only) with the
//!   keyframe features re-attached from the tracker's journal ([`JournalTail`]: snapshots
//!   carry no features, and the journal has every keyframe the tracker sent);
//! * each step's report comes as a queued [`StepRecord`] (`steps` service). A record is given to
//!   the policy once a snapshot contains its step; when sync falls behind, several records go
//!   to the policy with the newest map ("merged", counted). A record sync never saw (it was
//!   down, or the queue was full) shows as a gap in local mapping's step count (counted);
//! * tracking's mapping inputs come from the journal too, frame ticks from the poses, the end
//!   of the run from local mapping's final snapshot.
//!
//! A restarted sync (SIGKILL, `--kill sync@N`) reads its predecessor's counters and the ids of
//! everything the edge may hold from [`STATE_FILE`], continues the edge's sequence numbers
//! ([`NetworkLink::continue_after_edge`]) and starts a fresh policy: it uploads what it finds
//! unsynced — the whole map again, which the edge merges by id — and first tells the edge to
//! remove what the device culled meanwhile. Tracking never waits for any of it.
//!
//! At the end it writes [`SECTION_FILE`] (the report's `sync` section, merged into
//! `report.json` by the supervisor) and the device's final maps as lossless codec containers
//! (`device-agent-<id>-map-<m>.es2m`, comparable with the edge's by `edge diff`).

use std::collections::{BTreeMap, BTreeSet, VecDeque};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

use iceoryx2::prelude::Service;
use map::{KeyframeFeatures, KeyframeId, Map, MapParts, MappingInput};
use map_sync::network::{NetworkLink, NetworkOptions};
use map_sync::{EventCounts, SubmapUpload, SyncLink, SyncPolicy, Upload, UploadEvent, UploadKind};
use net::{Accounting, LinkEmulator, LinkProfile, MobileLink, SessionOptions};
use serde_json::{Value, json};

use super::{Pulse, RoleContext};
use crate::RuntimeError;
use crate::journal::{self, JournalTail};
use crate::options::SyncOptions;
use ipc::messages::{MapperBody, Role, SnapshotMessage, StepRecord};
use ipc::services::Transport;

/// What a sync process leaves for its successor (counters, ids the edge may hold).
pub const STATE_FILE: &str = "sync_state.json";
/// The report's `sync` section, written at the end of the run.
pub const SECTION_FILE: &str = "sync_section.json";
/// How long the edge gets to answer the hello.
const HANDSHAKE_TIMEOUT: Duration = Duration::from_secs(30);
/// How long the end of the run waits for the edge to acknowledge everything.
const FLUSH_TIMEOUT: Duration = Duration::from_secs(120);
/// The state file is rewritten at most this often (what a SIGKILL can lose of the byte counts).
const STATE_PERIOD: Duration = Duration::from_millis(250);
/// A step whose snapshot's keyframes have no features in the journal yet waits this long
/// (the journal is written before each message is sent, so this only covers a slow disk).
const FEATURE_WAIT: Duration = Duration::from_secs(5);
/// The loop's sleep when nothing arrives.
const POLL: Duration = Duration::from_millis(20);

/// The policy for `options` (`periodic` refused: it maps on the edge, which the processes
/// deployment does not do).
pub fn policy_for(options: &SyncOptions) -> Result<Box<dyn SyncPolicy>, RuntimeError> {
    let bad = |why: String| RuntimeError::BadOption {
        option: "sync",
        why,
    };
    match options.policy.as_str() {
        "periodic" => Err(bad(
            "`periodic` runs local mapping on the edge; under --processes local mapping is a device role: use event, mapit or none".into(),
        )),
        "event" => {
            let defaults = map_sync::event::EventConfig::default();
            Ok(Box::new(map_sync::EventPolicy::new(
                options.agent,
                map_sync::event::EventConfig {
                    trim: if options.trimmed { defaults.trim } else { None },
                    ..defaults
                },
            )))
        }
        name => map_sync::policy_by_name(name, options.agent).ok_or_else(|| {
            bad(format!(
                "unknown sync policy `{name}` (event, mapit, none)"
            ))
        }),
    }
}

/// Counters summed over every sync process of the run.
#[derive(Debug, Clone, Default, serde::Serialize, serde::Deserialize)]
struct Carried {
    incarnations: u32,
    by_kind: BTreeMap<String, [u64; 4]>,
    up_delays_ms: Vec<f64>,
    down_delays_ms: Vec<f64>,
    sent: u64,
    resent: u64,
    dropped_from_queue: u64,
    peak_queue_bytes: usize,
    map_updates: u64,
    link_tcp_up: u64,
    link_tcp_down: u64,
    sync_step_ms: Vec<f64>,
    /// loop, stable, new_map, final, periodic.
    events: [u64; 5],
    steps_seen: u64,
    steps_merged: u64,
    steps_missed: u64,
    maps_retired: u32,
    /// Every keyframe and point id the active map has held (what the edge may hold of it).
    keyframe_ids: BTreeSet<u64>,
    point_ids: BTreeSet<u64>,
    removal_uploads: u64,
    feature_errors: u64,
    /// Per restart: the last number of the stream the edge had applied (the hello included).
    edge_had_through: Vec<u64>,
    /// The newest step record seen: local mapping's pid and its step count.
    last_step: Option<(u32, u64)>,
    /// The sequence's duration (s), for MB/s: a successor need not open the sequence again
    /// (0.5 s of its restart for a synthetic one).
    duration_s: Option<f64>,
}

fn event_array(e: EventCounts) -> [u64; 5] {
    [
        e.loop_candidates,
        e.stable,
        e.new_map,
        e.final_uploads,
        e.periodic,
    ]
}

impl Carried {
    fn read(path: &Path) -> Option<Self> {
        let text = std::fs::read_to_string(path).ok()?;
        match serde_json::from_str(&text) {
            Ok(c) => Some(c),
            Err(e) => {
                eprintln!(
                    "sync: {} unreadable ({e}): counting from zero",
                    path.display()
                );
                None
            }
        }
    }

    /// Atomic replace, so that a SIGKILL mid-write leaves the previous state.
    fn write(&self, path: &Path) -> Result<(), RuntimeError> {
        let tmp = path.with_extension("json.tmp");
        let text = serde_json::to_string(self).unwrap_or_default();
        std::fs::write(&tmp, text)
            .and_then(|()| std::fs::rename(&tmp, path))
            .map_err(|source| RuntimeError::Io {
                path: path.to_path_buf(),
                source,
            })
    }
}

/// This process's link to the edge.
struct Edge {
    link: NetworkLink,
    accounting: Arc<Accounting>,
    emulator: LinkEmulator,
    profile: LinkProfile,
    had_through: Option<u64>,
}

fn link_error(e: impl std::fmt::Display) -> RuntimeError {
    RuntimeError::Role {
        role: "sync",
        why: e.to_string(),
    }
}

impl Edge {
    fn open(options: &SyncOptions, restarted: bool) -> Result<Self, RuntimeError> {
        let profile = LinkProfile::parse(&options.link).map_err(|e| RuntimeError::BadOption {
            option: "link",
            why: e.to_string(),
        })?;
        let upstream = net::endpoint_socket_addr(&options.endpoint).map_err(link_error)?;
        let local = "127.0.0.1:0".parse().map_err(link_error)?;
        let emulator = LinkEmulator::start(local, upstream, profile.clone()).map_err(link_error)?;
        let via = net::endpoint_with_addr(&options.endpoint, emulator.local_addr());
        let mut session = SessionOptions::new();
        if let Some(login) = &options.login {
            let (user, password) =
                login
                    .split_once(':')
                    .ok_or_else(|| RuntimeError::BadOption {
                        option: "login",
                        why: "expected user:password".into(),
                    })?;
            session.login = Some((user.to_string(), password.to_string()));
        }
        let accounting = Arc::new(Accounting::new());
        let mobile = MobileLink::open(options.agent, &via, &session, Arc::clone(&accounting))
            .map_err(link_error)?;
        let mut link = NetworkLink::new(
            mobile,
            &options.policy,
            NetworkOptions {
                flush_timeout: FLUSH_TIMEOUT,
                ..NetworkOptions::default()
            },
        )
        .map_err(link_error)?;
        if !link.handshake(HANDSHAKE_TIMEOUT).map_err(link_error)? {
            return Err(link_error(format!(
                "the edge at {} did not answer within {HANDSHAKE_TIMEOUT:?}",
                options.endpoint
            )));
        }
        let mut had_through = None;
        if restarted {
            let next = link.continue_after_edge();
            eprintln!(
                "sync: restarted: the edge has the stream through #{}",
                next - 1
            );
            had_through = Some(next - 1);
        }
        eprintln!(
            "sync: policy {}, link {} via the emulator at {}, edge {}",
            options.policy,
            profile.name,
            emulator.local_addr(),
            options.endpoint
        );
        Ok(Self {
            link,
            accounting,
            emulator,
            profile,
            had_through,
        })
    }

    fn send(&mut self, uploads: Vec<Upload>) -> Result<(), RuntimeError> {
        for u in uploads {
            self.link.send(u).map_err(link_error)?;
        }
        Ok(())
    }

    /// Everything counted so far: the predecessors' plus this link's.
    fn totals(&self, base: &Carried) -> Carried {
        let mut c = base.clone();
        for (kind, t) in self.accounting.per_kind() {
            let e = c.by_kind.entry(kind).or_default();
            e[0] += t.up_bytes;
            e[1] += t.down_bytes;
            e[2] += t.up_messages;
            e[3] += t.down_messages;
        }
        let s = &self.link.stats;
        c.up_delays_ms.extend(&s.up_delays_ms);
        c.down_delays_ms.extend(&s.down_delays_ms);
        c.sent += s.sent;
        c.resent += s.resent;
        c.dropped_from_queue += s.dropped_from_queue;
        c.peak_queue_bytes = c.peak_queue_bytes.max(s.peak_queue_bytes);
        c.map_updates += s.map_updates;
        c.link_tcp_up += self.emulator.up_bytes();
        c.link_tcp_down += self.emulator.down_bytes();
        c
    }
}

/// The newest snapshot, as received.
struct Latest {
    ack: u64,
    is_final: bool,
    parts: MapParts,
    retired: Vec<MapParts>,
    /// Its map with features, once built.
    map: Option<Map>,
}

/// The keyframe features the journal holds, by id.
#[derive(Default)]
struct Features {
    by_id: BTreeMap<KeyframeId, Arc<KeyframeFeatures>>,
}

impl Features {
    fn remember(&mut self, input: &MappingInput) {
        match input {
            MappingInput::Initial(map) => {
                for kf in map.keyframes() {
                    self.by_id.insert(kf.id, Arc::clone(&kf.features));
                }
            }
            MappingInput::Keyframe { keyframe, .. } => {
                self.by_id
                    .insert(keyframe.id, Arc::clone(&keyframe.features));
            }
            MappingInput::Reset => {}
        }
    }

    fn rebuild(&self, parts: &MapParts) -> Result<Map, map::MapError> {
        Map::from_parts(parts.clone(), |id| self.by_id.get(&id).cloned())
    }
}

pub fn run<S: Service>(ctx: &RoleContext) -> Result<(), RuntimeError> {
    let o = &ctx.options;
    let options = o.sync.clone().ok_or_else(|| RuntimeError::BadOption {
        option: "sync",
        why: "the sync role needs --edge".into(),
    })?;
    let mut policy = policy_for(&options)?;
    let state_path = o.out.join(STATE_FILE);
    let mut carried = if ctx.restarted {
        Carried::read(&state_path).unwrap_or_default()
    } else {
        let _ = std::fs::remove_file(&state_path);
        let _ = std::fs::remove_file(o.out.join(SECTION_FILE));
        Carried::default()
    };
    carried.incarnations += 1;
    // The policy numbers maps from 0, one more per map given up: a successor's policy must
    // be on the same map (what it retires here is empty: nothing is uploaded for it).
    for _ in 0..carried.maps_retired {
        let _ = policy.on_map_retired(&Map::default(), 0.0);
    }
    let events_at_start = event_array(policy.events());
    let duration_s = match carried.duration_s {
        Some(d) => d,
        None => {
            let sequence = o.open_sequence()?;
            let d = match (sequence.timestamps.first(), sequence.timestamps.last()) {
                (Some(a), Some(b)) if b > a => b - a,
                _ => 0.0,
            };
            carried.duration_s = Some(d);
            d
        }
    };

    let transport = Transport::<S>::new(&o.instance, "sync")?;
    let steps = transport.step_receiver()?;
    let snapshots = transport.snapshot_receiver()?;
    let poses = transport.pose_receiver()?;
    let mut pulse = Pulse::new(&transport, Role::Sync)?;
    pulse.beat(0);
    let mut edge = Edge::open(&options, ctx.restarted)?;
    carried.edge_had_through.extend(edge.had_through);
    let started = Instant::now();

    let mut journal = JournalTail::new(&journal::path_in(&o.out));
    let mut features = Features::default();
    let mut pending: VecDeque<StepRecord> = VecDeque::new();
    let mut latest: Option<Latest> = None;
    let mut last_time = 0.0f64;
    let mut waiting_since: Option<Instant> = None;
    let mut removal_due = ctx.restarted;
    let mut last_state = Instant::now();
    let mut dirty = true;
    let empty = Map::default();
    let mut sync_ms: Vec<f64> = Vec::new();
    let mut interrupted = false;

    let final_map = loop {
        if ctx.stopping(&transport) {
            interrupted = true;
            break None;
        }
        pulse.beat(carried.steps_seen);
        steps.wait(POLL);
        for message in journal.poll()? {
            if let MapperBody::Mapping(input) = &message.body {
                features.remember(input);
                let uploads = policy
                    .on_mapping_input(input, last_time)
                    .map_err(link_error)?;
                edge.send(uploads)?;
            }
        }
        // The snapshot first: local mapping publishes each step's record before the snapshot
        // with its map, so every record the snapshot contains is in the queue by then (and the
        // final snapshot is never taken for the end with a record still unread).
        if let Some(sample) = snapshots.receive_latest()? {
            match SnapshotMessage::decode(sample.payload()) {
                Ok(message) => {
                    latest = Some(Latest {
                        ack: message.ack,
                        is_final: message.is_final,
                        parts: message.map,
                        retired: message.retired,
                        map: None,
                    });
                }
                Err(e) => eprintln!("sync: undecodable snapshot: {e}"),
            }
        }
        while let Some(sample) = steps.receive()? {
            match StepRecord::decode(sample.payload()) {
                Ok(record) => {
                    // A new local mapping counts from 1 (sync starts before the first one).
                    let expected = match carried.last_step {
                        Some((pid, n)) if pid == record.mapper_pid => n + 1,
                        _ => 1,
                    };
                    carried.steps_missed += record.number.saturating_sub(expected);
                    carried.last_step = Some((record.mapper_pid, record.number));
                    dirty = true;
                    pending.push_back(record);
                }
                Err(e) => eprintln!("sync: undecodable step record: {e}"),
            }
        }
        // The steps the newest snapshot contains, with its map.
        let covered = |latest: &Option<Latest>, r: &StepRecord| {
            latest
                .as_ref()
                .is_some_and(|l| l.is_final || r.ack <= l.ack)
        };
        if pending.front().is_some_and(|r| covered(&latest, r))
            && let Some(l) = latest.as_mut()
            && l.map.is_none()
        {
            match features.rebuild(&l.parts) {
                Ok(map) => {
                    l.map = Some(map);
                    waiting_since = None;
                }
                Err(e) => {
                    let since = *waiting_since.get_or_insert_with(Instant::now);
                    if since.elapsed() > FEATURE_WAIT {
                        eprintln!("sync: snapshot without its features ({e}): steps merged later");
                        carried.feature_errors += 1;
                        waiting_since = None;
                        // An empty map in its place: the records go with the next snapshot.
                        l.parts = MapParts::default();
                    }
                }
            }
        }
        let mut processed = 0u64;
        while let Some(l) = latest.as_ref().filter(|l| l.map.is_some())
            && pending.front().is_some_and(|r| covered(&latest, r))
            && let Some(record) = pending.pop_front()
        {
            let map = l.map.as_ref().unwrap_or(&empty);
            let t = Instant::now();
            last_time = last_time.max(record.timestamp);
            if let Some(parts) = &record.retired {
                let retired = features.rebuild(parts).unwrap_or_else(|e| {
                    eprintln!("sync: retired map without its features: {e}");
                    carried.feature_errors += 1;
                    Map::default()
                });
                let uploads = policy
                    .on_map_retired(&retired, record.timestamp)
                    .map_err(link_error)?;
                edge.send(uploads)?;
                carried.maps_retired += 1;
                carried.keyframe_ids.clear();
                carried.point_ids.clear();
                removal_due = false;
            }
            if removal_due {
                // A restarted sync: what the edge may hold that the device culled meanwhile.
                removal_due = false;
                let removed_keyframes: Vec<u64> = carried
                    .keyframe_ids
                    .iter()
                    .copied()
                    .filter(|k| map.keyframe(KeyframeId(*k)).is_none())
                    .collect();
                let removed_points: Vec<u64> = carried
                    .point_ids
                    .iter()
                    .copied()
                    .filter(|p| map.point(map::MapPointId(*p)).is_none())
                    .collect();
                if !removed_keyframes.is_empty() || !removed_points.is_empty() {
                    edge.send(vec![removal_upload(
                        &options,
                        carried.maps_retired,
                        removed_keyframes,
                        removed_points,
                        record.timestamp,
                    )?])?;
                    carried.removal_uploads += 1;
                }
            }
            let uploads = policy
                .on_mapping_step(map, &record.step, record.timestamp)
                .map_err(link_error)?;
            edge.send(uploads)?;
            carried.keyframe_ids.extend(map.keyframe_ids().map(|k| k.0));
            carried.point_ids.extend(map.points().map(|p| p.id.0));
            sync_ms.push(t.elapsed().as_secs_f64() * 1e3);
            carried.steps_seen += 1;
            processed += 1;
            dirty = true;
        }
        carried.steps_merged += processed.saturating_sub(1);
        while let Some(p) = poses.receive()? {
            if p.end != 0 {
                continue;
            }
            edge.link.frame(p.timestamp);
            let map = latest
                .as_ref()
                .and_then(|l| l.map.as_ref())
                .unwrap_or(&empty);
            let uploads = policy.on_frame(map, p.timestamp).map_err(link_error)?;
            edge.send(uploads)?;
        }
        // Acknowledgements; map updates are loop corrections, which this role does not apply.
        let updates = edge.link.map_updates().map_err(link_error)?;
        if !updates.is_empty() {
            eprintln!(
                "sync: {} map update(s) from the edge ignored (no loop closing under --processes)",
                updates.len()
            );
        }
        if let Some(l) = &latest
            && l.is_final
            && pending.is_empty()
            && let Some(map) = features.rebuild(&l.parts).ok().or_else(|| l.map.clone())
        {
            let retired: Vec<Map> = l
                .retired
                .iter()
                .filter_map(|p| features.rebuild(p).ok())
                .collect();
            break Some((map, retired));
        }
        if dirty && last_state.elapsed() >= STATE_PERIOD {
            let mut state = edge.totals(&carried);
            state.sync_step_ms.extend(&sync_ms);
            state.events = add_events(carried.events, events_at_start, policy.events());
            state.write(&state_path)?;
            last_state = Instant::now();
            dirty = false;
        }
    };

    let flush_start = Instant::now();
    let mut flush_error = None;
    if let Some((map, _)) = &final_map {
        let uploads = policy.finish(map, last_time).map_err(link_error)?;
        edge.send(uploads)?;
        if let Err(e) = edge.link.flush() {
            eprintln!("sync: {e}");
            flush_error = Some(e.to_string());
        }
        let _ = edge.link.map_updates();
    }
    let flush_s = flush_start.elapsed().as_secs_f64();
    let mut totals = edge.totals(&carried);
    totals.sync_step_ms.extend(&sync_ms);
    totals.events = add_events(carried.events, events_at_start, policy.events());
    totals.write(&state_path)?;
    let wall_s = started.elapsed().as_secs_f64();
    let profile_name = edge.profile.name.clone();
    let unacknowledged = edge.link.unacknowledged();
    let Edge { link, emulator, .. } = edge;
    let _ = link.close();
    emulator.stop();
    if let Some((map, retired)) = &final_map {
        write_device_maps(&o.out, options.agent, map, retired, totals.maps_retired);
    }
    let section = section(
        &options,
        &profile_name,
        &totals,
        duration_s,
        flush_s,
        wall_s,
        unacknowledged,
        flush_error,
        interrupted,
    );
    let path = o.out.join(SECTION_FILE);
    std::fs::write(
        &path,
        serde_json::to_string_pretty(&section).unwrap_or_default(),
    )
    .map_err(|source| RuntimeError::Io { path, source })?;
    Ok(())
}

/// Carried events plus what this process's policy counted since its start.
fn add_events(carried: [u64; 5], at_start: [u64; 5], now: EventCounts) -> [u64; 5] {
    let now = event_array(now);
    std::array::from_fn(|i| carried[i] + now[i].saturating_sub(at_start[i]))
}

/// An upload that only removes elements from the edge's map `map_id`.
fn removal_upload(
    options: &SyncOptions,
    map_id: u32,
    removed_keyframes: Vec<u64>,
    removed_points: Vec<u64>,
    now: f64,
) -> Result<Upload, RuntimeError> {
    let empty =
        map_codec::Submap::from_map_keyframes(&Map::default(), &[], options.agent, map_id, 0);
    let codec =
        map_codec::encode(&empty, &map_codec::CodecConfig::default()).map_err(link_error)?;
    Ok(Upload {
        kind: UploadKind::Submap,
        payload: SubmapUpload {
            event: UploadEvent::Stable,
            map_id,
            removed_keyframes,
            removed_points,
            codec,
        }
        .encode(),
        changed_at: now,
        keyframes: 0,
        points: 0,
    })
}

/// Where the device's map `map_id` is written at the end of a run.
pub fn device_map_path(out: &Path, agent: u32, map_id: u32) -> PathBuf {
    out.join(format!("device-agent-{agent}-map-{map_id}.es2m"))
}

/// The device's maps as lossless codec containers (the edge writes its own the same way).
fn write_device_maps(out: &Path, agent: u32, map: &Map, retired: &[Map], maps_retired: u32) {
    // Local mapping's list of retired maps starts at its own start: number them back from
    // the active map.
    let first = maps_retired.saturating_sub(retired.len() as u32);
    let all = retired
        .iter()
        .enumerate()
        .map(|(i, m)| (first + i as u32, m))
        .chain(std::iter::once((maps_retired, map)));
    for (map_id, m) in all {
        let submap = map_codec::Submap::from_map(m, agent, map_id, m.epoch());
        match map_codec::encode(&submap, &map_codec::CodecConfig::default()) {
            Ok(bytes) => {
                let path = device_map_path(out, agent, map_id);
                if let Err(e) = std::fs::write(&path, bytes) {
                    eprintln!("sync: {}: {e}", path.display());
                }
            }
            Err(e) => eprintln!("sync: device map {map_id} not written: {e}"),
        }
    }
}

fn percentiles(ms: &[f64]) -> Value {
    let s = eval::LatencyStats::from_samples(ms);
    let f = |v: f64| if v.is_finite() { json!(v) } else { Value::Null };
    json!({"p50": f(s.p50), "p95": f(s.p95), "max": f(s.max), "count": s.count})
}

/// The report's `sync` section, with the same fields as the in-process run's (`mobile`'s
/// `sync.rs`) plus what only processes have (restarts, step records merged or missed).
#[allow(clippy::too_many_arguments)]
fn section(
    options: &SyncOptions,
    link: &str,
    t: &Carried,
    duration_s: f64,
    flush_s: f64,
    wall_s: f64,
    unacknowledged: usize,
    flush_error: Option<String>,
    interrupted: bool,
) -> Value {
    let up: u64 = t.by_kind.values().map(|k| k[0]).sum();
    let down: u64 = t.by_kind.values().map(|k| k[1]).sum();
    let seconds = if duration_s > 0.0 { duration_s } else { wall_s };
    let by_kind: serde_json::Map<String, Value> = t
        .by_kind
        .iter()
        .map(|(k, v)| {
            (
                k.clone(),
                json!({"bytes_up": v[0], "bytes_down": v[1],
                       "messages_up": v[2], "messages_down": v[3]}),
            )
        })
        .collect();
    let mut all_delays = t.up_delays_ms.clone();
    all_delays.extend(&t.down_delays_ms);
    let e = t.events;
    json!({
        "policy": options.policy,
        "trimmed": options.trimmed && options.policy == "event",
        "link": link,
        "deployment": "processes",
        "bytes_up": up,
        "bytes_down": down,
        "mb_per_s_up": up as f64 / eval::BYTES_PER_MB / seconds,
        "mb_per_s_down": down as f64 / eval::BYTES_PER_MB / seconds,
        "seconds": seconds,
        "by_kind": by_kind,
        "events": {"loop": e[0], "stable": e[1], "new_map": e[2], "final": e[3], "periodic": e[4]},
        "map_update_delay_ms": percentiles(&all_delays),
        "map_update_delay_up_ms": percentiles(&t.up_delays_ms),
        "map_update_delay_down_ms": percentiles(&t.down_delays_ms),
        "messages_sent": t.sent,
        "messages_resent": t.resent,
        "dropped_from_queue": t.dropped_from_queue,
        "peak_queue_bytes": t.peak_queue_bytes,
        "map_updates_received": t.map_updates,
        "link_tcp_bytes_up": t.link_tcp_up,
        "link_tcp_bytes_down": t.link_tcp_down,
        "sync_step_ms": percentiles(&t.sync_step_ms),
        "flush_s": flush_s,
        "wall_s": wall_s,
        "unacknowledged_at_end": unacknowledged,
        "flush_error": flush_error,
        "interrupted": interrupted,
        "processes": {
            "incarnations": t.incarnations,
            "steps_seen": t.steps_seen,
            "steps_merged": t.steps_merged,
            "steps_missed": t.steps_missed,
            "removal_uploads": t.removal_uploads,
            "feature_errors": t.feature_errors,
            "edge_had_through_at_restart": t.edge_had_through,
            "state_period_ms": STATE_PERIOD.as_secs_f64() * 1e3,
        },
        "edge": Value::Null,
    })
}

/// The sync section a run left in `out`, if it had a sync role.
pub fn section_in(out: &Path) -> Option<Value> {
    let text = std::fs::read_to_string(out.join(SECTION_FILE)).ok()?;
    serde_json::from_str(&text).ok()
}
