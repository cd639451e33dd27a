//! The supervisor: `mobile run --processes` starts the roles as child processes placed on
//! cores ([`crate::isolation`]), watches their heartbeats and exits, restarts a role that
//! crashed (tracking goes on: local mapping resumes from the tracker's newest snapshot), and
//! shuts everything down cleanly on SIGINT/SIGTERM. Start-up first removes what a killed
//! run left in shared memory; a clean exit leaves nothing.

use std::collections::BTreeMap;
use std::io::Write as _;
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use iceoryx2::prelude::ipc;
use serde_json::{Value, json};

use crate::RuntimeError;
use crate::cgroup::{CpuBudget, CpuCgroup};
use crate::isolation::{self, IsolationPlan, format_cores};
use crate::options::{MappingSync, RunOptions};
use crate::steal::StealClock;
use ::ipc::messages::{Role, now_ns};
use ::ipc::services::{Instance, Transport};

/// A role that sends no heartbeat for this long is killed and restarted (a local-mapping step
/// takes well under a second; writing the outputs at the end a few).
const HEARTBEAT_TIMEOUT: Duration = Duration::from_secs(15);
/// A role gets this long for its first heartbeat (opening a sequence, creating ports).
const START_TIMEOUT: Duration = Duration::from_secs(60);
/// Restarts per role before the run is given up.
const MAX_RESTARTS: u32 = 5;
/// After the tracker is done, or on SIGINT/SIGTERM, roles get this long to exit on SIGTERM.
const STOP_TIMEOUT: Duration = Duration::from_secs(5);
/// On SIGINT/SIGTERM the tracker still writes what it has.
const TRACKER_STOP_TIMEOUT: Duration = Duration::from_secs(30);
/// Supervision loop period.
const TICK: Duration = Duration::from_millis(5);
/// After a fault, pose gaps are watched for this long past the restarted role's first
/// heartbeat (the resume and catching up happen then).
const RECOVERY_WINDOW: Duration = Duration::from_secs(3);
/// How often the placement of the running roles is read back from the kernel.
const READ_BACK_PERIOD: Duration = Duration::from_secs(1);
/// How often the hypervisor's steal time is sampled (its counters tick every 10 ms).
const STEAL_SAMPLE_PERIOD: Duration = Duration::from_millis(10);
/// How many of the largest pose gaps the report lists.
const WORST_GAPS: usize = 5;
/// Roles with a spare process waiting (issue 24): opening the sequence takes 0.5 s (a
/// synthetic one), and while either is down no pose comes out. The spare opens it ahead
/// and is made the role at once when the role dies. Local mapping and control restart
/// without one: tracking goes on meanwhile.
const SPARE_ROLES: [Role; 2] = [Role::Camera, Role::Tracker];
/// The order roles start in: consumers before producers, so nothing is published unheard.
const START_ORDER: [Role; 4] = [Role::LocalBa, Role::Control, Role::Tracker, Role::Camera];

/// How to start a child: `program args… role <name> <options…>`.
#[derive(Debug, Clone)]
pub struct ChildCommand {
    pub program: PathBuf,
    pub args: Vec<String>,
}

impl ChildCommand {
    /// This executable, which must dispatch `role <name> …` to [`crate::child_main`].
    pub fn current_exe(args: Vec<String>) -> Result<Self, RuntimeError> {
        Ok(Self {
            program: std::env::current_exe().map_err(|source| RuntimeError::Os {
                what: "finding the current executable".into(),
                source,
            })?,
            args,
        })
    }
}

/// How the run went.
#[derive(Debug, Clone)]
pub struct RunSummary {
    pub report: PathBuf,
    pub isolation: Value,
    pub supervision: Value,
    /// Stale nodes of a killed run removed at start.
    pub stale_nodes_removed: usize,
    /// Files of this instance still in shared memory after the exit (should be none).
    pub leftover_files: Vec<PathBuf>,
    pub max_pose_gap_ms: f64,
    pub max_recovery_gap_ms: Option<f64>,
    pub restarts: BTreeMap<&'static str, u32>,
    pub interrupted: bool,
}

