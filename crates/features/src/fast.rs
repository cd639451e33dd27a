//! FAST-9 corner detection (Rosten & Drummond) on the 16-pixel Bresenham circle of radius 3,
//! with a corner score and 3x3 non-maximum suppression.
//!
//! The row kernel tests 32 pixels at once: a quick rejection on the four compass pixels, then a
//! per-lane count of the longest run of brighter / darker circle pixels. Compiled for AVX2 when
//! the CPU has it, portable (SSE2/NEON auto-vectorised) otherwise.

use crate::image::GrayView;
use crate::simd::dispatch;

/// Radius of the FAST circle.
pub const FAST_RADIUS: usize = 3;
/// Contiguous arc length of FAST-9.
const ARC: usize = 9;
const LANES: usize = 32;

/// The circle as (dx, dy), in cyclic order.
const CIRCLE: [(isize, isize); 16] = [
    (0, -3),
    (1, -3),
    (2, -2),
    (3, -1),
    (3, 0),
    (3, 1),
    (2, 2),
    (1, 3),
    (0, 3),
    (-1, 3),
    (-2, 2),
    (-3, 1),
    (-3, 0),
    (-3, -1),
    (-2, -2),
    (-1, -3),
];

/// A FAST corner: integer position in its image and its score (the largest threshold at which it
/// is still a corner; always >= 1).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Corner {
    pub x: u32,
    pub y: u32,
    pub score: u8,
}

/// Score of a pixel of value `p` with circle values `circle`: the largest `t` such that 9
/// contiguous circle pixels are all `> p + t` or all `< p - t`; 0 when not a corner at `t = 1`.
#[inline]
pub fn corner_score(p: u8, circle: &[u8; 16]) -> u8 {
    let mut d = [0i16; 16 + ARC];
    for (k, v) in d.iter_mut().enumerate() {
        *v = circle[k % 16] as i16 - p as i16;
    }
    let mut lo = [i16::MAX; 16];
    let mut hi = [i16::MIN; 16];
    for j in 0..ARC {
        for s in 0..16 {
            lo[s] = lo[s].min(d[s + j]);
            hi[s] = hi[s].max(d[s + j]);
        }
    }
    let bright = lo.iter().copied().max().unwrap_or(0);
    let dark = -hi.iter().copied().min().unwrap_or(0);
    (bright.max(dark) - 1).clamp(0, 255) as u8
}

#[inline(always)]
fn gather_circle(rows: &[&[u8]; 7], x: usize) -> [u8; 16] {
    let mut c = [0u8; 16];
    for (k, &(dx, dy)) in CIRCLE.iter().enumerate() {
        c[k] = rows[(dy + 3) as usize][(x as isize + dx) as usize];
    }
    c
}

/// Per lane: max over the 16 arcs of the min over the arc of `diff` (saturating differences, so
/// the result is the largest `m` with 9 contiguous differences >= m).
#[inline(always)]
fn best_arc_min(diff: &[[u8; LANES]; 16]) -> [u8; LANES] {
    // Sliding minimum over 9 consecutive (cyclic) entries by doubling: 2, 4, 8, then 9.
    let at = |k: usize| &diff[k % 16];
    let mut m2 = [[0u8; LANES]; 16];
    for k in 0..16 {
        let (a, b) = (at(k), at(k + 1));
        for i in 0..LANES {
            m2[k][i] = a[i].min(b[i]);
        }
    }
    let mut m4 = [[0u8; LANES]; 16];
    for k in 0..16 {
        for i in 0..LANES {
            m4[k][i] = m2[k][i].min(m2[(k + 2) % 16][i]);
        }
    }
    let mut best = [0u8; LANES];
    for k in 0..16 {
        let last = at(k + 8);
        for i in 0..LANES {
            let m9 = m4[k][i].min(m4[(k + 4) % 16][i]).min(last[i]);
            best[i] = best[i].max(m9);
        }
    }
    best
}

