//! The sync step's link to a real edge: [`NetworkLink`] puts each upload in an envelope with
//! the next sequence number and hands it to a sender thread (so a slow or stalled link never
//! blocks the pipeline), keeps it until the edge acknowledges it, resends what was not
//! acknowledged after an outage, and collects acknowledgements (the map update delay the edge
//! measured) and map updates from the edge.
//!
//! Memory is bounded: at most [`NetworkOptions::queue_limit_bytes`] of unacknowledged messages
//! are kept; beyond that the oldest are dropped and counted (the edge then lacks them).

use std::collections::VecDeque;
use std::sync::mpsc::{Receiver, Sender, channel};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use net::{Accounting, Envelope, MessageKind, MobileLink, unix_micros};

use crate::messages::Control;
use crate::pipeline::{PipelineError, SyncLink};
use crate::{Upload, UploadKind};

/// Settings of a [`NetworkLink`].
#[derive(Clone, Debug)]
pub struct NetworkOptions {
    /// Unacknowledged messages kept for resending, bytes.
    pub queue_limit_bytes: usize,
    /// With messages unacknowledged and the sender idle this long, everything unacknowledged
    /// is sent again (the edge drops what it already has).
    pub resend_after: Duration,
    /// How long [`SyncLink::flush`] waits for the last acknowledgement.
    pub flush_timeout: Duration,
}

impl Default for NetworkOptions {
    fn default() -> Self {
        Self {
            queue_limit_bytes: 256 << 20,
            resend_after: Duration::from_secs(5),
            flush_timeout: Duration::from_secs(120),
        }
    }
}

pub fn message_kind(kind: UploadKind) -> MessageKind {
    match kind {
        UploadKind::Submap => MessageKind::Submap,
        UploadKind::Keyframe => MessageKind::Keyframe,
        UploadKind::MapOps => MessageKind::MapOps,
        UploadKind::Control => MessageKind::Control,
    }
}

/// What the link saw, for the report.
#[derive(Clone, Debug, Default)]
pub struct LinkStats {
    pub sent: u64,
    pub resent: u64,
    pub dropped_from_queue: u64,
    pub acked_through: u64,
    /// Map update delay, up (change on the device → applied on the edge), ms.
    pub up_delays_ms: Vec<f64>,
    /// Map update delay, down (change on the edge → applied on the device), ms.
    pub down_delays_ms: Vec<f64>,
    pub map_updates: u64,
    pub pulls_answered: u64,
    pub bad_down_messages: u64,
    /// Most bytes held unacknowledged at once.
    pub peak_queue_bytes: usize,
}

struct Sending {
    busy: usize,
    last_idle: Instant,
}

/// A [`SyncLink`] over zenoh; see the module documentation.
pub struct NetworkLink {
    link: Arc<MobileLink>,
    agent: u32,
    options: NetworkOptions,
    next_sequence: u64,
    unacked: VecDeque<Envelope>,
    unacked_bytes: usize,
    to_sender: Option<Sender<Envelope>>,
    sender: Option<JoinHandle<()>>,
    sending: Arc<Mutex<Sending>>,
    /// Sequence time → UNIX µs of the frames processed, to stamp changes in wall-clock time.
    frame_clock: Vec<(f64, u64)>,
    map_updates: Vec<Vec<u8>>,
    last_progress: Instant,
    pub stats: LinkStats,
}

impl std::fmt::Debug for NetworkLink {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("NetworkLink")
            .field("agent", &self.agent)
            .field("next_sequence", &self.next_sequence)
            .field("unacked", &self.unacked.len())
            .finish_non_exhaustive()
    }
}

fn sender_loop(link: Arc<MobileLink>, queue: Receiver<Envelope>, sending: Arc<Mutex<Sending>>) {
    for envelope in queue {
        if let Err(e) = link.send(&envelope) {
            eprintln!("sync: sending #{} failed: {e}", envelope.sequence);
        }
        let mut s = sending.lock().unwrap_or_else(|p| p.into_inner());
        s.busy = s.busy.saturating_sub(1);
        if s.busy == 0 {
            s.last_idle = Instant::now();
        }
    }
}

