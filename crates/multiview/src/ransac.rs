//! Pieces shared by the RANSAC loops: distinct random samples and the adaptive iteration count.

use rand::RngExt;
use rand_chacha::ChaCha8Rng;

/// `K` distinct indices in `0..n` (requires `n >= K`), by rejection: K ≤ 8 here, so a redraw is
/// rare and cheaper than shuffling an index vector.
pub(crate) fn sample_distinct<const K: usize>(rng: &mut ChaCha8Rng, n: usize) -> [usize; K] {
    debug_assert!(n >= K);
    let mut sample = [0usize; K];
    let mut filled = 0;
    while filled < K {
        let candidate = rng.random_range(0..n);
        if !sample[..filled].contains(&candidate) {
            sample[filled] = candidate;
            filled += 1;
        }
    }
    sample
}

/// Iterations needed to draw, with probability `confidence`, at least one all-inlier sample of
/// `sample_size` when a fraction `inlier_ratio` of the data are inliers:
/// `log(1 − p) / log(1 − w^s)`, clamped to `[min, max]`.
pub(crate) fn adaptive_iterations(
    inlier_ratio: f64,
    sample_size: usize,
    confidence: f64,
    min: usize,
    max: usize,
) -> usize {
    let all_inlier = inlier_ratio.clamp(0.0, 1.0).powi(sample_size as i32);
    let needed = if all_inlier >= 1.0 {
        0.0
    } else if all_inlier <= 0.0 {
        f64::INFINITY
    } else {
        ((1.0 - confidence).ln() / (1.0 - all_inlier).ln()).ceil()
    };
    if needed.is_finite() {
        (needed as usize).clamp(min, max)
    } else {
        max
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn samples_are_distinct_and_in_range() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        for _ in 0..1000 {
            let s: [usize; 8] = sample_distinct(&mut rng, 9);
            for i in 0..8 {
                assert!(s[i] < 9);
                for j in 0..i {
                    assert_ne!(s[i], s[j]);
                }
            }
        }
    }

    #[test]
    fn iteration_count_follows_the_formula() {
        // 50 % inliers, 3-point samples, 99 %: log(0.01)/log(0.875) = 34.5 → 35.
        assert_eq!(adaptive_iterations(0.5, 3, 0.99, 1, 1000), 35);
        assert_eq!(adaptive_iterations(1.0, 3, 0.99, 5, 1000), 5);
        assert_eq!(adaptive_iterations(0.0, 3, 0.99, 5, 300), 300);
    }
}
