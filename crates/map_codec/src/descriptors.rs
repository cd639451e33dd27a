//! Observation descriptors of one map point as a minimum spanning tree (§III-C): node 0 is the
//! point's representative descriptor, node `j ≥ 1` its `j`-th observation (keyframe order);
//! edge weights are Hamming distances. Each observation is coded as the XOR residual to its
//! tree parent, in breadth-first order from the root.

use crate::entropy::{Bin, Golomb, PlainBits, Reader, UIntModel, Writer};
use crate::error::{DecodeError, DecodeErrorKind, EncodeError};
use crate::model::{Descriptor, hamming};

pub(crate) const DESCRIPTOR_BITS: u32 = 256;

/// Prim's algorithm over `1 + observations.len()` nodes. `parent[j]` (for `j ≥ 1`) receives the
/// parent of node `j`; `parent[0]` is unused. O(n²) distance evaluations, n = observations of one
/// point (tens at most in practice; a point seen by 1000 keyframes costs ≈ 1 ms).
pub(crate) fn spanning_tree(
    root: &Descriptor,
    observations: &[Descriptor],
    parent: &mut Vec<u32>,
    scratch: &mut Vec<(u32, u32, bool)>,
) {
    let n = observations.len();
    parent.clear();
    parent.resize(n + 1, 0);
    // (best distance to the tree, best parent, in tree) for node j + 1.
    scratch.clear();
    scratch.extend(observations.iter().map(|d| (hamming(root, d), 0u32, false)));
    // Selections and updates by comparisons, not branches (which node is nearest is data:
    // those branches measured ≈ 1/6 of the encoder's mispredictions on KITTI 07 window 1).
    for _ in 0..n {
        // The nearest node outside the tree, the first of equals.
        let nearest = scratch
            .iter()
            .enumerate()
            .map(|(j, &(dist, _, in_tree))| {
                if in_tree {
                    u64::MAX
                } else {
                    (dist as u64) << 32 | j as u64
                }
            })
            .min()
            .unwrap_or(u64::MAX);
        if nearest == u64::MAX {
            break;
        }
        let best = (nearest & 0xFFFF_FFFF) as usize;
        scratch[best].2 = true;
        parent[best + 1] = scratch[best].1;
        let added = observations[best];
        for (entry, observation) in scratch.iter_mut().zip(observations) {
            let d = hamming(&added, observation);
            let closer = !entry.2 & (d < entry.0);
            entry.0 = std::hint::select_unpredictable(closer, d, entry.0);
            entry.1 = std::hint::select_unpredictable(closer, best as u32 + 1, entry.1);
        }
    }
}

/// Breadth-first order (children in increasing index) of the nodes `1..=n` of the tree given by
/// `parent`. Returns false if some node is not reachable from the root (not a tree).
pub(crate) fn breadth_first(
    parent: &[u32],
    order: &mut Vec<u32>,
    first_child: &mut Vec<u32>,
    next_sibling: &mut Vec<u32>,
) -> bool {
    const NONE: u32 = u32::MAX;
    let nodes = parent.len();
    first_child.clear();
    first_child.resize(nodes, NONE);
    next_sibling.clear();
    next_sibling.resize(nodes, NONE);
    for j in (1..nodes).rev() {
        let p = parent[j] as usize;
        next_sibling[j] = first_child[p];
        first_child[p] = j as u32;
    }
    order.clear();
    let mut head = 0usize;
    let mut child = first_child[0];
    loop {
        while child != NONE {
            order.push(child);
            child = next_sibling[child as usize];
        }
        if head == order.len() {
            break;
        }
        child = first_child[order[head] as usize];
        head += 1;
    }
    order.len() + 1 == nodes
}

/// Symbol of the parent of node `j`: 0 for the root, else the signed offset `parent − j`
/// folded to 1, 2, 3, … (+1, −1, +2, −2, …). Neighbouring keyframes see a point from similar
/// viewpoints, so the parent is usually the previous or next observation.
#[inline]
pub(crate) fn parent_symbol(j: u32, parent: u32) -> u64 {
    if parent == 0 {
        0
    } else {
        let off = parent as i64 - j as i64;
        if off > 0 {
            (2 * off - 1) as u64
        } else {
            (-2 * off) as u64
        }
    }
}

/// Inverse of [`parent_symbol`]; `None` if the parent is not a node `1..=n` other than `j`.
#[inline]
pub(crate) fn parent_from_symbol(j: u32, n: u32, symbol: u64) -> Option<u32> {
    if symbol == 0 {
        return Some(0);
    }
    let off = if symbol % 2 == 1 {
        symbol.div_ceil(2) as i64
    } else {
        -((symbol / 2) as i64)
    };
    let p = j as i64 + off;
    (p >= 1 && p <= n as i64).then_some(p as u32)
}

