//! Surface recipes. Every surface gets its own texture from its own seed (no repeats, so
//! place recognition is meaningful), with structure at several scales: smooth noise for
//! shading variation, grain, and shapes from centimetres to metres whose corners FAST finds.

use std::f64::consts::PI;

use rand::RngExt;
use rand_chacha::ChaCha8Rng;

use crate::texture::Canvas;

/// A line segment in world coordinates (x0, y0, x1, y1) and its width (m), for floor markings.
pub(crate) type Marking = ([f64; 4], f64);

#[derive(Debug, Clone)]
pub(crate) enum Material {
    /// Warehouse floor; the canvas maps world (x, y) to (x − x_min, y_max − y).
    ConcreteFloor {
        x_min: f64,
        y_max: f64,
        markings: Vec<Marking>,
    },
    /// Painted hall wall with panels, doors, posters and signs.
    HallWall,
    /// Dark ceiling with light panels.
    Ceiling,
    /// Painted steel (rack uprights, posts, beams); `labels` adds location plates.
    Steel { tone: f32, labels: bool },
    /// Particle-board shelf deck.
    Deck,
    /// Cardboard box side with tape, labels and prints.
    Cardboard { tone: f32 },
    /// Wooden pallet side (slats).
    Pallet,
    /// Steel drum with bands.
    Drum { tone: f32 },
    /// Yard asphalt; canvas maps world like the floor.
    Asphalt {
        x_min: f64,
        y_max: f64,
        markings: Vec<Marking>,
    },
    /// Poured concrete (pads, walls, pillars).
    Concrete { tone: f32 },
    /// Painted tank shell: weld seams, rust streaks, stencils.
    TankShell { tone: f32 },
    /// Pipe: colour bands, flanges and flow labels along V.
    Pipe { tone: f32 },
    /// Corrugated building wall with windows, doors and signs.
    BuildingWall { tone: f32 },
    /// Shipping container side.
    Container { tone: f32 },
}

fn uniform(rng: &mut ChaCha8Rng, lo: f64, hi: f64) -> f64 {
    if hi > lo {
        rng.random_range(lo..hi)
    } else {
        lo
    }
}

fn uniform_f32(rng: &mut ChaCha8Rng, lo: f32, hi: f32) -> f32 {
    if hi > lo {
        rng.random_range(lo..hi)
    } else {
        lo
    }
}

/// Log-uniform in [lo, hi).
fn log_uniform(rng: &mut ChaCha8Rng, lo: f64, hi: f64) -> f64 {
    (uniform(rng, lo.ln(), hi.ln())).exp()
}

/// Shapes at every octave from `min_size` to `max_size` (m): each octave covers about `fill`
/// of the area with rectangles, discs and tilted rectangles of random tone around `base`.
fn multiscale_shapes(
    canvas: &mut Canvas,
    rng: &mut ChaCha8Rng,
    min_size: f64,
    max_size: f64,
    fill: f64,
    base: f32,
    contrast: f32,
) {
    let (w, h) = canvas.size_m();
    let max_size = max_size.min(0.6 * w.max(h));
    let mut size = min_size;
    while size <= max_size {
        let count = ((fill * w * h / (size * size)).round() as usize).min(200_000);
        for _ in 0..count {
            let sw = size * uniform(rng, 0.5, 2.0);
            let sh = size * uniform(rng, 0.5, 2.0);
            let x = uniform(rng, -0.2 * sw, w);
            let y = uniform(rng, -0.2 * sh, h);
            let value = (base + uniform_f32(rng, -contrast, contrast)).clamp(0.02, 0.98);
            let alpha = uniform_f32(rng, 0.5, 1.0);
            match rng.random_range(0..10) {
                0..=6 => canvas.rect(x, y, x + sw, y + sh, value, alpha),
                7 | 8 => canvas.disc(x, y, 0.5 * sw, value, alpha),
                _ => canvas.rotated_rect(
                    x,
                    y,
                    0.5 * sw,
                    0.25 * sh,
                    uniform(rng, 0.0, PI),
                    value,
                    alpha,
                ),
            }
        }
        size *= 2.0;
    }
}

