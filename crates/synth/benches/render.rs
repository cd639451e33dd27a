//! Rendering speed: 600 frames of 640×480 per scene, single-threaded and on all cores.
//!
//! `cargo bench -p synth --bench render` (optional argument: frame count, default 600).
//! Prints ms/frame (median, p95; wall clock and thread CPU time, which the other processes of
//! a shared machine do not inflate) and total seconds. The single-thread figure is the baseline
//! the all-core figure is compared with (speed-up ratio).

use std::time::Instant;

use rayon::prelude::*;
use synth::{SceneKind, SyntheticSequence, SyntheticSpec, TrajectoryKind};

/// CPU time of the calling thread (s): unlike wall time it does not count the time other
/// processes on this shared machine take the core away.
fn thread_cpu_seconds() -> f64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes one timespec into the pointer it is given.
    unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9
}

/// Wall and thread-CPU milliseconds of one frame.
fn timed(f: impl FnOnce()) -> (f64, f64) {
    let (wall, cpu) = (Instant::now(), thread_cpu_seconds());
    f();
    (
        wall.elapsed().as_secs_f64() * 1e3,
        (thread_cpu_seconds() - cpu) * 1e3,
    )
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    let rank = (p * (sorted.len() - 1) as f64).round() as usize;
    sorted[rank.min(sorted.len() - 1)]
}

fn report(label: &str, times: Vec<(f64, f64)>, wall: f64) {
    let (mut walls, mut cpus): (Vec<f64>, Vec<f64>) = times.into_iter().unzip();
    walls.sort_by(f64::total_cmp);
    cpus.sort_by(f64::total_cmp);
    println!(
        "  {label:<14} wall median {:6.2} p95 {:6.2} ms/frame | cpu median {:6.2} p95 {:6.2} ms/frame | total {:6.2} s ({:.1} frames/s)",
        percentile(&walls, 0.5),
        percentile(&walls, 0.95),
        percentile(&cpus, 0.5),
        percentile(&cpus, 0.95),
        wall,
        walls.len() as f64 / wall
    );
}

fn main() {
    let frames: usize = std::env::args()
        .skip(1)
        .find_map(|a| a.parse().ok())
        .unwrap_or(600);
    println!(
        "synth render bench: {frames} frames of 640x480, {} rayon threads",
        rayon::current_num_threads()
    );
    let cases = [
        (SceneKind::Warehouse, TrajectoryKind::Loop, false),
        (SceneKind::Yard, TrajectoryKind::Loop, false),
        (SceneKind::Warehouse, TrajectoryKind::FastRotation, true),
    ];
    for (scene, trajectory, blur) in cases {
        let mut spec = SyntheticSpec::new(scene, trajectory);
        // The blurred fast-rotation case keeps its own length so that its share of spin
        // frames is the real one.
        if trajectory != TrajectoryKind::FastRotation {
            spec.frames = frames;
        }
        spec.blur = blur;
        let start = Instant::now();
        let sequence = SyntheticSequence::new(&spec).expect("valid spec");
        println!(
            "{} (scene built in {:.2} s, textures {} MB)",
            sequence.name(),
            start.elapsed().as_secs_f64(),
            sequence.texture_bytes() >> 20
        );
        // Warm up the thread-local buffers.
        let _ = sequence.render(0);
        let start = Instant::now();
        let single: Vec<(f64, f64)> = (0..sequence.len())
            .map(|k| timed(|| drop(std::hint::black_box(sequence.render(k)))))
            .collect();
        let single_wall = start.elapsed().as_secs_f64();
        report("single thread", single, single_wall);
        let start = Instant::now();
        let parallel: Vec<(f64, f64)> = (0..sequence.len())
            .into_par_iter()
            .map(|k| timed(|| drop(std::hint::black_box(sequence.render(k)))))
            .collect();
        let parallel_wall = start.elapsed().as_secs_f64();
        report("all cores", parallel, parallel_wall);
        println!(
            "  speed-up all cores / single: {:.2}x",
            single_wall / parallel_wall
        );
    }
}