struct Running {
    child: Child,
    started: Instant,
    last_beat: Option<Instant>,
    restarts: u32,
}

struct Fault {
    role: Role,
    at: Instant,
    /// Frame posed last when it happened.
    frame: Option<u64>,
    /// Injected (`--kill`) rather than a crash of its own.
    injected: bool,
    /// First heartbeat of the replacement.
    recovered: Option<Instant>,
    /// The largest pose gap from the fault to [`RECOVERY_WINDOW`] after the recovery.
    max_gap_ms: Option<f64>,
}

impl Fault {
    fn new(role: Role, frame: Option<u64>, injected: bool) -> Self {
        Self {
            role,
            at: Instant::now(),
            frame,
            injected,
            recovered: None,
            max_gap_ms: None,
        }
    }

    fn to_json(&self) -> Value {
        json!({
            "role": self.role.name(),
            "frame": self.frame,
            "injected": self.injected,
            "restarted_after_ms": self.recovered.map(|t| t.duration_since(self.at).as_secs_f64() * 1e3),
            "max_pose_gap_ms": self.max_gap_ms,
        })
    }
}

/// Runs the mobile side as processes until the sequence is done (or SIGINT/SIGTERM).
pub fn supervise(options: &RunOptions, child: &ChildCommand) -> Result<RunSummary, RuntimeError> {
    let instance = &options.instance;
    let stale_nodes_removed = instance.remove_stale()?;
    let leftovers_before = instance.leftover_files();
    if stale_nodes_removed > 0 || !leftovers_before.is_empty() {
        eprintln!(
            "supervisor: removed {stale_nodes_removed} dead node(s) of a killed run; {} stale file(s) remain",
            leftovers_before.len()
        );
    }
    std::fs::create_dir_all(&options.out).map_err(|source| RuntimeError::Io {
        path: options.out.clone(),
        source,
    })?;
    let _ = std::fs::remove_file(options.out.join("control_poses.csv"));
    let _ = std::fs::remove_file(
        options
            .out
            .join(crate::roles::control::MAVLINK_SUMMARY_FILE),
    );
    // A journal of an earlier run in this folder is not this run's.
    let _ = std::fs::remove_file(crate::journal::path_in(&options.out));
    let _ = std::fs::remove_file(options.out.join("report.json"));
    let _ = std::fs::remove_file(crate::roles::camera::unreadable_path(&options.out));
    let _ = std::fs::remove_file(options.frame_cache_path());
    let mut plan = IsolationPlan::for_this_machine(options.isolation)?;
    let budget = match options.cpu_budget {
        Some(budget) => Some(BudgetGroups::create(budget, &mut plan)?),
        None => None,
    };
    eprintln!(
        "supervisor: {} on cores {}: tracker on {} ({}), other roles on {}{}",
        plan.mode.name(),
        format_cores(&plan.available),
        format_cores(&plan.tracker_cores),
        plan.tracker_fifo
            .map_or("SCHED_OTHER".to_string(), |p| format!("SCHED_FIFO {p}")),
        format_cores(&plan.other_cores),
        plan.note
            .as_ref()
            .map_or(String::new(), |n| format!(" ({n})"))
    );
    if let Some(b) = &budget {
        eprintln!(
            "supervisor: cpu budget {} of a core for tracker and local_ba ({} us per {} us, {}{})",
            b.tracker.budget,
            b.tracker.quota.quota_us,
            b.tracker.quota.period_us,
            b.tracker.path().display(),
            if b.tracker.limits_fifo {
                ", SCHED_FIFO held to it too"
            } else {
                ""
            }
        );
    }
    let transport = Transport::<ipc::Service>::new(instance, "supervisor")?;
    let heartbeats = transport.heartbeat_receiver()?;
    let poses = transport.pose_receiver()?;

    let mut running: BTreeMap<Role, Running> = BTreeMap::new();
    let mut last_posed: Option<u64> = None;
    let mut last_pose_ns: Option<u64> = None;
    let mut last_frame_ns: Option<u64> = None;
    // The largest gaps, with how much of each the camera's publication accounts for and how
    // long the hypervisor took a CPU away meanwhile.
    let mut worst_gaps: Vec<(f64, u64, f64, Option<f64>)> = Vec::new();
    let mut steal = StealClock::new();
    let mut last_steal_sample: Option<Instant> = None;
    let mut max_gap_ms = 0.0f64;
    let mut poses_seen = 0u64;
    let mut faults: Vec<Fault> = Vec::new();
    let mut kills_done = 0usize;
    let mut interrupted = false;
    let mut failure: Option<RuntimeError> = None;

    let spawn = |role: Role,
                 restarted: bool,
                 start_frame: usize,
                 standby: bool|
     -> Result<Child, RuntimeError> {
        let mut o = options.clone();
        o.start_frame = start_frame;
        let mut args = child.args.clone();
        args.push("role".into());
        args.push(role.name().into());
        args.extend(o.to_args());
        args.push("--cores".into());
        args.push(format_cores(plan.cores_for(role)));
        args.push("--fifo".into());
        args.push(fifo_for(&plan, options, role).map_or("none".into(), |p| p.to_string()));
        if role == Role::Tracker {
            args.push("--helper-cores".into());
            args.push(format_cores(&plan.other_cores));
            args.push("--helper-fifo".into());
            args.push(helper_fifo_for(&plan, options).map_or("none".into(), |p| p.to_string()));
        }
        if restarted {
            args.push("--restarted".into());
            args.push("1".into());
        }
        let mut command = Command::new(&child.program);
        if standby {
            args.extend(["--standby".into(), "1".into(), "--spare-cores".into()]);
            args.push(format_cores(&plan.other_cores));
            command.stdin(Stdio::piped());
        }
        let mut child = command
            .args(&args)
            .env("IOX2_LOG_LEVEL", "Error")
            .spawn()
            .map_err(|source| RuntimeError::Os {
                what: format!("starting the {} role", role.name()),
                source,
            })?;
        // A spare joins its role's budget when it is activated: waiting (and opening the
        // sequence) it must not spend the running role's budget.
        if !standby
            && let Some(b) = &budget
            && let Err(e) = b.join(role, child.id())
        {
            let _ = child.kill();
            let _ = child.wait();
            return Err(e);
        }
        Ok(child)
    };

    // Start the roles one by one, each once the previous one is up.
    for role in START_ORDER {
        let child = spawn(role, false, 0, false)?;
        let pid = child.id();
        running.insert(
            role,
            Running {
                child,
                started: Instant::now(),
                last_beat: None,
                restarts: 0,
            },
        );
        let since = Instant::now();
        loop {
            while let Some(beat) = heartbeats.receive()? {
                if let Some(r) = Role::from_code(beat.role).and_then(|r| running.get_mut(&r))
                    && r.child.id() == beat.pid
                {
                    r.last_beat = Some(Instant::now());
                }
            }
            if running[&role].last_beat.is_some() {
                break;
            }
            let exited = running
                .get_mut(&role)
                .and_then(|r| r.child.try_wait().ok().flatten());
            if let Some(status) = exited {
                failure = Some(RuntimeError::Role {
                    role: role.name(),
                    why: format!("exited while starting: {status}"),
                });
                break;
            }
            if since.elapsed() > START_TIMEOUT || transport.termination_requested() {
                failure = Some(RuntimeError::Role {
                    role: role.name(),
                    why: format!("no heartbeat from pid {pid} within {START_TIMEOUT:?}"),
                });
                break;
            }
            std::thread::sleep(TICK);
        }
        if failure.is_some() {
            break;
        }
    }
    if failure.is_none() {
        for (role, r) in &running {
            let a = isolation::read_back(r.child.id() as i32);
            eprintln!(
                "supervisor: {:<8} pid {:>7} cores {:<5} {} {}",
                role.name(),
                r.child.id(),
                format_cores(&a.cores),
                a.policy,
                a.priority
            );
        }
    }
    // Spares for the roles whose start is slow.
    let mut spares: BTreeMap<Role, Child> = BTreeMap::new();
    let mut spares_started: BTreeMap<Role, u32> = BTreeMap::new();
    // Read back while the roles are alive (the tracker's threads exist once it tracks).
    let mut isolation_at_end = Value::Null;
    let mut last_read_back: Option<Instant> = None;

    // Supervise.
    while failure.is_none() {
        if transport.termination_requested() {
            interrupted = true;
            break;
        }
        if let Some(clock) = &mut steal
            && last_steal_sample.is_none_or(|t| t.elapsed() >= STEAL_SAMPLE_PERIOD)
        {
            clock.sample(now_ns());
            last_steal_sample = Some(Instant::now());
        }
        while let Some(p) = poses.receive()? {
            if p.end != 0 {
                continue;
            }
            if let (Some(prev), Some(prev_frame)) = (last_pose_ns, last_frame_ns) {
                let gap = p.published_ns.saturating_sub(prev) as f64 * 1e-6;
                let camera_gap = p.frame_published_ns.saturating_sub(prev_frame) as f64 * 1e-6;
                max_gap_ms = max_gap_ms.max(gap);
                // Over the camera's gap and the pose's, for the gaps that make the list
                // (sampled now, after the pose was published).
                let listed =
                    worst_gaps.len() < WORST_GAPS || worst_gaps.last().is_some_and(|w| gap > w.0);
                let stolen = match &mut steal {
                    Some(clock) if listed => {
                        clock.sample(now_ns());
                        clock.steal_ms(prev_frame.min(prev), p.published_ns)
                    }
                    _ => None,
                };
                worst_gaps.push((gap, p.frame_index, camera_gap, stolen));
                worst_gaps.sort_by(|a, b| b.0.total_cmp(&a.0));
                worst_gaps.truncate(WORST_GAPS);
                for f in &mut faults {
                    let in_window = f.recovered.is_none_or(|t| t.elapsed() < RECOVERY_WINDOW);
                    if in_window {
                        f.max_gap_ms = Some(f.max_gap_ms.unwrap_or(0.0).max(gap));
                    }
                }
            }
            last_pose_ns = Some(p.published_ns);
            last_frame_ns = Some(p.frame_published_ns);
            last_posed = Some(p.frame_index);
            poses_seen += 1;
        }
        while let Some(beat) = heartbeats.receive()? {
            if let Some(role) = Role::from_code(beat.role)
                && let Some(r) = running.get_mut(&role)
                && r.child.id() == beat.pid
            {
                if r.last_beat.is_none()
                    && let Some(f) = faults
                        .iter_mut()
                        .find(|f| f.role == role && f.recovered.is_none())
                {
                    f.recovered = Some(Instant::now());
                }
                r.last_beat = Some(Instant::now());
            }
        }
        if let Some(&(role, frame)) = options.kills.get(kills_done)
            && last_posed.is_some_and(|f| f >= frame as u64)
            && let Some(r) = running.get(&role)
        {
            eprintln!(
                "supervisor: fault injection: SIGKILL {} (pid {}) at frame {frame}",
                role.name(),
                r.child.id()
            );
            signal(r.child.id(), libc::SIGKILL);
            kills_done += 1;
            faults.push(Fault::new(role, last_posed, true));
        }
        if last_read_back.is_none_or(|t| t.elapsed() > READ_BACK_PERIOD) {
            let fresh = isolation_json(&plan, &running);
            let complete = fresh["roles"].as_object().map_or(0, |m| m.len()) == running.len();
            if complete || isolation_at_end.is_null() {
                isolation_at_end = fresh;
            }
            last_read_back = Some(Instant::now());
        }
        for role in SPARE_ROLES {
            if let Some(spare) = spares.get_mut(&role)
                && !matches!(spare.try_wait(), Ok(None))
            {
                eprintln!("supervisor: the {} spare exited", role.name());
                spares.remove(&role);
            }
            // Not while a restart settles: the spare's start would compete with it.
            let settling = faults.iter().any(|f| {
                f.role == role && f.recovered.is_none_or(|t| t.elapsed() < RECOVERY_WINDOW)
            });
            let started = spares_started.get(&role).copied().unwrap_or(0);
            if failure.is_none()
                && !spares.contains_key(&role)
                && !settling
                && started <= MAX_RESTARTS
            {
                spares.insert(role, spawn(role, true, 0, true)?);
                spares_started.insert(role, started + 1);
            }
        }
        let mut tracker_done = false;
        let mut to_restart = Vec::new();
        for (&role, r) in running.iter_mut() {
            match r.child.try_wait() {
                Ok(Some(status)) if role == Role::Tracker && status.success() => {
                    tracker_done = true;
                }
                Ok(Some(status)) => {
                    eprintln!("supervisor: {} exited ({status}); restarting", role.name());
                    to_restart.push(role);
                }
                Ok(None) => {
                    let silent = r
                        .last_beat
                        .map_or(r.started.elapsed() > START_TIMEOUT, |t| {
                            t.elapsed() > HEARTBEAT_TIMEOUT
                        });
                    if silent {
                        eprintln!(
                            "supervisor: {} (pid {}) stopped sending heartbeats; killing it",
                            role.name(),
                            r.child.id()
                        );
                        let _ = r.child.kill();
                    }
                }
                Err(e) => {
                    failure = Some(RuntimeError::Os {
                        what: format!("waiting for {}", role.name()),
                        source: e,
                    });
                }
            }
        }
        if tracker_done {
            break;
        }
        for role in to_restart {
            let restarts = running.get(&role).map_or(0, |r| r.restarts) + 1;
            if restarts > MAX_RESTARTS {
                failure = Some(RuntimeError::Role {
                    role: role.name(),
                    why: format!("crashed {restarts} times"),
                });
                break;
            }
            let start_frame = match role {
                Role::Camera => last_posed.map_or(0, |f| f as usize + 1),
                _ => 0,
            };
            let child = match spares.remove(&role) {
                Some(mut spare) => {
                    if activate(&mut spare, start_frame)
                        && budget
                            .as_ref()
                            .is_none_or(|b| b.join(role, spare.id()).is_ok())
                    {
                        eprintln!(
                            "supervisor: {} spare (pid {}) takes over from frame {start_frame}",
                            role.name(),
                            spare.id()
                        );
                        spare
                    } else {
                        let _ = spare.kill();
                        let _ = spare.wait();
                        spawn(role, true, start_frame, false)?
                    }
                }
                None => spawn(role, true, start_frame, false)?,
            };
            if !faults
                .iter()
                .any(|f| f.role == role && f.recovered.is_none())
            {
                faults.push(Fault::new(role, last_posed, false));
            }
            running.insert(
                role,
                Running {
                    child,
                    started: Instant::now(),
                    last_beat: None,
                    restarts,
                },
            );
        }
        std::thread::sleep(TICK);
    }
    if isolation_at_end.is_null() {
        isolation_at_end = isolation_json(&plan, &running);
    }

    // Spares hold nothing yet (no shared memory before activation).
    for (_, mut spare) in std::mem::take(&mut spares) {
        let _ = spare.kill();
        let _ = spare.wait();
    }
    // Stop what is still running.
    let restarts: BTreeMap<&'static str, u32> = running
        .iter()
        .map(|(role, r)| (role.name(), r.restarts))
        .collect();
    for r in running.values() {
        signal(r.child.id(), libc::SIGTERM);
    }
    let mut forced = Vec::new();
    for (role, r) in running.iter_mut() {
        let timeout = if *role == Role::Tracker {
            TRACKER_STOP_TIMEOUT
        } else {
            STOP_TIMEOUT
        };
        let since = Instant::now();
        loop {
            match r.child.try_wait() {
                Ok(Some(_)) | Err(_) => break,
                Ok(None) if since.elapsed() > timeout => {
                    let _ = r.child.kill();
                    let _ = r.child.wait();
                    forced.push(role.name());
                    break;
                }
                Ok(None) => std::thread::sleep(TICK),
            }
        }
    }
    drop(poses);
    drop(heartbeats);
    drop(transport);
    // Whatever a killed role left behind goes now (its node is dead).
    let _ = instance.remove_stale();
    let _ = instance.remove_counter_if_unused();
    let leftover_files = instance.leftover_files();
    let _ = std::fs::remove_file(options.lock_path());
    let _ = std::fs::remove_file(options.frame_cache_path());

    let supervision = json!({
        "restarts": restarts,
        "poses": poses_seen,
        "max_pose_gap_ms": max_gap_ms,
        "largest_pose_gaps": worst_gaps.iter().map(|(gap, frame, camera, stolen)| json!({
            "frame": frame, "gap_ms": gap, "camera_gap_ms": camera, "host_steal_ms": stolen,
        })).collect::<Vec<_>>(),
        "fault": faults.first().map(Fault::to_json),
        "faults": faults.iter().map(Fault::to_json).collect::<Vec<_>>(),
        "stale_nodes_removed_at_start": stale_nodes_removed,
        "forced_kills_at_stop": forced,
        "leftover_shared_memory_files": leftover_files.iter().map(|p| p.display().to_string()).collect::<Vec<_>>(),
        "interrupted": interrupted,
        "finished_ns": now_ns(),
    });
    let report = options.out.join("report.json");
    if report.exists() {
        let mut r = eval::Report::read_json(&report)?;
        r.extra.insert("isolation".into(), isolation_at_end.clone());
        if let Some(b) = &budget {
            r.extra.insert("cpu_budget".into(), b.to_json());
        }
        r.extra.insert("supervision".into(), supervision.clone());
        if let Some(m) = crate::roles::control::mavlink_summary(&options.out) {
            r.extra.insert("mavlink".into(), m);
        }
        r.write_json(&report)?;
    }
    if let Some(e) = failure {
        return Err(e);
    }
    let recovery_gap_ms = faults.iter().filter_map(|f| f.max_gap_ms).reduce(f64::max);
    Ok(RunSummary {
        report,
        isolation: isolation_at_end,
        supervision,
        stale_nodes_removed,
        leftover_files,
        max_pose_gap_ms: max_gap_ms,
        max_recovery_gap_ms: recovery_gap_ms,
        restarts,
        interrupted,
    })
}

