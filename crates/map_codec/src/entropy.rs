//! Adaptive binary range coding on top of `constriction`'s range coder.
//!
//! Every symbol is a binary decision with an adaptive probability (a "context", as in CABAC) or
//! a block of equiprobable ("bypass") bits. Integers are binarised as (number of significant
//! bits, coded through a binary tree of contexts) + (the bit below the leading one, adaptive) +
//! (the rest, bypass). Descriptor residuals are binarised as Rice-coded run lengths between the
//! set bits (see `descriptors.rs`), so a residual with `d` set bits costs about `2.5 d` coder
//! operations instead of 256: measured with constriction on this machine, one binary decision
//! costs ≈ 6–7 ns to decode, so coding all 256 residual bits one by one would cap decoding at
//! ≈ 40 MB/s of raw submap, below the 100 MB/s target.

use std::num::NonZeroU32;

use constriction::backends::Cursor;
use constriction::stream::model::{DecoderModel, EncoderModel, EntropyModel};
use constriction::stream::queue::{DefaultRangeDecoder, DefaultRangeEncoder};
use constriction::stream::{Decode, Encode};

use crate::error::{DecodeError, DecodeErrorKind, EncodeError};

/// Probability precision of the binary models (bits).
pub(crate) const PRECISION: usize = 16;
const ONE: u32 = 1 << PRECISION;
/// Probability floor (of 2^16): a mispredicted decision costs at most log2(2^16 / 32) = 11 bits,
/// a near-certain one at least 0.0007 bits.
const P_MIN: u32 = 32;
/// Adaptation speed: the first decisions of a context move its probability fast (shift 1, 2, …),
/// then settle at a window of about 2^5 = 32 decisions. Chosen by measuring residual and
/// keypoint bytes on synthetic submaps with shifts 4, 5 and 6 (5 was smallest).
const ADAPT_SHIFTS: [u32; 5] = [1, 2, 3, 4, 5];

/// An adaptive probability of a binary decision.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Bin {
    /// Probability that the decision is 0, in 1/2^16.
    p0: u32,
    seen: u8,
}

impl Default for Bin {
    fn default() -> Self {
        Bin {
            p0: ONE / 2,
            seen: 0,
        }
    }
}

impl Bin {
    #[inline(always)]
    fn update(&mut self, bit: bool) {
        let shift = ADAPT_SHIFTS[self.seen as usize];
        if bit {
            self.p0 -= self.p0 >> shift;
        } else {
            self.p0 += (ONE - self.p0) >> shift;
        }
        self.p0 = self.p0.clamp(P_MIN, ONE - P_MIN);
        if (self.seen as usize) < ADAPT_SHIFTS.len() - 1 {
            self.seen += 1;
        }
    }
}

#[derive(Clone, Copy)]
struct BinaryModel {
    p0: u32,
}

impl EntropyModel<PRECISION> for BinaryModel {
    type Symbol = bool;
    type Probability = u32;
}

#[inline(always)]
fn nonzero(p: u32) -> NonZeroU32 {
    NonZeroU32::new(p).unwrap_or(NonZeroU32::MIN)
}

impl EncoderModel<PRECISION> for BinaryModel {
    #[inline(always)]
    fn left_cumulative_and_probability(
        &self,
        symbol: impl std::borrow::Borrow<bool>,
    ) -> Option<(u32, NonZeroU32)> {
        if *symbol.borrow() {
            Some((self.p0, NonZeroU32::new(ONE - self.p0)?))
        } else {
            Some((0, NonZeroU32::new(self.p0)?))
        }
    }
}

impl DecoderModel<PRECISION> for BinaryModel {
    #[inline(always)]
    fn quantile_function(&self, quantile: u32) -> (bool, u32, NonZeroU32) {
        if quantile < self.p0 {
            (false, 0, nonzero(self.p0))
        } else {
            (true, self.p0, nonzero(ONE - self.p0))
        }
    }
}

/// `bits` equiprobable bits (1 ≤ bits ≤ PRECISION) as one symbol.
#[derive(Clone, Copy)]
struct BypassModel {
    bits: u32,
}

impl EntropyModel<PRECISION> for BypassModel {
    type Symbol = u32;
    type Probability = u32;
}