/// Golomb parameter of the run lengths of `count` set bits among `space` positions: the
/// optimal one for a geometric distribution with p = count / space, ⌈log(2 − p) / −log(1 − p)⌉,
/// approximated without logarithms by ⌈ln 2 / p − 0.85⌉ (within one of it for every count and
/// space ≤ 256, see the tests). One parameter per residual rather than per gap, with the
/// unary quotient truncated at the largest possible one: measured on the KITTI 07 windows,
/// −0.6 % residual and −1.3 % root bytes against the per-gap Rice parameter it replaces,
/// and no parameter computation on the decoder's serial chain.
#[inline(always)]
fn golomb_for(count: u32, space: u32) -> Golomb {
    if count == 0 {
        return Golomb::new(1);
    }
    // ln 2 ≈ 710 / 1024, 0.85 ≈ 870 / 1024.
    let numerator = (710 * space).saturating_sub(870 * count);
    Golomb::new(numerator.div_ceil(1024 * count))
}

/// Buckets of the history size (bits that already flipped on this point's tree).
const HISTORY_BUCKETS: usize = 6;
/// Buckets of a residual's set bits outside the history: 0, 1, 2–3, 4–7, 8–15, 16–31, 32+.
const OUTSIDE_BUCKETS: usize = 7;

fn outside_bucket(n_out: u32) -> usize {
    ((32 - n_out.leading_zeros()) as usize).min(OUTSIDE_BUCKETS - 1)
}

/// Adaptive contexts of the residual coder.
///
/// A point's residuals are not independent: ORB bits whose intensity comparison is near a tie
/// flip again and again between views of the same point. So each residual is split by the
/// point's *history* (OR of its residuals coded so far): the bits inside the history are
/// coded as positions among the history bits (few candidates, cheap), the others as positions
/// among all 256.
#[derive(Debug, Clone)]
pub(crate) struct ResidualModels {
    /// Set bits outside the history (all bits for a point's first residual); context 0 when
    /// the parent is the root descriptor, 1 otherwise, +2 when the history is not empty.
    outside_count: [UIntModel; 4],
    /// Set bits inside the history, per history-size bucket and bucket of the bits outside
    /// it (format 8: a residual with many new flips tends to repeat many old ones too), for
    /// residuals whose parent descriptor is not known yet (below an observation coded bit by
    /// bit), so that the history is not split.
    inside_count: [[UIntModel; OUTSIDE_BUCKETS]; HISTORY_BUCKETS],
    /// Set bits among the history bits where the parent is in the minority of the point's
    /// decoded descriptors (or a tie), and among the others: per bucket of the class's size
    /// and bucket of the bits outside the history (format 10, see [`Votes`]).
    minority_count: [[UIntModel; OUTSIDE_BUCKETS]; HISTORY_BUCKETS],
    majority_count: [[UIntModel; OUTSIDE_BUCKETS]; HISTORY_BUCKETS],
    /// Whether the observation is coded as a residual (0) or bit by bit (1, see
    /// [`crate::descriptor_bits::DescriptorBitModel::encode_observation`]); context as for
    /// `outside_count`.
    fresh: [Bin; 4],
    /// Whether [`deposit`] may use BMI2's `pdep` (decoder side).
    bmi2: bool,
}

/// `LOG2_FACTORIAL[n]` = log2 n! for n ≤ 256 (encoder-side cost estimates).
static LOG2_FACTORIAL: std::sync::LazyLock<[f32; DESCRIPTOR_BITS as usize + 1]> =
    std::sync::LazyLock::new(|| {
        let mut t = [0f32; DESCRIPTOR_BITS as usize + 1];
        let mut acc = 0f64;
        for (n, v) in t.iter_mut().enumerate().skip(1) {
            acc += (n as f64).log2();
            *v = acc as f32;
        }
        t
    });

#[inline]
fn log2_binomial(n: u32, k: u32) -> f32 {
    let t = &*LOG2_FACTORIAL;
    t[n as usize] - t[k as usize] - t[(n - k) as usize]
}

impl Default for ResidualModels {
    fn default() -> Self {
        ResidualModels {
            outside_count: std::array::from_fn(|_| UIntModel::default()),
            inside_count: std::array::from_fn(|_| std::array::from_fn(|_| UIntModel::default())),
            minority_count: std::array::from_fn(|_| std::array::from_fn(|_| UIntModel::default())),
            majority_count: std::array::from_fn(|_| std::array::from_fn(|_| UIntModel::default())),
            fresh: [Bin::default(); 4],
            bmi2: crate::lanes::bmi2(),
        }
    }
}

/// The descriptor as four little-endian words (bit i in bit i % 64 of word i / 64).
#[inline(always)]
pub(crate) fn words(d: &Descriptor) -> [u64; 4] {
    let mut w = [0u64; 4];
    for (i, wi) in w.iter_mut().enumerate() {
        *wi = u64::from_le_bytes(crate::model::word(d, i));
    }
    w
}

#[inline(always)]
fn popcount(w: &[u64; 4]) -> u32 {
    w.iter().map(|x| x.count_ones()).sum()
}

#[inline(always)]
fn history_bucket(size: u32) -> usize {
    // 1–7, 8–15, 16–31, 32–63, 64–127, 128+ bits of history.
    ((31 - size.max(1).leading_zeros()) as usize)
        .saturating_sub(2)
        .min(HISTORY_BUCKETS - 1)
}

