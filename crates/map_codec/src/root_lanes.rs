//! Root descriptors in interleaved rANS lanes: the bits of every map point's own descriptor,
//! each in the context of its most correlated lower bits (the [`BitStructure`]), with static
//! probabilities, decoded sixteen roots at a time.
//!
//! The adaptive range coder of format 6 decoded ≈ 1.65 µs per root on KITTI 07 window 1, a
//! quarter of the whole decode: every decision waited for the previous one (the range, the
//! bit, the next bit's context, its adaptive probability). Here
//!
//! - each bit's probabilities come from a logistic model the encoder fits to the submap's
//!   roots, logit P(0) = w₀ + Σ wₖ·parentₖ, sent as 8-bit weights (≈ 1.5 kB): no decision
//!   waits for an update, and the table is a quarter of what a quantised level per context
//!   costs (4.9 kB);
//! - root `r` of a batch of 16 has its own rANS state (lane `r`), the lanes share one stream
//!   of 16-bit words, and a batch is decoded bit-major, so sixteen decisions with independent
//!   dependency chains are in flight;
//! - with AVX2, eight lanes per register: a bit's context for eight roots from its parents'
//!   columns (a byte per bit, lane `l` in bit `l`), the probability by permutes of the bit's
//!   32-entry row, the refill by a permutation per mask of the lanes that need a word.
//!
//! Measured with `examples/rans_lanes_roots.rs` on KITTI 07 window 1 (3301 roots): 68.0 kB
//! (stream 65.2 + structure 1.3 + weights 1.5) against 68.6 kB for format 6's section, and
//! ≈ 1 ns per decision (265 ns per root) with AVX2, ≈ 5 ns without.

use crate::descriptor_bits::{BitStructure, MAX_PARENTS, unpacked};
use crate::entropy::{Reader, Writer};
use crate::error::{DecodeError, DecodeErrorKind};
use crate::model::Descriptor;

const BITS: usize = 256;
pub(crate) const CONTEXTS: usize = 1 << MAX_PARENTS;
/// Probability precision of the lanes (bits).
const PROB_BITS: u32 = 12;
const M: u32 = 1 << PROB_BITS;
/// rANS state interval [2^16, 2^32), renormalised by 16-bit words.
const STATE_LOW: u32 = 1 << 16;
pub(crate) const LANES: usize = 16;
/// Weights are sent in units of 1/8, as i8.
const WEIGHT_SCALE: f64 = 8.0;
/// Newton steps of the logistic fit (it converges in 4–6 on real roots; a few more for safety).
const FIT_ITERATIONS: usize = 10;
/// Ridge on the fit's weights: keeps contexts that always decide the same way finite.
const RIDGE: f64 = 1e-2;

/// `SIGMOID[z + SIGMOID_OFFSET]` = P(0) in 1/2^12 (clamped to [1, 2^12 − 1]) for a logit of
/// z/8, for every z a bit's weights can sum to: built at compile time so that every platform
/// decodes the same probabilities.
const SIGMOID_OFFSET: i32 = 128 * (MAX_PARENTS as i32 + 1);
static SIGMOID: [u16; 2 * SIGMOID_OFFSET as usize + 1] = {
    let mut t = [0u16; 2 * SIGMOID_OFFSET as usize + 1];
    let mut k = 0;
    while k < t.len() {
        let z = (k as i32 - SIGMOID_OFFSET) as f64 / WEIGHT_SCALE;
        let p = 1.0 / (1.0 + exp(-z));
        let q = (p * M as f64 + 0.5) as i64;
        t[k] = if q < 1 {
            1
        } else if q > (M - 1) as i64 {
            (M - 1) as u16
        } else {
            q as u16
        };
        k += 1;
    }
    t
};

/// e^x as a `const fn`: x = n·ln 2 + r with |r| ≤ ln 2 / 2, e^r by its series.
const fn exp(x: f64) -> f64 {
    if x > 700.0 {
        return f64::INFINITY;
    }
    if x < -700.0 {
        return 0.0;
    }
    let n = (x / std::f64::consts::LN_2 + if x < 0.0 { -0.5 } else { 0.5 }) as i64;
    let r = x - n as f64 * std::f64::consts::LN_2;
    let (mut term, mut sum, mut k) = (1.0, 1.0, 1.0);
    while k < 30.0 {
        term *= r / k;
        sum += term;
        k += 1.0;
    }
    let mut scale = 1.0;
    let mut i = 0;
    while i < n.unsigned_abs() {
        scale *= 2.0;
        i += 1;
    }
    if n < 0 { sum / scale } else { sum * scale }
}

