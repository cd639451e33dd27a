//! `mobile run SPEC --tracking direct` end to end: the binary runs the direct tracker on a
//! short synthetic prefix (renderer depth) and writes what a feature run writes — report.json
//! with the tracked fraction, Sim(3) ATE and latency with its stages, the TUM trajectory, the
//! plots, frames.csv and the MCAP recording.

use std::path::Path;
use std::process::Command;

/// 60 frames (2 s, ~2.4 m of path) of the built-in loop: a prefix (`--frames`), not the whole
/// path squeezed into 60 frames.
const SPEC: &str = "synthetic:warehouse-loop";
const FRAMES: usize = 60;
/// Measured with this command (2026-12-25): 60 of 60 frames with a pose, 0 failures, 6
/// keyframes, ATE 0.00048 m; on 300 frames 300/300 and ATE 0.0012 m (direct-report.md).
/// One lost frame in 60 would already be a regression of renderer-depth tracking, so the
/// bound allows none beyond the first.
const MIN_TRACKED_FRACTION: f64 = (FRAMES - 1) as f64 / FRAMES as f64;
/// Ten times the measured 60-frame ATE: a wrong scale or a drifting pose gives centimetres.
const MAX_ATE_M: f64 = 0.005;

fn mobile(out: &Path, extra: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_mobile"))
        .args(["run", SPEC, "--tracking", "direct", "--quiet"])
        .args(["--frames", &format!("0..{FRAMES}")])
        .args(extra)
        .arg("--out")
        .arg(out)
        .output()
        .expect("mobile starts")
}

fn succeeded(run: &std::process::Output) -> String {
    let stdout = String::from_utf8_lossy(&run.stdout).into_owned();
    assert!(
        run.status.success(),
        "mobile failed: {}\n{stdout}\n{}",
        run.status,
        String::from_utf8_lossy(&run.stderr)
    );
    stdout
}

fn report(out: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(out.join("report.json")).expect("report.json");
    serde_json::from_str(&text).expect("report.json is JSON")
}

fn stats(value: &serde_json::Value, what: &str) -> [f64; 5] {
    let field = |k: &str| {
        value[k]
            .as_f64()
            .unwrap_or_else(|| panic!("{what}.{k} is a number: {value}"))
    };
    [
        field("mean"),
        field("p50"),
        field("p95"),
        field("p99"),
        field("max"),
    ]
}

