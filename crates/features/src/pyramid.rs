//! Image pyramid: each level is the previous one shrunk by the scale factor with bilinear
//! interpolation (pixel centres aligned, as OpenCV's `INTER_LINEAR_EXACT`, so keypoint positions
//! and our descriptors line up with OpenCV's ORB pyramid).

use crate::image::{GrayImage, GrayView};
use crate::simd::dispatch;

/// Fixed-point bits of the interpolation weights (OpenCV's bit-exact resize also uses 8).
const WEIGHT_BITS: u32 = 8;
const WEIGHT_ONE: u32 = 1 << WEIGHT_BITS;

/// Size of pyramid level `level` for an image of `width` x `height`: round(size / factor^level),
/// the same rule as OpenCV's ORB.
pub fn level_size(width: usize, height: usize, scale_factor: f32, level: usize) -> (usize, usize) {
    let scale = (scale_factor as f64).powi(level as i32);
    let w = (width as f64 / scale).round() as usize;
    let h = (height as f64 / scale).round() as usize;
    (w.max(1), h.max(1))
}

/// One source index and the weight of the next source pixel, per destination coordinate.
fn axis_taps(src: usize, dst: usize) -> Vec<(usize, u32)> {
    let scale = src as f64 / dst as f64;
    (0..dst)
        .map(|d| {
            let f = (d as f64 + 0.5) * scale - 0.5;
            let mut s = f.floor();
            let mut frac = f - s;
            if s < 0.0 {
                s = 0.0;
                frac = 0.0;
            }
            let mut s = s as usize;
            if s + 1 >= src {
                s = src.saturating_sub(2);
                frac = if src >= 2 { 1.0 } else { 0.0 };
            }
            let w1 = ((frac * WEIGHT_ONE as f64).round() as u32).min(WEIGHT_ONE);
            (s, w1)
        })
        .collect()
}

/// Horizontal pass of one source row into `out` (value * 2^WEIGHT_BITS), one pixel at a time.
fn resample_row_scalar(src: &[u8], taps: &[(usize, u32)], out: &mut [u16]) {
    for (o, &(s, w1)) in out.iter_mut().zip(taps) {
        // `axis_taps` keeps s + 1 < src.len() whenever src.len() >= 2.
        let a = src[s] as u32;
        let b = src.get(s + 1).copied().unwrap_or(src[s]) as u32;
        *o = (a * (WEIGHT_ONE - w1) + b * w1) as u16;
    }
}

/// The horizontal taps of one level, grouped by 8 outputs whose 16 source bytes start at one
/// offset: a byte shuffle then gathers both taps of all 8 (SSSE3 `pshufb`). A scalar gather
/// cost ~3 cycles per output and made the pyramid the largest stage of extraction.
struct HorizontalPlan {
    taps: Vec<(usize, u32)>,
    /// Per full group: source offset, shuffle for the left taps, for the right taps.
    groups: Vec<(usize, [u8; 16], [u8; 16])>,
    /// Right-tap weights per output, 8 per group.
    weights: Vec<[u16; 8]>,
}

impl HorizontalPlan {
    fn new(src_width: usize, dst_width: usize) -> Self {
        let taps = axis_taps(src_width, dst_width);
        let mut groups = Vec::new();
        let mut weights = Vec::new();
        for chunk in taps.chunks_exact(8) {
            let base = chunk[0].0;
            let last = chunk[7].0 + 1;
            // The 16-byte load must stay inside the row and cover both taps of all 8.
            if last - base >= 16 || base + 16 > src_width {
                break;
            }
            let mut left = [0x80u8; 16];
            let mut right = [0x80u8; 16];
            let mut w = [0u16; 8];
            for (i, &(s, w1)) in chunk.iter().enumerate() {
                left[2 * i] = (s - base) as u8;
                right[2 * i] = (s + 1 - base) as u8;
                w[i] = w1 as u16;
            }
            groups.push((base, left, right));
            weights.push(w);
        }
        Self {
            taps,
            groups,
            weights,
        }
    }

    fn run(&self, src: &[u8], out: &mut [u16]) {
        let done = 8 * self.groups.len();
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("ssse3") {
                // SAFETY: SSSE3 was detected; every group's 16-byte load lies in `src` and every
                // store in `out` (both checked when the plan was built for these widths).
                unsafe { self.run_ssse3(src, &mut out[..done]) };
                resample_row_scalar(src, &self.taps[done..], &mut out[done..]);
                return;
            }
        }
        resample_row_scalar(src, &self.taps, out);
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "ssse3")]
    unsafe fn run_ssse3(&self, src: &[u8], out: &mut [u16]) {
        use std::arch::x86_64::*;
        assert!(out.len() >= 8 * self.groups.len());
        let one = _mm_set1_epi16(WEIGHT_ONE as i16);
        for (g, ((base, left, right), w)) in self.groups.iter().zip(&self.weights).enumerate() {
            assert!(base + 16 <= src.len());
            // SAFETY: the asserts above keep the 16-byte load and store in bounds.
            unsafe {
                let v = _mm_loadu_si128(src.as_ptr().add(*base) as *const __m128i);
                // Shuffles put each tap byte in the low half of a 16-bit lane (0x80 zeroes).
                let a = _mm_shuffle_epi8(v, _mm_loadu_si128(left.as_ptr() as *const __m128i));
                let b = _mm_shuffle_epi8(v, _mm_loadu_si128(right.as_ptr() as *const __m128i));
                let w1 = _mm_loadu_si128(w.as_ptr() as *const __m128i);
                let w0 = _mm_sub_epi16(one, w1);
                let r = _mm_add_epi16(_mm_mullo_epi16(a, w0), _mm_mullo_epi16(b, w1));
                _mm_storeu_si128(out.as_mut_ptr().add(8 * g) as *mut __m128i, r);
            }
        }
    }
}

