//! Per-keypoint measurements: Harris response, intensity-centroid orientation and the rotated
//! BRIEF descriptor with ORB's learned 256-pair pattern.

use crate::image::GrayView;
use crate::orb_pattern::ORB_PATTERN;
use crate::simd::dispatch;

/// A 256-bit binary descriptor.
pub type Descriptor = [u8; 32];

/// Radius of the orientation patch (ORB's 31x31 patch).
pub const PATCH_RADIUS: usize = 15;
/// Harris block half-size (7x7 block, as OpenCV's ORB) plus one for the Sobel operator.
pub const HARRIS_RADIUS: usize = 3 + 1;
/// Harris constant k, the value OpenCV's ORB uses.
const HARRIS_K: f32 = 0.04;

/// Largest |offset| a rotated pattern point can reach, rounded: max over the pattern of the
/// point norm (18.4 for ORB's pattern), rounded up.
pub fn pattern_radius() -> usize {
    static RADIUS: std::sync::LazyLock<usize> = std::sync::LazyLock::new(compute_pattern_radius);
    *RADIUS
}

fn compute_pattern_radius() -> usize {
    let mut r2 = 0i32;
    for p in ORB_PATTERN.iter() {
        for (x, y) in [(p[0], p[1]), (p[2], p[3])] {
            r2 = r2.max(x as i32 * x as i32 + y as i32 * y as i32);
        }
    }
    ((r2 as f64).sqrt() + 0.5).ceil() as usize
}

/// Columns `-umax[v]..=umax[v]` of patch row `v` belong to the circular patch: the pixels within
/// radius + 0.5 of the centre (symmetric under transposition by construction).
fn patch_umax() -> [usize; PATCH_RADIUS + 1] {
    let r = PATCH_RADIUS as f64 + 0.5;
    std::array::from_fn(|v| ((r * r - (v * v) as f64).max(0.0)).sqrt().floor() as usize)
}

/// Harris corner response at (x, y) over a 7x7 block of Sobel gradients, scaled as OpenCV's ORB
/// scales it. The caller guarantees HARRIS_RADIUS pixels of margin.
#[inline(always)]
fn harris_generic(image: GrayView<'_>, x: usize, y: usize) -> f32 {
    let mut a = [0i32; 8];
    let mut b = [0i32; 8];
    let mut c = [0i32; 8];
    for r in 0..7 {
        let yy = y + r - 3;
        let up = &image.row(yy - 1)[x - 4..x + 5];
        let mid = &image.row(yy)[x - 4..x + 5];
        let down = &image.row(yy + 1)[x - 4..x + 5];
        for i in 0..7 {
            // column x - 3 + i; its neighbours are at i and i + 2 in the 9-wide slices.
            let dx = (up[i + 2] as i32 - up[i] as i32)
                + 2 * (mid[i + 2] as i32 - mid[i] as i32)
                + (down[i + 2] as i32 - down[i] as i32);
            let dy = (down[i] as i32 + 2 * down[i + 1] as i32 + down[i + 2] as i32)
                - (up[i] as i32 + 2 * up[i + 1] as i32 + up[i + 2] as i32);
            a[i] += dx * dx;
            b[i] += dy * dy;
            c[i] += dx * dy;
        }
    }
    harris_from_sums(&a[..7], &b[..7], &c[..7])
}