impl EncoderModel<PRECISION> for BypassModel {
    #[inline(always)]
    fn left_cumulative_and_probability(
        &self,
        symbol: impl std::borrow::Borrow<u32>,
    ) -> Option<(u32, NonZeroU32)> {
        let v = *symbol.borrow();
        if v >> self.bits != 0 {
            return None;
        }
        let shift = PRECISION as u32 - self.bits;
        Some((v << shift, NonZeroU32::new(1 << shift)?))
    }
}

impl DecoderModel<PRECISION> for BypassModel {
    #[inline(always)]
    fn quantile_function(&self, quantile: u32) -> (u32, u32, NonZeroU32) {
        let shift = PRECISION as u32 - self.bits;
        let v = quantile >> shift;
        (v, v << shift, nonzero(1 << shift))
    }
}

/// Range encoder of one section.
pub(crate) struct Writer {
    enc: DefaultRangeEncoder,
    section: &'static str,
    /// Information content of everything coded so far (bits), when metering is on.
    cost_bits: Option<f64>,
}

impl Writer {
    pub(crate) fn new(section: &'static str, metered: bool) -> Self {
        Writer {
            enc: DefaultRangeEncoder::new(),
            section,
            cost_bits: metered.then_some(0.0),
        }
    }

    fn fail(&self) -> EncodeError {
        EncodeError::EntropyCoder {
            section: self.section,
        }
    }

    /// Bits of information coded so far (0 when not metered).
    pub(crate) fn cost_bits(&self) -> f64 {
        self.cost_bits.unwrap_or(0.0)
    }

    #[inline(always)]
    pub(crate) fn bit(&mut self, ctx: &mut Bin, bit: bool) -> Result<(), EncodeError> {
        let model = BinaryModel { p0: ctx.p0 };
        if let Some(cost) = &mut self.cost_bits {
            let p = if bit { ONE - ctx.p0 } else { ctx.p0 };
            *cost += PRECISION as f64 - (p as f64).log2();
        }
        self.enc
            .encode_symbol(bit, model)
            .map_err(|_| self.fail())?;
        ctx.update(bit);
        Ok(())
    }

    /// The low `bits` bits of `value`, equiprobable.
    #[inline(always)]
    pub(crate) fn bypass(&mut self, value: u64, bits: u32) -> Result<(), EncodeError> {
        let mut left = bits;
        while left > 0 {
            let chunk = left.min(PRECISION as u32);
            left -= chunk;
            let v = ((value >> left) & ((1u64 << chunk) - 1)) as u32;
            self.enc
                .encode_symbol(v, BypassModel { bits: chunk })
                .map_err(|_| self.fail())?;
        }
        if let Some(cost) = &mut self.cost_bits {
            *cost += bits as f64;
        }
        Ok(())
    }

    /// The section bytes (32-bit little-endian words).
    pub(crate) fn finish(self) -> Result<Vec<u8>, EncodeError> {
        let section = self.section;
        let words = self
            .enc
            .into_compressed()
            .map_err(|_| EncodeError::EntropyCoder { section })?;
        let mut out = Vec::with_capacity(words.len() * 4);
        for w in words {
            out.extend_from_slice(&w.to_le_bytes());
        }
        Ok(out)
    }
}

/// Range decoder of one section.
pub(crate) struct Reader {
    dec: DefaultRangeDecoder<Cursor<u32, Vec<u32>>>,
    section: &'static str,
    offset: usize,
}

impl Reader {
    /// `offset` is the section's position in the whole input (for error messages).
    pub(crate) fn new(
        bytes: &[u8],
        section: &'static str,
        offset: usize,
    ) -> Result<Self, DecodeError> {
        if !bytes.len().is_multiple_of(4) {
            return Err(DecodeError {
                section,
                offset,
                kind: DecodeErrorKind::BadSectionTable(
                    "entropy-coded section length is not a multiple of 4",
                ),
            });
        }
        let words: Vec<u32> = bytes
            .chunks_exact(4)
            .map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect();
        let dec = match DefaultRangeDecoder::from_compressed(words) {
            Ok(d) => d,
            Err(never) => match never {},
        };
        Ok(Reader {
            dec,
            section,
            offset,
        })
    }

