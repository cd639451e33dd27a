//! The byte format of a DCT-codec frame (little-endian):
//!
//! | bytes | field |
//! |---|---|
//! | 4 | magic `EFDC` |
//! | 1 | format version ([`FORMAT_VERSION`]) |
//! | 2 + 2 | width, height (1..=[`MAX_SIDE`], at most [`MAX_PIXELS`] in all) |
//! | 2 | Q, the quantisation step (≥ 1) |
//! | 4 × 3 | keys K1, K2, K3 |
//! | 2 | n, the number of limited-data values (1..=[`MAX_LIMITED`]) |
//! | 2 × n | the limited data, `i16`, strictly increasing |
//! | 4 | payload length |
//! | 4 | CRC-32 of the payload |
//! | … | payload: zstd of the encoded values as zig-zag LEB128 varints |
//!
//! The number of encoded values is implied by the size (`ceil(blocks · 64 / 3)`), so a payload
//! that decompresses to more or fewer is refused.

use crate::DecodeError;
use crate::reduce::Keys;

pub const MAGIC: [u8; 4] = *b"EFDC";
pub const FORMAT_VERSION: u8 = 1;
/// Largest width or height; with [`MAX_PIXELS`] this bounds what a malformed header can make the
/// decoder allocate.
pub const MAX_SIDE: u16 = 8192;
/// Largest width × height (16 M pixels: a 4096 x 4096 frame).
pub const MAX_PIXELS: u32 = 1 << 24;
/// Limited data can hold at most every `i16`; 8-bit frames at Q >= 1 use at most ~4100.
pub const MAX_LIMITED: usize = 1 << 15;
/// Fixed part before the limited data.
pub const FIXED_HEADER: usize = 4 + 1 + 2 + 2 + 2 + 12 + 2;

/// Everything before the payload.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Header {
    pub width: u16,
    pub height: u16,
    pub q: u16,
    pub keys: Keys,
    pub limited: Vec<i16>,
}

impl Header {
    /// The number of 8x8 blocks (the frame padded up to multiples of 8).
    pub fn blocks(&self) -> usize {
        usize::from(self.width).div_ceil(8) * usize::from(self.height).div_ceil(8)
    }

    /// The number of encoded values the payload must hold.
    pub fn encoded_count(&self) -> usize {
        (self.blocks() * 64).div_ceil(3)
    }
}

pub fn write(header: &Header, payload: &[u8], out: &mut Vec<u8>) {
    out.extend_from_slice(&MAGIC);
    out.push(FORMAT_VERSION);
    out.extend_from_slice(&header.width.to_le_bytes());
    out.extend_from_slice(&header.height.to_le_bytes());
    out.extend_from_slice(&header.q.to_le_bytes());
    for key in [header.keys.k1, header.keys.k2, header.keys.k3] {
        out.extend_from_slice(&key.to_le_bytes());
    }
    out.extend_from_slice(&(header.limited.len() as u16).to_le_bytes());
    for value in &header.limited {
        out.extend_from_slice(&value.to_le_bytes());
    }
    out.extend_from_slice(&(payload.len() as u32).to_le_bytes());
    out.extend_from_slice(&crc32fast::hash(payload).to_le_bytes());
    out.extend_from_slice(payload);
}

/// A cursor that refuses to read past the end.
struct Reader<'a> {
    bytes: &'a [u8],
    at: usize,
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize, what: &'static str) -> Result<&'a [u8], DecodeError> {
        let end = self
            .at
            .checked_add(n)
            .filter(|&end| end <= self.bytes.len());
        let Some(end) = end else {
            return Err(DecodeError::Truncated {
                what,
                needed: self.at.saturating_add(n),
                len: self.bytes.len(),
            });
        };
        let slice = &self.bytes[self.at..end];
        self.at = end;
        Ok(slice)
    }

    fn array<const K: usize>(&mut self, what: &'static str) -> Result<[u8; K], DecodeError> {
        let mut out = [0u8; K];
        out.copy_from_slice(self.take(K, what)?);
        Ok(out)
    }

    fn u16(&mut self, what: &'static str) -> Result<u16, DecodeError> {
        Ok(u16::from_le_bytes(self.array(what)?))
    }

    fn u32(&mut self, what: &'static str) -> Result<u32, DecodeError> {
        Ok(u32::from_le_bytes(self.array(what)?))
    }
}

