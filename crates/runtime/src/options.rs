//! The options of a multi-process run, shared by the supervisor and every role; they travel
//! to the children as command-line arguments ([`RunOptions::to_args`] / [`RunOptions::parse`]).

use std::net::SocketAddr;
use std::ops::Range;
use std::path::PathBuf;

use crate::RuntimeError;
use crate::cgroup::CpuBudget;
use crate::isolation::IsolationMode;
use crate::roles::mavlink::CameraMount;
use ipc::messages::Role;
use ipc::services::Instance;

/// How the camera paces frames.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pacing {
    /// At the sequence's frame rate, whatever the tracker does.
    Realtime,
    /// As fast as possible: the next frame once the tracker has posed the previous one.
    Lockstep,
}

/// How tracking waits for local mapping.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MappingSync {
    /// Local mapping runs beside tracking; tracking takes the newest snapshot at frame
    /// boundaries and never waits (the deployment).
    Concurrent,
    /// After each message to local mapping, tracking waits for its snapshot before the next
    /// frame: the single-process `Sequential` mode over processes (reproducible).
    Sequential,
    /// Like concurrent (tracking never waits), but local mapping's answer to a message
    /// takes effect exactly [`RunOptions::map_delay_frames`] frames after it was sent (an
    /// initial map's or a reset's one frame after), not whenever it happens to arrive: the
    /// run is reproducible as long as local mapping keeps up (a later answer is taken when it
    /// comes; local mapping runs SCHED_FIFO below the camera in this mode when the OS
    /// permits). Used to compare a disturbed run with an undisturbed one.
    Delayed,
}

/// How tracking reads the map.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MapAccess {
    /// Latest-only snapshots (the paper's double map buffer).
    DoubleBuffer,
    /// The baseline: one map behind a lock that local mapping holds for its whole step and
    /// tracking must take for every frame (ORB-SLAM's mutexed map).
    Locked,
}

macro_rules! named_enum {
    ($t:ty, $($v:path => $n:literal),+) => {
        impl $t {
            pub fn name(self) -> &'static str {
                match self { $($v => $n),+ }
            }
        }
        impl std::str::FromStr for $t {
            type Err = String;
            fn from_str(s: &str) -> Result<Self, String> {
                match s {
                    $($n => Ok($v),)+
                    other => Err(format!("unknown value `{other}` (expected one of: {})",
                        [$($n),+].join(", "))),
                }
            }
        }
    };
}

named_enum!(Pacing, Pacing::Realtime => "realtime", Pacing::Lockstep => "lockstep");
named_enum!(MappingSync, MappingSync::Concurrent => "concurrent", MappingSync::Sequential => "sequential", MappingSync::Delayed => "delayed");
named_enum!(MapAccess, MapAccess::DoubleBuffer => "double_buffer", MapAccess::Locked => "locked");

/// Everything a multi-process run is told.
#[derive(Debug, Clone, PartialEq)]
pub struct RunOptions {
    pub spec: String,
    pub calibration: Option<PathBuf>,
    pub ground_truth: Option<PathBuf>,
    pub fps: Option<f64>,
    pub frames: Option<Range<usize>>,
    pub features: Option<usize>,
    pub instance: Instance,
    /// Output folder (trajectories, report.json, the control role's pose log).
    pub out: PathBuf,
    pub pacing: Pacing,
    pub mapping: MappingSync,
    pub map_access: MapAccess,
    /// [`MappingSync::Delayed`]: frames between a message and its snapshot taking effect.
    pub map_delay_frames: usize,
    pub isolation: IsolationMode,
    /// Where the control role sends MAVLink `VISION_POSITION_ESTIMATE`; `None`: nowhere.
    pub mavlink: Option<SocketAddr>,
    /// The camera on the vehicle (`body_from_camera`), for MAVLink's NED/FRD output.
    pub camera_mount: CameraMount,
    /// Fault injection: SIGKILL each of these roles once the tracker has posed its frame
    /// (in the order given; `--kill tracker@100,local_ba@150`).
    pub kills: Vec<(Role, usize)>,
    /// The camera starts here (a restarted camera resumes after the last posed frame).
    pub start_frame: usize,
    /// The tracker and local mapping each in a cgroup with this share of one core
    /// ([`crate::cgroup`]); the camera (the sensor) and control (the flight controller's
    /// core) stay unlimited.
    pub cpu_budget: Option<CpuBudget>,
    pub quiet: bool,
}