    pub(crate) fn error(&self, kind: DecodeErrorKind) -> DecodeError {
        DecodeError {
            section: self.section,
            offset: self.offset,
            kind,
        }
    }

    #[inline(always)]
    pub(crate) fn bit(&mut self, ctx: &mut Bin) -> Result<bool, DecodeError> {
        let bit = self
            .dec
            .decode_symbol(BinaryModel { p0: ctx.p0 })
            .map_err(|_| self.error(DecodeErrorKind::InvalidEntropyData))?;
        ctx.update(bit);
        Ok(bit)
    }

    #[inline(always)]
    pub(crate) fn bypass(&mut self, bits: u32) -> Result<u64, DecodeError> {
        let mut left = bits;
        let mut value = 0u64;
        while left > 0 {
            let chunk = left.min(PRECISION as u32);
            left -= chunk;
            let v = self
                .dec
                .decode_symbol(BypassModel { bits: chunk })
                .map_err(|_| self.error(DecodeErrorKind::InvalidEntropyData))?;
            value = (value << chunk) | v as u64;
        }
        Ok(value)
    }
}

/// Adaptive model of an unsigned integer below 2^63: the number of significant bits `nb` is
/// coded through a 6-level binary tree of contexts, the bit under the leading one with a
/// context per `nb`, the remaining `nb - 2` bits bypass.
#[derive(Debug, Clone)]
pub(crate) struct UIntModel {
    tree: [Bin; 64],
    second: [Bin; 64],
}

impl Default for UIntModel {
    fn default() -> Self {
        UIntModel {
            tree: [Bin::default(); 64],
            second: [Bin::default(); 64],
        }
    }
}

const UINT_TREE_DEPTH: u32 = 6;

impl UIntModel {
    #[inline]
    pub(crate) fn encode(&mut self, w: &mut Writer, value: u64) -> Result<(), EncodeError> {
        let nb = 64 - value.leading_zeros();
        // value < 2^63 holds for every caller (zigzagged 33-bit deltas, counts, indices).
        let nb = nb.min(63);
        let mut node = 1usize;
        for i in (0..UINT_TREE_DEPTH).rev() {
            let b = (nb >> i) & 1 == 1;
            w.bit(&mut self.tree[node], b)?;
            node = 2 * node + b as usize;
        }
        if nb >= 2 {
            let second = (value >> (nb - 2)) & 1 == 1;
            w.bit(&mut self.second[nb as usize], second)?;
            w.bypass(value, nb - 2)?;
        }
        Ok(())
    }

    /// Decodes a value of at most `max_bits` significant bits.
    #[inline]
    pub(crate) fn decode(
        &mut self,
        r: &mut Reader,
        max_bits: u32,
        field: &'static str,
    ) -> Result<u64, DecodeError> {
        let mut node = 1usize;
        for _ in 0..UINT_TREE_DEPTH {
            let b = r.bit(&mut self.tree[node])?;
            node = 2 * node + b as usize;
        }
        let nb = (node - 64) as u32;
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
                let second = r.bit(&mut self.second[nb as usize])? as u64;
                let rest = r.bypass(nb - 2)?;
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
    fn uint_and_bits_round_trip() {
        let values: Vec<u64> = (0..2000u64)
            .map(|i| (i * 2654435761) % (1 << (i % 40)))
            .chain([0, 1, 2, 3, (1 << 62) + 12345])
            .collect();
        let mut w = Writer::new("test", false);
        let mut m = UIntModel::default();
        let mut ctx = Bin::default();
        for (i, &v) in values.iter().enumerate() {
            m.encode(&mut w, v).unwrap();
            w.bit(&mut ctx, i % 3 == 0).unwrap();
            w.bypass(v & 0x1F_FFFF, 21).unwrap();
        }
        let bytes = w.finish().unwrap();
        let mut r = Reader::new(&bytes, "test", 0).unwrap();
        let mut m = UIntModel::default();
        let mut ctx = Bin::default();
        for (i, &v) in values.iter().enumerate() {
            assert_eq!(m.decode(&mut r, 63, "v").unwrap(), v);
            assert_eq!(r.bit(&mut ctx).unwrap(), i % 3 == 0);
            assert_eq!(r.bypass(21).unwrap(), v & 0x1F_FFFF);
        }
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