/// Scores of pixels `xa..xb` of the centre row of `rows` (rows y-3..=y+3) at threshold `t`;
/// `scores[x - xa]` gets 0 for non-corners. Requires `xa >= 3` and `xb + 3 <= row length`.
///
/// The score is computed for whole 32-pixel blocks in saturating u8 arithmetic: with
/// `b_k = c_k -sat p` and `d_k = p -sat c_k`, a pixel is a corner at `t` iff some 9-arc has all
/// `b_k > t` (or all `d_k > t`), so score = max(best arc min of b, of d) - 1.
#[inline(always)]
fn row_scores_generic(rows: [&[u8]; 7], xa: usize, xb: usize, t: u8, scores: &mut [u8]) {
    let width = rows[3].len();
    if width < LANES + 2 * FAST_RADIUS {
        for x in xa..xb {
            let c = gather_circle(&rows, x);
            let s = corner_score(rows[3][x], &c);
            scores[x - xa] = if s >= t { s } else { 0 };
        }
        return;
    }
    let mut x = xa;
    while x < xb {
        // A block may start left of x (overlapping the previous one) so that it fits the row.
        let start = x.min(width - FAST_RADIUS - LANES);
        let block = block_scores(&rows, start, t);
        let n = (xb - x).min(start + LANES - x);
        if start == x && n == LANES {
            scores[x - xa..x - xa + LANES].copy_from_slice(&block);
        } else {
            scores[x - xa..x - xa + n].copy_from_slice(&block[x - start..x - start + n]);
        }
        x += n;
    }
}

/// Scores of the 32 pixels `start..start + 32` of the centre row.
#[inline(always)]
fn block_scores(rows: &[&[u8]; 7], start: usize, t: u8) -> [u8; LANES] {
    let mut centre = [0u8; LANES];
    centre.copy_from_slice(&rows[3][start..start + LANES]);
    let circle_row = |k: usize| -> &[u8] {
        let (dx, dy) = CIRCLE[k];
        let from = (start as isize + dx) as usize;
        &rows[(dy + 3) as usize][from..from + LANES]
    };
    // Quick rejection: a 9-arc always covers two neighbouring compass pixels. With
    // e = (c -sat p) -sat t, "c > p + t" is "e != 0", AND is min and OR is max.
    let (c0, c4, c8, c12) = (circle_row(0), circle_row(4), circle_row(8), circle_row(12));
    let (mut pass_b, mut pass_d) = (0u8, 0u8);
    for i in 0..LANES {
        let p = centre[i];
        let eb = |c: u8| c.saturating_sub(p).saturating_sub(t);
        let ed = |c: u8| p.saturating_sub(c).saturating_sub(t);
        pass_b |= eb(c0[i]).max(eb(c8[i])).min(eb(c4[i]).max(eb(c12[i])));
        pass_d |= ed(c0[i]).max(ed(c8[i])).min(ed(c4[i]).max(ed(c12[i])));
    }
    if pass_b | pass_d == 0 {
        return [0; LANES];
    }
    let mut bright = [[0u8; LANES]; 16];
    let mut dark = [[0u8; LANES]; 16];
    for k in 0..16 {
        let c = circle_row(k);
        for i in 0..LANES {
            bright[k][i] = c[i].saturating_sub(centre[i]);
            dark[k][i] = centre[i].saturating_sub(c[i]);
        }
    }
    // A polarity no lane passed the quick test for cannot score above t.
    let sb = if pass_b != 0 {
        best_arc_min(&bright)
    } else {
        [0; LANES]
    };
    let sd = if pass_d != 0 {
        best_arc_min(&dark)
    } else {
        [0; LANES]
    };
    let mut out = [0u8; LANES];
    for i in 0..LANES {
        let s = sb[i].max(sd[i]).saturating_sub(1);
        // s >= t as a select that vectorises: keep s where s -sat (t - 1) != 0.
        out[i] = if s.saturating_sub(t - 1) != 0 { s } else { 0 };
    }
    out
}

