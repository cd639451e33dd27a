//! One agent's session on the edge: its maps, its sequence numbers, its statistics, its log.

use std::collections::BTreeMap;
use std::io::{Read, Write};
use std::path::{Path, PathBuf};

use map_sync::{Control, MapReplica, PeriodicEdge, UploadKind, apply_upload};
use net::{Envelope, MessageKind, unix_micros};

use crate::EdgeError;
use crate::loops::LoopCloser;

/// Counts of what one agent sent and what became of it.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct AgentStats {
    /// Messages applied (in sequence).
    pub messages: u64,
    /// Envelope bytes of the messages that arrived (applied or not).
    pub bytes: u64,
    pub by_kind: BTreeMap<String, u64>,
    /// Envelopes refused by the transport checks (truncated, corrupted, oversized, wrong
    /// version, key and envelope disagreeing).
    pub rejected: u64,
    /// In-sequence messages whose payload did not decode or apply (acknowledged, not applied).
    pub payload_errors: u64,
    /// Messages that arrived again (already applied): acknowledged again, ignored.
    pub duplicates: u64,
    /// Messages ahead of the next expected sequence number: dropped (the agent resends).
    pub gaps: u64,
    /// Map update delay of each applied message, ms (stamp → applied).
    pub delays_ms: Vec<f64>,
    /// Map updates sent down.
    pub map_updates_sent: u64,
}

/// The session; see the crate documentation.
#[derive(Debug)]
pub struct AgentSession {
    agent: u32,
    policy: Option<String>,
    replica: MapReplica,
    periodic: Option<PeriodicEdge>,
    applied_through: u64,
    /// Sequence numbers of the edge's down messages to this agent.
    down_sequence: u64,
    /// UNIX µs of the oldest edge-side map change not yet sent down (periodic).
    down_dirty_since_us: Option<u64>,
    pub stats: AgentStats,
    /// Loop closing on this agent's maps.
    pub loops: LoopCloser,
    /// Run loop verification and correction on a worker thread (the server's sessions) rather
    /// than inside [`AgentSession::receive`] (replays and in-memory tests, which need the
    /// result in order). Why: one correction held the message loop, and with it every agent,
    /// for 0.2–2 s (`correct_ms` p50 211 ms unloaded, 995 ms loaded on warehouse-figure8).
    background_loops: bool,
    /// The hint being worked on, and the ones waiting (one at a time per agent: each
    /// correction starts from the loop edges of the one before).
    running_loop: Option<std::thread::JoinHandle<crate::loops::LoopOutcome>>,
    waiting_loops: std::collections::VecDeque<(u32, u64, Vec<u64>, geometry::PinholeCamera)>,
    log: Option<PathBuf>,
}

fn io_error(path: &Path) -> impl FnOnce(std::io::Error) -> EdgeError + '_ {
    move |source| EdgeError::Io {
        path: path.to_path_buf(),
        source,
    }
}

fn log_path(dir: &Path, agent: u32) -> PathBuf {
    dir.join(format!("agent-{agent}.log"))
}

impl AgentSession {
    pub fn new(agent: u32, state_dir: Option<&Path>) -> Self {
        Self {
            agent,
            policy: None,
            replica: MapReplica::default(),
            periodic: None,
            applied_through: 0,
            down_sequence: 0,
            down_dirty_since_us: None,
            stats: AgentStats::default(),
            loops: LoopCloser::default(),
            background_loops: false,
            running_loop: None,
            waiting_loops: std::collections::VecDeque::new(),
            log: state_dir.map(|d| log_path(d, agent)),
        }
    }

    /// Loop hints are verified and corrected on a worker thread from now on; their
    /// corrections come out of [`AgentSession::poll_loops`].
    pub fn set_background_loops(&mut self, on: bool) {
        self.background_loops = on;
    }

    /// Hints being verified or waiting.
    pub fn loops_in_progress(&self) -> usize {
        usize::from(self.running_loop.is_some()) + self.waiting_loops.len()
    }