impl NetworkLink {
    /// Wraps an open [`MobileLink`] and says hello with the policy's name.
    pub fn new(
        link: MobileLink,
        policy: &str,
        options: NetworkOptions,
    ) -> Result<Self, PipelineError> {
        let agent = link.agent();
        let link = Arc::new(link);
        let (to_sender, queue) = channel();
        let sending = Arc::new(Mutex::new(Sending {
            busy: 0,
            last_idle: Instant::now(),
        }));
        let sender = {
            let (link, sending) = (Arc::clone(&link), Arc::clone(&sending));
            std::thread::Builder::new()
                .name("sync-send".into())
                .spawn(move || sender_loop(link, queue, sending))
                .map_err(|e| PipelineError::Link(format!("starting the sender: {e}")))?
        };
        let mut this = Self {
            link,
            agent,
            options,
            next_sequence: 1,
            unacked: VecDeque::new(),
            unacked_bytes: 0,
            to_sender: Some(to_sender),
            sender: Some(sender),
            sending,
            frame_clock: Vec::new(),
            map_updates: Vec::new(),
            last_progress: Instant::now(),
            stats: LinkStats::default(),
        };
        this.enqueue(
            MessageKind::Control,
            Control::Hello {
                policy: policy.to_string(),
            }
            .encode(),
            0,
        )?;
        Ok(this)
    }

    pub fn accounting(&self) -> &Arc<Accounting> {
        self.link.accounting()
    }

