//! Core isolation (the paper's resource isolation, §III-D, emulating the Zynq layout of
//! §III-A): the tracker gets one core to itself and real-time priority; every other role is
//! kept off that core. Affinity and scheduling are set with `sched_setaffinity` /
//! `sched_setscheduler` and read back from the kernel, so what is reported is what applies.

use serde_json::{Value, json};

use crate::RuntimeError;
use ipc::messages::Role;

/// SCHED_FIFO priority of the tracker: above every normal task, below the kernel's own
/// real-time threads (migration, watchdog run at 99) and threaded interrupts (50).
pub const TRACKER_FIFO_PRIORITY: i32 = 40;

/// SCHED_FIFO priority of the camera's publishing thread in the isolated layout: a sensor
/// driver that must publish on time even when the shared cores are saturated (measured here:
/// at normal priority, frames went out up to 270 ms late under a full load). Its reader
/// thread (decoding, rendering) stays at normal priority.
pub const CAMERA_FIFO_PRIORITY: i32 = 30;

/// SCHED_FIFO priority of local mapping in [`crate::MappingSync::Delayed`] runs: below the
/// camera, so frames still go out on time, above the normal tasks sharing its core.
pub const LOCAL_BA_FIFO_PRIORITY: i32 = 20;

/// SCHED_FIFO priority of the tracker's map link thread when local mapping runs SCHED_FIFO:
/// above local mapping (it must not wait for a whole step), below the camera.
pub const MAP_LINK_FIFO_PRIORITY: i32 = 25;

/// How the roles are placed on cores.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum IsolationMode {
    /// Tracker alone on one core with SCHED_FIFO; the others on the remaining cores.
    Isolated,
    /// Every role on every core, normal scheduling (the baseline).
    Shared,
}

impl IsolationMode {
    pub fn name(self) -> &'static str {
        match self {
            Self::Isolated => "isolated",
            Self::Shared => "shared",
        }
    }
}

impl std::str::FromStr for IsolationMode {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "isolated" => Ok(Self::Isolated),
            "shared" => Ok(Self::Shared),
            other => Err(format!("unknown isolation `{other}` (isolated, shared)")),
        }
    }
}

/// Where each role should run.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct IsolationPlan {
    pub mode: IsolationMode,
    /// The cores this process may use (discovered at run time).
    pub available: Vec<usize>,
    pub tracker_cores: Vec<usize>,
    pub other_cores: Vec<usize>,
    /// `Some(priority)` when the tracker should run SCHED_FIFO.
    pub tracker_fifo: Option<i32>,
    /// `Some(priority)` when the camera's publishing thread should run SCHED_FIFO.
    pub camera_fifo: Option<i32>,
    /// Why the plan is not what the mode asked for (one core only, …).
    pub note: Option<String>,
}

impl IsolationPlan {
    /// The plan for this machine: on `n` cores the tracker takes the first, the others share
    /// the remaining `n − 1` (on 2 cores: tracker core 0, everything else core 1).
    pub fn for_this_machine(mode: IsolationMode) -> Result<Self, RuntimeError> {
        Ok(Self::for_cores(mode, allowed_cores(0)?))
    }

    pub fn for_cores(mode: IsolationMode, available: Vec<usize>) -> Self {
        match mode {
            IsolationMode::Shared => Self {
                mode,
                tracker_cores: available.clone(),
                other_cores: available.clone(),
                available,
                tracker_fifo: None,
                camera_fifo: None,
                note: None,
            },
            IsolationMode::Isolated if available.len() < 2 => Self {
                mode,
                tracker_cores: available.clone(),
                other_cores: available.clone(),
                available,
                tracker_fifo: Some(TRACKER_FIFO_PRIORITY),
                camera_fifo: Some(CAMERA_FIFO_PRIORITY),
                note: Some("one core only: the tracker cannot have a core to itself".into()),
            },
            IsolationMode::Isolated => Self {
                mode,
                tracker_cores: available[..1].to_vec(),
                other_cores: available[1..].to_vec(),
                available,
                tracker_fifo: Some(TRACKER_FIFO_PRIORITY),
                camera_fifo: Some(CAMERA_FIFO_PRIORITY),
                note: None,
            },
        }
    }

    pub fn cores_for(&self, role: Role) -> &[usize] {
        match role {
            Role::Tracker => &self.tracker_cores,
            _ => &self.other_cores,
        }
    }

    pub fn fifo_for(&self, role: Role) -> Option<i32> {
        match role {
            Role::Tracker => self.tracker_fifo,
            Role::Camera => self.camera_fifo,
            _ => None,
        }
    }

