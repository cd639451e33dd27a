//! CPU budgets (issue 27 item 4, the constrained-core study): a role runs in a cgroup whose
//! CPU bandwidth is `budget × period` per period, so that a desktop core behaves like a
//! smaller one (a quarter of a core: `--cpu-budget 0.25`).
//!
//! * cgroup v1 (`cpu` controller: `cpu.cfs_quota_us` / `cpu.cfs_period_us`) and, when the
//!   kernel has real-time group scheduling (`cpu.rt_runtime_us`), the same budget for
//!   SCHED_FIFO threads: CFS bandwidth control does not throttle real-time tasks, and the
//!   tracker runs SCHED_FIFO in the isolated layout.
//! * cgroup v2 (`cpu.max`): throttles SCHED_OTHER tasks only, so a budgeted role must run
//!   SCHED_OTHER there ([`CpuCgroup::limits_fifo`] says which).
//!
//! The period is as short as the kernel allows, on purpose: a quota lets a role run at full
//! speed until the quota is spent, then stops it for the rest of the period. With the
//! kernel's default 100 ms, a quarter budget runs 25 ms and stops 75 ms — two or three 30 Hz
//! frames stall in a burst — and any work shorter than the quota is not slowed at all (a
//! 3.5 ms frame under 0.5 of a 10 ms period ran as fast as unconstrained, measured). A slower
//! core slows every frame. So the quota is the kernel's minimum, 1 ms ([`MIN_QUOTA_US`]), and
//! the period `1 ms / budget` (2 ms at 0.5, 5 ms at 0.2, 10 ms at 0.1): a role waits at most
//! `(1 − budget) / budget` ms at a time (4 ms at 0.2, an eighth of a frame period) and work of
//! `w` ms takes about `w / budget`.
//!
//! Groups are created under this process's own cgroup, named after the creating process
//! (`edgeslam2-budget-<pid>-<role>`), and removed on drop (their processes moved back to the
//! parent first); groups of a dead creator are removed by [`remove_stale`].

use std::path::{Path, PathBuf};

use serde_json::{Value, json};

use crate::RuntimeError;

/// The smallest quota (and period) the kernel accepts (`min_cfs_quota_period`, 1 ms); every
/// budget's quota (see the module doc for why).
pub const MIN_QUOTA_US: u64 = 1_000;
/// The largest period the kernel accepts (1 s).
pub const MAX_PERIOD_US: u64 = 1_000_000;
/// Tries (50 ms apart) to give a new group its real-time runtime.
const RT_RUNTIME_TRIES: u32 = 60;
/// Prefix of the groups this module creates.
pub const GROUP_PREFIX: &str = "edgeslam2-budget-";

/// A share of one core, in (0, 1].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CpuBudget(f64);

impl CpuBudget {
    /// The smallest budget the kernel's limits allow (1 ms per 1 s).
    pub const MIN: f64 = MIN_QUOTA_US as f64 / MAX_PERIOD_US as f64;

    pub fn new(fraction: f64) -> Result<Self, String> {
        if !(fraction.is_finite() && (Self::MIN..=1.0).contains(&fraction)) {
            return Err(format!(
                "{fraction} is not a share of one core in [{}, 1]",
                Self::MIN
            ));
        }
        Ok(Self(fraction))
    }

    pub fn fraction(self) -> f64 {
        self.0
    }

    /// Quota and period for this budget: [`MIN_QUOTA_US`] per `MIN_QUOTA_US / budget`, the
    /// shortest period the kernel accepts for it.
    pub fn quota(self) -> Quota {
        let period_us =
            ((MIN_QUOTA_US as f64 / self.0).round() as u64).clamp(MIN_QUOTA_US, MAX_PERIOD_US);
        let quota_us = ((self.0 * period_us as f64).round() as u64).clamp(MIN_QUOTA_US, period_us);
        Quota {
            quota_us,
            period_us,
        }
    }
}

impl std::str::FromStr for CpuBudget {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let fraction: f64 = s
            .parse()
            .map_err(|_| format!("`{s}` is not a number (a share of one core, e.g. 0.25)"))?;
        Self::new(fraction)
    }
}

impl std::fmt::Display for CpuBudget {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}", self.0)
    }
}

