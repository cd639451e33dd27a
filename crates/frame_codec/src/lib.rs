//! The frame codec of *Adaptive ORB parameters and frame encoding for edge-based VSLAM*
//! (`../shared/papers/adaptive-orb-and-frame-codec.txt`, §3), and JPEG as its baseline.
//!
//! DCT codec ([`encode_dct`], [`decode_dct`]):
//! 1. the grey frame, level-shifted by −128 and padded to multiples of 8 by repeating its last
//!    row and column, is cut into 8x8 blocks and each goes through the orthonormal DCT ([`dct`]);
//! 2. every coefficient is divided by Q and rounded (one step for all 64 frequencies: the paper
//!    says "quantisation by Q" and gives no matrix);
//! 3. the coefficients, taken frequency by frequency (every block's DC, then every block's
//!    first zig-zag AC, …), are reduced three to one with three random keys ([`reduce`]); the
//!    distinct coefficient values (the "limited data") go into the header so the decoder can
//!    find the three values again by binary search;
//! 4. the reduced values are written as zig-zag varints and compressed with zstd ([`mod@format`]).
//!
//! Step 4 is ours: the paper gives byte counts but not how its values become bytes, and the
//! 3 → 1 reduction alone does not save bits (a value of three coefficients spans about the cube
//! of one coefficient's range). [`DctEncoded::fixed_width_bytes`] is the size without it.
//!
//! Decoding refuses any truncated or malformed input with a [`DecodeError`] and never panics.
//! [`Codec`] is `dct:Q` or `jpeg:QUALITY` for command lines; [`metrics`] has PSNR and SSIM.

pub mod dct;
pub mod format;
pub mod metrics;
pub mod reduce;

use std::io::Read;
use std::str::FromStr;
use std::time::{Duration, Instant};

use image::GrayImage;

use crate::dct::{N, ZIGZAG};
use crate::format::Header;
use crate::reduce::Keys;

/// Why a byte stream is not a frame.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum DecodeError {
    #[error("truncated: the {what} needs {needed} bytes but the input has {len}")]
    Truncated {
        what: &'static str,
        needed: usize,
        len: usize,
    },
    #[error("not a DCT-codec frame (magic {found:02x?})")]
    BadMagic { found: [u8; 4] },
    #[error("format version {0}, this decoder reads {v}", v = format::FORMAT_VERSION)]
    UnsupportedVersion(u8),
    #[error("frame size {width}x{height} is outside what the format allows")]
    BadSize { width: u16, height: u16 },
    #[error("Q is 0")]
    ZeroQ,
    #[error("limited data: {0}")]
    BadLimitedData(&'static str),
    #[error("keys {k1}, {k2}, {k3} do not decode uniquely over a value span of {span}")]
    BadKeys {
        k1: u32,
        k2: u32,
        k3: u32,
        span: u64,
    },
    #[error("{0} bytes after the payload")]
    TrailingBytes(usize),
    #[error("payload checksum {found:08x}, the header says {expected:08x}")]
    Checksum { expected: u32, found: u32 },
    #[error("payload does not decompress: {0}")]
    Payload(String),
    #[error("bad varint at payload byte {offset}")]
    BadVarint { offset: usize },
    #[error("{found} encoded values where the frame size needs {expected}")]
    CountMismatch { expected: usize, found: usize },
    #[error("encoded value {value} (number {index}) is no sum of three limited-data values")]
    NoTriple { index: usize, value: i64 },
}

/// Why a frame cannot be encoded.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum EncodeError {
    #[error("Q must be at least 1")]
    ZeroQ,
    #[error("frame {width}x{height}: the format takes 1..={max} per side, {pixels} pixels in all", max = format::MAX_SIDE, pixels = format::MAX_PIXELS)]
    BadSize { width: u32, height: u32 },
    #[error("no keys fit a coefficient span of {0}")]
    NoKeys(u32),
    #[error("zstd: {0}")]
    Compress(String),
}

