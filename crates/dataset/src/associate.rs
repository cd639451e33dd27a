//! Timestamp association, as the TUM RGB-D benchmark's `associate.py` does it.
//!
//! `associate.py` lists every pair `(a, b)` with `|a - b| < max_difference`, sorts the pairs by
//! `(|a - b|, a, b)` and accepts them greedily, each stamp at most once. We do the same, but find
//! each stamp's candidates by binary search in the sorted other list instead of trying all pairs
//! (EuRoC's 200 Hz ground truth against 20 Hz images would otherwise be ~10⁸ pairs).

/// `associate.py`'s default `--max_difference` in seconds: the tolerance the TUM benchmark tools
/// use, and the one its published results were computed with.
pub const TUM_MAX_DIFFERENCE_S: f64 = 0.02;

/// For each of `frames`, the index into `references` of the stamp associated with it, or `None`.
/// A pair is a candidate when `|frame - reference| < max_difference` (strict, as in
/// `associate.py`). Neither list needs to be sorted.
pub fn associate(frames: &[f64], references: &[f64], max_difference: f64) -> Vec<Option<usize>> {
    let mut order: Vec<usize> = (0..references.len()).collect();
    order.sort_by(|&a, &b| references[a].total_cmp(&references[b]));
    let sorted: Vec<f64> = order.iter().map(|&i| references[i]).collect();

    // (difference, frame stamp, reference stamp, frame index, reference index)
    let mut candidates: Vec<(f64, f64, f64, usize, usize)> = Vec::new();
    for (frame_index, &stamp) in frames.iter().enumerate() {
        let start = sorted.partition_point(|&r| r <= stamp - max_difference);
        for (offset, &reference) in sorted[start..].iter().enumerate() {
            let difference = (stamp - reference).abs();
            if reference >= stamp + max_difference {
                break;
            }
            if difference < max_difference {
                candidates.push((
                    difference,
                    stamp,
                    reference,
                    frame_index,
                    order[start + offset],
                ));
            }
        }
    }
    candidates.sort_by(|a, b| {
        a.0.total_cmp(&b.0)
            .then(a.1.total_cmp(&b.1))
            .then(a.2.total_cmp(&b.2))
    });

    let mut matched = vec![None; frames.len()];
    let mut reference_used = vec![false; references.len()];
    for (_, _, _, frame_index, reference_index) in candidates {
        if matched[frame_index].is_none() && !reference_used[reference_index] {
            matched[frame_index] = Some(reference_index);
            reference_used[reference_index] = true;
        }
    }
    matched
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `associate.py` written out literally (all pairs, sort, greedy), to compare against.
    fn all_pairs(frames: &[f64], references: &[f64], max: f64) -> Vec<Option<usize>> {
        let mut pairs = Vec::new();
        for (i, &a) in frames.iter().enumerate() {
            for (j, &b) in references.iter().enumerate() {
                if (a - b).abs() < max {
                    pairs.push(((a - b).abs(), a, b, i, j));
                }
            }
        }
        pairs.sort_by(|x, y| x.partial_cmp(y).unwrap());
        let mut out = vec![None; frames.len()];
        let mut used = vec![false; references.len()];
        for (_, _, _, i, j) in pairs {
            if out[i].is_none() && !used[j] {
                out[i] = Some(j);
                used[j] = true;
            }
        }
        out
    }

    #[test]
    fn nearest_within_tolerance_one_to_one() {
        let frames = [0.0, 0.033, 0.066, 0.5];
        let references = [0.001, 0.030, 0.040, 0.070, 0.9];
        let m = associate(&frames, &references, TUM_MAX_DIFFERENCE_S);
        assert_eq!(m, vec![Some(0), Some(1), Some(3), None]);
    }

    #[test]
    fn a_reference_is_used_once_by_the_closest_frame() {
        // 0.010 is the only candidate of both frames; the closer frame (0.012) takes it.
        let frames = [0.000, 0.012];
        let references = [0.010];
        assert_eq!(
            associate(&frames, &references, TUM_MAX_DIFFERENCE_S),
            vec![None, Some(0)]
        );
    }

    #[test]
    fn difference_equal_to_tolerance_is_not_a_match() {
        assert_eq!(associate(&[1.0], &[3.0], 2.0), vec![None]);
        assert_eq!(associate(&[1.0], &[2.9], 2.0), vec![Some(0)]);
    }

    #[test]
    fn integer_stamps_match_exactly() {
        let frames: Vec<f64> = (0..10).map(f64::from).collect();
        let references: Vec<f64> = (1..10).map(f64::from).collect();
        let m = associate(&frames, &references, TUM_MAX_DIFFERENCE_S);
        assert_eq!(m[0], None);
        for (i, matched) in m.iter().enumerate().skip(1) {
            assert_eq!(*matched, Some(i - 1));
        }
    }

    #[test]
    fn agrees_with_the_all_pairs_algorithm_on_jittered_stamps() {
        // Deterministic pseudo-random jitter (an LCG) so the test needs no dependency.
        let mut state: u64 = 12345;
        let mut next = || {
            state = state
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1_442_695_040_888_963_407);
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        let frames: Vec<f64> = (0..300).map(|i| i as f64 / 30.0 + 0.01 * next()).collect();
        let mut references: Vec<f64> = (0..1000)
            .map(|i| i as f64 / 100.0 + 0.004 * next())
            .collect();
        references.reverse(); // unsorted input
        let fast = associate(&frames, &references, TUM_MAX_DIFFERENCE_S);
        assert_eq!(fast, all_pairs(&frames, &references, TUM_MAX_DIFFERENCE_S));
        assert!(fast.iter().filter(|m| m.is_some()).count() > 250);
    }
}
