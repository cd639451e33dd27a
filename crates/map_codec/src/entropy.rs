//! Adaptive binary range coding.
//!
//! Every symbol is a binary decision with an adaptive probability (a "context", as in CABAC) or
//! an equiprobable ("bypass") bit. Integers are binarised as (number of significant bits,
//! through a binary tree of contexts) + (the bit below the leading one, adaptive) + (the rest,
//! bypass). Descriptor residuals are coded as Golomb-coded run lengths between set bits in the
//! plain bit stream (see `descriptors.rs`), so a residual with `d` set bits costs `d` short
//! plain codes instead of 256 decisions.
//!
//! The coder itself is a carry-less-cache binary range coder in the style of LZMA's (32-bit
//! range, byte output, multiply-and-compare per decision). Hand-written because it is the hot
//! loop and `constriction`'s generic range coder (tried first) spent most of the decode time
//! in `decode_symbol`: measured on the default synthetic submap, decoding took 79 M
//! instructions (≈ 6400 per observation, a 64-bit division per decision) and ran at
//! ≈ 45–70 MB/s of raw submap, below the 100 MB/s target; see the benchmark for the figures
//! with this coder. It also detects reads past the end of a section, which a truncated or
//! forged section produces.

use crate::error::{DecodeError, DecodeErrorKind, EncodeError};

/// Probability precision of the binary models (bits).
const PRECISION: u32 = 16;
const ONE: u32 = 1 << PRECISION;
/// Adaptation speed: a window of about 2^5 = 32 decisions (LZMA's choice).
const ADAPT_SHIFT: u32 = 5;
/// Smallest probability of either decision: a mispredicted decision costs at most 11 bits.
const P_MIN: u32 = 32;
/// The range is renormalised (one byte shifted out) whenever it drops below 2^24.
const TOP: u32 = 1 << 24;

/// An adaptive probability of a binary decision.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Bin {
    /// Probability that the decision is 0, in 1/2^16.
    p0: u32,
}

impl Default for Bin {
    fn default() -> Self {
        Bin { p0: ONE / 2 }
    }
}

impl Bin {
    /// Moves the probability 1/32 of the way towards [`P_MIN`] or `ONE − P_MIN`, without a
    /// branch (the arithmetic shift rounds towards the target's side, so `p0` never leaves
    /// [P_MIN, ONE − P_MIN] and both decisions stay codable).
    #[inline(always)]
    fn update(&mut self, bit: bool) {
        let target = if bit { P_MIN } else { ONE - P_MIN } as i32;
        let p = self.p0 as i32;
        self.p0 = (p + ((target - p) >> ADAPT_SHIFT)) as u32;
    }
}

/// An adaptive probability that starts fast and settles: the `n`-th update moves it
/// 1/(n + 2) of the way to the observed decision (the running frequency, as a Laplace
/// estimate), down to 1/([`COUNTING_LIMIT`] + 2) per update. For models with many contexts and
/// stationary statistics (root descriptor bits), where each context sees only tens of
/// decisions: [`Bin`]'s fixed 1/32 step measured 11 % more root bytes on KITTI 07 window 1
/// (75.7 against 68.1 kB); the limit hardly matters (30: +0.4 %, 62: +0.1 % against 254).
/// Probability of 0 in the low 16 bits (in 1/2^16), updates seen in the high 16.
#[derive(Debug, Clone, Copy)]
pub(crate) struct CountingBin(u32);

/// Updates after which a [`CountingBin`] stops slowing down.
const COUNTING_LIMIT: u32 = 254;

/// `STEP[n]`: the rate of the `n`-th update, 2^16 / (n + 2), in the low 16 bits, and the
/// count after it (n + 1, up to the limit) in the high 16, so that one load gives both.
/// (256 entries, the last ones at the limit, so that a byte of the count indexes it.)
const STEP: [u32; 256] = {
    let mut t = [0u32; 256];
    let mut n = 0;
    while n < 256 {
        let m = if n < COUNTING_LIMIT as usize {
            n
        } else {
            COUNTING_LIMIT as usize
        };
        let next = if m < COUNTING_LIMIT as usize {
            m + 1
        } else {
            m
        };
        t[n] = (ONE / (m as u32 + 2)) | ((next as u32) << 16);
        n += 1;
    }
    t
};

impl Default for CountingBin {
    fn default() -> Self {
        CountingBin(ONE / 2)
    }
}

impl CountingBin {
    /// Probability of 0, in 1/2^16.
    #[inline(always)]
    pub(crate) fn p0(self) -> u32 {
        self.0 & 0xFFFF
    }

    /// A probability of 0 of `p0` (clamped to [P_MIN, ONE − P_MIN]) that moves as if `seen`
    /// decisions had already been counted.
    pub(crate) fn with(p0: u32, seen: u32) -> Self {
        CountingBin(p0.clamp(P_MIN, ONE - P_MIN) | (seen.min(COUNTING_LIMIT) << 16))
    }

    /// Information content of `bit` under this probability (encoder-side estimates).
    #[inline(always)]
    pub(crate) fn cost_bits(self, bit: bool) -> f32 {
        let p = if bit { ONE - self.p0() } else { self.p0() };
        NEG_LOG2[(p >> (PRECISION - NEG_LOG2_BITS)) as usize]
    }