/// Where `control` sends MAVLink by default: loopback, the usual ground-station port.
pub const DEFAULT_MAVLINK: &str = "127.0.0.1:14550";

impl RunOptions {
    pub fn new(spec: impl Into<String>, out: impl Into<PathBuf>) -> Self {
        Self {
            spec: spec.into(),
            calibration: None,
            ground_truth: None,
            fps: None,
            frames: None,
            features: None,
            instance: Instance {
                name: Instance::DEFAULT.into(),
            },
            out: out.into(),
            pacing: Pacing::Realtime,
            mapping: MappingSync::Concurrent,
            map_access: MapAccess::DoubleBuffer,
            map_delay_frames: DEFAULT_MAP_DELAY_FRAMES,
            isolation: IsolationMode::Isolated,
            mavlink: DEFAULT_MAVLINK.parse().ok(),
            camera_mount: CameraMount::default(),
            kills: Vec::new(),
            start_frame: 0,
            cpu_budget: None,
            quiet: false,
        }
    }

    pub fn to_args(&self) -> Vec<String> {
        let mut a = vec!["--spec".to_string(), self.spec.clone()];
        let mut push = |k: &str, v: String| {
            a.push(k.to_string());
            a.push(v);
        };
        if let Some(p) = &self.calibration {
            push("--calib", p.display().to_string());
        }
        if let Some(p) = &self.ground_truth {
            push("--gt", p.display().to_string());
        }
        if let Some(f) = self.fps {
            push("--fps", f.to_string());
        }
        if let Some(r) = &self.frames {
            push("--frames", format!("{}..{}", r.start, r.end));
        }
        if let Some(n) = self.features {
            push("--features", n.to_string());
        }
        push("--instance", self.instance.name.clone());
        push("--out", self.out.display().to_string());
        push("--pacing", self.pacing.name().into());
        push("--mapping", self.mapping.name().into());
        push("--map-access", self.map_access.name().into());
        push("--map-delay-frames", self.map_delay_frames.to_string());
        push("--isolation", self.isolation.name().into());
        push(
            "--mavlink",
            self.mavlink.map_or("off".into(), |a| a.to_string()),
        );
        push("--camera-mount", self.camera_mount.to_string());
        if !self.kills.is_empty() {
            let kills: Vec<String> = self
                .kills
                .iter()
                .map(|(role, frame)| format!("{}@{frame}", role.name()))
                .collect();
            push("--kill", kills.join(","));
        }
        push("--start-frame", self.start_frame.to_string());
        if let Some(budget) = self.cpu_budget {
            push("--cpu-budget", budget.to_string());
        }
        if self.quiet {
            a.push("--quiet".into());
        }
        a
    }