dispatch!(
    fn harris_portable(image: GrayView<'_>, x: usize, y: usize) -> f32 => harris_generic
);

/// Harris response at an integer position with at least `HARRIS_RADIUS` pixels of margin.
/// AVX2 on x86-64 (the 7 columns of a block row in one register; the auto-vectorised form was
/// 6.4 % of an ICL-NUIM extraction), bit-identical to the portable form: the same integer
/// sums, added as f32 in the same order.
pub(crate) fn harris_unchecked(image: GrayView<'_>, x: usize, y: usize) -> f32 {
    #[cfg(target_arch = "x86_64")]
    {
        // 8-byte loads from x - 4 reach x + 5 (past the 9 columns the block needs).
        let fits = x >= HARRIS_RADIUS
            && y >= HARRIS_RADIUS
            && x + 6 <= image.width()
            && y + HARRIS_RADIUS < image.height();
        if fits && std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: AVX2 detected; rows y - 4 ..= y + 4 and columns x - 4 .. x + 6 are inside
            // the image (checked above).
            return unsafe { harris_avx2(image, x, y) };
        }
    }
    harris_portable(image, x, y)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn harris_avx2(image: GrayView<'_>, x: usize, y: usize) -> f32 {
    use std::arch::x86_64::*;
    // SAFETY (whole body): the caller keeps every 8-byte load (rows y - 4 ..= y + 4, columns
    // x - 4 .. x + 6) inside the image.
    unsafe {
        let data = image.data().as_ptr();
        let stride = image.stride();
        // Lanes i = 0..8 hold columns x - 4 + offset + i (lane 7 is computed and dropped).
        let load = |row: usize, offset: usize| {
            _mm_cvtepu8_epi16(_mm_loadl_epi64(
                data.add(row * stride + x - 4 + offset) as *const __m128i
            ))
        };
        let (mut a, mut b, mut c) = (
            _mm256_setzero_si256(),
            _mm256_setzero_si256(),
            _mm256_setzero_si256(),
        );
        for r in 0..7 {
            let yy = y + r - 3;
            let (u0, u1, u2) = (load(yy - 1, 0), load(yy - 1, 1), load(yy - 1, 2));
            let (m0, m2) = (load(yy, 0), load(yy, 2));
            let (d0, d1, d2) = (load(yy + 1, 0), load(yy + 1, 1), load(yy + 1, 2));
            let dx = _mm_add_epi16(
                _mm_add_epi16(_mm_sub_epi16(u2, u0), _mm_sub_epi16(d2, d0)),
                _mm_slli_epi16(_mm_sub_epi16(m2, m0), 1),
            );
            let dy = _mm_sub_epi16(
                _mm_add_epi16(_mm_add_epi16(d0, d2), _mm_slli_epi16(d1, 1)),
                _mm_add_epi16(_mm_add_epi16(u0, u2), _mm_slli_epi16(u1, 1)),
            );
            let (dx, dy) = (_mm256_cvtepi16_epi32(dx), _mm256_cvtepi16_epi32(dy));
            a = _mm256_add_epi32(a, _mm256_mullo_epi32(dx, dx));
            b = _mm256_add_epi32(b, _mm256_mullo_epi32(dy, dy));
            c = _mm256_add_epi32(c, _mm256_mullo_epi32(dx, dy));
        }
        let lanes = |v: __m256i| {
            let mut out = [0i32; 8];
            _mm256_storeu_si256(out.as_mut_ptr() as *mut __m256i, v);
            out
        };
        harris_from_sums(&lanes(a)[..7], &lanes(b)[..7], &lanes(c)[..7])
    }
}

/// The response from the per-column sums of dx², dy² and dx·dy (columns added as f32 in
/// order, as OpenCV's ORB scales them).
#[inline(always)]
fn harris_from_sums(a: &[i32], b: &[i32], c: &[i32]) -> f32 {
    let (a, b, c) = (
        a.iter().map(|&v| v as f32).sum::<f32>(),
        b.iter().map(|&v| v as f32).sum::<f32>(),
        c.iter().map(|&v| v as f32).sum::<f32>(),
    );
    // OpenCV: scale = 1 / (4 * blockSize * 255), response * scale^4.
    let scale = 1.0 / (4.0 * 7.0 * 255.0);
    let s2 = scale * scale;
    (a * b - c * c) * s2 * s2 - HARRIS_K * (a + b) * (a + b) * s2 * s2
}

/// Harris response at (x, y), `None` within `HARRIS_RADIUS` of the border.
pub fn harris_response(image: GrayView<'_>, x: usize, y: usize) -> Option<f32> {
    let r = HARRIS_RADIUS;
    (x >= r && y >= r && x + r < image.width() && y + r < image.height())
        .then(|| harris_unchecked(image, x, y))
}

/// Intensity-centroid orientation in degrees, in [0, 360) (OpenCV's convention: the angle of
/// (m10, m01) in image axes, y down). The caller guarantees PATCH_RADIUS pixels of margin.
pub(crate) fn ic_angle_unchecked(image: GrayView<'_>, x: usize, y: usize) -> f32 {
    thread_local! {
        static UMAX: [usize; PATCH_RADIUS + 1] = patch_umax();
    }
    let umax = UMAX.with(|u| *u);
    #[cfg(target_arch = "x86_64")]
    {
        let r = PATCH_RADIUS;
        // 32-byte row loads from x - r reach x + r + 1 (one byte past the patch).
        let fits = x >= r && y >= r && x + r + 1 < image.width() && y + r < image.height();
        if fits && std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: AVX2 detected; rows y - r ..= y + r and columns x - r .. x + r + 2 are
            // inside the image (checked above).
            return unsafe { ic_angle_avx2(image, x, y, &umax) };
        }
    }
    ic_angle_with(image, x, y, &umax)
}

