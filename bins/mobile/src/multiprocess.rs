//! `mobile run --processes`: the mobile side as core-pinned processes over iceoryx2 (the
//! `runtime` crate). This process becomes the supervisor; it starts itself again as each role
//! (`mobile role <name> …`, hidden).

use anyhow::{Context, Result};
use clap::Args;

use crate::RunArgs;

/// Options of the multi-process run (ignored without `--processes`).
#[derive(Args, Clone, Debug)]
pub struct ProcessArgs {
    /// Run the roles (camera, tracker, local_ba, control, and sync with --edge) as supervised
    /// processes over iceoryx2, the tracker alone on one core.
    #[arg(long)]
    pub processes: bool,
    /// Camera pacing: realtime (the sequence's frame rate) or lockstep (as fast as possible).
    #[arg(long, default_value = "realtime", requires = "processes")]
    pub pacing: runtime::Pacing,
    /// isolated (tracker alone on core 0, SCHED_FIFO) or shared (all roles on all cores).
    #[arg(long, default_value = "isolated", requires = "processes")]
    pub isolation: runtime::isolation::IsolationMode,
    /// double_buffer (latest-only snapshots) or locked (a map lock, the baseline).
    #[arg(long, default_value = "double_buffer", requires = "processes")]
    pub map_access: runtime::MapAccess,
    /// Where control sends MAVLink VISION_POSITION_ESTIMATE (UDP HOST:PORT), or off.
    #[arg(long, default_value = runtime::options::DEFAULT_MAVLINK, requires = "processes")]
    pub mavlink: String,
    /// The camera on the vehicle for MAVLink's NED/FRD output: ROLL,PITCH,YAW[,FORWARD,RIGHT,DOWN]
    /// in degrees relative to a level forward-looking camera (pitch -90: looking down) and
    /// metres from the body origin (FRD).
    #[arg(long, default_value = "0,0,0", requires = "processes")]
    pub camera_mount: String,
    /// iceoryx2 instance name (runs with different names do not see each other).
    #[arg(long, default_value = runtime::Instance::DEFAULT, requires = "processes")]
    pub instance: String,
    /// Local mapping beside tracking: concurrent (tracking never waits), sequential
    /// (tracking waits for each snapshot: reproduces `--mode sequential` over processes) or
    /// delayed (never waits, snapshots take effect a fixed number of frames after their
    /// keyframe (3 frames, an initial map 1): reproducible while local mapping keeps up).
    #[arg(long, default_value = "concurrent", requires = "processes")]
    pub mapping: runtime::MappingSync,
    /// Fault injection: SIGKILL ROLE once frame FRAME is posed (e.g. local_ba@100); several
    /// kills separated by commas (tracker@100,local_ba@150).
    #[arg(long, requires = "processes")]
    pub kill: Option<String>,
}

fn options(args: &RunArgs) -> Result<runtime::RunOptions> {
    let p = &args.processes;
    let spec = args.spec.as_deref().unwrap_or(crate::DEFAULT_SPEC);
    let mut cli = vec![
        "--spec".to_string(),
        spec.to_string(),
        "--out".into(),
        args.out.display().to_string(),
        "--pacing".into(),
        p.pacing.name().into(),
        "--isolation".into(),
        p.isolation.name().into(),
        "--map-access".into(),
        p.map_access.name().into(),
        "--mavlink".into(),
        p.mavlink.clone(),
        "--camera-mount".into(),
        p.camera_mount.clone(),
        "--instance".into(),
        p.instance.clone(),
        "--mapping".into(),
        p.mapping.name().into(),
    ];
    if let Some(path) = &args.calib {
        cli.extend(["--calib".into(), path.display().to_string()]);
    }
    if let Some(path) = &args.gt {
        cli.extend(["--gt".into(), path.display().to_string()]);
    }
    if let Some(fps) = args.fps {
        cli.extend(["--fps".into(), fps.to_string()]);
    }
    if let Some(range) = &args.frames {
        cli.extend(["--frames".into(), format!("{}..{}", range.start, range.end)]);
    }
    if let Some(n) = args.features.and_then(|f| f.count) {
        cli.extend(["--features".into(), n.to_string()]);
    }
    if let Some(budget) = args.cpu_budget {
        cli.extend(["--cpu-budget".into(), budget.to_string()]);
    }
    if let Some(kill) = &p.kill {
        cli.extend(["--kill".into(), kill.clone()]);
    }
    if args.quiet {
        cli.push("--quiet".into());
    }
    let (options, rest) = runtime::RunOptions::parse(&cli)?;
    anyhow::ensure!(rest.is_empty(), "unexpected options {rest:?}");
    Ok(options)
}

