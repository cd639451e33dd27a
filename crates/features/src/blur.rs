//! The 7x7, sigma 2 Gaussian that ORB applies before the binary tests (as OpenCV's and
//! ORB-SLAM's ORB do), separable, in 8-bit fixed point, reflect-101 borders.

use crate::image::{GrayImage, GrayView};
use crate::simd::dispatch;

/// Kernel radius: 7 taps, as in OpenCV's ORB (`GaussianBlur(img, Size(7, 7), 2, 2)`).
pub const BLUR_RADIUS: usize = 3;
/// Sigma of ORB's pre-smoothing.
pub const BLUR_SIGMA: f64 = 2.0;
const WEIGHT_BITS: u32 = 8;

/// Integer weights (sum 2^8) of the 7-tap Gaussian, centre last: `[w3, w2, w1, w0]` with w0 the
/// centre. Rounded, with the centre absorbing the rounding error so that the sum is exact.
fn kernel() -> [u32; BLUR_RADIUS + 1] {
    let raw: Vec<f64> = (0..=BLUR_RADIUS)
        .map(|i| (-((i * i) as f64) / (2.0 * BLUR_SIGMA * BLUR_SIGMA)).exp())
        .collect();
    let sum: f64 = raw[0] + 2.0 * raw[1..].iter().sum::<f64>();
    let one = (1u32 << WEIGHT_BITS) as f64;
    let mut w = [0u32; BLUR_RADIUS + 1];
    let mut outer = 0;
    for i in 1..=BLUR_RADIUS {
        w[BLUR_RADIUS - i] = (raw[i] / sum * one).round() as u32;
        outer += 2 * w[BLUR_RADIUS - i];
    }
    w[BLUR_RADIUS] = (1 << WEIGHT_BITS) - outer;
    w
}

/// Reflect-101 index (…, 2, 1, 0, 1, 2, …) for `i` in `-(n-1)..2n-1`.
#[inline]
fn reflect(i: isize, n: usize) -> usize {
    let n = n as isize;
    let r = if i < 0 {
        -i
    } else if i >= n {
        2 * n - 2 - i
    } else {
        i
    };
    r.clamp(0, n - 1) as usize
}

#[inline(always)]
fn horizontal_generic(src: &[u8], k: &[u32; 4], out: &mut [u16]) {
    let n = src.len();
    let [w3, w2, w1, w0] = k.map(|v| v as u16);
    let edge = |x: usize| -> u16 {
        let at = |d: isize| src[reflect(x as isize + d, n)] as u16;
        w3 * (at(-3) + at(3)) + w2 * (at(-2) + at(2)) + w1 * (at(-1) + at(1)) + w0 * at(0)
    };
    if n <= 2 * BLUR_RADIUS {
        for (x, o) in out.iter_mut().enumerate() {
            *o = edge(x);
        }
        return;
    }
    for x in 0..BLUR_RADIUS {
        out[x] = edge(x);
        out[n - 1 - x] = edge(n - 1 - x);
    }
    let inner = n - 2 * BLUR_RADIUS;
    let (a, b, c, d, e, f, g) = (
        &src[0..inner],
        &src[1..1 + inner],
        &src[2..2 + inner],
        &src[3..3 + inner],
        &src[4..4 + inner],
        &src[5..5 + inner],
        &src[6..6 + inner],
    );
    let o = &mut out[BLUR_RADIUS..BLUR_RADIUS + inner];
    for i in 0..inner {
        o[i] = w3 * (a[i] as u16 + g[i] as u16)
            + w2 * (b[i] as u16 + f[i] as u16)
            + w1 * (c[i] as u16 + e[i] as u16)
            + w0 * d[i] as u16;
    }
}

#[inline]
fn vertical_generic(rows: [&[u16]; 7], k: &[u32; 4], out: &mut [u8]) {
    // Each term is (h * w) >> 8 in 16 bits (a "multiply high" by w << 8, which vectorises to
    // vpmulhuw): it drops < 1/256 grey level per tap, 3x cheaper than 32-bit accumulation.
    // Weights <= 2^8, so w << 8 fits 16 bits.
    let [w3, w2, w1, w0] = [k[0], k[1], k[2], k[3]].map(|v| (v << 8).min(u16::MAX as u32) as u16);
    let n = out.len();
    let [r0, r1, r2, r3, r4, r5, r6] = [
        rows[0], rows[1], rows[2], rows[3], rows[4], rows[5], rows[6],
    ]
    .map(|r| &r[..n]);
    let mulhi = |a: u16, w: u16| ((a as u32 * w as u32) >> 16) as u16;
    for i in 0..n {
        let s = mulhi(r0[i], w3)
            + mulhi(r6[i], w3)
            + mulhi(r1[i], w2)
            + mulhi(r5[i], w2)
            + mulhi(r2[i], w1)
            + mulhi(r4[i], w1)
            + mulhi(r3[i], w0);
        out[i] = ((s + (1 << (WEIGHT_BITS - 1))) >> WEIGHT_BITS) as u8;
    }
}

dispatch!(pub(crate) fn horizontal(src: &[u8], k: &[u32; 4], out: &mut [u16]) => horizontal_generic);
/// Vertical pass: AVX2 intrinsics on x86-64 (LLVM kept the portable form in 32-bit lanes,
/// measured at a seventh of the extraction), the portable form elsewhere.
fn vertical(rows: [&[u16]; 7], k: &[u32; 4], out: &mut [u8]) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: AVX2 was detected.
            let done = unsafe { vertical_avx2(rows, k, out) };
            let rest: [&[u16]; 7] = [
                rows[0], rows[1], rows[2], rows[3], rows[4], rows[5], rows[6],
            ]
            .map(|r| &r[done..]);
            vertical_generic(rest, k, &mut out[done..]);
            return;
        }
    }
    vertical_generic(rows, k, out)
}