/// Intensity centroid with column sums kept in vector registers across rows (one horizontal
/// reduction per keypoint instead of two per row; the portable form was 15 % of extraction).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn ic_angle_avx2(
    image: GrayView<'_>,
    x: usize,
    y: usize,
    umax: &[usize; PATCH_RADIUS + 1],
) -> f32 {
    use std::arch::x86_64::*;
    let r = PATCH_RADIUS;
    /// Per patch row v: lanes inside the circle (0xFF), and the column weights u = lane - r.
    struct Tables {
        masks: [[i8; 32]; PATCH_RADIUS + 1],
        lane_u: [i16; 32],
    }
    static TABLES: std::sync::LazyLock<Tables> = std::sync::LazyLock::new(|| {
        let r = PATCH_RADIUS;
        let umax = patch_umax();
        Tables {
            masks: std::array::from_fn(|v| {
                std::array::from_fn(|i| {
                    if i + umax[v] >= r && i <= r + umax[v] {
                        -1
                    } else {
                        0
                    }
                })
            }),
            lane_u: std::array::from_fn(|i| if i <= 2 * r { i as i16 - r as i16 } else { 0 }),
        }
    });
    let tables = &*TABLES;
    let lane_u = &tables.lane_u;
    debug_assert_eq!(umax, &patch_umax());
    // SAFETY (whole body): the caller keeps every 32-byte load inside the image.
    unsafe {
        let load_row =
            |yy: usize| _mm256_loadu_si256(image.row(yy).as_ptr().add(x - r) as *const __m256i);
        let masks = &tables.masks;
        let mask_row = |v: usize| _mm256_loadu_si256(masks[v].as_ptr() as *const __m256i);
        let widen_lo = |v: __m256i| _mm256_cvtepu8_epi16(_mm256_castsi256_si128(v));
        let widen_hi = |v: __m256i| _mm256_cvtepu8_epi16(_mm256_extracti128_si256::<1>(v));
        // Column sums of (I(y+v) + I(y-v)) over the patch, and sum of v * (I(y+v) - I(y-v)).
        let centre = _mm256_and_si256(load_row(y), mask_row(0));
        let mut col_lo = widen_lo(centre);
        let mut col_hi = widen_hi(centre);
        let mut m01 = _mm256_setzero_si256();
        for v in 1..=r {
            let mask = mask_row(v);
            let plus = _mm256_and_si256(load_row(y + v), mask);
            let minus = _mm256_and_si256(load_row(y - v), mask);
            let (p_lo, p_hi, n_lo, n_hi) = (
                widen_lo(plus),
                widen_hi(plus),
                widen_lo(minus),
                widen_hi(minus),
            );
            col_lo = _mm256_add_epi16(col_lo, _mm256_add_epi16(p_lo, n_lo));
            col_hi = _mm256_add_epi16(col_hi, _mm256_add_epi16(p_hi, n_hi));
            let vv = _mm256_set1_epi16(v as i16);
            m01 = _mm256_add_epi32(m01, _mm256_madd_epi16(_mm256_sub_epi16(p_lo, n_lo), vv));
            m01 = _mm256_add_epi32(m01, _mm256_madd_epi16(_mm256_sub_epi16(p_hi, n_hi), vv));
        }
        // Column sums stay below 31 * 510 = 15810, within i16.
        let u_lo = _mm256_loadu_si256(lane_u.as_ptr() as *const __m256i);
        let u_hi = _mm256_loadu_si256(lane_u.as_ptr().add(16) as *const __m256i);
        let m10 = _mm256_add_epi32(
            _mm256_madd_epi16(col_lo, u_lo),
            _mm256_madd_epi16(col_hi, u_hi),
        );
        let hsum = |v: __m256i| {
            let s = _mm_add_epi32(_mm256_castsi256_si128(v), _mm256_extracti128_si256::<1>(v));
            let s = _mm_add_epi32(s, _mm_shuffle_epi32::<0b01_00_11_10>(s));
            let s = _mm_add_epi32(s, _mm_shuffle_epi32::<0b10_11_00_01>(s));
            _mm_cvtsi128_si32(s)
        };
        let (m10, m01) = (hsum(m10), hsum(m01));
        let angle = (m01 as f32).atan2(m10 as f32).to_degrees();
        if angle < 0.0 { angle + 360.0 } else { angle }
    }
}

