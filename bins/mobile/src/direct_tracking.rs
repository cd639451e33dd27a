//! `mobile run SPEC --tracking direct`: the direct (photometric) tracker of `crates/direct`
//! instead of ORB feature tracking, as frame-to-keyframe odometry (no local mapping, no loop
//! closing, no sync; those stay with the feature pipeline).
//!
//! Keyframe depth: for `synthetic:` specs the renderer's per-pixel depth; otherwise the
//! feature pipeline runs over the sequence first and each direct keyframe takes its depth from
//! that run's final map (map points moved into the keyframe by the feature run's refined pose
//! of the frame, projected and propagated to nearby high-gradient pixels). That second mode is
//! offline (the map is the one at the end of the run), and its first pose and scale are the
//! feature run's.
//!
//! Writes what a feature run writes where it applies: `trajectory.tum` (the direct poses),
//! `groundtruth.tum` (at the estimated frames), `report.json` (tracked fraction, ATE and RPE
//! after Sim(3) alignment, latency with its stages: pyramid, alignment, keyframe), the plots
//! (`trajectory.png`, `ate_over_time.png`, `latency.png`), `frames.csv`, and the recording.

use std::collections::HashMap;
use std::fmt::Write as _;
use std::path::Path;
use std::time::Instant;

use anyhow::{Context, Result};
use dataset::Sequence;
use direct::{
    FrameOutcome, GrayF32, Odometry, OdometryConfig, PropagationConfig, TrackTimings,
    inverse_depth_from_depth, inverse_depth_from_points,
};
use eval::{Alignment, LatencyStats, Report, Trajectory};
use geometry::PinholeCamera;
use nalgebra::{Isometry3, Point3};
use serde_json::json;

use crate::offload::Offload;
use crate::record::RunRecorder;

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
    fn name(&self) -> &'static str {
        match self {
            DepthSource::Renderer(..) => "renderer",
            DepthSource::FeatureMap { .. } => "feature_map",
        }
    }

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

/// What happened to one frame of a direct run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum FrameState {
    /// Before the first keyframe (no anchor or no depth yet).
    NotInitialised,
    /// A pose: aligned to the keyframe, or the first keyframe placed at its anchor.
    Ok,
    /// Alignment failed (the frame became a keyframe without a pose of its own).
    Lost,
}

impl FrameState {
    /// The feature tracker's names, so that report.json's `states` reads the same.
    fn as_str(self) -> &'static str {
        match self {
            FrameState::NotInitialised => "NOT_INITIALISED",
            FrameState::Ok => "OK",
            FrameState::Lost => "LOST",
        }
    }
}

/// One frame's outcome and cost.
#[derive(Debug, Clone)]
struct FrameRecord {
    index: usize,
    timestamp: f64,
    state: FrameState,
    world_from_camera: Option<Isometry3<f64>>,
    timings: TrackTimings,
    /// Building the keyframe from the frame (`Odometry::promote`), 0 when none was made.
    keyframe_ms: f64,
    /// Getting the keyframe's depth (renderer or map projection): the sensor's part, kept out
    /// of the latency.
    depth_ms: f64,
    keyframe: bool,
    iterations: usize,
    /// Fraction of the keyframe's finest points in view, for aligned frames.
    valid_fraction: Option<f64>,
}

impl FrameRecord {
    /// Image in → pose out plus the keyframe made from the frame (the work tracking does
    /// per frame before it can take the next one).
    fn total_ms(&self) -> f64 {
        self.timings.pyramid_ms + self.timings.alignment_ms + self.keyframe_ms
    }
}

fn ms_since(start: Instant) -> f64 {
    start.elapsed().as_secs_f64() * 1e3
}