    /// Never leaves [P_MIN, ONE − P_MIN]: the step is at most half the distance to a target
    /// inside it, and the shift rounds towards the target's side. The product fits in i32:
    /// |target − p| < 2^16 and the rate is at most 2^15.
    #[inline(always)]
    pub(crate) fn update(&mut self, bit: bool) {
        let target = if bit { P_MIN } else { ONE - P_MIN } as i32;
        let p = (self.0 & 0xFFFF) as i32;
        let next = STEP[((self.0 >> 16) & 0xFF) as usize];
        let step = ((target - p) * (next & 0xFFFF) as i32) >> PRECISION;
        self.0 = (p + step) as u32 | (next & 0xFFFF_0000);
    }
}

const NEG_LOG2_BITS: u32 = 10;

/// `NEG_LOG2[i]` ≈ −log2((i + ½) / 2^10): the cost of a decision of that probability. A
/// table built at compile time (behind a `LazyLock` every lookup paid for a check; the
/// encoder prices millions of decisions).
static NEG_LOG2: [f32; 1 << NEG_LOG2_BITS] = {
    let mut t = [0f32; 1 << NEG_LOG2_BITS];
    let mut i = 0;
    while i < t.len() {
        t[i] = neg_log2((i as f64 + 0.5) / (1u32 << NEG_LOG2_BITS) as f64) as f32;
        i += 1;
    }
    t
};

/// −log2 x for 0 < x ≤ 1, as a `const fn`: x = m / 2^e with m in [1, 2), and
/// ln m = 2 atanh((m − 1) / (m + 1)) as a series (|z| ≤ 1/3, so 30 terms are exact in f64).
const fn neg_log2(x: f64) -> f64 {
    let (mut m, mut e) = (x, 0.0);
    while m < 1.0 {
        m *= 2.0;
        e += 1.0;
    }
    let z = (m - 1.0) / (m + 1.0);
    let (mut term, mut sum, mut k) = (z, 0.0, 1.0);
    while k < 60.0 {
        sum += term / k;
        term *= z * z;
        k += 2.0;
    }
    e - 2.0 * sum / std::f64::consts::LN_2
}

/// Range encoder of one section.
pub(crate) struct Writer {
    low: u64,
    range: u32,
    cache: u8,
    cache_size: u64,
    out: Vec<u8>,
    /// Equiprobable bits go to a plain bit stream after the range-coded bytes.
    plain: PlainWriter,
    /// Information content of everything coded so far (bits), when metering is on.
    cost_bits: Option<f64>,
}

impl Writer {
    pub(crate) fn new(_section: &'static str, metered: bool) -> Self {
        Writer {
            low: 0,
            range: u32::MAX,
            cache: 0,
            cache_size: 1,
            out: Vec::new(),
            plain: PlainWriter::default(),
            cost_bits: metered.then_some(0.0),
        }
    }

    /// Bits of information coded so far (0 when not metered).
    pub(crate) fn cost_bits(&self) -> f64 {
        self.cost_bits.unwrap_or(0.0)
    }

    #[inline(always)]
    fn shift_low(&mut self) {
        if (self.low as u32) < 0xFF00_0000 || (self.low >> 32) != 0 {
            let carry = (self.low >> 32) as u8;
            let mut byte = self.cache;
            loop {
                self.out.push(byte.wrapping_add(carry));
                byte = 0xFF;
                self.cache_size -= 1;
                if self.cache_size == 0 {
                    break;
                }
            }
            self.cache = (self.low >> 24) as u8;
        }
        self.cache_size += 1;
        self.low = (self.low & 0x00FF_FFFF) << 8;
    }

    #[inline(always)]
    fn normalise(&mut self) {
        while self.range < TOP {
            self.range <<= 8;
            self.shift_low();
        }
    }

    #[inline(always)]
    pub(crate) fn bit(&mut self, ctx: &mut Bin, bit: bool) {
        self.bit_prob(ctx.p0, bit);
        ctx.update(bit);
    }

    /// A decision whose probability of 0 is `p0` (in 1/2^16, within [P_MIN, ONE − P_MIN]),
    /// for models that keep their own state (see [`CountingBin`]).
    #[inline(always)]
    pub(crate) fn bit_prob(&mut self, p0: u32, bit: bool) {
        if let Some(cost) = &mut self.cost_bits {
            let p = if bit { ONE - p0 } else { p0 };
            *cost += PRECISION as f64 - (p as f64).log2();
        }
        let bound = (self.range >> PRECISION) * p0;
        // Masks rather than a branch: the decision is unpredictable by construction (the
        // branch the compiler made of an `if` here mispredicted on the encoder's hot loops).
        let taken = (bit as u32).wrapping_neg();
        self.low += (bound & taken) as u64;
        self.range = ((self.range - bound) & taken) | (bound & !taken);
        self.normalise();
    }

    /// The low `bits` bits of `value` (at most 64), equiprobable: into the plain bit stream,
    /// which costs a shift and an or instead of a division per chunk in the decoder.
    #[inline(always)]
    pub(crate) fn bypass(&mut self, value: u64, bits: u32) {
        self.plain.run(2, |c| c.bypass(value, bits));
        if let Some(cost) = &mut self.cost_bits {
            *cost += bits as f64;
        }
    }

