//! Local mapping on a rendered synthetic sequence with an oracle tracker (see `common`): map
//! consistency, point accuracy against the scene, local BA, keyframe culling, fusion, abort.

mod common;

use std::collections::HashSet;
use std::sync::OnceLock;
use std::sync::atomic::{AtomicBool, Ordering};

use common::*;
use local_ba::{LocalMapper, LocalMappingSettings, local_bundle_adjustment};
use map::KeyframeId;

/// Normal-motion keyframes before and after the hovering stretch.
const NORMAL_BEFORE: usize = 12;
const NORMAL_AFTER: usize = 12;
const SEED: u64 = 1;
/// The accuracy target for triangulated points after local BA: median relative depth
/// error along the ground-truth rays.
const MAX_MEDIAN_DEPTH_ERROR: f64 = 0.02;
/// Duplicates are points within 1 % of their depth of each other with matching descriptors.
const DUPLICATE_DISTANCE: f64 = 0.01;

fn frames() -> &'static Frames {
    static FRAMES: OnceLock<Frames> = OnceLock::new();
    FRAMES.get_or_init(Frames::new)
}

fn keyframe_schedule() -> Vec<usize> {
    schedule(NORMAL_BEFORE, HOVER_KEYFRAMES, NORMAL_AFTER)
}

/// The hovering keyframes and the normal one just before them (all near one place).
fn hover_frames() -> Vec<usize> {
    let s = keyframe_schedule();
    let first = 2 + NORMAL_BEFORE - 1;
    s[first..first + HOVER_KEYFRAMES + 1].to_vec()
}

fn standard_run() -> &'static Run {
    static RUN: OnceLock<Run> = OnceLock::new();
    RUN.get_or_init(|| {
        run(
            frames(),
            &keyframe_schedule(),
            mapper(LocalMappingSettings::default()),
            SEED,
        )
    })
}

#[test]
fn the_map_stays_consistent_and_grows() {
    let run = standard_run();
    assert_eq!(run.steps.len(), keyframe_schedule().len() - 2);
    for step in &run.steps {
        assert_eq!(step.invariants, Ok(()), "frame {}", step.frame);
        let r = &step.report;
        assert_eq!(r.keyframe, Some(keyframe_id(step.frame)));
        assert!(
            r.skipped.is_empty(),
            "frame {}: {:?}",
            step.frame,
            r.skipped
        );
        assert!(r.times.total >= r.times.triangulation + r.times.local_ba);
    }
    // Every normal-motion step triangulates new points, and culling works on them.
    let hover: HashSet<usize> = hover_frames().into_iter().collect();
    for step in run.steps.iter().filter(|s| !hover.contains(&s.frame)) {
        assert!(
            step.report.points_created > 50,
            "frame {}: {} points created",
            step.frame,
            step.report.points_created
        );
    }
    let created: usize = run.steps.iter().map(|s| s.report.points_created).sum();
    let culled: usize = run.steps.iter().map(|s| s.report.points_culled).sum();
    assert!(
        culled > 0 && created > culled,
        "{created} created, {culled} culled"
    );
    assert!(run.mapper.map().n_points() > run.initial_points as usize);
}

#[test]
fn triangulated_points_lie_on_the_scene() {
    let run = standard_run();
    let errors = depth_errors(frames(), run.mapper.map(), |id| id.0 >= run.initial_points);
    let median = percentile(&errors, 0.5);
    println!(
        "{} triangulated points: relative depth error median {median:.4}, p75 {:.4}, p90 {:.4}",
        errors.len(),
        percentile(&errors, 0.75),
        percentile(&errors, 0.9)
    );
    assert!(errors.len() > 1000, "{} points", errors.len());
    assert!(median < MAX_MEDIAN_DEPTH_ERROR, "median {median}");
}

