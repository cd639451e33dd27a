//! `mobile run SPEC --tracking direct`: the direct (photometric) tracker of `crates/direct`
//! instead of ORB feature tracking, as frame-to-keyframe odometry (no local mapping, no loop
//! closing, no sync; those stay with the feature pipeline).
//!
//! Keyframe depth: for `synthetic:` specs the renderer's per-pixel depth; otherwise the
//! feature pipeline runs over the sequence first and each direct keyframe takes its depth from
//! that run's final map (map points moved into the keyframe by the feature run's refined pose
//! of the frame, projected and propagated to nearby high-gradient pixels). That second mode is
//! offline (the map is the one at the end of the run), and its first pose and scale are the
//! feature run's. Writes `trajectory_direct.tum` and `groundtruth.tum` to `--out`.

use std::collections::HashMap;
use std::time::Instant;

use anyhow::{Context, Result};
use dataset::Sequence;
use direct::{
    FrameOutcome, GrayF32, Odometry, OdometryConfig, PropagationConfig, inverse_depth_from_depth,
    inverse_depth_from_points,
};
use eval::{Alignment, Trajectory};
use geometry::PinholeCamera;
use nalgebra::{Isometry3, Point3};

/// Where keyframe depth comes from.
enum DepthSource {
    /// The synthetic sequence and the index of the run's frame 0 in it (`--frames`).
    Renderer(Box<synth::SyntheticSequence>, usize),
    /// Refined feature pose per frame index and the final map's points (world frame).
    FeatureMap {
        camera: PinholeCamera,
        world_from_camera: HashMap<usize, Isometry3<f64>>,
        points: Vec<Point3<f64>>,
        propagation: PropagationConfig,
    },
}

impl DepthSource {
    /// Inverse depth of frame `index` (the input's size), `None` when there is none.
    fn inverse_depth(&self, index: usize, image: &GrayF32) -> Result<Option<Vec<f32>>> {
        match self {
            DepthSource::Renderer(sequence, first) => {
                let depth = sequence.render_depth(first + index);
                Ok(Some(inverse_depth_from_depth(
                    depth.as_raw(),
                    depth.width(),
                    depth.height(),
                )?))
            }
            DepthSource::FeatureMap {
                camera,
                world_from_camera,
                points,
                propagation,
            } => {
                let Some(pose) = world_from_camera.get(&index) else {
                    return Ok(None);
                };
                let camera_from_world = pose.inverse();
                let in_camera: Vec<Point3<f64>> =
                    points.iter().map(|p| camera_from_world * p).collect();
                Ok(Some(inverse_depth_from_points(
                    image,
                    camera,
                    &in_camera,
                    propagation,
                )?))
            }
        }
    }

    /// The pose to anchor the first keyframe at: the feature run's (its world and scale), or
    /// the ground truth's for synthetic runs.
    fn anchor(&self, index: usize, sequence: &Sequence) -> Option<Isometry3<f64>> {
        match self {
            DepthSource::Renderer(..) => Some(
                sequence
                    .ground_truth
                    .get(index)
                    .copied()
                    .flatten()
                    .unwrap_or_else(Isometry3::identity),
            ),
            DepthSource::FeatureMap {
                world_from_camera, ..
            } => world_from_camera.get(&index).copied(),
        }
    }
}