/// Rows of "words" (small dark blocks) in a box: printed text as a camera sees it.
#[allow(clippy::too_many_arguments)]
fn text_block(
    canvas: &mut Canvas,
    rng: &mut ChaCha8Rng,
    x: f64,
    y: f64,
    w: f64,
    h: f64,
    glyph: f64,
    value: f32,
) {
    let line = glyph * 1.6;
    let mut row_y = y;
    while row_y + glyph <= y + h {
        let mut col_x = x;
        let row_end = x + w * uniform(rng, 0.5, 1.0);
        while col_x < row_end {
            let word = glyph * 0.6 * rng.random_range(2..8) as f64;
            let word_end = (col_x + word).min(row_end);
            // Glyphs: blocks with gaps, so words have internal corners.
            let mut gx = col_x;
            while gx < word_end {
                let gw = glyph * uniform(rng, 0.35, 0.6);
                let tall = if rng.random_range(0..4) == 0 {
                    1.0
                } else {
                    0.7
                };
                canvas.rect(
                    gx,
                    row_y + glyph * (1.0 - tall),
                    (gx + gw).min(word_end),
                    row_y + glyph,
                    value,
                    0.95,
                );
                gx += gw + glyph * 0.15;
            }
            col_x = word_end + glyph * 0.7;
        }
        row_y += line;
    }
}

/// A white label with a border, a barcode and text.
fn label(canvas: &mut Canvas, rng: &mut ChaCha8Rng, x: f64, y: f64, w: f64, h: f64) {
    let paper = uniform_f32(rng, 0.82, 0.95);
    canvas.rect(x, y, x + w, y + h, paper, 1.0);
    let ink = uniform_f32(rng, 0.05, 0.2);
    let margin = 0.08 * w.min(h);
    // Barcode on the lower third.
    let mut bx = x + margin;
    let bar_top = y + h * 0.62;
    while bx < x + w - margin {
        let bw = w * 0.012 * rng.random_range(1..4) as f64;
        if rng.random_range(0..2) == 0 {
            canvas.rect(
                bx,
                bar_top,
                (bx + bw).min(x + w - margin),
                y + h - margin,
                ink,
                1.0,
            );
        }
        bx += bw;
    }
    text_block(
        canvas,
        rng,
        x + margin,
        y + margin,
        w - 2.0 * margin,
        h * 0.5 - margin,
        (h * 0.09).max(0.006),
        ink,
    );
}

/// A poster/sign: coloured field, a big symbol (disc or block), text.
fn sign(canvas: &mut Canvas, rng: &mut ChaCha8Rng, x: f64, y: f64, w: f64, h: f64) {
    let field = uniform_f32(rng, 0.1, 0.9);
    canvas.rect(x, y, x + w, y + h, field, 1.0);
    let ink = if field > 0.5 {
        uniform_f32(rng, 0.02, 0.25)
    } else {
        uniform_f32(rng, 0.75, 0.98)
    };
    let border = 0.04 * w.min(h);
    canvas.rect(
        x + border,
        y + border,
        x + w - border,
        y + 2.0 * border,
        ink,
        1.0,
    );
    let symbol = 0.35 * w.min(h);
    match rng.random_range(0..3) {
        0 => canvas.disc(x + w * 0.3, y + h * 0.4, symbol * 0.5, ink, 1.0),
        1 => canvas.rotated_rect(
            x + w * 0.3,
            y + h * 0.4,
            symbol * 0.5,
            symbol * 0.5,
            PI / 4.0,
            ink,
            1.0,
        ),
        _ => canvas.rect(
            x + w * 0.3 - symbol * 0.5,
            y + h * 0.4 - symbol * 0.5,
            x + w * 0.3 + symbol * 0.5,
            y + h * 0.4 + symbol * 0.5,
            ink,
            1.0,
        ),
    }
    text_block(
        canvas,
        rng,
        x + w * 0.55,
        y + h * 0.2,
        w * 0.4,
        h * 0.6,
        (h * 0.06).max(0.01),
        ink,
    );
}

