//! The role loops: thin wrappers that move data between the crates (dataset, tracker,
//! local_ba) and the services. Each runs as its own process ([`crate::child_main`]) or, with
//! iceoryx2's `local` services, as a thread of a test.

pub mod camera;
pub mod control;
pub mod local_mapping;
pub mod mavlink;
pub mod sync;
pub mod tracking;

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use iceoryx2::prelude::Service;

use crate::RuntimeError;
use crate::options::RunOptions;
use ipc::messages::{Heartbeat, Role, now_ns};
use ipc::services::{Transport, ValueSender};

/// How often a role says it is alive.
pub const HEARTBEAT_INTERVAL: Duration = Duration::from_millis(100);

/// What a role is started with.
#[derive(Debug, Clone)]
pub struct RoleContext {
    pub options: RunOptions,
    /// Set to stop the role (threads in tests; processes get SIGTERM instead).
    pub stop: Arc<AtomicBool>,
    /// Cores for the role's helper threads (the tracker's map link runs off the tracker core).
    pub helper_cores: Option<Vec<usize>>,
    /// SCHED_FIFO priority for those helper threads (`None`: normal scheduling).
    pub helper_fifo: Option<i32>,
    /// This process replaces one that died (local mapping then asks for a resume at once).
    pub restarted: bool,
    /// A spare (issue 24): the role prepares what takes long (opening the sequence, building
    /// the tracker), then waits for [`RoleContext::activate`]; this is the placement it
    /// takes then.
    pub standby: Option<Placement>,
}

/// Cores and SCHED_FIFO priority of a role's main thread.
#[derive(Debug, Clone, Default)]
pub struct Placement {
    pub cores: Option<Vec<usize>>,
    pub fifo: Option<i32>,
}

/// What the supervisor writes to a spare's stdin to make it the role: `go START_FRAME`.
pub const ACTIVATE: &str = "go";

impl RoleContext {
    pub fn new(options: RunOptions) -> Self {
        Self {
            options,
            stop: Arc::new(AtomicBool::new(false)),
            helper_cores: None,
            helper_fifo: None,
            restarted: false,
            standby: None,
        }
    }

    /// Where the role starts: at once for a role started as itself; for a spare, when the
    /// supervisor says so on stdin (`go START_FRAME`), in the role's placement. `None`: the
    /// supervisor closed stdin without needing the spare (the run is over).
    pub fn activate(&self) -> Result<Option<usize>, RuntimeError> {
        let Some(placement) = &self.standby else {
            return Ok(Some(self.options.start_frame));
        };
        // Waiting costs nothing; waking up must not wait for whatever runs on the role's
        // cores (local mapping's SCHED_FIFO steps held a spare at normal priority ~50 ms).
        crate::isolation::apply_to_current_thread(placement.cores.as_deref(), placement.fifo);
        let mut line = String::new();
        let n = std::io::stdin()
            .read_line(&mut line)
            .map_err(|source| RuntimeError::Os {
                what: "waiting on stdin for the supervisor (spare)".into(),
                source,
            })?;
        if n == 0 {
            return Ok(None);
        }
        let start = line
            .trim()
            .strip_prefix(ACTIVATE)
            .map(str::trim)
            .and_then(|s| s.parse().ok())
            .ok_or_else(|| RuntimeError::BadOption {
                option: "activation",
                why: format!("`{}`: expected `{ACTIVATE} START_FRAME`", line.trim()),
            })?;
        let applied =
            crate::isolation::apply_to_process(placement.cores.as_deref(), placement.fifo);
        if !applied.errors.is_empty() {
            eprintln!("spare: placement not fully applied: {:?}", applied.errors);
        }
        Ok(Some(start))
    }

    pub fn stopping<S: Service>(&self, transport: &Transport<S>) -> bool {
        self.stop.load(Ordering::Relaxed) || transport.termination_requested()
    }
}

/// Runs `role` until it is done or stopped.
pub fn run_role<S: Service>(role: Role, ctx: &RoleContext) -> Result<(), RuntimeError> {
    match role {
        Role::Camera => camera::run::<S>(ctx),
        Role::Tracker => tracking::run::<S>(ctx).map(|_| ()),
        Role::LocalBa => local_mapping::run::<S>(ctx),
        Role::Control => control::run::<S>(ctx).map(|_| ()),
        Role::Sync => sync::run::<S>(ctx),
    }
}

/// Sends heartbeats at [`HEARTBEAT_INTERVAL`].
pub(crate) struct Pulse<S: Service> {
    sender: ValueSender<S, Heartbeat>,
    role: Role,
    last: Option<Instant>,
}

impl<S: Service> Pulse<S> {
    pub fn new(transport: &Transport<S>, role: Role) -> Result<Self, RuntimeError> {
        Ok(Self {
            sender: transport.heartbeat_sender()?,
            role,
            last: None,
        })
    }

    pub fn beat(&mut self, progress: u64) {
        self.beat_with(progress, false, 0);
    }

    pub fn beat_with(&mut self, progress: u64, needs_resume: bool, resume_request: u64) {
        if self.last.is_some_and(|t| t.elapsed() < HEARTBEAT_INTERVAL) {
            return;
        }
        self.last = Some(Instant::now());
        let _ = self.sender.send(Heartbeat {
            role: self.role.code(),
            needs_resume: u8::from(needs_resume),
            pid: std::process::id(),
            sent_ns: now_ns(),
            progress,
            resume_request,
            ..Heartbeat::default()
        });
    }
}

/// Sleeps in short steps until `deadline`, beating and watching for a stop; false if stopped.
pub(crate) fn sleep_until<S: Service>(
    deadline: Instant,
    ctx: &RoleContext,
    transport: &Transport<S>,
    pulse: &mut Pulse<S>,
    progress: u64,
) -> bool {
    const STEP: Duration = Duration::from_millis(20);
    loop {
        if ctx.stopping(transport) {
            return false;
        }
        pulse.beat(progress);
        let now = Instant::now();
        if now >= deadline {
            return true;
        }
        std::thread::sleep((deadline - now).min(STEP));
    }
}