/// The static model of the roots: the structure's parents (as column indices, see
/// [`BitStructure`]) and per bit its weights and the resulting probabilities of 0 per context.
#[derive(Debug, Clone)]
pub(crate) struct RootLanes {
    parents: [[u8; MAX_PARENTS]; BITS],
    counts: [u8; BITS],
    weights: Vec<[i8; MAX_PARENTS + 1]>,
    /// P(0) in 1/2^12 per (bit, context); contexts beyond a bit's parents repeat unused.
    rows: Vec<[u32; CONTEXTS]>,
}

/// Context of bit `i` of `d` (parents as column indices: 0 is the always-zero bit).
#[inline(always)]
fn context(parents: &[u8; MAX_PARENTS], d: &Descriptor) -> usize {
    let mut ctx = 0;
    for (k, &p) in parents.iter().enumerate() {
        if p > 0 {
            let b = p as usize - 1;
            ctx |= (((d[b / 8] >> (b % 8)) & 1) as usize) << k;
        }
    }
    ctx
}

#[inline(always)]
fn bit(d: &Descriptor, i: usize) -> bool {
    (d[i / 8] >> (i % 8)) & 1 == 1
}

const CONTEXT_MASK: u8 = (CONTEXTS - 1) as u8;

/// Every root decision in decoding order (batch, bit, lane): its context in the low 5 bits, the
/// bit in bit 5. Computed once for the fit and the encoder (the contexts were a third of the
/// encoder's root time when each computed its own).
pub(crate) struct RootDecisions {
    roots: usize,
    coded: Vec<u8>,
}

impl RootDecisions {
    pub(crate) fn new(structure: &BitStructure, roots: &[&Descriptor]) -> Self {
        let mut coded = Vec::with_capacity(roots.len() * BITS);
        let parents: Vec<[u8; MAX_PARENTS]> = (0..BITS).map(|i| structure.parents_of(i)).collect();
        for batch in roots.chunks(LANES) {
            let bits: Vec<[u8; BITS + 1]> = batch.iter().map(|d| unpacked(d)).collect();
            for (i, p) in parents.iter().enumerate() {
                for b in &bits {
                    let mut ctx = 0u8;
                    for (k, &pk) in p.iter().enumerate() {
                        ctx |= b[pk as usize] << k;
                    }
                    coded.push(ctx | b[i + 1] << 5);
                }
            }
        }
        RootDecisions {
            roots: roots.len(),
            coded,
        }
    }
}

impl RootLanes {
    fn with_weights(structure: &BitStructure, weights: Vec<[i8; MAX_PARENTS + 1]>) -> Self {
        let mut lanes = RootLanes {
            parents: [[0; MAX_PARENTS]; BITS],
            counts: [0; BITS],
            weights,
            rows: vec![[M / 2; CONTEXTS]; BITS],
        };
        for i in 0..BITS {
            lanes.parents[i] = structure.parents_of(i);
            lanes.counts[i] = structure.count_of(i) as u8;
            let w = &lanes.weights[i];
            let k = lanes.counts[i] as usize;
            for ctx in 0..CONTEXTS {
                let mut z = w[0] as i32;
                for j in 0..k {
                    z += w[j + 1] as i32 * ((ctx >> j) & 1) as i32;
                }
                lanes.rows[i][ctx] = SIGMOID[(z + SIGMOID_OFFSET) as usize] as u32;
            }
        }
        lanes
    }

    /// Fits each bit's logistic model to the roots (encoder side): Newton's method on the
    /// log-likelihood of the counts per context, weights then rounded to 1/8.
    pub(crate) fn fit(structure: &BitStructure, decisions: &RootDecisions) -> Self {
        let mut counts = vec![[[0u32; 2]; CONTEXTS]; BITS];
        for batch in decisions.coded.chunks(LANES * BITS) {
            for (c, bit_decisions) in counts.iter_mut().zip(batch.chunks(batch.len() / BITS)) {
                for &d in bit_decisions {
                    c[(d & CONTEXT_MASK) as usize][(d >> 5) as usize] += 1;
                }
            }
        }
        let weights = (0..BITS)
            .map(|i| fit_bit(&counts[i], structure.count_of(i)))
            .collect();
        Self::with_weights(structure, weights)
    }

