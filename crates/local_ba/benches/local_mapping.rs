//! Local mapping on a synthetic run: milliseconds per stage per keyframe (median / p95).
//!
//! `cargo bench -p local_ba --bench local_mapping` renders the warehouse loop (as the tests do:
//! ground-truth initial map, oracle tracker), feeds ~60 keyframes through [`LocalMapper`] with
//! the default vocabulary, then the same keyframes through a mapper without one (exhaustive
//! triangulation search: the in-run baseline of the triangulation stage), and prints per-stage
//! times, window sizes and the ratio of the two runs.
//!
//! A third run dumps its local-BA windows; the ones of 10–20 keyframes are kept in
//! `$LOCAL_BA_WINDOWS` (default `target/local_ba_windows`) for
//! `BA_WINDOWS=target/local_ba_windows cargo bench -p ba --bench local_window`.

#[path = "../tests/common/mod.rs"]
mod common;

use std::path::PathBuf;

use common::*;
use local_ba::{LocalMapper, LocalMappingSettings, StepReport};

/// Normal-motion keyframes before and after the hovering stretch.
const NORMAL_BEFORE: usize = 30;
const NORMAL_AFTER: usize = 24;
/// The ba benchmark's window sizes (the issue: "windows of 10–20 keyframes").
const WINDOW_KEYFRAMES: std::ops::RangeInclusive<usize> = 10..=20;

fn ms(d: std::time::Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

/// Per stage (and total): median and p95 ms over the steps.
fn stage_table(reports: &[StepReport]) -> Vec<(&'static str, f64, f64)> {
    let mut rows = Vec::new();
    let names = reports[0].times.stages().map(|(n, _)| n);
    for (k, name) in names.iter().enumerate() {
        let v: Vec<f64> = reports.iter().map(|r| ms(r.times.stages()[k].1)).collect();
        rows.push((*name, percentile(&v, 0.5), percentile(&v, 0.95)));
    }
    let total: Vec<f64> = reports.iter().map(|r| ms(r.times.total)).collect();
    rows.push(("total", percentile(&total, 0.5), percentile(&total, 0.95)));
    rows
}

fn print_run(name: &str, reports: &[StepReport]) -> Vec<(&'static str, f64, f64)> {
    let table = stage_table(reports);
    println!("--- {name}: {} keyframes", reports.len());
    for (stage, median, p95) in &table {
        println!("{stage:>16}: median {median:7.2} ms, p95 {p95:7.2} ms");
    }
    let bas: Vec<_> = reports.iter().filter_map(|r| r.ba.as_ref()).collect();
    let windows: Vec<f64> = bas
        .iter()
        .map(|b| (b.local_keyframes.len() + b.fixed_keyframes.len()) as f64)
        .collect();
    let iterations: Vec<f64> = bas.iter().map(|b| b.iterations as f64).collect();
    let observations: Vec<f64> = bas.iter().map(|b| b.observations as f64).collect();
    let sum = |f: fn(&StepReport) -> usize| reports.iter().map(f).sum::<usize>();
    println!(
        "  local BA: window keyframes median {:.0} (max {:.0}), observations median {:.0}, \
         iterations median {:.0}",
        percentile(&windows, 0.5),
        percentile(&windows, 1.0),
        percentile(&observations, 0.5),
        percentile(&iterations, 0.5)
    );
    println!(
        "  points created {}, culled {}, fused {}; keyframes culled {}; map {} keyframes, {} points",
        sum(|r| r.points_created),
        sum(|r| r.points_culled),
        sum(|r| r.points_fused),
        sum(|r| r.keyframes_culled.len()),
        reports.last().map_or(0, |r| r.n_keyframes),
        reports.last().map_or(0, |r| r.n_points),
    );
    table
}

fn reports(run: &Run) -> Vec<StepReport> {
    run.steps.iter().map(|s| s.report.clone()).collect()
}

fn main() {
    let frames = Frames::new();
    let schedule = schedule(NORMAL_BEFORE, HOVER_KEYFRAMES, NORMAL_AFTER);
    let t = std::time::Instant::now();
    frames.prefetch(&schedule);
    println!(
        "{}: {} keyframes rendered and extracted in {:.1} s",
        frames.sequence.name(),
        schedule.len(),
        t.elapsed().as_secs_f64()
    );

    let with_vocabulary = run(
        &frames,
        &schedule,
        mapper(LocalMappingSettings::default()),
        1,
    );
    let bow = print_run(
        "vocabulary (default): triangulation within vocabulary nodes",
        &reports(&with_vocabulary),
    );
    let exhaustive = run(
        &frames,
        &schedule,
        LocalMapper::new(LocalMappingSettings {
            bow_triangulation: false,
            ..LocalMappingSettings::default()
        }),
        1,
    );
    let all = print_run(
        "baseline: exhaustive triangulation search, no vocabulary",
        &reports(&exhaustive),
    );
    println!("--- ratio baseline / default (median)");
    for ((stage, a, _), (_, b, _)) in all.iter().zip(&bow) {
        if *b > 0.0 {
            println!("{stage:>16}: {:.2}x", a / b);
        }
    }

    // Windows for the ba benchmark.
    let dump = std::env::temp_dir().join(format!("local-ba-bench-{}", std::process::id()));
    let settings = LocalMappingSettings {
        dump_windows: Some(dump.clone()),
        ..LocalMappingSettings::default()
    };
    run(&frames, &schedule, mapper(settings), 1);
    let out = std::env::var_os("LOCAL_BA_WINDOWS").map_or_else(
        || {
            PathBuf::from(concat!(
                env!("CARGO_MANIFEST_DIR"),
                "/../../target/local_ba_windows"
            ))
        },
        PathBuf::from,
    );
    if let Err(e) = keep_windows(&dump, &out) {
        eprintln!("cannot keep the dumped windows: {e}");
        std::process::exit(1);
    }
    let _ = std::fs::remove_dir_all(&dump);
}

/// Copies the dumped windows of 10–20 keyframes from `dump` to `out` (replacing its windows).
fn keep_windows(dump: &PathBuf, out: &PathBuf) -> Result<(), String> {
    std::fs::create_dir_all(out).map_err(|e| format!("{}: {e}", out.display()))?;
    for entry in std::fs::read_dir(out).map_err(|e| e.to_string())? {
        let path = entry.map_err(|e| e.to_string())?.path();
        if path.extension().is_some_and(|x| x == "txt") {
            std::fs::remove_file(&path).map_err(|e| format!("{}: {e}", path.display()))?;
        }
    }
    let mut files: Vec<PathBuf> = std::fs::read_dir(dump)
        .map_err(|e| format!("{}: {e}", dump.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .collect();
    files.sort();
    let (mut kept, mut total) = (0, 0);
    for file in files {
        total += 1;
        let window = ba::window::read_window(&file).map_err(|e| e.to_string())?;
        if WINDOW_KEYFRAMES.contains(&window.cameras().len()) {
            let name = file.file_name().ok_or("window file without a name")?;
            std::fs::copy(&file, out.join(name)).map_err(|e| e.to_string())?;
            kept += 1;
        }
    }
    println!(
        "--- {kept} of {total} local-BA windows have {}–{} keyframes; written to {}\n    \
         BA_WINDOWS={} cargo bench -p ba --bench local_window",
        WINDOW_KEYFRAMES.start(),
        WINDOW_KEYFRAMES.end(),
        out.display(),
        out.display()
    );
    Ok(())
}
