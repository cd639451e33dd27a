//! Frames per second of a full coarse-to-fine track at 320×240 on one core.
//!
//! `cargo bench -p direct --bench track`: renders a warehouse-loop stretch at 320×240, builds
//! a keyframe from frame 0 with the renderer's depth, then times, per frame, the frame's
//! pyramid plus the coarse-to-fine track against the keyframe (from the previous frame's
//! pose). Prints median / p95 per frame and frames/s at the median.

use std::time::Instant;

use direct::{
    GrayF32, Keyframe, KeyframeConfig, Pyramid, PyramidConfig, TrackerConfig,
    inverse_depth_from_depth, track,
};
use nalgebra::Isometry3;
use synth::{SyntheticSequence, SyntheticSpec};

/// CPU time of this thread (s): on a shared machine wall time also counts other processes.
fn thread_cpu_seconds() -> f64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes one timespec through a valid pointer.
    unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9
}

fn percentiles(mut values: Vec<f64>) -> (f64, f64) {
    values.sort_by(f64::total_cmp);
    (values[values.len() / 2], values[(values.len() * 95) / 100])
}

fn main() -> anyhow::Result<()> {
    let spec: SyntheticSpec = std::env::var("DIRECT_BENCH_SPEC")
        .unwrap_or_else(|_| "warehouse-loop?width=320&height=240".into())
        .parse()?;
    let sequence = SyntheticSequence::new(&spec)?;
    let camera = sequence.camera();
    let frames: Vec<GrayF32> = (0..12)
        .map(|i| GrayF32::from_gray(&sequence.render(i)))
        .collect();
    let depth = sequence.render_depth(0);
    let rho = inverse_depth_from_depth(depth.as_raw(), camera.width, camera.height)?;
    let keyframe = Keyframe::new(&frames[0], &camera, &rho, &KeyframeConfig::default())?;
    let config = TrackerConfig::default();
    let pyramid_config = PyramidConfig::default();
    println!(
        "keyframe {}x{}: {} points per level (finest first) {:?}",
        keyframe.pyramid.base().camera.width,
        keyframe.pyramid.base().camera.height,
        keyframe.selected(),
        keyframe.points.iter().map(Vec::len).collect::<Vec<_>>()
    );
    let mut times = Vec::new();
    let mut cpu_times = Vec::new();
    let mut pyramid_times = Vec::new();
    let mut iterations = Vec::new();
    for _round in 0..20 {
        let mut pose = Isometry3::identity();
        for frame in &frames[1..] {
            let start = Instant::now();
            let cpu_start = thread_cpu_seconds();
            let pyramid = Pyramid::new(frame, &camera, &pyramid_config)?;
            pyramid_times.push(thread_cpu_seconds() - cpu_start);
            let result = track(&keyframe, &pyramid, &pose, &config)?;
            cpu_times.push(thread_cpu_seconds() - cpu_start);
            times.push(start.elapsed().as_secs_f64());
            iterations.push(result.levels.iter().map(|l| l.iterations).sum::<usize>());
            pose = result.camera_from_keyframe;
        }
    }
    let n = times.len();
    let (median, p95) = percentiles(times);
    let (cpu_median, cpu_p95) = percentiles(cpu_times);
    let (pyramid_median, _) = percentiles(pyramid_times);
    println!(
        "direct track 320x240 ({n} frames, {:.1} iterations/frame over all levels):",
        iterations.iter().sum::<usize>() as f64 / iterations.len() as f64
    );
    println!(
        "  wall       median {:.3} ms, p95 {:.3} ms: {:.0} frames/s at the median",
        median * 1e3,
        p95 * 1e3,
        1.0 / median
    );
    println!(
        "  thread CPU median {:.3} ms, p95 {:.3} ms: {:.0} frames/s at the median (pyramid {:.3} ms)",
        cpu_median * 1e3,
        cpu_p95 * 1e3,
        1.0 / cpu_median,
        pyramid_median * 1e3
    );
    Ok(())
}
