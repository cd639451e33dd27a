//! Dense versus sparse Cholesky of the reduced camera system, by camera count: the measurement
//! behind `ba::DENSE_MAX_DIMENSION`.
//!
//! `cargo bench -p ba --bench schur_solvers` — synthetic trajectories of N keyframes (3 fixed),
//! 100 new points per keyframe tracked over 2–8 consecutive keyframes (banded co-visibility, as
//! a long trajectory without loops gives), 5 LM iterations, 1 thread. Prints the factorise+solve
//! time per step and the whole solve time for both paths and their ratio.

use std::time::Instant;

use ba::synthetic::{WindowConfig, local_window};
use ba::{LinearSolver, SolverOptions, solve};

const ITERATIONS: usize = 5;
const REPEATS: usize = 3;

fn main() {
    println!(
        "cameras  unknowns  dense ms/step  sparse ms/step  dense/sparse  dense solve ms  sparse solve ms"
    );
    for keyframes in [20usize, 50, 80, 100, 130, 200, 400] {
        let config = WindowConfig {
            local_keyframes: keyframes - 3,
            fixed_keyframes: 3,
            points_per_keyframe: 100,
            ..WindowConfig::default()
        };
        let window = match local_window(&config, 1) {
            Ok(w) => w,
            Err(e) => {
                eprintln!("{e}");
                std::process::exit(1);
            }
        };
        let mut per_step = [f64::INFINITY; 2];
        let mut total = [f64::INFINITY; 2];
        for (k, linear_solver) in [LinearSolver::Dense, LinearSolver::Sparse]
            .into_iter()
            .enumerate()
        {
            let options = SolverOptions {
                max_iterations: ITERATIONS,
                linear_solver,
                ..SolverOptions::default()
            };
            for _ in 0..REPEATS {
                let mut p = window.problem.clone();
                let t = Instant::now();
                let summary = match solve(&mut p, &options) {
                    Ok(s) => s,
                    Err(e) => {
                        eprintln!("{e}");
                        std::process::exit(1);
                    }
                };
                let elapsed = t.elapsed().as_secs_f64() * 1e3;
                let steps = summary.iterations.max(1) as f64;
                // Best of the repeats: the machine is shared, the minimum is the least disturbed.
                per_step[k] =
                    per_step[k].min(summary.timings.factorise.as_secs_f64() * 1e3 / steps);
                total[k] = total[k].min(elapsed);
            }
        }
        println!(
            "{:7}  {:8}  {:13.3}  {:14.3}  {:12.2}  {:14.1}  {:15.1}",
            keyframes,
            (keyframes - 3) * 6,
            per_step[0],
            per_step[1],
            per_step[0] / per_step[1],
            total[0],
            total[1]
        );
    }
}