#[inline(always)]
fn blend_rows_generic(top: &[u16], bottom: &[u16], w1: u32, out: &mut [u8]) {
    let w0 = WEIGHT_ONE - w1;
    let round = 1u32 << (2 * WEIGHT_BITS - 1);
    for ((o, &a), &b) in out.iter_mut().zip(top).zip(bottom) {
        *o = ((a as u32 * w0 + b as u32 * w1 + round) >> (2 * WEIGHT_BITS)) as u8;
    }
}

dispatch!(pub(crate) fn blend_rows(top: &[u16], bottom: &[u16], w1: u32, out: &mut [u8]) => blend_rows_generic);

/// Shrinks `src` into `dst` (whose size is already set) by bilinear interpolation.
pub fn resize_bilinear(src: GrayView<'_>, dst: &mut GrayImage) {
    let (dw, dh) = (dst.width, dst.height);
    let plan = HorizontalPlan::new(src.width(), dw);
    let ytaps = axis_taps(src.height(), dh);
    // Two resampled source rows, tagged with the source row they hold.
    let mut rows = [vec![0u16; dw], vec![0u16; dw]];
    let mut held = [usize::MAX, usize::MAX];
    for (dy, &(sy, w1)) in ytaps.iter().enumerate() {
        let sy1 = (sy + 1).min(src.height() - 1);
        for (slot, want) in [sy, sy1].into_iter().enumerate() {
            if held[slot] == want {
                continue;
            }
            if held[1 - slot] == want {
                rows.swap(0, 1);
                held.swap(0, 1);
                if held[slot] == want {
                    continue;
                }
            }
            plan.run(src.row(want), &mut rows[slot]);
            held[slot] = want;
        }
        blend_rows(
            &rows[0],
            &rows[1],
            w1,
            &mut dst.data[dy * dw..(dy + 1) * dw],
        );
    }
}

/// Builds `levels.len()` levels: level 0 is a copy of `image`, level i is level i-1 shrunk.
pub fn build_pyramid(image: GrayView<'_>, scale_factor: f32, levels: &mut [GrayImage]) {
    extend_pyramid(image, scale_factor, levels, 0);
}

/// [`build_pyramid`] when `levels[..valid]` already hold the pyramid of `image` at
/// `scale_factor` (an adaptive re-extraction of the same frame): builds only the rest.
pub fn extend_pyramid(
    image: GrayView<'_>,
    scale_factor: f32,
    levels: &mut [GrayImage],
    valid: usize,
) {
    let (w, h) = (image.width(), image.height());
    for level in valid.min(levels.len())..levels.len() {
        let (lw, lh) = level_size(w, h, scale_factor, level);
        let (done, rest) = levels.split_at_mut(level);
        let dst = &mut rest[0];
        dst.reshape(lw, lh);
        if level == 0 {
            for y in 0..h {
                dst.data[y * w..(y + 1) * w].copy_from_slice(image.row(y));
            }
        } else {
            resize_bilinear(done[level - 1].view(), dst);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn constant_image_stays_constant() {
        let src = GrayImage::from_vec(vec![77; 120 * 90], 120, 90).unwrap();
        let mut dst = GrayImage::new(100, 75);
        resize_bilinear(src.view(), &mut dst);
        assert!(dst.as_slice().iter().all(|&v| v == 77));
    }

    #[test]
    fn horizontal_ramp_is_resampled_at_pixel_centres() {
        // value = 2x; destination pixel d samples source x = (d + 0.5) * 1.2 - 0.5.
        let (w, h) = (120usize, 10usize);
        let data: Vec<u8> = (0..h).flat_map(|_| (0..w).map(|x| (2 * x) as u8)).collect();
        let src = GrayImage::from_vec(data, w, h).unwrap();
        let mut dst = GrayImage::new(100, 8);
        resize_bilinear(src.view(), &mut dst);
        for d in 1..99 {
            let expected = 2.0 * ((d as f64 + 0.5) * 1.2 - 0.5);
            let got = dst.as_slice()[3 * 100 + d] as f64;
            assert!((got - expected).abs() <= 0.6, "d={d}: {got} vs {expected}");
        }
    }

    #[test]
    fn shuffled_rows_equal_scalar_rows() {
        for (sw, dw) in [
            (1226usize, 1022usize),
            (640, 533),
            (100, 83),
            (37, 31),
            (20, 17),
        ] {
            let src: Vec<u8> = (0..sw).map(|x| (x * 37 % 251) as u8).collect();
            let plan = HorizontalPlan::new(sw, dw);
            let mut fast = vec![0u16; dw];
            plan.run(&src, &mut fast);
            let mut slow = vec![0u16; dw];
            resample_row_scalar(&src, &plan.taps, &mut slow);
            assert_eq!(fast, slow, "{sw} -> {dw}");
        }
    }

    #[test]
    fn level_sizes_follow_opencv_rounding() {
        assert_eq!(level_size(1226, 370, 1.2, 0), (1226, 370));
        assert_eq!(level_size(1226, 370, 1.2, 1), (1022, 308));
        assert_eq!(level_size(640, 480, 1.2, 7), (179, 134));
    }
}