#[test]
fn the_exhaustive_search_without_a_vocabulary_also_maps_the_scene() {
    let run = run(
        frames(),
        &keyframe_schedule(),
        LocalMapper::new(LocalMappingSettings::default()),
        SEED,
    );
    for step in &run.steps {
        assert_eq!(step.invariants, Ok(()), "frame {}", step.frame);
    }
    let errors = depth_errors(frames(), run.mapper.map(), |id| id.0 >= run.initial_points);
    let median = percentile(&errors, 0.5);
    println!(
        "exhaustive search: {} points, median depth error {median:.4}",
        errors.len()
    );
    assert!(errors.len() > 1000, "{} points", errors.len());
    assert!(median < MAX_MEDIAN_DEPTH_ERROR, "median {median}");
}

#[test]
fn local_ba_lowers_the_cost_and_holds_the_border_keyframes() {
    let run = standard_run();
    let mut with_border = 0;
    for step in &run.steps {
        let ba = step
            .report
            .ba
            .as_ref()
            .unwrap_or_else(|| panic!("frame {}: no local BA", step.frame));
        assert!(!ba.aborted);
        assert!(ba.iterations > 0);
        assert!(
            ba.final_cost < ba.initial_cost,
            "frame {}: cost {} → {}",
            step.frame,
            ba.initial_cost,
            ba.final_cost
        );
        assert!(ba.local_keyframes.contains(&keyframe_id(step.frame)));
        let origin = run.mapper.map().origin().unwrap();
        assert!(!ba.local_keyframes.contains(&origin));
        for fixed in &ba.fixed_keyframes {
            // Fixed keyframes (borders and the origin) keep their pose bit for bit; only
            // keyframe culling may remove one afterwards.
            if let Some(after) = step.poses_after.get(fixed) {
                assert_eq!(Some(after), step.poses_before.get(fixed), "{fixed} moved");
            }
        }
        let moved = ba
            .local_keyframes
            .iter()
            .filter(|k| step.poses_before.get(k) != step.poses_after.get(k))
            .count();
        assert!(moved > 0, "frame {}: no local keyframe moved", step.frame);
        if ba.fixed_keyframes.iter().any(|&k| k != origin) {
            with_border += 1;
        }
    }
    // Once the camera has turned away from the start, windows have border keyframes.
    assert!(
        with_border >= 5,
        "{with_border} windows with border keyframes"
    );
}

#[test]
fn keyframe_culling_removes_hovering_keyframes_and_never_the_origin() {
    let run = standard_run();
    let map = run.mapper.map();
    let origin = map.origin().unwrap();
    assert_eq!(origin, keyframe_id(0));
    assert!(map.keyframe(origin).is_some());
    let culled: Vec<KeyframeId> = run
        .steps
        .iter()
        .flat_map(|s| s.report.keyframes_culled.iter().copied())
        .collect();
    let hover: Vec<KeyframeId> = hover_frames().into_iter().map(keyframe_id).collect();
    let hover_culled = hover.iter().filter(|k| culled.contains(k)).count();
    println!("culled {culled:?}; hovering keyframes {hover:?}");
    assert!(
        hover_culled >= HOVER_KEYFRAMES / 2,
        "{hover_culled} of the hovering keyframes culled"
    );
    for k in &culled {
        assert!(map.keyframe(*k).is_none());
        // Frames that referred to a culled keyframe can still be placed.
        assert!(map.keyframe_pose(*k).is_some());
    }
    // In normal motion every keyframe brings new views: at most a few are redundant.
    let normal_culled = culled.iter().filter(|k| !hover.contains(k)).count();
    assert!(normal_culled * 4 <= culled.len(), "{culled:?}");
}

#[test]
fn fusion_merges_duplicated_points() {
    let run = standard_run();
    let without = run_without_fusion();
    let fused = duplicate_pairs(run.mapper.map(), DUPLICATE_DISTANCE);
    let unfused = duplicate_pairs(without.mapper.map(), DUPLICATE_DISTANCE);
    let fusions: usize = run.steps.iter().map(|s| s.report.points_fused).sum();
    println!(
        "duplicate pairs: {fused} of {} points with fusion ({fusions} fusions), {unfused} of {} \
         without",
        run.mapper.map().n_points(),
        without.mapper.map().n_points()
    );
    assert!(fusions > 0);
    assert!(
        fused * 1000 <= run.mapper.map().n_points(),
        "{fused} duplicates"
    );
    assert!(unfused >= 10 * fused.max(1), "{unfused} vs {fused}");
}

