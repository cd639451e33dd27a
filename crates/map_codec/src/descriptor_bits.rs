//! The context structure of descriptor bits, and the encoder's estimate for observations that
//! are cheaper coded bit by bit than as residuals. (The bits themselves are coded in rANS
//! lanes: roots in `root_lanes.rs`, those observations in `fresh_lanes.rs`.)
//!
//! The bits of an ORB descriptor are far from independent: each is the sign of an intensity
//! difference between two pattern points, and patches are mostly smooth, so tests whose point
//! pairs point the same way agree (correlations up to 0.64 on the KITTI 07 windows). Each bit
//! is therefore coded in the context of its [`MAX_PARENTS`] most correlated lower bits. Measured
//! on KITTI 07 window 1 (3301 roots), format 6's adaptive range coder: the root section went
//! from 83.0 kB (format 4: plain bits, or the XOR to a near earlier descriptor found by
//! multi-index hashing) to 68.6 kB, 166 bits per root including the structure; format 7's
//! static logistic model per bit, 68.0 kB. The structure (which bits are each bit's context) is
//! learnt by the encoder from the submap's own roots and sent at the head of the section
//! (≈ 1.2 kB), so nothing is tuned to one dataset, and descriptors without such correlations
//! (random ones) get no contexts and cost their 256 plain bits.
//!
//! An observation far from its tree parent (d bits apart) costs ≈ log2 C(256, d) bits as a
//! residual; coded bit by bit, each bit's probability comes from its structural context's
//! probability, its parent's bit and whether it is in the point's flip history. The encoder
//! prices candidates with an adaptive estimate of that ([`DescriptorBitModel`]) and codes one
//! bit by bit where that saves at least `FRESH_MARGIN_BITS` (see `codec.rs` for how the margin
//! trades bytes for speed; format 6, 32 bits: on KITTI 07 window 1 3001 of 18873 observations,
//! none of the synthetic generator's, whose bits are independent, took that window from 409.9
//! to 388.5 kB). Format 6 paid for it in decoding time, ≈ 4–6 ns per bit coded this way against
//! ≈ 11 ns per set bit of a residual; format 7 decodes both roots and these observations in
//! rANS lanes (`lanes.rs`, ≈ 1 ns per bit with AVX2) with static probabilities.

use crate::descriptors::words;
use crate::entropy::{CountingBin, Reader, Writer};
use crate::error::{DecodeError, DecodeErrorKind};
use crate::model::Descriptor;
use crate::root_lanes::RootLanes;

const BITS: usize = 256;
/// Context bits per descriptor bit. Measured on KITTI 07 window 1 (root section bytes): 3 →
/// 73.7 kB, 4 → 70.3 kB, 5 → 68.6 kB, 6 → 68.2 kB (and ≈ 4 % slower decoding than 5).
pub(crate) const MAX_PARENTS: usize = 5;
/// The structure is learnt from at most this many roots (evenly spread over the submap).
const SAMPLE: usize = 2048;
/// A lower bit becomes a context only if its correlation with the bit is at least this (in
/// absolute value), or 4.5 standard errors of a sample correlation of independent bits if
/// more: over 2048 independent roots the largest of the 32 640 sample correlations is
/// ≈ 0.1, and a useless context only spreads the bit's decisions thinner.
const MIN_CORRELATION: f64 = 0.12;

/// For each bit, up to [`MAX_PARENTS`] lower bits whose values select its context, stored
/// as index + 1 (0 = unused: the coders keep an always-zero bit in front of the descriptor's,
/// so every context is computed the same way, without branches).
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct BitStructure {
    parents: [[u8; MAX_PARENTS]; BITS],
    counts: [u8; BITS],
}

/// Bits needed to write a parent of bit `i` (a value below `i`).
#[inline]
fn parent_bits(i: usize) -> u32 {
    usize::BITS - (i.max(1) - 1).leading_zeros()
}

