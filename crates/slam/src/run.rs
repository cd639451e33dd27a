//! Running a whole sequence, evaluating it against its ground truth and writing the outputs
//! (`trajectory.tum`, `trajectory_online.tum`, `keyframes.tum`, `groundtruth.tum`,
//! `report.json` with ATE, relative error per segment and scale drift, plots).

use std::path::Path;

use dataset::{DatasetError, Sequence};
use eval::{Alignment, AteResult, LatencyStats, Report, SegmentErrors, SegmentLength, Trajectory};
use features::GrayView;
use serde_json::json;
use tracker::{TrackResult, TrackingState};

use crate::{Slam, SlamError, SlamRun, SlamSettings};

/// A frame that could not be read (corrupt or missing image): recorded, not skipped silently.
#[derive(Debug)]
pub struct FrameError {
    pub index: usize,
    pub error: DatasetError,
}

/// Runs every frame of `sequence`; `progress` sees each result as it comes.
pub fn run_sequence(
    sequence: &Sequence,
    settings: SlamSettings,
    mut progress: impl FnMut(&TrackResult),
) -> Result<(SlamRun, Vec<FrameError>), SlamError> {
    run_sequence_with_frames(sequence, settings, |_, result| progress(result))
}

/// [`run_sequence`], with `progress` also seeing the frame each result came from (what a
/// recording keeps).
pub fn run_sequence_with_frames(
    sequence: &Sequence,
    settings: SlamSettings,
    mut progress: impl FnMut(&dataset::Frame, &TrackResult),
) -> Result<(SlamRun, Vec<FrameError>), SlamError> {
    let mut slam = Slam::new(settings)?;
    let mut errors = Vec::new();
    for index in 0..sequence.len() {
        let frame = match sequence.frame(index) {
            Ok(frame) => frame,
            Err(error) => {
                errors.push(FrameError { index, error });
                continue;
            }
        };
        let view = GrayView::from_image(&frame.image).map_err(tracker::TrackerError::from)?;
        let result = slam.track(frame.index, frame.timestamp, view)?;
        progress(&frame, &result);
    }
    Ok((slam.finish()?, errors))
}

/// How a run compares with the ground truth.
#[derive(Debug)]
pub struct Evaluation {
    pub report: Report,
    pub ground_truth: Option<Trajectory>,
    pub refined: Trajectory,
    pub online: Trajectory,
    pub refined_ate: Option<AteResult>,
    pub online_ate: Option<AteResult>,
    /// Relative error and scale ratio of the refined trajectory per segment, for each of
    /// [`SEGMENT_METRES`] and [`SEGMENT_SECONDS`] that fits in the path.
    pub segments: Vec<SegmentErrors>,
}

/// Segment lengths of the relative-error and scale-drift figures: 10 m (synthetic scenes, a
/// KITTI clip's turn) and 100 m (the KITTI devkit's shortest).
pub const SEGMENT_METRES: [f64; 2] = [10.0, 100.0];
/// And a fixed frame gap of this many seconds' worth of frames, for short indoor clips whose
/// path is shorter than 10 m (ICL-NUIM kt3: 1.5 m).
pub const SEGMENT_SECONDS: f64 = 1.0;

fn segments_of(refined: &Trajectory, gt: &Trajectory, frame_rate_hz: f64) -> Vec<SegmentErrors> {
    let frames = (SEGMENT_SECONDS * frame_rate_hz).round().max(1.0) as usize;
    SEGMENT_METRES
        .iter()
        .map(|&m| SegmentLength::Metres(m))
        .chain([SegmentLength::Frames(frames)])
        .filter_map(|length| eval::segment_errors(refined, gt, length, Alignment::Sim3).ok())
        .filter(|s| !s.segments.is_empty())
        .collect()
}

fn stats_json(stats: &eval::ErrorStats) -> serde_json::Value {
    let finite = |v: f64| v.is_finite().then_some(v);
    json!({"min": finite(stats.min), "median": finite(stats.median), "mean": finite(stats.mean), "max": finite(stats.max)})
}

fn trajectory(poses: &[(usize, f64, nalgebra::Isometry3<f64>)]) -> Trajectory {
    let mut t = Trajectory::default();
    for &(_, stamp, pose) in poses {
        t.push(stamp, pose);
    }
    t
}

fn latency_json(stats: &LatencyStats) -> serde_json::Value {
    json!({"mean": stats.mean, "p50": stats.p50, "p95": stats.p95, "p99": stats.p99, "max": stats.max})
}

