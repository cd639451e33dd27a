//! `rans_lanes_roots FILE.es2m [iterations]`: a standalone model of a root decoder built for
//! speed first, to measure before changing the format. Roots (the map points' descriptors)
//! coded bit by bit in the contexts of their most correlated lower bits, as
//! `descriptor_bits.rs` does, but
//!
//! - with static per-submap probabilities (12-bit, quantised to [`LEVELS`] logistic levels, the
//!   table's cost estimated from the entropy of its levels), so that no decision waits for an
//!   update;
//! - in [`LANES`] interleaved binary rANS states sharing one stream of 16-bit words: root `r` of
//!   a batch of 16 on lane `r`, the batch decoded bit-major, so that sixteen decisions with
//!   independent dependency chains are in flight;
//! - decoded eight lanes per AVX2 register (two registers interleaved): a bit's context for
//!   eight roots from its parents' columns (a byte per bit, lane `l` in bit `l`), its
//!   probability by permutes of the bit's 32-entry row, the refill by a shuffle per mask of
//!   lanes that need a word.
//!
//! A scalar decoder of the same lanes checks the AVX2 one (and would be the fallback). Prints
//! bytes (stream, estimated table) and decode time per root, best of the iterations, each
//! decoder checked against the roots. It has its own coder (the crate's is private, and a
//! model must be free to differ).
//!
//! Measured on KITTI 07 window 1 (3301 roots; 2026-12-22, best of 30): AVX2 lanes 0.81–0.84 ms,
//! 245–254 ns per root, ≈ 1 ns per decision, 4.9–5.0× the scalar lanes (4.0–4.1 ms) and
//! ≈ 6.5× the format's adaptive root decoder (≈ 5.4 ms, 26 % of a 20.9 ms whole decode under
//! perf); ICL-NUIM (2145 roots) the same per root. Bytes: 64.2 kB stream + ≈ 1.3 kB
//! structure + ≈ 4.9 kB table = 70.4 kB against 68.6 kB for the format's section: the
//! table is where a static model pays (4.85 kB here, its levels' entropy).

use std::time::Instant;

const BITS: usize = 256;
const MAX_PARENTS: usize = 5;
const CONTEXTS: usize = 1 << MAX_PARENTS;
const MIN_CORRELATION: f64 = 0.12;
const PROB_BITS: u32 = 12;
const M: u32 = 1 << PROB_BITS;
/// rANS state interval [2^16, 2^32), renormalised by 16-bit words.
const STATE_LOW: u32 = 1 << 16;
const LANES: usize = 16;
const LEVELS: usize = 64;
const STRETCH_RANGE: f64 = 7.0;

type Descriptor = [u8; 32];

fn bit(d: &Descriptor, i: usize) -> u8 {
    (d[i / 8] >> (i % 8)) & 1
}

/// Up to five most correlated lower bits of each bit (the rule of `BitStructure::learn`).
fn learn(roots: &[Descriptor]) -> Vec<Vec<usize>> {
    let n = roots.len().min(2048);
    let sample: Vec<&Descriptor> = (0..n).map(|k| &roots[k * roots.len() / n]).collect();
    let nf = n as f64;
    let ones: Vec<f64> = (0..BITS)
        .map(|i| sample.iter().map(|d| bit(d, i) as f64).sum())
        .collect();
    let spread: Vec<f64> = ones.iter().map(|&c| (c * (nf - c)).sqrt()).collect();
    let min_corr = MIN_CORRELATION.max(4.5 / nf.sqrt());
    (0..BITS)
        .map(|i| {
            let mut c: Vec<(f64, usize)> = Vec::new();
            if spread[i] > 0.0 {
                for j in 0..i {
                    if spread[j] == 0.0 {
                        continue;
                    }
                    let both: f64 = sample.iter().map(|d| (bit(d, i) & bit(d, j)) as f64).sum();
                    let corr = (nf * both - ones[i] * ones[j]) / (spread[i] * spread[j]);
                    if corr.abs() >= min_corr {
                        c.push((corr.abs(), j));
                    }
                }
            }
            c.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
            c.iter().take(MAX_PARENTS).map(|x| x.1).collect()
        })
        .collect()
}