/// The bits of `d` as bytes 0/1 behind the always-zero one.
#[inline(always)]
pub(crate) fn unpacked(d: &Descriptor) -> [u8; BITS + 1] {
    let w = words(d);
    let mut b = [0u8; BITS + 1];
    for (k, chunk) in b[1..].chunks_exact_mut(8).enumerate() {
        chunk.copy_from_slice(&spread(w[k / 8] >> (8 * (k % 8))).to_le_bytes());
    }
    b
}

/// Transposes a 64 × 64 bit matrix in place: bit `c` of row `r` becomes bit `r` of row `c`
/// (rows as words, bit 0 first), by swapping ever smaller blocks across the diagonal.
fn transpose_64(rows: &mut [u64; 64]) {
    let mut width = 32;
    let mut mask: u64 = 0x0000_0000_FFFF_FFFF;
    while width != 0 {
        let mut k = 0;
        while k < 64 {
            // Rows k and k + width: the high block of row k swaps with the low block of row k + width.
            let t = ((rows[k] >> width) ^ rows[k + width]) & mask;
            rows[k] ^= t << width;
            rows[k + width] ^= t;
            k = (k + width + 1) & !width;
        }
        width >>= 1;
        mask ^= mask << width;
    }
}

/// The low 8 bits of `x` as eight bytes 0/1 (byte k = bit k). Bit-at-a-time unpacking
/// measured ≈ 10 % of the encoder's instructions (every observation the encoder prices is
/// unpacked): copies of the byte in every lane, lane k keeps bit k, and adding 0x7F moves any
/// set bit to bit 7 of its lane without carrying into the next.
#[inline(always)]
fn spread(x: u64) -> u64 {
    const LANES: u64 = 0x0101_0101_0101_0101;
    let kept = ((x & 0xFF) * LANES) & 0x8040_2010_0804_0201;
    ((kept + 0x7F * LANES) >> 7) & LANES
}

impl BitStructure {
    /// No contexts: every bit on its own.
    pub(crate) fn independent() -> Self {
        BitStructure {
            parents: [[0; MAX_PARENTS]; BITS],
            counts: [0; BITS],
        }
    }

    /// The parents of bit `i` as column indices (bit + 1; 0 = the always-zero bit).
    pub(crate) fn parents_of(&self, i: usize) -> [u8; MAX_PARENTS] {
        self.parents[i]
    }

    /// How many parents bit `i` has.
    pub(crate) fn count_of(&self, i: usize) -> usize {
        self.counts[i] as usize
    }

    /// Whether some bit has a context.
    pub(crate) fn has_contexts(&self) -> bool {
        self.counts.iter().any(|&c| c > 0)
    }

    /// The most correlated lower bits of each bit, over (a sample of) `roots`.
    pub(crate) fn learn(roots: &[&Descriptor]) -> Self {
        let n = roots.len().min(SAMPLE);
        let mut s = Self::independent();
        if n < 64 {
            return s;
        }
        // Bit columns over the sample, as bit sets: 64 roots × 64 bits at a time, transposed
        // (setting the bits one by one measured a quarter of this function's time).
        let column_words = n.div_ceil(64);
        let mut columns = vec![0u64; BITS * column_words];
        for block in 0..column_words {
            let rows = (n - 64 * block).min(64);
            for w in 0..4 {
                let mut tile = [0u64; 64];
                for (r, t) in tile.iter_mut().take(rows).enumerate() {
                    let k = 64 * block + r;
                    *t = words(roots[k * roots.len() / n])[w];
                }
                transpose_64(&mut tile);
                for (c, &t) in tile.iter().enumerate() {
                    columns[(64 * w + c) * column_words + block] = t;
                }
            }
        }
        let ones: Vec<f64> = columns
            .chunks_exact(column_words)
            .map(|c| c.iter().map(|w| w.count_ones() as f64).sum())
            .collect();
        let nf = n as f64;
        let min_correlation = MIN_CORRELATION.max(4.5 / nf.sqrt());
        // |corr| ≥ min ⟺ |n·both − ones_i·ones_j| ≥ min · spread_i · spread_j: no division per
        // pair, the correlation computed only for the pairs that pass.
        let spread: Vec<f64> = ones.iter().map(|&c| (c * (nf - c)).sqrt()).collect();
        let mut candidates: Vec<(f64, u8)> = Vec::with_capacity(BITS);
        for i in 1..BITS {
            candidates.clear();
            if spread[i] == 0.0 {
                continue;
            }
            let ci = &columns[i * column_words..(i + 1) * column_words];
            let threshold_i = min_correlation * spread[i];
            for j in 0..i {
                if spread[j] == 0.0 {
                    continue;
                }
                let cj = &columns[j * column_words..(j + 1) * column_words];
                let both: u32 = ci.iter().zip(cj).map(|(a, b)| (a & b).count_ones()).sum();
                let covariance = nf * both as f64 - ones[i] * ones[j];
                if covariance.abs() >= threshold_i * spread[j] {
                    let corr = covariance / (spread[i] * spread[j]);
                    candidates.push((corr.abs(), j as u8));
                }
            }
            candidates.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
            for (k, &(_, j)) in candidates.iter().take(MAX_PARENTS).enumerate() {
                s.parents[i][k] = j + 1;
            }
            s.counts[i] = candidates.len().min(MAX_PARENTS) as u8;
        }
        s
    }

