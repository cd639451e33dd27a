//! The viewer rendered headlessly (CPU renderer, no GPU, no display) on a recording of a short
//! synthetic run made here with the SLAM pipeline: compared with the expected screenshot
//! (`fixtures/viewer/screenshot.png`, also the README's) within a tolerance, and checked to
//! show the trajectory, the map points and the keyframes by counting their colours' pixels in
//! the 3-D view. `UPDATE_SNAPSHOTS=1` rewrites the expected screenshot.

use std::path::{Path, PathBuf};

use egui::{Color32, Rect};
use nalgebra::Isometry3;
use recording::{FrameStats, LogLevel, RecordOptions, Recorder, SequenceInfo};
use viewer::app::{GROUND_TRUTH, agent_colours};
use viewer::software::Canvas;
use viewer::source::StaticSource;
use viewer::{AgentId, Headless, RecordingSource, ViewerApp, ViewerSource};

const SPEC: &str = "synthetic:warehouse-loop?frames=70";
const WIDTH: usize = 1024;
const HEIGHT: usize = 640;

fn settings(sequence: &dataset::Sequence) -> slam::SlamSettings {
    slam::SlamSettings {
        tracker: tracker::TrackerSettings::new(sequence.camera, 30.0),
        mapping: local_ba::LocalMappingSettings::default(),
        mode: slam::MappingMode::Sequential,
    }
}

/// Records a run as `mobile run` does: every frame with its image, stats and pose, the
/// keyframes each time one is made, the final map at the end.
fn record_run(path: &Path) {
    let sequence = synth::open_sequence(SPEC, &dataset::SpecOptions::default()).unwrap();
    let info = SequenceInfo {
        name: sequence.name.clone(),
        camera: sequence.camera,
        frame_rate_hz: sequence.frame_rate_hz,
    };
    let mut recorder = Recorder::create(path, &info, RecordOptions::default()).unwrap();
    let mut keyframes: Vec<Isometry3<f64>> = Vec::new();
    let (run, errors) =
        slam::run::run_sequence_with_frames(&sequence, settings(&sequence), |frame, result| {
            let gt = sequence.ground_truth.get(frame.index).copied().flatten();
            recorder
                .frame(frame.index, frame.timestamp, &frame.image, gt)
                .unwrap();
            recorder
                .stats(FrameStats {
                    index: frame.index,
                    timestamp_s: frame.timestamp,
                    state: result.state.as_str().into(),
                    tracked_points: result.tracked_points,
                    features: result.features,
                    keyframe: result.keyframe.map(|k| k.0),
                    map_epoch: result.map_epoch,
                    latency_ms: result.timings.total_ms,
                    stages_ms: Default::default(),
                    world_from_camera: result.world_from_camera,
                })
                .unwrap();
            if let (Some(_), Some(pose)) = (result.keyframe, result.world_from_camera) {
                keyframes.push(pose);
                recorder
                    .keyframes(frame.timestamp, keyframes.clone())
                    .unwrap();
            }
            if let Some(note) = &result.note {
                recorder
                    .log(frame.timestamp, LogLevel::Info, note.clone())
                    .unwrap();
            }
        })
        .unwrap();
    assert!(errors.is_empty());
    let end = run.online.last().map_or(0.0, |&(_, t, _)| t);
    recorder
        .keyframes(end, run.keyframes.iter().map(|&(_, p)| p).collect())
        .unwrap();
    recorder
        .points(end, run.map.points().map(|p| p.position).collect())
        .unwrap();
    recorder.finish().unwrap();
}

/// The recording, made once per run of this test binary.
fn recording() -> PathBuf {
    static PATH: std::sync::OnceLock<PathBuf> = std::sync::OnceLock::new();
    PATH.get_or_init(|| {
        // Beside the rendered screenshot, to open it in the viewer after a failure.
        let path = Path::new(env!("CARGO_TARGET_TMPDIR")).join("viewer-test-run.mcap");
        record_run(&path);
        path
    })
    .clone()
}

/// The viewer on a recording's data, under a fixed description (not the temporary path).
fn app_for(path: &Path) -> ViewerApp {
    let source = RecordingSource::open(path).unwrap();
    ViewerApp::new(Box::new(StaticSource {
        description: "recording run.mcap".into(),
        data: source.data().clone(),
    }))
}

fn render(app: &mut ViewerApp) -> Canvas {
    let mut headless = Headless::new(WIDTH, HEIGHT, 1.0);
    headless.frame(|ui| app.ui(ui));
    headless.frame(|ui| app.ui(ui)).0
}