/// FAST scores of one row: hand-written AVX2 blocks on x86-64 (the portable form compiled for
/// AVX2 kept stack arrays and per-load bounds checks and ran at ~1.5 ns/pixel), portable
/// elsewhere and for the row ends.
pub(crate) fn row_scores(rows: [&[u8]; 7], xa: usize, xb: usize, t: u8, scores: &mut [u8]) {
    #[cfg(target_arch = "x86_64")]
    {
        let width = rows[3].len();
        let same_width = rows.iter().all(|r| r.len() == width);
        if same_width
            && xb <= width.saturating_sub(FAST_RADIUS)
            && xa >= FAST_RADIUS
            && scores.len() >= xb - xa
            && std::arch::is_x86_feature_detected!("avx2")
        {
            let mut x = xa;
            while x + LANES <= xb && x + LANES + FAST_RADIUS <= width {
                // SAFETY: AVX2 detected; x - 3 >= 0 and x + 32 + 3 <= width for all 7 rows
                // (same length, checked above), and x - xa + 32 <= scores.len().
                unsafe { block_scores_avx2(&rows, x, t, scores.as_mut_ptr().add(x - xa)) };
                x += LANES;
            }
            if x < xb && xb - xa >= LANES && xb + FAST_RADIUS <= width {
                // The tail as one AVX2 block overlapping the last full one (same scores
                // rewritten); the portable tail measured ≈ 4 % of extraction.
                let start = xb - LANES;
                // SAFETY: as above, with xa <= start and start + 32 + 3 <= width.
                unsafe { block_scores_avx2(&rows, start, t, scores.as_mut_ptr().add(start - xa)) };
                return;
            }
            if x < xb {
                row_scores_generic(rows, x, xb, t, &mut scores[x - xa..]);
            }
            return;
        }
    }
    row_scores_generic(rows, xa, xb, t, scores)
}

/// Max over the 16 arcs of the min over 9 consecutive entries (doubling: 2, 4, 8, 9).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[inline]
fn arc_max_min_avx2(d: &[std::arch::x86_64::__m256i; 16]) -> std::arch::x86_64::__m256i {
    use std::arch::x86_64::*;
    let mut m2 = [_mm256_setzero_si256(); 16];
    for k in 0..16 {
        m2[k] = _mm256_min_epu8(d[k], d[(k + 1) % 16]);
    }
    let mut m4 = [_mm256_setzero_si256(); 16];
    for k in 0..16 {
        m4[k] = _mm256_min_epu8(m2[k], m2[(k + 2) % 16]);
    }
    let mut best = _mm256_setzero_si256();
    for k in 0..16 {
        let m9 = _mm256_min_epu8(_mm256_min_epu8(m4[k], m4[(k + 4) % 16]), d[(k + 8) % 16]);
        best = _mm256_max_epu8(best, m9);
    }
    best
}