/// Parents as column indices (bit + 1; column 0 is always zero, so unused parents add 0) and
/// the probability of 0 per (bit, context) in 1/2^12.
struct Model {
    parents: Vec<[u8; MAX_PARENTS]>,
    p0: Vec<[u32; CONTEXTS]>,
}

fn context(m: &Model, i: usize, d: &Descriptor) -> usize {
    let mut ctx = 0;
    for (k, &p) in m.parents[i].iter().enumerate() {
        if p > 0 {
            ctx |= (bit(d, p as usize - 1) as usize) << k;
        }
    }
    ctx
}

/// The static model and the estimated bits of sending its table (the entropy of the levels,
/// with "unused" as one more symbol, over every context of every bit).
fn static_model(roots: &[Descriptor], parents: &[Vec<usize>]) -> (Model, f64) {
    let mut m = Model {
        parents: parents
            .iter()
            .map(|p| std::array::from_fn(|k| p.get(k).map_or(0, |&q| q as u8 + 1)))
            .collect(),
        p0: vec![[M / 2; CONTEXTS]; BITS],
    };
    let mut counts = vec![[[0u32; 2]; CONTEXTS]; BITS];
    for d in roots {
        for i in 0..BITS {
            counts[i][context(&m, i, d)][bit(d, i) as usize] += 1;
        }
    }
    let mut histogram = [0u32; LEVELS + 1];
    let mut symbols = 0u32;
    for i in 0..BITS {
        for (ctx, &c) in counts[i].iter().enumerate().take(1 << parents[i].len()) {
            symbols += 1;
            if c[0] + c[1] == 0 {
                histogram[LEVELS] += 1;
                continue;
            }
            let p0 = (c[0] as f64 + 0.4) / ((c[0] + c[1]) as f64 + 0.8);
            let s = (p0 / (1.0 - p0)).ln().clamp(-STRETCH_RANGE, STRETCH_RANGE);
            let level = ((s + STRETCH_RANGE) / (2.0 * STRETCH_RANGE) * (LEVELS - 1) as f64).round();
            histogram[level as usize] += 1;
            let s = level / (LEVELS - 1) as f64 * 2.0 * STRETCH_RANGE - STRETCH_RANGE;
            let p = 1.0 / (1.0 + (-s).exp());
            m.p0[i][ctx] = ((p * M as f64).round() as u32).clamp(1, M - 1);
        }
    }
    let bits: f64 = histogram
        .iter()
        .filter(|&&h| h > 0)
        .map(|&h| -(h as f64) * (h as f64 / symbols as f64).log2())
        .sum();
    (m, bits + (LEVELS as f64 + 1.0) * 8.0)
}