fn run_without_fusion() -> Run {
    let settings = LocalMappingSettings {
        fusion_neighbours: 0,
        ..LocalMappingSettings::default()
    };
    run(frames(), &keyframe_schedule(), mapper(settings), SEED)
}

#[test]
fn a_set_abort_flag_stops_local_ba_before_its_first_iteration() {
    let run = standard_run();
    let last = keyframe_id(*keyframe_schedule().last().unwrap());
    let settings = LocalMappingSettings::default();
    let mut map = run.mapper.map().clone();
    let before: Vec<_> = map.keyframes().map(|k| k.camera_from_world).collect();
    let report =
        local_bundle_adjustment(&mut map, last, &settings, &AtomicBool::new(true)).unwrap();
    assert!(report.aborted);
    assert_eq!(report.iterations, 0);
    let after: Vec<_> = map.keyframes().map(|k| k.camera_from_world).collect();
    assert_eq!(before, after);

    let mut map = run.mapper.map().clone();
    let report =
        local_bundle_adjustment(&mut map, last, &settings, &AtomicBool::new(false)).unwrap();
    assert!(!report.aborted);
    assert!(report.iterations > 0);
}

#[test]
fn a_waiting_keyframe_makes_the_step_skip_fusion_ba_and_culling() {
    let frames = frames();
    let schedule = keyframe_schedule();
    frames.prefetch(&schedule[..6]);
    let mut runner = Runner::new(
        frames,
        schedule[0],
        schedule[1],
        mapper(LocalMappingSettings::default()),
        SEED,
    );
    for &index in &schedule[2..5] {
        runner.step(index);
    }
    // The pipeline's side: the next keyframe is already queued when this one is processed.
    let flag = runner.mapper.abort_flag();
    flag.store(true, Ordering::Relaxed);
    let (message, _) = runner.message(schedule[5]);
    runner.mapper.process(message).unwrap().unwrap();
    let report = runner.mapper.last_step().clone();
    assert!(
        flag.load(Ordering::Relaxed),
        "process leaves the flag to the pipeline"
    );
    assert_eq!(
        report.skipped,
        vec!["fusion", "local_ba", "keyframe_culling"]
    );
    assert!(report.ba.is_none());
    assert!(
        report.points_created > 0,
        "the first neighbour is always done"
    );
    runner.mapper.map().check_invariants().unwrap();
}

#[test]
fn windows_are_dumped_for_the_ba_benchmark() {
    let frames = frames();
    let schedule = keyframe_schedule();
    let dir = std::env::temp_dir().join(format!("local-ba-windows-{}", std::process::id()));
    let settings = LocalMappingSettings {
        dump_windows: Some(dir.clone()),
        ..LocalMappingSettings::default()
    };
    frames.prefetch(&schedule[..5]);
    let mut runner = Runner::new(frames, schedule[0], schedule[1], mapper(settings), SEED);
    for &index in &schedule[2..5] {
        runner.step(index);
    }
    for step in &runner.steps {
        let ba = step.report.ba.as_ref().unwrap();
        let path = dir.join(format!("window-{:08}.txt", step.frame));
        let window = ba::window::read_window(&path).unwrap();
        assert_eq!(
            window.cameras().len(),
            ba.local_keyframes.len() + ba.fixed_keyframes.len()
        );
        assert_eq!(window.points().len(), ba.points);
        assert_eq!(window.observations().len(), ba.observations);
        let fixed = (0..window.cameras().len())
            .filter(|&i| window.is_camera_fixed(i))
            .count();
        assert_eq!(fixed, ba.fixed_keyframes.len());
    }
    std::fs::remove_dir_all(&dir).unwrap();
}