/// Pixels of `colour` (each channel within 8) inside `rect`.
fn count(canvas: &Canvas, rect: Rect, colour: Color32) -> usize {
    let target = colour.to_array();
    let (x0, x1) = (
        rect.left().max(0.0) as usize,
        (rect.right() as usize).min(canvas.width),
    );
    let (y0, y1) = (
        rect.top().max(0.0) as usize,
        (rect.bottom() as usize).min(canvas.height),
    );
    (y0..y1)
        .flat_map(|y| (x0..x1).map(move |x| (x, y)))
        .filter(|&(x, y)| {
            let p = canvas.pixels[y * canvas.width + x];
            (0..3).all(|k| p[k].abs_diff(target[k]) <= 8)
        })
        .count()
}

struct Counts {
    trajectory: usize,
    points: usize,
    keyframes: usize,
    ground_truth: usize,
}

fn counts(canvas: &Canvas, rect: Rect) -> Counts {
    let colours = agent_colours(AgentId(0));
    Counts {
        trajectory: count(canvas, rect, colours.trajectory),
        points: count(canvas, rect, colours.points),
        keyframes: count(canvas, rect, colours.keyframes),
        ground_truth: count(canvas, rect, GROUND_TRUTH),
    }
}

// Below these a layer counts as missing from the 3-D view. Measured on this run: trajectory
// 834 px (3 px wide, partly under the ground truth), map points 6 008, keyframes 223, ground
// truth 610; with a layer hidden its count is 0 (second test).
const MIN_TRAJECTORY_PIXELS: usize = 400;
const MIN_POINT_PIXELS: usize = 400;
const MIN_KEYFRAME_PIXELS: usize = 100;
const MIN_GROUND_TRUTH_PIXELS: usize = 200;

/// Pixels whose largest channel difference exceeds 32, inside `rect`.
fn differing(a: &Canvas, b: &Canvas, rect: Rect) -> usize {
    let (x0, x1) = (
        rect.left().max(0.0) as usize,
        (rect.right() as usize).min(a.width),
    );
    let (y0, y1) = (
        rect.top().max(0.0) as usize,
        (rect.bottom() as usize).min(a.height),
    );
    (y0..y1)
        .flat_map(|y| (x0..x1).map(move |x| y * a.width + x))
        .filter(|&i| (0..4).any(|k| a.pixels[i][k].abs_diff(b.pixels[i][k]) > 32))
        .count()
}

/// The expected screenshot dimmed, with the pixels that differ in red (for looking at a failure).
fn write_difference(actual: &Canvas, expected: &Canvas, path: &Path) {
    let mut picture = expected.clone();
    for (p, a) in picture.pixels.iter_mut().zip(&actual.pixels) {
        let differs = (0..4).any(|k| p[k].abs_diff(a[k]) > 32);
        *p = if differs {
            [255, 0, 0, 255]
        } else {
            [p[0] / 3, p[1] / 3, p[2] / 3, 255]
        };
    }
    picture.to_image().save(path).unwrap();
}

fn expected_path() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fixtures/viewer/screenshot.png")
}

fn load(path: &Path) -> Canvas {
    let image = image::open(path)
        .unwrap_or_else(|e| {
            panic!(
                "{}: {e} (UPDATE_SNAPSHOTS=1 cargo test --release -p viewer --test screenshot writes it)",
                path.display()
            )
        })
        .into_rgba8();
    Canvas {
        width: image.width() as usize,
        height: image.height() as usize,
        pixels: image.pixels().map(|p| p.0).collect(),
    }
}