    pub fn to_json(&self) -> Value {
        json!({
            "mode": self.mode.name(),
            "available_cores": self.available,
            "tracker_cores": self.tracker_cores,
            "other_cores": self.other_cores,
            "tracker_policy": if self.tracker_fifo.is_some() { "SCHED_FIFO" } else { "SCHED_OTHER" },
            "tracker_priority": self.tracker_fifo,
            "camera_priority": self.camera_fifo,
            "note": self.note,
        })
    }
}

/// Affinity and scheduling as the kernel reports them for one thread or process.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Applied {
    pub cores: Vec<usize>,
    pub policy: &'static str,
    pub priority: i32,
    /// What could not be applied, and why (e.g. SCHED_FIFO refused without CAP_SYS_NICE).
    pub errors: Vec<String>,
}

impl Applied {
    pub fn to_json(&self) -> Value {
        json!({
            "cores": self.cores,
            "policy": self.policy,
            "priority": self.priority,
            "errors": self.errors,
        })
    }
}

/// Cores `pid` may run on (0: the calling thread).
pub fn allowed_cores(pid: i32) -> Result<Vec<usize>, RuntimeError> {
    // SAFETY: `set` is a plain bit set the kernel fills; the size passed is its size.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        if libc::sched_getaffinity(pid, std::mem::size_of::<libc::cpu_set_t>(), &mut set) != 0 {
            return Err(RuntimeError::os(format!("sched_getaffinity({pid})")));
        }
        Ok((0..libc::CPU_SETSIZE as usize)
            .filter(|&c| libc::CPU_ISSET(c, &set))
            .collect())
    }
}

fn set_affinity(pid: i32, cores: &[usize]) -> Result<(), RuntimeError> {
    // SAFETY: as above; CPU_SET only touches bits below CPU_SETSIZE (checked).
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        for &c in cores {
            if c >= libc::CPU_SETSIZE as usize {
                return Err(RuntimeError::BadOption {
                    option: "cores",
                    why: format!("core {c} is beyond CPU_SETSIZE"),
                });
            }
            libc::CPU_SET(c, &mut set);
        }
        if libc::sched_setaffinity(pid, std::mem::size_of::<libc::cpu_set_t>(), &set) != 0 {
            return Err(RuntimeError::os(format!(
                "sched_setaffinity({pid}, {cores:?})"
            )));
        }
    }
    Ok(())
}

fn set_scheduler(pid: i32, fifo: Option<i32>) -> Result<(), RuntimeError> {
    let (policy, priority) = match fifo {
        Some(p) => (libc::SCHED_FIFO, p),
        None => (libc::SCHED_OTHER, 0),
    };
    let param = libc::sched_param {
        sched_priority: priority,
    };
    // SAFETY: `param` is a valid sched_param.
    if unsafe { libc::sched_setscheduler(pid, policy, &param) } != 0 {
        return Err(RuntimeError::os(format!(
            "sched_setscheduler({pid}, {}, {priority})",
            if fifo.is_some() {
                "SCHED_FIFO"
            } else {
                "SCHED_OTHER"
            }
        )));
    }
    Ok(())
}

/// The scheduling policy and priority of `pid` (0: the calling thread).
pub fn scheduler_of(pid: i32) -> (&'static str, i32) {
    // SAFETY: plain queries; `param` is valid for writing.
    unsafe {
        let policy = libc::sched_getscheduler(pid);
        let mut param = libc::sched_param { sched_priority: 0 };
        libc::sched_getparam(pid, &mut param);
        let name = match policy {
            libc::SCHED_FIFO => "SCHED_FIFO",
            libc::SCHED_RR => "SCHED_RR",
            libc::SCHED_OTHER => "SCHED_OTHER",
            libc::SCHED_BATCH => "SCHED_BATCH",
            libc::SCHED_IDLE => "SCHED_IDLE",
            _ => "unknown",
        };
        (name, param.sched_priority)
    }
}

/// What the kernel says about `pid` now.
pub fn read_back(pid: i32) -> Applied {
    let (policy, priority) = scheduler_of(pid);
    let (cores, errors) = match allowed_cores(pid) {
        Ok(c) => (c, Vec::new()),
        Err(e) => (Vec::new(), vec![e.to_string()]),
    };
    Applied {
        cores,
        policy,
        priority,
        errors,
    }
}