/// Per bit of one map point: how many of its decoded descriptors differ from its root
/// descriptor there, as bit planes (`planes[k]` holds bit k of every count), and how many
/// descriptors are counted (the root included).
///
/// A residual's history bits are split by whether the parent is in the minority there (format
/// 10): a bit that flipped away from most of the point's views tends to flip back. On the
/// generator's submaps (bits flipped independently around a true descriptor) `analyse` puts
/// the ideal gain at 2.8 % of the positions and counts; on the real windows at 0.1–0.2 %.
/// Bit planes rather than 256 counters: an added descriptor is a carry chain over a few
/// planes, and a class mask is a comparison with a constant over as many planes as the count
/// has bits, both on four words at once.
#[derive(Debug, Clone)]
pub(crate) struct Votes {
    /// The point's root descriptor, as [`words`].
    root: [u64; 4],
    planes: [[u64; 4]; 32],
    /// Planes that may be non-zero.
    used: usize,
    /// Descriptors counted, the root included.
    counted: u32,
}

impl Default for Votes {
    fn default() -> Self {
        Votes {
            root: [0; 4],
            planes: [[0; 4]; 32],
            used: 0,
            counted: 1,
        }
    }
}

impl Votes {
    /// A new point: only its root descriptor counted.
    pub(crate) fn reset(&mut self, root: &Descriptor) {
        self.root = words(root);
        for plane in &mut self.planes[..self.used] {
            *plane = [0; 4];
        }
        self.used = 0;
        self.counted = 1;
    }

    /// Counts a decoded descriptor.
    pub(crate) fn add(&mut self, decoded: &Descriptor) {
        // Counts stay below `counted` ≤ 2^32 − 1, so 32 planes never carry out; the bound
        // only keeps a corrupt caller from indexing past them.
        let mut carry = self.differing_from_root(decoded);
        let mut k = 0;
        while carry != [0; 4] && k < self.planes.len() {
            let plane = &mut self.planes[k];
            for i in 0..4 {
                let next = plane[i] & carry[i];
                plane[i] ^= carry[i];
                carry[i] = next;
            }
            k += 1;
        }
        self.used = self.used.max(k);
        self.counted = self.counted.saturating_add(1);
    }

    /// The bits of `history` where `parent` agrees with at most half of the counted
    /// descriptors.
    pub(crate) fn minority(&self, parent: &Descriptor, history: &[u64; 4]) -> [u64; 4] {
        // A point's first residual has nothing to split.
        if *history == [0; 4] {
            return [0; 4];
        }
        let parent_from_root = self.differing_from_root(parent);
        let n = self.counted;
        // Where the parent equals the root, it disagrees with the c descriptors that differ
        // from the root: minority iff 2c ≥ n, c ≥ ⌈n/2⌉. Where it differs, it disagrees with
        // n − c: minority iff c ≤ ⌊n/2⌋.
        let (at_least, at_most) = (n.div_ceil(2), n / 2);
        // Comparisons with constants from the top plane down: `above` where the count is
        // already known greater, `equal` where it matches the constant so far.
        let (mut above_low, mut equal_low) = ([0u64; 4], [u64::MAX; 4]);
        let (mut above_high, mut equal_high) = ([0u64; 4], [u64::MAX; 4]);
        // Enough planes for n, so for every count (< n) and both constants (≤ n).
        let planes = (32 - n.leading_zeros()) as usize;
        // The constants' bits as masks, not branches: they change with every observation
        // (cachegrind's model, per decode of KITTI 07 window 1: 24 k mispredicted branches
        // here with branches, 18 k with masks, the rest at the loop's end).
        for k in (0..planes.min(self.planes.len())).rev() {
            let plane = &self.planes[k];
            let low = 0u64.wrapping_sub(((at_least >> k) & 1) as u64);
            let high = 0u64.wrapping_sub(((at_most >> k) & 1) as u64);
            for i in 0..4 {
                // Where the constant's bit is 0, a set count bit makes the count greater;
                // either way the count stays equal only where its bit is the constant's.
                above_low[i] |= equal_low[i] & plane[i] & !low;
                equal_low[i] &= !(plane[i] ^ low);
                above_high[i] |= equal_high[i] & plane[i] & !high;
                equal_high[i] &= !(plane[i] ^ high);
            }
        }
        std::array::from_fn(|i| {
            let at_least_half = above_low[i] | equal_low[i];
            let at_most_half = !above_high[i];
            history[i]
                & ((!parent_from_root[i] & at_least_half) | (parent_from_root[i] & at_most_half))
        })
    }

    /// Where `d` differs from the root.
    #[inline(always)]
    fn differing_from_root(&self, d: &Descriptor) -> [u64; 4] {
        let w = words(d);
        std::array::from_fn(|i| w[i] ^ self.root[i])
    }
}

/// Golomb parameters for the run lengths of the last [`TAIL_ONES`] set bits of a residual
/// part: `TAIL_GOLOMB[ones − 2][slots]` for `ones` set bits left among `slots`.
const TAIL_ONES: u32 = 8;

static TAIL_GOLOMB: std::sync::LazyLock<Vec<Golomb>> = std::sync::LazyLock::new(|| {
    (2..=TAIL_ONES)
        .flat_map(|ones| (0..=DESCRIPTOR_BITS).map(move |slots| golomb_for(ones, slots)))
        .collect()
});

#[inline(always)]
fn tail_golomb(table: &[Golomb], ones: u32, slots: u32) -> Golomb {
    table[((ones - 2) * (DESCRIPTOR_BITS + 1) + slots) as usize]
}