/// Any codec's failure.
#[derive(Debug, thiserror::Error)]
pub enum CodecError {
    #[error("DCT codec: {0}")]
    Encode(#[from] EncodeError),
    #[error("DCT codec: {0}")]
    Decode(#[from] DecodeError),
    #[error("JPEG: {0}")]
    Jpeg(#[from] image::ImageError),
}

/// The seed of the keys when the caller gives none (the keys travel in the header, so any seed
/// decodes).
pub const DEFAULT_KEY_SEED: u64 = 0x5EED_F4A3_C0DE_2025;

/// zstd level of the payload (3: zstd's default; higher levels bought < 3 % on KITTI frames and
/// cost several times the time).
pub const ZSTD_LEVEL: i32 = 3;

/// A DCT-codec frame and what went into it.
#[derive(Debug, Clone)]
pub struct DctEncoded {
    pub bytes: Vec<u8>,
    /// Reduced values (a third of the coefficients, rounded up).
    pub encoded_values: usize,
    /// Distinct quantised coefficient values (the header's limited data).
    pub limited_values: usize,
    /// The size if each reduced value were stored in the fewest whole bytes its range needs,
    /// with the same header: what the 3 → 1 reduction gives without an entropy coder.
    pub fixed_width_bytes: usize,
}

/// Encodes `image` with quantisation step `q` and keys from [`DEFAULT_KEY_SEED`].
pub fn encode_dct(image: &GrayImage, q: u16) -> Result<DctEncoded, EncodeError> {
    encode_dct_with_seed(image, q, DEFAULT_KEY_SEED)
}

/// The quantised coefficients of `image`, frequency-major (see the crate docs), padded with
/// zeros to a multiple of 3.
fn quantised_coefficients(image: &GrayImage, q: u16) -> Vec<i16> {
    let (w, h) = (image.width() as usize, image.height() as usize);
    let (bw, bh) = (w.div_ceil(N), h.div_ceil(N));
    let blocks = bw * bh;
    let pixels = image.as_raw();
    let step = f32::from(q);
    let mut coefficients = vec![0i16; (blocks * 64).div_ceil(3) * 3];
    let mut block = [[0.0f32; N]; N];
    for by in 0..bh {
        for bx in 0..bw {
            for (dy, row) in block.iter_mut().enumerate() {
                let y = (by * N + dy).min(h - 1);
                for (dx, value) in row.iter_mut().enumerate() {
                    let x = (bx * N + dx).min(w - 1);
                    *value = f32::from(pixels[y * w + x]) - 128.0;
                }
            }
            dct::forward(&mut block);
            let b = by * bw + bx;
            for (k, &(u, v)) in ZIGZAG.iter().enumerate() {
                // |coefficient| <= 1024 for 8-bit input, so the rounded quotient fits i16.
                coefficients[k * blocks + b] =
                    (block[u as usize][v as usize] / step).round() as i16;
            }
        }
    }
    coefficients
}

/// [`encode_dct`] with keys drawn from `seed`.
pub fn encode_dct_with_seed(
    image: &GrayImage,
    q: u16,
    seed: u64,
) -> Result<DctEncoded, EncodeError> {
    if q == 0 {
        return Err(EncodeError::ZeroQ);
    }
    let (width, height) = image.dimensions();
    let side = |s: u32| (1..=u32::from(format::MAX_SIDE)).contains(&s);
    if !side(width) || !side(height) || width * height > format::MAX_PIXELS {
        return Err(EncodeError::BadSize { width, height });
    }
    let coefficients = quantised_coefficients(image, q);
    let mut limited = coefficients.clone();
    limited.sort_unstable();
    limited.dedup();
    // Not empty: the image has at least one block.
    let span = (limited[limited.len() - 1] as i32 - limited[0] as i32) as u32;
    let keys = Keys::random(seed, span).ok_or(EncodeError::NoKeys(span))?;
    let encoded = reduce::reduce(&coefficients, &keys);
    let mut varints = Vec::with_capacity(encoded.len() * 2);
    format::write_varints(&encoded, &mut varints);
    let payload = zstd::bulk::compress(&varints, ZSTD_LEVEL)
        .map_err(|e| EncodeError::Compress(e.to_string()))?;
    let header = Header {
        width: width as u16,
        height: height as u16,
        q,
        keys,
        limited,
    };
    let mut bytes = Vec::with_capacity(payload.len() + 64 + 2 * header.limited.len());
    format::write(&header, &payload, &mut bytes);
    let (lo, hi) = encoded
        .iter()
        .fold((0i64, 0i64), |(lo, hi), &v| (lo.min(v), hi.max(v)));
    let range_bits = 64 - ((hi - lo) as u64).leading_zeros() as usize;
    let fixed_width_bytes = bytes.len() - payload.len() + encoded.len() * range_bits.div_ceil(8);
    Ok(DctEncoded {
        encoded_values: encoded.len(),
        limited_values: header.limited.len(),
        fixed_width_bytes,
        bytes,
    })
}

/// Decodes a DCT-codec frame.
pub fn decode_dct(bytes: &[u8]) -> Result<GrayImage, DecodeError> {
    let (header, payload) = format::read(bytes)?;
    let count = header.encoded_count();
    // At most 10 bytes a varint; read through a limit so a small malformed payload cannot make
    // a large allocation.
    let limit = count * 10;
    let mut varints = Vec::new();
    let decoder = zstd::stream::read::Decoder::new(payload)
        .map_err(|e| DecodeError::Payload(e.to_string()))?;
    decoder
        .take(limit as u64 + 1)
        .read_to_end(&mut varints)
        .map_err(|e| DecodeError::Payload(e.to_string()))?;
    if varints.len() > limit {
        return Err(DecodeError::Payload(format!(
            "decompresses to more than the {limit} bytes {count} values can take"
        )));
    }
    let encoded = format::read_varints(&varints, count)?;
    let mut coefficients = Vec::new();
    reduce::restore(&encoded, &header.limited, &header.keys, &mut coefficients)?;

    let (w, h) = (usize::from(header.width), usize::from(header.height));
    let (bw, bh) = (w.div_ceil(N), h.div_ceil(N));
    let blocks = bw * bh;
    let step = f32::from(header.q);
    let mut pixels = vec![0u8; w * h];
    let mut block = [[0.0f32; N]; N];
    for by in 0..bh {
        for bx in 0..bw {
            let b = by * bw + bx;
            for (k, &(u, v)) in ZIGZAG.iter().enumerate() {
                block[u as usize][v as usize] = f32::from(coefficients[k * blocks + b]) * step;
            }
            dct::inverse(&mut block);
            for (dy, row) in block.iter().enumerate() {
                let y = by * N + dy;
                if y >= h {
                    break;
                }
                for (dx, &value) in row.iter().enumerate() {
                    let x = bx * N + dx;
                    if x >= w {
                        break;
                    }
                    pixels[y * w + x] = (value + 128.0).round().clamp(0.0, 255.0) as u8;
                }
            }
        }
    }
    // The buffer is exactly w x h.
    GrayImage::from_raw(header.width.into(), header.height.into(), pixels).ok_or(
        DecodeError::BadSize {
            width: header.width,
            height: header.height,
        },
    )
}

/// Baseline JPEG of a grey frame (the `image` crate's encoder), quality 1..=100.
pub fn encode_jpeg(image: &GrayImage, quality: u8) -> Result<Vec<u8>, image::ImageError> {
    let mut bytes = Vec::new();
    let encoder = image::codecs::jpeg::JpegEncoder::new_with_quality(&mut bytes, quality);
    image.write_with_encoder(encoder)?;
    Ok(bytes)
}

/// Decodes a JPEG to 8-bit grey.
pub fn decode_jpeg(bytes: &[u8]) -> Result<GrayImage, image::ImageError> {
    Ok(image::load_from_memory_with_format(bytes, image::ImageFormat::Jpeg)?.into_luma8())
}

/// A codec and its setting, as `dct:Q` (Q >= 1, the quantisation step) or `jpeg:QUALITY`
/// (1..=100; higher is better, unlike Q).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Codec {
    Dct { q: u16 },
    Jpeg { quality: u8 },
}

impl FromStr for Codec {
    type Err = String;

    fn from_str(text: &str) -> Result<Self, String> {
        let (kind, value) = text
            .split_once(':')
            .ok_or_else(|| format!("`{text}`: expected dct:Q or jpeg:QUALITY"))?;
        match kind {
            "dct" => match value.parse::<u16>() {
                Ok(q) if q >= 1 => Ok(Codec::Dct { q }),
                _ => Err(format!("`{text}`: Q must be an integer in 1..=65535")),
            },
            "jpeg" => match value.parse::<u8>() {
                Ok(quality) if (1..=100).contains(&quality) => Ok(Codec::Jpeg { quality }),
                _ => Err(format!(
                    "`{text}`: JPEG quality must be an integer in 1..=100"
                )),
            },
            _ => Err(format!("`{text}`: unknown codec `{kind}` (dct, jpeg)")),
        }
    }
}

impl std::fmt::Display for Codec {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Codec::Dct { q } => write!(f, "dct:{q}"),
            Codec::Jpeg { quality } => write!(f, "jpeg:{quality}"),
        }
    }
}

