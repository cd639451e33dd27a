//! `camera`: the sequence reader. Publishes frames at the sequence's frame rate
//! ([`Pacing::Realtime`]) or each as soon as the tracker has posed the previous one
//! ([`Pacing::Lockstep`]), then an end-of-stream marker, then idles until stopped.

use std::collections::BTreeMap;
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use iceoryx2::prelude::Service;

use super::{Pulse, RoleContext, sleep_until};
use crate::RuntimeError;
use crate::frame_cache::FrameCache;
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

/// A frame the reader has for the publisher.
enum Item {
    /// In the frame cache (read from it when published).
    Cached(Arc<FrameCache>),
    /// Read into memory (no cache), or why it could not be read.
    Read(Result<dataset::Frame, dataset::DatasetError>),
}

/// The camera's first start makes the cache; a restart seeks into it (frames it lacks are
/// read from the sequence). Without one the camera still runs: a restart then reads again.
fn frame_cache(
    ctx: &RoleContext,
    width: u32,
    height: u32,
    slots: usize,
) -> Option<Arc<FrameCache>> {
    let path = ctx.options.frame_cache_path();
    let cache = if ctx.restarted {
        FrameCache::open(&path, width, height)
    } else {
        FrameCache::create(&path, width, height, slots).map_err(|e| e.to_string())
    };
    match cache {
        // Too few slots to read ahead into (frames over ~100 MB each): memory, as before.
        Ok(cache) if cache.slots() < RESTART_URGENT_FRAMES + 2 => None,
        Ok(cache) => Some(Arc::new(cache)),
        Err(why) => {
            eprintln!("camera: no frame cache ({why}): frames are read from the sequence");
            None
        }
    }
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
    // Its node too (creating it took ~3 ms of the restart, measured).
    let transport = Transport::<S>::new(&o.instance, "camera")?;
    let Some(start_frame) = ctx.activate()? else {
        return Ok(());
    };
    let activated = Instant::now();
    let (width, height) = (sequence.camera.width, sequence.camera.height);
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

    let subscribed = Instant::now();
    let start = start_frame.min(sequence.len());
    // A restarted camera has nothing read ahead: it reads just below its publishing
    // priority (SCHED_FIFO does not share a core between equals: a reader at the same
    // priority kept the first frame from going out until the channel was full, 0.4 s).
    let reader_fifo = match crate::isolation::scheduler_of(0) {
        ("SCHED_FIFO", priority) if ctx.restarted => Some(priority - 1),
        _ => None,
    };
    let read_ahead = (READ_AHEAD_BYTES / (width as usize * height as usize).max(1)).max(1);
    let cache = frame_cache(ctx, width, height, read_ahead.min(sequence.len()));
    // A restarted camera reads a few frames ahead, just below its publishing priority: it has
    // no frames in hand, and local mapping (SCHED_FIFO below the camera in delayed mode) would
    // otherwise hold the reading off for whole steps (frames 150 ms late, measured).
    let mut capacity = if ctx.restarted {
        RESTART_URGENT_FRAMES
    } else {
        read_ahead
    };
    if let Some(c) = &cache {
        // The reader stays within the ring: the channel, the frame it writes and the one
        // being published.
        capacity = capacity.min(c.slots() - 2);
    }
    let (tx, rx) = mpsc::sync_channel::<(usize, Item)>(capacity);
    let read = Arc::new(AtomicUsize::new(0));
    let reader = {
        let sequence = Arc::clone(&sequence);
        let read = Arc::clone(&read);
        std::thread::spawn(move || {
            // Otherwise reading is not time-critical with the sequence read ahead: normal
            // priority even if publishing is real-time.
            crate::isolation::apply_to_current_thread(None, reader_fifo);
            let mut cache = cache;
            for i in start..sequence.len() {
                let item = match &cache {
                    // A restart: what the camera before it read.
                    Some(c) if c.holds(i) => Item::Cached(Arc::clone(c)),
                    Some(c) => match sequence.frame(i) {
                        Ok(frame) => match c.put(&frame) {
                            Ok(()) => Item::Cached(Arc::clone(c)),
                            Err(e) => {
                                eprintln!(
                                    "camera: frame cache: {e}; frames are kept in memory, a restart reads them again"
                                );
                                cache = None;
                                Item::Read(Ok(frame))
                            }
                        },
                        Err(e) => Item::Read(Err(e)),
                    },
                    None => Item::Read(sequence.frame(i)),
                };
                read.fetch_add(1, Ordering::Relaxed);
                if tx.send((i, item)).is_err() {
                    break;
                }
            }
        })
    };
    // The read-ahead waits in the channel (frames in the cache, or in memory without one).
    let wanted = if ctx.restarted {
        RESTART_READ_AHEAD
    } else {
        read_ahead
    }
    .min(capacity)
    .min(sequence.len() - start);
    while read.load(Ordering::Relaxed) < wanted && !reader.is_finished() {
        if ctx.stopping(&transport) {
            return Ok(());
        }
        pulse.beat(0);
        std::thread::sleep(Duration::from_millis(if ctx.restarted { 1 } else { 20 }));
    }
    let period = 1.0 / sequence.frame_rate_hz.unwrap_or(DEFAULT_FRAME_RATE_HZ);
    let t0 = Instant::now();
    if ctx.restarted {
        eprintln!(
            "camera: restarted at frame {start}, first frame in hand {:.1} ms after activation (subscribed at {:.1} ms)",
            (t0 - activated).as_secs_f64() * 1e3,
            (subscribed - activated).as_secs_f64() * 1e3
        );
    }
    let mut published = 0u64;
    let mut last_index = None;
    while let Ok((index, item)) = rx.recv() {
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
        let frame = match item {
            Item::Cached(cache) => cache
                .get(index)
                .ok_or_else(|| format!("not in the frame cache {}", cache.path().display())),
            Item::Read(frame) => frame.map_err(|e| e.to_string()),
        };
        let frame = match frame {
            Ok(frame) => frame,
            Err(e) => {
                eprintln!("camera: frame {index}: {e}");
                // For the run's report (the tracker records the frame as never arrived).
                note_unreadable(&o.out, index, &e);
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
