//! Texture maps: a painter that draws anti-aliased shapes and noise on a float canvas, mip
//! pyramids (2×2 box filter) and trilinear sampling.
//!
//! Textures are precomputed maps rather than procedural functions evaluated per pixel: mip
//! levels give each pixel the average albedo over its footprint, so fine texture does not alias
//! into frame-to-frame flicker (which would make corners unstable for a tracker).

use rand::{Rng, RngExt};

/// Texture sides are multiples of 2^k with k up to this, so that the first k + 1 mip levels
/// halve exactly and keep the texel-centre convention (texel i covers [i, i+1) at every
/// level); small sides get smaller k rather than wasted texels.
const MAX_ALIGN_SHIFT: u32 = 6;
/// Smallest texture side.
const MIN_TEXTURE_SIDE: usize = 4;
/// Largest texture side; bigger surfaces get a lower texel density.
pub(crate) const MAX_TEXTURE_SIDE: usize = 4096;

/// A float canvas in texel units: texel `(i, j)` covers `[i, i+1) × [j, j+1)`.
#[derive(Debug, Clone)]
pub(crate) struct Canvas {
    pub width: usize,
    pub height: usize,
    pub data: Vec<f32>,
    /// Texels per metre along x and y.
    pub scale_x: f64,
    pub scale_y: f64,
}

fn overlap(a0: f64, a1: f64, b0: f64, b1: f64) -> f64 {
    (a1.min(b1) - a0.max(b0)).max(0.0)
}

impl Canvas {
    pub fn new(width: usize, height: usize, scale_x: f64, scale_y: f64, value: f32) -> Self {
        Self {
            width,
            height,
            data: vec![value; width * height],
            scale_x,
            scale_y,
        }
    }

    /// Width and height in metres.
    pub fn size_m(&self) -> (f64, f64) {
        (
            self.width as f64 / self.scale_x,
            self.height as f64 / self.scale_y,
        )
    }

    fn texel_range(&self, a: f64, b: f64, limit: usize) -> (usize, usize) {
        let lo = a.floor().max(0.0) as usize;
        let hi = (b.ceil().max(0.0) as usize).min(limit);
        (lo.min(limit), hi)
    }

    /// Blends an axis-aligned rectangle (metres) toward `value` with opacity `alpha`; edge
    /// texels get their exact area coverage.
    pub fn rect(&mut self, x0: f64, y0: f64, x1: f64, y1: f64, value: f32, alpha: f32) {
        let (x0, x1) = (x0 * self.scale_x, x1 * self.scale_x);
        let (y0, y1) = (y0 * self.scale_y, y1 * self.scale_y);
        let (i0, i1) = self.texel_range(x0, x1, self.width);
        let (j0, j1) = self.texel_range(y0, y1, self.height);
        for j in j0..j1 {
            let cy = overlap(j as f64, j as f64 + 1.0, y0, y1);
            if cy <= 0.0 {
                continue;
            }
            let row = &mut self.data[j * self.width..(j + 1) * self.width];
            for (i, texel) in row.iter_mut().enumerate().take(i1).skip(i0) {
                let c = (cy * overlap(i as f64, i as f64 + 1.0, x0, x1)) as f32 * alpha;
                *texel += (value - *texel) * c;
            }
        }
    }

    /// A rotated rectangle centred at `(cx, cy)` metres with half sizes and angle (rad);
    /// anti-aliased by the signed distance to its outline (in texels).
    #[allow(clippy::too_many_arguments)]
    pub fn rotated_rect(
        &mut self,
        cx: f64,
        cy: f64,
        half_w: f64,
        half_h: f64,
        angle: f64,
        value: f32,
        alpha: f32,
    ) {
        let (sin, cos) = angle.sin_cos();
        let reach = half_w.hypot(half_h) + 2.0 / self.scale_x.min(self.scale_y);
        let (i0, i1) = self.texel_range(
            (cx - reach) * self.scale_x,
            (cx + reach) * self.scale_x,
            self.width,
        );
        let (j0, j1) = self.texel_range(
            (cy - reach) * self.scale_y,
            (cy + reach) * self.scale_y,
            self.height,
        );
        let texel = 1.0 / self.scale_x.min(self.scale_y);
        for j in j0..j1 {
            let y = (j as f64 + 0.5) / self.scale_y - cy;
            for i in i0..i1 {
                let x = (i as f64 + 0.5) / self.scale_x - cx;
                let along = (x * cos + y * sin).abs() - half_w;
                let across = (-x * sin + y * cos).abs() - half_h;
                let distance = along.max(across) / texel;
                let c = (0.5 - distance).clamp(0.0, 1.0) as f32 * alpha;
                if c > 0.0 {
                    let t = &mut self.data[j * self.width + i];
                    *t += (value - *t) * c;
                }
            }
        }
    }