    /// Collects a finished background verification (its correction as a map update to send)
    /// and starts the next waiting hint. `wait`: block until the running one finishes.
    pub fn poll_loops(&mut self, wait: bool) -> Vec<Envelope> {
        let mut out = Vec::new();
        loop {
            let finished = self
                .running_loop
                .as_ref()
                .is_some_and(|h| wait || h.is_finished());
            if finished && let Some(handle) = self.running_loop.take() {
                match handle.join() {
                    Ok(outcome) => {
                        let map_id = outcome.map_id();
                        let correction = self
                            .loops
                            .finish(self.replica.maps.get_mut(&map_id), outcome);
                        out.extend(self.loop_reply(correction));
                    }
                    Err(_) => {
                        self.loops.stats.failed += 1;
                        eprintln!("edge: agent {}: loop verification panicked", self.agent);
                    }
                }
            }
            if self.running_loop.is_some() {
                return out;
            }
            let Some((map_id, query, candidates, camera)) = self.waiting_loops.pop_front() else {
                return out;
            };
            let Some(map) = self.replica.maps.get(&map_id) else {
                self.stats.payload_errors += 1;
                eprintln!(
                    "edge: agent {}: loop candidate in map {map_id}, which the edge lacks",
                    self.agent
                );
                continue;
            };
            let Some(work) =
                self.loops
                    .prepare(map, self.agent, map_id, query, &candidates, &camera)
            else {
                out.extend(self.loop_reply(None));
                continue;
            };
            match std::thread::Builder::new()
                .name(format!("loop-{}", self.agent))
                .spawn(move || work.run())
            {
                Ok(handle) => self.running_loop = Some(handle),
                Err(e) => {
                    self.loops.stats.failed += 1;
                    eprintln!("edge: agent {}: no loop thread: {e}", self.agent);
                }
            }
            if !wait {
                return out;
            }
        }
    }

    /// Logs what a hint came to; the map update for a correction.
    fn loop_reply(&mut self, correction: Option<map_sync::LoopCorrection>) -> Vec<Envelope> {
        let Some(correction) = correction else {
            eprintln!(
                "edge: agent {}: loop rejected: {}",
                self.agent,
                self.loops.stats.last_rejections.last().map_or("", |s| s)
            );
            return Vec::new();
        };
        eprintln!(
            "edge: agent {}: loop KF{} ↔ KF{} corrected (map {} version {}, {} keyframes, {} points, {} fused)",
            self.agent,
            correction.query,
            correction.candidate,
            correction.map_id,
            correction.version,
            correction.correction.keyframes.len(),
            correction.correction.points.len(),
            correction.correction.fused.len()
        );
        self.stats.map_updates_sent += 1;
        vec![self.down_with_stamp(MessageKind::MapUpdate, correction.encode(), unix_micros())]
    }

    pub fn agent(&self) -> u32 {
        self.agent
    }

    /// The policy the agent said it runs (its hello), if it said.
    pub fn policy(&self) -> Option<&str> {
        self.policy.as_deref()
    }

    /// The highest sequence number applied (every one before it was too).
    pub fn applied_through(&self) -> u64 {
        self.applied_through
    }

    /// The agent's maps as the edge holds them: the merged replica, or for `periodic` the maps
    /// the edge's own local mapping built (what loop closing works on).
    pub fn replica(&self) -> MapReplica {
        let periodic = self.periodic.as_ref().map(|p| p.replica());
        match periodic {
            Some(r) if !r.maps.is_empty() => r,
            _ => self.replica.clone(),
        }
    }

    pub fn n_keyframes(&self) -> usize {
        self.replica().n_keyframes()
    }

    pub fn n_points(&self) -> usize {
        self.replica().n_points()
    }

    /// A down message to this agent with the next sequence number.
    pub fn down(&mut self, kind: MessageKind, payload: Vec<u8>) -> Envelope {
        self.down_with_stamp(kind, payload, 0)
    }