    /// Plain bits written by `f`, which writes at most `max_words` words of them.
    #[inline(always)]
    pub(crate) fn with_plain<R>(
        &mut self,
        max_words: usize,
        f: impl FnOnce(&mut PlainCursor<'_>) -> R,
    ) -> R {
        let before = self.plain.written_bits();
        let result = self.plain.run(max_words, f);
        if let Some(cost) = &mut self.cost_bits {
            *cost += (self.plain.written_bits() - before) as f64;
        }
        result
    }

    /// The section bytes.
    /// Layout: length of the range-coded part (u32), the range-coded bytes, the plain bits.
    pub(crate) fn finish(mut self) -> Result<Vec<u8>, EncodeError> {
        for _ in 0..5 {
            self.shift_low();
        }
        let raw = self.plain.finish();
        let mut section = Vec::with_capacity(4 + self.out.len() + raw.len());
        let len = u32::try_from(self.out.len()).map_err(|_| EncodeError::TooLarge {
            what: "bytes in a section",
            count: self.out.len(),
        })?;
        section.extend_from_slice(&len.to_le_bytes());
        section.extend_from_slice(&self.out);
        section.extend_from_slice(&raw);
        Ok(section)
    }
}

/// The plain bit stream of a [`Writer`] (LSB first), as little-endian words: `words[..len]`.
#[derive(Debug, Default)]
pub(crate) struct PlainWriter {
    words: Vec<u32>,
    len: usize,
    acc: u64,
    bits: u32,
}

impl PlainWriter {
    fn written_bits(&self) -> u64 {
        32 * self.len as u64 + self.bits as u64
    }

    /// Runs `f` on a cursor with room for `max_words` more words, whose fields are locals (in
    /// registers: with the writer's own fields, the golomb loop stored and reloaded them on
    /// every code, and those were its most sampled instructions).
    #[inline(always)]
    fn run<R>(&mut self, max_words: usize, f: impl FnOnce(&mut PlainCursor<'_>) -> R) -> R {
        // The slot after the last full word is written on every code.
        let needed = self.len + max_words + 1;
        if needed > self.words.len() {
            self.words.resize(needed.max(2 * self.words.len()) + 256, 0);
        }
        let mut cursor = PlainCursor {
            words: &mut self.words,
            len: self.len,
            acc: self.acc,
            bits: self.bits,
        };
        let result = f(&mut cursor);
        (self.len, self.acc, self.bits) = (cursor.len, cursor.acc, cursor.bits);
        result
    }

    fn finish(mut self) -> Vec<u8> {
        let mut raw: Vec<u8> = Vec::with_capacity(4 * self.len + 4);
        for w in &self.words[..self.len] {
            raw.extend_from_slice(&w.to_le_bytes());
        }
        while self.bits > 0 {
            raw.push(self.acc as u8);
            self.acc >>= 8;
            self.bits = self.bits.saturating_sub(8);
        }
        raw
    }
}

/// Writes plain bits into room a [`PlainWriter`] reserved (see [`Writer::with_plain`]).
pub(crate) struct PlainCursor<'a> {
    words: &'a mut [u32],
    len: usize,
    acc: u64,
    bits: u32,
}

impl PlainCursor<'_> {
    /// The low `bits` bits of `value` (at most 64).
    #[inline(always)]
    fn bypass(&mut self, value: u64, bits: u32) {
        if bits > 32 {
            self.bypass_32(value as u32, 32);
            self.bypass_32((value >> 32) as u32, bits - 32);
        } else {
            self.bypass_32(value as u32, bits);
        }
    }

    /// `q` as plain unary bits: `q` ones and a closing zero, which is left out when `q` equals
    /// `max` (the decoder knows the largest possible value).
    #[inline(always)]
    fn unary(&mut self, q: u32, max: u32) {
        let mut left = q;
        while left >= 32 {
            self.bypass_32(u32::MAX, 32);
            left -= 32;
        }
        if q < max {
            self.bypass_32((1u32 << left) - 1, left + 1);
        } else {
            self.bypass_32((1u32 << left).wrapping_sub(1), left);
        }
    }

    /// `value ≤ max` in the Golomb code `g` (see [`Golomb`]). The decoder knows `max`, so the
    /// quotient's closing zero is left out at the largest quotient possible, and there the
    /// remainder is coded in truncated binary over only the values left (format 9; `analyse`:
    /// 664 B fewer for the positions of KITTI 07 window 1). One write when it fits in 32 bits.
    #[inline(always)]
    pub(crate) fn golomb(&mut self, value: u32, g: Golomb, max: u32) {
        // Run lengths stay below 256 (a division costs ≈ 25 cycles, the multiply 3).
        let q = if value <= GOLOMB_MAX_DIVIDEND {
            g.quotient(value)
        } else {
            value / g.m
        };
        let q_max = g.quotient(max);
        let r = value - q * g.m;
        // The last bucket by a branch: 0.7 % of the run lengths on KITTI 07 window 1 (a select
        // computing both codes for every run length measured +8 % encoder time there).
        let in_last = (q >= q_max) as u32;
        let (t, short_bits) = if q >= q_max {
            let last = TruncatedBinary::new(max - q_max * g.m + 1);
            (last.t, last.short_bits)
        } else {
            (g.t, g.short_bits)
        };
        // Short or long remainder code by masks: which one it is, is as good as a coin toss
        // (the branch measured ≈ 15 % of the encoder's mispredicted branches).
        let long = (r >= t) as u32;
        let d = r.wrapping_sub(t);
        let long_code = (t + (d >> 1)) | ((d & 1) << short_bits);
        let code = r ^ ((r ^ long_code) & long.wrapping_neg());
        let code_bits = short_bits + long;
        let stop = in_last ^ 1;
        let len = q + stop + code_bits;
        if len <= 32 {
            // q ones, the closing zero (if any), the remainder code.
            let ones = ((1u64 << q) - 1) as u32;
            self.bypass_32(ones | ((code as u64) << (q + stop)) as u32, len);
        } else {
            self.unary(q, q_max);
            self.bypass_32(code, code_bits);
        }
    }