#[test]
fn direct_run_writes_the_feature_runs_outputs() {
    let dir = tempfile::tempdir().expect("temp dir");
    let out = dir.path().join("direct");
    let stdout = succeeded(&mobile(&out, &[]));
    let report = report(&out);
    assert_eq!(report["frames"], FRAMES);
    assert_eq!(report["tracking"], "direct");
    assert_eq!(report["depth_source"], "renderer");
    assert_eq!(report["alignment"], "sim3", "{report}");
    let tracked = report["tracked_fraction"]
        .as_f64()
        .expect("tracked_fraction");
    assert!(
        tracked >= MIN_TRACKED_FRACTION,
        "tracked {tracked} < {MIN_TRACKED_FRACTION}"
    );
    let states = &report["states"];
    let counted: u64 = ["NOT_INITIALISED", "OK", "RECENTLY_LOST", "LOST"]
        .iter()
        .map(|k| states[k].as_u64().expect("state count"))
        .sum();
    assert_eq!(counted, FRAMES as u64, "{states}");
    assert_eq!(
        states["OK"].as_f64().expect("OK count") / FRAMES as f64,
        tracked
    );
    let ate = report["ate_rmse_m"]
        .as_f64()
        .expect("ATE with ground truth");
    assert!(ate < MAX_ATE_M, "ATE {ate} m >= {MAX_ATE_M} m");
    assert!(
        report["rpe_1_frame"]["translation_rmse_m"]
            .as_f64()
            .is_some()
    );
    assert!(report["keyframes"].as_u64().expect("keyframes") >= 2);

    // Latency: ordered percentiles of positive times, and the stages that make them up.
    let [mean, p50, p95, p99, max] = stats(&report["latency_ms"], "latency_ms");
    assert!(mean > 0.0 && p50 > 0.0, "{}", report["latency_ms"]);
    assert!(
        p50 <= p95 && p95 <= p99 && p99 <= max,
        "{}",
        report["latency_ms"]
    );
    for stage in ["pyramid", "alignment", "keyframe"] {
        let [_, _, _, _, stage_max] = stats(&report["stage_ms"][stage], stage);
        assert!(
            stage_max <= max + 1e-9,
            "{stage} max {stage_max} > total {max}"
        );
    }

    // The trajectory holds one TUM row per frame with a pose.
    let tum = std::fs::read_to_string(out.join("trajectory.tum")).expect("trajectory.tum");
    let rows: Vec<&str> = tum
        .lines()
        .filter(|l| !l.starts_with('#') && !l.trim().is_empty())
        .collect();
    assert_eq!(rows.len() as f64, tracked * FRAMES as f64);
    assert!(rows.iter().all(|r| r.split_whitespace().count() == 8));
    let gt = std::fs::read_to_string(out.join("groundtruth.tum")).expect("groundtruth.tum");
    assert_eq!(
        gt.lines()
            .filter(|l| !l.starts_with('#') && !l.trim().is_empty())
            .count(),
        rows.len()
    );
    for plot in ["trajectory.png", "ate_over_time.png", "latency.png"] {
        let bytes = std::fs::read(out.join(plot)).unwrap_or_else(|e| panic!("{plot}: {e}"));
        assert!(bytes.starts_with(b"\x89PNG"), "{plot} is not a PNG");
    }
    let csv = std::fs::read_to_string(out.join("frames.csv")).expect("frames.csv");
    assert_eq!(csv.lines().count(), FRAMES + 1);

    // The recording: every frame, its stats and the keyframes.
    let recording = recording::read(out.join("run.mcap")).expect("run.mcap reads");
    assert!(recording.damage.is_none(), "{:?}", recording.damage);
    assert_eq!(recording.inputs.len(), FRAMES);
    assert_eq!(recording.stats.len(), FRAMES);
    assert_eq!(
        recording.keyframes.len() as u64,
        report["keyframes"].as_u64().expect("keyframes")
    );
    assert!(stdout.contains("ATE RMSE (Sim3)"), "{stdout}");
}

/// Measured (2026-12-25, `--offload-frames dct:50 --link wifi`): 60/60 frames, ATE 0.0006 m
/// (0.0005 m from raw frames), 18 396 bytes per frame; dct:300 (2.1 kB) still 60/60, 0.0045 m.
#[test]
fn direct_run_tracks_offloaded_frames_and_reports_the_link() {
    let dir = tempfile::tempdir().expect("temp dir");
    let out = dir.path().join("offload");
    let stdout = succeeded(&mobile(
        &out,
        &[
            "--offload-frames",
            "dct:50",
            "--link",
            "unlimited",
            "--record",
            "off",
        ],
    ));
    let report = report(&out);
    let tracked = report["tracked_fraction"]
        .as_f64()
        .expect("tracked_fraction");
    assert!(tracked >= MIN_TRACKED_FRACTION, "tracked {tracked}");
    let ate = report["ate_rmse_m"].as_f64().expect("ATE");
    assert!(ate < MAX_ATE_M, "ATE {ate} m");
    let offload = &report["offload"];
    assert_eq!(offload["codec"], "dct:50");
    assert_eq!(offload["frames"], FRAMES);
    let total = offload["bytes_per_frame"]["total"]
        .as_u64()
        .expect("total bytes");
    let link = &offload["link"];
    assert_eq!(link["profile"], "unlimited");
    // Every frame crossed the link with its 4-byte length.
    assert_eq!(
        link["bytes_up"].as_u64(),
        Some(total + 4 * FRAMES as u64),
        "{link}"
    );
    assert_eq!(link["frame_ms_list"].as_array().map(Vec::len), Some(FRAMES));
    assert!(stdout.contains("offload link"), "{stdout}");
}