/// The budgeted roles' cgroups (`--cpu-budget`): the tracker in one, local mapping in
/// another, each held to the budget on its own core (DESIGN "Processes and cores"). The camera
/// is the sensor and control stands in for the flight controller's core: not budgeted.
struct BudgetGroups {
    tracker: CpuCgroup,
    local_ba: CpuCgroup,
}

impl BudgetGroups {
    /// Creates the groups; a tracker whose SCHED_FIFO the group cannot hold to the budget
    /// (cgroup v2) runs SCHED_OTHER instead (the plan says so).
    fn create(budget: CpuBudget, plan: &mut IsolationPlan) -> Result<Self, RuntimeError> {
        let tracker = CpuCgroup::create("tracker", budget, plan.tracker_fifo.is_some())?;
        let local_ba = CpuCgroup::create("local_ba", budget, false)?;
        if plan.tracker_fifo.is_some() && !tracker.limits_fifo {
            plan.tracker_fifo = None;
            let note = "cpu budget: SCHED_FIFO would escape the quota here, tracker SCHED_OTHER";
            plan.note = Some(match plan.note.take() {
                Some(n) => format!("{n}; {note}"),
                None => note.into(),
            });
        }
        Ok(Self { tracker, local_ba })
    }

    fn join(&self, role: Role, pid: u32) -> Result<(), RuntimeError> {
        match role {
            Role::Tracker => self.tracker.add_process(pid),
            Role::LocalBa => self.local_ba.add_process(pid),
            _ => Ok(()),
        }
    }