    /// `value < n` in truncated binary (as a Golomb remainder).
    #[inline(always)]
    pub(crate) fn truncated(&mut self, value: u32, n: u32) {
        let tb = TruncatedBinary::new(n);
        let long = (value >= tb.t) as u32;
        let d = value.wrapping_sub(tb.t);
        let long_code = (tb.t + (d >> 1)) | ((d & 1) << tb.short_bits);
        let code = value ^ ((value ^ long_code) & long.wrapping_neg());
        self.bypass_32(code, tb.short_bits + long);
    }

    #[inline(always)]
    fn bypass_32(&mut self, value: u32, bits: u32) {
        let v = (value as u64) & ((1u64 << bits) - 1);
        self.acc |= v << self.bits;
        self.bits += bits;
        // The low word is stored every time and kept only when full: flushing on a branch
        // mispredicted every few codes.
        self.words[self.len] = self.acc as u32;
        let full = (self.bits >= 32) as u32;
        self.len += full as usize;
        self.acc >>= 32 * full;
        self.bits -= 32 * full;
    }
}

/// Range decoder of one section.
pub(crate) struct Reader<'a> {
    /// The range-coded bytes and the plain bit stream (see [`Writer::bypass`]); public to the
    /// crate so that hot loops can work on local copies (both are `Copy`), which keep their
    /// state in registers.
    pub(crate) coded: RangeDecoder<'a>,
    pub(crate) plain: PlainBits<'a>,
    section: &'static str,
    offset: usize,
}

/// State of the range decoder over a section's range-coded bytes.
#[derive(Clone, Copy)]
pub(crate) struct RangeDecoder<'a> {
    data: &'a [u8],
    pos: usize,
    code: u32,
    range: u32,
}

impl RangeDecoder<'_> {
    /// Past the end, reads zeros and counts them (see [`Reader::finish`]).
    #[inline(always)]
    fn next_byte(&mut self) -> u8 {
        let b = self.data.get(self.pos).copied().unwrap_or(0);
        self.pos += 1;
        b
    }

    /// Inverse of [`Writer::bit_prob`].
    #[inline(always)]
    pub(crate) fn bit_prob(&mut self, p0: u32) -> bool {
        let bound = (self.range >> PRECISION) * p0;
        let bit = self.code >= bound;
        // Selects rather than branches: the decision is unpredictable by construction.
        let (code, range) = if bit {
            (self.code - bound, self.range - bound)
        } else {
            (self.code, bound)
        };
        self.code = code;
        self.range = range;
        while self.range < TOP {
            self.range <<= 8;
            self.code = (self.code << 8) | self.next_byte() as u32;
        }
        bit
    }
}

/// Reader of the plain bit stream after a section's range-coded bytes (LSB first).
#[derive(Clone, Copy)]
pub(crate) struct PlainBits<'a> {
    raw: &'a [u8],
    raw_pos: usize,
    bit_buffer: u64,
    bits_in_buffer: u32,
    /// Plain bits consumed so far.
    raw_bits_read: u64,
}

impl<'a> Reader<'a> {
    /// `offset` is the section's position in the whole input (for error messages).
    pub(crate) fn new(
        data: &'a [u8],
        section: &'static str,
        offset: usize,
    ) -> Result<Self, DecodeError> {
        let mut r = Reader {
            coded: RangeDecoder {
                data: &[],
                pos: 0,
                code: 0,
                range: u32::MAX,
            },
            plain: PlainBits {
                raw: &[],
                raw_pos: 0,
                bit_buffer: 0,
                bits_in_buffer: 0,
                raw_bits_read: 0,
            },
            section,
            offset,
        };
        let split = match data.get(..4) {
            Some(b) => u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as usize,
            None => return Err(r.error(DecodeErrorKind::InvalidEntropyData)),
        };
        let rest = &data[4..];
        if split < 5 || split > rest.len() || rest[0] != 0 {
            return Err(r.error(DecodeErrorKind::InvalidEntropyData));
        }
        r.coded.data = &rest[..split];
        r.plain.raw = &rest[split..];
        r.offset = offset + 4;
        for _ in 0..5 {
            r.coded.code = (r.coded.code << 8) | r.coded.next_byte() as u32;
        }
        Ok(r)
    }