/// CPU time allowed per period, in microseconds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Quota {
    pub quota_us: u64,
    pub period_us: u64,
}

/// Which cgroup interface carries the budget.
#[derive(Debug, Clone, PartialEq, Eq)]
enum Hierarchy {
    /// v1 `cpu` controller mounted at `mount`; `own` is this process's group in it.
    V1 { mount: PathBuf, own: PathBuf },
    /// v2 unified hierarchy at `mount`.
    V2 { mount: PathBuf, own: PathBuf },
}

impl Hierarchy {
    fn name(&self) -> &'static str {
        match self {
            Self::V1 { .. } => "cgroup v1 cpu (cfs_quota_us/cfs_period_us)",
            Self::V2 { .. } => "cgroup v2 (cpu.max)",
        }
    }

    /// Where this process's own group is (new groups go under it).
    fn parent(&self) -> PathBuf {
        match self {
            Self::V1 { mount, own } | Self::V2 { mount, own } => join_relative(mount, own),
        }
    }
}

fn join_relative(mount: &Path, group: &Path) -> PathBuf {
    mount.join(group.strip_prefix("/").unwrap_or(group))
}

/// This process's group per hierarchy, from `/proc/self/cgroup` text: (v1 cpu group, v2 group).
fn own_groups(text: &str) -> (Option<PathBuf>, Option<PathBuf>) {
    let mut v1 = None;
    let mut v2 = None;
    for line in text.lines() {
        let mut fields = line.splitn(3, ':');
        let (Some(_), Some(controllers), Some(path)) =
            (fields.next(), fields.next(), fields.next())
        else {
            continue;
        };
        if controllers.is_empty() {
            v2 = Some(PathBuf::from(path));
        } else if controllers.split(',').any(|c| c == "cpu") {
            v1 = Some(PathBuf::from(path));
        }
    }
    (v1, v2)
}

const CGROUP_MOUNT: &str = "/sys/fs/cgroup";

fn detect() -> Result<Hierarchy, RuntimeError> {
    let text = std::fs::read_to_string("/proc/self/cgroup").map_err(|source| RuntimeError::Io {
        path: "/proc/self/cgroup".into(),
        source,
    })?;
    let (v1, v2) = own_groups(&text);
    let root = Path::new(CGROUP_MOUNT);
    if let Some(own) = v1 {
        for name in ["cpu", "cpu,cpuacct", "cpuacct,cpu"] {
            let mount = root.join(name);
            if mount.join("cpu.cfs_quota_us").exists() {
                return Ok(Hierarchy::V1 { mount, own });
            }
        }
    }
    if let Some(own) = v2 {
        for mount in [root.to_path_buf(), root.join("unified")] {
            let controllers =
                std::fs::read_to_string(mount.join("cgroup.controllers")).unwrap_or_default();
            if controllers.split_whitespace().any(|c| c == "cpu") {
                return Ok(Hierarchy::V2 { mount, own });
            }
        }
    }
    Err(RuntimeError::Budget(format!(
        "no cgroup CPU controller: neither a v1 `cpu` controller under {CGROUP_MOUNT} \
         (cpu.cfs_quota_us) nor `cpu` in a v2 cgroup.controllers; --cpu-budget needs one \
         (and root to create groups)"
    )))
}

fn write(path: &Path, value: &str) -> Result<(), RuntimeError> {
    std::fs::write(path, value).map_err(|source| RuntimeError::Io {
        path: path.to_path_buf(),
        source,
    })
}

/// A cgroup with a CPU budget, removed on drop.
#[derive(Debug)]
pub struct CpuCgroup {
    dir: PathBuf,
    parent: PathBuf,
    hierarchy: Hierarchy,
    pub budget: CpuBudget,
    pub quota: Quota,
    /// SCHED_FIFO threads in the group are held to the budget too (v1 with real-time group
    /// scheduling). Otherwise a real-time thread would escape it: budgeted roles must then run
    /// SCHED_OTHER.
    pub limits_fifo: bool,
}