/// Pins the calling thread to `cores` (threads it starts afterwards inherit it) and sets its
/// scheduling: SCHED_FIFO at `fifo` when given, else SCHED_OTHER. Failures are collected, not
/// fatal: the role runs anyway and the report says what did not apply.
pub fn apply_to_current_thread(cores: Option<&[usize]>, fifo: Option<i32>) -> Applied {
    let mut errors = Vec::new();
    if let Some(cores) = cores
        && !cores.is_empty()
        && let Err(e) = set_affinity(0, cores)
    {
        errors.push(e.to_string());
    }
    let (current, _) = scheduler_of(0);
    if (fifo.is_some() || current != "SCHED_OTHER")
        && let Err(e) = set_scheduler(0, fifo)
    {
        errors.push(e.to_string());
    }
    let mut applied = read_back(0);
    applied.errors.extend(errors);
    applied
}

/// [`apply_to_current_thread`] for every thread the process has now (a spare activated
/// late: its sequence reader and thread pools started before it knew its placement).
pub fn apply_to_process(cores: Option<&[usize]>, fifo: Option<i32>) -> Applied {
    let mut applied = apply_to_current_thread(cores, fifo);
    let Ok(tasks) = std::fs::read_dir("/proc/self/task") else {
        return applied;
    };
    // SAFETY: gettid(2) has no preconditions.
    let me = unsafe { libc::gettid() };
    for tid in tasks
        .flatten()
        .filter_map(|e| e.file_name().to_str().and_then(|s| s.parse::<i32>().ok()))
        .filter(|&tid| tid != me)
    {
        if let Some(cores) = cores
            && !cores.is_empty()
            && let Err(e) = set_affinity(tid, cores)
        {
            applied.errors.push(e.to_string());
        }
        if (fifo.is_some() || scheduler_of(tid).0 != "SCHED_OTHER")
            && let Err(e) = set_scheduler(tid, fifo)
        {
            applied.errors.push(e.to_string());
        }
    }
    applied
}

/// Parses a core list like `0`, `1-3` or `0,2,4-5`.
pub fn parse_cores(text: &str) -> Result<Vec<usize>, String> {
    let mut cores = Vec::new();
    for part in text.split(',').filter(|p| !p.is_empty()) {
        let bad = || format!("`{part}` is not a core or a range of cores");
        match part.split_once('-') {
            Some((a, b)) => {
                let a: usize = a.parse().map_err(|_| bad())?;
                let b: usize = b.parse().map_err(|_| bad())?;
                if a > b {
                    return Err(bad());
                }
                cores.extend(a..=b);
            }
            None => cores.push(part.parse().map_err(|_| bad())?),
        }
    }
    cores.sort_unstable();
    cores.dedup();
    Ok(cores)
}

pub fn format_cores(cores: &[usize]) -> String {
    cores
        .iter()
        .map(|c| c.to_string())
        .collect::<Vec<_>>()
        .join(",")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plans_put_the_tracker_alone_on_the_first_core() {
        let plan = IsolationPlan::for_cores(IsolationMode::Isolated, vec![0, 1]);
        assert_eq!(plan.cores_for(Role::Tracker), &[0]);
        assert_eq!(plan.cores_for(Role::LocalBa), &[1]);
        assert_eq!(plan.fifo_for(Role::Tracker), Some(TRACKER_FIFO_PRIORITY));
        assert_eq!(plan.fifo_for(Role::Camera), Some(CAMERA_FIFO_PRIORITY));
        assert_eq!(plan.fifo_for(Role::LocalBa), None);
        let plan = IsolationPlan::for_cores(IsolationMode::Isolated, vec![0, 1, 2, 3]);
        assert_eq!(plan.cores_for(Role::Control), &[1, 2, 3]);
        let plan = IsolationPlan::for_cores(IsolationMode::Isolated, vec![3]);
        assert!(plan.note.is_some());
        let plan = IsolationPlan::for_cores(IsolationMode::Shared, vec![0, 1]);
        assert_eq!(plan.cores_for(Role::Tracker), &[0, 1]);
        assert_eq!(plan.fifo_for(Role::Tracker), None);
        assert_eq!(plan.fifo_for(Role::Camera), None);
    }

    #[test]
    fn core_lists_parse() {
        assert_eq!(parse_cores("0").unwrap(), vec![0]);
        assert_eq!(parse_cores("2-4,0").unwrap(), vec![0, 2, 3, 4]);
        assert!(parse_cores("3-1").is_err());
        assert!(parse_cores("x").is_err());
        assert_eq!(format_cores(&[0, 2]), "0,2");
    }

    #[test]
    fn a_thread_can_be_pinned_and_reads_back_its_affinity() {
        let available = allowed_cores(0).unwrap();
        let last = *available.last().unwrap();
        let applied = std::thread::spawn(move || apply_to_current_thread(Some(&[last]), None))
            .join()
            .unwrap();
        assert_eq!(applied.cores, vec![last]);
        assert_eq!(applied.policy, "SCHED_OTHER");
        assert!(applied.errors.is_empty(), "{:?}", applied.errors);
    }
}
