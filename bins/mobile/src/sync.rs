//! `mobile run SPEC --edge ENDPOINT|spawn --sync POLICY --link PRESET`: the in-process
//! pipeline with its sync step talking to an edge over zenoh through the link emulator.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use clap::Args;
use features::GrayView;
use map_sync::network::{NetworkLink, NetworkOptions};
use map_sync::{SyncLink, SyncedSlam};
use net::{Accounting, Direction, LinkEmulator, LinkProfile, MobileLink, SessionOptions};
use serde_json::json;

#[derive(Args, Clone, Debug)]
pub struct SyncArgs {
    /// The edge: an endpoint (tcp/HOST:PORT) or `spawn` (start one on loopback as a child).
    #[arg(long)]
    pub edge: Option<String>,
    /// Sync policy: event (the system's), periodic (Edge-SLAM), mapit (SwarmMap), none.
    #[arg(long, default_value = "event")]
    pub sync: String,
    /// Link between mobile and edge: wifi, mesh, degraded, unlimited, or
    /// rate=MB/s,delay=ms,loss=p,stall=PERIOD_S/LENGTH_MS,buffer=KB.
    #[arg(long, default_value = "wifi")]
    pub link: String,
    /// This agent's id (its key expressions: slam/agent/<id>/...).
    #[arg(long, default_value_t = 1)]
    pub agent: u32,
    /// zenoh login (user:password) when the edge lists its agents.
    #[arg(long)]
    pub login: Option<String>,
    /// Loop closing across the tiers: detection here, verification and correction on the
    /// edge, the correction applied to the map tracking uses (`event` only; off gives the
    /// baseline on the same build).
    #[arg(long, default_value = "on", value_parser = ["on", "off"])]
    pub loop_closing: String,
    /// Screen loop candidates on the device (BoW matches and Sim(3) RANSAC on its own map)
    /// before raising Event 1; `off` raises every consistent candidate (and uploads for it).
    #[arg(long, default_value = "on", value_parser = ["on", "off"])]
    pub loop_screening: String,
    /// `event` uploads: `trimmed` (map point trimming, §III-C; with loop closing the
    /// verification windows of each raised hint go untrimmed) or `untrimmed` (every point).
    #[arg(long, default_value = "trimmed", value_parser = ["trimmed", "untrimmed"])]
    pub upload: String,
    /// With trimmed `event` uploads, what a raised loop hint adds untrimmed: `map` (every
    /// point trimming left out, and the rest of the map untrimmed), `windows` (the keyframes
    /// the edge's verification reads) or `trimmed` (nothing).
    #[arg(long, default_value = "map", value_parser = ["map", "windows", "trimmed"])]
    pub loop_upload: String,
    /// Process frames as fast as possible instead of at the sequence's frame rate (the link
    /// and the edge then see a compressed timeline).
    #[arg(long)]
    pub no_pace: bool,
}

/// The edge of `--edge spawn`: the `edge` binary as a child process when it is built next to
/// `mobile`, else the same server on a thread of this process (so that `cargo run --bin mobile`
/// alone gives the whole system).
pub(crate) enum LocalEdge {
    Child(SpawnedEdge),
    Thread(ThreadEdge),
}

impl LocalEdge {
    pub(crate) fn start() -> Result<Self> {
        let exe = std::env::current_exe().context("locating the mobile binary")?;
        let edge = exe.with_file_name("edge");
        let port = std::net::TcpListener::bind("127.0.0.1:0")
            .and_then(|l| l.local_addr())
            .context("finding a free port")?
            .port();
        let endpoint = format!("tcp/127.0.0.1:{port}");
        let state_dir =
            std::env::temp_dir().join(format!("edgeslam2-edge-{}-{port}", std::process::id()));
        if edge.exists() {
            SpawnedEdge::start(&edge, endpoint, state_dir).map(Self::Child)
        } else {
            eprintln!(
                "edge: no edge binary next to mobile ({}; cargo build --release --bin edge): serving on a thread of this process",
                edge.display()
            );
            ThreadEdge::start(endpoint, state_dir).map(Self::Thread)
        }
    }

    pub(crate) fn endpoint(&self) -> &str {
        match self {
            Self::Child(c) => &c.endpoint,
            Self::Thread(t) => &t.endpoint,
        }
    }

