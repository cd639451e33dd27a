//! Render frame time of the viewer on the software path (egui's UI pass, tessellation and the
//! CPU rasteriser: no GPU), with 100 k map points by default.
//!
//! `cargo run --release -p viewer --example frame_time -- [POINTS] [FRAMES] [WIDTHxHEIGHT]`
//! prints the median and p95 of each stage over the frames, the camera turning every frame (so
//! nothing is reused between frames but the font atlas), in wall time and in the thread's CPU
//! time (on a shared machine the wall time includes other processes' turns).

use std::time::Duration;

/// CPU time of the calling thread (the machine is shared: wall time counts other processes' turns).
fn thread_cpu_time() -> Duration {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes one timespec into the pointer given.
    let ok = unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) } == 0;
    if ok {
        Duration::new(ts.tv_sec as u64, ts.tv_nsec as u32)
    } else {
        Duration::ZERO
    }
}

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use viewer::model::{AgentId, AgentRun, Keyframe, RunData, StampedPose};
use viewer::source::StaticSource;
use viewer::{Headless, ViewerApp};

/// Deterministic pseudo-random numbers in [0, 1) (xorshift64*).
struct Random(u64);

impl Random {
    fn next(&mut self) -> f64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        (self.0.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// A run around a 20 m × 12 m room: a loop of `frames` poses, a keyframe every 10, points on
/// the walls, floor and shelves.
fn synthetic_run(points: usize, frames: usize) -> RunData {
    let mut random = Random(0x9e37_79b9_7f4a_7c15);
    let mut agent = AgentRun::new(AgentId(0));
    for i in 0..frames {
        let t = i as f64 / 30.0;
        let angle = i as f64 / frames as f64 * std::f64::consts::TAU;
        let position = Vector3::new(7.0 * angle.cos(), 0.0, 4.0 * angle.sin());
        // Looking along the direction of travel (camera z forward, y down: world y is down).
        let heading = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), -angle);
        let pose = Isometry3::from_parts(Translation3::from(position), heading);
        agent.estimate.push(StampedPose {
            timestamp_s: t,
            world_from_camera: pose,
        });
        let wobble = Translation3::new(0.05 * (angle * 3.0).sin(), 0.02, 0.0);
        agent.ground_truth.push(StampedPose {
            timestamp_s: t,
            world_from_camera: Isometry3::from_parts(
                wobble * Translation3::from(position),
                heading,
            ),
        });
        agent.latency_ms.push((t, 8.0 + 4.0 * random.next()));
        agent.states.push((t, "tracking".into(), 300));
        if i % 10 == 0 {
            agent.keyframes.push(Keyframe {
                created_s: t,
                world_from_camera: pose,
            });
        }
    }
    agent.final_at_s = (frames - 1) as f64 / 30.0;
    agent.final_keyframes = agent
        .keyframes
        .iter()
        .map(|k| k.world_from_camera)
        .collect();
    agent.points = (0..points)
        .map(|_| {
            let (u, v, w) = (random.next(), random.next(), random.next());
            match (random.next() * 3.0) as u32 {
                0 => Point3::new(-10.0 + 20.0 * u, -3.0 * v, if w < 0.5 { -6.0 } else { 6.0 }),
                1 => Point3::new(
                    if w < 0.5 { -10.0 } else { 10.0 },
                    -3.0 * v,
                    -6.0 + 12.0 * u,
                ),
                _ => Point3::new(-10.0 + 20.0 * u, 0.3 * (w - 0.5), -6.0 + 12.0 * v),
            }
        })
        .collect();
    let mut data = RunData::empty("synthetic room");
    data.agents.push(agent);
    data
}

fn percentile(sorted: &[Duration], p: f64) -> f64 {
    let rank = ((sorted.len() - 1) as f64 * p / 100.0).round() as usize;
    sorted[rank].as_secs_f64() * 1e3
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let points: usize = args.first().and_then(|a| a.parse().ok()).unwrap_or(100_000);
    let frames: usize = args.get(1).and_then(|a| a.parse().ok()).unwrap_or(60);
    let (width, height) = args
        .get(2)
        .and_then(|s| s.split_once('x'))
        .and_then(|(w, h)| Some((w.parse().ok()?, h.parse().ok()?)))
        .unwrap_or((1280usize, 800usize));
    let data = synthetic_run(points, 1800);
    let mut app = ViewerApp::new(Box::new(StaticSource {
        description: "frame-time bench".into(),
        data,
    }));
    let mut headless = Headless::new(width, height, 1.0);
    for _ in 0..3 {
        headless.frame(|ui| app.ui(ui));
    }
    let mut times = Vec::with_capacity(frames);
    let mut cpu = Vec::with_capacity(frames);
    for _ in 0..frames {
        app.orbit_mut().yaw += 0.02;
        let cpu_before = thread_cpu_time();
        let (_, time) = headless.frame(|ui| app.ui(ui));
        cpu.push(thread_cpu_time() - cpu_before);
        times.push(time);
    }
    println!(
        "viewer frame time, software path: {points} map points, 1800 poses, 180 keyframes, {width}x{height}, {frames} frames"
    );
    let stage = |name: &str, f: &dyn Fn(&viewer::software::FrameTime) -> Duration| {
        let mut sorted: Vec<Duration> = times.iter().map(f).collect();
        sorted.sort();
        println!(
            "  {name:<28} median {:7.2} ms   p95 {:7.2} ms",
            percentile(&sorted, 50.0),
            percentile(&sorted, 95.0)
        );
        percentile(&sorted, 50.0)
    };
    stage("ui pass (egui layout)", &|t| t.ui);
    stage("tessellation", &|t| t.tessellate);
    stage("rasterisation (CPU)", &|t| t.rasterise);
    let ui_and_tessellation = stage("ui + tessellation", &|t| t.ui + t.tessellate);
    let total = stage("total (wall)", &|t| t.total());
    let mut cpu_sorted = cpu.clone();
    cpu_sorted.sort();
    let cpu_median = percentile(&cpu_sorted, 50.0);
    println!(
        "  {:<28} median {:7.2} ms   p95 {:7.2} ms",
        "total (thread CPU time)",
        cpu_median,
        percentile(&cpu_sorted, 95.0)
    );
    println!(
        "  => {:.1} fps (wall), {:.1} fps (CPU time) with the CPU rasteriser; {:.1} fps of UI + tessellation (the CPU share of a GPU frame)",
        1e3 / total,
        1e3 / cpu_median,
        1e3 / ui_and_tessellation
    );
}