/// Runs the direct tracker over `sequence` (already truncated to `first..`); `spec` is what
/// the user gave (a `synthetic:` spec selects renderer depth).
pub fn run(spec: &str, first: usize, sequence: &Sequence, out: &std::path::Path) -> Result<()> {
    let camera = sequence.camera;
    let config = OdometryConfig::default();
    let depth = if let Some(rest) = spec.strip_prefix("synthetic:") {
        let spec: synth::SyntheticSpec = rest.parse().context("parsing the synthetic spec")?;
        DepthSource::Renderer(
            Box::new(synth::SyntheticSequence::new(&spec).context("building the sequence")?),
            first,
        )
    } else {
        println!("direct tracking: running the feature pipeline first for the map depth");
        let settings = slam::SlamSettings {
            tracker: tracker::TrackerSettings::new(camera, sequence.frame_rate_hz.unwrap_or(30.0)),
            mapping: local_ba::LocalMappingSettings::default(),
            mode: slam::MappingMode::Sequential,
        };
        let (run, _errors) = slam::run::run_sequence(sequence, settings, |_| {})?;
        let base = config
            .keyframe
            .pyramid
            .base_size(camera.width, camera.height)?;
        DepthSource::FeatureMap {
            camera,
            world_from_camera: run.refined.iter().map(|&(i, _, pose)| (i, pose)).collect(),
            points: run.map.points().map(|p| p.position).collect(),
            propagation: PropagationConfig {
                // 4 pixels of the tracking image, in input pixels.
                radius: (4.0 * f64::from(camera.width) / f64::from(base.0)).round() as u32,
                ..PropagationConfig::default()
            },
        }
    };
    let mut odometry = Odometry::new(camera, config);
    let mut estimate = Trajectory::default();
    let (mut keyframes, mut failures, mut anchored) = (0usize, 0usize, false);
    let mut milliseconds = Vec::with_capacity(sequence.len());
    for index in 0..sequence.len() {
        let frame = sequence.frame(index)?;
        let image = GrayF32::from_gray(&frame.image);
        let start = Instant::now();
        let outcome = odometry.track(&image)?;
        milliseconds.push(start.elapsed().as_secs_f64() * 1e3);
        match outcome {
            FrameOutcome::Tracked {
                world_from_camera,
                wants_keyframe,
                ..
            } => {
                estimate.push(frame.timestamp, world_from_camera);
                if wants_keyframe
                    && let Some(rho) = depth.inverse_depth(index, &image)?
                    && odometry.promote(&rho, None).is_ok()
                {
                    keyframes += 1;
                }
            }
            FrameOutcome::NeedsKeyframe { .. } => {
                if anchored {
                    failures += 1;
                }
                let anchor = if anchored {
                    None
                } else {
                    depth.anchor(index, sequence)
                };
                if (anchored || anchor.is_some())
                    && let Some(rho) = depth.inverse_depth(index, &image)?
                    && odometry.promote(&rho, anchor).is_ok()
                {
                    if let (false, Some(pose)) = (anchored, anchor) {
                        estimate.push(frame.timestamp, pose);
                    }
                    anchored = true;
                    keyframes += 1;
                }
            }
        }
    }
    std::fs::create_dir_all(out)?;
    estimate.write_tum(out.join("trajectory_direct.tum"))?;
    let n = sequence.len();
    println!(
        "direct tracking     {} of {n} frames tracked ({:.1} %), {keyframes} keyframes, {failures} failures",
        estimate.len(),
        100.0 * estimate.len() as f64 / n.max(1) as f64
    );
    let latency = eval::LatencyStats::from_samples(&milliseconds);
    println!(
        "direct latency      mean {:.2} / p50 {:.2} / p95 {:.2} / max {:.2} ms (pyramid + track, one thread)",
        latency.mean, latency.p50, latency.p95, latency.max
    );
    if sequence.has_ground_truth() {
        let mut gt = Trajectory::default();
        for (i, pose) in sequence.ground_truth.iter().enumerate() {
            if let Some(pose) = pose {
                gt.push(sequence.timestamps[i], *pose);
            }
        }
        gt.write_tum(out.join("groundtruth.tum"))?;
        match eval::ate(&estimate, &gt, Alignment::Sim3) {
            Ok(ate) => println!("ATE RMSE (Sim3)     {:.4} m", ate.rmse),
            Err(e) => println!("ATE                 n/a ({e})"),
        }
        if let Ok(rpe) = eval::rpe(&estimate, &gt, 1, Alignment::Sim3) {
            println!(
                "RPE (1 frame, Sim3) translation rmse {:.5} m, rotation rmse {:.4} deg",
                rpe.translation.rmse, rpe.rotation_deg.rmse
            );
        }
    }
    println!("outputs in {}", out.display());
    Ok(())
}