    /// Plain bits: per bit its parent count (3 bits), then each parent (below the bit, in
    /// ⌈log2 i⌉ bits). ≈ 1 kB for a full structure, 96 bytes for an empty one.
    pub(crate) fn write(&self, w: &mut Writer) {
        for i in 0..BITS {
            w.bypass(self.counts[i] as u64, 3);
            for &p in &self.parents[i][..self.counts[i] as usize] {
                w.bypass(p as u64 - 1, parent_bits(i));
            }
        }
    }

    pub(crate) fn read(r: &mut Reader<'_>) -> Result<Self, DecodeError> {
        let mut s = Self::independent();
        for i in 0..BITS {
            let count = r.bypass(3) as usize;
            if count > MAX_PARENTS || (i == 0 && count > 0) {
                return Err(r.error(DecodeErrorKind::OutOfRange {
                    field: "root bit context count",
                    value: count as u64,
                }));
            }
            for k in 0..count {
                let p = r.bypass(parent_bits(i)) as usize;
                if p >= i {
                    return Err(r.error(DecodeErrorKind::OutOfRange {
                        field: "root bit context",
                        value: p as u64,
                    }));
                }
                s.parents[i][k] = p as u8 + 1;
            }
            s.counts[i] = count as u8;
        }
        if r.overran() {
            return Err(r.error(DecodeErrorKind::Truncated { needed: 1 }));
        }
        Ok(s)
    }

    /// Context of bit `i` given the bits before it (`b`, behind the always-zero one).
    #[inline(always)]
    fn context(&self, i: usize, b: &[u8; BITS + 1]) -> usize {
        let p = &self.parents[i];
        let mut ctx = 0usize;
        for (k, &pk) in p.iter().enumerate() {
            ctx |= (b[pk as usize] as usize) << k;
        }
        (i << MAX_PARENTS) | ctx
    }
}

const CONTEXTS: usize = BITS << MAX_PARENTS;

/// Levels the structural probability is cut into for the observation model. Measured on the
/// KITTI 07 windows, ICL-NUIM and a rendered submap with the structure frozen after the roots
/// (ideal adaptive costs of the observations coded bit by bit): 32 levels 0.1–0.3 kB below 16.
const SSE_LEVELS: usize = 32;
/// First guess of how often an observation's bit equals its tree parent's, outside and inside
/// the point's flip history: below what the KITTI 07 residuals show (≈ 91 % and ≈ 79 %), so
/// that maps unlike them are not penalised while it is learnt; the model starts at the mean of
/// this and the structural probability.
const PRIOR_AGREEMENT: [f64; 2] = [0.8, 0.6];
/// Weight of that first guess, in decisions.
const PRIOR_WEIGHT: u32 = 8;

/// An observation as the encoder prices it: its bits, the parent's and history bits, and the
/// structural context of each bit priced so far (kept for coding it if it wins: computing
/// them measured ≈ a third of the encoder's instructions).
pub(crate) struct PricedObservation {
    bits: [u8; BITS + 1],
    parent_and_history: [u8; BITS],
    contexts: [u16; BITS],
    /// Whether `contexts` holds every bit's (pricing ran to the end).
    complete: bool,
}