/// Positions (ascending, below `space`) as Golomb-coded run lengths. The count is coded by the
/// caller. One Golomb parameter for the part, from its count and space, until
/// [`TAIL_ONES`] set bits are left; then one per run length from the set bits and slots left;
/// the last position in truncated binary over its slots (format 9; on KITTI 07 window 1,
/// −0.6 % of the submap's bytes against one parameter for all: the density of what is left
/// drifts from the part's, and the last run length is uniform, not geometric). A run length
/// is never coded when every slot left is set.
fn encode_positions(w: &mut Writer, positions: &[u8], space: u32) {
    let g = if positions.len() as u32 > TAIL_ONES {
        golomb_for(positions.len() as u32, space)
    } else {
        Golomb::new(1)
    };
    let tail = &*TAIL_GOLOMB;
    // Each code: its quotient's ones (≤ space in all), a closing zero and ≤ 8 bits of
    // remainder.
    let max_bits = space as usize + 10 * positions.len();
    w.with_plain(max_bits / 32 + 2, |plain| {
        let mut next = 0u32;
        let mut ones = positions.len() as u32;
        for &pos in positions {
            let pos = pos as u32;
            let slots = space - next;
            // The remaining positions are all set: nothing left to code.
            if slots == ones {
                return;
            }
            let max_gap = slots - ones;
            if ones == 1 {
                plain.truncated(pos - next, max_gap + 1);
                return;
            }
            let g = if ones <= TAIL_ONES {
                tail_golomb(tail, ones, slots)
            } else {
                g
            };
            plain.golomb(pos - next, g, max_gap);
            next = pos + 1;
            ones -= 1;
        }
    })
}

/// Inverse of [`encode_positions`]: `count ≤ space` positions, as set bits of `out` (zero on
/// entry).
fn decode_positions(
    r: &mut Reader<'_>,
    count: u32,
    space: u32,
    out: &mut [u64; 4],
) -> Result<(), DecodeError> {
    let tail = &*TAIL_GOLOMB;
    let mut next = 0u32;
    let mut ones = count;
    // A local copy of the plain-bit reader stays in registers (measured: the loop spent much of
    // its time storing the reader's fields back to memory).
    let mut plain = r.plain;
    // The part's parameter (two divisions) only where it is used.
    let g = if ones > TAIL_ONES {
        golomb_for(count, space)
    } else {
        Golomb::new(1)
    };
    // Two loops rather than one with a three-way choice per run length: 1.0 % fewer decoder
    // instructions on KITTI 07 window 1 (cachegrind).
    while ones > TAIL_ONES {
        let slots = space - next;
        if slots == ones {
            set_range(out, next, space);
            r.plain = plain;
            return Ok(());
        }
        let max_gap = slots - ones;
        let gap = plain.golomb(g, max_gap);
        if gap > max_gap {
            return Err(bad_run_length(r, plain, gap));
        }
        // pos < space ≤ 256.
        let pos = next + gap;
        out[(pos / 64) as usize & 3] |= 1 << (pos % 64);
        next = pos + 1;
        ones -= 1;
    }
    while ones > 0 {
        let slots = space - next;
        if slots == ones {
            set_range(out, next, space);
            break;
        }
        let max_gap = slots - ones;
        let gap = if ones == 1 {
            plain.truncated(max_gap + 1)
        } else {
            plain.golomb(tail_golomb(tail, ones, slots), max_gap)
        };
        if gap > max_gap {
            return Err(bad_run_length(r, plain, gap));
        }
        let pos = next + gap;
        out[(pos / 64) as usize & 3] |= 1 << (pos % 64);
        next = pos + 1;
        ones -= 1;
    }
    r.plain = plain;
    Ok(())
}

#[cold]
fn bad_run_length<'a>(r: &mut Reader<'a>, plain: PlainBits<'a>, gap: u32) -> DecodeError {
    r.plain = plain;
    r.error(DecodeErrorKind::OutOfRange {
        field: "residual run length",
        value: gap as u64,
    })
}

/// Sets bits `from..to` (≤ 256) of `bits`.
fn set_range(bits: &mut [u64; 4], from: u32, to: u32) {
    for (w, word) in bits.iter_mut().enumerate() {
        let (lo, hi) = ((64 * w as u32).max(from), (64 * w as u32 + 64).min(to));
        if lo < hi {
            let ones = u64::MAX >> (64 - (hi - lo));
            *word |= ones << (lo % 64);
        }
    }
}

/// `SELECT_IN_BYTE[v][k]`: position of the `k`-th (from 0) set bit of byte `v` (8 if none).
const SELECT_IN_BYTE: [[u8; 8]; 256] = {
    let mut t = [[8u8; 8]; 256];
    let mut v = 0;
    while v < 256 {
        let mut k = 0;
        let mut b = 0;
        while b < 8 {
            if (v >> b) & 1 == 1 {
                t[v][k] = b as u8;
                k += 1;
            }
            b += 1;
        }
        v += 1;
    }
    t
};

