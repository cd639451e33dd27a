//! Direct tracker against the feature tracker on synthetic sequences, keyframe depth from the
//! renderer.
//!
//! ```text
//! # the feature tracker's poses first (one folder per sequence):
//! mobile run synthetic:warehouse-loop --frames 0..300 --out RUNS/warehouse-loop
//! cargo run --release -p direct --example compare -- --frames 300 --runs RUNS \
//!     warehouse-loop warehouse-drive yard-figure8
//! ```
//!
//! Direct: frame-to-keyframe odometry (`direct::Odometry`), a keyframe every 10 frames or when
//! fewer than 70 % of its points are in view, its depth rendered by the synthetic renderer;
//! anchored at the ground-truth pose of frame 0. Feature: `trajectory_online.tum` (the
//! tracker's per-frame output) of the `mobile run` in `RUNS/<sequence>/`, when present.
//! RPE is over consecutive frames after a Sim(3) alignment for both (the feature tracker has
//! no metric scale); the direct tracker's unaligned (metric) RPE is printed as well.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use direct::{FrameOutcome, GrayF32, Odometry, OdometryConfig, inverse_depth_from_depth};
use eval::{Alignment, Trajectory};
use synth::{SyntheticSequence, SyntheticSpec};

struct Row {
    tracker: &'static str,
    tracked: usize,
    frames: usize,
    rpe_trans_mm: (f64, f64),
    rpe_rot_deg: (f64, f64),
    ate_m: f64,
    extra: String,
}

fn evaluate(
    tracker: &'static str,
    est: &Trajectory,
    gt: &Trajectory,
    frames: usize,
    extra: String,
) -> Result<Row> {
    let rpe = eval::rpe(est, gt, 1, Alignment::Sim3)?;
    let ate = eval::ate(est, gt, Alignment::Sim3)?;
    Ok(Row {
        tracker,
        tracked: est.len(),
        frames,
        rpe_trans_mm: (rpe.translation.rmse * 1e3, rpe.translation.median * 1e3),
        rpe_rot_deg: (rpe.rotation_deg.rmse, rpe.rotation_deg.median),
        ate_m: ate.rmse,
        extra,
    })
}

fn run_direct(sequence: &SyntheticSequence, frames: usize) -> Result<(Trajectory, String)> {
    let camera = sequence.camera();
    let mut odometry = Odometry::new(camera, OdometryConfig::default());
    let mut est = Trajectory::default();
    let (mut keyframes, mut failures) = (0usize, 0usize);
    let mut track_seconds = 0.0;
    let depth_of = |index: usize| {
        let depth = sequence.render_depth(index);
        inverse_depth_from_depth(depth.as_raw(), camera.width, camera.height)
    };
    for frame in sequence.frames().take(frames) {
        let image = GrayF32::from_gray(&frame.image);
        let start = Instant::now();
        let outcome = odometry.track(&image)?;
        track_seconds += start.elapsed().as_secs_f64();
        match outcome {
            FrameOutcome::Tracked {
                world_from_camera,
                wants_keyframe,
                ..
            } => {
                est.push(frame.timestamp, world_from_camera);
                if wants_keyframe {
                    odometry.promote(&depth_of(frame.index)?, None)?;
                    keyframes += 1;
                }
            }
            FrameOutcome::NeedsKeyframe { error } => {
                let anchor = if frame.index == 0 {
                    est.push(frame.timestamp, frame.world_from_camera);
                    Some(frame.world_from_camera)
                } else {
                    failures += 1;
                    if failures <= 3 {
                        eprintln!("  frame {}: {:?}", frame.index, error);
                    }
                    None
                };
                odometry.promote(&depth_of(frame.index)?, anchor)?;
                keyframes += 1;
            }
        }
    }
    let extra = format!(
        "{keyframes} keyframes, {failures} failures, {:.2} ms/frame wall",
        track_seconds * 1e3 / frames as f64
    );
    Ok((est, extra))
}

fn ground_truth(sequence: &SyntheticSequence, frames: usize) -> Trajectory {
    let mut gt = Trajectory::default();
    for i in 0..frames {
        gt.push(sequence.timestamp(i), sequence.world_from_camera(i));
    }
    gt
}

fn main() -> Result<()> {
    let mut frames = 300usize;
    let mut runs: Option<PathBuf> = None;
    let mut specs = Vec::new();
    let mut args = std::env::args().skip(1);
    while let Some(arg) = args.next() {
        match arg.as_str() {
            "--frames" => frames = args.next().context("--frames N")?.parse()?,
            "--runs" => runs = Some(args.next().context("--runs DIR")?.into()),
            s if s.starts_with("--") => bail!("unknown option {s}"),
            s => specs.push(s.to_string()),
        }
    }
    if specs.is_empty() {
        specs = ["warehouse-loop", "warehouse-drive", "yard-figure8"]
            .map(String::from)
            .to_vec();
    }
    println!(
        "| sequence | tracker | tracked | RPE trans rmse / median (mm) | RPE rot rmse / median (deg) | ATE Sim(3) (m) | notes |"
    );
    println!("|---|---|---|---|---|---|---|");
    for name in &specs {
        let spec: SyntheticSpec = name.parse()?;
        let sequence = SyntheticSequence::new(&spec)?;
        let n = frames.min(sequence.len());
        let gt = ground_truth(&sequence, n);
        let mut rows = Vec::new();
        let (est, extra) = run_direct(&sequence, n)?;
        let metric = eval::rpe(&est, &gt, 1, Alignment::None)?;
        rows.push(evaluate(
            "direct",
            &est,
            &gt,
            n,
            format!(
                "{extra}; unaligned RPE {:.2} mm / {:.3} deg",
                metric.translation.rmse * 1e3,
                metric.rotation_deg.rmse
            ),
        )?);
        if let Some(dir) = &runs {
            let path: &Path = &dir.join(name).join("trajectory_online.tum");
            match Trajectory::read_tum(path) {
                Ok(feature) => rows.push(evaluate("feature", &feature, &gt, n, String::new())?),
                Err(e) => eprintln!("{name}: no feature run ({e})"),
            }
        }
        for r in rows {
            println!(
                "| {name} | {} | {}/{} | {:.2} / {:.2} | {:.3} / {:.3} | {:.4} | {} |",
                r.tracker,
                r.tracked,
                r.frames,
                r.rpe_trans_mm.0,
                r.rpe_trans_mm.1,
                r.rpe_rot_deg.0,
                r.rpe_rot_deg.1,
                r.ate_m,
                r.extra
            );
        }
    }
    Ok(())
}