    /// Parses what [`RunOptions::to_args`] wrote; returns the options and the arguments it
    /// did not know (role-specific ones such as `--cores`).
    pub fn parse(args: &[String]) -> Result<(Self, Vec<(String, String)>), RuntimeError> {
        let mut o = RunOptions::new("", "");
        let mut spec = None;
        let mut rest = Vec::new();
        let mut i = 0;
        while i < args.len() {
            let key = args[i].as_str();
            if key == "--quiet" {
                o.quiet = true;
                i += 1;
                continue;
            }
            let value = args
                .get(i + 1)
                .cloned()
                .ok_or_else(|| RuntimeError::BadOption {
                    option: "arguments",
                    why: format!("`{key}` needs a value"),
                })?;
            let bad = |option: &'static str, why: String| RuntimeError::BadOption { option, why };
            match key {
                "--spec" => spec = Some(value),
                "--calib" => o.calibration = Some(value.into()),
                "--gt" => o.ground_truth = Some(value.into()),
                "--fps" => {
                    o.fps = Some(
                        value
                            .parse()
                            .map_err(|_| bad("fps", format!("`{value}` is not a number")))?,
                    )
                }
                "--frames" => {
                    let (a, b) = value
                        .split_once("..")
                        .ok_or_else(|| bad("frames", format!("`{value}`: expected START..END")))?;
                    let parse = |t: &str| {
                        t.parse::<usize>()
                            .map_err(|_| bad("frames", format!("`{t}` is not a frame index")))
                    };
                    o.frames = Some(parse(a)?..parse(b)?);
                }
                "--features" => {
                    o.features = Some(value.parse().map_err(|_| {
                        bad("features", format!("`{value}` is not a feature count"))
                    })?)
                }
                "--instance" => o.instance = Instance::new(value)?,
                "--out" => o.out = value.into(),
                "--pacing" => o.pacing = value.parse().map_err(|e| bad("pacing", e))?,
                "--mapping" => o.mapping = value.parse().map_err(|e| bad("mapping", e))?,
                "--map-access" => o.map_access = value.parse().map_err(|e| bad("map-access", e))?,
                "--map-delay-frames" => {
                    o.map_delay_frames = value.parse().map_err(|_| {
                        bad(
                            "map-delay-frames",
                            format!("`{value}` is not a frame count"),
                        )
                    })?
                }
                "--isolation" => o.isolation = value.parse().map_err(|e| bad("isolation", e))?,
                "--mavlink" => {
                    o.mavlink = if value == "off" {
                        None
                    } else {
                        Some(value.parse().map_err(|_| {
                            bad("mavlink", format!("`{value}` is not HOST:PORT or off"))
                        })?)
                    }
                }
                "--camera-mount" => {
                    o.camera_mount = value.parse().map_err(|e| bad("camera-mount", e))?
                }
                "--kill" => {
                    for kill in value.split(',') {
                        let (role, frame) = kill.split_once('@').ok_or_else(|| {
                            bad(
                                "kill",
                                format!("`{kill}`: expected ROLE@FRAME[,ROLE@FRAME…]"),
                            )
                        })?;
                        let role: Role = role.parse().map_err(|e| bad("kill", e))?;
                        let frame = frame
                            .parse()
                            .map_err(|_| bad("kill", format!("`{frame}` is not a frame index")))?;
                        o.kills.push((role, frame));
                    }
                }
                "--start-frame" => {
                    o.start_frame = value.parse().map_err(|_| {
                        bad("start-frame", format!("`{value}` is not a frame index"))
                    })?
                }
                "--cpu-budget" => {
                    o.cpu_budget = Some(value.parse().map_err(|e| bad("cpu-budget", e))?)
                }
                _ => rest.push((key.to_string(), value)),
            }
            i += 2;
        }
        o.spec = spec.ok_or_else(|| RuntimeError::BadOption {
            option: "spec",
            why: "missing".into(),
        })?;
        Ok((o, rest))
    }

    /// Opens the sequence as every role sees it (frame range applied).
    pub fn open_sequence(&self) -> Result<dataset::Sequence, RuntimeError> {
        let options = dataset::SpecOptions {
            calibration: self.calibration.clone(),
            ground_truth: self.ground_truth.clone(),
            frame_rate_hz: self.fps,
        };
        let mut sequence = synth::open_sequence(&self.spec, &options)?;
        if let Some(range) = self.frames.clone() {
            sequence = sequence.truncated(range)?;
        }
        Ok(sequence)
    }

