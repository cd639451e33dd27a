//! Direct tracker beside the feature pipeline on real clips, keyframe depth from the feature
//! map.
//!
//! ```text
//! cargo run --release -p direct --example real -- \
//!     tum:../shared/datasets/icl-nuim-livingroom-kt3-noisy-first200 \
//!     kitti:../shared/datasets/kitti-07-first160/sequences/07
//! ```
//!
//! The feature pipeline (`slam::run_sequence`, what `mobile run` runs, sequential mapping) runs
//! first. The direct tracker then runs frame-to-keyframe odometry over the same frames; each
//! keyframe's depth comes from the feature run's FINAL map: its map points moved into the
//! keyframe's camera frame by the feature run's refined pose of that frame, projected and
//! propagated to high-gradient pixels within a radius (`direct::inverse_depth_from_points`).
//! The first keyframe is anchored at the feature pose (same world and scale as the map);
//! later poses are the direct tracker's own chain. A frame without a feature pose cannot
//! become a keyframe. This is an offline study (the final map is used), not the online
//! integration: it says how well the photometric alignment works on real images given map
//! depth.

use std::collections::HashMap;

use anyhow::{Context, Result};
use direct::{
    FrameOutcome, GrayF32, Odometry, OdometryConfig, PropagationConfig, inverse_depth_from_points,
};
use eval::{Alignment, Trajectory};
use nalgebra::{Isometry3, Point3};

fn main() -> Result<()> {
    let specs: Vec<String> = std::env::args().skip(1).collect();
    println!("| clip | tracker | tracked | ATE Sim(3) (m) | RPE trans rmse (scaled, m) | notes |");
    println!("|---|---|---|---|---|---|");
    for spec in &specs {
        let sequence = dataset::open_spec(spec, &dataset::SpecOptions::default())
            .with_context(|| format!("opening {spec}"))?;
        let n = sequence.len();
        let mut gt = Trajectory::default();
        for (i, pose) in sequence.ground_truth.iter().enumerate() {
            if let Some(pose) = pose {
                gt.push(sequence.timestamps[i], *pose);
            }
        }
        let fps = sequence.frame_rate_hz.unwrap_or(30.0);
        let settings = slam::SlamSettings {
            tracker: tracker::TrackerSettings::new(sequence.camera, fps),
            mapping: local_ba::LocalMappingSettings::default(),
            mode: slam::MappingMode::Sequential,
        };
        let (run, _errors) = slam::run::run_sequence(&sequence, settings, |_| {})?;
        let feature = |poses: &[(usize, f64, Isometry3<f64>)]| {
            let mut t = Trajectory::default();
            for &(_, stamp, pose) in poses {
                t.push(stamp, pose);
            }
            t
        };
        let online = feature(&run.online);
        let refined_pose: HashMap<usize, Isometry3<f64>> =
            run.refined.iter().map(|&(i, _, pose)| (i, pose)).collect();
        let map_points: Vec<Point3<f64>> = run.map.points().map(|p| p.position).collect();

        // Direct, depth from the feature map.
        let camera = sequence.camera;
        let base = OdometryConfig::default()
            .keyframe
            .pyramid
            .base_size(camera.width, camera.height)?;
        let propagation = PropagationConfig {
            // 4 pixels of the 320-wide tracking image, in input pixels.
            radius: (4.0 * f64::from(camera.width) / f64::from(base.0)).round() as u32,
            ..PropagationConfig::default()
        };
        let mut odometry = Odometry::new(camera, OdometryConfig::default());
        let mut est = Trajectory::default();
        let (mut keyframes, mut failures, mut anchored) = (0usize, 0usize, false);
        for index in 0..n {
            let frame = sequence.frame(index)?;
            let image = GrayF32::from_gray(&frame.image);
            let depth_at = |index: usize, image: &GrayF32| -> Result<Option<Vec<f32>>> {
                let Some(world_from_camera) = refined_pose.get(&index) else {
                    return Ok(None);
                };
                let camera_from_world = world_from_camera.inverse();
                let points: Vec<Point3<f64>> =
                    map_points.iter().map(|p| camera_from_world * p).collect();
                Ok(Some(inverse_depth_from_points(
                    image,
                    &camera,
                    &points,
                    &propagation,
                )?))
            };
            match odometry.track(&image)? {
                FrameOutcome::Tracked {
                    world_from_camera,
                    wants_keyframe,
                    ..
                } => {
                    est.push(frame.timestamp, world_from_camera);
                    if wants_keyframe
                        && let Some(rho) = depth_at(index, &image)?
                        && odometry.promote(&rho, None).is_ok()
                    {
                        keyframes += 1;
                    }
                }
                FrameOutcome::NeedsKeyframe { .. } => {
                    if anchored {
                        failures += 1;
                    }
                    if let Some(rho) = depth_at(index, &image)? {
                        // First keyframe: at the feature pose (the map's world and scale).
                        let anchor = (!anchored).then(|| refined_pose[&index]);
                        if odometry.promote(&rho, anchor).is_ok() {
                            if !anchored {
                                est.push(frame.timestamp, refined_pose[&index]);
                            }
                            anchored = true;
                            keyframes += 1;
                        }
                    }
                }
            }
        }
        let row = |name: &str, t: &Trajectory, notes: String| {
            let ate = eval::ate(t, &gt, Alignment::Sim3).map(|a| format!("{:.4}", a.rmse));
            let rpe =
                eval::rpe(t, &gt, 1, Alignment::Sim3).map(|r| format!("{:.4}", r.translation.rmse));
            println!(
                "| {} | {name} | {}/{n} ({:.1} %) | {} | {} | {notes} |",
                sequence.name,
                t.len(),
                100.0 * t.len() as f64 / n as f64,
                ate.unwrap_or_else(|e| format!("n/a ({e})")),
                rpe.unwrap_or_else(|e| format!("n/a ({e})")),
            );
        };
        row(
            "feature (online)",
            &online,
            format!("{} map points", map_points.len()),
        );
        row(
            "direct (map depth)",
            &est,
            format!("{keyframes} keyframes, {failures} failures"),
        );
    }
    Ok(())
}