#[test]
fn the_viewer_on_a_recorded_run_matches_its_screenshot_and_shows_map_and_trajectory() {
    let mut app = app_for(&recording());
    let canvas = render(&mut app);
    let view = app.view_rect().expect("the 3-D view was laid out");
    let found = counts(&canvas, view);
    let actual = Path::new(env!("CARGO_TARGET_TMPDIR")).join("viewer-screenshot.png");
    canvas.to_image().save(&actual).unwrap();
    println!(
        "3-D view {view:?}: trajectory {} px, points {} px, keyframes {} px, ground truth {} px; rendered: {}",
        found.trajectory,
        found.points,
        found.keyframes,
        found.ground_truth,
        actual.display()
    );
    assert!(
        found.trajectory >= MIN_TRAJECTORY_PIXELS,
        "the trajectory is missing from the 3-D view"
    );
    assert!(
        found.points >= MIN_POINT_PIXELS,
        "the map points are missing from the 3-D view"
    );
    assert!(
        found.keyframes >= MIN_KEYFRAME_PIXELS,
        "the keyframes are missing from the 3-D view"
    );
    assert!(
        found.ground_truth >= MIN_GROUND_TRUTH_PIXELS,
        "the ground truth is missing from the 3-D view"
    );

    let expected_path = expected_path();
    if std::env::var_os("UPDATE_SNAPSHOTS").is_some() {
        canvas.to_image().save(&expected_path).unwrap();
        println!("wrote {}", expected_path.display());
        return;
    }
    let expected = load(&expected_path);
    assert_eq!((expected.width, expected.height), (WIDTH, HEIGHT));
    let whole = Rect::from_min_size(egui::Pos2::ZERO, egui::vec2(WIDTH as f32, HEIGHT as f32));
    write_difference(&canvas, &expected, &actual.with_extension("diff.png"));
    let in_view = differing(&canvas, &expected, view);
    let in_all = differing(&canvas, &expected, whole);
    let view_pixels = (view.width() * view.height()) as usize;
    println!(
        "differing pixels: {in_view} of {view_pixels} in the 3-D view, {in_all} of {} in all",
        WIDTH * HEIGHT
    );
    // The 3-D view is the run's (sequential mode: the same trajectory and map every time); the
    // latency timeline and its p50/p95/p99 labels are measured times and move a little.
    assert!(
        in_view * 200 <= view_pixels,
        "the 3-D view differs from the expected screenshot in {in_view} pixels (> 0.5 %); compare {} with {}",
        actual.display(),
        expected_path.display()
    );
    assert!(
        in_all * 100 <= WIDTH * HEIGHT * 3,
        "the screenshot differs from the expected one in {in_all} pixels (> 3 %); compare {} with {}",
        actual.display(),
        expected_path.display()
    );
}

#[test]
fn the_pixel_checks_fail_when_the_trajectory_or_the_map_points_are_not_drawn() {
    let mut app = app_for(&recording());
    app.layers.trajectory = false;
    app.layers.points = false;
    app.layers.keyframes = false;
    app.layers.ground_truth = false;
    let canvas = render(&mut app);
    let found = counts(&canvas, app.view_rect().unwrap());
    assert!(
        found.trajectory < MIN_TRAJECTORY_PIXELS,
        "{} trajectory pixels with the trajectory hidden",
        found.trajectory
    );
    assert!(
        found.points < MIN_POINT_PIXELS,
        "{} point pixels with the points hidden",
        found.points
    );
    assert!(found.keyframes < MIN_KEYFRAME_PIXELS);
    assert!(found.ground_truth < MIN_GROUND_TRUTH_PIXELS);
}

#[test]
fn scrubbing_back_shows_less_of_the_trajectory() {
    let mut app = app_for(&recording());
    let end = render(&mut app);
    let view = app.view_rect().unwrap();
    let (start, stop) = app.data().time_range();
    app.set_time(start + (stop - start) * 0.4);
    let earlier = render(&mut app);
    let (at_end, before) = (
        counts(&end, view).trajectory,
        counts(&earlier, view).trajectory,
    );
    assert!(
        before < at_end,
        "trajectory pixels {before} at 40 % of the run, {at_end} at its end"
    );
}

#[test]
fn a_truncated_recording_shows_what_was_read_with_a_warning() {
    let bytes = std::fs::read(recording()).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 6 / 10]).unwrap();
    let source = RecordingSource::open(&cut).unwrap();
    let data = source.data();
    assert!(
        data.warnings.iter().any(|w| w.contains("damaged")),
        "warnings: {:?}",
        data.warnings
    );
    assert!(
        !data.agents[0].estimate.is_empty(),
        "the poses before the cut are shown"
    );
    let mut app = ViewerApp::new(Box::new(source));
    let canvas = render(&mut app);
    assert_eq!(canvas.pixels.len(), WIDTH * HEIGHT);
}

#[test]
fn a_missing_file_is_a_clear_error() {
    let error = RecordingSource::open("/nonexistent/run.mcap")
        .err()
        .expect("no such file");
    assert_eq!(error.to_string(), "/nonexistent/run.mcap: no such file");
}

#[test]
fn a_file_that_is_not_a_recording_is_an_error_not_a_crash() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("junk.mcap");
    std::fs::write(&path, b"not an mcap file at all").unwrap();
    let error = RecordingSource::open(&path).err().expect("not a recording");
    assert!(
        error.to_string().contains("cannot open the recording"),
        "{error}"
    );
}