/// One 32-pixel block of `row_scores` in AVX2; writes 32 scores to `out`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn block_scores_avx2(rows: &[&[u8]; 7], start: usize, t: u8, out: *mut u8) {
    use std::arch::x86_64::*;
    // SAFETY (whole body): the caller guarantees every load below lies inside its row and the
    // 32-byte store inside the score buffer.
    unsafe {
        let at = |k: usize| {
            let (dx, dy) = CIRCLE[k];
            _mm256_loadu_si256(
                rows[(dy + 3) as usize].as_ptr().offset(start as isize + dx) as *const __m256i
            )
        };
        let centre = _mm256_loadu_si256(rows[3].as_ptr().add(start) as *const __m256i);
        let tv = _mm256_set1_epi8(t as i8);
        let (c0, c4, c8, c12) = (at(0), at(4), at(8), at(12));
        let eb = |c| _mm256_subs_epu8(_mm256_subs_epu8(c, centre), tv);
        let ed = |c| _mm256_subs_epu8(_mm256_subs_epu8(centre, c), tv);
        let pass_b = _mm256_min_epu8(
            _mm256_max_epu8(eb(c0), eb(c8)),
            _mm256_max_epu8(eb(c4), eb(c12)),
        );
        let pass_d = _mm256_min_epu8(
            _mm256_max_epu8(ed(c0), ed(c8)),
            _mm256_max_epu8(ed(c4), ed(c12)),
        );
        let zero = _mm256_setzero_si256();
        let mut any_b = _mm256_testz_si256(pass_b, pass_b) == 0;
        let mut any_d = _mm256_testz_si256(pass_d, pass_d) == 0;
        if !any_b && !any_d {
            _mm256_storeu_si256(out as *mut __m256i, zero);
            return;
        }
        let (c2, c6, c10, c14) = (at(2), at(6), at(10), at(14));
        // Every 9-arc holds four consecutive even circle pixels: a side none of whose lanes
        // has such a run past the threshold scores below it (on ICL-NUIM this rejects about
        // half the blocks the compass test lets through).
        let evens = [c0, c2, c4, c6, c8, c10, c12, c14];
        let four_in_a_row = |e: [__m256i; 8]| {
            let m2: [__m256i; 8] = std::array::from_fn(|k| _mm256_min_epu8(e[k], e[(k + 1) % 8]));
            let mut any = zero;
            for k in 0..8 {
                any = _mm256_or_si256(any, _mm256_min_epu8(m2[k], m2[(k + 2) % 8]));
            }
            _mm256_testz_si256(any, any) == 0
        };
        if any_b {
            any_b = four_in_a_row(evens.map(eb));
        }
        if any_d {
            any_d = four_in_a_row(evens.map(ed));
        }
        if !any_b && !any_d {
            _mm256_storeu_si256(out as *mut __m256i, zero);
            return;
        }
        let circle: [__m256i; 16] = [
            c0,
            at(1),
            c2,
            at(3),
            c4,
            at(5),
            c6,
            at(7),
            c8,
            at(9),
            c10,
            at(11),
            c12,
            at(13),
            c14,
            at(15),
        ];
        let sb = if any_b {
            let mut d = [zero; 16];
            for k in 0..16 {
                d[k] = _mm256_subs_epu8(circle[k], centre);
            }
            arc_max_min_avx2(&d)
        } else {
            zero
        };
        let sd = if any_d {
            let mut d = [zero; 16];
            for k in 0..16 {
                d[k] = _mm256_subs_epu8(centre, circle[k]);
            }
            arc_max_min_avx2(&d)
        } else {
            zero
        };
        let score = _mm256_subs_epu8(_mm256_max_epu8(sb, sd), _mm256_set1_epi8(1));
        // Keep s where s >= t, i.e. where max(s, t) == s.
        let keep = _mm256_cmpeq_epi8(_mm256_max_epu8(score, tv), score);
        _mm256_storeu_si256(out as *mut __m256i, _mm256_and_si256(score, keep));
    }
}

/// A rectangle `[x0, x1) x [y0, y1)` in pixels.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Rect {
    pub x0: usize,
    pub y0: usize,
    pub x1: usize,
    pub y1: usize,
}