    fn down_with_stamp(&mut self, kind: MessageKind, payload: Vec<u8>, stamp_us: u64) -> Envelope {
        self.down_sequence += 1;
        Envelope {
            kind,
            agent: self.agent,
            sequence: self.down_sequence,
            stamp_us,
            payload,
        }
    }

    /// Handles one checked up message; returns the replies. Applied messages are appended to
    /// the log (if any) before they are acknowledged.
    pub fn receive(&mut self, envelope: &Envelope) -> Result<Vec<Envelope>, EdgeError> {
        self.stats.bytes += envelope.encoded_len() as u64;
        *self
            .stats
            .by_kind
            .entry(envelope.kind.name().to_string())
            .or_default() += 1;
        if envelope.sequence <= self.applied_through {
            self.stats.duplicates += 1;
            return Ok(vec![self.ack(Vec::new())]);
        }
        if envelope.sequence > self.applied_through + 1 {
            self.stats.gaps += 1;
            eprintln!(
                "edge: agent {}: message #{} ahead of #{}: dropped, the agent resends",
                self.agent,
                envelope.sequence,
                self.applied_through + 1
            );
            return Ok(vec![self.ack(Vec::new())]);
        }
        if let Some(path) = &self.log {
            append_log(path, envelope)?;
        }
        let mut replies = self.apply(envelope);
        let delay = if envelope.stamp_us > 0 {
            let d = unix_micros().saturating_sub(envelope.stamp_us);
            self.stats.delays_ms.push(d as f64 / 1e3);
            vec![(envelope.sequence, d)]
        } else {
            Vec::new()
        };
        replies.insert(0, self.ack(delay));
        Ok(replies)
    }

    fn ack(&mut self, delays_us: Vec<(u64, u64)>) -> Envelope {
        let payload = Control::Ack {
            through: self.applied_through,
            delays_us,
        }
        .encode();
        self.down(MessageKind::Control, payload)
    }

    /// Applies an in-sequence message; a payload that does not apply is logged and counted, and
    /// the sequence moves on (resending it would not help). Returns replies other than the ack.
    fn apply(&mut self, envelope: &Envelope) -> Vec<Envelope> {
        self.applied_through = envelope.sequence;
        self.stats.messages += 1;
        let result: Result<Vec<Envelope>, String> = match envelope.kind {
            MessageKind::Submap => {
                apply_upload(&mut self.replica, UploadKind::Submap, &envelope.payload)
                    .map(|_| Vec::new())
                    .map_err(|e| e.to_string())
            }
            MessageKind::MapOps => {
                apply_upload(&mut self.replica, UploadKind::MapOps, &envelope.payload)
                    .map(|_| Vec::new())
                    .map_err(|e| e.to_string())
            }
            MessageKind::Keyframe => self.apply_keyframe(&envelope.payload),
            MessageKind::Control => self.apply_control(&envelope.payload),
            MessageKind::MapUpdate => Err("map updates travel down, not up".into()),
        };
        match result {
            Ok(replies) => replies,
            Err(why) => {
                self.stats.payload_errors += 1;
                eprintln!(
                    "edge: agent {}: message #{} ({}): refused: {why}",
                    self.agent, envelope.sequence, envelope.kind
                );
                Vec::new()
            }
        }
    }

    fn periodic_edge(&mut self) -> Result<&mut PeriodicEdge, String> {
        if self.periodic.is_none() {
            let edge = PeriodicEdge::new(self.agent, local_ba::LocalMappingSettings::default())
                .map_err(|e| format!("starting local mapping on the edge: {e}"))?;
            self.periodic = Some(edge);
        }
        self.periodic
            .as_mut()
            .ok_or_else(|| "local mapping on the edge did not start".to_string())
    }

    fn apply_keyframe(&mut self, payload: &[u8]) -> Result<Vec<Envelope>, String> {
        let edge = self.periodic_edge()?;
        edge.apply(payload).map_err(|e| e.to_string())?;
        self.down_dirty_since_us.get_or_insert(unix_micros());
        Ok(Vec::new())
    }

