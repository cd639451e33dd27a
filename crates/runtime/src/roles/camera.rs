//! `camera`: the sequence reader. Publishes frames at the sequence's frame rate
//! ([`Pacing::Realtime`]) or each as soon as the tracker has posed the previous one
//! ([`Pacing::Lockstep`]), then an end-of-stream marker, then idles until stopped.

use std::collections::{BTreeMap, VecDeque};
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::mpsc;
use std::time::{Duration, Instant};

use iceoryx2::prelude::Service;

use super::{Pulse, RoleContext, sleep_until};
use crate::RuntimeError;
use crate::options::{DEFAULT_FRAME_RATE_HZ, Pacing};
use ipc::messages::{FrameHeader, FrameKind, Role, now_ns};
use ipc::services::Transport;

/// Frames are read ahead up to this many bytes before the first is published, so that
/// decoding or rendering never delays publication: the synthetic renderer needs ~10 ms per
/// VGA frame on an idle core and falls behind 30 Hz on a loaded one (frames went out 270 ms
/// late here). 512 MB holds ~1700 VGA frames; longer sequences stream the rest.
const READ_AHEAD_BYTES: usize = 512 << 20;
/// How long the camera waits for the tracker to subscribe before giving up.
const TRACKER_WAIT: Duration = Duration::from_secs(60);
/// Lockstep: a frame whose pose does not come within this is given up on (tracker dead or
/// restarting), and the next one is sent.
const LOCKSTEP_TIMEOUT: Duration = Duration::from_secs(10);
/// A restarted camera publishes once this many frames are read (issue 24: the run is under
/// way, the tracker waits; filling the whole read-ahead first regenerated the rest of
/// warehouse-drive, a 12.7 s gap). It seeks to its start frame: synthetic frames render on
/// demand by index, image folders load by index.
const RESTART_READ_AHEAD: usize = 1;
/// A restarted camera reads at most this many frames ahead, above local mapping's priority:
/// enough to absorb a slow frame, not so many that reading them holds local mapping off
/// (a second's worth, 0.5 s of rendering, made its answers late and doubled one run's ATE).
const RESTART_URGENT_FRAMES: usize = 4;

/// Where the camera lists the frames it could not read: `index,error` per line, appended
/// (a restarted camera adds to it).
pub fn unreadable_path(out: &Path) -> PathBuf {
    out.join("unreadable_frames.csv")
}

fn note_unreadable(out: &Path, index: usize, why: &str) {
    let path = unreadable_path(out);
    let written = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&path)
        .and_then(|mut f| writeln!(f, "{index},{}", why.replace(['\n', '\r'], " ")));
    if let Err(e) = written {
        eprintln!("camera: {}: {e}", path.display());
    }
}

/// The frames `note_unreadable` listed, by index (the first error of each).
pub fn read_unreadable(out: &Path) -> BTreeMap<usize, String> {
    let mut frames = BTreeMap::new();
    let Ok(text) = std::fs::read_to_string(unreadable_path(out)) else {
        return frames;
    };
    for line in text.lines() {
        if let Some((index, why)) = line.split_once(',')
            && let Ok(index) = index.parse()
        {
            frames.entry(index).or_insert_with(|| why.to_string());
        }
    }
    frames
}

