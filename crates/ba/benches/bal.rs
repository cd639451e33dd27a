//! BAL Trafalgar (21 cameras, 11315 points, 36455 observations) against Ceres 2.2.
//!
//! `cargo bench -p ba --bench bal` — prints costs, iterations and wall time (median / p95 over
//! the runs) of `ba::solve`, single-threaded, and its ratio to Ceres's 0.60 s on this machine
//! (LM, SPARSE_SCHUR, no robust loss, 1 thread: 4.413239e6 → 3.037865e4 in 8 iterations).
//! A second block runs the same solve with 2 threads.

use std::path::PathBuf;
use std::time::Instant;

use ba::{SolverOptions, bal, solve};

const CERES_SECONDS: f64 = 0.60;
const CERES_FINAL_COST: f64 = 3.037865e4;
const RUNS: usize = 15;

/// CPU time of the calling thread, seconds: on this shared 2-core machine wall time swings with
/// other engineers' builds, the thread's own CPU time much less.
fn thread_cpu_seconds() -> f64 {
    let mut t = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime only writes the timespec we pass.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut t) };
    if rc == 0 {
        t.tv_sec as f64 + t.tv_nsec as f64 * 1e-9
    } else {
        f64::NAN
    }
}

fn percentile(sorted: &[f64], q: f64) -> f64 {
    // Nearest rank.
    let rank = ((q * sorted.len() as f64).ceil() as usize).clamp(1, sorted.len());
    sorted[rank - 1]
}

fn main() {
    let root = std::env::var_os("EDGESLAM2_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/datasets")
        });
    let path = root.join("bal/problem-21-11315-pre.txt");
    if !path.is_file() {
        println!("SKIPPED: {} not found (set EDGESLAM2_DATA)", path.display());
        return;
    }
    let start = Instant::now();
    let problem = match bal::load_bal(&path) {
        Ok(p) => p,
        Err(e) => {
            eprintln!("cannot load {}: {e}", path.display());
            std::process::exit(1);
        }
    };
    println!(
        "loaded {} ({} cameras, {} points, {} observations) in {:.1} ms",
        path.display(),
        problem.cameras().len(),
        problem.points().len(),
        problem.observations().len(),
        start.elapsed().as_secs_f64() * 1e3
    );
    for threads in [1, 2] {
        let options = SolverOptions {
            threads,
            ..SolverOptions::default()
        };
        let mut times = Vec::new();
        let mut cpu = Vec::new();
        let mut last = None;
        for _ in 0..RUNS {
            let mut p = problem.clone();
            let t = Instant::now();
            let c = thread_cpu_seconds();
            let summary = match solve(&mut p, &options) {
                Ok(s) => s,
                Err(e) => {
                    eprintln!("solve failed: {e}");
                    std::process::exit(1);
                }
            };
            times.push(t.elapsed().as_secs_f64());
            cpu.push(thread_cpu_seconds() - c);
            last = Some(summary);
        }
        let Some(s) = last else { return };
        times.sort_by(f64::total_cmp);
        cpu.sort_by(f64::total_cmp);
        let median = percentile(&times, 0.5);
        let p95 = percentile(&times, 0.95);
        println!("--- threads = {threads}, {RUNS} runs");
        println!(
            "cost {:.6e} -> {:.6e} (final / Ceres {:.6}), {} iterations ({} successful), {:?}",
            s.initial_cost,
            s.final_cost,
            s.final_cost / CERES_FINAL_COST,
            s.iterations,
            s.successful_steps,
            s.termination
        );
        println!(
            "wall time median {:.1} ms, p95 {:.1} ms; Ceres 600 ms: ratio {:.3} (median)",
            median * 1e3,
            p95 * 1e3,
            median / CERES_SECONDS
        );
        if threads == 1 {
            let cpu_median = percentile(&cpu, 0.5);
            println!(
                "thread CPU time median {:.1} ms, p95 {:.1} ms; ratio to Ceres {:.3}",
                cpu_median * 1e3,
                percentile(&cpu, 0.95) * 1e3,
                cpu_median / CERES_SECONDS
            );
        }
        let t = s.timings;
        println!(
            "last run: setup {:.1} ms, linearise {:.1} ms, schur {:.1} ms, factorise {:.1} ms, evaluate {:.1} ms",
            t.setup.as_secs_f64() * 1e3,
            t.linearise.as_secs_f64() * 1e3,
            t.schur.as_secs_f64() * 1e3,
            t.factorise.as_secs_f64() * 1e3,
            t.evaluate.as_secs_f64() * 1e3
        );
    }
}