/// Byte `j` of the result: set bits of `x` in its bytes `0..=j` (so the top byte is the
/// popcount of `x`; ≤ 64, so no carries between bytes).
#[inline(always)]
fn byte_prefix_counts(x: u64) -> u64 {
    const L8: u64 = 0x0101_0101_0101_0101;
    let mut s = x - ((x >> 1) & 0x5555_5555_5555_5555);
    s = (s & 0x3333_3333_3333_3333) + ((s >> 2) & 0x3333_3333_3333_3333);
    s = (s + (s >> 4)) & 0x0F0F_0F0F_0F0F_0F0F;
    s.wrapping_mul(L8)
}

/// Position of the `r`-th (from 0) set bit of `x`, for `r < x.count_ones()`, given
/// `prefix = byte_prefix_counts(x)` (broadword select: the byte by comparing all prefix sums
/// at once, then a byte table).
#[inline(always)]
fn select64(x: u64, prefix: u64, r: u32) -> u32 {
    const L8: u64 = 0x0101_0101_0101_0101;
    const H8: u64 = 0x8080_8080_8080_8080;
    // High bit of byte j set iff prefix_j ≤ r (each byte r + 128 − prefix_j, never negative).
    let le = (((r as u64 & 0x7F) * L8) | H8).wrapping_sub(prefix) & H8;
    let byte = ((le >> 7).wrapping_mul(L8) >> 56).min(7) as u32;
    let before = (((prefix << 8) >> (8 * byte)) & 0xFF) as u32;
    let in_byte = ((x >> (8 * byte)) & 0xFF) as usize;
    8 * byte + SELECT_IN_BYTE[in_byte][(r.wrapping_sub(before) & 7) as usize] as u32
}

/// The bits of `mask` whose ranks (0 = its lowest set bit) are the set bits of `ranks` (all
/// below the popcount of `mask`): a 256-bit parallel deposit. BMI2's `pdep` where `bmi2` (four
/// instructions instead of a select per rank), else [`deposit_portable`].
#[inline(always)]
fn deposit(ranks: &[u64; 4], mask: &[u64; 4], bmi2: bool) -> [u64; 4] {
    #[cfg(target_arch = "x86_64")]
    if bmi2 {
        // SAFETY: `bmi2` is only true where the CPU has BMI2 (`lanes::bmi2`).
        return unsafe { deposit_bmi2(ranks, mask) };
    }
    let _ = bmi2;
    deposit_portable(ranks, mask)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "bmi2,popcnt")]
fn deposit_bmi2(ranks: &[u64; 4], mask: &[u64; 4]) -> [u64; 4] {
    use std::arch::x86_64::_pdep_u64;
    let r = [ranks[0], ranks[1], ranks[2], ranks[3], 0];
    let mut out = [0u64; 4];
    // Ranks taken by the words below: ≤ 192 before the last word, so `r[i + 1]` exists.
    let mut taken = 0u32;
    for (word, &m) in out.iter_mut().zip(mask) {
        let (i, s) = ((taken / 64) as usize & 3, taken % 64);
        // The 64 ranks from `taken` (the shift pair is 0 for s = 0, not a 64-bit shift).
        let window = (r[i] >> s) | ((r[i + 1] << 1) << (63 - s));
        *word = _pdep_u64(window, m);
        taken += m.count_ones();
    }
    out
}

/// [`deposit`] by one broadword select per rank, the mask word only moving forward and its
/// byte counts computed once. (Walking every mask bit instead measured ≈ 15 % of decode time
/// on KITTI windows.)
fn deposit_portable(ranks: &[u64; 4], mask: &[u64; 4]) -> [u64; 4] {
    let mut bits = [0u64; 4];
    let mut word = 0usize;
    let mut base = 0u32;
    let mut prefix = byte_prefix_counts(mask[0]);
    for (rank_word, &r) in ranks.iter().enumerate() {
        let mut m = r;
        while m != 0 {
            let rank = 64 * rank_word as u32 + m.trailing_zeros();
            m &= m - 1;
            // The wrapping and the mask never act on valid ranks; they keep garbage from
            // panicking.
            while word < 3 && rank.wrapping_sub(base) >= (prefix >> 56) as u32 {
                base += (prefix >> 56) as u32;
                word += 1;
                prefix = byte_prefix_counts(mask[word]);
            }
            bits[word] |= 1 << (select64(mask[word], prefix, rank.wrapping_sub(base)) & 63);
        }
    }
    bits
}

impl ResidualModels {
    /// Estimated bits of coding `residual` (the ideal cost of its positions given the counts,
    /// plus ≈ 5 bits per count).
    pub(crate) fn estimate_bits(&self, residual: &Descriptor, history: &[u64; 4]) -> f32 {
        let bits = words(residual);
        let history_size = popcount(history);
        let inside: u32 = (0..4).map(|i| (bits[i] & history[i]).count_ones()).sum();
        let outside = popcount(&bits) - inside;
        let mut cost = 5.0 + log2_binomial(DESCRIPTOR_BITS - history_size, outside);
        if history_size > 0 {
            cost += 5.0 + log2_binomial(history_size, inside);
        }
        cost
    }

    /// Whether the next observation is coded bit by bit (`fresh`) or as a residual.
    pub(crate) fn encode_kind(
        &mut self,
        w: &mut Writer,
        fresh: bool,
        parent_is_root: bool,
        history: &[u64; 4],
    ) {
        let ctx = !parent_is_root as usize + 2 * (popcount(history) > 0) as usize;
        w.bit(&mut self.fresh[ctx], fresh);
    }