/// Parses and checks the header; returns it and the (checksummed) payload.
pub fn read(bytes: &[u8]) -> Result<(Header, &[u8]), DecodeError> {
    let mut r = Reader { bytes, at: 0 };
    let magic = r.array::<4>("magic")?;
    if magic != MAGIC {
        return Err(DecodeError::BadMagic { found: magic });
    }
    let [version] = r.array::<1>("version")?;
    if version != FORMAT_VERSION {
        return Err(DecodeError::UnsupportedVersion(version));
    }
    let width = r.u16("width")?;
    let height = r.u16("height")?;
    if !(1..=MAX_SIDE).contains(&width)
        || !(1..=MAX_SIDE).contains(&height)
        || u32::from(width) * u32::from(height) > MAX_PIXELS
    {
        return Err(DecodeError::BadSize { width, height });
    }
    let q = r.u16("Q")?;
    if q == 0 {
        return Err(DecodeError::ZeroQ);
    }
    let keys = Keys {
        k1: r.u32("key K1")?,
        k2: r.u32("key K2")?,
        k3: r.u32("key K3")?,
    };
    let count = usize::from(r.u16("limited-data count")?);
    if count == 0 || count > MAX_LIMITED {
        return Err(DecodeError::BadLimitedData("count outside 1..=32768"));
    }
    let raw = r.take(2 * count, "limited data")?;
    let limited: Vec<i16> = raw
        .chunks_exact(2)
        .map(|pair| i16::from_le_bytes([pair[0], pair[1]]))
        .collect();
    if limited.windows(2).any(|w| w[0] >= w[1]) {
        return Err(DecodeError::BadLimitedData("not strictly increasing"));
    }
    let (min, max) = (i64::from(limited[0]), i64::from(limited[count - 1]));
    if !keys.unique_over(min, max) {
        return Err(DecodeError::BadKeys {
            k1: keys.k1,
            k2: keys.k2,
            k3: keys.k3,
            span: (max - min) as u64,
        });
    }
    let payload_len = r.u32("payload length")? as usize;
    let crc = r.u32("payload checksum")?;
    let payload = r.take(payload_len, "payload")?;
    if r.at != bytes.len() {
        return Err(DecodeError::TrailingBytes(bytes.len() - r.at));
    }
    let found = crc32fast::hash(payload);
    if found != crc {
        return Err(DecodeError::Checksum {
            expected: crc,
            found,
        });
    }
    Ok((
        Header {
            width,
            height,
            q,
            keys,
            limited,
        },
        payload,
    ))
}

/// Zig-zag LEB128 varints of `values`.
pub fn write_varints(values: &[i64], out: &mut Vec<u8>) {
    for &value in values {
        let mut v = ((value << 1) ^ (value >> 63)) as u64;
        while v >= 0x80 {
            out.push((v as u8) | 0x80);
            v >>= 7;
        }
        out.push(v as u8);
    }
}

/// Exactly `count` varints from `bytes`, nothing left over.
pub fn read_varints(bytes: &[u8], count: usize) -> Result<Vec<i64>, DecodeError> {
    let mut values = Vec::with_capacity(count.min(bytes.len()));
    let mut at = 0;
    while at < bytes.len() {
        let start = at;
        let mut v: u64 = 0;
        let mut shift = 0u32;
        loop {
            let Some(&byte) = bytes.get(at) else {
                return Err(DecodeError::BadVarint { offset: start });
            };
            at += 1;
            if shift > 63 || (shift == 63 && byte > 1) {
                return Err(DecodeError::BadVarint { offset: start });
            }
            v |= u64::from(byte & 0x7f) << shift;
            if byte & 0x80 == 0 {
                break;
            }
            shift += 7;
        }
        if values.len() == count {
            return Err(DecodeError::CountMismatch {
                expected: count,
                found: count + 1,
            });
        }
        values.push(((v >> 1) as i64) ^ -((v & 1) as i64));
    }
    if values.len() != count {
        return Err(DecodeError::CountMismatch {
            expected: count,
            found: values.len(),
        });
    }
    Ok(values)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn varints_round_trip_extremes() {
        let values = [0, 1, -1, 63, -64, 1 << 40, -(1 << 40), i64::MAX, i64::MIN];
        let mut bytes = Vec::new();
        write_varints(&values, &mut bytes);
        assert_eq!(read_varints(&bytes, values.len()).expect("reads"), values);
        assert!(matches!(
            read_varints(&bytes, values.len() - 1),
            Err(DecodeError::CountMismatch { .. })
        ));
        assert!(matches!(
            read_varints(&bytes[..bytes.len() - 1], values.len()),
            Err(DecodeError::BadVarint { .. })
        ));
        // 11 continuation bytes: longer than any u64.
        assert!(matches!(
            read_varints(&[0xff; 11], 1),
            Err(DecodeError::BadVarint { .. })
        ));
    }
}