/// Evaluates a run: ATE after Sim(3) alignment (monocular) of the refined and the online
/// trajectory, latency statistics per stage, tracked fraction, map size.
pub fn evaluate(
    run: &SlamRun,
    sequence: &Sequence,
    errors: &[FrameError],
    mode: &str,
) -> Evaluation {
    let refined = trajectory(&run.refined);
    let online = trajectory(&run.online);
    let ground_truth = sequence.has_ground_truth().then(|| {
        let mut t = Trajectory::default();
        for (i, pose) in sequence.ground_truth.iter().enumerate() {
            if let Some(pose) = pose {
                t.push(sequence.timestamps[i], *pose);
            }
        }
        t
    });
    let refined_ate = ground_truth
        .as_ref()
        .and_then(|gt| eval::ate(&refined, gt, Alignment::Sim3).ok());
    let online_ate = ground_truth
        .as_ref()
        .and_then(|gt| eval::ate(&online, gt, Alignment::Sim3).ok());
    let segments = ground_truth.as_ref().map_or_else(Vec::new, |gt| {
        segments_of(&refined, gt, sequence.frame_rate_hz.unwrap_or(30.0))
    });

    let results: Vec<&TrackResult> = run.frames.iter().map(|f| &f.result).collect();
    let per_stage = |f: fn(&TrackResult) -> f64| {
        LatencyStats::from_samples(&results.iter().map(|r| f(r)).collect::<Vec<_>>())
    };
    let total = per_stage(|r| r.timings.total_ms);
    let mut report = Report::new(sequence.name.clone(), Alignment::Sim3);
    report.frames = sequence.len() as u64;
    // A frame counts as tracked when tracking output a pose for it, from the frame that
    // completed initialisation on (ORB-SLAM's saved trajectories count the same frames; the
    // first frame of the initial pair is placed in the refined trajectory but not counted).
    report.tracked_fraction = if sequence.is_empty() {
        0.0
    } else {
        run.online.len() as f64 / sequence.len() as f64
    };
    report.ate_rmse_m = refined_ate.as_ref().map(|a| a.rmse);
    report.latency_ms = eval::LatencyMs::from(total);
    report.bandwidth = eval::BandwidthSummary {
        up_mb_s: 0.0,
        down_mb_s: 0.0,
        total_mb_s: 0.0,
    };
    report.keyframes = run.map.n_keyframes() as u64;
    report.map_points = run.map.n_points() as u64;
    let path_length = ground_truth.as_ref().map(|gt| gt.path_length());
    let first_tracked = run.online.first().map(|r| r.0);
    let initialised_at = results
        .iter()
        .find(|r| r.state == TrackingState::Ok)
        .map(|r| r.frame_index);
    let count = |state: TrackingState| results.iter().filter(|r| r.state == state).count();
    let mapping = LatencyStats::from_samples(&run.mapping_ms);
    let extra = &mut report.extra;
    extra.insert("mode".into(), json!(mode));
    extra.insert(
        "ate_online_rmse_m".into(),
        json!(online_ate.as_ref().map(|a| a.rmse)),
    );
    extra.insert(
        "ate_refined_matched".into(),
        json!(refined_ate.as_ref().map(|a| a.matched)),
    );
    extra.insert("path_length_m".into(), json!(path_length));
    extra.insert(
        "ate_percent_of_path".into(),
        json!(match (&refined_ate, path_length) {
            (Some(a), Some(l)) if l > 0.0 => Some(100.0 * a.rmse / l),
            _ => None,
        }),
    );
    let mut by_length = serde_json::Map::new();
    for s in &segments {
        by_length.insert(
            s.length.label(),
            json!({
                "count": s.segments.len(),
                "translation_error_percent": stats_json(&s.translation_error_percent),
                "rotation_error_deg_per_m": stats_json(&s.rotation_error_deg_per_m),
                "scale_ratio": stats_json(&s.scale_ratio),
            }),
        );
    }
    extra.insert("segments".into(), serde_json::Value::Object(by_length));
    // The headline scale drift: the shortest segments that have ratios (10 m, else the frame gap).
    let drift = segments
        .iter()
        .filter(|s| s.scale_ratio.median.is_finite())
        .min_by_key(|s| match s.length {
            SegmentLength::Metres(m) if m <= SEGMENT_METRES[0] => 0,
            SegmentLength::Frames(_) => 1,
            SegmentLength::Metres(_) => 2,
        });
    extra.insert(
        "scale_drift".into(),
        drift.map_or(serde_json::Value::Null, |s| {
            let mut value = stats_json(&s.scale_ratio);
            value["segments"] = json!(s.length.label());
            value
        }),
    );
    extra.insert("first_tracked_frame".into(), json!(first_tracked));
    extra.insert("initialised_at_frame".into(), json!(initialised_at));
    let tracked_after_init = initialised_at.map(|first| {
        let after: Vec<_> = results.iter().filter(|r| r.frame_index >= first).collect();
        after
            .iter()
            .filter(|r| r.world_from_camera.is_some())
            .count() as f64
            / after.len().max(1) as f64
    });
    extra.insert(
        "tracked_fraction_after_init".into(),
        json!(tracked_after_init),
    );
    extra.insert(
        "states".into(),
        json!({
            "NOT_INITIALISED": count(TrackingState::NotInitialised),
            "OK": count(TrackingState::Ok),
            "RECENTLY_LOST": count(TrackingState::RecentlyLost),
            "LOST": count(TrackingState::Lost),
        }),
    );
    extra.insert(
        "stage_ms".into(),
        json!({
            "extraction": latency_json(&per_stage(|r| r.timings.extraction_ms)),
            "matching": latency_json(&per_stage(|r| r.timings.matching_ms)),
            "pose_estimation": latency_json(&per_stage(|r| r.timings.pose_estimation_ms)),
            "pose_optimisation": latency_json(&per_stage(|r| r.timings.pose_optimisation_ms)),
        }),
    );
    // Poses that missed the tracker's deadline (`TrackResult::missed_deadline`; in the process
    // deployment frame published → pose published), and which frames they were.
    let missed: Vec<usize> = results
        .iter()
        .filter(|r| r.missed_deadline)
        .map(|r| r.frame_index)
        .collect();
    extra.insert(
        "late_frames".into(),
        json!({
            "count": missed.len(),
            "fraction": missed.len() as f64 / results.len().max(1) as f64,
            "frames": missed,
        }),
    );
    extra.insert("local_mapping_ms".into(), latency_json(&mapping));
    extra.insert("maps_retired".into(), json!(run.retired_maps.len()));
    extra.insert(
        "frame_errors".into(),
        json!(
            errors
                .iter()
                .map(|e| json!({"frame": e.index, "error": e.error.to_string()}))
                .collect::<Vec<_>>()
        ),
    );
    Evaluation {
        report,
        ground_truth,
        refined,
        online,
        refined_ate,
        online_ate,
        segments,
    }
}