    pub(crate) fn decode_kind(
        &mut self,
        r: &mut Reader<'_>,
        parent_is_root: bool,
        history: &[u64; 4],
    ) -> bool {
        let ctx = !parent_is_root as usize + 2 * (popcount(history) > 0) as usize;
        r.bit(&mut self.fresh[ctx])
    }

    /// Codes `residual` and adds it to the point's `history`. `minority`: the history bits
    /// where the parent is in the minority ([`Votes::minority`]), or `None` where the parent
    /// is not known to the decoder yet (then the history is one class).
    pub(crate) fn encode(
        &mut self,
        w: &mut Writer,
        residual: &Descriptor,
        parent_is_root: bool,
        history: &mut [u64; 4],
        minority: Option<&[u64; 4]>,
    ) -> Result<(), EncodeError> {
        let bits = words(residual);
        let h = *history;
        let history_size = popcount(&h);
        let split = minority.is_some();
        let m: [u64; 4] = std::array::from_fn(|i| minority.map_or(0, |m| m[i] & h[i]));
        let minority_size = popcount(&m);
        // Ranks among the bits outside the history, among the minority bits and among the
        // other history bits (all of it when not split).
        let mut outside = [0u8; DESCRIPTOR_BITS as usize];
        let mut in_minority = [0u8; DESCRIPTOR_BITS as usize];
        let mut in_majority = [0u8; DESCRIPTOR_BITS as usize];
        let (mut n_out, mut n_min, mut n_maj) = (0usize, 0usize, 0usize);
        // History and minority bits in the words before the current one.
        let (mut below, mut below_minority) = (0u32, 0u32);
        for i in 0..4 {
            // Only the residual's bits: each one's rank among the history bits below it is a
            // popcount. (Walking the union of history and residual bits measured 15 % of the
            // encoder's instructions on KITTI 07 window 1, as histories grow to 100+ bits.)
            // The stores are unconditional (the slot is overwritten unless its count
            // advances): a branch on the class mispredicts half the time.
            let mut bit_set = bits[i];
            while bit_set != 0 {
                let b = bit_set.trailing_zeros();
                bit_set &= bit_set - 1;
                let lower = (1u64 << b) - 1;
                let rank = below + (h[i] & lower).count_ones();
                let rank_minority = below_minority + (m[i] & lower).count_ones();
                let in_history = ((h[i] >> b) & 1) as usize;
                let minority_bit = ((m[i] >> b) & 1) as usize;
                // Rank among the bits outside the history: `rank` history bits lie below.
                outside[n_out] = (64 * i as u32 + b - rank) as u8;
                n_out += in_history ^ 1;
                in_minority[n_min] = rank_minority as u8;
                n_min += minority_bit;
                in_majority[n_maj] = (rank - rank_minority) as u8;
                n_maj += in_history & (minority_bit ^ 1);
            }
            below += h[i].count_ones();
            below_minority += m[i].count_ones();
        }
        let ctx = !parent_is_root as usize + 2 * (history_size > 0) as usize;
        self.outside_count[ctx].encode(w, n_out as u64)?;
        encode_positions(w, &outside[..n_out], DESCRIPTOR_BITS - history_size);
        let out_bucket = outside_bucket(n_out as u32);
        if !split {
            if history_size > 0 {
                self.inside_count[history_bucket(history_size)][out_bucket]
                    .encode(w, n_maj as u64)?;
                encode_positions(w, &in_majority[..n_maj], history_size);
            }
        } else {
            if minority_size > 0 {
                self.minority_count[history_bucket(minority_size)][out_bucket]
                    .encode(w, n_min as u64)?;
                encode_positions(w, &in_minority[..n_min], minority_size);
            }
            let majority_size = history_size - minority_size;
            if majority_size > 0 {
                self.majority_count[history_bucket(majority_size)][out_bucket]
                    .encode(w, n_maj as u64)?;
                encode_positions(w, &in_majority[..n_maj], majority_size);
            }
        }
        for i in 0..4 {
            history[i] |= bits[i];
        }
        Ok(())
    }