/// Runs the direct tracker over `sequence` (already truncated to `first..`); `spec` is what
/// the user gave (a `synthetic:` spec selects renderer depth). `recorder`: the run's MCAP
/// recording (frames, per-frame statistics, keyframe poses). `offload`: the frames' codec and
/// link costs when `sequence` is wrapped by `--offload-frames` (report.json's `offload`).
pub fn run(
    spec: &str,
    first: usize,
    sequence: &Sequence,
    out: &Path,
    mut recorder: Option<RunRecorder>,
    offload: Option<&Offload>,
) -> Result<()> {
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
    let mut frames: Vec<FrameRecord> = Vec::with_capacity(sequence.len());
    let mut frame_errors: Vec<(usize, String)> = Vec::new();
    let mut keyframe_poses: Vec<Isometry3<f64>> = Vec::new();
    let mut anchored = false;
    for index in 0..sequence.len() {
        let frame = match sequence.frame(index) {
            Ok(frame) => frame,
            Err(e) => {
                frame_errors.push((index, e.to_string()));
                continue;
            }
        };
        let image = GrayF32::from_gray(&frame.image);
        let outcome = odometry.track(&image)?;
        let mut record = FrameRecord {
            index,
            timestamp: frame.timestamp,
            state: FrameState::NotInitialised,
            world_from_camera: None,
            timings: odometry.last_timings(),
            keyframe_ms: 0.0,
            depth_ms: 0.0,
            keyframe: false,
            iterations: 0,
            valid_fraction: None,
        };
        // The frame's depth and, when there is some, the keyframe made from it.
        let promote = |record: &mut FrameRecord,
                       odometry: &mut Odometry,
                       anchor: Option<Isometry3<f64>>|
         -> Result<bool> {
            let start = Instant::now();
            let rho = depth.inverse_depth(index, &image)?;
            record.depth_ms = ms_since(start);
            let Some(rho) = rho else {
                return Ok(false);
            };
            let start = Instant::now();
            let made = odometry.promote(&rho, anchor).is_ok();
            record.keyframe_ms = ms_since(start);
            record.keyframe = made;
            Ok(made)
        };
        match outcome {
            FrameOutcome::Tracked {
                world_from_camera,
                result,
                wants_keyframe,
            } => {
                record.state = FrameState::Ok;
                record.world_from_camera = Some(world_from_camera);
                record.iterations = result.levels.iter().map(|l| l.iterations).sum();
                record.valid_fraction = Some(result.valid_fraction());
                estimate.push(frame.timestamp, world_from_camera);
                if wants_keyframe {
                    promote(&mut record, &mut odometry, None)?;
                }
            }
            FrameOutcome::NeedsKeyframe { .. } => {
                let anchor = if anchored {
                    record.state = FrameState::Lost;
                    None
                } else {
                    depth.anchor(index, sequence)
                };
                if (anchored || anchor.is_some())
                    && promote(&mut record, &mut odometry, anchor)?
                    && let (false, Some(pose)) = (anchored, anchor)
                {
                    record.state = FrameState::Ok;
                    record.world_from_camera = Some(pose);
                    estimate.push(frame.timestamp, pose);
                    anchored = true;
                }
            }
        }
        if record.keyframe {
            keyframe_poses.push(odometry.world_from_camera());
        }
        if let Some(recorder) = recorder.as_mut() {
            recorder.frame_stats(
                sequence,
                &frame,
                frame_stats(&record, keyframe_poses.len()),
                record.keyframe.then(|| odometry.world_from_camera()),
                None,
            );
        }
        frames.push(record);
    }

    let mut evaluation = evaluate(
        sequence,
        &frames,
        &estimate,
        &frame_errors,
        &depth,
        &keyframe_poses,
    );
    if let Some(offload) = offload {
        evaluation
            .report
            .extra
            .insert("offload".into(), offload.report());
    }
    write_outputs(out, sequence, &frames, &estimate, &evaluation)?;
    let recorded = match recorder {
        Some(recorder) => {
            let end = frames.last().map_or(0.0, |f| f.timestamp);
            let messages = frame_errors
                .iter()
                .map(|(i, e)| format!("frame {i}: {e}"))
                .collect();
            recorder.finish_with(end, keyframe_poses.clone(), Vec::new(), messages)?
        }
        None => None,
    };
    for (i, e) in &frame_errors {
        eprintln!("frame {i}: {e}");
    }
    println!("{}", summary(&evaluation.report));
    if let Some(offload) = offload {
        println!("{}", offload.summary());
    }
    if let Some(r) = recorded {
        println!("{}", crate::record::summary_line(&r));
    }
    println!("outputs in {}", out.display());
    Ok(())
}

/// The recording's per-frame message (`keyframe` numbers the keyframes from 0).
fn frame_stats(record: &FrameRecord, keyframes: usize) -> recording::FrameStats {
    recording::FrameStats {
        index: record.index,
        timestamp_s: record.timestamp,
        state: record.state.as_str().to_string(),
        // The direct tracker's "tracked points" are the keyframe points in view; the count
        // is not kept per frame, so 0 (the fraction is in frames.csv).
        tracked_points: 0,
        features: 0,
        keyframe: record.keyframe.then(|| keyframes.saturating_sub(1) as u64),
        map_epoch: 0,
        latency_ms: record.total_ms(),
        stages_ms: [
            ("pyramid", record.timings.pyramid_ms),
            ("alignment", record.timings.alignment_ms),
            ("keyframe", record.keyframe_ms),
        ]
        .into_iter()
        .map(|(k, v)| (k.to_string(), v))
        .collect(),
        world_from_camera: record.world_from_camera,
    }
}

struct DirectEvaluation {
    report: Report,
    ground_truth: Option<Trajectory>,
    ate: Option<eval::AteResult>,
}