impl PricedObservation {
    pub(crate) fn new(child: &Descriptor, parent: &Descriptor, history: &[u64; 4]) -> Self {
        PricedObservation {
            bits: unpacked(child),
            parent_and_history: parent_and_history(parent, history),
            contexts: [0; BITS],
            complete: false,
        }
    }
}

/// The observation model: observations far from their tree parent coded bit by bit, each
/// bit's probability a secondary estimate from its structural context's probability (the
/// roots' static model, [`RootLanes`]), its tree parent's bit and whether it is in the point's
/// flip history. Format 6 took the structural probabilities from the roots' adaptive bins
/// frozen after the last root; format 7 from the static rows the roots are coded with.
#[derive(Debug, Clone)]
pub(crate) struct DescriptorBitModel {
    structure: BitStructure,
    /// Per context, its structural probability's level (see [`SSE_LEVELS`]), set by
    /// [`DescriptorBitModel::set_levels`] (the middle one before).
    levels: Box<[u8; CONTEXTS]>,
    /// Observations: a secondary estimate per (level of the structural probability, the tree
    /// parent's bit, the bit in the point's flip history).
    observation: [CountingBin; OBSERVATION_SLOTS],
}

const OBSERVATION_SLOTS: usize = SSE_LEVELS * 4;

/// Slot of the secondary estimate, from the structural level and `parent_and_history` = the
/// parent's bit × 2 + the history bit (see [`parent_and_history`]).
#[inline(always)]
fn observation_slot(level: u8, parent_and_history: u8) -> usize {
    (((level as usize) << 2) | parent_and_history as usize) & (OBSERVATION_SLOTS - 1)
}

/// Per bit, the tree parent's bit × 2 + whether the bit is in the point's flip history.
#[inline(always)]
fn parent_and_history(parent: &Descriptor, history: &[u64; 4]) -> [u8; BITS] {
    let p = words(parent);
    let mut out = [0u8; BITS];
    for (k, chunk) in out.chunks_exact_mut(8).enumerate() {
        let shift = 8 * (k % 8);
        let lanes = (spread(p[k / 8] >> shift) << 1) | spread(history[k / 8] >> shift);
        chunk.copy_from_slice(&lanes.to_le_bytes());
    }
    out
}

impl DescriptorBitModel {
    pub(crate) fn new(structure: BitStructure) -> Self {
        let observation = std::array::from_fn(|slot| {
            let level = slot >> 2;
            let (parent_bit, history_bit) = ((slot >> 1) & 1, slot & 1);
            let structural = (level as f64 + 0.5) / SSE_LEVELS as f64;
            let agree = PRIOR_AGREEMENT[history_bit];
            let from_parent = if parent_bit == 0 { agree } else { 1.0 - agree };
            let p0 = 0.5 * (structural + from_parent);
            CountingBin::with((p0 * 65536.0) as u32, PRIOR_WEIGHT)
        });
        DescriptorBitModel {
            structure,
            levels: Box::new([(SSE_LEVELS / 2) as u8; CONTEXTS]),
            observation,
        }
    }

    /// Takes the roots' static probabilities as the structural estimate of observation bits.
    pub(crate) fn set_levels(&mut self, roots: &RootLanes) {
        for (slot, level) in self.levels.iter_mut().enumerate() {
            let (i, ctx) = (slot >> MAX_PARENTS, slot & ((1 << MAX_PARENTS) - 1));
            *level = ((roots.p0_16(i, ctx) as usize * SSE_LEVELS) >> 16).min(SSE_LEVELS - 1) as u8;
        }
    }