    /// Inverse of [`ResidualModels::encode`], with the same `minority`.
    pub(crate) fn decode(
        &mut self,
        r: &mut Reader<'_>,
        parent_is_root: bool,
        history: &mut [u64; 4],
        minority: Option<&[u64; 4]>,
    ) -> Result<Descriptor, DecodeError> {
        let h = *history;
        let history_size = popcount(&h);
        let ctx = !parent_is_root as usize + 2 * (history_size > 0) as usize;
        let n_out = self.outside_count[ctx].decode(r, 9, "residual bits")? as u32;
        // Outside positions never fall in the history, so at most 256 − |history| of them.
        if n_out > DESCRIPTOR_BITS - history_size {
            return Err(r.error(DecodeErrorKind::OutOfRange {
                field: "residual bits",
                value: n_out as u64,
            }));
        }
        let mut ranks = [0u64; 4];
        decode_positions(r, n_out, DESCRIPTOR_BITS - history_size, &mut ranks)?;
        if history_size == 0 {
            // Positions among all 256 bits: the residual itself.
            *history = ranks;
            return Ok(descriptor_of(&ranks));
        }
        // Outside positions are ranks among the bits not in the history (they cannot fall in
        // it): coding them in that smaller space measured −4.3 % residual bytes on KITTI 07
        // windows.
        let mut bits = deposit(&ranks, &[!h[0], !h[1], !h[2], !h[3]], self.bmi2);
        let out_bucket = outside_bucket(n_out);
        match minority {
            None => {
                let count = &mut self.inside_count[history_bucket(history_size)][out_bucket];
                let inside = decode_class(r, count, &h, history_size, self.bmi2)?;
                for i in 0..4 {
                    bits[i] |= inside[i];
                }
            }
            Some(m) => {
                let m = std::array::from_fn(|i| m[i] & h[i]);
                let majority: [u64; 4] = std::array::from_fn(|i| h[i] & !m[i]);
                let minority_size = popcount(&m);
                for (mask, size, counts) in [
                    (&m, minority_size, &mut self.minority_count),
                    (
                        &majority,
                        history_size - minority_size,
                        &mut self.majority_count,
                    ),
                ] {
                    if size > 0 {
                        let count = &mut counts[history_bucket(size)][out_bucket];
                        let inside = decode_class(r, count, mask, size, self.bmi2)?;
                        for i in 0..4 {
                            bits[i] |= inside[i];
                        }
                    }
                }
            }
        }
        for i in 0..4 {
            history[i] |= bits[i];
        }
        Ok(descriptor_of(&bits))
    }
}

/// The set bits of one class of history bits (`mask`, `size` of them): their count, then their
/// positions as ranks in the class.
#[inline(always)]
fn decode_class(
    r: &mut Reader<'_>,
    count: &mut UIntModel,
    mask: &[u64; 4],
    size: u32,
    bmi2: bool,
) -> Result<[u64; 4], DecodeError> {
    let n = count.decode(r, 9, "residual bits")? as u32;
    if n > size {
        return Err(r.error(DecodeErrorKind::OutOfRange {
            field: "residual bits in history",
            value: n as u64,
        }));
    }
    let mut ranks = [0u64; 4];
    decode_positions(r, n, size, &mut ranks)?;
    Ok(deposit(&ranks, mask, bmi2))
}

