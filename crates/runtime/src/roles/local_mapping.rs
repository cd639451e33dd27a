//! `local_ba`: local mapping as a process. Takes tracking's numbered messages in order, runs
//! [`LocalMapper::process`] on each and publishes the resulting snapshot (latest only). After a
//! restart it has no map: it asks for a resume (heartbeat flag) and the tracker sends the map
//! of its newest snapshot plus every message sent after it — the tracker holds all keyframe
//! features anyway, so nothing needs to survive the crash here.

use std::collections::BTreeMap;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use iceoryx2::prelude::Service;
use local_ba::{LocalMapper, LocalMappingSettings, StepReport};
use map::{Map, MapParts, MappingInput};

use super::{Pulse, RoleContext};
use crate::RuntimeError;
use crate::maplock::MapLock;
use crate::options::MapAccess;
use ipc::messages::{MapperBody, Role, SnapshotMessage, StepRecord, ToMapper, now_ns};
use ipc::services::{BytesSender, Transport};
use ipc::wire::Writer;

/// A fresh local mapping that has not seen the start of tracking's stream by then asks for a
/// resume (a restarted one asks at once); at the very start of a run the first message is
/// usually still to come, and a resume would only repeat it.
const START_GRACE: Duration = Duration::from_secs(2);
/// A missing message (lost while the buffer was full) is waited for this long, then a resume
/// is asked for.
const GAP_TIMEOUT: Duration = Duration::from_secs(1);

struct Mapping {
    mapper: LocalMapper,
    session: Option<u64>,
    /// Number of the last message processed.
    processed: u64,
    queue: BTreeMap<u64, MapperBody>,
    /// Processing can go on: the stream was seen from its first message, or resumed.
    synced: bool,
    gap_since: Option<Instant>,
    retired: Vec<Map>,
    steps: Vec<(f64, StepReport)>,
    finished: bool,
    errors: u64,
}

impl Mapping {
    fn adopt(&mut self, session: u64) {
        if self.session != Some(session) {
            self.session = Some(session);
            self.processed = 0;
            self.queue.clear();
            self.synced = false;
            self.finished = false;
        }
    }

    fn take(&mut self, message: ToMapper) -> Option<(u64, Box<Map>)> {
        match message {
            ToMapper::Next { session, message } => {
                self.adopt(session);
                if message.seq > self.processed {
                    if message.seq == 1 {
                        self.synced = true;
                    }
                    self.queue.insert(message.seq, message.body);
                }
                None
            }
            ToMapper::Resume {
                session,
                base,
                pending,
            } => {
                self.adopt(session);
                let base = base
                    .filter(|(ack, _)| *ack > self.processed)
                    .map(|(ack, map)| (ack, Box::new(map)));
                if let Some((ack, _)) = &base {
                    self.queue.retain(|&seq, _| seq > *ack);
                }
                let floor = base.as_ref().map_or(self.processed, |(ack, _)| *ack);
                for m in pending {
                    if m.seq > floor {
                        self.queue.entry(m.seq).or_insert(m.body);
                    }
                }
                self.synced = true;
                base
            }
        }
    }
}

/// The step records for the sync role (only when the run has one): each step's report, before
/// the snapshot with the map after it.
struct StepFeed<S: Service> {
    sender: BytesSender<S, ()>,
    number: u64,
    /// Sequence time of the newest message (a reset's step has none of its own).
    last_timestamp: f64,
    buf: Vec<u8>,
}

impl<S: Service> StepFeed<S> {
    /// Notes the sequence time of `input` (before local mapping takes it).
    fn note(&mut self, input: &MappingInput) {
        match input {
            MappingInput::Keyframe { keyframe, .. } => self.last_timestamp = keyframe.timestamp,
            MappingInput::Initial(map) => {
                if let Some(t) = map.keyframes().map(|k| k.timestamp).reduce(f64::max) {
                    self.last_timestamp = t;
                }
            }
            MappingInput::Reset => {}
        }
    }