    fn apply_control(&mut self, payload: &[u8]) -> Result<Vec<Envelope>, String> {
        match Control::decode(payload).map_err(|e| e.to_string())? {
            Control::Hello { policy } => {
                eprintln!("edge: agent {}: hello, policy `{policy}`", self.agent);
                self.policy = Some(policy);
                Ok(Vec::new())
            }
            Control::RequestMap { .. } => {
                let Some(edge) = self.periodic.as_ref() else {
                    return Ok(Vec::new());
                };
                let update = edge
                    .local_map_update(&map_codec::CodecConfig::default())
                    .map_err(|e| e.to_string())?;
                let Some(update) = update else {
                    return Ok(Vec::new());
                };
                let stamp = self.down_dirty_since_us.take().unwrap_or(0);
                self.stats.map_updates_sent += 1;
                Ok(vec![self.down_with_stamp(
                    MessageKind::MapUpdate,
                    update,
                    stamp,
                )])
            }
            Control::Pull => {
                // Mapit's pull: the edge answers with the operations it made since the last
                // pull. It makes none of its own yet (loop closing will), so the answer is an
                // empty log — its bytes cross the link as SwarmMap's would.
                let ops = map_sync::mapit::encode_ops(0, &[]);
                Ok(vec![self.down(MessageKind::MapOps, ops)])
            }
            Control::LoopCandidate {
                map_id,
                query,
                candidates,
                camera,
            } => {
                if !self.replica.maps.contains_key(&map_id) {
                    return Err(format!(
                        "loop candidate in map {map_id}, which the edge lacks"
                    ));
                }
                if self.background_loops {
                    self.waiting_loops
                        .push_back((map_id, query, candidates, camera));
                    return Ok(self.poll_loops(false));
                }
                let Some(map) = self.replica.maps.get_mut(&map_id) else {
                    return Ok(Vec::new());
                };
                let outcome =
                    self.loops
                        .close(map, self.agent, map_id, query, &candidates, &camera);
                Ok(self.loop_reply(outcome))
            }
            Control::Ack { .. } => Err("acknowledgements travel down, not up".into()),
            Control::Bye => {
                eprintln!(
                    "edge: agent {}: bye after {} messages; {} keyframes, {} points",
                    self.agent,
                    self.stats.messages,
                    self.n_keyframes(),
                    self.n_points()
                );
                Ok(Vec::new())
            }
        }
    }

    pub fn stats_json(&self) -> serde_json::Value {
        let delays = eval::LatencyStats::from_samples(&self.stats.delays_ms);
        let finite = |v: f64| {
            if v.is_finite() {
                serde_json::json!(v)
            } else {
                serde_json::Value::Null
            }
        };
        serde_json::json!({
            "policy": self.policy,
            "messages": self.stats.messages,
            "bytes": self.stats.bytes,
            "by_kind": self.stats.by_kind,
            "rejected": self.stats.rejected,
            "payload_errors": self.stats.payload_errors,
            "duplicates": self.stats.duplicates,
            "gaps": self.stats.gaps,
            "map_updates_sent": self.stats.map_updates_sent,
            "loops": self.loops.stats_json(),
            "keyframes": self.n_keyframes(),
            "points": self.n_points(),
            "maps": self.replica().maps.len(),
            "map_update_delay_ms": {
                "p50": finite(delays.p50), "p95": finite(delays.p95), "max": finite(delays.max),
            },
        })
    }

    /// Writes each map as a lossless codec container `agent-<id>-map-<m>.es2m`.
    pub fn write_maps(&self, dir: &Path, agent: u32) -> Result<(), EdgeError> {
        for (map_id, map) in &self.replica().maps {
            let submap = to_submap(map, agent, *map_id);
            let bytes = match map_codec::encode(&submap, &map_codec::CodecConfig::default()) {
                Ok(b) => b,
                Err(e) => {
                    eprintln!("edge: agent {agent} map {map_id}: not written: {e}");
                    continue;
                }
            };
            let path = dir.join(format!("agent-{agent}-map-{map_id}.es2m"));
            std::fs::write(&path, bytes).map_err(io_error(&path))?;
        }
        Ok(())
    }
}