    fn to_json(&self) -> Value {
        json!({
            "budget": self.tracker.budget.fraction(),
            "tracker": self.tracker.to_json(),
            "local_ba": self.local_ba.to_json(),
            "unlimited": ["camera", "control"],
        })
    }
}

/// Makes a waiting spare the role, starting at `start_frame` (false: it is gone).
fn activate(spare: &mut Child, start_frame: usize) -> bool {
    if !matches!(spare.try_wait(), Ok(None)) {
        return false;
    }
    spare.stdin.as_mut().is_some_and(|stdin| {
        writeln!(stdin, "{} {start_frame}", crate::roles::ACTIVATE)
            .and_then(|()| stdin.flush())
            .is_ok()
    })
}

/// The plan's priority, and in [`MappingSync::Delayed`] real-time priority for local mapping
/// too: that mode is reproducible only while every step finishes within the delay, and at
/// normal priority a step shares its core with whatever else runs there (steps of 115 ms
/// instead of 60 on this machine while another engineer's test ran).
/// Under a CPU budget local mapping stays SCHED_OTHER: its group has no real-time runtime
/// (the tracker's takes what the parent has).
fn fifo_for(plan: &IsolationPlan, options: &RunOptions, role: Role) -> Option<i32> {
    match role {
        Role::LocalBa
            if options.mapping == MappingSync::Delayed && options.cpu_budget.is_none() =>
        {
            plan.tracker_fifo.map(|_| isolation::LOCAL_BA_FIFO_PRIORITY)
        }
        _ => plan.fifo_for(role),
    }
}