/// Writes the trajectories, the report and the plots into `dir` (created if needed).
pub fn write_outputs(
    dir: &Path,
    run: &SlamRun,
    evaluation: &Evaluation,
) -> Result<(), eval::EvalError> {
    std::fs::create_dir_all(dir).map_err(|source| eval::EvalError::Io {
        path: dir.to_path_buf(),
        source,
    })?;
    evaluation.refined.write_tum(dir.join("trajectory.tum"))?;
    evaluation
        .online
        .write_tum(dir.join("trajectory_online.tum"))?;
    let mut keyframes = Trajectory::default();
    for &(stamp, pose) in &run.keyframes {
        keyframes.push(stamp, pose);
    }
    keyframes.write_tum(dir.join("keyframes.tum"))?;
    if let Some(gt) = &evaluation.ground_truth {
        // The ground truth at the timestamps that have an estimate.
        let mut at_frames = Trajectory::default();
        let estimated: std::collections::BTreeSet<u64> = evaluation
            .refined
            .stamps
            .iter()
            .map(|s| s.to_bits())
            .collect();
        for (stamp, pose) in gt.stamps.iter().zip(&gt.poses) {
            if estimated.contains(&stamp.to_bits()) {
                at_frames.push(*stamp, *pose);
            }
        }
        at_frames.write_tum(dir.join("groundtruth.tum"))?;
        if let Some(ate) = &evaluation.refined_ate {
            let aligned = evaluation.refined.transformed(&ate.alignment);
            eval::plot::trajectory_top_view(
                dir.join("trajectory.png"),
                &aligned,
                gt,
                &format!(
                    "{} — ATE {:.3} m (Sim3)",
                    evaluation.report.sequence, ate.rmse
                ),
            )?;
            eval::plot::error_over_time(
                dir.join("ate_over_time.png"),
                &ate.stamps,
                &ate.errors,
                "ATE over time",
            )?;
        }
        let ratios: Vec<(String, Vec<(f64, f64)>)> = evaluation
            .segments
            .iter()
            .map(|s| {
                let points = s
                    .segments
                    .iter()
                    .filter_map(|g| g.scale_ratio.map(|r| (g.start_distance_m, r)))
                    .collect();
                (format!("{} segments", s.length.label()), points)
            })
            .filter(|(_, points): &(String, Vec<(f64, f64)>)| !points.is_empty())
            .collect();
        if !ratios.is_empty() {
            let series: Vec<(&str, &[(f64, f64)])> = ratios
                .iter()
                .map(|(name, points)| (name.as_str(), points.as_slice()))
                .collect();
            eval::plot::scale_over_distance(
                dir.join("scale_over_distance.png"),
                &format!(
                    "{} — scale: estimated / true segment length (Sim3)",
                    evaluation.report.sequence
                ),
                &series,
            )?;
        }
    }
    let total: Vec<(f64, f64)> = run
        .frames
        .iter()
        .map(|f| (f.result.timestamp, f.result.timings.total_ms))
        .collect();
    let extraction: Vec<(f64, f64)> = run
        .frames
        .iter()
        .map(|f| (f.result.timestamp, f.result.timings.extraction_ms))
        .collect();
    eval::plot::series_over_time(
        dir.join("latency.png"),
        "Tracking latency per frame",
        "ms",
        &[("total", &total), ("ORB extraction", &extraction)],
    )?;
    evaluation.report.write_json(dir.join("report.json"))?;
    write_mapping_log(&dir.join("mapping.csv"), run).map_err(|source| eval::EvalError::Io {
        path: dir.join("mapping.csv"),
        source,
    })?;
    write_frame_log(&dir.join("frames.csv"), run).map_err(|source| eval::EvalError::Io {
        path: dir.join("frames.csv"),
        source,
    })?;
    Ok(())
}