/// A replica map as a codec submap (observations of points it lacks left out).
pub fn to_submap(map: &map_sync::ReplicaMap, agent: u32, map_id: u32) -> map_codec::Submap {
    let keyframes = map
        .keyframes
        .iter()
        .map(|(id, kf)| map_codec::Keyframe {
            id: *id,
            camera_from_world: kf.camera_from_world,
            features: kf
                .observations
                .iter()
                .filter(|(p, _)| map.points.contains_key(p))
                .map(|(p, (keypoint, descriptor))| map_codec::Feature {
                    keypoint: *keypoint,
                    descriptor: *descriptor,
                    point_id: Some(*p),
                })
                .collect(),
            covisibility: Vec::new(),
        })
        .collect();
    let points = map
        .points
        .iter()
        .map(|(id, p)| map_codec::MapPoint {
            id: *id,
            position: p.position,
            descriptor: p.descriptor,
        })
        .collect();
    map_codec::Submap {
        agent_id: agent,
        map_id,
        epoch: 0,
        keyframes,
        points,
    }
}

/// Appends `[u32 length][envelope]` to the agent's log.
fn append_log(path: &Path, envelope: &Envelope) -> Result<(), EdgeError> {
    let bytes = envelope.encode();
    let mut file = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .map_err(io_error(path))?;
    let len = u32::try_from(bytes.len()).unwrap_or(u32::MAX);
    file.write_all(&len.to_le_bytes()).map_err(io_error(path))?;
    file.write_all(&bytes).map_err(io_error(path))?;
    file.sync_data().map_err(io_error(path))
}

/// Rebuilds the sessions from the logs in `dir`. A log whose tail is damaged (a crash mid
/// write) is read up to the damage.
pub fn restore(dir: &Path, max_payload: usize) -> Result<BTreeMap<u32, AgentSession>, EdgeError> {
    let mut sessions = BTreeMap::new();
    let entries = std::fs::read_dir(dir).map_err(io_error(dir))?;
    for entry in entries.flatten() {
        let name = entry.file_name().to_string_lossy().to_string();
        let Some(agent) = name
            .strip_prefix("agent-")
            .and_then(|r| r.strip_suffix(".log"))
            .and_then(|a| a.parse::<u32>().ok())
        else {
            continue;
        };
        let path = entry.path();
        let mut bytes = Vec::new();
        std::fs::File::open(&path)
            .and_then(|mut f| f.read_to_end(&mut bytes))
            .map_err(io_error(&path))?;
        let mut session = AgentSession::new(agent, None);
        let mut at = 0usize;
        while let Some(len_bytes) = bytes.get(at..at + 4) {
            let len = u32::from_le_bytes([len_bytes[0], len_bytes[1], len_bytes[2], len_bytes[3]])
                as usize;
            let Some(frame) = bytes.get(at + 4..at + 4 + len) else {
                eprintln!(
                    "edge: {}: truncated at byte {at}: read up to there",
                    path.display()
                );
                break;
            };
            match Envelope::decode(frame, max_payload) {
                Ok(e) if e.agent == agent => {
                    session.receive(&e)?;
                }
                Ok(e) => eprintln!(
                    "edge: {}: entry of agent {} skipped",
                    path.display(),
                    e.agent
                ),
                Err(e) => {
                    eprintln!(
                        "edge: {}: damaged at byte {at} ({e}): read up to there",
                        path.display()
                    );
                    break;
                }
            }
            at += 4 + len;
        }
        // Replayed deliveries are not fresh delays.
        session.stats.delays_ms.clear();
        session.log = Some(path);
        sessions.insert(agent, session);
    }
    Ok(sessions)
}