/// One frame through a codec and back.
#[derive(Debug, Clone)]
pub struct RoundTrip {
    pub decoded: GrayImage,
    pub bytes: usize,
    pub encode_time: Duration,
    pub decode_time: Duration,
}

impl Codec {
    pub fn encode(&self, image: &GrayImage) -> Result<Vec<u8>, CodecError> {
        Ok(match *self {
            Codec::Dct { q } => encode_dct(image, q)?.bytes,
            Codec::Jpeg { quality } => encode_jpeg(image, quality)?,
        })
    }

    pub fn decode(&self, bytes: &[u8]) -> Result<GrayImage, CodecError> {
        Ok(match self {
            Codec::Dct { .. } => decode_dct(bytes)?,
            Codec::Jpeg { .. } => decode_jpeg(bytes)?,
        })
    }

    /// Encodes, decodes, and times both.
    pub fn round_trip(&self, image: &GrayImage) -> Result<RoundTrip, CodecError> {
        let start = Instant::now();
        let bytes = self.encode(image)?;
        let encode_time = start.elapsed();
        let start = Instant::now();
        let decoded = self.decode(&bytes)?;
        let decode_time = start.elapsed();
        Ok(RoundTrip {
            decoded,
            bytes: bytes.len(),
            encode_time,
            decode_time,
        })
    }
}

#[cfg(test)]
mod tests;