    pub(crate) fn error(&self, kind: DecodeErrorKind) -> DecodeError {
        DecodeError {
            section: self.section,
            offset: self.offset + self.coded.pos.min(self.coded.data.len()),
            kind,
        }
    }

    #[inline(always)]
    pub(crate) fn bit(&mut self, ctx: &mut Bin) -> bool {
        let bit = self.bit_prob(ctx.p0);
        ctx.update(bit);
        bit
    }

    /// Inverse of [`Writer::bit_prob`].
    #[inline(always)]
    pub(crate) fn bit_prob(&mut self, p0: u32) -> bool {
        self.coded.bit_prob(p0)
    }

    /// `bits` (at most 64) plain bits. Past the end of the stream, zeros (counted, see
    /// [`Reader::overran`]).
    #[inline(always)]
    pub(crate) fn bypass(&mut self, bits: u32) -> u64 {
        self.plain.bypass(bits)
    }

    /// Checks that the section was consumed exactly: a valid stream is read to its last byte,
    /// never past it, and leaves the code inside the range.
    pub(crate) fn finish(&self) -> Result<(), DecodeError> {
        if self.coded.pos != self.coded.data.len()
            || self.coded.code >= self.coded.range
            || self.plain.raw_bits_read.div_ceil(8) != self.plain.raw.len() as u64
        {
            return Err(self.error(DecodeErrorKind::InvalidEntropyData));
        }
        Ok(())
    }

    /// True once the decoder has read past the end of its section (garbage input).
    #[inline(always)]
    pub(crate) fn overran(&self) -> bool {
        self.coded.pos > self.coded.data.len()
            || self.plain.raw_bits_read > 8 * self.plain.raw.len() as u64
    }
}

/// Longest unary quotient [`PlainBits::golomb`] reads in one go (with its closing zero and an
/// 8-bit remainder code it stays within the 57 bits a refill guarantees).
const GOLOMB_FAST_QUOTIENT: u32 = 40;
/// Longest remainder code (m ≤ 256).
const GOLOMB_MAX_CODE_BITS: u32 = 8;
/// Largest Golomb parameter.
pub(crate) const GOLOMB_MAX_M: u32 = 256;
/// Largest value [`Golomb::quotient`] divides (exactly, by a multiplication).
pub(crate) const GOLOMB_MAX_DIVIDEND: u32 = 256;
/// Shift of the reciprocal: with 2^23 / m + 1, the rounding error stays below 1 / 256 for
/// dividends ≤ 256, so the quotient is exact, and the product fits in 32 bits.
const RECIPROCAL_SHIFT: u32 = 23;

/// A Golomb code with parameter `m` (1..=256): the quotient `value / m` in unary (ones closed
/// by a zero), the remainder `r` in truncated binary, LSB first — the `t` smallest remainders
/// in `short_bits` bits, the others as `v = t + (r − t) / 2` in `short_bits` bits then the
/// lowest bit of `r − t`. Optimal for geometric run lengths, which is what the set bits of a
/// residual give at a fixed density.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Golomb {
    m: u32,
    short_bits: u32,
    short_mask: u32,
    t: u32,
    /// ⌊2^23 / m⌋ + 1 (see [`Golomb::quotient`]).
    reciprocal: u32,
}

impl Golomb {
    /// `m` is clamped to 1..=[`GOLOMB_MAX_M`].
    #[inline(always)]
    pub(crate) fn new(m: u32) -> Golomb {
        let m = m.clamp(1, GOLOMB_MAX_M);
        let reciprocal = (1 << RECIPROCAL_SHIFT) / m + 1;
        if m == 1 {
            return Golomb {
                m,
                short_bits: 0,
                short_mask: 0,
                t: 1,
                reciprocal,
            };
        }
        // b = ceil(log2 m): short codes have b − 1 bits, t = 2^b − m of them.
        let b = 32 - (m - 1).leading_zeros();
        Golomb {
            m,
            short_bits: b - 1,
            short_mask: (1 << (b - 1)) - 1,
            t: (1 << b) - m,
            reciprocal,
        }
    }

    #[cfg(test)]
    pub(crate) fn m(&self) -> u32 {
        self.m
    }

    /// ⌊x / m⌋ for x ≤ [`GOLOMB_MAX_DIVIDEND`], by a multiplication (the decoder needs it per
    /// run length, on its serial chain).
    #[inline(always)]
    pub(crate) fn quotient(&self, x: u32) -> u32 {
        (x.min(GOLOMB_MAX_DIVIDEND) * self.reciprocal) >> RECIPROCAL_SHIFT
    }
}

/// Truncated binary code of `n` values (1..=256): the `t` smallest in `short_bits` bits, the
/// others in `short_bits + 1` (the layout of [`Golomb`]'s remainder).
#[derive(Debug, Clone, Copy)]
struct TruncatedBinary {
    short_bits: u32,
    t: u32,
}

impl TruncatedBinary {
    #[inline(always)]
    fn new(n: u32) -> Self {
        // b = ⌈log2 n⌉, at least 1 so that n = 1 takes no bits (t = 1, short codes of 0 bits).
        let b = (32 - n.wrapping_sub(1).leading_zeros()).clamp(1, 9);
        TruncatedBinary {
            short_bits: b - 1,
            t: (1u32 << b).wrapping_sub(n),
        }
    }
}