#[inline(always)]
fn ic_angle_generic(
    image: GrayView<'_>,
    x: usize,
    y: usize,
    umax: &[usize; PATCH_RADIUS + 1],
) -> f32 {
    const W: usize = 2 * PATCH_RADIUS + 1;
    let r = PATCH_RADIUS;
    let centre = &image.row(y)[x - r..x + r + 1];
    let mut m10 = 0i32;
    for (i, &v) in centre.iter().enumerate() {
        m10 += (i as i32 - r as i32) * v as i32;
    }
    let mut m01 = 0i32;
    for v in 1..=r {
        let plus = &image.row(y + v)[x - r..x + r + 1];
        let minus = &image.row(y - v)[x - r..x + r + 1];
        let u = umax[v];
        let mut sum_x = [0i32; W];
        let mut diff = [0i32; W];
        for i in 0..W {
            let inside = i + u >= r && i <= r + u;
            let (p, m) = (plus[i] as i32, minus[i] as i32);
            sum_x[i] = if inside {
                (i as i32 - r as i32) * (p + m)
            } else {
                0
            };
            diff[i] = if inside { p - m } else { 0 };
        }
        m10 += sum_x.iter().sum::<i32>();
        m01 += v as i32 * diff.iter().sum::<i32>();
    }
    let angle = (m01 as f32).atan2(m10 as f32).to_degrees();
    if angle < 0.0 { angle + 360.0 } else { angle }
}