/// The static model with each bit's row from a logistic fit, logit p0 = w0 + Σ w_k · parent_k,
/// the weights quantised to 1/8 in [−16, 16): 8 bits per weight instead of a level per
/// context. Returns the model and the bits of its weights.
#[allow(clippy::needless_range_loop)]
fn logistic_model(roots: &[Descriptor], parents: &[Vec<usize>]) -> (Model, f64) {
    let (mut m, _) = static_model(roots, parents);
    let mut counts = vec![[[0f64; 2]; CONTEXTS]; BITS];
    for d in roots {
        for (i, c) in counts.iter_mut().enumerate() {
            c[context(&m, i, d)][bit(d, i) as usize] += 1.0;
        }
    }
    let mut bits = 0.0;
    for i in 0..BITS {
        let k = parents[i].len();
        let cells = 1 << k;
        let mut w = vec![0f64; k + 1];
        // Newton's method on the log-likelihood of the cells' counts (a small ridge keeps
        // separable cells finite).
        for _ in 0..25 {
            let mut grad = vec![0f64; k + 1];
            let mut hess = vec![vec![0f64; k + 1]; k + 1];
            for (ctx, c) in counts[i].iter().enumerate().take(cells) {
                let x: Vec<f64> = (0..=k)
                    .map(|j| {
                        if j == 0 {
                            1.0
                        } else {
                            ((ctx >> (j - 1)) & 1) as f64
                        }
                    })
                    .collect();
                let z: f64 = w.iter().zip(&x).map(|(a, b)| a * b).sum();
                let p = 1.0 / (1.0 + (-z).exp());
                let n = c[0] + c[1];
                for a in 0..=k {
                    grad[a] += (c[0] - n * p) * x[a];
                    for b in 0..=k {
                        hess[a][b] += n * p * (1.0 - p) * x[a] * x[b];
                    }
                }
            }
            for a in 0..=k {
                grad[a] -= 1e-2 * w[a];
                hess[a][a] += 1e-2;
            }
            // Solve hess · step = grad (Gaussian elimination, k + 1 ≤ 6).
            let mut aug: Vec<Vec<f64>> = (0..=k)
                .map(|a| {
                    let mut r = hess[a].clone();
                    r.push(grad[a]);
                    r
                })
                .collect();
            for col in 0..=k {
                let piv = (col..=k)
                    .max_by(|&a, &b| aug[a][col].abs().total_cmp(&aug[b][col].abs()))
                    .unwrap();
                aug.swap(col, piv);
                for r in 0..=k {
                    if r != col {
                        let f = aug[r][col] / aug[col][col];
                        for c2 in col..=k + 1 {
                            aug[r][c2] -= f * aug[col][c2];
                        }
                    }
                }
            }
            for a in 0..=k {
                w[a] += aug[a][k + 1] / aug[a][a];
            }
        }
        let q: Vec<f64> = w
            .iter()
            .map(|v| (v * 8.0).round().clamp(-128.0, 127.0) / 8.0)
            .collect();
        bits += 8.0 * q.len() as f64;
        for ctx in 0..cells {
            let z: f64 = q[0]
                + (0..k)
                    .map(|j| q[j + 1] * ((ctx >> j) & 1) as f64)
                    .sum::<f64>();
            let p = 1.0 / (1.0 + (-z).exp());
            m.p0[i][ctx] = ((p * M as f64).round() as u32).clamp(1, M - 1);
        }
    }
    (m, bits)
}

/// Counts per (bit, context) halved when they reach this total.
const COUNT_LIMIT: u32 = 256;

/// Batch-adaptive probabilities: the counts of every root of the earlier batches, so that no
/// table is sent and no decision waits for an update (the rows change between batches).
struct Adaptive {
    counts: Vec<[[u32; 2]; CONTEXTS]>,
    /// ⌈2^32 / t⌉: probabilities from counts without a division per update.
    recip: Vec<u64>,
}

impl Adaptive {
    fn new() -> Self {
        Adaptive {
            counts: vec![[[0; 2]; CONTEXTS]; BITS],
            recip: (0..=2 * COUNT_LIMIT as u64 + 2)
                .map(|t| if t == 0 { 0 } else { (1u64 << 32).div_ceil(t) })
                .collect(),
        }
    }

    /// Counts decision `b` of bit `i` in context `ctx`; returns the context's new p0.
    #[inline(always)]
    fn update(&mut self, i: usize, ctx: usize, b: bool) -> u32 {
        let c = &mut self.counts[i][ctx];
        c[b as usize] += 1;
        if c[0] + c[1] >= COUNT_LIMIT {
            c[0] = c[0].div_ceil(2);
            c[1] = c[1].div_ceil(2);
        }
        let t = 2 * (c[0] + c[1]) as usize + 2;
        let p = (((2 * c[0] as u64 + 1) * M as u64 * self.recip[t]) >> 32) as u32;
        p.clamp(1, M - 1)
    }
}