impl PlainBits<'_> {
    #[inline(always)]
    pub(crate) fn bypass(&mut self, bits: u32) -> u64 {
        if bits > 32 {
            let lo = self.bypass_32(32) as u64;
            lo | ((self.bypass_32(bits - 32) as u64) << 32)
        } else {
            self.bypass_32(bits) as u64
        }
    }

    #[inline(always)]
    fn bypass_32(&mut self, bits: u32) -> u32 {
        if self.bits_in_buffer < bits {
            self.refill();
        }
        let v = (self.bit_buffer & ((1u64 << bits) - 1)) as u32;
        self.bit_buffer >>= bits;
        self.bits_in_buffer -= bits;
        self.raw_bits_read += bits as u64;
        v
    }

    #[inline(always)]
    pub(crate) fn unary(&mut self, max: u32) -> u32 {
        let mut q = 0u32;
        loop {
            if self.bits_in_buffer < 33 {
                self.refill();
            }
            let ones = (!self.bit_buffer).trailing_zeros().min(32);
            if q + ones >= max {
                let take = max - q;
                self.consume(take);
                return max;
            }
            if ones < 32 {
                self.consume(ones + 1);
                return q + ones;
            }
            self.consume(32);
            q += 32;
        }
    }

    /// A value at most `max` in the Golomb code `g`, as [`PlainCursor::golomb`] writes it.
    /// One refill check and no branch on the data for the usual short quotient (the residual
    /// coder's hot loop).
    #[inline(always)]
    pub(crate) fn golomb(&mut self, g: Golomb, max: u32) -> u32 {
        if self.bits_in_buffer < GOLOMB_FAST_QUOTIENT + 1 + GOLOMB_MAX_CODE_BITS {
            self.refill();
        }
        let q_max = g.quotient(max);
        // The buffer is zero above its valid bits, so this never counts past them.
        let q = (!self.bit_buffer).trailing_zeros();
        // The usual case, a closed unary: tested by a (well predicted) branch so that the
        // bound stays off the data path.
        if q < q_max && q < GOLOMB_FAST_QUOTIENT {
            let skip = q + 1;
            let v = (self.bit_buffer >> skip) as u32 & g.short_mask;
            let long = (v >= g.t) as u32;
            let e = (self.bit_buffer >> (skip + g.short_bits)) as u32 & long;
            self.consume(skip + g.short_bits + long);
            // Long codes: r = t + 2 (v − t) + e; the wrapping never acts when long = 1.
            let r = v.wrapping_add(long.wrapping_mul(v.wrapping_sub(g.t).wrapping_add(e)));
            return q * g.m + r;
        }
        let q = self.unary(q_max);
        let (t, short_bits) = if q == q_max {
            let last = TruncatedBinary::new(max - q_max * g.m + 1);
            (last.t, last.short_bits)
        } else {
            (g.t, g.short_bits)
        };
        let v = self.bypass_32(short_bits);
        if v < t {
            q * g.m + v
        } else {
            let e = self.bypass_32(1);
            q * g.m + 2 * v - t + e
        }
    }

    /// A value below `n` (≥ 1) in truncated binary, as [`PlainCursor::truncated`] writes it.
    #[inline(always)]
    pub(crate) fn truncated(&mut self, n: u32) -> u32 {
        let tb = TruncatedBinary::new(n);
        let v = self.bypass_32(tb.short_bits);
        if v < tb.t {
            v
        } else {
            let e = self.bypass_32(1);
            2 * v - tb.t + e
        }
    }

    #[inline(always)]
    fn consume(&mut self, bits: u32) {
        self.bit_buffer = self.bit_buffer.checked_shr(bits).unwrap_or(0);
        self.bits_in_buffer -= bits;
        self.raw_bits_read += bits as u64;
    }

    /// Tops the bit buffer up to at least 57 bits.
    #[inline(always)]
    fn refill(&mut self) {
        if let Some(chunk) = self.raw.get(self.raw_pos..self.raw_pos + 8) {
            let mut w = [0u8; 8];
            w.copy_from_slice(chunk);
            self.bit_buffer |= u64::from_le_bytes(w) << self.bits_in_buffer;
            self.raw_pos += ((63 - self.bits_in_buffer) >> 3) as usize;
            self.bits_in_buffer |= 56;
        } else {
            while self.bits_in_buffer <= 56 {
                let b = self.raw.get(self.raw_pos).copied().unwrap_or(0);
                self.raw_pos += 1;
                self.bit_buffer |= (b as u64) << self.bits_in_buffer;
                self.bits_in_buffer += 8;
            }
        }
    }
}

/// Adaptive model of an unsigned integer below 2^63. Binarisation: the number of significant
/// bits `nb`, then the bit under the leading one (a context per `nb`), then the remaining
/// `nb − 2` bits bypass. `nb` goes through a binary tree of contexts: for small values (the
/// default) a 3-level tree over 0..=6 with an escape to a 6-level tree, so typical counts and
/// small differences cost 3 tree decisions; [`UIntModel::wide`] uses the 6-level tree directly
/// (for values that usually have ≥ 7 bits).
#[derive(Debug, Clone)]
pub(crate) struct UIntModel {
    wide: bool,
    small: [Bin; 8],
    tree: [Bin; 64],
    second: [Bin; 64],
}