    /// A disc (metres), anti-aliased by distance.
    pub fn disc(&mut self, cx: f64, cy: f64, radius: f64, value: f32, alpha: f32) {
        self.ring(cx, cy, radius, f64::INFINITY, value, alpha);
    }

    /// A ring of outer radius `radius` and width `width` (metres).
    pub fn ring(&mut self, cx: f64, cy: f64, radius: f64, width: f64, value: f32, alpha: f32) {
        let texel = 1.0 / self.scale_x.min(self.scale_y);
        let reach = radius + 2.0 * texel;
        let (i0, i1) = self.texel_range(
            (cx - reach) * self.scale_x,
            (cx + reach) * self.scale_x,
            self.width,
        );
        let (j0, j1) = self.texel_range(
            (cy - reach) * self.scale_y,
            (cy + reach) * self.scale_y,
            self.height,
        );
        for j in j0..j1 {
            let y = (j as f64 + 0.5) / self.scale_y - cy;
            for i in i0..i1 {
                let x = (i as f64 + 0.5) / self.scale_x - cx;
                let d = x.hypot(y);
                let outside = (d - radius) / texel;
                let inside = (radius - width - d) / texel;
                let c = ((0.5 - outside).clamp(0.0, 1.0) * (0.5 - inside).clamp(0.0, 1.0)) as f32
                    * alpha;
                if c > 0.0 {
                    let t = &mut self.data[j * self.width + i];
                    *t += (value - *t) * c;
                }
            }
        }
    }

    /// A Gaussian spot of standard deviation `sigma` (metres) blended toward `value`; its
    /// intensity centroid is exactly `(cx, cy)`, which makes it a ground-truth marker.
    pub fn gaussian(&mut self, cx: f64, cy: f64, sigma: f64, value: f32, alpha: f32) {
        let reach = 4.0 * sigma;
        let (i0, i1) = self.texel_range(
            (cx - reach) * self.scale_x,
            (cx + reach) * self.scale_x,
            self.width,
        );
        let (j0, j1) = self.texel_range(
            (cy - reach) * self.scale_y,
            (cy + reach) * self.scale_y,
            self.height,
        );
        for j in j0..j1 {
            let y = (j as f64 + 0.5) / self.scale_y - cy;
            for i in i0..i1 {
                let x = (i as f64 + 0.5) / self.scale_x - cx;
                let w = (-(x * x + y * y) / (2.0 * sigma * sigma)).exp() as f32 * alpha;
                let t = &mut self.data[j * self.width + i];
                *t += (value - *t) * w;
            }
        }
    }

    /// Adds smooth value noise with lattice spacing `cell` metres and amplitude `amplitude`.
    pub fn value_noise(&mut self, cell: f64, amplitude: f32, rng: &mut impl Rng) {
        let cells_x = (self.width as f64 / (cell * self.scale_x)).ceil() as usize + 2;
        let cells_y = (self.height as f64 / (cell * self.scale_y)).ceil() as usize + 2;
        let lattice: Vec<f32> = (0..cells_x * cells_y)
            .map(|_| rng.random::<f32>() * 2.0 - 1.0)
            .collect();
        let smooth = |t: f64| (t * t * (3.0 - 2.0 * t)) as f32;
        let column: Vec<(usize, f32)> = (0..self.width)
            .map(|i| {
                let g = (i as f64 + 0.5) / (cell * self.scale_x);
                (g.floor() as usize, smooth(g.fract()))
            })
            .collect();
        for j in 0..self.height {
            let g = (j as f64 + 0.5) / (cell * self.scale_y);
            let (gy, wy) = (g.floor() as usize, smooth(g.fract()));
            let row0 = &lattice[gy * cells_x..(gy + 1) * cells_x];
            let row1 = &lattice[(gy + 1) * cells_x..(gy + 2) * cells_x];
            let out = &mut self.data[j * self.width..(j + 1) * self.width];
            for (texel, &(gx, wx)) in out.iter_mut().zip(&column) {
                let top = row0[gx] + (row0[gx + 1] - row0[gx]) * wx;
                let bottom = row1[gx] + (row1[gx + 1] - row1[gx]) * wx;
                *texel += amplitude * (top + (bottom - top) * wy);
            }
        }
    }

    /// Adds independent per-texel noise (grain) of the given amplitude.
    pub fn grain(&mut self, amplitude: f32, rng: &mut impl Rng) {
        for chunk in self.data.chunks_mut(4) {
            let bits = rng.next_u32();
            for (k, texel) in chunk.iter_mut().enumerate() {
                let byte = ((bits >> (8 * k)) & 0xff) as f32 / 255.0;
                *texel += amplitude * (byte * 2.0 - 1.0);
            }
        }
    }
}

/// Mip levels kept per texture (a 4096-texel side has 13).
const MAX_LEVELS: usize = 14;