/// Per decision in decoding order, its p0: from the static model, or batch-adaptive.
#[allow(clippy::needless_range_loop)]
fn probabilities(m: &Model, roots: &[Descriptor], adaptive: bool) -> Vec<u32> {
    let mut rows = vec![[M / 2; CONTEXTS]; BITS];
    let mut counts = Adaptive::new();
    let mut out = Vec::with_capacity(roots.len() * BITS);
    for batch in roots.chunks(LANES) {
        for i in 0..BITS {
            for d in batch {
                let ctx = context(m, i, d);
                out.push(if adaptive { rows[i][ctx] } else { m.p0[i][ctx] });
            }
        }
        if adaptive {
            for i in 0..BITS {
                for d in batch {
                    let ctx = context(m, i, d);
                    rows[i][ctx] = counts.update(i, ctx, bit(d, i) == 1);
                }
            }
        }
    }
    out
}

/// rANS encoding of every root, lane `r % 16` of batch `r / 16`, bit-major within a batch.
/// The decoder reads, in order: the 16 initial states (two words each, low first), then per
/// step (batch, bit, register of eight lanes) one word for each lane of the step whose state
/// fell below 2^16, in lane order. The encoder walks that in reverse and reverses its output.
fn encode(m: &Model, roots: &[Descriptor], adaptive: bool) -> Vec<u16> {
    let probs = probabilities(m, roots, adaptive);
    let mut x = [STATE_LOW; LANES];
    let mut out: Vec<u16> = Vec::new();
    let batches = roots.len().div_ceil(LANES);
    for batch in (0..batches).rev() {
        let lanes = (roots.len() - batch * LANES).min(LANES);
        for i in (0..BITS).rev() {
            for lane in (0..lanes).rev() {
                let d = &roots[batch * LANES + lane];
                let p0 = probs[batch * LANES * BITS + i * lanes + lane];
                let b = bit(d, i) == 1;
                let (freq, start) = if b { (M - p0, p0) } else { (p0, 0) };
                let s = &mut x[lane];
                // Keeps the state below 2^32 after encoding: x / freq < 2^20.
                if *s >= (freq << 20) {
                    out.push(*s as u16);
                    *s >>= 16;
                }
                *s = ((*s / freq) << PROB_BITS) + *s % freq + start;
            }
        }
    }
    for lane in (0..LANES).rev() {
        out.push((x[lane] >> 16) as u16);
        out.push(x[lane] as u16);
    }
    out.reverse();
    out
}

/// The same lanes decoded one decision at a time (what the AVX2 decoder must reproduce).
#[allow(clippy::needless_range_loop)]
fn decode_scalar(
    m: &Model,
    adaptive: bool,
    words: &[u16],
    n: usize,
    out: &mut [Descriptor],
) -> bool {
    let mut rows = if adaptive {
        vec![[M / 2; CONTEXTS]; BITS]
    } else {
        m.p0.clone()
    };
    let mut counts = Adaptive::new();
    let mut pos = 0usize;
    let mut next = || {
        let w = words.get(pos).copied().unwrap_or(0);
        pos += 1;
        w as u32
    };
    let mut x = [0u32; LANES];
    for s in &mut x {
        *s = next() | (next() << 16);
    }
    for batch in 0..n.div_ceil(LANES) {
        let lanes = (n - batch * LANES).min(LANES);
        let roots = &mut out[batch * LANES..batch * LANES + lanes];
        for d in roots.iter_mut() {
            *d = [0; 32];
        }
        for i in 0..BITS {
            for (lane, d) in roots.iter_mut().enumerate() {
                let p0 = rows[i][context(m, i, d)];
                let s = &mut x[lane];
                let slot = *s & (M - 1);
                let b = slot >= p0;
                let (freq, start) = if b { (M - p0, p0) } else { (p0, 0) };
                *s = freq * (*s >> PROB_BITS) + slot - start;
                if *s < STATE_LOW {
                    *s = (*s << 16) | next();
                }
                d[i / 8] |= (b as u8) << (i % 8);
            }
        }
        if adaptive {
            for i in 0..BITS {
                for d in roots.iter() {
                    let ctx = context(m, i, d);
                    rows[i][ctx] = counts.update(i, ctx, bit(d, i) == 1);
                }
            }
        }
    }
    x.iter().all(|&s| s == STATE_LOW) && pos <= words.len()
}

#[cfg(target_arch = "x86_64")]
mod avx2 {
    use super::*;
    use std::arch::x86_64::*;