impl Default for UIntModel {
    fn default() -> Self {
        UIntModel {
            wide: false,
            small: [Bin::default(); 8],
            tree: [Bin::default(); 64],
            second: [Bin::default(); 64],
        }
    }
}

const SMALL_TREE_DEPTH: u32 = 3;
/// Symbol of the small tree that escapes to the wide tree.
const SMALL_ESCAPE: u32 = 7;
const WIDE_TREE_DEPTH: u32 = 6;

#[inline(always)]
fn encode_tree(w: &mut Writer, nodes: &mut [Bin], depth: u32, v: u32) -> Result<(), EncodeError> {
    let mut node = 1usize;
    for i in (0..depth).rev() {
        let b = (v >> i) & 1 == 1;
        w.bit(&mut nodes[node], b);
        node = 2 * node + b as usize;
    }
    Ok(())
}

#[inline(always)]
fn decode_tree(r: &mut Reader<'_>, nodes: &mut [Bin], depth: u32) -> Result<u32, DecodeError> {
    let mut node = 1usize;
    for _ in 0..depth {
        let b = r.bit(&mut nodes[node]);
        node = 2 * node + b as usize;
    }
    Ok((node - (1 << depth)) as u32)
}

impl UIntModel {
    pub(crate) fn wide() -> Self {
        UIntModel {
            wide: true,
            ..UIntModel::default()
        }
    }

    #[inline]
    pub(crate) fn encode(&mut self, w: &mut Writer, value: u64) -> Result<(), EncodeError> {
        // value < 2^63 holds for every caller (zigzagged 33-bit deltas, counts, indices).
        let nb = (64 - value.leading_zeros()).min(63);
        if self.wide {
            encode_tree(w, &mut self.tree, WIDE_TREE_DEPTH, nb)?;
        } else {
            encode_tree(w, &mut self.small, SMALL_TREE_DEPTH, nb.min(SMALL_ESCAPE))?;
            if nb >= SMALL_ESCAPE {
                encode_tree(w, &mut self.tree, WIDE_TREE_DEPTH, nb)?;
            }
        }
        if nb >= 2 {
            let second = (value >> (nb - 2)) & 1 == 1;
            w.bit(&mut self.second[nb as usize], second);
            w.bypass(value, nb - 2);
        }
        Ok(())
    }

    /// Decodes a value of at most `max_bits` significant bits.
    #[inline]
    pub(crate) fn decode(
        &mut self,
        r: &mut Reader<'_>,
        max_bits: u32,
        field: &'static str,
    ) -> Result<u64, DecodeError> {
        let nb = if self.wide {
            decode_tree(r, &mut self.tree, WIDE_TREE_DEPTH)?
        } else {
            match decode_tree(r, &mut self.small, SMALL_TREE_DEPTH)? {
                SMALL_ESCAPE => decode_tree(r, &mut self.tree, WIDE_TREE_DEPTH)?,
                nb => nb,
            }
        };
        if nb > max_bits {
            return Err(r.error(DecodeErrorKind::OutOfRange {
                field,
                value: nb as u64,
            }));
        }
        match nb {
            0 => Ok(0),
            1 => Ok(1),
            _ => {
                let second = r.bit(&mut self.second[nb as usize]) as u64;
                let rest = r.bypass(nb - 2);
                Ok((1u64 << (nb - 1)) | (second << (nb - 2)) | rest)
            }
        }
    }
}

#[inline(always)]
pub(crate) fn zigzag(v: i64) -> u64 {
    ((v << 1) ^ (v >> 63)) as u64
}