    /// The tracker's settings for `sequence` (as `mobile run` makes them).
    pub fn tracker_settings(&self, sequence: &dataset::Sequence) -> tracker::TrackerSettings {
        let frame_rate = sequence.frame_rate_hz.unwrap_or(DEFAULT_FRAME_RATE_HZ);
        let mut settings = tracker::TrackerSettings::new(sequence.camera, frame_rate);
        if let Some(n) = self.features {
            settings.orb.n_features = n;
        }
        settings
    }

    /// The camera's frame cache ([`crate::frame_cache`]): on /dev/shm, which iceoryx2 needs
    /// anyway; removed by the supervisor at the start and the end of a run.
    pub fn frame_cache_path(&self) -> PathBuf {
        PathBuf::from("/dev/shm").join(format!("edgeslam2_{}_frames", self.instance.name))
    }

    /// The map lock file of the locked-map baseline.
    pub fn lock_path(&self) -> PathBuf {
        std::env::temp_dir().join(format!("edgeslam2_{}_map.lock", self.instance.name))
    }
}

/// [`MappingSync::Delayed`]: frames before the answer to a keyframe counts. Tracking can
/// insert a keyframe only every `1 + delay` frames. On synthetic:warehouse-loop?frames=200:
/// 6 frames lost tracking every 8 frames (ATE 2.9 m), 4 lost 12 % of the frames (local_ba
/// before d2219fc); 1 and 2 frames are shorter than the slower steps (up to 42 and 51 ms at
/// d2219fc), so two runs differ (ATE 0.074/0.086 m, 0.035/0.036 m); 3: identical runs.
pub const DEFAULT_MAP_DELAY_FRAMES: usize = 3;

/// Frame rate assumed for sequences that do not say (as `mobile run` does).
pub const DEFAULT_FRAME_RATE_HZ: f64 = 30.0;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn options_survive_the_command_line() {
        let mut o = RunOptions::new("synthetic:warehouse-loop?frames=50", "/tmp/out");
        o.frames = Some(3..40);
        o.features = Some(800);
        o.fps = Some(20.0);
        o.pacing = Pacing::Lockstep;
        o.mapping = MappingSync::Sequential;
        o.map_access = MapAccess::Locked;
        o.map_delay_frames = 9;
        o.isolation = IsolationMode::Shared;
        o.mavlink = None;
        o.camera_mount = "2,-30,5,0.1,0,0.05".parse().unwrap();
        o.kills = vec![(Role::Tracker, 77), (Role::LocalBa, 127)];
        o.start_frame = 5;
        o.cpu_budget = Some(CpuBudget::new(0.3).unwrap());
        o.quiet = true;
        o.instance = Instance::new("t1").unwrap();
        let mut args = o.to_args();
        args.extend(["--cores".to_string(), "1".to_string()]);
        let (back, rest) = RunOptions::parse(&args).unwrap();
        assert_eq!(back, o);
        assert_eq!(rest, vec![("--cores".to_string(), "1".to_string())]);
        assert!(RunOptions::parse(&["--pacing".into(), "fast".into()]).is_err());
        assert!(RunOptions::parse(&["--spec".into()]).is_err());
        let kill =
            |v: &str| RunOptions::parse(&["--spec".into(), "s".into(), "--kill".into(), v.into()]);
        assert_eq!(kill("camera@3").unwrap().0.kills, vec![(Role::Camera, 3)]);
        assert!(kill("camera@3,").is_err());
        assert!(kill("camera").is_err());
        assert!(Instance::new("a/b").is_err());
        let budget = |v: &str| {
            RunOptions::parse(&["--spec".into(), "s".into(), "--cpu-budget".into(), v.into()])
        };
        assert_eq!(
            budget("0.25").unwrap().0.cpu_budget,
            CpuBudget::new(0.25).ok()
        );
        assert!(budget("2").is_err());
    }
}
