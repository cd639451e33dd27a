//! The `sync` role as a process (issue 21 item 4; issue 24's sync row): `--processes` with an
//! edge (a server on a thread of this test) and `event` sync, loop closing off.
//!
//! * the uploads reach the edge, bytes are counted per kind in `report.json`'s `sync`
//!   section, and the edge ends with the device's final map (same keyframe and point ids and
//!   observations: `edge_server::compare::compare_maps`), every map it held if tracking lost one;
//! * the same with the sync role SIGKILLed at frame 240 (after the first stable-submap upload): it is restarted, poses never gap
//!   because of it (it is off the tracking path), and the edge still ends with the device's map.
//!
//! A plain `main` (harness = false): the children need this binary to be a role runner.

use std::net::TcpListener;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use edge_server::{EdgeConfig, EdgeServer};
use runtime::{ChildCommand, Instance, Role, RunOptions, RunSummary, SyncOptions, supervise};

/// 300 frames (10 s at 30 Hz) of a sequence that never loses tracking, so that uploads happen
/// before and after a kill at frame 100.
const SPEC: &str = "synthetic:warehouse-drive?frames=300";
/// After the first stable-submap upload (frame 130–200 on this sequence, with the run's timing).
const KILL_FRAME: usize = 240;
const FRAME_PERIOD_MS: f64 = 1000.0 / 30.0;
/// Issue 24: a crash of a role other than the tracker gaps poses by at most 2 frame periods.
const MAX_GAP_FRAMES: f64 = 2.0;
const AGENT: u32 = 3;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if args.get(1).map(String::as_str) == Some("role") {
        if let Err(e) = runtime::child_main(&args[2..]) {
            eprintln!("role failed: {e}");
            std::process::exit(1);
        }
        return;
    }
    let tests: [(&str, fn()); 2] = [
        ("sync_role_uploads_the_map", sync_role_uploads_the_map),
        ("sync_role_killed_mid_run", sync_role_killed_mid_run),
    ];
    system_tests::run_named_tests(&args, &tests);
}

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
    fn start(endpoint: &str) -> Self {
        let mut server = EdgeServer::start(EdgeConfig {
            listen: endpoint.to_string(),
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

fn options(name: &str, endpoint: &str) -> RunOptions {
    let out = std::env::temp_dir().join(format!("sync_proc_{name}_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let mut o = RunOptions::new(SPEC, out);
    o.instance = Instance::new(format!("sync{name}{}", std::process::id())).unwrap();
    o.mavlink = None;
    o.quiet = true;
    o.sync = Some(SyncOptions {
        agent: AGENT,
        // Every point goes up, so the edge's map can equal the device's (trimming leaves
        // points out on purpose).
        trimmed: false,
        link: "wifi".into(),
        ..SyncOptions::new(endpoint)
    });
    o
}

/// Runs `o` against a fresh edge; the run's summary, report and the edge at the end.
fn run(
    o: &RunOptions,
    endpoint: &str,
    edge: RunningEdge,
) -> (RunSummary, eval::Report, EdgeServer) {
    let child = ChildCommand::current_exe(Vec::new()).unwrap();
    let summary = supervise(o, &child);
    let server = edge.stop();
    let summary = summary.unwrap();
    let report = eval::Report::read_json(&summary.report).unwrap();
    assert!(
        summary.leftover_files.is_empty(),
        "{:?}",
        summary.leftover_files
    );
    let _ = endpoint;
    (summary, report, server)
}

/// The report's sync section and the edge's map match the device's final map.
fn check_edge_holds_the_devices_map(o: &RunOptions, report: &eval::Report, server: &EdgeServer) {
    let section = &report.extra["sync"];
    println!(
        "  sync: {} B up ({} MB/s), {} B down, by kind {}, events {}, processes {}",
        section["bytes_up"],
        section["mb_per_s_up"],
        section["bytes_down"],
        section["by_kind"],
        section["events"],
        section["processes"]
    );
    assert_eq!(section["policy"], "event");
    assert_eq!(section["deployment"], "processes");
    assert_eq!(section["unacknowledged_at_end"], 0);
    assert!(
        section["flush_error"].is_null(),
        "{}",
        section["flush_error"]
    );
    let submap_up = section["by_kind"]["submap"]["bytes_up"]
        .as_u64()
        .unwrap_or(0);
    let control_up = section["by_kind"]["control"]["bytes_up"]
        .as_u64()
        .unwrap_or(0);
    assert!(
        submap_up > 0,
        "no submap bytes counted: {}",
        section["by_kind"]
    );
    assert!(
        control_up > 0,
        "no control bytes counted: {}",
        section["by_kind"]
    );
    assert_eq!(
        section["bytes_up"].as_u64(),
        Some(
            section["by_kind"]
                .as_object()
                .unwrap()
                .values()
                .map(|k| k["bytes_up"].as_u64().unwrap())
                .sum()
        )
    );
    assert!(report.bandwidth.up_mb_s > 0.0);
    let session = &server.sessions()[&AGENT];
    assert_eq!(session.policy(), Some("event"));
    assert_eq!(session.stats.rejected, 0);
    assert_eq!(session.stats.payload_errors, 0);
    assert_eq!(
        session.stats.gaps, 0,
        "the edge saw the stream out of order"
    );
    // Every map the device held (tracking can lose the map on a loaded machine: each map
    // given up is uploaded as the policy's Event 3), the active one last.
    let maps = section["events"]["new_map"].as_u64().unwrap() as u32 + 1;
    let replica = session.replica();
    let mut edge_maps = 0;
    for map_id in 0..maps {
        let path = runtime::roles::sync::device_map_path(&o.out, AGENT, map_id);
        let device = map_codec::decode(&std::fs::read(&path).unwrap()).unwrap();
        let active = map_id + 1 == maps;
        if active {
            assert_eq!(device.keyframes.len() as u64, report.keyframes);
            assert_eq!(device.points.len() as u64, report.map_points);
        }
        if device.keyframes.is_empty() && !active {
            continue;
        }
        edge_maps += 1;
        let edge_map = edge_server::to_submap(&replica.maps[&map_id], AGENT, map_id);
        let comparison = edge_server::compare::compare_maps(&device, &edge_map);
        println!(
            "  map {map_id}: device {} keyframes / {} points, edge {} / {}; {:?}",
            device.keyframes.len(),
            device.points.len(),
            edge_map.keyframes.len(),
            edge_map.points.len(),
            comparison
        );
        assert!(comparison.same_ids(), "map {map_id}: {comparison:?}");
        assert_eq!(
            comparison.keyframes,
            (device.keyframes.len(), device.keyframes.len())
        );
        assert_eq!(
            comparison.points,
            (device.points.len(), device.points.len())
        );
        // Poses as sent (f32 positions on the wire): equal to the device's up to that rounding.
        assert!(
            comparison.max_keyframe_centre_difference < 1e-3,
            "{comparison:?}"
        );
        assert!(comparison.max_point_difference < 1e-3, "{comparison:?}");
    }
    assert_eq!(replica.maps.len(), edge_maps, "maps on the edge");
}

fn sync_role_uploads_the_map() {
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let edge = RunningEdge::start(&endpoint);
    let o = options("plain", &endpoint);
    let (summary, report, server) = run(&o, &endpoint, edge);
    println!(
        "  {} frames, tracked {:.1} %, ATE {:?}, restarts {:?}",
        report.frames,
        100.0 * report.tracked_fraction,
        report.ate_rmse_m,
        summary.restarts
    );
    assert_eq!(summary.restarts.get("sync"), Some(&0));
    assert_eq!(report.extra["sync"]["processes"]["incarnations"], 1);
    assert_eq!(report.extra["sync"]["processes"]["steps_missed"], 0);
    check_edge_holds_the_devices_map(&o, &report, &server);
    let _ = std::fs::remove_dir_all(&o.out);
}

fn sync_role_killed_mid_run() {
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let edge = RunningEdge::start(&endpoint);
    let mut o = options("kill", &endpoint);
    o.kills = vec![(Role::Sync, KILL_FRAME)];
    let (summary, report, server) = run(&o, &endpoint, edge);
    let gap = summary.max_recovery_gap_ms.unwrap();
    println!(
        "  sync killed at frame {KILL_FRAME}: restarts {:?}, largest pose gap around the fault \
         {gap:.1} ms (whole run {:.1} ms), tracked {:.1} %, edge duplicates {}",
        summary.restarts,
        summary.max_pose_gap_ms,
        100.0 * report.tracked_fraction,
        server.sessions()[&AGENT].stats.duplicates
    );
    assert_eq!(summary.restarts.get("sync"), Some(&1));
    assert_eq!(report.extra["sync"]["processes"]["incarnations"], 2);
    assert!(
        gap <= MAX_GAP_FRAMES * FRAME_PERIOD_MS,
        "pose gap of {gap:.1} ms around the sync kill"
    );
    // The killed process had uploaded before it died (else the kill shows nothing): the
    // edge had more than its hello when the new one said hello.
    let had = &report.extra["sync"]["processes"]["edge_had_through_at_restart"];
    assert!(had[0].as_u64() > Some(1), "{had}");
    assert!(server.sessions()[&AGENT].stats.duplicates >= 1);
    check_edge_holds_the_devices_map(&o, &report, &server);
    let _ = std::fs::remove_dir_all(&o.out);
}