/// Blurs the first multiple of 16 pixels of the row; returns how many it did.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn vertical_avx2(rows: [&[u16]; 7], k: &[u32; 4], out: &mut [u8]) -> usize {
    use std::arch::x86_64::*;
    let n = rows
        .iter()
        .map(|r| r.len())
        .min()
        .unwrap_or(0)
        .min(out.len());
    let done = n / 16 * 16;
    let w = |v: u32| _mm256_set1_epi16((v << 8).min(u16::MAX as u32) as u16 as i16);
    // black_box: with known weights LLVM rewrote the 16-bit multiply-high as 32-bit multiplies
    // (half the lanes per instruction; seen in perf annotate).
    let (w3, w2, w1, w0) = std::hint::black_box((w(k[0]), w(k[1]), w(k[2]), w(k[3])));
    let half = _mm256_set1_epi16(1 << (WEIGHT_BITS - 1));
    let mut i = 0;
    while i < done {
        // SAFETY: i + 16 <= n <= every row's and out's length.
        unsafe {
            let ld = |r: &[u16]| _mm256_loadu_si256(r.as_ptr().add(i) as *const __m256i);
            let mut s = _mm256_mulhi_epu16(ld(rows[0]), w3);
            s = _mm256_add_epi16(s, _mm256_mulhi_epu16(ld(rows[6]), w3));
            s = _mm256_add_epi16(s, _mm256_mulhi_epu16(ld(rows[1]), w2));
            s = _mm256_add_epi16(s, _mm256_mulhi_epu16(ld(rows[5]), w2));
            s = _mm256_add_epi16(s, _mm256_mulhi_epu16(ld(rows[2]), w1));
            s = _mm256_add_epi16(s, _mm256_mulhi_epu16(ld(rows[4]), w1));
            s = _mm256_add_epi16(s, _mm256_mulhi_epu16(ld(rows[3]), w0));
            let r = _mm256_srli_epi16(_mm256_add_epi16(s, half), WEIGHT_BITS as i32);
            let packed = _mm256_packus_epi16(r, r);
            let ordered = _mm256_permute4x64_epi64(packed, 0b11_01_10_00);
            _mm_storeu_si128(
                out.as_mut_ptr().add(i) as *mut __m128i,
                _mm256_castsi256_si128(ordered),
            );
        }
        i += 16;
    }
    done
}

/// Blurs `src` into `dst` (resized to match) with ORB's 7x7 Gaussian.
pub fn gaussian_blur_7x7(src: GrayView<'_>, dst: &mut GrayImage) {
    let (w, h) = (src.width(), src.height());
    dst.reshape(w, h);
    let k = kernel();
    // Ring of horizontally filtered rows, indexed by source row modulo 8.
    let mut ring: Vec<Vec<u16>> = (0..8).map(|_| vec![0u16; w]).collect();
    let mut filled = [usize::MAX; 8];
    for y in 0..h {
        let mut idx = [0usize; 7];
        for (j, slot) in idx.iter_mut().enumerate() {
            let sy = reflect(y as isize + j as isize - BLUR_RADIUS as isize, h);
            let s = sy % 8;
            if filled[s] != sy {
                horizontal(src.row(sy), &k, &mut ring[s]);
                filled[s] = sy;
            }
            *slot = s;
        }
        let rows = idx.map(|s| ring[s].as_slice());
        vertical(rows, &k, &mut dst.data[y * w..(y + 1) * w]);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kernel_sums_to_one_and_is_bell_shaped() {
        let k = kernel();
        assert_eq!(k[3] + 2 * (k[0] + k[1] + k[2]), 256);
        assert!(k[0] < k[1] && k[1] < k[2] && k[2] < k[3]);
    }

    #[test]
    fn blur_of_impulse_is_the_kernel_outer_product() {
        let (w, h) = (20, 16);
        let mut data = vec![0u8; w * h];
        data[8 * w + 10] = 255;
        let src = GrayImage::from_vec(data, w, h).unwrap();
        let mut dst = GrayImage::default();
        gaussian_blur_7x7(src.view(), &mut dst);
        let k = kernel();
        let tap = |d: i32| k[3 - d.unsigned_abs() as usize] as f64 / 256.0;
        for dy in -4i32..=4 {
            for dx in -4i32..=4 {
                // Exact up to the vertical pass's truncation (< 7/256) and the final rounding.
                let expected = if dx.abs() <= 3 && dy.abs() <= 3 {
                    255.0 * tap(dx) * tap(dy)
                } else {
                    0.0
                };
                let got = dst.as_slice()[(8 + dy) as usize * w + (10 + dx) as usize] as f64;
                assert!(
                    (got - expected).abs() <= 0.5 + 7.0 / 256.0,
                    "({dx},{dy}) {got} vs {expected}"
                );
            }
        }
    }

    #[test]
    fn reflect_101_border() {
        assert_eq!(reflect(-1, 5), 1);
        assert_eq!(reflect(-3, 5), 3);
        assert_eq!(reflect(5, 5), 3);
        assert_eq!(reflect(6, 5), 2);
        assert_eq!(reflect(2, 5), 2);
    }
}
