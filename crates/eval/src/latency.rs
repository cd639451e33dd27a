//! Latency statistics.

use serde::{Deserialize, Serialize};

/// Summary of latency samples in milliseconds.
///
/// Percentiles use linear interpolation between closest ranks, numpy's default
/// (`numpy.percentile(x, p)`, method "linear", Hyndman–Fan type 7): rank `p/100 · (n−1)` in the
/// sorted samples, interpolated between its floor and ceiling.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LatencyStats {
    pub mean: f64,
    pub p50: f64,
    pub p95: f64,
    pub p99: f64,
    pub max: f64,
    /// Samples used (non-finite samples are left out and not counted).
    pub count: usize,
}

impl LatencyStats {
    /// Statistics of the finite samples; every value is NaN when there are none.
    pub fn from_samples(ms: &[f64]) -> Self {
        let mut sorted: Vec<f64> = ms.iter().copied().filter(|v| v.is_finite()).collect();
        sorted.sort_by(f64::total_cmp);
        let count = sorted.len();
        let mean = if count == 0 {
            f64::NAN
        } else {
            sorted.iter().sum::<f64>() / count as f64
        };
        Self {
            mean,
            p50: percentile_sorted(&sorted, 50.0),
            p95: percentile_sorted(&sorted, 95.0),
            p99: percentile_sorted(&sorted, 99.0),
            max: sorted.last().copied().unwrap_or(f64::NAN),
            count,
        }
    }
}

/// Linear-interpolation percentile (numpy default) of ascending `sorted`; NaN when empty.
pub fn percentile_sorted(sorted: &[f64], percent: f64) -> f64 {
    let (Some(&first), Some(&last)) = (sorted.first(), sorted.last()) else {
        return f64::NAN;
    };
    if percent <= 0.0 {
        return first;
    }
    if percent >= 100.0 {
        return last;
    }
    let rank = percent / 100.0 * (sorted.len() - 1) as f64;
    let lower = rank.floor() as usize;
    let upper = (lower + 1).min(sorted.len() - 1);
    let fraction = rank - lower as f64;
    sorted[lower] + fraction * (sorted[upper] - sorted[lower])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_match_numpy_linear() {
        // numpy.percentile(range(1, 11), [50, 95, 99]) = [5.5, 9.55, 9.91]
        let samples: Vec<f64> = (1..=10).rev().map(f64::from).collect();
        let s = LatencyStats::from_samples(&samples);
        assert!((s.p50 - 5.5).abs() < 1e-12);
        assert!((s.p95 - 9.55).abs() < 1e-12);
        assert!((s.p99 - 9.91).abs() < 1e-12);
        assert_eq!(s.max, 10.0);
        assert_eq!(s.mean, 5.5);
        assert_eq!(s.count, 10);
        // 101 samples 0..=100: the p-th percentile is p.
        let samples: Vec<f64> = (0..=100).map(f64::from).collect();
        let s = LatencyStats::from_samples(&samples);
        assert_eq!((s.p50, s.p95, s.p99), (50.0, 95.0, 99.0));
    }

    #[test]
    fn single_empty_and_non_finite_samples() {
        let s = LatencyStats::from_samples(&[7.0]);
        assert_eq!(
            (s.mean, s.p50, s.p99, s.max, s.count),
            (7.0, 7.0, 7.0, 7.0, 1)
        );
        let s = LatencyStats::from_samples(&[]);
        assert!(s.mean.is_nan() && s.p95.is_nan() && s.max.is_nan());
        assert_eq!(s.count, 0);
        let s = LatencyStats::from_samples(&[1.0, f64::NAN, 3.0, f64::INFINITY]);
        assert_eq!((s.count, s.mean, s.max), (2, 2.0, 3.0));
        assert_eq!(percentile_sorted(&[1.0, 2.0], 0.0), 1.0);
        assert_eq!(percentile_sorted(&[1.0, 2.0], 100.0), 2.0);
    }
}