/// Appends to `out` the FAST-9 corners at threshold `threshold` (>= 1) inside `rect`, after 3x3
/// non-maximum suppression on the score (ties go to the first pixel in raster order). `rect` is clipped to the pixels whose circle fits in the image.
pub fn detect(image: GrayView<'_>, rect: Rect, threshold: u8, out: &mut Vec<Corner>) {
    let (w, h) = (image.width(), image.height());
    let t = threshold.max(1);
    if w < 2 * FAST_RADIUS + 1 || h < 2 * FAST_RADIUS + 1 {
        return;
    }
    let x0 = rect.x0.max(FAST_RADIUS);
    let y0 = rect.y0.max(FAST_RADIUS);
    let x1 = rect.x1.min(w - FAST_RADIUS);
    let y1 = rect.y1.min(h - FAST_RADIUS);
    if x0 >= x1 || y0 >= y1 {
        return;
    }
    // Scores one pixel beyond the rectangle so that suppression sees every neighbour.
    let sx0 = (x0 - 1).max(FAST_RADIUS);
    let sx1 = (x1 + 1).min(w - FAST_RADIUS);
    let sy0 = (y0 - 1).max(FAST_RADIUS);
    let sy1 = (y1 + 1).min(h - FAST_RADIUS);
    // Score rows cover columns sx0 - 1 ..= sx1 (index x - sx0 + 1), zero outside sx0..sx1.
    let span = sx1 - sx0 + 2;
    let mut ring = [vec![0u8; span], vec![0u8; span], vec![0u8; span]];
    let score_row = |y: usize, buf: &mut Vec<u8>| {
        if y < sy0 || y >= sy1 {
            buf.fill(0);
            return;
        }
        let rows: [&[u8]; 7] = std::array::from_fn(|j| image.row(y + j - FAST_RADIUS));
        row_scores(rows, sx0, sx1, t, &mut buf[1..span - 1]);
    };
    // ring[y % 3] holds the scores of row y.
    score_row(y0 - 1, &mut ring[(y0 - 1) % 3]);
    score_row(y0, &mut ring[y0 % 3]);
    let (ia, ib) = (x0 - sx0 + 1, x1 - sx0 + 1);
    for y in y0..y1 {
        score_row(y + 1, &mut ring[(y + 1) % 3]);
        let (prev, cur, next) = (&ring[(y - 1) % 3], &ring[y % 3], &ring[(y + 1) % 3]);
        nms_row(prev, cur, next, ia, ib, sx0 - 1, y as u32, out);
    }
}

/// Non-maximum suppression of one score row: keeps `cur[i]` when it is strictly above the
/// neighbours before it in raster order and not below those after it (so a plateau of equal
/// scores keeps exactly its first pixel). Pushes corners at x = i + x_offset.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn nms_row_generic(
    prev: &[u8],
    cur: &[u8],
    next: &[u8],
    ia: usize,
    ib: usize,
    x_offset: usize,
    y: u32,
    out: &mut Vec<Corner>,
) {
    const W: usize = 32;
    let mut i = ia;
    while i < ib {
        let n = (ib - i).min(W);
        if n < W {
            for j in i..ib {
                let s = cur[j];
                let keep = s != 0
                    && s > cur[j - 1]
                    && s >= cur[j + 1]
                    && s > prev[j - 1]
                    && s > prev[j]
                    && s > prev[j + 1]
                    && s >= next[j - 1]
                    && s >= next[j]
                    && s >= next[j + 1];
                if keep {
                    out.push(Corner {
                        x: (j + x_offset) as u32,
                        y,
                        score: cur[j],
                    });
                }
            }
            break;
        }
        // Lanes i..i+32 with their neighbours i-1..=i+32 (ia >= 1 and ib < len), as fixed-size
        // arrays so that the lane loop vectorises.
        let window = |r: &'_ [u8]| -> [u8; W + 2] {
            <[u8; W + 2]>::try_from(&r[i - 1..i + W + 1]).unwrap_or([0; W + 2])
        };
        let c = window(cur);
        if c[1..W + 1].iter().fold(0u8, |a, &v| a | v) == 0 {
            i += W;
            continue;
        }
        let (p, q) = (window(prev), window(next));
        let mut keep = [0u8; W];
        for l in 0..W {
            let s = c[l + 1];
            let before = c[l].max(p[l]).max(p[l + 1]).max(p[l + 2]);
            let after = c[l + 2].max(q[l]).max(q[l + 1]).max(q[l + 2]);
            // s > before  <=>  s -sat before != 0;  s >= after  <=>  after -sat s == 0.
            let gt = s.saturating_sub(before);
            let ge = after.saturating_sub(s);
            keep[l] = if gt != 0 && ge == 0 { 0xFF } else { 0 };
        }
        let any = keep.iter().fold(0u8, |a, &v| a | v);
        if any != 0 {
            for (l, &k) in keep.iter().enumerate() {
                if k != 0 {
                    out.push(Corner {
                        x: (i + l + x_offset) as u32,
                        y,
                        score: cur[i + l],
                    });
                }
            }
        }
        i += W;
    }
}