impl CpuCgroup {
    /// Creates `edgeslam2-budget-<pid>-<name>` under this process's group. `fifo`: the group
    /// will hold SCHED_FIFO threads (v1 gives it the budget as real-time runtime as well; a
    /// group without real-time runtime cannot take a SCHED_FIFO thread at all).
    pub fn create(name: &str, budget: CpuBudget, fifo: bool) -> Result<Self, RuntimeError> {
        let hierarchy = detect()?;
        // A killed run (SIGKILL, or SIGTERM in-process) could not remove its groups.
        match remove_stale() {
            Ok(0) => {}
            Ok(n) => eprintln!("cpu budget: removed {n} group(s) of a killed run"),
            Err(e) => eprintln!("cpu budget: {e}"),
        }
        let parent = hierarchy.parent();
        let dir = parent.join(format!("{GROUP_PREFIX}{}-{name}", std::process::id()));
        let quota = budget.quota();
        if let Err(source) = std::fs::create_dir(&dir)
            && source.kind() != std::io::ErrorKind::AlreadyExists
        {
            let why = if source.kind() == std::io::ErrorKind::PermissionDenied {
                " (creating cgroups needs root)"
            } else {
                ""
            };
            return Err(RuntimeError::Budget(format!(
                "creating {}: {source}{why}",
                dir.display()
            )));
        }
        // From here on the group exists: dropping `group` removes it on any error below.
        let mut group = Self {
            dir,
            parent,
            hierarchy,
            budget,
            quota,
            limits_fifo: false,
        };
        match &group.hierarchy {
            Hierarchy::V1 { .. } => {
                write(
                    &group.dir.join("cpu.cfs_period_us"),
                    &quota.period_us.to_string(),
                )?;
                write(
                    &group.dir.join("cpu.cfs_quota_us"),
                    &quota.quota_us.to_string(),
                )?;
                let rt_runtime = group.dir.join("cpu.rt_runtime_us");
                if fifo && rt_runtime.exists() {
                    write(
                        &group.dir.join("cpu.rt_period_us"),
                        &quota.period_us.to_string(),
                    )?;
                    // A group just removed (the previous run's) keeps its real-time share
                    // until the kernel frees it, a moment later (seen: EINVAL for 0.6 right
                    // after a 0.7 run): retry for a while before giving up.
                    let mut tries = 0;
                    while let Err(e) = write(&rt_runtime, &quota.quota_us.to_string()) {
                        tries += 1;
                        if tries >= RT_RUNTIME_TRIES {
                            return Err(RuntimeError::Budget(format!(
                                "{e}: the parent group has too little real-time runtime left for {} of a core",
                                budget.0
                            )));
                        }
                        std::thread::sleep(std::time::Duration::from_millis(50));
                    }
                    group.limits_fifo = true;
                }
            }
            Hierarchy::V2 { .. } => {
                // The controller must be on for the parent's children (the root always may).
                let subtree = group.parent.join("cgroup.subtree_control");
                let enabled = std::fs::read_to_string(&subtree).unwrap_or_default();
                if !enabled.split_whitespace().any(|c| c == "cpu") {
                    write(&subtree, "+cpu")?;
                }
                write(
                    &group.dir.join("cpu.max"),
                    &format!("{} {}", quota.quota_us, quota.period_us),
                )?;
            }
        }
        Ok(group)
    }

    pub fn path(&self) -> &Path {
        &self.dir
    }

    /// Moves process `pid` (all its threads) into the group.
    pub fn add_process(&self, pid: u32) -> Result<(), RuntimeError> {
        write(&self.dir.join("cgroup.procs"), &pid.to_string())
    }

    /// Processes in the group now.
    pub fn processes(&self) -> Vec<u32> {
        procs_of(&self.dir)
    }

    /// The kernel's throttling counters (`cpu.stat`: periods, throttled periods, time).
    pub fn stat(&self) -> Value {
        let text = std::fs::read_to_string(self.dir.join("cpu.stat")).unwrap_or_default();
        let mut map = serde_json::Map::new();
        for line in text.lines() {
            if let Some((key, value)) = line.split_once(' ')
                && let Ok(v) = value.trim().parse::<u64>()
            {
                map.insert(key.to_string(), json!(v));
            }
        }
        Value::Object(map)
    }

    pub fn to_json(&self) -> Value {
        json!({
            "group": self.dir.display().to_string(),
            "interface": self.hierarchy.name(),
            "budget": self.budget.0,
            "quota_us": self.quota.quota_us,
            "period_us": self.quota.period_us,
            "limits_sched_fifo": self.limits_fifo,
            "cpu_stat": self.stat(),
        })
    }
}

