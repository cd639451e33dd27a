//! Evaluation of edgeslam2 runs.
//!
//! * [`Trajectory`]: timestamped `world_from_camera` poses; reads and writes the TUM format
//!   (`timestamp tx ty tz qx qy qz qw`), with errors that name file and line.
//! * [`ate`] / [`rpe`]: absolute and relative trajectory error after [`Alignment`] (Umeyama in
//!   Sim(3) for monocular runs, SE(3) for metric ones). They reproduce evo to ~1e-12: the same
//!   timestamp association ([`associate`], evo's nearest-time matching within 0.01 s), the same
//!   Umeyama estimator ([`umeyama`]), errors on the translation part. `tests/evo_parity.rs` runs
//!   `evo_ape` / `evo_rpe` on the same files and compares every number.
//! * [`LatencyStats`]: mean, p50, p95, p99, max of latency samples (numpy's linear percentiles).
//! * [`BandwidthCounter`]: thread-safe bytes per direction and message kind; MB/s with
//!   MB = 10⁶ bytes.
//! * [`Report`]: the `report.json` of a run (fixed field names, extra fields kept).
//! * [`plot`]: PNG plots (trajectory top view against ground truth, error and series over time).

mod align;
mod bandwidth;
mod error;
mod latency;
mod metrics;
pub mod plot;
mod report;
mod trajectory;

pub use align::{Alignment, EVO_DEFAULT_MAX_DT, UMEYAMA_RANK_RATIO, associate, umeyama};
pub use bandwidth::{BYTES_PER_MB, BandwidthCounter, BandwidthSummary, Direction, KindTotals};
pub use error::EvalError;
pub use latency::{LatencyStats, percentile_sorted};
pub use metrics::{
    AteResult, ErrorStats, MIN_POSES_FOR_ALIGNMENT, RpeOptions, RpeResult, ate, ate_with_max_dt,
    rpe, rpe_with,
};
pub use report::{LatencyMs, Report};
pub use trajectory::{QUATERNION_NORM_TOLERANCE, Trajectory};
