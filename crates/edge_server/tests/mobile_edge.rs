//! Mobile + edge + emulated link in one test: the in-process pipeline with the event policy
//! syncs over zenoh through a rate-capped, delayed link that is cut twice mid-run; afterwards
//! the edge's map of the agent equals the device's map (same keyframe and point ids, same
//! poses and positions), every message acknowledged.

use std::net::TcpListener;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use dataset::SpecOptions;
use edge_server::{EdgeConfig, EdgeServer};
use features::GrayView;
use map_sync::event::{EventConfig, EventPolicy};
use map_sync::network::{NetworkLink, NetworkOptions};
use map_sync::{MapReplica, SyncedSlam};
use net::{Accounting, LinkEmulator, LinkProfile, MobileLink, SessionOptions};

const SPEC: &str = "synthetic:warehouse-drive?frames=150";

fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .unwrap()
}

/// A server on its own thread until `stop`.
struct RunningEdge {
    stop: Arc<AtomicBool>,
    thread: std::thread::JoinHandle<EdgeServer>,
}

impl RunningEdge {
    fn start(endpoint: &str, state_dir: Option<std::path::PathBuf>) -> Self {
        let mut server = EdgeServer::start(EdgeConfig {
            listen: endpoint.to_string(),
            state_dir,
            ..EdgeConfig::default()
        })
        .unwrap();
        let stop = Arc::new(AtomicBool::new(false));
        let thread = {
            let stop = Arc::clone(&stop);
            std::thread::spawn(move || {
                server.run(&stop).unwrap();
                server
            })
        };
        Self { stop, thread }
    }

    fn stop(self) -> EdgeServer {
        self.stop.store(true, Ordering::Relaxed);
        self.thread.join().unwrap()
    }
}

/// The in-process pipeline with the event policy (untrimmed, small stable submaps) syncing
/// through `emulator` as agent 9; `between_frames(index)` runs before each frame.
fn run_agent(
    emulator: &LinkEmulator,
    accounting: Arc<Accounting>,
    mut between_frames: impl FnMut(usize),
) -> (slam::SlamRun, NetworkLink, map_sync::EventCounts) {
    let via = format!("tcp/{}", emulator.local_addr());
    let mobile = MobileLink::open(9, &via, &SessionOptions::new(), accounting).unwrap();
    let mut link = NetworkLink::new(
        mobile,
        "event",
        NetworkOptions {
            resend_after: Duration::from_millis(1500),
            ..NetworkOptions::default()
        },
    )
    .unwrap();
    assert!(
        link.handshake(Duration::from_secs(30)).unwrap(),
        "no hello ack"
    );
    let sequence = synth::open_sequence(SPEC, &SpecOptions::default()).unwrap();
    let tracker =
        tracker::TrackerSettings::new(sequence.camera, sequence.frame_rate_hz.unwrap_or(30.0));
    let policy = EventPolicy::new(
        9,
        EventConfig {
            trim: None,
            stable_keyframes: 5,
            ..EventConfig::default()
        },
    );
    let mut slam = SyncedSlam::new(
        tracker,
        local_ba::LocalMappingSettings::default(),
        Box::new(policy),
        link,
    )
    .unwrap();
    for index in 0..sequence.len() {
        between_frames(index);
        let frame = sequence.frame(index).unwrap();
        let view = GrayView::from_image(&frame.image).unwrap();
        slam.track(frame.index, frame.timestamp, view).unwrap();
    }
    let events = slam.policy().events();
    let (run, link) = slam.finish().unwrap();
    (run, link, events)
}

/// The edge's map of agent 9 equals the device's final map.
fn assert_edge_holds_the_devices_map(server: &EdgeServer, run: &slam::SlamRun) {
    let session = &server.sessions()[&9];
    assert_eq!(session.policy(), Some("event"));
    assert_eq!(session.stats.rejected, 0);
    assert_eq!(session.stats.payload_errors, 0);
    assert!(
        run.retired_maps.is_empty(),
        "the sequence should not lose tracking"
    );
    let device = MapReplica::from_map(&run.map, 0).canonical();
    let edge_map = session.replica().maps[&0].canonical();
    assert_eq!(
        edge_map.keyframes.keys().collect::<Vec<_>>(),
        device.keyframes.keys().collect::<Vec<_>>()
    );
    assert_eq!(edge_map, device);
}

#[test]
fn the_edge_ends_with_the_devices_map_despite_cuts() {
    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let edge = RunningEdge::start(&endpoint, None);
    let profile = LinkProfile::parse("rate=2,delay=20,buffer=32").unwrap();
    let emulator = LinkEmulator::start(
        "127.0.0.1:0".parse().unwrap(),
        format!("127.0.0.1:{port}").parse().unwrap(),
        profile,
    )
    .unwrap();
    let accounting = Arc::new(Accounting::new());
    // The link goes down twice: whatever was in flight is lost and must be resent.
    let (run, link, events) = run_agent(&emulator, accounting.clone(), |index| {
        if index == 60 || index == 110 {
            emulator.cut();
        }
    });
    assert_eq!(link.unacknowledged(), 0);
    assert!(events.stable >= 1, "{events:?}");
    let stats = link.stats.clone();
    link.close().unwrap();
    let server = edge.stop();
    assert_edge_holds_the_devices_map(&server, &run);
    let session = &server.sessions()[&9];
    eprintln!(
        "{} keyframes, {} points on the edge; {} messages sent, {} resent, {} duplicates at the \
         edge; {} B up",
        run.map.n_keyframes(),
        run.map.n_points(),
        stats.sent,
        stats.resent,
        session.stats.duplicates,
        accounting.total_bytes(net::Direction::Up)
    );
    emulator.stop();
    server.close().unwrap();
}

/// The edge stops mid-run (its process would be killed; here its server is dropped without
/// writing its maps) and a new one starts on the same endpoint and state directory a while
/// later: it replays its log, the device resends what was not acknowledged, and the edge
/// ends with the device's map. `scripts/outage.py` does the same with a killed `edge`
/// process and a 60 s outage.
#[test]
fn a_restarted_edge_ends_with_the_devices_map() {
    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let state = std::env::temp_dir().join(format!("edgeslam2-restart-test-{port}"));
    let _ = std::fs::remove_dir_all(&state);
    std::fs::create_dir_all(&state).unwrap();
    let emulator = LinkEmulator::start(
        "127.0.0.1:0".parse().unwrap(),
        format!("127.0.0.1:{port}").parse().unwrap(),
        LinkProfile::parse("wifi").unwrap(),
    )
    .unwrap();
    let accounting = Arc::new(Accounting::new());
    let mut edge = Some(RunningEdge::start(&endpoint, Some(state.clone())));
    let (run, link, _) = run_agent(&emulator, accounting, |index| {
        if index == 100 {
            // Down without a clean shutdown: the maps are not written, only the log exists.
            let server = edge.take().expect("edge running").stop();
            drop(server);
        }
        if index == 140 {
            edge = Some(RunningEdge::start(&endpoint, Some(state.clone())));
        }
    });
    assert_eq!(link.unacknowledged(), 0, "messages never acknowledged");
    let stats = link.stats.clone();
    link.close().unwrap();
    let server = edge.take().expect("edge restarted").stop();
    assert_edge_holds_the_devices_map(&server, &run);
    assert!(stats.resent > 0, "nothing was resent after the outage");
    eprintln!(
        "{} messages sent, {} resent, peak queue {} B",
        stats.sent, stats.resent, stats.peak_queue_bytes
    );
    emulator.stop();
    server.close().unwrap();
    let _ = std::fs::remove_dir_all(&state);
}