pub fn run<S: Service>(ctx: &RoleContext) -> Result<(), RuntimeError> {
    let o = &ctx.options;
    let sequence = Arc::new(o.open_sequence()?);
    // A spare has opened the sequence (the long part) and waits here to be the camera.
    let Some(start_frame) = ctx.activate()? else {
        return Ok(());
    };
    let (width, height) = (sequence.camera.width, sequence.camera.height);
    let transport = Transport::<S>::new(&o.instance, "camera")?;
    let frames = transport.frame_sender(width as usize * height as usize)?;
    let poses = match o.pacing {
        Pacing::Lockstep => Some(transport.pose_receiver()?),
        Pacing::Realtime => None,
    };
    let mut pulse = Pulse::new(&transport, Role::Camera)?;
    let waiting = Instant::now();
    while transport.frame_subscribers()? == 0 {
        if ctx.stopping(&transport) {
            return Ok(());
        }
        if waiting.elapsed() > TRACKER_WAIT {
            return Err(RuntimeError::Role {
                role: "camera",
                why: format!("no tracker subscribed to frames within {TRACKER_WAIT:?}"),
            });
        }
        pulse.beat(0);
        std::thread::sleep(Duration::from_millis(10));
    }

    let start = start_frame.min(sequence.len());
    // A restarted camera has nothing read ahead: it reads just below its publishing
    // priority (SCHED_FIFO does not share a core between equals: a reader at the same
    // priority kept the first frame from going out until the channel was full, 0.4 s).
    let reader_fifo = match crate::isolation::scheduler_of(0) {
        ("SCHED_FIFO", priority) if ctx.restarted => Some(priority - 1),
        _ => None,
    };
    let read_ahead = (READ_AHEAD_BYTES / (width as usize * height as usize).max(1)).max(1);
    // A restarted camera reads a few frames ahead, just below its publishing priority: it has
    // no frames in hand, and local mapping (SCHED_FIFO below the camera in delayed mode) would
    // otherwise hold the reading off for whole steps (frames 150 ms late, measured).
    let capacity = if ctx.restarted {
        RESTART_URGENT_FRAMES
    } else {
        read_ahead
    };
    let (tx, rx) = mpsc::sync_channel(capacity);
    let reader = {
        let sequence = Arc::clone(&sequence);
        std::thread::spawn(move || {
            // Otherwise reading is not time-critical with the sequence read ahead: normal
            // priority even if publishing is real-time.
            crate::isolation::apply_to_current_thread(None, reader_fifo);
            for i in start..sequence.len() {
                if tx.send((i, sequence.frame(i))).is_err() {
                    break;
                }
            }
        })
    };
    let mut queue = VecDeque::new();
    let wanted = if ctx.restarted {
        RESTART_READ_AHEAD
    } else {
        read_ahead
    }
    .min(sequence.len() - start);
    while queue.len() < wanted {
        if ctx.stopping(&transport) {
            return Ok(());
        }
        pulse.beat(0);
        match rx.recv_timeout(Duration::from_millis(50)) {
            Ok(item) => queue.push_back(item),
            Err(mpsc::RecvTimeoutError::Timeout) => {}
            Err(mpsc::RecvTimeoutError::Disconnected) => break,
        }
    }
    let period = 1.0 / sequence.frame_rate_hz.unwrap_or(DEFAULT_FRAME_RATE_HZ);
    let t0 = Instant::now();
    let mut published = 0u64;
    let mut last_index = None;
    loop {
        // (A restarted camera leaves them in the bounded channel, which paces its reader.)
        while !ctx.restarted
            && let Ok(item) = rx.try_recv()
        {
            queue.push_back(item);
        }
        let Some((index, frame)) = queue.pop_front().or_else(|| rx.recv().ok()) else {
            break;
        };
        match (&poses, last_index) {
            (None, _) => {
                let due = t0 + Duration::from_secs_f64((index - start) as f64 * period);
                if !sleep_until(due, ctx, &transport, &mut pulse, published) {
                    return Ok(());
                }
            }
            (Some(poses), Some(previous)) => {
                let since = Instant::now();
                'wait: loop {
                    if ctx.stopping(&transport) {
                        return Ok(());
                    }
                    pulse.beat(published);
                    poses.wait(Duration::from_millis(20));
                    while let Some(p) = poses.receive()? {
                        if p.frame_index >= previous as u64 {
                            break 'wait;
                        }
                    }
                    if since.elapsed() > LOCKSTEP_TIMEOUT {
                        break;
                    }
                }
            }
            (Some(_), None) => {}
        }
        let frame = match frame {
            Ok(frame) => frame,
            Err(e) => {
                eprintln!("camera: frame {index}: {e}");
                // For the run's report (the tracker records the frame as never arrived).
                note_unreadable(&o.out, index, &e.to_string());
                continue;
            }
        };
        let header = FrameHeader {
            index: index as u64,
            timestamp: frame.timestamp,
            width,
            height,
            published_ns: now_ns(),
            ..FrameHeader::default()
        };
        frames.send(header, frame.image.as_raw())?;
        published += 1;
        last_index = Some(index);
        pulse.beat(published);
    }
    let _ = reader.join();
    let end = FrameHeader {
        index: sequence.len() as u64,
        kind: FrameKind::EndOfStream as u32,
        published_ns: now_ns(),
        ..FrameHeader::default()
    };
    frames.send(end, &[0])?;
    while !ctx.stopping(&transport) {
        pulse.beat(published);
        std::thread::sleep(Duration::from_millis(50));
    }
    Ok(())
}