/// The tracker's map link shares local mapping's cores; a real-time local mapping would hold
/// it off for whole steps, and the tracking thread with it when they contend for the process's
/// memory map (suspected of one 83 ms stall in the tracker's matching). So it runs above.
fn helper_fifo_for(plan: &IsolationPlan, options: &RunOptions) -> Option<i32> {
    fifo_for(plan, options, Role::LocalBa).map(|_| isolation::MAP_LINK_FIFO_PRIORITY)
}

fn signal(pid: u32, sig: libc::c_int) {
    // SAFETY: plain kill(2) on a child we started.
    unsafe { libc::kill(pid as libc::pid_t, sig) };
}

/// The plan and, per role, what the kernel reports for each of its threads.
fn isolation_json(plan: &IsolationPlan, running: &BTreeMap<Role, Running>) -> Value {
    let mut roles = serde_json::Map::new();
    let mut problems = Vec::new();
    for (role, r) in running {
        let pid = r.child.id() as i32;
        let main = isolation::read_back(pid);
        if main.cores != plan.cores_for(*role) {
            problems.push(format!(
                "{} runs on cores {:?}, planned {:?}",
                role.name(),
                main.cores,
                plan.cores_for(*role)
            ));
        }
        if main.cores.is_empty() {
            // Exited meanwhile: nothing to read.
            continue;
        }
        if plan.fifo_for(*role).is_some() && main.policy != "SCHED_FIFO" {
            problems.push(format!(
                "{} runs {} (SCHED_FIFO refused: needs root or CAP_SYS_NICE and an RLIMIT_RTPRIO)",
                role.name(),
                main.policy
            ));
        }
        roles.insert(
            role.name().into(),
            json!({
                "pid": pid,
                "cores": main.cores,
                "policy": main.policy,
                "priority": main.priority,
                "threads": threads_of(pid),
            }),
        );
    }
    let mut value = plan.to_json();
    if let Value::Object(map) = &mut value {
        map.insert("roles".into(), Value::Object(roles));
        map.insert("problems".into(), json!(problems));
        map.insert("applied".into(), json!(problems.is_empty()));
    }
    value
}

/// Name, cores and policy of every thread of `pid` (from /proc).
fn threads_of(pid: i32) -> Value {
    let Ok(entries) = std::fs::read_dir(format!("/proc/{pid}/task")) else {
        return Value::Null;
    };
    let mut threads = Vec::new();
    for entry in entries.flatten() {
        let Some(tid) = entry
            .file_name()
            .to_str()
            .and_then(|s| s.parse::<i32>().ok())
        else {
            continue;
        };
        let name = std::fs::read_to_string(entry.path().join("comm"))
            .map(|s| s.trim().to_string())
            .unwrap_or_default();
        let a = isolation::read_back(tid);
        threads.push(json!({"tid": tid, "name": name, "cores": a.cores, "policy": a.policy}));
    }
    Value::Array(threads)
}

/// Removes what a killed run of `instance` left in shared memory, for callers outside a run.
pub fn remove_stale(instance: &Instance) -> Result<usize, RuntimeError> {
    Ok(instance.remove_stale()?)
}