    /// P(0) of bit `i` in context `ctx`, in 1/2^16 (the observation model's structural level).
    pub(crate) fn p0_16(&self, i: usize, ctx: usize) -> u32 {
        self.rows[i][ctx & (CONTEXTS - 1)] << (16 - PROB_BITS)
    }

    /// Information content of `d` under the model (bits; encoder-side estimates).
    pub(crate) fn cost_bits(&self, d: &Descriptor) -> f64 {
        (0..BITS)
            .map(|i| {
                let p0 = self.rows[i][context(&self.parents[i], d)] as f64 / M as f64;
                -(if bit(d, i) { 1.0 - p0 } else { p0 }).log2()
            })
            .sum()
    }

    /// The weights, 8 plain bits each, `1 + parents` per bit.
    pub(crate) fn write(&self, w: &mut Writer) {
        for i in 0..BITS {
            for &v in &self.weights[i][..=self.counts[i] as usize] {
                w.bypass(v as u8 as u64, 8);
            }
        }
    }

    pub(crate) fn read(structure: &BitStructure, r: &mut Reader<'_>) -> Result<Self, DecodeError> {
        let mut weights = vec![[0i8; MAX_PARENTS + 1]; BITS];
        for (i, w) in weights.iter_mut().enumerate() {
            for v in &mut w[..=structure.count_of(i)] {
                *v = r.bypass(8) as u8 as i8;
            }
        }
        if r.overran() {
            return Err(r.error(DecodeErrorKind::Truncated { needed: 1 }));
        }
        Ok(Self::with_weights(structure, weights))
    }

    /// The roots' stream, as little-endian 16-bit words. Root `r` is on lane `r % 16` of batch
    /// `r / 16`, each batch bit-major. The decoder reads the 16 initial states (two words
    /// each, low first), then per step (batch, bit, eight lanes) one word for each lane of the
    /// step whose state fell below 2^16, in lane order; the encoder walks that backwards and
    /// reverses its output.
    pub(crate) fn encode(&self, decisions: &RootDecisions) -> Vec<u8> {
        let recip = reciprocals();
        let n = decisions.roots;
        let mut x = [STATE_LOW; LANES];
        // At most one word per decision, and the final states.
        let mut words = vec![0u16; decisions.coded.len() + 2 * LANES];
        let mut out = 0usize;
        let mut at = decisions.coded.len();
        for batch in (0..n.div_ceil(LANES)).rev() {
            let lanes = (n - batch * LANES).min(LANES);
            for i in (0..BITS).rev() {
                let row = &self.rows[i];
                for s in x[..lanes].iter_mut().rev() {
                    at -= 1;
                    let d = decisions.coded[at];
                    let p0 = row[(d & CONTEXT_MASK) as usize];
                    let b = d >> 5 == 1;
                    let (freq, start) = if b { (M - p0, p0) } else { (p0, 0) };
                    // Keeps the state below 2^32 after encoding: x / freq < 2^20. The word is
                    // written either way and kept only when due (the test is unpredictable).
                    let renormalise = *s >= freq << 20;
                    words[out] = *s as u16;
                    out += renormalise as usize;
                    if renormalise {
                        *s >>= 16;
                    }
                    // x / freq exactly, without a division (see `reciprocals`).
                    let q = ((*s as u128 * recip[freq as usize] as u128) >> 44) as u32;
                    *s = (q << PROB_BITS) + (*s - q * freq) + start;
                }
            }
        }
        for s in x.iter().rev() {
            words[out] = (s >> 16) as u16;
            words[out + 1] = *s as u16;
            out += 2;
        }
        words.truncate(out);
        words.reverse();
        words.iter().flat_map(|w| w.to_le_bytes()).collect()
    }