fn latency_json(stats: &LatencyStats) -> serde_json::Value {
    json!({"mean": stats.mean, "p50": stats.p50, "p95": stats.p95, "p99": stats.p99, "max": stats.max})
}

fn evaluate(
    sequence: &Sequence,
    frames: &[FrameRecord],
    estimate: &Trajectory,
    frame_errors: &[(usize, String)],
    depth: &DepthSource,
    keyframe_poses: &[Isometry3<f64>],
) -> DirectEvaluation {
    let ground_truth = sequence.has_ground_truth().then(|| {
        let mut gt = Trajectory::default();
        for (i, pose) in sequence.ground_truth.iter().enumerate() {
            if let Some(pose) = pose {
                gt.push(sequence.timestamps[i], *pose);
            }
        }
        gt
    });
    let ate = ground_truth
        .as_ref()
        .and_then(|gt| eval::ate(estimate, gt, Alignment::Sim3).ok());
    let rpe = ground_truth
        .as_ref()
        .and_then(|gt| eval::rpe(estimate, gt, 1, Alignment::Sim3).ok());
    let stage = |f: fn(&FrameRecord) -> f64| {
        LatencyStats::from_samples(&frames.iter().map(f).collect::<Vec<_>>())
    };
    let mut report = Report::new(sequence.name.clone(), Alignment::Sim3);
    report.frames = sequence.len() as u64;
    // As for the feature run: a frame counts when tracking gave it a pose (here the first
    // keyframe's anchor pose included, as the feature run counts its initialising frame).
    report.tracked_fraction = if sequence.is_empty() {
        0.0
    } else {
        estimate.len() as f64 / sequence.len() as f64
    };
    report.ate_rmse_m = ate.as_ref().map(|a| a.rmse);
    report.latency_ms = stage(FrameRecord::total_ms).into();
    report.bandwidth = eval::BandwidthSummary {
        up_mb_s: 0.0,
        down_mb_s: 0.0,
        total_mb_s: 0.0,
    };
    report.keyframes = keyframe_poses.len() as u64;
    let count = |state: FrameState| frames.iter().filter(|f| f.state == state).count();
    let aligned: Vec<&FrameRecord> = frames
        .iter()
        .filter(|f| f.valid_fraction.is_some())
        .collect();
    let path_length = ground_truth.as_ref().map(|gt| gt.path_length());
    let extra = &mut report.extra;
    extra.insert("mode".into(), json!("direct"));
    extra.insert("tracking".into(), json!("direct"));
    extra.insert("depth_source".into(), json!(depth.name()));
    extra.insert("ate_matched".into(), json!(ate.as_ref().map(|a| a.matched)));
    extra.insert("path_length_m".into(), json!(path_length));
    extra.insert(
        "ate_percent_of_path".into(),
        json!(match (&ate, path_length) {
            (Some(a), Some(l)) if l > 0.0 => Some(100.0 * a.rmse / l),
            _ => None,
        }),
    );
    extra.insert(
        "rpe_1_frame".into(),
        json!(rpe.as_ref().map(|r| json!({
            "translation_rmse_m": r.translation.rmse,
            "translation_median_m": r.translation.median,
            "rotation_rmse_deg": r.rotation_deg.rmse,
            "rotation_median_deg": r.rotation_deg.median,
        }))),
    );
    extra.insert(
        "first_tracked_frame".into(),
        json!(
            frames
                .iter()
                .find(|f| f.state == FrameState::Ok)
                .map(|f| f.index)
        ),
    );
    extra.insert("aligned_frames".into(), json!(aligned.len()));
    extra.insert("failures".into(), json!(count(FrameState::Lost)));
    extra.insert(
        "states".into(),
        json!({
            "NOT_INITIALISED": count(FrameState::NotInitialised),
            "OK": count(FrameState::Ok),
            "RECENTLY_LOST": 0,
            "LOST": count(FrameState::Lost),
        }),
    );
    extra.insert(
        "stage_ms".into(),
        json!({
            "pyramid": latency_json(&stage(|f| f.timings.pyramid_ms)),
            "alignment": latency_json(&stage(|f| f.timings.alignment_ms)),
            "keyframe": latency_json(&stage(|f| f.keyframe_ms)),
        }),
    );
    extra.insert(
        "keyframe_depth_ms".into(),
        latency_json(&LatencyStats::from_samples(
            &frames
                .iter()
                .filter(|f| f.keyframe)
                .map(|f| f.depth_ms)
                .collect::<Vec<_>>(),
        )),
    );
    let mean = |values: Vec<f64>| {
        (!values.is_empty()).then(|| values.iter().sum::<f64>() / values.len() as f64)
    };
    extra.insert(
        "iterations_mean".into(),
        json!(mean(aligned.iter().map(|f| f.iterations as f64).collect())),
    );
    extra.insert(
        "valid_fraction_mean".into(),
        json!(mean(
            aligned.iter().filter_map(|f| f.valid_fraction).collect()
        )),
    );
    extra.insert(
        "frame_errors".into(),
        json!(
            frame_errors
                .iter()
                .map(|(i, e)| json!({"frame": i, "error": e}))
                .collect::<Vec<_>>()
        ),
    );
    DirectEvaluation {
        report,
        ground_truth,
        ate,
    }
}