#[allow(clippy::too_many_arguments)]
fn nms_row(
    prev: &[u8],
    cur: &[u8],
    next: &[u8],
    ia: usize,
    ib: usize,
    x_offset: usize,
    y: u32,
    out: &mut Vec<Corner>,
) {
    #[cfg(target_arch = "x86_64")]
    {
        let len = cur.len();
        if prev.len() == len
            && next.len() == len
            && ia >= 1
            && ib < len
            && std::arch::is_x86_feature_detected!("avx2")
        {
            // Survivors of the block at `start` (bit l: lane start + l), in lane order.
            let mut push = |start: usize, mut mask: u32| {
                while mask != 0 {
                    let l = mask.trailing_zeros() as usize;
                    mask &= mask - 1;
                    out.push(Corner {
                        x: (start + l + x_offset) as u32,
                        y,
                        score: cur[start + l],
                    });
                }
            };
            let mut i = ia;
            while i + 32 <= ib {
                // SAFETY: AVX2 detected; lanes i-1 ..= i+32 lie inside all three rows
                // (i >= ia >= 1 and i + 32 <= ib < len).
                push(i, unsafe { nms_block_avx2(prev, cur, next, i) });
                i += 32;
            }
            if i < ib && ib - ia >= 32 {
                // The tail as one block overlapping the last full one, its lanes below i
                // dropped (the portable tail measured ≈ 1.6 % of extraction).
                let start = ib - 32;
                // SAFETY: as above, with start >= ia >= 1 and start + 32 = ib < len.
                let mask = unsafe { nms_block_avx2(prev, cur, next, start) };
                push(start, mask >> (i - start) << (i - start));
                return;
            }
            nms_row_portable(prev, cur, next, i, ib, x_offset, y, out);
            return;
        }
    }
    nms_row_portable(prev, cur, next, ia, ib, x_offset, y, out)
}

/// Bit l set when lane i + l survives suppression.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn nms_block_avx2(prev: &[u8], cur: &[u8], next: &[u8], i: usize) -> u32 {
    use std::arch::x86_64::*;
    // SAFETY (whole body): the caller keeps every 32-byte load at i - 1, i, i + 1 in bounds.
    unsafe {
        let ld = |r: &[u8], o: usize| _mm256_loadu_si256(r.as_ptr().add(o) as *const __m256i);
        let s = ld(cur, i);
        let zero = _mm256_setzero_si256();
        if _mm256_testz_si256(s, s) != 0 {
            return 0;
        }
        let before = _mm256_max_epu8(
            _mm256_max_epu8(ld(cur, i - 1), ld(prev, i - 1)),
            _mm256_max_epu8(ld(prev, i), ld(prev, i + 1)),
        );
        let after = _mm256_max_epu8(
            _mm256_max_epu8(ld(cur, i + 1), ld(next, i - 1)),
            _mm256_max_epu8(ld(next, i), ld(next, i + 1)),
        );
        // s > before: s -sat before != 0; s >= after: after -sat s == 0.
        let not_gt = _mm256_cmpeq_epi8(_mm256_subs_epu8(s, before), zero);
        let ge = _mm256_cmpeq_epi8(_mm256_subs_epu8(after, s), zero);
        let keep = _mm256_andnot_si256(not_gt, ge);
        _mm256_movemask_epi8(keep) as u32
    }
}