    /// Stops the edge; its statistics.
    pub(crate) fn stop(self) -> Option<serde_json::Value> {
        match self {
            Self::Child(c) => c.stop(),
            Self::Thread(t) => t.stop(),
        }
    }
}

/// [`edge_server::EdgeServer`] on its own thread, stopped through a flag.
pub(crate) struct ThreadEdge {
    endpoint: String,
    state_dir: PathBuf,
    stop: Arc<std::sync::atomic::AtomicBool>,
    thread: std::thread::JoinHandle<Result<serde_json::Value>>,
}

impl ThreadEdge {
    fn start(endpoint: String, state_dir: PathBuf) -> Result<Self> {
        let config = edge_server::EdgeConfig {
            listen: endpoint.clone(),
            state_dir: Some(state_dir.clone()),
            ..edge_server::EdgeConfig::default()
        };
        let stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
        let (started_tx, started_rx) = std::sync::mpsc::channel();
        let flag = Arc::clone(&stop);
        let thread = std::thread::Builder::new()
            .name("edge".into())
            .spawn(move || -> Result<serde_json::Value> {
                let mut server = match edge_server::EdgeServer::start(config) {
                    Ok(server) => {
                        let _ = started_tx.send(Ok(()));
                        server
                    }
                    Err(e) => {
                        let why = e.to_string();
                        let _ = started_tx.send(Err(why.clone()));
                        bail!(why);
                    }
                };
                server.run(&flag)?;
                server.write_state()?;
                let stats = server.stats_json();
                server.close()?;
                Ok(stats)
            })
            .context("starting the edge thread")?;
        match started_rx.recv() {
            Ok(Ok(())) => {}
            Ok(Err(why)) => bail!("starting the edge on {endpoint}: {why}"),
            Err(_) => bail!("the edge thread ended before it listened on {endpoint}"),
        }
        eprintln!("edge: serving on {endpoint} (thread)");
        Ok(Self {
            endpoint,
            state_dir,
            stop,
            thread,
        })
    }

    fn stop(self) -> Option<serde_json::Value> {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        let stats = match self.thread.join() {
            Ok(Ok(stats)) => Some(stats),
            Ok(Err(e)) => {
                eprintln!("edge: {e:#}");
                None
            }
            Err(_) => {
                eprintln!("edge: the edge thread panicked");
                None
            }
        };
        let _ = std::fs::remove_dir_all(&self.state_dir);
        stats
    }
}

/// An edge binary started as a child; stopped (SIGTERM) on drop.
pub(crate) struct SpawnedEdge {
    child: Child,
    endpoint: String,
    state_dir: PathBuf,
}

impl SpawnedEdge {
    fn start(edge: &Path, endpoint: String, state_dir: PathBuf) -> Result<Self> {
        let child = Command::new(edge)
            .args(["--listen", &endpoint, "--stats-every", "0", "--state-dir"])
            .arg(&state_dir)
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .with_context(|| format!("starting {}", edge.display()))?;
        eprintln!("edge: spawned (pid {}) on {endpoint}", child.id());
        Ok(Self {
            child,
            endpoint,
            state_dir,
        })
    }

    /// SIGTERM, then the edge's own statistics (what it printed on the way out).
    fn stop(mut self) -> Option<serde_json::Value> {
        // SAFETY: kill(2) on our own child's pid.
        unsafe {
            libc::kill(self.child.id() as libc::pid_t, libc::SIGTERM);
        }
        let mut out = String::new();
        if let Some(mut stdout) = self.child.stdout.take() {
            use std::io::Read;
            let _ = stdout.read_to_string(&mut out);
        }
        let _ = self.child.wait();
        let _ = std::fs::remove_dir_all(&self.state_dir);
        let start = out.find('{')?;
        serde_json::from_str(&out[start..]).ok()
    }
}