    /// Inverse of [`RootLanes::encode`] for `n` roots: the stream must be consumed exactly and
    /// end in the encoder's initial states (else the section is corrupt).
    pub(crate) fn decode(
        &self,
        stream: &[u8],
        n: usize,
        offset: usize,
    ) -> Result<Vec<Descriptor>, DecodeError> {
        let error = |kind| DecodeError {
            section: "root_descriptors",
            offset,
            kind,
        };
        if !stream.len().is_multiple_of(2) {
            return Err(error(DecodeErrorKind::InvalidEntropyData));
        }
        let valid = stream.len() / 2;
        if valid < 2 * LANES {
            return Err(error(DecodeErrorKind::Truncated {
                needed: 4 * LANES - stream.len(),
            }));
        }
        // Words plus padding: the vector decoder loads eight words at a time.
        let mut words: Vec<u16> = Vec::with_capacity(valid + 8);
        words.extend(
            stream
                .chunks_exact(2)
                .map(|c| u16::from_le_bytes([c[0], c[1]])),
        );
        words.extend_from_slice(&[0; 8]);
        let mut out = vec![[0u8; 32]; n];
        let consumed = self.decode_words(&words, valid, &mut out);
        match consumed {
            Some(used) if used == valid => Ok(out),
            Some(used) if used < valid => {
                Err(error(DecodeErrorKind::TrailingBytes(2 * (valid - used))))
            }
            _ => Err(error(DecodeErrorKind::InvalidEntropyData)),
        }
    }

    /// Decodes into `out`; the words consumed if the lanes ended in their initial states and
    /// no read went past `valid`, else `None`.
    fn decode_words(&self, words: &[u16], valid: usize, out: &mut [Descriptor]) -> Option<usize> {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: AVX2 is available; `words` holds 8 words of padding after `valid`.
            return unsafe { avx2::decode(self, words, valid, out) };
        }
        decode_scalar(self, words, valid, out)
    }
}

/// Logistic fit of one bit with `k` parents to its counts per context: weights in 1/8.
#[allow(clippy::needless_range_loop)] // small dense matrices, indexed as in the maths
fn fit_bit(counts: &[[u32; 2]; CONTEXTS], k: usize) -> [i8; MAX_PARENTS + 1] {
    let cells = 1usize << k;
    let dim = k + 1;
    let mut w = [0f64; MAX_PARENTS + 1];
    // Start from the bit's overall frequency (the fit then converges in 2–4 steps).
    let zeros: u32 = counts.iter().take(cells).map(|c| c[0]).sum();
    let total: u32 = counts.iter().take(cells).map(|c| c[0] + c[1]).sum();
    let p = (zeros as f64 + 0.5) / (total as f64 + 1.0);
    w[0] = (p / (1.0 - p)).ln();
    for _ in 0..FIT_ITERATIONS {
        let mut grad = [0f64; MAX_PARENTS + 1];
        let mut hess = [[0f64; MAX_PARENTS + 1]; MAX_PARENTS + 1];
        for (ctx, c) in counts.iter().enumerate().take(cells) {
            let n = (c[0] + c[1]) as f64;
            if n == 0.0 {
                continue;
            }
            let z: f64 = w[0]
                + (0..k)
                    .filter(|&j| (ctx >> j) & 1 == 1)
                    .map(|j| w[j + 1])
                    .sum::<f64>();
            let p = 1.0 / (1.0 + (-z).exp());
            let curvature = n * p * (1.0 - p);
            let residual = c[0] as f64 - n * p;
            // Only the features set in this context contribute (x is 0/1).
            for a in (0..dim).filter(|&a| a == 0 || (ctx >> (a - 1)) & 1 == 1) {
                grad[a] += residual;
                for b in (0..=a).filter(|&b| b == 0 || (ctx >> (b - 1)) & 1 == 1) {
                    hess[a][b] += curvature;
                }
            }
        }
        for a in 0..dim {
            grad[a] -= RIDGE * w[a];
            hess[a][a] += RIDGE;
            for b in 0..a {
                hess[b][a] = hess[a][b];
            }
        }
        let Some(step) = solve(&hess, &grad, dim) else {
            break;
        };
        for a in 0..dim {
            w[a] += step[a];
        }
        // Far below the 1/8 the weights are sent in.
        if step[..dim].iter().all(|d| d.abs() < 1e-3) {
            break;
        }
    }
    std::array::from_fn(|a| {
        if a < dim {
            (w[a] * WEIGHT_SCALE).round().clamp(-128.0, 127.0) as i8
        } else {
            0
        }
    })
}