/// `mobile run --processes …`: supervise the roles, then print the run's report.
pub fn run(args: &RunArgs) -> Result<()> {
    let mut options = options(args)?;
    // The edge outlives the sync role (a restarted sync reconnects to the same one).
    let spawned = match args.sync.edge.as_deref() {
        Some("spawn") => Some(crate::sync::LocalEdge::start()?),
        _ => None,
    };
    if let Some(edge) = args.sync.edge.as_deref() {
        let endpoint = spawned
            .as_ref()
            .map_or_else(|| edge.to_string(), |s| s.endpoint().to_string());
        options.sync = Some(runtime::SyncOptions {
            endpoint,
            policy: args.sync.sync.clone(),
            link: args.sync.link.clone(),
            agent: args.sync.agent,
            trimmed: args.sync.upload == "trimmed",
            login: args.sync.login.clone(),
        });
    }
    let child = runtime::ChildCommand::current_exe(Vec::new())?;
    let supervised = runtime::supervise(&options, &child).context("multi-process run");
    let edge_stats = spawned.and_then(crate::sync::LocalEdge::stop);
    let summary = supervised?;
    let mut report = eval::Report::read_json(&summary.report)
        .with_context(|| format!("reading {}", summary.report.display()))?;
    if options.sync.is_some() {
        match report.extra.get_mut("sync") {
            Some(section) => {
                section["edge"] = edge_stats.unwrap_or(serde_json::Value::Null);
            }
            None => eprintln!("sync: the sync role left no report section"),
        }
        report
            .write_json(&summary.report)
            .with_context(|| format!("writing {}", summary.report.display()))?;
    }
    let extra = |path: &[&str]| {
        let mut v = serde_json::Value::Object(report.extra.clone());
        for key in path {
            v = v.get(*key).cloned().unwrap_or(serde_json::Value::Null);
        }
        v
    };
    let f = |v: serde_json::Value| v.as_f64().map_or("n/a".into(), |x| format!("{x:.2}"));
    println!("sequence            {}", report.sequence);
    println!(
        "frames              {} (tracked {:.1} %)",
        report.frames,
        100.0 * report.tracked_fraction
    );
    match report.ate_rmse_m {
        Some(ate) => println!("ATE RMSE (Sim3)     {ate:.4} m refined"),
        None => println!("ATE RMSE (Sim3)     n/a"),
    }
    let l = &report.latency_ms;
    println!(
        "tracking latency    p50 {:.2} / p95 {:.2} / p99 {:.2} / max {:.2} ms (in the tracker)",
        l.p50, l.p95, l.p99, l.max
    );
    let e2e = ["multiprocess", "latency_end_to_end_ms"];
    println!(
        "frame -> pose       p50 {} / p99 {} / max {} ms (camera publish to pose publish)",
        f(extra(&[e2e[0], e2e[1], "p50"])),
        f(extra(&[e2e[0], e2e[1], "p99"])),
        f(extra(&[e2e[0], e2e[1], "max"]))
    );
    println!(
        "map                 {} keyframes, {} map points",
        report.keyframes, report.map_points
    );
    println!(
        "supervision         restarts {:?}, max pose gap {:.1} ms, shared-memory files left {}",
        summary.restarts,
        summary.max_pose_gap_ms,
        summary.leftover_files.len()
    );
    let mavlink = extra(&["mavlink"]);
    if let Some(address) = mavlink.get("address").and_then(|a| a.as_str()) {
        println!(
            "mavlink             {} VISION_POSITION_ESTIMATE + {} HEARTBEAT to {address}, reset_counter {}, UNSCALED (map units)",
            mavlink["vision_position_estimates_sent"],
            mavlink["heartbeats_sent"],
            mavlink["reset_counter"]
        );
    }
    for fault in summary.supervision["faults"]
        .as_array()
        .into_iter()
        .flatten()
    {
        println!(
            "fault               {} after frame {}: restarted after {} ms, max pose gap {} ms",
            fault["role"].as_str().unwrap_or("?"),
            fault["frame"],
            f(fault["restarted_after_ms"].clone()),
            f(fault["max_pose_gap_ms"].clone())
        );
    }
    if let Some(section) = report.extra.get("sync") {
        println!("{}", crate::sync::summary(section));
        let p = &section["processes"];
        println!(
            "sync role           {} process(es), {} steps ({} merged onto a newer map, {} missed), edge {} keyframes / {} points",
            p["incarnations"],
            p["steps_seen"],
            p["steps_merged"],
            p["steps_missed"],
            section["edge"]["agents"][args.sync.agent.to_string()]["keyframes"],
            section["edge"]["agents"][args.sync.agent.to_string()]["points"],
        );
    }
    println!("outputs in {}", args.out.display());
    if let Some(why) = extra(&["multiprocess", "failure"]).as_str() {
        anyhow::bail!("{why} (report: {})", summary.report.display());
    }
    Ok(())
}

/// `mobile role <name> …`: one role, as started by the supervisor.
pub fn role(args: &[String]) -> Result<()> {
    runtime::child_main(args).with_context(|| {
        format!(
            "role {}",
            args.first().map(String::as_str).unwrap_or("(missing)")
        )
    })
}
