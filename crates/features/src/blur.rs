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

/// Horizontal pass over a row segment that carries its own 3-pixel halo on each side:
/// `out[i]` is the 7-tap sum of `src[i..i + 7]` (`src.len() == out.len() + 6`).
#[inline(always)]
fn horizontal_generic(src: &[u8], k: &[u32; 4], out: &mut [u16]) {
    let inner = out.len().min(src.len().saturating_sub(2 * BLUR_RADIUS));
    let [w3, w2, w1, w0] = k.map(|v| v as u16);
    let (a, b, c, d, e, f, g) = (
        &src[0..inner],
        &src[1..1 + inner],
        &src[2..2 + inner],
        &src[3..3 + inner],
        &src[4..4 + inner],
        &src[5..5 + inner],
        &src[6..6 + inner],
    );
    let o = &mut out[..inner];
    for i in 0..inner {
        o[i] = w3 * (a[i] as u16 + g[i] as u16)
            + w2 * (b[i] as u16 + f[i] as u16)
            + w1 * (c[i] as u16 + e[i] as u16)
            + w0 * d[i] as u16;
    }
}

/// Vertical-pass weights as 16-bit multiply-high factors `[w3, w2, w1, w0] << 8`: each term is
/// (h · w) >> 8 in 16 bits (vpmulhuw), which drops < 1/256 grey level per tap and is 3x cheaper
/// than 32-bit accumulation; weights <= 2^8, so w << 8 fits 16 bits. (Averaging the symmetric
/// row pairs first saves 3 multiplies per pixel, but its different rounding moved a fraction of
/// a percent of descriptor bits and with them the KITTI 06 ATE from 0.054 to 0.101 m.)
fn vertical_weights(k: &[u32; 4]) -> [u16; 4] {
    let f = |v: u32| (v << 8).min(u16::MAX as u32) as u16;
    [f(k[0]), f(k[1]), f(k[2]), f(k[3])]
}