/// One mip level inside a [`TextureSet`] arena, stored row-major with one extra
/// (edge-clamped) column and row, so that a bilinear footprint is two 2-byte reads at fixed
/// offsets without clamping the neighbour indices.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct Level {
    offset: usize,
    stride: usize,
    max_x: f32,
    max_y: f32,
    scale: f32,
}

/// A texture: its mip levels, finest first.
#[derive(Debug, Clone)]
pub(crate) struct Texture {
    levels: [Level; MAX_LEVELS],
    count: usize,
}

#[cfg(test)]
impl Texture {
    /// Size of the finest level in texels.
    pub fn width(&self) -> u32 {
        self.levels[0].max_x as u32 + 1
    }

    pub fn height(&self) -> u32 {
        self.levels[0].max_y as u32 + 1
    }
}

/// All textures of a scene in one byte arena (albedo × 255, all levels).
#[derive(Debug, Default)]
pub(crate) struct TextureSet {
    data: Vec<u8>,
    textures: Vec<Texture>,
}

impl TextureSet {
    /// Stores a mip pyramid (row-major bytes per level) in the arena; returns its index.
    pub fn push(&mut self, levels: Vec<(usize, usize, Vec<u8>)>) -> u32 {
        let mut texture = Texture {
            levels: [Level::default(); MAX_LEVELS],
            count: 0,
        };
        for (index, (width, height, bytes)) in levels.into_iter().take(MAX_LEVELS).enumerate() {
            texture.levels[index] = Level {
                offset: self.data.len(),
                stride: width + 1,
                max_x: (width - 1) as f32,
                max_y: (height - 1) as f32,
                scale: 1.0 / (1u32 << index) as f32,
            };
            texture.count = index + 1;
            for y in 0..=height {
                let row = &bytes[y.min(height - 1) * width..][..width];
                self.data.extend_from_slice(row);
                self.data.push(row[width - 1]);
            }
        }
        self.textures.push(texture);
        (self.textures.len() - 1) as u32
    }

    pub fn get(&self, index: u32) -> &Texture {
        &self.textures[index as usize]
    }

    /// Bytes held (for reports).
    pub fn bytes(&self) -> usize {
        self.data.len()
    }

    /// Bilinear sample × 65536 (fixed point: 8 fractional bits per axis).
    #[inline(always)]
    fn bilinear(&self, level: &Level, u: f32, v: f32) -> i32 {
        // Adding 1.5 · 2^23 leaves round(t) in the low mantissa bits for 0 ≤ t < 2^22: a
        // rounding float-to-int conversion without the range checks of `as`.
        const MAGIC: f32 = 12_582_912.0;
        const LOW_BITS: u32 = 0x3f_ffff;
        let x = u * level.scale - 0.5;
        let y = v * level.scale - 0.5;
        let x = if x > 0.0 { x } else { 0.0 };
        let y = if y > 0.0 { y } else { 0.0 };
        let x = if x < level.max_x { x } else { level.max_x };
        let y = if y < level.max_y { y } else { level.max_y };
        let xf = ((x * 256.0 + MAGIC).to_bits() & LOW_BITS) as usize;
        let yf = ((y * 256.0 + MAGIC).to_bits() & LOW_BITS) as usize;
        let (fx, fy) = ((xf & 255) as i32, (yf & 255) as i32);
        let i = level.offset + (yf >> 8) * level.stride + (xf >> 8);
        let top = &self.data[i..i + 2];
        let bottom = &self.data[i + level.stride..i + level.stride + 2];
        let (a, b) = (i32::from(top[0]), i32::from(top[1]));
        let (c, d) = (i32::from(bottom[0]), i32::from(bottom[1]));
        let upper = (a << 8) + (b - a) * fx;
        let lower = (c << 8) + (d - c) * fx;
        (upper << 8) + (lower - upper) * fy
    }

    /// Trilinear sample at level-0 texel coordinates `(u, v)` (texel `i` covers `[i, i+1)`)
    /// and level of detail `lod` (log2 of texels per pixel). Returns albedo × 255.
    #[inline(always)]
    pub fn sample(&self, texture: &Texture, u: f32, v: f32, lod: f32) -> f32 {
        const ONE: f32 = 1.0 / 65536.0;
        let last = texture.count - 1;
        let lod = lod.clamp(0.0, last as f32);
        let l0 = lod as usize;
        let f = lod - l0 as f32;
        let a = self.bilinear(&texture.levels[l0], u, v) as f32;
        if f == 0.0 {
            return a * ONE;
        }
        let b = self.bilinear(&texture.levels[(l0 + 1).min(last)], u, v) as f32;
        (a + (b - a) * f) * ONE
    }
}