impl Drop for SpawnedEdge {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

fn percentiles(ms: &[f64]) -> serde_json::Value {
    let s = eval::LatencyStats::from_samples(ms);
    let f = |v: f64| {
        if v.is_finite() {
            json!(v)
        } else {
            serde_json::Value::Null
        }
    };
    json!({"p50": f(s.p50), "p95": f(s.p95), "max": f(s.max), "count": s.count})
}

/// Runs `sequence` with the sync step; writes the outputs and the report's `sync` section.
pub fn run(
    sync: &SyncArgs,
    sequence: &dataset::Sequence,
    settings: slam::SlamSettings,
    out: &Path,
    quiet: bool,
    mut recorder: Option<crate::record::RunRecorder>,
) -> Result<serde_json::Value> {
    let profile = LinkProfile::parse(&sync.link)?;
    let mut policy = map_sync::policy_by_name(&sync.sync, sync.agent).with_context(|| {
        format!(
            "unknown sync policy `{}` ({})",
            sync.sync,
            map_sync::POLICY_NAMES.join(", ")
        )
    })?;
    // Trimmed uploads alone starved the edge's loop verification (see
    // `EventConfig::loop_upload`): with trimming, Event 1 adds what `--loop-upload` names,
    // untrimmed. `--upload untrimmed` sends every point of every upload.
    let trimmed = sync.upload == "trimmed";
    if sync.sync == "event" {
        let loop_upload = match sync.loop_upload.as_str() {
            "trimmed" => map_sync::event::LoopUpload::Trimmed,
            "windows" => map_sync::event::LoopUpload::verification_windows(),
            _ => map_sync::event::LoopUpload::Map,
        };
        let defaults = map_sync::event::EventConfig::default();
        policy = Box::new(map_sync::EventPolicy::new(
            sync.agent,
            map_sync::event::EventConfig {
                trim: if trimmed { defaults.trim } else { None },
                loop_upload,
                ..defaults
            },
        ));
    }
    let edge_arg = sync.edge.as_deref().unwrap_or("spawn");
    let spawned = if edge_arg == "spawn" {
        Some(LocalEdge::start()?)
    } else {
        None
    };
    let endpoint = spawned
        .as_ref()
        .map_or_else(|| edge_arg.to_string(), |s| s.endpoint().to_string());
    let upstream = net::endpoint_socket_addr(&endpoint)?;
    let emulator = LinkEmulator::start("127.0.0.1:0".parse()?, upstream, profile.clone())
        .context("starting the link emulator")?;
    let via = net::endpoint_with_addr(&endpoint, emulator.local_addr());
    let mut options = SessionOptions::new();
    if let Some(login) = &sync.login {
        let (user, password) = login.split_once(':').context("--login is user:password")?;
        options.login = Some((user.to_string(), password.to_string()));
    }
    let accounting = Arc::new(Accounting::new());
    let mobile = MobileLink::open(sync.agent, &via, &options, Arc::clone(&accounting))?;
    let mut link = NetworkLink::new(mobile, &sync.sync, NetworkOptions::default())?;
    if !link.handshake(Duration::from_secs(30))? {
        bail!("the edge at {endpoint} did not answer within 30 s");
    }
    eprintln!(
        "sync: policy {}, link {} via the emulator at {}, edge {endpoint}",
        sync.sync,
        profile.name,
        emulator.local_addr()
    );
    let bytes_before = (
        accounting.total_bytes(Direction::Up),
        accounting.total_bytes(Direction::Down),
    );
    let mapping = settings.mapping.clone();
    let n_features = settings.tracker.orb.n_features;
    let mut slam = SyncedSlam::new(settings.tracker, mapping, policy, link)?;
    if sync.loop_closing == "on" {
        let vocabulary =
            features::bow::default_vocabulary().context("the loop detector's vocabulary")?;
        let mut loops = map_sync::pipeline::LoopClosing::new(loop_detect::LoopDetector::new(
            vocabulary,
            loop_detect::LoopDetectorSettings {
                max_features: Some(n_features),
                ..loop_detect::LoopDetectorSettings::default()
            },
        ));
        if sync.loop_screening == "off" {
            loops = loops.without_screening();
        }
        slam = slam.with_loop_closing(loops);
    }
    let bar = if quiet {
        indicatif::ProgressBar::hidden()
    } else {
        indicatif::ProgressBar::new(sequence.len() as u64)
    };
    let started = Instant::now();
    let first_stamp = sequence.timestamps.first().copied().unwrap_or(0.0);
    let mut errors = Vec::new();
    let mut tally = SyncTally::of(&slam, &accounting);
    for index in 0..sequence.len() {
        if !sync.no_pace {
            let due = sequence.timestamps[index] - first_stamp;
            let wait = due - started.elapsed().as_secs_f64();
            if wait > 0.0 {
                std::thread::sleep(Duration::from_secs_f64(wait));
            }
        }
        let frame = match sequence.frame(index) {
            Ok(f) => f,
            Err(error) => {
                errors.push(slam::run::FrameError { index, error });
                continue;
            }
        };
        let view = GrayView::from_image(&frame.image).map_err(tracker::TrackerError::from)?;
        let result = slam.track(frame.index, frame.timestamp, view)?;
        if let Some(recorder) = recorder.as_mut() {
            recorder.frame(sequence, &frame, &result);
            let now = SyncTally::of(&slam, &accounting);
            recorder.sync(recording::SyncSample {
                index: frame.index,
                timestamp_s: frame.timestamp,
                agent: sync.agent,
                bytes_up: now.bytes_up - bytes_before.0,
                bytes_down: now.bytes_down - bytes_before.1,
                sync_events: now.sync_events_since(&tally),
                loop_events: now.loop_events_since(&tally),
            });
            tally = now;
        }
        bar.inc(1);
        bar.set_message(format!(
            "{} {:.1} ms",
            result.state.as_str(),
            result.timings.total_ms
        ));
    }
    bar.finish_and_clear();
    let device_loops = slam.loop_closing().map(|l| DeviceLoops {
        events: l.events,
        candidates: l.candidates,
        detect_ms: l.detect_ms.clone(),
        screened_out: l.screened_out,
        screen_ms: l.screen_ms.clone(),
        swaps: l.applied.iter().map(|(f, _)| *f).collect(),
        refused: l.refused.clone(),
    });
    let sync_ms = slam.sync_ms.clone();
    let flush_start = Instant::now();
    let (run, mut link, events) = slam.finish_counting()?;
    if let (Some(recorder), Some(last)) = (recorder.as_mut(), run.frames.last()) {
        // The final uploads happen after the last frame: one more sample with them.
        recorder.sync(recording::SyncSample {
            index: last.result.frame_index,
            timestamp_s: last.result.timestamp,
            agent: sync.agent,
            bytes_up: accounting.total_bytes(Direction::Up) - bytes_before.0,
            bytes_down: accounting.total_bytes(Direction::Down) - bytes_before.1,
            sync_events: vec!["final".to_string(); events.final_uploads as usize],
            loop_events: Vec::new(),
        });
    }
    let flush_s = flush_start.elapsed().as_secs_f64();
    let _ = link.map_updates();
    let wall_s = started.elapsed().as_secs_f64();
    let stats = link.stats.clone();
    let link_up = emulator.up_bytes();
    let link_down = emulator.down_bytes();
    link.close()?;
    emulator.stop();
    let edge_stats = spawned.and_then(LocalEdge::stop);

    let mut evaluation = slam::run::evaluate(&run, sequence, &errors, "sequential");
    let loops = loops_section(sync, device_loops, edge_stats.as_ref(), &run);
    evaluation.report.extra.insert("loops".into(), loops);
    let duration_s = match (sequence.timestamps.first(), sequence.timestamps.last()) {
        (Some(a), Some(b)) if b > a => b - a,
        _ => wall_s,
    };
    let up = accounting.total_bytes(Direction::Up) - bytes_before.0;
    let down = accounting.total_bytes(Direction::Down) - bytes_before.1;
    let by_kind: serde_json::Map<String, serde_json::Value> = accounting
        .per_kind()
        .iter()
        .map(|(k, t)| {
            (
                k.clone(),
                json!({"bytes_up": t.up_bytes, "bytes_down": t.down_bytes,
                       "messages_up": t.up_messages, "messages_down": t.down_messages}),
            )
        })
        .collect();
    let mut all_delays = stats.up_delays_ms.clone();
    all_delays.extend(&stats.down_delays_ms);
    let section = json!({
        "policy": sync.sync,
        "trimmed": trimmed && sync.sync == "event",
        "link": profile.name,
        "bytes_up": up,
        "bytes_down": down,
        "mb_per_s_up": up as f64 / eval::BYTES_PER_MB / duration_s,
        "mb_per_s_down": down as f64 / eval::BYTES_PER_MB / duration_s,
        "seconds": duration_s,
        "by_kind": by_kind,
        "events": {"loop": events.loop_candidates, "stable": events.stable,
                   "new_map": events.new_map, "final": events.final_uploads,
                   "periodic": events.periodic},
        "map_update_delay_ms": percentiles(&all_delays),
        "map_update_delay_up_ms": percentiles(&stats.up_delays_ms),
        "map_update_delay_down_ms": percentiles(&stats.down_delays_ms),
        "messages_sent": stats.sent,
        "messages_resent": stats.resent,
        "dropped_from_queue": stats.dropped_from_queue,
        "peak_queue_bytes": stats.peak_queue_bytes,
        "map_updates_received": stats.map_updates,
        "link_tcp_bytes_up": link_up,
        "link_tcp_bytes_down": link_down,
        "sync_step_ms": percentiles(&sync_ms),
        "flush_s": flush_s,
        "wall_s": wall_s,
        "edge": edge_stats.unwrap_or(serde_json::Value::Null),
    });
    evaluation.report.bandwidth = eval::BandwidthSummary {
        up_mb_s: up as f64 / eval::BYTES_PER_MB / duration_s,
        down_mb_s: down as f64 / eval::BYTES_PER_MB / duration_s,
        total_mb_s: (up + down) as f64 / eval::BYTES_PER_MB / duration_s,
    };
    evaluation
        .report
        .extra
        .insert("sync".into(), section.clone());
    slam::run::write_outputs(out, &run, &evaluation)
        .with_context(|| format!("writing outputs to {}", out.display()))?;
    let recorded = match recorder {
        Some(recorder) => recorder.finish(&run, &errors)?,
        None => None,
    };
    // write_outputs wrote report.json before the sync section could be in it on every path;
    // write it again with the section (same report otherwise).
    evaluation
        .report
        .write_json(out.join("report.json"))
        .context("writing report.json")?;
    let timeline = accounting.timeline();
    let until = wall_s;
    let up_series = net::rate_series(&timeline, Direction::Up, 1.0, until);
    let down_series = net::rate_series(&timeline, Direction::Down, 1.0, until);
    if let Err(e) = eval::plot::series_over_time(
        out.join("bandwidth.png"),
        &format!("{} — {} over {}", sequence.name, sync.sync, profile.name),
        "MB/s (1 s bins, wall clock)",
        &[("up", &up_series), ("down", &down_series)],
    ) {
        eprintln!("bandwidth plot not written: {e}");
    }
    println!("{}", crate::summary(&evaluation));
    println!("{}", summary(&section));
    if let Some(r) = recorded {
        println!("{}", crate::record::summary_line(&r));
    }
    println!("outputs in {}", out.display());
    Ok(section)
}

/// The counters a recording's sync samples are the differences of.
struct SyncTally {
    bytes_up: u64,
    bytes_down: u64,
    events: map_sync::EventCounts,
    loop_events: usize,
    loop_candidates: usize,
    screened_out: usize,
    corrections: usize,
    refused: usize,
}

impl SyncTally {
    fn of<L: SyncLink>(slam: &SyncedSlam<L>, accounting: &Accounting) -> Self {
        let loops = slam.loop_closing();
        Self {
            bytes_up: accounting.total_bytes(Direction::Up),
            bytes_down: accounting.total_bytes(Direction::Down),
            events: slam.policy().events(),
            loop_events: loops.map_or(0, |l| l.events),
            loop_candidates: loops.map_or(0, |l| l.candidates),
            screened_out: loops.map_or(0, |l| l.screened_out),
            corrections: loops.map_or(0, |l| l.applied.len()),
            refused: loops.map_or(0, |l| l.refused.len()),
        }
    }