/// Inverse of [`words`].
#[inline(always)]
fn descriptor_of(bits: &[u64; 4]) -> Descriptor {
    let mut out = [0u8; 32];
    for (i, w) in bits.iter().enumerate() {
        out[i * 8..i * 8 + 8].copy_from_slice(&w.to_le_bytes());
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::xor;

    fn descriptor(seed: u64) -> Descriptor {
        let mut x = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
        let mut d = [0u8; 32];
        for b in &mut d {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            *b = x as u8;
        }
        d
    }

    #[test]
    fn spanning_tree_is_minimal_on_a_chain() {
        // root -> a -> b -> c, each one bit further: the MST is the chain.
        let root = [0u8; 32];
        let mut a = root;
        a[0] = 1;
        let mut b = a;
        b[1] = 1;
        let mut c = b;
        c[2] = 1;
        let obs = [c, a, b];
        let (mut parent, mut scratch) = (Vec::new(), Vec::new());
        spanning_tree(&root, &obs, &mut parent, &mut scratch);
        assert_eq!(parent[1..], [3, 0, 2]);
        let (mut order, mut fc, mut ns) = (Vec::new(), Vec::new(), Vec::new());
        assert!(breadth_first(&parent, &mut order, &mut fc, &mut ns));
        assert_eq!(order, [2, 3, 1]);
    }

    #[test]
    fn golomb_parameter_is_near_the_optimal_one() {
        for space in 1..=DESCRIPTOR_BITS {
            for count in 1..=space {
                let p = count as f64 / space as f64;
                let optimal = if count == space {
                    1.0
                } else {
                    ((2.0 - p).ln() / -(1.0 - p).ln()).ceil().max(1.0)
                };
                let m = golomb_for(count, space).m() as f64;
                assert!(
                    (m - optimal).abs() <= 1.0,
                    "count {count} space {space}: {m} vs {optimal}"
                );
            }
        }
    }

    #[test]
    fn breadth_first_rejects_cycles() {
        let parent = [0, 2, 1, 0];
        let (mut order, mut fc, mut ns) = (Vec::new(), Vec::new(), Vec::new());
        assert!(!breadth_first(&parent, &mut order, &mut fc, &mut ns));
    }

    #[test]
    fn parent_symbols_round_trip() {
        for n in 1..8u32 {
            for j in 1..=n {
                for p in 0..=n {
                    if p != j {
                        let s = parent_symbol(j, p);
                        assert_eq!(parent_from_symbol(j, n, s), Some(p));
                    }
                }
            }
        }
        assert_eq!(parent_from_symbol(1, 3, 2), None);
        assert_eq!(parent_from_symbol(3, 3, 1), None);
    }

    /// Some residuals with an unsplit history, the others with a minority class from a
    /// pattern (also bits outside the history, which the coder must ignore).
    fn minority_for(i: usize, history: &[u64; 4]) -> Option<[u64; 4]> {
        match i % 3 {
            0 => None,
            1 => Some(words(&descriptor(i as u64 + 77))),
            _ => Some(*history),
        }
    }

    #[test]
    fn residuals_round_trip_including_extremes() {
        let mut residuals = vec![[0u8; 32], [0xFF; 32]];
        let mut last = [0u8; 32];
        last[31] = 0x80;
        residuals.push(last);
        for s in 0..300u64 {
            let mut r = xor(&descriptor(s), &descriptor(s + 1000));
            // sparsen to ~s % 40 bits
            for (i, b) in r.iter_mut().enumerate() {
                if !(i as u64 + s).is_multiple_of(5) {
                    *b &= (s as u8).wrapping_mul(37) & 0x11;
                }
            }
            residuals.push(r);
        }
        let mut models = ResidualModels::default();
        let mut w = Writer::new("t", false);
        let mut history = [0u64; 4];
        for (i, r) in residuals.iter().enumerate() {
            if i % 7 == 0 {
                history = [0; 4];
            }
            let minority = minority_for(i, &history);
            models
                .encode(&mut w, r, i % 2 == 0, &mut history, minority.as_ref())
                .unwrap();
        }
        let bytes = w.finish().unwrap();
        let mut models = ResidualModels::default();
        let mut rd = Reader::new(&bytes, "t", 0).unwrap();
        let mut history = [0u64; 4];
        for (i, r) in residuals.iter().enumerate() {
            if i % 7 == 0 {
                history = [0; 4];
            }
            let minority = minority_for(i, &history);
            assert_eq!(
                &models
                    .decode(&mut rd, i % 2 == 0, &mut history, minority.as_ref())
                    .unwrap(),
                r
            );
        }
    }

    #[test]
    fn votes_find_the_bits_where_the_parent_is_in_the_minority() {
        // Against counting: random points of up to 40 decoded descriptors (so counts with up
        // to six bits) and one of 300 (nine), each parent one of them.
        let mut votes = Votes::default();
        for point in 0..200u64 {
            let n = if point == 7 {
                300
            } else {
                1 + (point % 40) as usize
            };
            votes.reset(&descriptor(point));
            let root = words(&descriptor(point));
            // Descriptors near the root: a few unstable bits flipped at random.
            let unstable = words(&descriptor(point + 5000));
            let decoded: Vec<[u64; 4]> = (0..n)
                .map(|j| {
                    if j == 0 {
                        return root;
                    }
                    let flips = words(&descriptor(point * 100 + j as u64));
                    std::array::from_fn(|i| root[i] ^ (flips[i] & unstable[i]))
                })
                .collect();
            for d in &decoded[1..] {
                votes.add(&descriptor_of(d));
            }
            let history = words(&descriptor(point + 9000));
            for parent in &decoded {
                let mut expected = [0u64; 4];
                for b in 0..256 {
                    let (w, s) = (b / 64, b % 64);
                    let disagree = decoded
                        .iter()
                        .filter(|d| (d[w] ^ parent[w]) >> s & 1 == 1)
                        .count();
                    if history[w] >> s & 1 == 1 && 2 * disagree >= n {
                        expected[w] |= 1 << s;
                    }
                }
                assert_eq!(
                    votes.minority(&descriptor_of(parent), &history),
                    expected,
                    "n {n}"
                );
            }
        }
    }

    #[test]
    fn deposit_sets_the_ranked_bits_of_the_mask() {
        let mut x = 0x2545_F491_4F6C_DD1Du64;
        let mut next = || {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            x
        };
        for round in 0..3000 {
            let mut mask: [u64; 4] = std::array::from_fn(|_| next());
            match round % 4 {
                0 => mask[1] = 0,
                1 => mask = [u64::MAX, 0, u64::MAX, 1 << 63],
                2 => mask[0] &= next() & next(),
                _ => {}
            }
            let bits: Vec<usize> = (0..256)
                .filter(|&i| mask[i / 64] >> (i % 64) & 1 == 1)
                .collect();
            // A random subset of the ranks.
            let mut ranks = [0u64; 4];
            let mut expected = [0u64; 4];
            for (rank, &bit) in bits.iter().enumerate() {
                if next() % 3 == 0 {
                    ranks[rank / 64] |= 1 << (rank % 64);
                    expected[bit / 64] |= 1 << (bit % 64);
                }
            }
            assert_eq!(deposit_portable(&ranks, &mask), expected, "{mask:x?}");
            #[cfg(target_arch = "x86_64")]
            if std::arch::is_x86_feature_detected!("bmi2") {
                // SAFETY: BMI2 detected.
                assert_eq!(
                    unsafe { deposit_bmi2(&ranks, &mask) },
                    expected,
                    "{mask:x?}"
                );
            }
        }
    }

    #[test]
    fn select64_finds_every_set_bit() {
        let mut x = 0x9E37_79B9_7F4A_7C15u64;
        for _ in 0..2000 {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            for word in [x, x & (x >> 3), x | (x << 5), u64::MAX, 1 << 63, 1] {
                let mut m = word;
                let mut r = 0;
                while m != 0 {
                    assert_eq!(
                        select64(word, byte_prefix_counts(word), r),
                        m.trailing_zeros(),
                        "{word:#x} rank {r}"
                    );
                    m &= m - 1;
                    r += 1;
                }
            }
        }
    }
}
