//! Solves the real BAL Trafalgar problem and compares with Ceres 2.2 (LM, SPARSE_SCHUR, no
//! robust loss): initial cost 4.413239e6, final cost 3.037865e4.

use std::path::PathBuf;

use ba::{RobustKernel, SolverOptions, bal, solve};

/// Ceres 2.2's costs on problem-21-11315-pre (½ Σ ‖r‖²), as printed by its bundle_adjuster.
const CERES_INITIAL_COST: f64 = 4.413239e6;
const CERES_FINAL_COST: f64 = 3.037865e4;
/// The brief: our final cost may exceed Ceres's by at most 0.1 %.
const FINAL_COST_SLACK: f64 = 1.001;
/// Ceres prints 7 significant digits, so matching to 1e-6 relative proves the same model.
const INITIAL_COST_RELATIVE_TOLERANCE: f64 = 1e-6;

fn datasets() -> Option<PathBuf> {
    let root = std::env::var_os("EDGESLAM2_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/datasets")
        });
    root.is_dir().then_some(root)
}

#[test]
fn trafalgar_matches_ceres() {
    let Some(root) = datasets() else {
        println!("SKIPPED: datasets not found (set EDGESLAM2_DATA or provide ../shared/datasets)");
        return;
    };
    let path = root.join("bal/problem-21-11315-pre.txt");
    if !path.is_file() {
        println!("SKIPPED: {} is missing", path.display());
        return;
    }
    let mut problem = bal::load_bal(&path).unwrap();
    assert_eq!(problem.cameras().len(), 21);
    assert_eq!(problem.points().len(), 11315);
    assert_eq!(problem.observations().len(), 36455);
    let initial = problem.cost(RobustKernel::None);
    let relative = (initial - CERES_INITIAL_COST).abs() / CERES_INITIAL_COST;
    assert!(
        relative <= INITIAL_COST_RELATIVE_TOLERANCE,
        "initial cost {initial:e} vs Ceres {CERES_INITIAL_COST:e} (relative {relative:e})"
    );
    let summary = solve(&mut problem, &SolverOptions::default()).unwrap();
    println!("{summary:#?}");
    assert_eq!(summary.initial_cost, initial);
    assert!(
        summary.final_cost <= FINAL_COST_SLACK * CERES_FINAL_COST,
        "final cost {:e} > {FINAL_COST_SLACK} × Ceres's {CERES_FINAL_COST:e}",
        summary.final_cost
    );
    // The summary's cost is that of the returned estimate.
    let recomputed = problem.cost(RobustKernel::None);
    assert!((recomputed - summary.final_cost).abs() <= 1e-9 * recomputed);
}