dispatch!(pub(crate) fn ic_angle_with(image: GrayView<'_>, x: usize, y: usize, umax: &[usize; PATCH_RADIUS + 1]) -> f32 => ic_angle_generic);

/// Intensity-centroid orientation at (x, y), `None` within `PATCH_RADIUS` of the border.
pub fn ic_angle(image: GrayView<'_>, x: usize, y: usize) -> Option<f32> {
    let r = PATCH_RADIUS;
    (x >= r && y >= r && x + r < image.width() && y + r < image.height())
        .then(|| ic_angle_unchecked(image, x, y))
}

/// Rotated BRIEF at integer (x, y) of the smoothed level image, rotated by `angle_deg`. Sample
/// points are rounded half to even, as OpenCV's `cvRound`, so that our bits match OpenCV's.
/// The caller guarantees `pattern_radius()` pixels of margin.
/// The pattern as separate coordinate arrays (points 2i and 2i + 1 form pair i), for
/// vectorised rotation.
struct PatternPoints {
    x: [f32; 512],
    y: [f32; 512],
    /// First and second points of the 256 pairs, separately.
    x0: [f32; 256],
    y0: [f32; 256],
    x1: [f32; 256],
    y1: [f32; 256],
}

static PATTERN_POINTS: std::sync::LazyLock<PatternPoints> = std::sync::LazyLock::new(|| {
    let mut p = PatternPoints {
        x: [0.0; 512],
        y: [0.0; 512],
        x0: [0.0; 256],
        y0: [0.0; 256],
        x1: [0.0; 256],
        y1: [0.0; 256],
    };
    for (i, q) in ORB_PATTERN.iter().enumerate() {
        p.x0[i] = q[0] as f32;
        p.y0[i] = q[1] as f32;
        p.x1[i] = q[2] as f32;
        p.y1[i] = q[3] as f32;
        p.x[2 * i] = q[0] as f32;
        p.y[2 * i] = q[1] as f32;
        p.x[2 * i + 1] = q[2] as f32;
        p.y[2 * i + 1] = q[3] as f32;
    }
    p
});

/// Round half to even for |v| < 2^22, as OpenCV's `cvRound`: adding 1.5 * 2^23 leaves the
/// rounded integer in the low mantissa bits. Unlike `round_ties_even() as i32` (a saturating
/// conversion with NaN checks) this vectorises.
#[inline(always)]
fn round_even(v: f32) -> i32 {
    const MAGIC: f32 = 12_582_912.0;
    (v + MAGIC).to_bits() as i32 - MAGIC.to_bits() as i32
}

/// Rotated BRIEF at integer (x, y) of the smoothed level image, rotated by `angle_deg`. Sample
/// points are rounded half to even, as OpenCV's `cvRound`, so that our bits match OpenCV's.
/// The caller guarantees `pattern_radius()` pixels of margin.
#[inline(always)]
fn describe_generic(blurred: GrayView<'_>, x: usize, y: usize, angle_deg: f32) -> Descriptor {
    let angle = angle_deg * (std::f32::consts::PI / 180.0);
    let (b, a) = angle.sin_cos();
    let stride = blurred.stride() as i32;
    let pts = &*PATTERN_POINTS;
    let mut offsets = [0i32; 512];
    for i in 0..512 {
        let (px, py) = (pts.x[i], pts.y[i]);
        let rx = round_even(px * a - py * b);
        let ry = round_even(px * b + py * a);
        offsets[i] = ry * stride + rx;
    }
    let r = pattern_radius();
    // The patch around (x, y); every offset lands inside it (|rx|, |ry| <= r).
    let start = (y - r) * blurred.stride() + x - r;
    let end = (y + r) * blurred.stride() + x + r + 1;
    let patch = &blurred.data()[start..end];
    let centre = (r * blurred.stride() + r) as i32;
    let mut values = [0u8; 512];
    for (v, &o) in values.iter_mut().zip(offsets.iter()) {
        *v = patch[(centre + o) as usize];
    }
    let mut out = [0u8; 32];
    for (byte, o) in out.iter_mut().enumerate() {
        let mut v = 0u8;
        for bit in 0..8 {
            let k = 2 * (byte * 8 + bit);
            v |= ((values[k] < values[k + 1]) as u8) << bit;
        }
        *o = v;
    }
    out
}

/// Rotated BRIEF descriptor at (x, y) with margin `pattern_radius()`: AVX2 on x86-64, portable
/// elsewhere.
pub(crate) fn describe(blurred: GrayView<'_>, x: usize, y: usize, angle_deg: f32) -> Descriptor {
    #[cfg(target_arch = "x86_64")]
    {
        let r = pattern_radius();
        let (w, h, stride) = (blurred.width(), blurred.height(), blurred.stride());
        let fits = x >= r
            && y >= r
            && x + r < w
            && y + r < h
            && (y + r) * stride + x + r < blurred.data().len();
        if fits && std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: AVX2 detected; every sample point is within r of (x, y), inside the image
            // (checked above).
            return unsafe { describe_avx2(blurred, x, y, angle_deg) };
        }
    }
    describe_portable(blurred, x, y, angle_deg)
}

/// The 512 sample offsets rotated and rounded eight at a time, then plain byte loads and the
/// comparisons 32 at a time. With AVX2 gathers of the samples (64 per descriptor) describing
/// took 21.6 % of the extraction's perf samples on ICL-NUIM (AMD Zen 3), with byte loads 17 %;
/// side by side with the build before (together with a FAST change) 0.96× the time.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn describe_avx2(blurred: GrayView<'_>, x: usize, y: usize, angle_deg: f32) -> Descriptor {
    use std::arch::x86_64::*;
    let angle = angle_deg * (std::f32::consts::PI / 180.0);
    let (b, a) = angle.sin_cos();
    let pts = &*PATTERN_POINTS;
    let mut first = [0i32; 256];
    let mut second = [0i32; 256];
    // SAFETY (whole body): the caller guarantees all sampled addresses (centre + rotated
    // offset) are inside `blurred.data()`; the stores stay inside the offset arrays.
    unsafe {
        let (va, vb) = (_mm256_set1_ps(a), _mm256_set1_ps(b));
        let stride = _mm256_set1_epi32(blurred.stride() as i32);
        let magic = _mm256_set1_ps(12_582_912.0);
        let magic_bits = _mm256_set1_epi32(12_582_912.0f32.to_bits() as i32);
        let offset = |xs: __m256, ys: __m256| {
            let rx = _mm256_sub_epi32(
                _mm256_castps_si256(_mm256_add_ps(
                    _mm256_sub_ps(_mm256_mul_ps(xs, va), _mm256_mul_ps(ys, vb)),
                    magic,
                )),
                magic_bits,
            );
            let ry = _mm256_sub_epi32(
                _mm256_castps_si256(_mm256_add_ps(
                    _mm256_add_ps(_mm256_mul_ps(xs, vb), _mm256_mul_ps(ys, va)),
                    magic,
                )),
                magic_bits,
            );
            _mm256_add_epi32(_mm256_mullo_epi32(ry, stride), rx)
        };
        for i in (0..256).step_by(8) {
            let o0 = offset(
                _mm256_loadu_ps(pts.x0.as_ptr().add(i)),
                _mm256_loadu_ps(pts.y0.as_ptr().add(i)),
            );
            let o1 = offset(
                _mm256_loadu_ps(pts.x1.as_ptr().add(i)),
                _mm256_loadu_ps(pts.y1.as_ptr().add(i)),
            );
            _mm256_storeu_si256(first.as_mut_ptr().add(i) as *mut __m256i, o0);
            _mm256_storeu_si256(second.as_mut_ptr().add(i) as *mut __m256i, o1);
        }
        let base = blurred.data().as_ptr().add(y * blurred.stride() + x);
        let mut v0 = [0u8; 256];
        let mut v1 = [0u8; 256];
        for i in 0..256 {
            v0[i] = *base.offset(first[i] as isize);
            v1[i] = *base.offset(second[i] as isize);
        }
        let mut out = [0u8; 32];
        let flip = _mm256_set1_epi8(-128);
        for k in 0..8 {
            let a = _mm256_xor_si256(
                _mm256_loadu_si256(v0.as_ptr().add(32 * k) as *const __m256i),
                flip,
            );
            let c = _mm256_xor_si256(
                _mm256_loadu_si256(v1.as_ptr().add(32 * k) as *const __m256i),
                flip,
            );
            let m = _mm256_movemask_epi8(_mm256_cmpgt_epi8(c, a)) as u32;
            out[4 * k..4 * k + 4].copy_from_slice(&m.to_le_bytes());
        }
        out
    }
}