fn write_outputs(
    out: &Path,
    sequence: &Sequence,
    frames: &[FrameRecord],
    estimate: &Trajectory,
    evaluation: &DirectEvaluation,
) -> Result<()> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    estimate.write_tum(out.join("trajectory.tum"))?;
    if let Some(gt) = &evaluation.ground_truth {
        // The ground truth at the frames that have an estimate, as the feature run writes it.
        let estimated: std::collections::BTreeSet<u64> =
            estimate.stamps.iter().map(|s| s.to_bits()).collect();
        let mut at_frames = Trajectory::default();
        for (stamp, pose) in gt.stamps.iter().zip(&gt.poses) {
            if estimated.contains(&stamp.to_bits()) {
                at_frames.push(*stamp, *pose);
            }
        }
        at_frames.write_tum(out.join("groundtruth.tum"))?;
        if let Some(ate) = &evaluation.ate {
            let aligned = estimate.transformed(&ate.alignment);
            eval::plot::trajectory_top_view(
                out.join("trajectory.png"),
                &aligned,
                gt,
                &format!("{} — direct, ATE {:.4} m (Sim3)", sequence.name, ate.rmse),
            )?;
            eval::plot::error_over_time(
                out.join("ate_over_time.png"),
                &ate.stamps,
                &ate.errors,
                "ATE over time (direct)",
            )?;
        }
    }
    let series = |f: fn(&FrameRecord) -> f64| -> Vec<(f64, f64)> {
        frames.iter().map(|r| (r.timestamp, f(r))).collect()
    };
    let (total, pyramid, alignment) = (
        series(FrameRecord::total_ms),
        series(|r| r.timings.pyramid_ms),
        series(|r| r.timings.alignment_ms),
    );
    eval::plot::series_over_time(
        out.join("latency.png"),
        "Direct tracking latency per frame",
        "ms",
        &[
            ("total", &total),
            ("pyramid", &pyramid),
            ("alignment", &alignment),
        ],
    )?;
    evaluation.report.write_json(out.join("report.json"))?;
    let mut csv = String::from(
        "frame,timestamp,state,total_ms,pyramid_ms,alignment_ms,keyframe_ms,keyframe,iterations,valid_fraction\n",
    );
    for f in frames {
        let _ = writeln!(
            csv,
            "{},{:.6},{},{:.4},{:.4},{:.4},{:.4},{},{},{}",
            f.index,
            f.timestamp,
            f.state.as_str(),
            f.total_ms(),
            f.timings.pyramid_ms,
            f.timings.alignment_ms,
            f.keyframe_ms,
            u8::from(f.keyframe),
            f.iterations,
            f.valid_fraction
                .map_or_else(String::new, |v| format!("{v:.4}")),
        );
    }
    let path = out.join("frames.csv");
    std::fs::write(&path, csv).with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

fn summary(r: &Report) -> String {
    let extra = |key: &str| r.extra.get(key).cloned().unwrap_or(serde_json::Value::Null);
    let l = &r.latency_ms;
    let mut lines = vec![
        format!("sequence            {}", r.sequence),
        format!(
            "direct tracking     {} frames (tracked {:.1} %, {} failures, {} keyframes, depth from {})",
            r.frames,
            100.0 * r.tracked_fraction,
            extra("failures"),
            r.keyframes,
            extra("depth_source").as_str().unwrap_or("?"),
        ),
    ];
    match r.ate_rmse_m {
        Some(ate) => lines.push(format!("ATE RMSE (Sim3)     {ate:.4} m")),
        None => lines.push("ATE RMSE (Sim3)     n/a (no ground truth or too few poses)".into()),
    }
    let rpe = extra("rpe_1_frame");
    if let (Some(translation), Some(rotation)) = (
        rpe["translation_rmse_m"].as_f64(),
        rpe["rotation_rmse_deg"].as_f64(),
    ) {
        lines.push(format!(
            "RPE (1 frame, Sim3) translation rmse {translation:.5} m, rotation rmse {rotation:.4} deg"
        ));
    }
    lines.push(format!(
        "tracking latency    mean {:.2} / p50 {:.2} / p95 {:.2} / p99 {:.2} / max {:.2} ms (pyramid + alignment + keyframe, one thread)",
        l.mean, l.p50, l.p95, l.p99, l.max
    ));
    lines.join("\n")
}
