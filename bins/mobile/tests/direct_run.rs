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

fn mobile(out: &Path) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_mobile"))
        .args(["run", SPEC, "--tracking", "direct", "--quiet"])
        .args(["--frames", &format!("0..{FRAMES}")])
        .arg("--out")
        .arg(out)
        .output()
        .expect("mobile starts")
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
    let run = mobile(&out);
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(
        run.status.success(),
        "mobile failed: {}\n{stdout}\n{}",
        run.status,
        String::from_utf8_lossy(&run.stderr)
    );

    let text = std::fs::read_to_string(out.join("report.json")).expect("report.json");
    let report: serde_json::Value = serde_json::from_str(&text).expect("report.json is JSON");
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