dispatch!(
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn nms_row_portable(prev: &[u8], cur: &[u8], next: &[u8], ia: usize, ib: usize, x_offset: usize, y: u32, out: &mut Vec<Corner>) => nms_row_generic
);

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::image::GrayImage;

    /// Straightforward FAST-9 on one pixel, for checking the vectorised kernel.
    fn naive_is_corner(img: &GrayImage, x: usize, y: usize, t: u8) -> bool {
        let v = img.view();
        let p = v.get(x, y) as i16;
        let c: Vec<i16> = CIRCLE
            .iter()
            .map(|&(dx, dy)| v.get((x as isize + dx) as usize, (y as isize + dy) as usize) as i16)
            .collect();
        (0..16).any(|s| {
            (0..ARC).all(|j| c[(s + j) % 16] > p + t as i16)
                || (0..ARC).all(|j| c[(s + j) % 16] < p - t as i16)
        })
    }

    pub(crate) fn noise_image(w: usize, h: usize, seed: u64) -> GrayImage {
        let mut state = seed;
        let data = (0..w * h)
            .map(|_| {
                state = state
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                (state >> 56) as u8
            })
            .collect();
        GrayImage::from_vec(data, w, h).unwrap()
    }

    #[test]
    fn kernel_agrees_with_naive_definition() {
        let img = noise_image(100, 40, 7);
        for t in [5u8, 20, 60] {
            let mut scores = vec![0u8; 100];
            for y in 3..37 {
                let rows: [&[u8]; 7] = std::array::from_fn(|j| img.view().row(y + j - 3));
                row_scores(rows, 3, 97, t, &mut scores);
                for x in 3..97 {
                    let naive = naive_is_corner(&img, x, y, t);
                    assert_eq!(scores[x - 3] > 0, naive, "t={t} ({x},{y})");
                    if naive {
                        // The score is the largest threshold that still detects it.
                        let s = scores[x - 3];
                        assert!(naive_is_corner(&img, x, y, s));
                        assert!(s == 255 || !naive_is_corner(&img, x, y, s + 1));
                        let c =
                            gather_circle(&std::array::from_fn(|j| img.view().row(y + j - 3)), x);
                        assert_eq!(s, corner_score(img.view().get(x, y), &c));
                    }
                }
            }
        }
    }

    #[test]
    fn detect_equals_naive_scores_and_suppression() {
        let (w, h) = (200, 60);
        let img = noise_image(w, h, 3);
        let v = img.view();
        for t in [10u8, 40] {
            let score = |x: usize, y: usize| -> u8 {
                if x < 3 || y < 3 || x + 3 >= w || y + 3 >= h {
                    return 0;
                }
                let rows: [&[u8]; 7] = std::array::from_fn(|j| v.row(y + j - 3));
                let s = corner_score(v.get(x, y), &gather_circle(&rows, x));
                if s >= t { s } else { 0 }
            };
            let mut want = Vec::new();
            for y in 4..h - 4 {
                for x in 4..w - 4 {
                    let s = score(x, y);
                    let keep = s > 0
                        && s > score(x - 1, y)
                        && s >= score(x + 1, y)
                        && s > score(x - 1, y - 1)
                        && s > score(x, y - 1)
                        && s > score(x + 1, y - 1)
                        && s >= score(x - 1, y + 1)
                        && s >= score(x, y + 1)
                        && s >= score(x + 1, y + 1);
                    if keep {
                        want.push(Corner {
                            x: x as u32,
                            y: y as u32,
                            score: s,
                        });
                    }
                }
            }
            let mut got = Vec::new();
            detect(
                v,
                Rect {
                    x0: 4,
                    y0: 4,
                    x1: w - 4,
                    y1: h - 4,
                },
                t,
                &mut got,
            );
            assert!(want.len() > 20);
            assert_eq!(got, want, "t = {t}");
        }
    }

    #[test]
    fn detects_bright_square_corners_only() {
        let (w, h) = (64, 64);
        let mut data = vec![20u8; w * h];
        for y in 20..44 {
            for x in 20..44 {
                data[y * w + x] = 200;
            }
        }
        let img = GrayImage::from_vec(data, w, h).unwrap();
        let mut out = Vec::new();
        let rect = Rect {
            x0: 0,
            y0: 0,
            x1: w,
            y1: h,
        };
        detect(img.view(), rect, 20, &mut out);
        assert_eq!(out.len(), 4, "{out:?}");
        for c in &out {
            let near = |v: u32| (18..=22).contains(&v) || (41..=45).contains(&v);
            assert!(near(c.x) && near(c.y), "{c:?}");
        }
        // Suppression leaves no two corners adjacent.
        for a in &out {
            for b in &out {
                if a != b {
                    assert!(a.x.abs_diff(b.x) > 1 || a.y.abs_diff(b.y) > 1);
                }
            }
        }
    }
}