/// The mip pyramid of a canvas, quantised to bytes. Levels halve while both sides stay even.
pub(crate) fn mip_pyramid(canvas: &Canvas) -> Vec<(usize, usize, Vec<u8>)> {
    let quantise = |data: &[f32]| -> Vec<u8> {
        data.iter()
            // +0.5 then truncation rounds (values are ≥ 0); `f32::round` is a libm call.
            .map(|&v| (v.clamp(0.0, 1.0) * 255.0 + 0.5) as u8)
            .collect()
    };
    let mut levels = vec![(canvas.width, canvas.height, quantise(&canvas.data))];
    let (mut w, mut h) = (canvas.width, canvas.height);
    let mut current = canvas.data.clone();
    while w % 2 == 0 && h % 2 == 0 && w >= 2 && h >= 2 {
        let (nw, nh) = (w / 2, h / 2);
        let mut next = vec![0.0f32; nw * nh];
        for j in 0..nh {
            let r0 = &current[2 * j * w..(2 * j + 1) * w];
            let r1 = &current[(2 * j + 1) * w..(2 * j + 2) * w];
            for (i, out) in next[j * nw..(j + 1) * nw].iter_mut().enumerate() {
                *out = 0.25 * (r0[2 * i] + r0[2 * i + 1] + r1[2 * i] + r1[2 * i + 1]);
            }
        }
        levels.push((nw, nh, quantise(&next)));
        current = next;
        (w, h) = (nw, nh);
    }
    levels
}

/// Texture side for `metres` at `density` texels/m: rounded up to a multiple of
/// 2^min(6, ⌊log2 side⌋) (at most 2× waste, usually < 10 %) and capped.
pub(crate) fn texture_side(metres: f64, density: f64) -> usize {
    let texels = ((metres * density).ceil() as usize).clamp(MIN_TEXTURE_SIDE, MAX_TEXTURE_SIDE);
    let align = 1usize << texels.ilog2().min(MAX_ALIGN_SHIFT);
    texels.div_ceil(align) * align
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mip_levels_keep_the_texel_centre_convention() {
        // A smooth spot centred at u = 70.3 (level-0 texel units); the centroid of the sampled
        // profile must stay there at every level (a half-texel slip would show as 0.5 · 2^l).
        let mut canvas = Canvas::new(128, 64, 1.0, 1.0, 0.0);
        canvas.gaussian(70.3, 32.0, 6.0, 1.0, 1.0);
        let mut set = TextureSet::default();
        let id = set.push(mip_pyramid(&canvas));
        let texture = set.get(id).clone();
        for lod in [0.0f32, 1.0, 2.0, 2.5] {
            let (mut mass, mut moment) = (0.0f64, 0.0f64);
            for k in 0..4000 {
                let u = 30.0 + k as f32 * 0.02;
                let value = f64::from(set.sample(&texture, u, 32.0, lod));
                mass += value;
                moment += value * f64::from(u);
            }
            let centroid = moment / mass;
            assert!((centroid - 70.3).abs() < 0.05, "lod {lod}: {centroid}");
        }
    }

    #[test]
    fn bilinear_sampling_interpolates_between_texel_centres() {
        let mut canvas = Canvas::new(8, 8, 1.0, 1.0, 0.0);
        canvas.rect(3.0, 0.0, 4.0, 8.0, 1.0, 1.0);
        let mut set = TextureSet::default();
        let id = set.push(mip_pyramid(&canvas));
        let texture = set.get(id).clone();
        // Texel 3's centre is u = 3.5: full value there, half way to texel 4's centre.
        assert!((set.sample(&texture, 3.5, 4.0, 0.0) - 255.0).abs() < 0.5);
        assert!((set.sample(&texture, 4.0, 4.0, 0.0) - 127.5).abs() < 1.0);
        assert!(set.sample(&texture, 4.5, 4.0, 0.0).abs() < 0.5);
    }

    #[test]
    fn rect_coverage_is_exact_area() {
        let mut canvas = Canvas::new(8, 8, 1.0, 1.0, 0.0);
        canvas.rect(1.25, 2.0, 3.5, 3.0, 1.0, 1.0);
        let sum: f32 = canvas.data.iter().sum();
        assert!((sum - 2.25).abs() < 1e-6, "{sum}");
        assert!((canvas.data[2 * 8 + 1] - 0.75).abs() < 1e-6);
    }

    #[test]
    fn texture_sides_halve_exactly_for_several_levels() {
        assert_eq!(texture_side(0.05, 128.0), 8);
        assert_eq!(texture_side(1.0, 100.0), 128);
        assert_eq!(texture_side(28.0, 128.0), 3584);
        assert_eq!(texture_side(100.0, 128.0), MAX_TEXTURE_SIDE);
        for side in [8, 128, 3584] {
            assert_eq!(side % (1 << (side as u32).ilog2().min(MAX_ALIGN_SHIFT)), 0);
        }
    }
}