    fn send(&mut self, m: &Mapping, retired: Option<&Map>) {
        self.number += 1;
        let record = StepRecord {
            session: m.session.unwrap_or(0),
            ack: m.processed,
            mapper_pid: std::process::id(),
            number: self.number,
            timestamp: self.last_timestamp,
            step: m.mapper.last_step().clone(),
            retired: retired.map(Map::to_parts),
            published_ns: now_ns(),
        };
        let mut w = Writer::reuse(std::mem::take(&mut self.buf));
        record.encode(&mut w);
        // A sync role that is down (restarting) misses the record; it counts the gap.
        if let Err(e) = self.sender.send((), &w.buf) {
            eprintln!("local_ba: step record {}: {e}", self.number);
        }
        self.buf = w.buf;
    }
}

pub fn run<S: Service>(ctx: &RoleContext) -> Result<(), RuntimeError> {
    let o = &ctx.options;
    let started = Instant::now();
    let transport = Transport::<S>::new(&o.instance, "local_ba")?;
    let inbox = transport.keyframe_receiver()?;
    let snapshots = transport.snapshot_sender()?;
    let mut feed = match &o.sync {
        Some(_) => Some(StepFeed {
            sender: transport.step_sender()?,
            number: 0,
            last_timestamp: 0.0,
            buf: Vec::new(),
        }),
        None => None,
    };
    let mut pulse = Pulse::new(&transport, Role::LocalBa)?;
    let lock = match o.map_access {
        MapAccess::Locked => Some(MapLock::open(&o.lock_path())?),
        MapAccess::DoubleBuffer => None,
    };
    let mapper = LocalMapper::with_checked_settings(LocalMappingSettings::default())?;
    let abort = mapper.abort_flag();
    let done = Arc::new(AtomicBool::new(false));
    let abort_thread = {
        let instance = o.instance.clone();
        let done = Arc::clone(&done);
        let abort = Arc::clone(&abort);
        std::thread::Builder::new()
            .name("abort_listener".into())
            .spawn(move || -> Result<(), RuntimeError> {
                let transport = Transport::<S>::new(&instance, "local_ba_abort")?;
                let events = transport.abort_receiver()?;
                while !done.load(Ordering::Relaxed) {
                    if events.wait(Duration::from_millis(50)) {
                        abort.store(true, Ordering::Relaxed);
                    }
                }
                Ok(())
            })
            .map_err(|source| RuntimeError::Os {
                what: "starting the abort listener".into(),
                source,
            })?
    };
    let mut m = Mapping {
        mapper,
        session: None,
        processed: 0,
        queue: BTreeMap::new(),
        synced: false,
        gap_since: None,
        retired: Vec::new(),
        steps: Vec::new(),
        finished: false,
        errors: 0,
    };
    let mut buf = Vec::new();
    let mut resume_request = 0u64;
    let mut wanted_resume = false;
    let result = loop {
        if ctx.stopping(&transport) {
            break Ok(());
        }
        let wants_resume = !m.synced
            && (ctx.restarted || started.elapsed() > START_GRACE || !m.queue.is_empty())
            || m.gap_since.is_some_and(|t| t.elapsed() > GAP_TIMEOUT);
        if wants_resume && !wanted_resume {
            resume_request += 1;
        }
        wanted_resume = wants_resume;
        pulse.beat_with(m.processed, wants_resume, resume_request);
        // A restarted tracker subscribing meanwhile gets the newest snapshot now, not at the
        // next keyframe (it resumes in that map; issue 24).
        snapshots.update_connections();
        inbox.wait(Duration::from_millis(20));
        while let Some(sample) = inbox.receive()? {
            match ToMapper::decode(sample.payload()) {
                Ok(message) => {
                    if let Some((ack, map)) = m.take(message) {
                        // Resume: the map as the tracker last saw it replaces whatever we had.
                        let step = Instant::now();
                        let _guard = lock.as_ref().map(|l| l.lock()).transpose()?;
                        // No keyframes: local mapping had no map after `ack` (a reset).
                        let input = if map.n_keyframes() == 0 {
                            MappingInput::Reset
                        } else {
                            MappingInput::Initial(map)
                        };
                        if let Some(f) = feed.as_mut() {
                            f.note(&input);
                        }
                        match m.mapper.process(input) {
                            Ok(Some(snapshot)) => {
                                m.processed = ack;
                                let retired = m.mapper.take_retired_map();
                                let ms = step.elapsed().as_secs_f64() * 1e3;
                                m.steps.push((ms, m.mapper.last_step().clone()));
                                if let Some(f) = feed.as_mut() {
                                    f.send(&m, retired.as_ref());
                                }
                                m.retired.extend(retired);
                                publish(&snapshots, &mut buf, &m, snapshot.to_parts(), false)?;
                            }
                            Ok(None) => {
                                m.processed = ack;
                                let retired = m.mapper.take_retired_map();
                                if let Some(f) = feed.as_mut() {
                                    f.send(&m, retired.as_ref());
                                }
                                m.retired.extend(retired);
                                publish(&snapshots, &mut buf, &m, MapParts::default(), false)?;
                            }
                            Err(e) => {
                                m.errors += 1;
                                eprintln!("local_ba: resuming: {e}");
                            }
                        }
                    }
                }
                Err(e) => {
                    m.errors += 1;
                    eprintln!("local_ba: dropping a message: {e}");
                }
            }
        }
        m.queue.retain(|&seq, _| seq > m.processed);
        while m.synced
            && let Some(body) = m.queue.remove(&(m.processed + 1))
        {
            // The abort flag says "a newer keyframe is waiting": cleared when a message is
            // taken, set again if more are queued (local_ba's contract).
            abort.store(!m.queue.is_empty(), Ordering::Relaxed);
            m.processed += 1;
            pulse.beat_with(m.processed, false, resume_request);
            let _guard = lock.as_ref().map(|l| l.lock()).transpose()?;
            match body {
                MapperBody::Mapping(input) => {
                    let step = Instant::now();
                    if let Some(f) = feed.as_mut() {
                        f.note(&input);
                    }
                    let published = m.mapper.process(input);
                    let ms = step.elapsed().as_secs_f64() * 1e3;
                    m.steps.push((ms, m.mapper.last_step().clone()));
                    let retired = m.mapper.take_retired_map();
                    if let Some(f) = feed.as_mut() {
                        f.send(&m, retired.as_ref());
                    }
                    m.retired.extend(retired);
                    let parts = match published {
                        Ok(Some(snapshot)) => snapshot.to_parts(),
                        // A reset publishes no map; the empty one acknowledges the message.
                        Ok(None) => MapParts::default(),
                        // The map local mapping goes on with, so that a resume from this
                        // snapshot restores it.
                        Err(e) => {
                            m.errors += 1;
                            eprintln!("local_ba: message {}: {e}", m.processed);
                            m.mapper.map().to_parts()
                        }
                    };
                    publish(&snapshots, &mut buf, &m, parts, false)?;
                }
                MapperBody::Finish => {
                    m.finished = true;
                    let parts = m.mapper.map().to_parts();
                    publish(&snapshots, &mut buf, &m, parts, true)?;
                }
            }
        }
        m.gap_since = match (m.synced, m.queue.is_empty()) {
            (true, false) => m.gap_since.or(Some(Instant::now())),
            _ => None,
        };
    };
    done.store(true, Ordering::Relaxed);
    let _ = abort_thread.join();
    result
}

fn publish<S: Service>(
    sender: &BytesSender<S, ()>,
    buf: &mut Vec<u8>,
    m: &Mapping,
    map: MapParts,
    is_final: bool,
) -> Result<(), RuntimeError> {
    let message = SnapshotMessage {
        session: m.session.unwrap_or(0),
        ack: m.processed,
        is_final,
        map,
        retired: if is_final {
            m.retired.iter().map(Map::to_parts).collect()
        } else {
            Vec::new()
        },
        steps: if is_final {
            m.steps.clone()
        } else {
            Vec::new()
        },
        published_ns: now_ns(),
    };
    let mut w = Writer::reuse(std::mem::take(buf));
    message.encode(&mut w);
    let result = sender.send((), &w.buf);
    *buf = w.buf;
    Ok(result?)
}