fn procs_of(dir: &Path) -> Vec<u32> {
    std::fs::read_to_string(dir.join("cgroup.procs"))
        .unwrap_or_default()
        .lines()
        .filter_map(|l| l.trim().parse().ok())
        .collect()
}

/// Moves what is left in `dir` to `parent` and removes `dir` (a few tries: a process just
/// moved can keep the group busy for a moment).
fn remove_group(dir: &Path, parent: &Path) -> std::io::Result<()> {
    let mut last = Ok(());
    for _ in 0..50 {
        for pid in procs_of(dir) {
            let _ = std::fs::write(parent.join("cgroup.procs"), pid.to_string());
        }
        last = std::fs::remove_dir(dir);
        match &last {
            Ok(()) => return Ok(()),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
            Err(_) => std::thread::sleep(std::time::Duration::from_millis(10)),
        }
    }
    last
}

impl Drop for CpuCgroup {
    fn drop(&mut self) {
        if let Err(e) = remove_group(&self.dir, &self.parent) {
            eprintln!("cpu budget: could not remove {}: {e}", self.dir.display());
        }
    }
}

/// Removes groups left by a creator that no longer runs (a SIGKILLed supervisor); returns how
/// many. Nothing to do (Ok(0)) without a cgroup CPU controller.
pub fn remove_stale() -> Result<usize, RuntimeError> {
    let Ok(hierarchy) = detect() else {
        return Ok(0);
    };
    let parent = hierarchy.parent();
    let Ok(entries) = std::fs::read_dir(&parent) else {
        return Ok(0);
    };
    let mut removed = 0;
    for entry in entries.flatten() {
        let name = entry.file_name();
        let Some(owner) = name
            .to_str()
            .and_then(|n| n.strip_prefix(GROUP_PREFIX))
            .and_then(|rest| rest.split('-').next())
            .and_then(|pid| pid.parse::<u32>().ok())
        else {
            continue;
        };
        if Path::new(&format!("/proc/{owner}")).exists() {
            continue;
        }
        remove_group(&entry.path(), &parent).map_err(|source| RuntimeError::Io {
            path: entry.path(),
            source,
        })?;
        removed += 1;
    }
    Ok(removed)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn budgets_become_quotas_the_kernel_accepts() {
        let q = |f: f64| CpuBudget::new(f).unwrap().quota();
        assert_eq!(
            q(0.25),
            Quota {
                quota_us: 1_000,
                period_us: 4_000
            }
        );
        assert_eq!(
            q(1.0),
            Quota {
                quota_us: 1_000,
                period_us: 1_000
            }
        );
        assert_eq!(q(0.1).period_us, 10_000);
        assert_eq!(q(0.15).period_us, 6_667);
        assert_eq!(q(CpuBudget::MIN).period_us, MAX_PERIOD_US);
        for f in [0.001, 0.0333, 0.15, 0.3, 0.5, 0.77] {
            let quota = q(f);
            assert!(quota.quota_us >= MIN_QUOTA_US && quota.quota_us <= quota.period_us);
            assert!(quota.period_us <= MAX_PERIOD_US);
            let share = quota.quota_us as f64 / quota.period_us as f64;
            assert!(
                (share - f).abs() <= 0.5 / quota.period_us as f64 + 1e-12,
                "{f}"
            );
        }
        for bad in ["0", "-0.5", "1.5", "nan", "inf", "x", "0.0001"] {
            assert!(bad.parse::<CpuBudget>().is_err(), "{bad}");
        }
        assert_eq!("0.3".parse::<CpuBudget>().unwrap().fraction(), 0.3);
    }

    #[test]
    fn the_own_group_is_read_per_hierarchy() {
        let text = "12:cpu,cpuacct:/user.slice\n4:memory:/x\n0::/init.scope\n";
        assert_eq!(
            own_groups(text),
            (Some("/user.slice".into()), Some("/init.scope".into()))
        );
        assert_eq!(own_groups("0::/\n"), (None, Some("/".into())));
        assert_eq!(
            join_relative(Path::new("/sys/fs/cgroup/cpu"), Path::new("/")),
            PathBuf::from("/sys/fs/cgroup/cpu/")
        );
    }
}