#[inline(always)]
pub(crate) fn unzigzag(v: u64) -> i64 {
    ((v >> 1) as i64) ^ -((v & 1) as i64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_compile_time_cost_table_is_minus_log2() {
        for (i, &c) in NEG_LOG2.iter().enumerate() {
            let want = -((i as f64 + 0.5) / NEG_LOG2.len() as f64).log2();
            assert!(
                (c as f64 - want).abs() < 1e-6,
                "entry {i}: {c} against {want}"
            );
        }
    }

    #[test]
    fn uint_and_bits_round_trip() {
        let values: Vec<u64> = (0..2000u64)
            .map(|i| (i * 2654435761) % (1 << (i % 40)))
            .chain([0, 1, 2, 3, (1 << 62) + 12345])
            .collect();
        let mut w = Writer::new("test", false);
        let mut m = UIntModel::default();
        let mut wide = UIntModel::wide();
        let mut ctx = Bin::default();
        for (i, &v) in values.iter().enumerate() {
            m.encode(&mut w, v).unwrap();
            wide.encode(&mut w, v).unwrap();
            w.bit(&mut ctx, i % 3 == 0);
            w.bypass(v & 0x1F_FFFF, 21);
        }
        let bytes = w.finish().unwrap();
        let mut r = Reader::new(&bytes, "test", 0).unwrap();
        let mut m = UIntModel::default();
        let mut wide = UIntModel::wide();
        let mut ctx = Bin::default();
        for (i, &v) in values.iter().enumerate() {
            assert_eq!(m.decode(&mut r, 63, "v").unwrap(), v);
            assert_eq!(wide.decode(&mut r, 63, "v").unwrap(), v);
            assert_eq!(r.bit(&mut ctx), i % 3 == 0);
            assert_eq!(r.bypass(21), v & 0x1F_FFFF);
        }
    }

    #[test]
    fn unary_and_plain_bits_round_trip_and_detect_overrun() {
        let values: Vec<(u32, u32)> = (0..500u32).map(|i| ((i * 37) % 90, 40 + i % 50)).collect();
        let mut w = Writer::new("test", false);
        let mut ctx = Bin::default();
        for &(q, max) in &values {
            let q = q.min(max);
            w.with_plain(4, |c| c.unary(q, max));
            w.bit(&mut ctx, q % 2 == 0);
            w.bypass(q as u64 * 0x1_0000_0001, 40);
        }
        let bytes = w.finish().unwrap();
        let mut r = Reader::new(&bytes, "test", 0).unwrap();
        let mut ctx = Bin::default();
        for &(q, max) in &values {
            let q = q.min(max);
            assert_eq!(r.plain.unary(max), q);
            assert_eq!(r.bit(&mut ctx), q % 2 == 0);
            assert_eq!(r.bypass(40), (q as u64 * 0x1_0000_0001) & ((1 << 40) - 1));
        }
        assert!(!r.overran());
        r.finish().unwrap();
        // Dropping the last plain byte: reads run past the end and finish() refuses.
        let truncated = &bytes[..bytes.len() - 1];
        let mut r = Reader::new(truncated, "test", 0).unwrap();
        let mut ctx = Bin::default();
        for &(_, max) in &values {
            r.plain.unary(max);
            r.bit(&mut ctx);
            r.bypass(40);
        }
        assert!(r.overran());
        assert!(r.finish().is_err());
    }

    #[test]
    fn golomb_codes_round_trip_for_every_parameter() {
        // Every m, values up to the dividend limit, bounds from exact to loose (an exact bound
        // leaves the closing zero out and shortens the last bucket's remainder).
        let mut cases = Vec::new();
        for m in 1..=GOLOMB_MAX_M {
            let g = Golomb::new(m);
            for value in (0..=GOLOMB_MAX_DIVIDEND).step_by(1 + (m as usize % 7)) {
                assert_eq!(g.quotient(value), value / m);
                for slack in [0u32, 1, 2, 5, 37] {
                    let max = (value + slack).min(GOLOMB_MAX_DIVIDEND);
                    cases.push((g, value, max));
                }
            }
        }
        let mut w = Writer::new("test", false);
        for &(g, value, max) in &cases {
            w.with_plain(10, |c| c.golomb(value, g, max));
        }
        let bytes = w.finish().unwrap();
        let mut r = Reader::new(&bytes, "test", 0).unwrap();
        for &(g, value, max) in &cases {
            assert_eq!(r.plain.golomb(g, max), value, "m {} max {max}", g.m);
        }
        assert!(!r.overran());
        r.finish().unwrap();
    }

    #[test]
    fn truncated_binary_round_trips_and_is_as_short_as_it_can_be() {
        let mut w = Writer::new("test", false);
        let mut expected_bits = 0u64;
        for n in 1..=256u32 {
            for value in 0..n {
                w.with_plain(2, |c| c.truncated(value, n));
                let b = 32 - (n - 1).leading_zeros();
                expected_bits += if value < (1 << b) - n { b - 1 } else { b } as u64;
            }
        }
        let bytes = w.finish().unwrap();
        let mut r = Reader::new(&bytes, "test", 0).unwrap();
        for n in 1..=256u32 {
            for value in 0..n {
                assert_eq!(r.plain.truncated(n), value, "n {n}");
            }
        }
        assert_eq!(r.plain.raw_bits_read, expected_bits);
        r.finish().unwrap();
    }

    #[test]
    fn the_last_golomb_bucket_codes_only_the_values_left() {
        // m = 10, max = 23: quotient 2 holds 20..=23, four values, so two bits and no stop.
        let g = Golomb::new(10);
        let mut w = Writer::new("test", false);
        w.with_plain(2, |c| c.golomb(22, g, 23));
        let bytes = w.finish().unwrap();
        let mut r = Reader::new(&bytes, "test", 0).unwrap();
        assert_eq!(r.plain.golomb(g, 23), 22);
        assert_eq!(r.plain.raw_bits_read, 2 + 2);
    }

    #[test]
    fn zigzag_round_trip() {
        for v in [0i64, 1, -1, 2, -2, i64::MAX, i64::MIN, 1 << 40, -(1 << 40)] {
            assert_eq!(unzigzag(zigzag(v)), v);
        }
        assert_eq!(zigzag(-1), 1);
        assert_eq!(zigzag(1), 2);
    }

    #[test]
    fn decoder_rejects_too_many_bits() {
        let mut w = Writer::new("test", false);
        let mut m = UIntModel::default();
        m.encode(&mut w, 1 << 40).unwrap();
        let bytes = w.finish().unwrap();
        let mut r = Reader::new(&bytes, "test", 0).unwrap();
        let mut m = UIntModel::default();
        assert!(m.decode(&mut r, 20, "v").is_err());
    }
}