    /// `REFILL[mask][l]`: for a lane `l` in `mask`, how many lanes of `mask` are below it (the
    /// index of its word among the step's); 0 elsewhere.
    pub(super) fn refill_table() -> Vec<[i32; 8]> {
        (0..256u32)
            .map(|mask| std::array::from_fn(|l| (mask & ((1 << l) - 1)).count_ones() as i32))
            .collect()
    }

    /// The probability rows as four registers of eight (entries 0–7, 8–15, 16–23, 24–31);
    /// all ½ for the batch-adaptive model.
    pub(super) fn rows(m: &Model, adaptive: bool) -> Vec<[i32; CONTEXTS]> {
        m.p0.iter()
            .map(|r| std::array::from_fn(|k| if adaptive { M as i32 / 2 } else { r[k] as i32 }))
            .collect()
    }

    /// # Safety
    /// Needs AVX2. `words` must hold at least 8 words past the last one read (padding).
    #[target_feature(enable = "avx2")]
    #[allow(clippy::too_many_arguments)]
    pub(super) unsafe fn decode(
        m: &Model,
        adaptive: bool,
        rows: &mut [[i32; CONTEXTS]],
        refill: &[[i32; 8]],
        words: &[u16],
        valid_words: usize,
        n: usize,
        out: &mut [Descriptor],
    ) -> bool {
        let mut pos = 0usize;
        let read_state = |pos: &mut usize| -> u32 {
            let w = words[*pos] as u32 | (words[*pos + 1] as u32) << 16;
            *pos += 2;
            w
        };
        let mut init = [0u32; LANES];
        for s in &mut init {
            *s = read_state(&mut pos);
        }
        // SAFETY (whole body): loads from arrays of the right length; AVX2 is enabled.
        unsafe {
            let mut x0 = _mm256_loadu_si256(init.as_ptr() as *const __m256i);
            let mut x1 = _mm256_loadu_si256(init.as_ptr().add(8) as *const __m256i);
            let lane_bits = _mm256_setr_epi32(1, 2, 4, 8, 16, 32, 64, 128);
            let mask12 = _mm256_set1_epi32((M - 1) as i32);
            let m_all = _mm256_set1_epi32(M as i32);
            let zero = _mm256_setzero_si256();
            // Columns: cols[g][i + 1] = bit i of the lanes of register g (column 0 stays 0).
            let mut cols = [[0u8; BITS + 1]; 2];
            let mut counts = Adaptive::new();
            // Each step's contexts, for the counts (batch-adaptive model).
            let mut contexts = vec![[[0i32; 8]; 2]; BITS];
            for batch in 0..n.div_ceil(LANES) {
                let lanes = (n - batch * LANES).min(LANES);
                let active = [
                    (1u32 << lanes.min(8)) - 1,
                    (1u32 << lanes.saturating_sub(8)) - 1,
                ];
                let active_v = [
                    _mm256_cmpeq_epi32(
                        _mm256_and_si256(_mm256_set1_epi32(active[0] as i32), lane_bits),
                        lane_bits,
                    ),
                    _mm256_cmpeq_epi32(
                        _mm256_and_si256(_mm256_set1_epi32(active[1] as i32), lane_bits),
                        lane_bits,
                    ),
                ];
                for i in 0..BITS {
                    let row = rows.get_unchecked(i).as_ptr();
                    let t0 = _mm256_loadu_si256(row as *const __m256i);
                    let t1 = _mm256_loadu_si256(row.add(8) as *const __m256i);
                    let t2 = _mm256_loadu_si256(row.add(16) as *const __m256i);
                    let t3 = _mm256_loadu_si256(row.add(24) as *const __m256i);
                    let parents = m.parents.get_unchecked(i);
                    for g in 0..2 {
                        let col = cols.get_unchecked(g);
                        let mut ctx = zero;
                        for (k, &p) in parents.iter().enumerate() {
                            let v = _mm256_set1_epi32(*col.get_unchecked(p as usize) as i32);
                            let set = _mm256_cmpeq_epi32(_mm256_and_si256(v, lane_bits), lane_bits);
                            ctx = _mm256_or_si256(
                                ctx,
                                _mm256_and_si256(set, _mm256_set1_epi32(1 << k)),
                            );
                        }
                        let b3 = _mm256_castsi256_ps(_mm256_slli_epi32(ctx, 28));
                        let b4 = _mm256_castsi256_ps(_mm256_slli_epi32(ctx, 27));
                        let lo = _mm256_blendv_ps(
                            _mm256_castsi256_ps(_mm256_permutevar8x32_epi32(t0, ctx)),
                            _mm256_castsi256_ps(_mm256_permutevar8x32_epi32(t1, ctx)),
                            b3,
                        );
                        let hi = _mm256_blendv_ps(
                            _mm256_castsi256_ps(_mm256_permutevar8x32_epi32(t2, ctx)),
                            _mm256_castsi256_ps(_mm256_permutevar8x32_epi32(t3, ctx)),
                            b3,
                        );
                        let p0 = _mm256_castps_si256(_mm256_blendv_ps(lo, hi, b4));
                        if adaptive {
                            _mm256_storeu_si256(
                                contexts
                                    .get_unchecked_mut(i)
                                    .get_unchecked_mut(g)
                                    .as_mut_ptr() as *mut __m256i,
                                ctx,
                            );
                        }
                        let x = if g == 0 { x0 } else { x1 };
                        let slot = _mm256_and_si256(x, mask12);
                        // slot ≥ p0 (both below 2^12, so the signed compare is exact).
                        let one = _mm256_cmpgt_epi32(p0, slot);
                        let is1 = _mm256_andnot_si256(one, *active_v.get_unchecked(g));
                        let freq = _mm256_blendv_epi8(p0, _mm256_sub_epi32(m_all, p0), is1);
                        let start = _mm256_and_si256(is1, p0);
                        let decoded = _mm256_sub_epi32(
                            _mm256_add_epi32(
                                _mm256_mullo_epi32(freq, _mm256_srli_epi32(x, PROB_BITS as i32)),
                                slot,
                            ),
                            start,
                        );
                        let decoded = _mm256_blendv_epi8(x, decoded, *active_v.get_unchecked(g));
                        let need = _mm256_cmpeq_epi32(_mm256_srli_epi32(decoded, 16), zero);
                        let need_mask = _mm256_movemask_ps(_mm256_castsi256_ps(need)) as usize;
                        let fresh = _mm256_cvtepu16_epi32(_mm_loadu_si128(
                            words.as_ptr().add(pos) as *const __m128i
                        ));
                        let perm = _mm256_loadu_si256(
                            refill.get_unchecked(need_mask).as_ptr() as *const __m256i
                        );
                        let fresh = _mm256_permutevar8x32_epi32(fresh, perm);
                        let refilled = _mm256_or_si256(_mm256_slli_epi32(decoded, 16), fresh);
                        let x_next = _mm256_blendv_epi8(decoded, refilled, need);
                        pos += need_mask.count_ones() as usize;
                        *cols.get_unchecked_mut(g).get_unchecked_mut(i + 1) =
                            _mm256_movemask_ps(_mm256_castsi256_ps(is1)) as u8;
                        if g == 0 {
                            x0 = x_next;
                        } else {
                            x1 = x_next;
                        }
                    }
                }
                if adaptive {
                    for i in 0..BITS {
                        for lane in 0..lanes {
                            let (g, l) = (lane / 8, lane % 8);
                            let ctx = contexts[i][g][l] as usize;
                            let b = (cols[g][i + 1] >> l) & 1 == 1;
                            rows[i][ctx] = counts.update(i, ctx, b) as i32;
                        }
                    }
                }
                // Columns to descriptors: for 32 bits at a time, shifting lane l's bit of
                // every column byte to its top bit and collecting the tops.
                for (g, col) in cols.iter().enumerate() {
                    let first = batch * LANES + 8 * g;
                    for chunk in 0..BITS / 32 {
                        let v =
                            _mm256_loadu_si256(col.as_ptr().add(1 + 32 * chunk) as *const __m256i);
                        for lane in 0..(lanes.saturating_sub(8 * g)).min(8) {
                            let top = _mm256_sll_epi16(v, _mm_cvtsi32_si128(7 - lane as i32));
                            let bits = _mm256_movemask_epi8(top) as u32;
                            out[first + lane][4 * chunk..4 * chunk + 4]
                                .copy_from_slice(&bits.to_le_bytes());
                        }
                    }
                }
            }
            let mut fin = [0u32; LANES];
            _mm256_storeu_si256(fin.as_mut_ptr() as *mut __m256i, x0);
            _mm256_storeu_si256(fin.as_mut_ptr().add(8) as *mut __m256i, x1);
            fin.iter().all(|&s| s == STATE_LOW) && pos <= valid_words
        }
    }
}

