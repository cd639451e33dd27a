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
    let mut iterations = Vec::new();
    for _round in 0..20 {
        let mut pose = Isometry3::identity();
        for frame in &frames[1..] {
            let start = Instant::now();
            let pyramid = Pyramid::new(frame, &camera, &pyramid_config)?;
            let result = track(&keyframe, &pyramid, &pose, &config)?;
            times.push(start.elapsed().as_secs_f64());
            iterations.push(result.levels.iter().map(|l| l.iterations).sum::<usize>());
            pose = result.camera_from_keyframe;
        }
    }
    times.sort_by(f64::total_cmp);
    let median = times[times.len() / 2];
    let p95 = times[(times.len() * 95) / 100];
    println!(
        "direct track 320x240 ({} frames): median {:.3} ms, p95 {:.3} ms, {:.0} frames/s at the median, {:.1} iterations/frame (all levels)",
        times.len(),
        median * 1e3,
        p95 * 1e3,
        1.0 / median,
        iterations.iter().sum::<usize>() as f64 / iterations.len() as f64
    );
    Ok(())
}