/// One line per local-mapping step.
fn write_mapping_log(path: &Path, run: &SlamRun) -> std::io::Result<()> {
    use std::fmt::Write as _;
    let mut text = String::from(
        "step,keyframe,total_ms,ba_ms,dropped,culled,created,fused,obs_fused,kf_culled,ba_iterations,ba_initial_cost,ba_final_cost,ba_outliers,keyframes,points\n",
    );
    for (i, s) in run.mapping_steps.iter().enumerate() {
        let (it, c0, c1, out) = s.ba.as_ref().map_or((0, 0.0, 0.0, 0), |b| {
            (
                b.iterations,
                b.initial_cost,
                b.final_cost,
                b.outliers_removed,
            )
        });
        let _ = writeln!(
            text,
            "{i},{},{:.3},{:.3},{},{},{},{},{},{},{it},{c0:.1},{c1:.1},{out},{},{}",
            s.keyframe.map_or(String::new(), |k| k.0.to_string()),
            s.times.total.as_secs_f64() * 1e3,
            s.times.local_ba.as_secs_f64() * 1e3,
            s.associations_dropped,
            s.points_culled,
            s.points_created,
            s.points_fused,
            s.observations_fused,
            s.keyframes_culled.len(),
            s.n_keyframes,
            s.n_points,
        );
    }
    std::fs::write(path, text)
}

/// One line per frame: state, matches, keyframe, stage timings and any note.
fn write_frame_log(path: &Path, run: &SlamRun) -> std::io::Result<()> {
    use std::fmt::Write as _;
    let mut text = String::from(
        "frame,timestamp,state,features,tracked_points,keyframe,map_epoch,extraction_ms,matching_ms,pose_estimation_ms,pose_optimisation_ms,total_ms,kind,local_map_ms,initialisation_ms,relocalisation_ms,init_check_ms,keyframe_ms,missed_deadline,placed_late,mm_matches,mm_inliers,ref_matches,ref_inliers,local_kfs,local_points,in_view,local_matches,local_inliers,note\n",
    );
    for f in &run.frames {
        let r = &f.result;
        let t = &r.timings;
        let _ = writeln!(
            text,
            "{},{},{},{},{},{},{},{:.3},{:.3},{:.3},{:.3},{:.3},{},{:.3},{:.3},{:.3},{:.3},{:.3},{},{},{},{},{},{},{},{},{},{},{},\"{}\"",
            r.frame_index,
            r.timestamp,
            r.state.as_str(),
            r.features,
            r.tracked_points,
            r.keyframe.map_or(String::new(), |k| k.0.to_string()),
            r.map_epoch,
            t.extraction_ms,
            t.matching_ms,
            t.pose_estimation_ms,
            t.pose_optimisation_ms,
            t.total_ms,
            t.kind(r.keyframe.is_some()),
            t.local_map_ms,
            t.initialisation_ms,
            t.relocalisation_ms,
            t.init_check_ms,
            t.keyframe_ms,
            u8::from(r.missed_deadline),
            u8::from(f.late),
            r.diagnostics.motion_model_matches,
            r.diagnostics.motion_model_inliers,
            r.diagnostics.reference_matches,
            r.diagnostics.reference_inliers,
            r.diagnostics.local_keyframes,
            r.diagnostics.local_map_points,
            r.diagnostics.local_map_in_view,
            r.diagnostics.local_map_matches,
            r.diagnostics.local_map_inliers,
            r.note.as_deref().unwrap_or("").replace('"', "'"),
        );
    }
    std::fs::write(path, text)
}
