//! Local BA on windows of 10–20 keyframes: milliseconds per call (median / p95).
//!
//! `cargo bench -p ba --bench local_window` — with `BA_WINDOWS=<dir>` (or window files as
//! arguments after `--`) it replays windows dumped by local mapping (`ba::window` format);
//! otherwise it generates synthetic windows (`ba::synthetic`: 10, 15 and 20 keyframes of which 3
//! are fixed border keyframes, 300 new points per keyframe, tracks of 2–8 keyframes, ORB pyramid
//! noise, 2 % gross outliers).
//!
//! One call is what ORB-SLAM's local mapping does: Huber (δ = √5.991) LM for at most 10
//! iterations, then the chi² > 5.991 / depth ≤ 0 outlier test. The same windows are also solved
//! with the sparse Cholesky path as the in-run baseline for the default (dense) path.

use std::path::PathBuf;
use std::time::Instant;

use ba::synthetic::{WindowConfig, local_window};
use ba::{CHI2_2DOF_95, LinearSolver, PoseProblem, SolverOptions, solve};

const SEEDS_PER_SIZE: u64 = 8;
const REPEATS: usize = 3;

fn percentile(sorted: &[f64], q: f64) -> f64 {
    let rank = ((q * sorted.len() as f64).ceil() as usize).clamp(1, sorted.len());
    sorted[rank - 1]
}

fn dumped_windows() -> Result<Vec<(String, PoseProblem)>, String> {
    let mut files: Vec<PathBuf> = std::env::args()
        .skip(1)
        .filter(|a| !a.starts_with("--"))
        .map(PathBuf::from)
        .collect();
    if let Some(dir) = std::env::var_os("BA_WINDOWS") {
        let entries = std::fs::read_dir(&dir).map_err(|e| format!("{dir:?}: {e}"))?;
        for entry in entries {
            let path = entry.map_err(|e| e.to_string())?.path();
            if path.is_file() {
                files.push(path);
            }
        }
    }
    files.sort();
    files
        .into_iter()
        .map(|f| {
            ba::window::read_window(&f)
                .map(|p| (f.display().to_string(), p))
                .map_err(|e| e.to_string())
        })
        .collect()
}

fn synthetic_windows() -> Vec<(String, PoseProblem)> {
    let mut windows = Vec::new();
    for keyframes in [10, 15, 20] {
        for seed in 0..SEEDS_PER_SIZE {
            let config = WindowConfig {
                local_keyframes: keyframes - 3,
                fixed_keyframes: 3,
                ..WindowConfig::default()
            };
            match local_window(&config, seed) {
                Ok(w) => windows.push((format!("synthetic-{keyframes}kf"), w.problem)),
                Err(e) => eprintln!("synthetic window failed: {e}"),
            }
        }
    }
    windows
}

fn main() {
    let mut windows = match dumped_windows() {
        Ok(w) => w,
        Err(e) => {
            eprintln!("cannot read dumped windows: {e}");
            std::process::exit(1);
        }
    };
    let source = if windows.is_empty() {
        windows = synthetic_windows();
        "synthetic windows (no dumped windows given: set BA_WINDOWS=<dir>)"
    } else {
        "dumped windows"
    };
    println!("{} {source}", windows.len());
    let mut groups: Vec<String> = windows.iter().map(|(g, _)| g.clone()).collect();
    groups.dedup();

    for linear_solver in [LinearSolver::Auto, LinearSolver::Sparse] {
        let options = SolverOptions {
            linear_solver,
            ..SolverOptions::local_ba()
        };
        println!("--- linear solver {linear_solver:?}, 1 thread, {REPEATS} calls per window");
        let mut all = Vec::new();
        for group in &groups {
            let mut times = Vec::new();
            let (mut obs, mut points, mut cameras, mut iterations, mut outliers) = (0, 0, 0, 0, 0);
            let mut dense = true;
            for (_, problem) in windows.iter().filter(|(g, _)| g == group) {
                for _ in 0..REPEATS {
                    let mut p = problem.clone();
                    let t = Instant::now();
                    let summary = match solve(&mut p, &options) {
                        Ok(s) => s,
                        Err(e) => {
                            eprintln!("{group}: {e}");
                            std::process::exit(1);
                        }
                    };
                    let flagged = p.outliers(CHI2_2DOF_95).len();
                    times.push(t.elapsed().as_secs_f64() * 1e3);
                    iterations += summary.iterations;
                    outliers += flagged;
                    dense &= summary.dense;
                }
                obs += problem.observations().len();
                points += problem.points().len();
                cameras += problem.cameras().len();
            }
            let calls = times.len();
            let windows_in_group = calls / REPEATS;
            all.extend_from_slice(&times);
            times.sort_by(f64::total_cmp);
            println!(
                "{group}: {windows_in_group} windows, mean {} cameras / {} points / {} observations; \
                 {:.1} iterations, {} outliers flagged per call; {} ; ms per call median {:.2}, p95 {:.2}",
                cameras / windows_in_group,
                points / windows_in_group,
                obs / windows_in_group,
                iterations as f64 / calls as f64,
                outliers / calls,
                if dense { "dense" } else { "sparse" },
                percentile(&times, 0.5),
                percentile(&times, 0.95)
            );
        }
        all.sort_by(f64::total_cmp);
        println!(
            "all: ms per call median {:.2}, p95 {:.2}",
            percentile(&all, 0.5),
            percentile(&all, 0.95)
        );
    }
}
