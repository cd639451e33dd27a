//! The mobile side as core-pinned processes (issue 5; DESIGN "Processes and cores"), emulating
//! the paper's Zynq layout (§III-A) and its delay-deterministic tracking (§III-D): tracking owns
//! a core nothing else runs on and reads the map from a double buffer, so local mapping never
//! makes it wait. The messages and services they talk through are the `ipc` crate.
//!
//! * [`roles`]: `camera`, `tracker`, `local_ba`, `control` loops around the crates.
//! * [`isolation`]: the tracker alone on one core with SCHED_FIFO, everything else elsewhere,
//!   read back from the kernel and recorded in `report.json` (`"isolation"`).
//! * [`cgroup`]: CPU budgets (`--cpu-budget`): roles in cgroups with a CPU quota that
//!   emulates a smaller core (the constrained-core study, issue 27).
//! * [`supervisor`]: starts the roles as child processes, heartbeats, restarts a crashed
//!   role (a restarted local mapping resumes from the tracker's newest snapshot), clean
//!   shutdown on SIGINT/SIGTERM, stale shared memory of a killed run removed at start.
//! * [`journal`]: what a restarted tracker resumes from (the messages it sent local mapping,
//!   with their keyframe features, and every frame's result).
//! * [`options`]: the run's options and their command-line grammar (what the supervisor hands
//!   each child).
//! * [`steal`]: how long the host took a CPU away (this machine is a VM).
//! * [`maplock`]: the lock of the locked-map baseline of `cargo bench --bench
//!   latency_determinism`.
//!
//! A binary that uses [`supervisor::supervise`] must hand `role <name> …` arguments to
//! [`child_main`] (the `mobile` binary's hidden `role` subcommand does).

pub mod cgroup;
mod error;
pub mod frame_cache;
pub mod isolation;
pub mod journal;
pub mod maplock;
pub mod options;
pub mod roles;
pub mod steal;
pub mod supervisor;

pub use error::RuntimeError;
pub use ipc::{Instance, Role};
pub use options::{MapAccess, MappingSync, Pacing, RunOptions};
pub use roles::{RoleContext, run_role};
pub use supervisor::{ChildCommand, RunSummary, supervise};

/// Runs one role as a process: `args` are what follows `role` on the command line (the role
/// name, then [`RunOptions::to_args`] and the supervisor's placement: `--cores`, `--fifo`,
/// `--helper-cores`, `--helper-fifo`, `--restarted`, and for a spare `--standby 1
/// --spare-cores …`). The placement is applied before any thread starts (a spare's when it is
/// activated), so every thread of the role inherits it.
pub fn child_main(args: &[String]) -> Result<(), RuntimeError> {
    let (name, rest) = args.split_first().ok_or_else(|| RuntimeError::BadOption {
        option: "role",
        why: "missing role name".into(),
    })?;
    let role: Role = name.parse().map_err(|why| RuntimeError::BadOption {
        option: "role",
        why,
    })?;
    let (options, extra) = RunOptions::parse(rest)?;
    let mut cores = None;
    let mut fifo = None;
    let mut helper_cores = None;
    let mut helper_fifo = None;
    let mut restarted = false;
    let mut standby = false;
    let mut spare_cores = None;
    for (key, value) in extra {
        let bad = |why: String| RuntimeError::BadOption {
            option: "placement",
            why,
        };
        match key.as_str() {
            "--cores" => cores = Some(isolation::parse_cores(&value).map_err(bad)?),
            "--helper-cores" => helper_cores = Some(isolation::parse_cores(&value).map_err(bad)?),
            "--fifo" if value == "none" => fifo = None,
            "--fifo" => {
                fifo = Some(
                    value
                        .parse()
                        .map_err(|_| bad(format!("`{value}` is not a priority")))?,
                )
            }
            "--helper-fifo" if value == "none" => helper_fifo = None,
            "--helper-fifo" => {
                helper_fifo = Some(
                    value
                        .parse()
                        .map_err(|_| bad(format!("`{value}` is not a priority")))?,
                )
            }
            "--restarted" => restarted = value == "1",
            "--standby" => standby = value == "1",
            "--spare-cores" => spare_cores = Some(isolation::parse_cores(&value).map_err(bad)?),
            other => return Err(bad(format!("unknown argument `{other}`"))),
        }
    }
    // A spare waits off the tracker's core at normal priority; it takes the role's placement
    // when activated.
    let applied = if standby {
        isolation::apply_to_current_thread(spare_cores.as_deref(), None)
    } else {
        isolation::apply_to_current_thread(cores.as_deref(), fifo)
    };
    if !applied.errors.is_empty() {
        eprintln!(
            "{}: placement not fully applied: {:?}",
            role.name(),
            applied.errors
        );
    }
    let mut ctx = RoleContext::new(options);
    ctx.helper_cores = helper_cores;
    ctx.helper_fifo = helper_fifo;
    ctx.restarted = restarted;
    ctx.standby = standby.then_some(roles::Placement { cores, fifo });
    run_role::<iceoryx2::prelude::ipc::Service>(role, &ctx)
}