/// Floor/road markings (solid) given in world coordinates.
fn markings(canvas: &mut Canvas, x_min: f64, y_max: f64, markings: &[Marking], value: f32) {
    for &([x0, y0, x1, y1], width) in markings {
        let (cx0, cy0, cx1, cy1) = (x0 - x_min, y_max - y0, x1 - x_min, y_max - y1);
        let length = (cx1 - cx0).hypot(cy1 - cy0);
        let angle = (cy1 - cy0).atan2(cx1 - cx0);
        if (cx1 - cx0).abs() < 1e-9 {
            canvas.rect(
                cx0 - 0.5 * width,
                cy0.min(cy1),
                cx0 + 0.5 * width,
                cy0.max(cy1),
                value,
                0.9,
            );
        } else if (cy1 - cy0).abs() < 1e-9 {
            canvas.rect(
                cx0.min(cx1),
                cy0 - 0.5 * width,
                cx0.max(cx1),
                cy0 + 0.5 * width,
                value,
                0.9,
            );
        } else {
            canvas.rotated_rect(
                0.5 * (cx0 + cx1),
                0.5 * (cy0 + cy1),
                0.5 * length,
                0.5 * width,
                angle,
                value,
                0.9,
            );
        }
    }
}

/// Paints `material` on the canvas (initialised to 0.5).
pub(crate) fn paint(material: &Material, canvas: &mut Canvas, rng: &mut ChaCha8Rng) {
    let (w, h) = canvas.size_m();
    match material {
        Material::ConcreteFloor {
            x_min,
            y_max,
            markings: lines,
        } => {
            fill(canvas, 0.52);
            canvas.value_noise(3.0, 0.08, rng);
            canvas.value_noise(0.6, 0.05, rng);
            canvas.value_noise(0.12, 0.035, rng);
            canvas.grain(0.04, rng);
            // Slab joints every 4-6 m.
            let mut x = uniform(rng, 1.0, 4.0);
            while x < w {
                canvas.rect(x, 0.0, x + 0.008, h, 0.3, 0.8);
                x += uniform(rng, 4.0, 6.0);
            }
            let mut y = uniform(rng, 1.0, 4.0);
            while y < h {
                canvas.rect(0.0, y, w, y + 0.008, 0.3, 0.8);
                y += uniform(rng, 4.0, 6.0);
            }
            // Stains, scuffs, debris, tape pieces.
            for _ in 0..(w * h * 0.3) as usize {
                let r = log_uniform(rng, 0.1, 0.9);
                canvas.disc(
                    uniform(rng, 0.0, w),
                    uniform(rng, 0.0, h),
                    r,
                    uniform_f32(rng, 0.25, 0.45),
                    uniform_f32(rng, 0.15, 0.4),
                );
            }
            multiscale_shapes(canvas, rng, 0.03, 0.5, 0.025, 0.5, 0.25);
            for _ in 0..(w * h * 0.05) as usize {
                let (lw, lh) = (uniform(rng, 0.15, 0.5), uniform(rng, 0.1, 0.3));
                let (lx, ly) = (uniform(rng, 0.0, w - lw), uniform(rng, 0.0, h - lh));
                label(canvas, rng, lx, ly, lw, lh);
            }
            self::markings(canvas, *x_min, *y_max, lines, 0.85);
            // Zone numbers stencilled on the floor.
            for _ in 0..(w * h / 20.0) as usize {
                let (sx, sy) = (uniform(rng, 0.0, w - 1.0), uniform(rng, 0.0, h - 0.4));
                text_block(canvas, rng, sx, sy, 1.0, 0.35, 0.25, 0.88);
            }
        }
        Material::HallWall => {
            fill(canvas, 0.68);
            canvas.value_noise(2.0, 0.05, rng);
            canvas.value_noise(0.3, 0.03, rng);
            canvas.grain(0.03, rng);
            // Kick band at the bottom 1.2 m, panel seams.
            canvas.rect(0.0, h - 1.2, w, h, 0.38, 1.0);
            canvas.rect(0.0, h - 1.25, w, h - 1.2, 0.9, 1.0);
            let mut x = uniform(rng, 0.0, 1.2);
            while x < w {
                canvas.rect(x, 0.0, x + 0.015, h, 0.45, 0.7);
                x += uniform(rng, 1.0, 1.3);
            }
            canvas.rect(0.0, h * 0.35, w, h * 0.35 + 0.015, 0.45, 0.7);
            // Doors.
            let mut x = uniform(rng, 1.0, 6.0);
            while x < w - 3.0 {
                let dw = uniform(rng, 1.0, 3.5);
                let dh = if dw > 2.0 {
                    uniform(rng, 3.0, 4.5)
                } else {
                    2.2
                };
                canvas.rect(x, h - dh, x + dw, h, uniform_f32(rng, 0.15, 0.5), 1.0);
                canvas.rect(
                    x + 0.1 * dw,
                    h - dh + 0.2,
                    x + 0.9 * dw,
                    h - dh + 0.6,
                    0.85,
                    1.0,
                );
                canvas.rect(x + 0.8 * dw, h - 1.1, x + 0.85 * dw, h - 0.95, 0.9, 1.0);
                x += dw + uniform(rng, 4.0, 9.0);
            }
            // Posters and signs, fire points.
            for _ in 0..(w * 0.6) as usize {
                let (sw, sh) = (uniform(rng, 0.3, 1.4), uniform(rng, 0.3, 1.0));
                let (sx, sy) = (uniform(rng, 0.0, w - sw), uniform(rng, 0.5, h - 1.3 - sh));
                sign(canvas, rng, sx, sy, sw, sh);
            }
            for _ in 0..(w * 0.15) as usize {
                let sx = uniform(rng, 0.0, w - 0.3);
                canvas.rect(sx, h - 1.8, sx + 0.25, h - 1.3, 0.25, 1.0);
                canvas.rect(sx + 0.08, h - 1.75, sx + 0.17, h - 1.45, 0.7, 1.0);
            }
            // Conduits.
            for _ in 0..3 {
                let cy = uniform(rng, 0.3, h * 0.6);
                canvas.rect(
                    0.0,
                    cy,
                    w,
                    cy + uniform(rng, 0.03, 0.1),
                    uniform_f32(rng, 0.3, 0.8),
                    1.0,
                );
            }
            multiscale_shapes(canvas, rng, 0.03, 0.3, 0.015, 0.6, 0.25);
        }
        Material::Ceiling => {
            fill(canvas, 0.3);
            canvas.value_noise(2.0, 0.05, rng);
            canvas.grain(0.03, rng);
            let mut y = uniform(rng, 0.5, 2.0);
            while y < h {
                canvas.rect(0.0, y, w, y + 0.3, 0.18, 1.0);
                let mut x = uniform(rng, 0.5, 3.0);
                while x < w - 1.2 {
                    canvas.rect(x, y + 0.8, x + 1.2, y + 1.1, 0.98, 1.0);
                    x += uniform(rng, 3.0, 5.0);
                }
                y += uniform(rng, 3.0, 4.0);
            }
        }
        Material::Steel { tone, labels } => {
            fill(canvas, *tone);
            canvas.value_noise(0.5, 0.04, rng);
            canvas.grain(0.03, rng);
            multiscale_shapes(canvas, rng, 0.01, 0.08, 0.04, *tone, 0.3);
            if *labels {
                let mut x = uniform(rng, 0.1, 0.5);
                while x < w - 0.15 {
                    let lw = uniform(rng, 0.1, 0.18);
                    label(canvas, rng, x, 0.1 * h, lw, 0.8 * h);
                    x += lw + uniform(rng, 0.4, 1.0);
                }
            }
        }
        Material::Deck => {
            fill(canvas, 0.6);
            canvas.value_noise(0.3, 0.06, rng);
            canvas.grain(0.05, rng);
            multiscale_shapes(canvas, rng, 0.02, 0.2, 0.03, 0.6, 0.25);
        }
        Material::Cardboard { tone } => {
            fill(canvas, *tone);
            canvas.value_noise(0.4, 0.04, rng);
            canvas.grain(0.03, rng);
            // Tape across the middle, printed blocks, a label or two.
            let tape = uniform(rng, 0.04, 0.06);
            canvas.rect(
                0.0,
                0.5 * h - tape,
                w,
                0.5 * h + tape,
                (*tone + 0.12).min(0.95),
                0.9,
            );
            multiscale_shapes(canvas, rng, 0.015, 0.15, 0.03, *tone, 0.35);
            if w > 0.2 && h > 0.15 {
                for _ in 0..rng.random_range(1..3) {
                    let lw = uniform(rng, 0.08, (0.5 * w).max(0.09));
                    let lh = lw * uniform(rng, 0.5, 0.9);
                    if lw < w && lh < h {
                        let (lx, ly) = (uniform(rng, 0.0, w - lw), uniform(rng, 0.0, h - lh));
                        label(canvas, rng, lx, ly, lw, lh);
                    }
                }
                let s = 0.2 * w.min(h);
                let (sx, sy) = (uniform(rng, 0.0, w - s), uniform(rng, 0.0, h - s));
                let ink = uniform_f32(rng, 0.05, 0.3);
                text_block(canvas, rng, sx, sy, s * 2.0, s, s * 0.3, ink);
            }
        }
        Material::Pallet => {
            fill(canvas, 0.2);
            let slats = 3;
            for k in 0..slats {
                let x0 = w * (k as f64 / (slats - 1) as f64) * 0.85;
                canvas.rect(x0, 0.0, x0 + 0.15 * w, h, uniform_f32(rng, 0.5, 0.7), 1.0);
            }
            canvas.rect(0.0, 0.0, w, 0.25 * h, 0.62, 1.0);
            canvas.value_noise(0.1, 0.06, rng);
            canvas.grain(0.05, rng);
        }
        Material::Drum { tone } => {
            fill(canvas, *tone);
            canvas.value_noise(0.3, 0.05, rng);
            canvas.grain(0.03, rng);
            for band in [0.1, 0.45, 0.8] {
                canvas.rect(0.0, h * band, w, h * band + 0.03, tone * 0.6, 1.0);
            }
            let lw = 0.25 * w;
            let lx = uniform(rng, 0.0, w - lw);
            label(canvas, rng, lx, 0.2 * h, lw, 0.2 * h);
        }
        Material::Asphalt {
            x_min,
            y_max,
            markings: lines,
        } => {
            fill(canvas, 0.34);
            canvas.value_noise(4.0, 0.06, rng);
            canvas.value_noise(0.8, 0.05, rng);
            canvas.value_noise(0.15, 0.04, rng);
            canvas.grain(0.07, rng);
            // Patches, oil stains, cracks, manholes, gravel.
            for _ in 0..(w * h * 0.02) as usize {
                let (pw, ph) = (log_uniform(rng, 0.5, 3.0), log_uniform(rng, 0.5, 3.0));
                let (px, py) = (uniform(rng, 0.0, w), uniform(rng, 0.0, h));
                canvas.rect(px, py, px + pw, py + ph, uniform_f32(rng, 0.25, 0.45), 0.8);
            }
            for _ in 0..(w * h * 0.05) as usize {
                canvas.disc(
                    uniform(rng, 0.0, w),
                    uniform(rng, 0.0, h),
                    log_uniform(rng, 0.1, 0.8),
                    0.18,
                    uniform_f32(rng, 0.2, 0.5),
                );
            }
            for _ in 0..(w * h * 0.05) as usize {
                let (mut cx, mut cy) = (uniform(rng, 0.0, w), uniform(rng, 0.0, h));
                let mut angle = uniform(rng, 0.0, 2.0 * PI);
                for _ in 0..rng.random_range(3..10) {
                    let l = uniform(rng, 0.1, 0.4);
                    canvas.rotated_rect(cx, cy, 0.5 * l, 0.006, angle, 0.15, 0.8);
                    cx += l * angle.cos();
                    cy += l * angle.sin();
                    angle += uniform(rng, -0.6, 0.6);
                }
            }
            for _ in 0..(w * h * 0.004).ceil() as usize {
                let (mx, my) = (uniform(rng, 0.5, w - 0.5), uniform(rng, 0.5, h - 0.5));
                canvas.disc(mx, my, 0.35, 0.22, 1.0);
                canvas.ring(mx, my, 0.35, 0.04, 0.5, 1.0);
                canvas.rect(mx - 0.2, my - 0.03, mx + 0.2, my + 0.03, 0.4, 1.0);
            }
            multiscale_shapes(canvas, rng, 0.03, 0.4, 0.03, 0.38, 0.25);
            self::markings(canvas, *x_min, *y_max, lines, 0.85);
            for _ in 0..(w * h / 40.0) as usize {
                let (sx, sy) = (uniform(rng, 0.0, w - 1.5), uniform(rng, 0.0, h - 0.6));
                text_block(canvas, rng, sx, sy, 1.5, 0.5, 0.4, 0.85);
            }
        }
        Material::Concrete { tone } => {
            fill(canvas, *tone);
            canvas.value_noise(1.5, 0.06, rng);
            canvas.value_noise(0.2, 0.04, rng);
            canvas.grain(0.05, rng);
            // Formwork joints and tie holes.
            let mut y = uniform(rng, 0.2, 1.2);
            while y < h {
                canvas.rect(0.0, y, w, y + 0.01, tone * 0.7, 0.8);
                y += uniform(rng, 1.0, 1.5);
            }
            for _ in 0..(w * h * 0.8) as usize {
                canvas.disc(
                    uniform(rng, 0.0, w),
                    uniform(rng, 0.0, h),
                    0.015,
                    tone * 0.5,
                    1.0,
                );
            }
            multiscale_shapes(canvas, rng, 0.04, 0.6, 0.03, *tone, 0.3);
            for _ in 0..(w * h * 0.03).ceil() as usize {
                let (sw, sh) = (uniform(rng, 0.4, 1.2), uniform(rng, 0.3, 0.8));
                if sw < w && sh < h {
                    let (sx, sy) = (uniform(rng, 0.0, w - sw), uniform(rng, 0.0, h - sh));
                    sign(canvas, rng, sx, sy, sw, sh);
                }
            }
        }
        Material::TankShell { tone } => {
            fill(canvas, *tone);
            canvas.value_noise(3.0, 0.05, rng);
            canvas.value_noise(0.5, 0.03, rng);
            canvas.grain(0.03, rng);
            // Weld rings every ~2 m, staggered vertical seams.
            let mut y = uniform(rng, 0.5, 2.0);
            let mut offset = 0.0;
            while y < h {
                canvas.rect(0.0, y, w, y + 0.02, tone * 0.7, 1.0);
                let mut x = offset;
                while x < w {
                    canvas.rect(x, y, x + 0.015, (y + 2.0).min(h), tone * 0.75, 1.0);
                    x += 2.5;
                }
                offset = (offset + 1.25) % 2.5;
                y += uniform(rng, 1.8, 2.4);
            }
            // Rust streaks below the seams.
            for _ in 0..(w * h * 0.15) as usize {
                let (sx, sy) = (uniform(rng, 0.0, w), uniform(rng, 0.0, h));
                let sw = uniform(rng, 0.02, 0.12);
                let sh = uniform(rng, 0.2, 1.5);
                canvas.rect(
                    sx,
                    sy,
                    sx + sw,
                    sy + sh,
                    tone * uniform_f32(rng, 0.45, 0.75),
                    uniform_f32(rng, 0.3, 0.7),
                );
            }
            // Stencilled tag and warning signs.
            let tag = uniform(rng, 0.5, 0.9);
            let (tx, ty) = (
                uniform(rng, 0.0, w * 0.5),
                uniform(rng, 0.5, (h * 0.4).max(0.6)),
            );
            text_block(canvas, rng, tx, ty, tag * 4.0, tag * 1.4, tag, 0.08);
            for _ in 0..(w * 0.2).ceil() as usize {
                let s = uniform(rng, 0.4, 0.8);
                let (sx, sy) = (uniform(rng, 0.0, w - s), uniform(rng, 0.2, h - s));
                sign(canvas, rng, sx, sy, s * 1.3, s);
            }
            multiscale_shapes(canvas, rng, 0.04, 0.5, 0.02, *tone, 0.3);
        }
        Material::Pipe { tone } => {
            fill(canvas, *tone);
            canvas.value_noise(1.0, 0.04, rng);
            canvas.grain(0.03, rng);
            // Along V (the axis): flanges, colour bands, flow labels.
            let mut y = uniform(rng, 0.5, 3.0);
            while y < h {
                canvas.rect(0.0, y, w, y + 0.06, tone * 0.55, 1.0);
                if rng.random_range(0..2) == 0 {
                    let band = uniform_f32(rng, 0.1, 0.9);
                    let by = y + uniform(rng, 0.5, 1.5);
                    canvas.rect(0.0, by, w, by + 0.15, band, 1.0);
                    let lx = uniform(rng, 0.0, 0.5 * w);
                    label(canvas, rng, lx, by + 0.25, 0.3 * w, 0.3);
                }
                y += uniform(rng, 3.0, 7.0);
            }
            multiscale_shapes(canvas, rng, 0.03, 0.3, 0.02, *tone, 0.3);
        }
        Material::BuildingWall { tone } => {
            fill(canvas, *tone);
            canvas.value_noise(3.0, 0.05, rng);
            canvas.grain(0.03, rng);
            // Corrugation (low contrast, so it is not a repeated corner field).
            let mut x = 0.0;
            while x < w {
                canvas.rect(x, 0.0, x + 0.08, h, tone * 0.92, 1.0);
                x += 0.25;
            }
            // Windows in irregular rows, doors, downpipes, signs.
            let mut wy = uniform(rng, 0.8, 1.8);
            while wy < h - 3.0 {
                let mut wx = uniform(rng, 0.5, 3.0);
                let (ww, wh) = (uniform(rng, 0.8, 2.5), uniform(rng, 0.8, 1.6));
                while wx < w - ww {
                    if rng.random_range(0..5) != 0 {
                        canvas.rect(
                            wx - 0.05,
                            wy - 0.05,
                            wx + ww + 0.05,
                            wy + wh + 0.05,
                            0.85,
                            1.0,
                        );
                        canvas.rect(wx, wy, wx + ww, wy + wh, uniform_f32(rng, 0.08, 0.3), 1.0);
                        canvas.rect(
                            wx + 0.5 * ww - 0.03,
                            wy,
                            wx + 0.5 * ww + 0.03,
                            wy + wh,
                            0.8,
                            1.0,
                        );
                    }
                    wx += ww + uniform(rng, 1.0, 3.0);
                }
                wy += wh + uniform(rng, 1.5, 3.0);
            }
            let mut dx = uniform(rng, 1.0, 8.0);
            while dx < w - 5.0 {
                let dw = uniform(rng, 1.2, 5.0);
                let dh = if dw > 2.5 {
                    uniform(rng, 3.5, 5.0).min(h - 0.5)
                } else {
                    2.3
                };
                canvas.rect(dx, h - dh, dx + dw, h, uniform_f32(rng, 0.2, 0.6), 1.0);
                if dw > 2.5 {
                    let mut sy = h - dh;
                    while sy < h {
                        canvas.rect(dx, sy, dx + dw, sy + 0.02, 0.15, 0.6);
                        sy += 0.3;
                    }
                }
                dx += dw + uniform(rng, 5.0, 12.0);
            }
            for _ in 0..(w / 6.0).ceil() as usize {
                let px = uniform(rng, 0.0, w - 0.15);
                canvas.rect(px, 0.0, px + 0.12, h, tone * 0.6, 1.0);
            }
            for _ in 0..(w / 5.0).ceil() as usize {
                let (sw, sh) = (uniform(rng, 0.6, 2.5), uniform(rng, 0.4, 1.2));
                if sw < w && sh < h {
                    let (sx, sy) = (
                        uniform(rng, 0.0, w - sw),
                        uniform(rng, 0.3, (h - sh).max(0.31)),
                    );
                    sign(canvas, rng, sx, sy, sw, sh);
                }
            }
            multiscale_shapes(canvas, rng, 0.05, 0.6, 0.02, *tone, 0.3);
        }
        Material::Container { tone } => {
            fill(canvas, *tone);
            canvas.value_noise(1.0, 0.05, rng);
            canvas.grain(0.04, rng);
            let mut x = 0.0;
            while x < w {
                canvas.rect(x, 0.0, x + 0.1, h, tone * 0.85, 1.0);
                x += 0.3;
            }
            canvas.rect(0.0, 0.0, w, 0.1, tone * 0.7, 1.0);
            canvas.rect(0.0, h - 0.12, w, h, tone * 0.7, 1.0);
            for _ in 0..(w * h * 0.3) as usize {
                let (rx, ry) = (uniform(rng, 0.0, w), uniform(rng, 0.0, h));
                let r = log_uniform(rng, 0.03, 0.4);
                canvas.disc(
                    rx,
                    ry,
                    r,
                    tone * uniform_f32(rng, 0.4, 0.7),
                    uniform_f32(rng, 0.3, 0.7),
                );
            }
            let tag = uniform(rng, 0.12, 0.25);
            let tx = uniform(rng, 0.2, (w * 0.5).max(0.3));
            text_block(
                canvas,
                rng,
                tx,
                0.3,
                tag * 10.0,
                tag * 3.5,
                tag,
                if *tone > 0.5 { 0.1 } else { 0.9 },
            );
            if w > 3.0 {
                let lw = 0.4;
                let (lx, ly) = (uniform(rng, 0.0, w - lw), uniform(rng, 0.5, h - 0.6));
                label(canvas, rng, lx, ly, lw, 0.3);
            }
            multiscale_shapes(canvas, rng, 0.04, 0.3, 0.02, *tone, 0.3);
        }
    }
}

fn fill(canvas: &mut Canvas, value: f32) {
    canvas.data.fill(value);
}