    fn sync_events_since(&self, before: &Self) -> Vec<String> {
        let (now, then) = (&self.events, &before.events);
        [
            ("loop", now.loop_candidates, then.loop_candidates),
            ("stable", now.stable, then.stable),
            ("new_map", now.new_map, then.new_map),
            ("periodic", now.periodic, then.periodic),
        ]
        .into_iter()
        .flat_map(|(name, n, m)| {
            std::iter::repeat_n(name.to_string(), n.saturating_sub(m) as usize)
        })
        .collect()
    }

    fn loop_events_since(&self, before: &Self) -> Vec<String> {
        let mut out = Vec::new();
        for _ in before.loop_events..self.loop_events {
            out.push(format!(
                "candidate ({} candidates so far)",
                self.loop_candidates
            ));
        }
        for _ in before.screened_out..self.screened_out {
            out.push("candidate screened out on the device".to_string());
        }
        for _ in before.corrections..self.corrections {
            out.push("correction applied".to_string());
        }
        for _ in before.refused..self.refused {
            out.push("correction refused".to_string());
        }
        out
    }
}

/// What the device's half of loop closing did in a run.
struct DeviceLoops {
    events: usize,
    candidates: usize,
    detect_ms: Vec<f64>,
    /// Consistent candidates turned down on the device (BoW + Sim(3) RANSAC), no upload.
    screened_out: usize,
    screen_ms: Vec<f64>,
    /// Frame before which each correction was applied.
    swaps: Vec<usize>,
    refused: Vec<String>,
}

/// `report.json`'s `loops`: the device's detection and swaps, the edge's verification and
/// correction, and tracking latency around each swap (against the same frames of a
/// `--loop-closing off` run: `scripts/loop_swap.py`).
fn loops_section(
    sync: &SyncArgs,
    device: Option<DeviceLoops>,
    edge_stats: Option<&serde_json::Value>,
    run: &slam::SlamRun,
) -> serde_json::Value {
    let Some(DeviceLoops {
        events,
        candidates,
        detect_ms,
        screened_out,
        screen_ms,
        swaps,
        refused,
    }) = device
    else {
        return json!({"enabled": false, "loop_closing": sync.loop_closing});
    };
    let edge = edge_stats
        .and_then(|e| e["agents"].get(sync.agent.to_string()))
        .map(|a| a["loops"].clone())
        .unwrap_or(serde_json::Value::Null);
    let latency: Vec<(usize, f64)> = run
        .frames
        .iter()
        .map(|f| (f.result.frame_index, f.result.timings.total_ms))
        .collect();
    let around: Vec<serde_json::Value> = swaps
        .iter()
        .map(|&frame| {
            let window: Vec<f64> = latency
                .iter()
                .filter(|(i, _)| i.abs_diff(frame) <= 15)
                .map(|(_, ms)| *ms)
                .collect();
            json!({"frame": frame, "latency_ms": percentiles(&window),
                   "p99_ms": eval::LatencyStats::from_samples(&window).p99})
        })
        .collect();
    json!({
        "enabled": true,
        "candidates": candidates,
        "events": events,
        "verified": edge["verified"],
        "rejected": edge["rejected"],
        "corrected": swaps.len(),
        "corrected_on_edge": edge["corrected"],
        "merges": 0,
        "refused_on_device": refused,
        "screened_out_on_device": screened_out,
        "detect_ms": percentiles(&detect_ms),
        "screen_ms": percentiles(&screen_ms),
        "verify_ms": edge["verify_ms"],
        "correct_ms": edge["correct_ms"],
        "swaps": around,
        "edge_rejections": edge["last_rejections"],
    })
}

pub fn summary(s: &serde_json::Value) -> String {
    let f = |v: &serde_json::Value| v.as_f64().map_or("n/a".into(), |x| format!("{x:.4}"));
    let d = &s["map_update_delay_ms"];
    format!(
        "sync                {} over {}: up {} MB/s ({} B), down {} MB/s ({} B); events loop {} / stable {} / new map {}\n\
         map update delay    p50 {} / p95 {} / max {} ms ({} messages resent, {} dropped)",
        s["policy"].as_str().unwrap_or("?"),
        s["link"].as_str().unwrap_or("?"),
        f(&s["mb_per_s_up"]),
        s["bytes_up"],
        f(&s["mb_per_s_down"]),
        s["bytes_down"],
        s["events"]["loop"],
        s["events"]["stable"],
        s["events"]["new_map"],
        f(&d["p50"]),
        f(&d["p95"]),
        f(&d["max"]),
        s["messages_resent"],
        s["dropped_from_queue"],
    )
}