/// `h · x = g` for a symmetric positive definite `h` of size `dim` (Gaussian elimination with
/// partial pivoting); `None` if singular.
#[allow(clippy::needless_range_loop)]
fn solve(
    h: &[[f64; MAX_PARENTS + 1]; MAX_PARENTS + 1],
    g: &[f64; MAX_PARENTS + 1],
    dim: usize,
) -> Option<[f64; MAX_PARENTS + 1]> {
    let mut a = *h;
    let mut b = *g;
    for col in 0..dim {
        let pivot = (col..dim).max_by(|&x, &y| a[x][col].abs().total_cmp(&a[y][col].abs()))?;
        if a[pivot][col].abs() < 1e-12 {
            return None;
        }
        a.swap(col, pivot);
        b.swap(col, pivot);
        for r in 0..dim {
            if r != col {
                let f = a[r][col] / a[col][col];
                for c in col..dim {
                    a[r][c] -= f * a[col][c];
                }
                b[r] -= f * b[col];
            }
        }
    }
    let mut x = [0f64; MAX_PARENTS + 1];
    for r in 0..dim {
        x[r] = b[r] / a[r][r];
    }
    Some(x)
}

/// `⌈2^44 / f⌉` for f < 2^12: then ⌊x·r / 2^44⌋ = ⌊x / f⌋ for every x < 2^32, since the error
/// x·(r·f − 2^44) / (f·2^44) stays below 1/f (r·f − 2^44 < f < 2^12). A division per decision
/// would be most of the encoder's root time.
fn reciprocals() -> Vec<u64> {
    (0..M as u64)
        .map(|f| if f == 0 { 0 } else { (1u64 << 44).div_ceil(f) })
        .collect()
}

/// Columns of a batch to its roots: `cols[g][i + 1]` holds bit `i` of lanes `8g..8g + 8`.
fn columns_to_roots(cols: &[[u8; BITS + 1]; 2], roots: &mut [Descriptor]) {
    for (lane, d) in roots.iter_mut().enumerate() {
        let col = &cols[lane / 8];
        let shift = lane % 8;
        for (byte, o) in d.iter_mut().enumerate() {
            let mut v = 0u8;
            for b in 0..8 {
                v |= ((col[1 + 8 * byte + b] >> shift) & 1) << b;
            }
            *o = v;
        }
    }
}

/// The lanes one decision at a time (without AVX2, and the reference the vector decoder is
/// tested against).
fn decode_scalar(
    lanes_model: &RootLanes,
    words: &[u16],
    valid: usize,
    out: &mut [Descriptor],
) -> Option<usize> {
    let mut pos = 0usize;
    let mut x = [0u32; LANES];
    for s in &mut x {
        *s = words[pos] as u32 | (words[pos + 1] as u32) << 16;
        pos += 2;
    }
    let mut cols = [[0u8; BITS + 1]; 2];
    let n = out.len();
    for batch in 0..n.div_ceil(LANES) {
        let lanes = (n - batch * LANES).min(LANES);
        for i in 0..BITS {
            if pos > valid {
                return None;
            }
            let parents = &lanes_model.parents[i];
            let row = &lanes_model.rows[i];
            let mut bits = [0u8; 2];
            for (lane, s) in x.iter_mut().enumerate().take(lanes) {
                let (g, l) = (lane / 8, lane % 8);
                let mut ctx = 0;
                for (k, &p) in parents.iter().enumerate() {
                    ctx |= (((cols[g][p as usize] >> l) & 1) as usize) << k;
                }
                let p0 = row[ctx];
                let slot = *s & (M - 1);
                let b = slot >= p0;
                let (freq, start) = if b { (M - p0, p0) } else { (p0, 0) };
                *s = freq * (*s >> PROB_BITS) + slot - start;
                if *s < STATE_LOW {
                    *s = (*s << 16) | *words.get(pos)? as u32;
                    pos += 1;
                }
                bits[g] |= (b as u8) << l;
            }
            cols[0][i + 1] = bits[0];
            cols[1][i + 1] = bits[1];
        }
        columns_to_roots(&cols, &mut out[batch * LANES..batch * LANES + lanes]);
    }
    (x.iter().all(|&s| s == STATE_LOW) && pos <= valid).then_some(pos)
}