#[inline]
fn vertical_generic(rows: [&[u16]; 7], k: &[u32; 4], out: &mut [u8]) {
    let [w3, w2, w1, w0] = vertical_weights(k);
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
            let n = out.len();
            if done < n && done >= 16 && rows.iter().all(|r| r.len() >= n) {
                // The tail as a block overlapping the last one (same values rewritten).
                let tail: [&[u16]; 7] = rows.map(|r| &r[n - 16..n]);
                // SAFETY: AVX2 was detected.
                unsafe { vertical_avx2(tail, k, &mut out[n - 16..]) };
                return;
            }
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
    let w = |v: u16| _mm256_set1_epi16(v as i16);
    let [k3, k2, k1, k0] = vertical_weights(k);
    // black_box: with known weights LLVM rewrote the 16-bit multiply-high as 32-bit multiplies
    // (half the lanes per instruction; seen in perf annotate).
    let (w3, w2, w1, w0) = std::hint::black_box((w(k3), w(k2), w(k1), w(k0)));
    let half = _mm256_set1_epi16(1 << (WEIGHT_BITS - 1));
    let mut i = 0;
    while i < done {
        // SAFETY: i + 16 <= n <= every row's and out's length.
        unsafe {
            let ld = |r: &[u16]| _mm256_loadu_si256(r.as_ptr().add(i) as *const __m256i);
            let term = |r: &[u16], w| _mm256_mulhi_epu16(ld(r), w);
            let mut s = term(rows[0], w3);
            s = _mm256_add_epi16(s, term(rows[6], w3));
            s = _mm256_add_epi16(s, term(rows[1], w2));
            s = _mm256_add_epi16(s, term(rows[5], w2));
            s = _mm256_add_epi16(s, term(rows[2], w1));
            s = _mm256_add_epi16(s, term(rows[4], w1));
            s = _mm256_add_epi16(s, term(rows[3], w0));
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

/// Width in pixels of the column tiles of a [`BlurMask`].
pub const BLUR_TILE: usize = 16;

/// Which `BLUR_TILE`-pixel column tiles of each row of a blurred image are needed. The
/// extractor blurs only around the candidates it describes: on ICL-NUIM's 640x480 levels those
/// neighbourhoods cover ~60 % of the tiles, and the blur was the largest single cost of
/// extraction (≈ 30 % of it, perf).
#[derive(Clone, Debug, Default)]
pub struct BlurMask {
    width: usize,
    height: usize,
    words_per_row: usize,
    bits: Vec<u64>,
}

impl BlurMask {
    /// An empty mask (nothing needed) for a `width` x `height` image, reusing the allocation.
    pub fn reset(&mut self, width: usize, height: usize) {
        self.width = width;
        self.height = height;
        self.words_per_row = width.div_ceil(BLUR_TILE).div_ceil(64);
        self.bits.clear();
        self.bits.resize(self.words_per_row * height, 0);
    }

    /// A mask of every pixel of a `width` x `height` image.
    pub fn full(width: usize, height: usize) -> Self {
        let mut m = Self::default();
        m.reset(width, height);
        let tiles = width.div_ceil(BLUR_TILE);
        for row in m.bits.chunks_exact_mut(m.words_per_row.max(1)) {
            for (i, word) in row.iter_mut().enumerate() {
                let n = tiles.saturating_sub(64 * i).min(64);
                *word = if n == 64 { u64::MAX } else { (1u64 << n) - 1 };
            }
        }
        m
    }

    /// Marks the square of half-side `radius` around `(x, y)` (clipped to the image). Cheap:
    /// only the tiles of row `y` are set here; [`BlurMask::dilate_rows`] spreads them over
    /// the rows `y ± radius` afterwards (per-row marking measured ≈ 10 % of extraction).
    pub fn cover(&mut self, x: usize, y: usize, radius: usize) {
        if x >= self.width || y >= self.height {
            return;
        }
        let t0 = x.saturating_sub(radius) / BLUR_TILE;
        let t1 = (x + radius).min(self.width - 1) / BLUR_TILE;
        let row = &mut self.bits[y * self.words_per_row..(y + 1) * self.words_per_row];
        for t in t0..=t1 {
            row[t / 64] |= 1 << (t % 64);
        }
    }

    /// Spreads every row's tiles over the rows within `radius` of it (call once, after the
    /// [`BlurMask::cover`] calls, with their radius). A sliding-window OR in O(rows) (van
    /// Herk / Gil-Werman): the direct 2·radius + 1 ORs per row measured ≈ 5 % of extraction.
    pub fn dilate_rows(&mut self, radius: usize) {
        let (wpr, h) = (self.words_per_row, self.height);
        if wpr == 0 || h == 0 || radius == 0 {
            return;
        }
        // Row y of the seed sits at padded index y + radius; windows [y, y + 2·radius] of the
        // padded rows are blocks-aligned ORs: suffix-in-block of the first row, prefix-in-block
        // of the last.
        let window = 2 * radius + 1;
        let padded = h + 2 * radius;
        let seed = |p: usize| -> &[u64] {
            if p >= radius && p < radius + h {
                &self.bits[(p - radius) * wpr..(p - radius + 1) * wpr]
            } else {
                &[]
            }
        };
        let mut prefix = vec![0u64; padded * wpr];
        let mut suffix = vec![0u64; padded * wpr];
        for p in 0..padded {
            let s = seed(p);
            for i in 0..wpr {
                let carry = if p % window != 0 {
                    prefix[(p - 1) * wpr + i]
                } else {
                    0
                };
                prefix[p * wpr + i] = carry | s.get(i).copied().unwrap_or(0);
            }
        }
        for p in (0..padded).rev() {
            let s = seed(p);
            for i in 0..wpr {
                let carry = if (p + 1) % window != 0 && p + 1 < padded {
                    suffix[(p + 1) * wpr + i]
                } else {
                    0
                };
                suffix[p * wpr + i] = carry | s.get(i).copied().unwrap_or(0);
            }
        }
        for y in 0..h {
            let (first, last) = (y, y + 2 * radius);
            for i in 0..wpr {
                self.bits[y * wpr + i] = suffix[first * wpr + i] | prefix[last * wpr + i];
            }
        }
    }

    fn row(&self, y: usize) -> &[u64] {
        &self.bits[y * self.words_per_row..(y + 1) * self.words_per_row]
    }
}

/// Calls `f(x0, x1)` for each maximal run of set tiles in `words`, as pixel columns clipped to
/// `width`.
fn for_each_run(words: &[u64], width: usize, mut f: impl FnMut(usize, usize)) {
    let mut start: Option<usize> = None;
    for (i, &word) in words.iter().enumerate() {
        let mut bit = 0u32;
        while bit < 64 {
            let rest = word >> bit;
            match start {
                None => {
                    if rest == 0 {
                        break;
                    }
                    bit += rest.trailing_zeros();
                    start = Some(64 * i + bit as usize);
                }
                Some(s) => {
                    bit += (!rest).trailing_zeros().min(64 - bit);
                    if bit < 64 {
                        f(
                            s * BLUR_TILE,
                            ((64 * i + bit as usize) * BLUR_TILE).min(width),
                        );
                        start = None;
                    }
                }
            }
        }
    }
    if let Some(s) = start {
        f(s * BLUR_TILE, (64 * words.len() * BLUR_TILE).min(width));
    }
}

/// [`horizontal`] over a multiple of 32 pixels, then the tail as 32 pixels overlapping it (the
/// same values rewritten): keeps LLVM's scalar epilogue out (measured ≈ 2 % of extraction).
fn horizontal_in_blocks(src: &[u8], k: &[u32; 4], out: &mut [u16]) {
    const BLOCK: usize = 32;
    let len = out.len();
    let body = len / BLOCK * BLOCK;
    if body == 0 || body == len || src.len() != len + 2 * BLUR_RADIUS {
        return horizontal(src, k, out);
    }
    horizontal(&src[..body + 2 * BLUR_RADIUS], k, &mut out[..body]);
    horizontal(&src[len - BLOCK..], k, &mut out[len - BLOCK..]);
}

/// Horizontal pass of source row `src` over columns `x0..x1` into `out[x0..x1]`, with
/// reflect-101 borders (copied into `pad` where the halo leaves the row).
fn horizontal_range(
    src: &[u8],
    x0: usize,
    x1: usize,
    k: &[u32; 4],
    pad: &mut Vec<u8>,
    out: &mut [u16],
) {
    let n = src.len();
    if x0 >= BLUR_RADIUS && x1 + BLUR_RADIUS <= n {
        horizontal_in_blocks(
            &src[x0 - BLUR_RADIUS..x1 + BLUR_RADIUS],
            k,
            &mut out[x0..x1],
        );
    } else {
        // Reflected halo pixels around a plain copy of the in-row part.
        let (a, b) = (
            x0 as isize - BLUR_RADIUS as isize,
            (x1 + BLUR_RADIUS) as isize,
        );
        let (ia, ib) = (a.max(0), b.min(n as isize));
        pad.clear();
        pad.extend((a..ia).map(|i| src[reflect(i, n)]));
        pad.extend_from_slice(&src[ia as usize..ib.max(ia) as usize]);
        pad.extend((ib.max(ia)..b).map(|i| src[reflect(i, n)]));
        horizontal_in_blocks(pad, k, &mut out[x0..x1]);
    }
}

/// Blurs `src` into `dst` (resized to match) with ORB's 7x7 Gaussian.
pub fn gaussian_blur_7x7(src: GrayView<'_>, dst: &mut GrayImage) {
    let mask = BlurMask::full(src.width(), src.height());
    gaussian_blur_7x7_masked(src, dst, &mask);
}

/// Blurs the tiles of `src` that `mask` marks into `dst` (resized to match); the other pixels
/// of `dst` are left as they were. A mask of another size blurs the whole image.
pub fn gaussian_blur_7x7_masked(src: GrayView<'_>, dst: &mut GrayImage, mask: &BlurMask) {
    let (w, h) = (src.width(), src.height());
    if mask.width != w || mask.height != h {
        return gaussian_blur_7x7(src, dst);
    }
    dst.reshape(w, h);
    let k = kernel();
    // Ring of horizontally filtered rows, indexed by source row modulo 8, with the tiles of
    // each that are filtered already.
    let mut ring: Vec<Vec<u16>> = (0..8).map(|_| vec![0u16; w]).collect();
    let mut filled = [usize::MAX; 8];
    let mut done: Vec<Vec<u64>> = (0..8).map(|_| vec![0u64; mask.words_per_row]).collect();
    let mut missing = vec![0u64; mask.words_per_row];
    let mut pad = Vec::new();
    for y in 0..h {
        let need = mask.row(y);
        if need.iter().all(|&b| b == 0) {
            continue;
        }
        let mut idx = [0usize; 7];
        for (j, slot) in idx.iter_mut().enumerate() {
            let sy = reflect(y as isize + j as isize - BLUR_RADIUS as isize, h);
            let s = sy % 8;
            if filled[s] != sy {
                filled[s] = sy;
                done[s].fill(0);
            }
            let mut any = false;
            for ((m, &n), d) in missing.iter_mut().zip(need).zip(done[s].iter_mut()) {
                *m = n & !*d;
                *d |= n;
                any |= *m != 0;
            }
            if any {
                let row = src.row(sy);
                let out = &mut ring[s];
                for_each_run(&missing, w, |x0, x1| {
                    horizontal_range(row, x0, x1, &k, &mut pad, out)
                });
            }
            *slot = s;
        }
        let rows = idx.map(|s| ring[s].as_slice());
        let out = &mut dst.data[y * w..(y + 1) * w];
        for_each_run(need, w, |x0, x1| {
            vertical(rows.map(|r| &r[x0..x1]), &k, &mut out[x0..x1])
        });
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

    use crate::fast::tests::noise_image as noise;

    #[test]
    fn dilated_rows_are_the_or_over_the_window() {
        for (w, h, r) in [(100, 37, 5), (1300, 50, 19), (16, 3, 19), (640, 480, 1)] {
            let mut m = BlurMask::default();
            m.reset(w, h);
            let img = noise(7, 11, (w * h + r) as u64);
            for (i, &v) in img.as_slice().iter().enumerate().take(40) {
                m.cover(
                    (v as usize * 37 + i * 101) % w,
                    (i * 13 + v as usize) % h,
                    0,
                );
            }
            let seed = m.clone();
            m.dilate_rows(r);
            for y in 0..h {
                let lo = y.saturating_sub(r);
                let hi = (y + r).min(h - 1);
                for i in 0..m.words_per_row {
                    let want = (lo..=hi).fold(0u64, |acc, yy| acc | seed.row(yy)[i]);
                    assert_eq!(m.row(y)[i], want, "{w}x{h} r {r} row {y} word {i}");
                }
            }
        }
    }

    #[test]
    fn masked_blur_equals_full_blur_where_marked() {
        // Widths over 1024 px need two mask words per row; odd sizes leave partial tiles.
        for (w, h) in [(1226, 40), (97, 61), (5, 4)] {
            let img = noise(w, h, w as u64);
            let mut full = GrayImage::default();
            gaussian_blur_7x7(img.view(), &mut full);
            let mut mask = BlurMask::default();
            mask.reset(w, h);
            let points = [(0, 0), (w - 1, h - 1), (w / 2, h / 3), (w / 3, h - 1)];
            for &(x, y) in &points {
                mask.cover(x, y, 4);
            }
            mask.dilate_rows(4);
            let mut masked = GrayImage::default();
            gaussian_blur_7x7_masked(img.view(), &mut masked, &mask);
            let mut checked = 0;
            for &(px, py) in &points {
                for y in py.saturating_sub(4)..=(py + 4).min(h - 1) {
                    for x in px.saturating_sub(4)..=(px + 4).min(w - 1) {
                        assert_eq!(
                            masked.as_slice()[y * w + x],
                            full.as_slice()[y * w + x],
                            "{w}x{h} at ({x}, {y})"
                        );
                        checked += 1;
                    }
                }
            }
            assert!(checked > 20);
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
