//! The paper's coefficient reduction: every three quantised coefficients `D_j, D_j+1, D_j+2`
//! become one value `ED_i = K1·D_j + K2·D_j+1 + K3·D_j+2` with three random keys, and the decoder
//! recovers the three by searching the "limited data" (the sorted distinct coefficient values,
//! sent with the stream) with binary searches.
//!
//! The paper's equation did not survive in our copy of the text; the weighted sum is the
//! minimise-matrix-size step that this family of DCT codecs uses, and the only reading in which
//! "three keys", "every three coefficients into one" and "retrieve by binary search" fit together.
//! Random keys do not in general decode uniquely, so ours are random *within* the range where
//! they must: `K2 > K1·(max − min)` and `K3 > (K1 + K2)·(max − min)` over the limited data's
//! range (a super-increasing triple), which makes every `ED` the sum of exactly one triple.

use crate::DecodeError;

/// The three keys.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Keys {
    pub k1: u32,
    pub k2: u32,
    pub k3: u32,
}

/// The slack of each random key above its lower bound (the bound is what uniqueness needs; the
/// slack is what makes the keys random, at the cost of a few bits per encoded value).
const KEY_SLACK: u64 = 8;

/// splitmix64: enough randomness for keys, and no dependency.
fn next_random(state: &mut u64) -> u64 {
    *state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = *state;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

impl Keys {
    /// Random keys (from `seed`) that decode uniquely over values spanning `span = max − min`.
    /// `None` when they would not fit in `u32` (a span above ~30 000; quantised 8-bit DCT
    /// coefficients span at most ~4100 at Q = 1).
    pub fn random(seed: u64, span: u32) -> Option<Self> {
        let mut state = seed;
        let span = u64::from(span);
        let k1 = 1 + next_random(&mut state) % 4;
        let k2 = k1 * span + 1 + next_random(&mut state) % KEY_SLACK;
        let k3 = (k1 + k2) * span + 1 + next_random(&mut state) % KEY_SLACK;
        Some(Self {
            k1: u32::try_from(k1).ok()?,
            k2: u32::try_from(k2).ok()?,
            k3: u32::try_from(k3).ok()?,
        })
    }

    /// True when every triple of values in `min..=max` has its own weighted sum.
    pub fn unique_over(&self, min: i64, max: i64) -> bool {
        let span = (max - min) as u64;
        let (k1, k2, k3) = (u64::from(self.k1), u64::from(self.k2), u64::from(self.k3));
        k1 >= 1 && k2 > k1 * span && k3 > (k1 + k2) * span
    }

    fn combine(&self, a: i64, b: i64, c: i64) -> i64 {
        i64::from(self.k1) * a + i64::from(self.k2) * b + i64::from(self.k3) * c
    }
}

/// `ED_i` for every three values of `data` (its length a multiple of 3).
pub fn reduce(data: &[i16], keys: &Keys) -> Vec<i64> {
    data.chunks_exact(3)
        .map(|t| keys.combine(i64::from(t[0]), i64::from(t[1]), i64::from(t[2])))
        .collect()
}

/// The largest value `v` of `sorted` with `weight·v + low <= target`, by binary search.
fn search(sorted: &[i16], weight: i64, low: i64, target: i64) -> Option<i64> {
    let count = sorted.partition_point(|&v| weight * i64::from(v) + low <= target);
    count.checked_sub(1).map(|i| i64::from(sorted[i]))
}

/// The three values behind each `ED` (appended to `out`), found in `limited` (sorted, distinct):
/// the third by binary search on `K3·D + (the smallest the first two can add)`, the second the
/// same way on the rest, the first the remainder, which must be a multiple of `K1` in `limited`.
pub fn restore(
    encoded: &[i64],
    limited: &[i16],
    keys: &Keys,
    out: &mut Vec<i16>,
) -> Result<(), DecodeError> {
    let (Some(&min), Some(&max)) = (limited.first(), limited.last()) else {
        return Err(DecodeError::BadLimitedData("empty"));
    };
    let (min, max) = (i64::from(min), i64::from(max));
    if !keys.unique_over(min, max) {
        return Err(DecodeError::BadKeys {
            k1: keys.k1,
            k2: keys.k2,
            k3: keys.k3,
            span: (max - min) as u64,
        });
    }
    let (k1, k2, k3) = (i64::from(keys.k1), i64::from(keys.k2), i64::from(keys.k3));
    let no_triple = |index: usize, value: i64| DecodeError::NoTriple { index, value };
    out.reserve(encoded.len() * 3);
    // Frequency-major order makes long runs of one value (all-zero triples above all): a run
    // is searched once.
    let mut previous: Option<(i64, [i16; 3])> = None;
    for (index, &value) in encoded.iter().enumerate() {
        if let Some((last, triple)) = previous
            && last == value
        {
            out.extend_from_slice(&triple);
            continue;
        }
        let c =
            search(limited, k3, (k1 + k2) * min, value).ok_or_else(|| no_triple(index, value))?;
        let rest = value - k3 * c;
        if rest > (k1 + k2) * max {
            return Err(no_triple(index, value));
        }
        let b = search(limited, k2, k1 * min, rest).ok_or_else(|| no_triple(index, value))?;
        let rest = rest - k2 * b;
        if rest > k1 * max || rest % k1 != 0 {
            return Err(no_triple(index, value));
        }
        let a = rest / k1;
        let a = i16::try_from(a).map_err(|_| no_triple(index, value))?;
        if limited.binary_search(&a).is_err() {
            return Err(no_triple(index, value));
        }
        // b and c came out of `limited`, so they fit.
        let triple = [a, b as i16, c as i16];
        out.extend_from_slice(&triple);
        previous = Some((value, triple));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn limited_of(data: &[i16]) -> Vec<i16> {
        let mut values = data.to_vec();
        values.sort_unstable();
        values.dedup();
        values
    }

    #[test]
    fn random_keys_are_unique_over_their_span_and_differ_by_seed() {
        for span in [0u32, 1, 7, 255, 2048] {
            let keys = Keys::random(17, span).expect("fits");
            assert!(keys.unique_over(-(span as i64) / 2, span as i64 - (span as i64) / 2));
        }
        assert_ne!(Keys::random(1, 100), Keys::random(2, 100));
    }

    #[test]
    fn keys_below_the_bound_are_refused() {
        let keys = Keys {
            k1: 1,
            k2: 5,
            k3: 100,
        };
        // span 5: K2 must exceed 5.
        assert!(!keys.unique_over(0, 5));
        assert!(keys.unique_over(0, 4));
        let mut out = Vec::new();
        assert!(matches!(
            restore(&[0], &[0, 5], &keys, &mut out),
            Err(DecodeError::BadKeys { .. })
        ));
    }

    #[test]
    fn a_value_no_triple_sums_to_is_refused() {
        let limited = [-1i16, 0, 3];
        let keys = Keys::random(3, 4).expect("fits");
        // 2 is not in the limited data, so (2, 0, 0) has no triple.
        let value = keys.combine(2, 0, 0);
        let mut out = Vec::new();
        assert_eq!(
            restore(&[value], &limited, &keys, &mut out),
            Err(DecodeError::NoTriple { index: 0, value })
        );
    }

    proptest! {
        #[test]
        fn restore_inverts_reduce(
            data in proptest::collection::vec(-1100i16..1100, 1..64).prop_map(|mut v| {
                while v.len() % 3 != 0 { v.push(0); }
                v
            }),
            seed in any::<u64>(),
        ) {
            let limited = limited_of(&data);
            let span = (limited[limited.len() - 1] - limited[0]) as u32;
            let keys = Keys::random(seed, span).expect("fits");
            let encoded = reduce(&data, &keys);
            prop_assert_eq!(encoded.len(), data.len() / 3);
            let mut restored = Vec::new();
            restore(&encoded, &limited, &keys, &mut restored).expect("decodes");
            prop_assert_eq!(restored, data);
        }
    }
}