#[cfg(target_arch = "x86_64")]
mod avx2 {
    use super::*;
    use std::arch::x86_64::*;

    /// `REFILL[mask][l]`: for a lane `l` in `mask`, how many lanes of `mask` are below it (the
    /// index of its word among the step's).
    static REFILL: [[i32; 8]; 256] = {
        let mut t = [[0i32; 8]; 256];
        let mut mask = 0;
        while mask < 256 {
            let mut l = 0;
            while l < 8 {
                t[mask][l] = (mask & ((1 << l) - 1)).count_ones() as i32;
                l += 1;
            }
            mask += 1;
        }
        t
    };

    /// # Safety
    /// Needs AVX2, and `words.len() ≥ valid + 8`.
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn decode(
        model: &RootLanes,
        words: &[u16],
        valid: usize,
        out: &mut [Descriptor],
    ) -> Option<usize> {
        let mut init = [0u32; LANES];
        for (k, s) in init.iter_mut().enumerate() {
            *s = words[2 * k] as u32 | (words[2 * k + 1] as u32) << 16;
        }
        let mut pos = 2 * LANES;
        let rows: Vec<[i32; CONTEXTS]> = model
            .rows
            .iter()
            .map(|r| std::array::from_fn(|k| r[k] as i32))
            .collect();
        let mut cols = [[0u8; BITS + 1]; 2];
        let n = out.len();
        // SAFETY (the block): every pointer read is within an array of the right length
        // (`init`, a row of 32, `REFILL[mask]` of 8, `words[pos..pos + 8]` with pos ≤ valid,
        // checked before each step) and AVX2 is enabled.
        unsafe {
            let mut x = [
                _mm256_loadu_si256(init.as_ptr() as *const __m256i),
                _mm256_loadu_si256(init.as_ptr().add(8) as *const __m256i),
            ];
            let lane_bits = _mm256_setr_epi32(1, 2, 4, 8, 16, 32, 64, 128);
            let mask12 = _mm256_set1_epi32((M - 1) as i32);
            let m_all = _mm256_set1_epi32(M as i32);
            let zero = _mm256_setzero_si256();
            for batch in 0..n.div_ceil(LANES) {
                let lanes = (n - batch * LANES).min(LANES);
                let active = [
                    (1i32 << lanes.min(8)) - 1,
                    (1i32 << lanes.saturating_sub(8)) - 1,
                ];
                let active = active.map(|a| {
                    _mm256_cmpeq_epi32(_mm256_and_si256(_mm256_set1_epi32(a), lane_bits), lane_bits)
                });
                for i in 0..BITS {
                    let row = rows[i].as_ptr();
                    let t = [
                        _mm256_loadu_si256(row as *const __m256i),
                        _mm256_loadu_si256(row.add(8) as *const __m256i),
                        _mm256_loadu_si256(row.add(16) as *const __m256i),
                        _mm256_loadu_si256(row.add(24) as *const __m256i),
                    ];
                    let parents = &model.parents[i];
                    for g in 0..2 {
                        if pos > valid {
                            return None;
                        }
                        let col = &cols[g];
                        let mut ctx = zero;
                        for (k, &p) in parents.iter().enumerate() {
                            let v = _mm256_set1_epi32(col[p as usize] as i32);
                            let set = _mm256_cmpeq_epi32(_mm256_and_si256(v, lane_bits), lane_bits);
                            ctx = _mm256_or_si256(
                                ctx,
                                _mm256_and_si256(set, _mm256_set1_epi32(1 << k)),
                            );
                        }
                        // Entry ctx of the row: vpermd takes the low 3 bits, bits 3 and 4
                        // (moved to the sign) choose among the four registers.
                        let b3 = _mm256_castsi256_ps(_mm256_slli_epi32(ctx, 28));
                        let b4 = _mm256_castsi256_ps(_mm256_slli_epi32(ctx, 27));
                        let pick =
                            |a: __m256i| _mm256_castsi256_ps(_mm256_permutevar8x32_epi32(a, ctx));
                        let lo = _mm256_blendv_ps(pick(t[0]), pick(t[1]), b3);
                        let hi = _mm256_blendv_ps(pick(t[2]), pick(t[3]), b3);
                        let p0 = _mm256_castps_si256(_mm256_blendv_ps(lo, hi, b4));
                        let s = x[g];
                        let slot = _mm256_and_si256(s, mask12);
                        // slot ≥ p0 (both below 2^12: the signed compare is exact).
                        let is0 = _mm256_cmpgt_epi32(p0, slot);
                        let is1 = _mm256_andnot_si256(is0, active[g]);
                        let freq = _mm256_blendv_epi8(p0, _mm256_sub_epi32(m_all, p0), is1);
                        let start = _mm256_and_si256(is1, p0);
                        let decoded = _mm256_sub_epi32(
                            _mm256_add_epi32(
                                _mm256_mullo_epi32(freq, _mm256_srli_epi32(s, PROB_BITS as i32)),
                                slot,
                            ),
                            start,
                        );
                        let decoded = _mm256_blendv_epi8(s, decoded, active[g]);
                        let need = _mm256_cmpeq_epi32(_mm256_srli_epi32(decoded, 16), zero);
                        let need_mask = _mm256_movemask_ps(_mm256_castsi256_ps(need)) as usize;
                        let fresh = _mm256_cvtepu16_epi32(_mm_loadu_si128(
                            words.as_ptr().add(pos) as *const __m128i
                        ));
                        let perm = _mm256_loadu_si256(REFILL[need_mask].as_ptr() as *const __m256i);
                        let fresh = _mm256_permutevar8x32_epi32(fresh, perm);
                        let refilled = _mm256_or_si256(_mm256_slli_epi32(decoded, 16), fresh);
                        x[g] = _mm256_blendv_epi8(decoded, refilled, need);
                        pos += need_mask.count_ones() as usize;
                        cols[g][i + 1] = _mm256_movemask_ps(_mm256_castsi256_ps(is1)) as u8;
                    }
                }
                let roots = &mut out[batch * LANES..batch * LANES + lanes];
                // Columns to roots, 32 bits at a time: lane l's bit of each column byte shifted
                // to the byte's top bit, the tops collected.
                for (g, col) in cols.iter().enumerate() {
                    let in_group = lanes.saturating_sub(8 * g).min(8);
                    if in_group == 0 {
                        continue;
                    }
                    for chunk in 0..BITS / 32 {
                        let v =
                            _mm256_loadu_si256(col.as_ptr().add(1 + 32 * chunk) as *const __m256i);
                        for (l, d) in roots[8 * g..8 * g + in_group].iter_mut().enumerate() {
                            let top = _mm256_sll_epi16(v, _mm_cvtsi32_si128(7 - l as i32));
                            let bits = _mm256_movemask_epi8(top) as u32;
                            d[4 * chunk..4 * chunk + 4].copy_from_slice(&bits.to_le_bytes());
                        }
                    }
                }
            }
            let mut fin = [0u32; LANES];
            _mm256_storeu_si256(fin.as_mut_ptr() as *mut __m256i, x[0]);
            _mm256_storeu_si256(fin.as_mut_ptr().add(8) as *mut __m256i, x[1]);
            (fin.iter().all(|&s| s == STATE_LOW) && pos <= valid).then_some(pos)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Descriptors whose odd bits copy the even bit below nine times in ten.
    fn correlated(n: usize, seed: u64) -> Vec<Descriptor> {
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

    fn model_for(roots: &[Descriptor]) -> (BitStructure, RootLanes) {
        let refs: Vec<&Descriptor> = roots.iter().collect();
        let s = BitStructure::learn(&refs);
        let lanes = RootLanes::fit(&s, &RootDecisions::new(&s, &refs));
        (s, lanes)
    }

    fn encode(s: &BitStructure, lanes: &RootLanes, roots: &[Descriptor]) -> Vec<u8> {
        let refs: Vec<&Descriptor> = roots.iter().collect();
        lanes.encode(&RootDecisions::new(s, &refs))
    }

    #[test]
    fn sigmoid_table_is_monotone_and_symmetric() {
        assert_eq!(SIGMOID[SIGMOID_OFFSET as usize], (M / 2) as u16);
        for k in 1..SIGMOID.len() {
            assert!(SIGMOID[k] >= SIGMOID[k - 1]);
        }
        for z in 0..=SIGMOID_OFFSET as usize {
            let (a, b) = (
                SIGMOID[SIGMOID_OFFSET as usize + z] as i32,
                SIGMOID[SIGMOID_OFFSET as usize - z] as i32,
            );
            assert!((a + b - M as i32).abs() <= 1, "z {z}: {a} + {b}");
        }
        // logit 1 → 0.731059 × 4096 = 2994.4.
        assert_eq!(SIGMOID[SIGMOID_OFFSET as usize + 8], 2994);
    }

    #[test]
    fn reciprocals_divide_exactly() {
        let r = reciprocals();
        for f in [1u32, 2, 3, 7, 100, 2047, 2049, 4093, 4095] {
            for x in [
                0u32,
                1,
                f - 1,
                f,
                65535,
                65536,
                1 << 31,
                u32::MAX - 1,
                u32::MAX,
            ] {
                let q = ((x as u128 * r[f as usize] as u128) >> 44) as u32;
                assert_eq!(q, x / f, "{x} / {f}");
            }
        }
    }

    #[test]
    fn round_trips_every_batch_shape_and_learns_the_correlation() {
        for n in [0usize, 1, 7, 8, 9, 15, 16, 17, 40, 333] {
            let roots = correlated(n.max(70), n as u64 + 1)[..n].to_vec();
            let (s, lanes) = model_for(&correlated(2000, 99));
            let stream = encode(&s, &lanes, &roots);
            assert_eq!(lanes.decode(&stream, n, 0).unwrap(), roots, "{n} roots");
            // Scalar and vector decoders agree (the second is what `decode` ran, with AVX2).
            let mut words: Vec<u16> = stream
                .chunks_exact(2)
                .map(|c| u16::from_le_bytes([c[0], c[1]]))
                .collect();
            let valid = words.len();
            words.extend_from_slice(&[0; 8]);
            let mut out = vec![[0u8; 32]; n];
            assert_eq!(decode_scalar(&lanes, &words, valid, &mut out), Some(valid));
            assert_eq!(out, roots);
        }
        // 128 free bits + 128 × H(0.1) ≈ 188 bits per root (plus the lanes' final states).
        let roots = correlated(3000, 5);
        let (s, lanes) = model_for(&roots);
        let per_root = 8.0 * encode(&s, &lanes, &roots).len() as f64 / roots.len() as f64;
        assert!(per_root < 192.0, "{per_root} bits per root");
    }

    #[test]
    fn weights_round_trip_through_a_section() {
        let roots = correlated(1000, 3);
        let (s, lanes) = model_for(&roots);
        let mut w = Writer::new("t", false);
        s.write(&mut w);
        lanes.write(&mut w);
        let bytes = w.finish().unwrap();
        let mut r = Reader::new(&bytes, "t", 0).unwrap();
        let s2 = BitStructure::read(&mut r).unwrap();
        let read = RootLanes::read(&s2, &mut r).unwrap();
        r.finish().unwrap();
        assert_eq!(read.weights, lanes.weights);
        assert_eq!(read.rows, lanes.rows);
    }

    #[test]
    fn damaged_streams_are_errors_not_panics() {
        let roots = correlated(100, 7);
        let (s, lanes) = model_for(&roots);
        let stream = encode(&s, &lanes, &roots);
        for cut in [
            0,
            1,
            2,
            63,
            64,
            65,
            stream.len() / 2,
            stream.len() - 2,
            stream.len() - 1,
        ] {
            assert!(
                lanes.decode(&stream[..cut], 100, 0).is_err(),
                "cut at {cut}"
            );
        }
        let mut longer = stream.clone();
        longer.extend_from_slice(&[0, 0]);
        assert!(matches!(
            lanes.decode(&longer, 100, 0).unwrap_err().kind,
            DecodeErrorKind::TrailingBytes(2) | DecodeErrorKind::InvalidEntropyData
        ));
        let mut flips = 0;
        for k in (0..stream.len()).step_by(97) {
            let mut bad = stream.clone();
            bad[k] ^= 0x5A;
            match lanes.decode(&bad, 100, 0) {
                Err(_) => flips += 1,
                Ok(decoded) => assert_ne!(decoded, roots),
            }
        }
        assert!(flips > 0);
        // More roots than the stream holds, and garbage.
        assert!(lanes.decode(&stream, 5000, 0).is_err());
        assert!(lanes.decode(&vec![0xFF; 4096], 200, 0).is_err());
    }
}