fn best_of(iterations: usize, mut f: impl FnMut()) -> f64 {
    let mut best = f64::INFINITY;
    for _ in 0..iterations {
        let t = Instant::now();
        f();
        best = best.min(t.elapsed().as_secs_f64());
    }
    best
}

fn main() {
    let path = std::env::args()
        .nth(1)
        .expect("usage: rans_lanes_roots FILE.es2m [iterations]");
    let iterations: usize = std::env::args()
        .nth(2)
        .and_then(|v| v.parse().ok())
        .unwrap_or(30);
    let submap = map_codec::decode(&std::fs::read(&path).unwrap()).unwrap();
    let roots: Vec<Descriptor> = submap.points.iter().map(|p| p.descriptor).collect();
    let n = roots.len();
    let parents = learn(&roots);
    let (m, table_bits) = static_model(&roots, &parents);
    let structure_bytes = (BITS * 3 + parents.iter().map(|p| p.len() * 8).sum::<usize>()) / 8;
    let (logistic, logistic_bits) = logistic_model(&roots, &parents);
    for (name, m, adaptive, table_bits) in [
        ("static", &m, false, table_bits),
        ("static logistic rows", &logistic, false, logistic_bits),
        ("batch-adaptive", &m, true, 0.0),
    ] {
        let words = encode(m, &roots, adaptive);
        let table = table_bits / 8.0;
        println!(
            "{path}: {n} roots, {name}: stream {} B + structure ≈ {structure_bytes} B + table ≈ {table:.0} B = {:.1} kB",
            2 * words.len(),
            (2 * words.len() + structure_bytes) as f64 / 1e3 + table / 1e3
        );
        let mut out = vec![[0u8; 32]; n];
        let t_scalar = best_of(iterations, || {
            assert!(decode_scalar(m, adaptive, &words, n, &mut out));
        });
        assert_eq!(out, roots, "scalar lanes");
        println!(
            "  scalar lanes: {:.3} ms, {:.0} ns per root, {:.2} ns per decision",
            t_scalar * 1e3,
            t_scalar * 1e9 / n as f64,
            t_scalar * 1e9 / (n * BITS) as f64
        );
        #[cfg(target_arch = "x86_64")]
        if is_x86_feature_detected!("avx2") {
            let refill = avx2::refill_table();
            let mut padded = words.clone();
            padded.extend_from_slice(&[0; 8]);
            let mut out = vec![[0u8; 32]; n];
            let t = best_of(iterations, || {
                let mut rows = avx2::rows(m, adaptive);
                // SAFETY: AVX2 detected; the stream is padded by 8 words.
                assert!(unsafe {
                    avx2::decode(
                        m,
                        adaptive,
                        &mut rows,
                        &refill,
                        &padded,
                        words.len(),
                        n,
                        &mut out,
                    )
                });
            });
            assert_eq!(out, roots, "avx2 lanes");
            println!(
                "  avx2 lanes: {:.3} ms, {:.0} ns per root, {:.2} ns per decision ({:.1}x scalar lanes)",
                t * 1e3,
                t * 1e9 / n as f64,
                t * 1e9 / (n * BITS) as f64,
                t_scalar / t
            );
        }
    }
}
