//! Coordinates (keypoints, point positions) coded against a prediction.
//!
//! Lossless f32: the bit pattern is mapped to an order-preserving u32 (so nearby values have
//! nearby codes), its trailing zero count `s` is coded (integer-valued pixel coordinates have
//! many), then the part above bit `s` is coded as the difference to the prediction's.
//! Quantised: integers on a grid, coded as differences to the prediction.

use crate::entropy::{Bin, Reader, UIntModel, Writer, unzigzag, zigzag};
use crate::error::{DecodeError, DecodeErrorKind, EncodeError};

/// Order-preserving map of f32 bit patterns: `a < b` ⇒ `order(a) < order(b)` for non-NaN floats.
#[inline(always)]
pub(crate) fn order_bits(x: f32) -> u32 {
    let b = x.to_bits();
    if b & 0x8000_0000 != 0 {
        !b
    } else {
        b | 0x8000_0000
    }
}

#[inline(always)]
pub(crate) fn from_order_bits(m: u32) -> f32 {
    f32::from_bits(if m & 0x8000_0000 != 0 {
        m & 0x7FFF_FFFF
    } else {
        !m
    })
}

/// Value below 64 through a 6-level binary tree of contexts.
#[derive(Debug, Clone)]
pub(crate) struct SymbolTree {
    nodes: [Bin; 64],
}

impl Default for SymbolTree {
    fn default() -> Self {
        SymbolTree {
            nodes: [Bin::default(); 64],
        }
    }
}

impl SymbolTree {
    pub(crate) fn encode(&mut self, w: &mut Writer, v: u32) -> Result<(), EncodeError> {
        let mut node = 1usize;
        for i in (0..6).rev() {
            let b = (v >> i) & 1 == 1;
            w.bit(&mut self.nodes[node], b);
            node = 2 * node + b as usize;
        }
        Ok(())
    }

    pub(crate) fn decode(&mut self, r: &mut Reader<'_>) -> Result<u32, DecodeError> {
        let mut node = 1usize;
        for _ in 0..6 {
            let b = r.bit(&mut self.nodes[node]);
            node = 2 * node + b as usize;
        }
        Ok((node - 64) as u32)
    }
}

/// Contexts for one lossless f32 coordinate stream.
#[derive(Debug, Clone)]
pub(crate) struct FloatModel {
    trailing_zeros: SymbolTree,
    delta: UIntModel,
}

impl Default for FloatModel {
    fn default() -> Self {
        FloatModel {
            trailing_zeros: SymbolTree::default(),
            // Differences of f32 codes usually have well over 6 significant bits.
            delta: UIntModel::wide(),
        }
    }
}

impl FloatModel {
    pub(crate) fn encode(&mut self, w: &mut Writer, x: f32, pred: f32) -> Result<(), EncodeError> {
        let m = order_bits(x);
        let s = if m == 0 { 32 } else { m.trailing_zeros() };
        self.trailing_zeros.encode(w, s)?;
        if s < 32 {
            let v = ((m as u64) >> (s + 1)) as i64;
            let pv = ((order_bits(pred) as u64) >> (s + 1)) as i64;
            self.delta.encode(w, zigzag(v - pv))?;
        }
        Ok(())
    }

    pub(crate) fn decode(&mut self, r: &mut Reader<'_>, pred: f32) -> Result<f32, DecodeError> {
        let s = self.trailing_zeros.decode(r)?;
        if s > 32 {
            return Err(r.error(DecodeErrorKind::OutOfRange {
                field: "float trailing zeros",
                value: s as u64,
            }));
        }
        if s == 32 {
            return Ok(from_order_bits(0));
        }
        let pv = ((order_bits(pred) as u64) >> (s + 1)) as i64;
        let v = pv + unzigzag(self.delta.decode(r, 34, "float difference")?);
        if v < 0 || v >= 1i64 << (31 - s) {
            return Err(r.error(DecodeErrorKind::OutOfRange {
                field: "float value",
                value: v as u64,
            }));
        }
        let m = ((v as u64) << (s + 1)) as u32 | (1u32 << s);
        Ok(from_order_bits(m))
    }
}

/// Largest magnitude of a quantised value (grid index).
pub(crate) const QUANT_LIMIT: i64 = 1 << 31;

/// Contexts for one quantised coordinate stream.
#[derive(Debug, Clone, Default)]
pub(crate) struct QuantModel {
    delta: UIntModel,
}

impl QuantModel {
    pub(crate) fn encode(&mut self, w: &mut Writer, q: i64, pred: i64) -> Result<(), EncodeError> {
        self.delta.encode(w, zigzag(q - pred))
    }

    pub(crate) fn decode(&mut self, r: &mut Reader<'_>, pred: i64) -> Result<i64, DecodeError> {
        let q = pred + unzigzag(self.delta.decode(r, 34, "quantised difference")?);
        if q.abs() >= QUANT_LIMIT {
            return Err(r.error(DecodeErrorKind::OutOfRange {
                field: "quantised value",
                value: q.unsigned_abs(),
            }));
        }
        Ok(q)
    }
}

/// Grid index of `value` for `step`; fails outside ±2^31 steps or for non-finite values.
pub(crate) fn quantise(value: f64, step: f64, field: &'static str) -> Result<i64, EncodeError> {
    let q = (value / step).round();
    if !q.is_finite() || q.abs() >= QUANT_LIMIT as f64 {
        return Err(EncodeError::QuantisationRange { field, value, step });
    }
    Ok(q as i64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn order_bits_is_monotone_and_invertible() {
        let xs = [
            f32::NEG_INFINITY,
            -1e30,
            -1.5,
            -0.0,
            0.0,
            1e-40,
            0.5,
            345.0,
            1e30,
            f32::INFINITY,
        ];
        for w in xs.windows(2) {
            assert!(order_bits(w[0]) < order_bits(w[1]), "{:?}", w);
        }
        for x in xs {
            assert_eq!(from_order_bits(order_bits(x)).to_bits(), x.to_bits());
        }
        let nan = f32::from_bits(0xFFFF_FFFF);
        assert_eq!(order_bits(nan), 0);
        assert_eq!(from_order_bits(0).to_bits(), 0xFFFF_FFFF);
    }

    #[test]
    fn floats_round_trip_bit_exact() {
        let mut xs: Vec<f32> = (0..3000)
            .map(|i| ((i * 7919) % 640) as f32 * if i % 3 == 0 { 1.2 } else { 1.0 })
            .collect();
        xs.extend([
            0.0,
            -0.0,
            f32::MIN_POSITIVE,
            f32::MAX,
            f32::from_bits(0xFFFF_FFFF),
            f32::from_bits(0x7FC0_0001),
            f32::NEG_INFINITY,
            -3.25,
        ]);
        let mut w = Writer::new("t", false);
        let mut m = FloatModel::default();
        let mut pred = 0.0f32;
        for &x in &xs {
            m.encode(&mut w, x, pred).unwrap();
            pred = x;
        }
        let bytes = w.finish().unwrap();
        let mut r = Reader::new(&bytes, "t", 0).unwrap();
        let mut m = FloatModel::default();
        let mut pred = 0.0f32;
        for &x in &xs {
            let y = m.decode(&mut r, pred).unwrap();
            assert_eq!(y.to_bits(), x.to_bits());
            pred = y;
        }
    }

    #[test]
    fn quantise_rejects_out_of_range() {
        assert_eq!(quantise(1.26, 0.1, "x").unwrap(), 13);
        assert!(quantise(1e12, 1e-3, "x").is_err());
        assert!(quantise(f64::NAN, 1.0, "x").is_err());
    }
}