    /// Waits (bounded) until the edge is connected, so that the first messages are not
    /// published into nothing.
    pub fn wait_connected(&self, timeout: Duration) -> bool {
        let deadline = Instant::now() + timeout;
        while Instant::now() < deadline {
            if self.link.connected() {
                return true;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        false
    }

    fn hand_over(&self, envelope: Envelope) -> Result<(), PipelineError> {
        {
            let mut s = self.sending.lock().unwrap_or_else(|p| p.into_inner());
            s.busy += 1;
        }
        self.to_sender
            .as_ref()
            .ok_or_else(|| PipelineError::Link("the sender has stopped".into()))?
            .send(envelope)
            .map_err(|_| PipelineError::Link("the sender has stopped".into()))
    }

    fn enqueue(
        &mut self,
        kind: MessageKind,
        payload: Vec<u8>,
        stamp_us: u64,
    ) -> Result<(), PipelineError> {
        let envelope = Envelope {
            kind,
            agent: self.agent,
            sequence: self.next_sequence,
            stamp_us,
            payload,
        };
        self.next_sequence += 1;
        self.unacked_bytes += envelope.encoded_len();
        self.unacked.push_back(envelope.clone());
        while self.unacked_bytes > self.options.queue_limit_bytes && self.unacked.len() > 1 {
            if let Some(old) = self.unacked.pop_front() {
                self.unacked_bytes -= old.encoded_len();
                self.stats.dropped_from_queue += 1;
            }
        }
        self.stats.peak_queue_bytes = self.stats.peak_queue_bytes.max(self.unacked_bytes);
        self.stats.sent += 1;
        self.hand_over(envelope)
    }

    /// The wall-clock time of sequence time `t` (the frame being processed then).
    fn wall_time_of(&self, t: f64) -> u64 {
        let i = self.frame_clock.partition_point(|(s, _)| *s <= t);
        match i.checked_sub(1).and_then(|i| self.frame_clock.get(i)) {
            Some(&(_, us)) => us,
            None => self.frame_clock.first().map_or_else(unix_micros, |f| f.1),
        }
    }

    /// Handles whatever the edge sent; resends after an outage.
    fn poll(&mut self) -> Result<(), PipelineError> {
        loop {
            let received = self
                .link
                .recv_timeout(Duration::ZERO)
                .map_err(|e| PipelineError::Link(e.to_string()))?;
            let Some(received) = received else {
                break;
            };
            let envelope = match received {
                Ok(e) => e,
                Err(rejection) => {
                    self.stats.bad_down_messages += 1;
                    eprintln!("sync: down message rejected: {rejection}");
                    continue;
                }
            };
            match envelope.kind {
                MessageKind::Control => match Control::decode(&envelope.payload) {
                    Ok(Control::Ack { through, delays_us }) => self.acked(through, &delays_us),
                    Ok(other) => eprintln!("sync: unexpected control from the edge: {other:?}"),
                    Err(e) => {
                        self.stats.bad_down_messages += 1;
                        eprintln!("sync: control from the edge: {e}");
                    }
                },
                MessageKind::MapUpdate => {
                    if envelope.stamp_us > 0 {
                        let d = unix_micros().saturating_sub(envelope.stamp_us);
                        self.stats.down_delays_ms.push(d as f64 / 1e3);
                    }
                    self.stats.map_updates += 1;
                    self.map_updates.push(envelope.payload);
                }
                MessageKind::MapOps => self.stats.pulls_answered += 1,
                other => {
                    self.stats.bad_down_messages += 1;
                    eprintln!("sync: unexpected {other} from the edge");
                }
            }
        }
        self.resend_if_stalled()
    }

    fn acked(&mut self, through: u64, delays_us: &[(u64, u64)]) {
        for &(_, d) in delays_us {
            self.stats.up_delays_ms.push(d as f64 / 1e3);
        }
        if through > self.stats.acked_through {
            self.stats.acked_through = through;
            self.last_progress = Instant::now();
        }
        while self.unacked.front().is_some_and(|e| e.sequence <= through) {
            if let Some(e) = self.unacked.pop_front() {
                self.unacked_bytes -= e.encoded_len();
            }
        }
    }

    fn resend_if_stalled(&mut self) -> Result<(), PipelineError> {
        if self.unacked.is_empty() {
            return Ok(());
        }
        let idle_since = {
            let s = self.sending.lock().unwrap_or_else(|p| p.into_inner());
            (s.busy == 0).then_some(s.last_idle)
        };
        let Some(idle_since) = idle_since else {
            return Ok(());
        };
        let quiet = idle_since.max(self.last_progress);
        if quiet.elapsed() < self.options.resend_after {
            return Ok(());
        }
        let again: Vec<Envelope> = self.unacked.iter().cloned().collect();
        eprintln!(
            "sync: no acknowledgement for {:.1} s: sending {} messages again from #{}",
            quiet.elapsed().as_secs_f64(),
            again.len(),
            again[0].sequence
        );
        self.last_progress = Instant::now();
        for e in again {
            self.stats.resent += 1;
            self.hand_over(e)?;
        }
        Ok(())
    }

    /// Messages not yet acknowledged.
    pub fn unacknowledged(&self) -> usize {
        self.unacked.len()
    }

    /// Stops the sender and closes the session.
    pub fn close(self) -> Result<(), PipelineError> {
        let link = Arc::clone(&self.link);
        drop(self);
        match Arc::try_unwrap(link) {
            Ok(link) => link.close().map_err(|e| PipelineError::Link(e.to_string())),
            Err(_) => Ok(()),
        }
    }

    /// Waits (bounded) until the edge has acknowledged the hello, sending it again every
    /// 250 ms: zenoh needs a moment after connecting to learn the edge's subscription, and a
    /// publication before that reaches no one.
    pub fn handshake(&mut self, timeout: Duration) -> Result<bool, PipelineError> {
        let deadline = Instant::now() + timeout;
        let mut last = Instant::now();
        while Instant::now() < deadline {
            self.poll()?;
            if self.stats.acked_through >= 1 {
                return Ok(true);
            }
            if last.elapsed() >= Duration::from_millis(250)
                && let Some(hello) = self.unacked.front().cloned()
            {
                last = Instant::now();
                self.hand_over(hello)?;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        Ok(false)
    }

    /// After [`handshake`](Self::handshake) of a link that replaces a dead one of the same
    /// agent (a restarted sync process): the edge acknowledged the hello with everything it
    /// applied of the dead link's stream, so numbering goes on after that instead of from 1
    /// (the edge drops numbers it has applied as duplicates). Returns the first number used.
    pub fn continue_after_edge(&mut self) -> u64 {
        if self.unacked.is_empty() {
            self.next_sequence = self.next_sequence.max(self.stats.acked_through + 1);
        }
        self.next_sequence
    }

    fn stop_sender(&mut self) {
        drop(self.to_sender.take());
        if let Some(s) = self.sender.take() {
            let _ = s.join();
        }
    }
}

impl SyncLink for NetworkLink {
    fn frame(&mut self, timestamp: f64) {
        self.frame_clock.push((timestamp, unix_micros()));
        if let Err(e) = self.poll() {
            eprintln!("sync: {e}");
        }
    }

    fn send(&mut self, upload: Upload) -> Result<(), PipelineError> {
        let stamp = match upload.kind {
            // Requests and pulls carry no map change.
            UploadKind::Control => 0,
            _ => self.wall_time_of(upload.changed_at),
        };
        self.enqueue(message_kind(upload.kind), upload.payload, stamp)
    }

    fn map_updates(&mut self) -> Result<Vec<Vec<u8>>, PipelineError> {
        self.poll()?;
        Ok(std::mem::take(&mut self.map_updates))
    }

    fn flush(&mut self) -> Result<(), PipelineError> {
        self.enqueue(MessageKind::Control, Control::Bye.encode(), 0)?;
        let deadline = Instant::now() + self.options.flush_timeout;
        while !self.unacked.is_empty() {
            if Instant::now() > deadline {
                return Err(PipelineError::Link(format!(
                    "{} messages still unacknowledged after {:.0} s (first #{})",
                    self.unacked.len(),
                    self.options.flush_timeout.as_secs_f64(),
                    self.unacked.front().map_or(0, |e| e.sequence)
                )));
            }
            std::thread::sleep(Duration::from_millis(5));
            self.poll()?;
        }
        Ok(())
    }
}

impl Drop for NetworkLink {
    fn drop(&mut self) {
        self.stop_sender();
    }
}