    /// Whether the observation would cost fewer than `budget` bits now coded bit by bit (see
    /// [`DescriptorBitModel::encode_priced_observation`]); encoder-side, nothing is updated.
    /// Stops as soon as the budget is spent; when it returns true, `observation` holds every
    /// bit's context for coding it. (Candidates that lose are mostly close to the budget: on
    /// KITTI 07 window 1 they were priced to 226 of their 256 bits on average, and pricing the
    /// bits that differ from the parent's first found none out sooner.)
    pub(crate) fn observation_cheaper_than(
        &self,
        observation: &mut PricedObservation,
        budget: f32,
    ) -> bool {
        let o = observation;
        let levels = &self.levels;
        let mut cost = 0f32;
        for block in 0..BITS / 32 {
            for i in 32 * block..32 * block + 32 {
                let ctx = self.structure.context(i, &o.bits) & (CONTEXTS - 1);
                o.contexts[i] = ctx as u16;
                let slot = observation_slot(levels[ctx], o.parent_and_history[i]);
                cost += self.observation[slot].cost_bits(o.bits[i + 1] == 1);
            }
            if cost >= budget {
                return false;
            }
        }
        o.complete = true;
        true
    }

    /// Counts a chosen observation into the adaptive estimate the encoder prices with (the
    /// bits themselves go to [`crate::fresh_lanes`], whose static table is fitted to the
    /// chosen observations afterwards). Returns its cost under the estimate (bits, 0 unless
    /// `metered`: the trimming weights need it, plain encoding does not) and its decisions for
    /// the lanes: per bit its slot (structural level × 4 + parent bit × 2 + history bit) in
    /// the low 7 bits, the bit in bit 7. Its contexts are those
    /// [`DescriptorBitModel::observation_cheaper_than`] found, or are found now if pricing
    /// stopped.
    pub(crate) fn commit_priced_observation(
        &mut self,
        o: &mut PricedObservation,
        metered: bool,
    ) -> (f32, [u8; BITS]) {
        if !o.complete {
            for i in 0..BITS {
                o.contexts[i] = (self.structure.context(i, &o.bits) & (CONTEXTS - 1)) as u16;
            }
            o.complete = true;
        }
        let levels = &self.levels;
        let mut cost = 0f32;
        let mut decisions = [0u8; BITS];
        for (i, d) in decisions.iter_mut().enumerate() {
            let level = levels[o.contexts[i] as usize & (CONTEXTS - 1)];
            let slot = observation_slot(level, o.parent_and_history[i]);
            let bin = &mut self.observation[slot];
            let bit = o.bits[i + 1] == 1;
            if metered {
                cost += bin.cost_bits(bit);
            }
            bin.update(bit);
            *d = slot as u8 | (bit as u8) << 7;
        }
        (cost, decisions)
    }
}

/// A root without contexts: its 256 bits plain.
pub(crate) fn write_plain_root(w: &mut Writer, d: &Descriptor) {
    for word in words(d) {
        w.bypass(word, 64);
    }
}

/// Inverse of [`write_plain_root`].
pub(crate) fn read_plain_root(r: &mut Reader<'_>) -> Descriptor {
    let mut out = [0u8; 32];
    for chunk in out.chunks_exact_mut(8) {
        chunk.copy_from_slice(&r.bypass(64).to_le_bytes());
    }
    out
}