dispatch!(
    /// Portable rotated BRIEF (any CPU).
    pub(crate) fn describe_portable(blurred: GrayView<'_>, x: usize, y: usize, angle_deg: f32) -> Descriptor => describe_generic
);

/// Descriptor at (x, y) or `None` when the rotated pattern would leave the image.
pub fn describe_checked(
    blurred: GrayView<'_>,
    x: i64,
    y: i64,
    angle_deg: f32,
) -> Option<Descriptor> {
    let r = pattern_radius() as i64;
    if x < r || y < r || x + r >= blurred.width() as i64 || y + r >= blurred.height() as i64 {
        return None;
    }
    Some(describe(blurred, x as usize, y as usize, angle_deg))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::image::GrayImage;

    #[test]
    fn magic_rounding_is_half_to_even() {
        for v in [-2.5f32, -1.5, -0.5, 0.5, 1.5, 2.5, 3.49, -3.51, 17.2, -18.4] {
            assert_eq!(round_even(v), v.round_ties_even() as i32, "{v}");
        }
    }

    #[test]
    fn vectorised_orientation_equals_portable() {
        let n = 90usize;
        let mut state = 17u64;
        let data: Vec<u8> = (0..n * n)
            .map(|_| {
                state = state.wrapping_mul(6364136223846793005).wrapping_add(1);
                (state >> 56) as u8
            })
            .collect();
        let img = GrayImage::from_vec(data, n, n).unwrap();
        let umax = patch_umax();
        for y in 16..n - 17 {
            for x in (16..n - 17).step_by(7) {
                assert_eq!(
                    ic_angle_unchecked(img.view(), x, y),
                    ic_angle_with(img.view(), x, y, &umax),
                    "({x},{y})"
                );
            }
        }
    }

    #[test]
    fn vectorised_harris_equals_portable() {
        let (w, h) = (61usize, 40usize);
        let img = crate::fast::tests::noise_image(w, h, 23);
        for y in HARRIS_RADIUS..h - HARRIS_RADIUS {
            for x in HARRIS_RADIUS..w - HARRIS_RADIUS {
                assert_eq!(
                    harris_unchecked(img.view(), x, y).to_bits(),
                    harris_generic(img.view(), x, y).to_bits(),
                    "({x},{y})"
                );
            }
        }
    }

    #[test]
    fn vectorised_descriptor_equals_portable() {
        let n = 101usize;
        let mut state = 7u64;
        let data: Vec<u8> = (0..n * n)
            .map(|_| {
                state = state.wrapping_mul(6364136223846793005).wrapping_add(1);
                (state >> 56) as u8
            })
            .collect();
        let img = GrayImage::from_vec(data, n, n).unwrap();
        for k in 0..360 {
            let angle = k as f32 * 1.37 % 360.0;
            let (x, y) = (25 + k % 50, 25 + (k * 7) % 50);
            assert_eq!(
                describe(img.view(), x, y, angle),
                describe_portable(img.view(), x, y, angle),
                "angle {angle}"
            );
        }
        // The pattern's reach exactly at the image's borders.
        let r = pattern_radius();
        for (x, y) in [
            (r, r),
            (n - 1 - r, n - 1 - r),
            (r, n - 1 - r),
            (n - 1 - r, r),
        ] {
            for angle in [0.0f32, 45.0, 90.0, 135.0, 180.0, 225.0, 270.0, 315.0] {
                assert_eq!(
                    describe(img.view(), x, y, angle),
                    describe_portable(img.view(), x, y, angle),
                    "({x}, {y}) angle {angle}"
                );
            }
        }
    }

    #[test]
    fn pattern_fits_in_nineteen_pixels() {
        assert_eq!(pattern_radius(), 19);
    }

    #[test]
    fn orientation_points_towards_the_bright_side() {
        let (w, h) = (64, 64);
        for (bright_dx, bright_dy, expected) in
            [(1, 0, 0.0f32), (0, 1, 90.0), (-1, 0, 180.0), (0, -1, 270.0)]
        {
            let mut data = vec![0u8; w * h];
            for y in 0..h {
                for x in 0..w {
                    let s = (x as i32 - 32) * bright_dx + (y as i32 - 32) * bright_dy;
                    data[y * w + x] = if s > 0 { 200 } else { 10 };
                }
            }
            let img = GrayImage::from_vec(data, w, h).unwrap();
            let a = ic_angle(img.view(), 32, 32).unwrap();
            let diff = ((a - expected + 540.0) % 360.0 - 180.0).abs();
            assert!(diff < 1.0, "expected {expected}, got {a}");
        }
    }

    #[test]
    fn descriptor_rotates_with_the_image() {
        // A random patch and the same patch rotated by 90 degrees give the same descriptor when
        // described at 0 and 90 degrees (90-degree rotation is exact on the pixel grid).
        let n = 81usize;
        let mut state = 99u64;
        let mut data = vec![0u8; n * n];
        for v in data.iter_mut() {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1);
            *v = (state >> 56) as u8;
        }
        let mut rotated = vec![0u8; n * n];
        // rotated(x', y') = data(x, y) with (x', y') = centre + R90 (x - c, y - c); R90: (u, v) -> (-v, u).
        let c = 40i64;
        for y in 0..n as i64 {
            for x in 0..n as i64 {
                let (u, v) = (x - c, y - c);
                let (xr, yr) = (c - v, c + u);
                rotated[(yr * n as i64 + xr) as usize] = data[(y * n as i64 + x) as usize];
            }
        }
        let a = GrayImage::from_vec(data, n, n).unwrap();
        let b = GrayImage::from_vec(rotated, n, n).unwrap();
        let d0 = describe_checked(a.view(), 40, 40, 0.0).unwrap();
        let d1 = describe_checked(b.view(), 40, 40, 90.0).unwrap();
        assert_eq!(d0, d1);
        let other = describe_checked(a.view(), 41, 40, 0.0).unwrap();
        let dist: u32 = d0
            .iter()
            .zip(&other)
            .map(|(x, y)| (x ^ y).count_ones())
            .sum();
        assert!(
            dist > 60,
            "a different patch must give a different descriptor ({dist})"
        );
    }

    #[test]
    fn harris_prefers_corners_to_edges() {
        let (w, h) = (40, 40);
        let mut corner = vec![10u8; w * h];
        let mut edge = vec![10u8; w * h];
        for y in 0..h {
            for x in 0..w {
                if x >= 20 && y >= 20 {
                    corner[y * w + x] = 200;
                }
                if x >= 20 {
                    edge[y * w + x] = 200;
                }
            }
        }
        let c = GrayImage::from_vec(corner, w, h).unwrap();
        let e = GrayImage::from_vec(edge, w, h).unwrap();
        let rc = harris_response(c.view(), 20, 20).unwrap();
        let re = harris_response(e.view(), 20, 20).unwrap();
        assert!(rc > 0.0 && re < 0.0, "corner {rc}, edge {re}");
    }
}