/// Descriptors whose odd bits copy the even bit below nine times in ten (test data).
#[cfg(test)]
pub(crate) fn correlated_descriptors(n: usize, seed: u64) -> Vec<Descriptor> {
    let mut x = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    let mut next = || {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        x
    };
    (0..n)
        .map(|_| {
            let mut d = [0u8; 32];
            for i in (0..BITS).step_by(2) {
                let b = next() & 1 == 1;
                let copy = if next() % 10 == 0 { !b } else { b };
                d[i / 8] |= (b as u8) << (i % 8) | (copy as u8) << ((i + 1) % 8);
            }
            d
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn learns_the_correlated_bits() {
        let ds = correlated_descriptors(3000, 1);
        let refs: Vec<&Descriptor> = ds.iter().collect();
        let s = BitStructure::learn(&refs);
        for i in (1..BITS).step_by(2) {
            assert_eq!(s.counts[i], 1, "bit {i}");
            assert_eq!(s.parents[i][0] as usize, i, "parent of {i} (stored + 1)");
        }
        let mut w = Writer::new("t", true);
        s.write(&mut w);
        let bytes = w.finish().unwrap();
        let mut r = Reader::new(&bytes, "t", 0).unwrap();
        assert_eq!(BitStructure::read(&mut r).unwrap(), s);
        r.finish().unwrap();
    }

    #[test]
    fn pricing_learns_the_parents_bits() {
        // Children that keep 90 % of their parent's bits: priced bit by bit they cost far
        // below 256 once the estimate has seen a few.
        let parents = correlated_descriptors(600, 1);
        let mut x = 99u64;
        let children: Vec<Descriptor> = parents
            .iter()
            .map(|p| {
                let mut c = *p;
                for i in 0..BITS {
                    x = x
                        .wrapping_mul(6364136223846793005)
                        .wrapping_add(1442695040888963407);
                    if (x >> 33).is_multiple_of(10) {
                        c[i / 8] ^= 1 << (i % 8);
                    }
                }
                c
            })
            .collect();
        let refs: Vec<&Descriptor> = parents.iter().collect();
        let s = BitStructure::learn(&refs);
        let roots = RootLanes::fit(&s, &crate::root_lanes::RootDecisions::new(&s, &refs));
        let history = [0x00FF_00FF_00FF_00FFu64; 4];
        let mut model = DescriptorBitModel::new(s.clone());
        model.set_levels(&roots);
        let mut total = 0.0;
        for (p, c) in parents.iter().zip(&children) {
            let mut o = PricedObservation::new(c, p, &history);
            // Half priced to the end, half stopped at once (contexts found when committed).
            let budget = if c[0] % 2 == 0 { f32::INFINITY } else { 0.0 };
            assert_eq!(model.observation_cheaper_than(&mut o, budget), budget > 0.0);
            total += model.commit_priced_observation(&mut o, true).0;
        }
        // ≈ 256 × H(0.1) ≈ 120 bits each once learnt.
        let per = total / children.len() as f32;
        assert!(per < 150.0, "{per} bits per observation");
        let mut o = PricedObservation::new(&children[0], &parents[0], &history);
        assert!(model.observation_cheaper_than(&mut o, 200.0));
        assert!(!model.observation_cheaper_than(&mut o, 20.0));
    }

    #[test]
    fn transposes_bit_matrices() {
        let mut x = 0x9E37_79B9_7F4A_7C15u64;
        let rows: [u64; 64] = std::array::from_fn(|_| {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            x
        });
        let mut t = rows;
        transpose_64(&mut t);
        for (r, row) in rows.iter().enumerate() {
            for (c, column) in t.iter().enumerate() {
                assert_eq!((column >> r) & 1, (row >> c) & 1, "row {r}, bit {c}");
            }
        }
    }

    #[test]
    fn spreads_and_unpacks_bits_in_order() {
        for x in 0..256u64 {
            let lanes = spread(x | 0xFF00).to_le_bytes();
            for (k, &lane) in lanes.iter().enumerate() {
                assert_eq!(lane as u64, (x >> k) & 1, "byte {x:#x}, bit {k}");
            }
        }
        let d: Descriptor = std::array::from_fn(|i| (i as u8).wrapping_mul(37) ^ 0xA5);
        let history = [0x0123_4567_89AB_CDEF, !0, 0, 0xF0F0_F0F0_0F0F_0F0F];
        let (b, ph) = (unpacked(&d), parent_and_history(&d, &history));
        assert_eq!(b[0], 0);
        for i in 0..BITS {
            let bit = (d[i / 8] >> (i % 8)) & 1;
            assert_eq!(b[i + 1], bit, "bit {i}");
            assert_eq!(
                ph[i],
                (bit << 1) | ((history[i / 64] >> (i % 64)) & 1) as u8
            );
        }
    }

    #[test]
    fn independent_bits_get_no_contexts() {
        let mut x = 12345u64;
        let ds: Vec<Descriptor> = (0..2048)
            .map(|_| {
                let mut d = [0u8; 32];
                for b in &mut d {
                    x = x
                        .wrapping_mul(6364136223846793005)
                        .wrapping_add(1442695040888963407);
                    *b = (x >> 56) as u8;
                }
                d
            })
            .collect();
        let refs: Vec<&Descriptor> = ds.iter().collect();
        assert_eq!(BitStructure::learn(&refs), BitStructure::independent());
    }
}
