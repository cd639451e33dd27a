//! A CPU renderer for egui's output: the tessellated meshes rasterised into an RGBA image with
//! per-vertex colours, bilinear texture sampling and premultiplied-alpha blending (what egui's
//! GPU back-ends do, minus the GPU). It makes headless screenshots and the software-path frame
//! time measurable on a machine without any GPU or display.

use std::collections::HashMap;
use std::time::{Duration, Instant};

use egui::epaint::textures::TexturesDelta;
use egui::epaint::{ClippedPrimitive, ImageData, Primitive, TextureId, Vertex};
use egui::{Color32, Pos2, Rect, Vec2};

struct Texture {
    width: usize,
    height: usize,
    pixels: Vec<Color32>,
}

impl Texture {
    /// Bilinear sample at normalised `uv`, clamped at the edges; premultiplied RGBA as f32.
    fn sample(&self, uv: Pos2) -> [f32; 4] {
        let x = (uv.x * self.width as f32 - 0.5).clamp(0.0, (self.width - 1) as f32);
        let y = (uv.y * self.height as f32 - 0.5).clamp(0.0, (self.height - 1) as f32);
        let (x0, y0) = (x.floor() as usize, y.floor() as usize);
        let (x1, y1) = ((x0 + 1).min(self.width - 1), (y0 + 1).min(self.height - 1));
        let (fx, fy) = (x - x0 as f32, y - y0 as f32);
        let at = |x: usize, y: usize| self.pixels[y * self.width + x].to_array();
        let (a, b, c, d) = (at(x0, y0), at(x1, y0), at(x0, y1), at(x1, y1));
        let mut out = [0.0; 4];
        for k in 0..4 {
            let top = f32::from(a[k]) * (1.0 - fx) + f32::from(b[k]) * fx;
            let bottom = f32::from(c[k]) * (1.0 - fx) + f32::from(d[k]) * fx;
            out[k] = top * (1.0 - fy) + bottom * fy;
        }
        out
    }
}

/// An RGBA8 image the renderer draws into (opaque once cleared).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Canvas {
    pub width: usize,
    pub height: usize,
    /// Premultiplied RGBA, row by row from the top.
    pub pixels: Vec<[u8; 4]>,
}

impl Canvas {
    pub fn new(width: usize, height: usize, clear: Color32) -> Self {
        Self {
            width,
            height,
            pixels: vec![clear.to_array(); width * height],
        }
    }

    pub fn to_image(&self) -> image::RgbaImage {
        let raw: Vec<u8> = self.pixels.iter().flatten().copied().collect();
        image::RgbaImage::from_raw(self.width as u32, self.height as u32, raw)
            .expect("a canvas holds width × height pixels")
    }
}

/// Textures egui asked for, kept across frames (the font atlas is sent once, then patched).
#[derive(Default)]
pub struct SoftwareRenderer {
    textures: HashMap<TextureId, Texture>,
}

impl std::fmt::Debug for SoftwareRenderer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SoftwareRenderer")
            .field("textures", &self.textures.len())
            .finish()
    }
}

impl SoftwareRenderer {
    /// New and patched textures, before painting.
    pub fn set_textures(&mut self, delta: &TexturesDelta) {
        for (id, deltas) in &delta.set {
            for image_delta in deltas {
                self.set_texture(*id, image_delta);
            }
        }
    }

    fn set_texture(&mut self, id: TextureId, image_delta: &egui::epaint::ImageDelta) {
        let ImageData::Color(image) = &image_delta.image;
        let [w, h] = image.size;
        match image_delta.pos {
            None => {
                self.textures.insert(
                    id,
                    Texture {
                        width: w,
                        height: h,
                        pixels: image.pixels.clone(),
                    },
                );
            }
            Some([x0, y0]) => {
                if let Some(texture) = self.textures.get_mut(&id) {
                    for y in 0..h {
                        for x in 0..w {
                            let (tx, ty) = (x0 + x, y0 + y);
                            if tx < texture.width && ty < texture.height {
                                texture.pixels[ty * texture.width + tx] = image.pixels[y * w + x];
                            }
                        }
                    }
                }
            }
        }
    }

    /// Textures egui freed, after painting.
    pub fn free_textures(&mut self, delta: &TexturesDelta) {
        for id in &delta.free {
            self.textures.remove(id);
        }
    }

    /// Paints the primitives (coordinates in points, `pixels_per_point` pixels each).
    pub fn paint(
        &self,
        canvas: &mut Canvas,
        primitives: &[ClippedPrimitive],
        pixels_per_point: f32,
    ) {
        for primitive in primitives {
            let Primitive::Mesh(mesh) = &primitive.primitive else {
                continue; // paint callbacks are GPU-only; the viewer has none
            };
            let clip = Rect::from_min_max(
                (primitive.clip_rect.min.to_vec2() * pixels_per_point).to_pos2(),
                (primitive.clip_rect.max.to_vec2() * pixels_per_point).to_pos2(),
            );
            let texture = self.textures.get(&mesh.texture_id);
            let triangles: Vec<&[u32]> = mesh.indices.chunks_exact(3).collect();
            let mut i = 0;
            while i < triangles.len() {
                // Two triangles making a flat axis-aligned rectangle (fills, map points) are
                // filled as one: most of a frame's pixels, at a fraction of the cost.
                if let Some(pair) = triangles.get(i..i + 2)
                    && let Some((rect, source)) =
                        flat_rectangle(mesh, pair, texture, pixels_per_point)
                {
                    fill_rectangle(canvas, clip, rect, &source);
                    i += 2;
                    continue;
                }
                let triangle = triangles[i];
                i += 1;
                let vertex = |i: u32| mesh.vertices.get(i as usize).copied();
                let (Some(a), Some(b), Some(c)) = (
                    vertex(triangle[0]),
                    vertex(triangle[1]),
                    vertex(triangle[2]),
                ) else {
                    continue;
                };
                rasterise(canvas, clip, texture, [a, b, c], pixels_per_point);
            }
        }
    }
}

/// The rectangle (in pixels) and premultiplied colour of two triangles that share a diagonal
/// and cover an axis-aligned rectangle in one colour and one texel.
fn flat_rectangle(
    mesh: &egui::Mesh,
    pair: &[&[u32]],
    texture: Option<&Texture>,
    ppp: f32,
) -> Option<(Rect, [f32; 4])> {
    let mut distinct = [pair[0][0], pair[0][1], pair[0][2], 0];
    // The second triangle must add exactly one vertex to the first's three.
    let mut added = None;
    for &i in pair[1] {
        if !distinct[..3].contains(&i) {
            if added.is_some() {
                return None;
            }
            added = Some(i);
        }
    }
    distinct[3] = added?;
    if distinct[0] == distinct[1] || distinct[1] == distinct[2] || distinct[0] == distinct[2] {
        return None;
    }
    let mut vertices = [Vertex::default(); 4];
    for (slot, &i) in vertices.iter_mut().zip(&distinct) {
        *slot = *mesh.vertices.get(i as usize)?;
    }
    let first = vertices[0];
    if vertices
        .iter()
        .any(|v| v.color != first.color || v.uv != first.uv)
    {
        return None;
    }
    let xs = vertices.map(|v| v.pos.x * ppp);
    let ys = vertices.map(|v| v.pos.y * ppp);
    let (x_lo, x_hi) = (
        xs.into_iter().fold(f32::INFINITY, f32::min),
        xs.into_iter().fold(f32::NEG_INFINITY, f32::max),
    );
    let (y_lo, y_hi) = (
        ys.into_iter().fold(f32::INFINITY, f32::min),
        ys.into_iter().fold(f32::NEG_INFINITY, f32::max),
    );
    // The four vertices on the box's four corners, one each, and the shared edge a diagonal:
    // then the two triangles tile the box exactly. (A line's tessellation has pairs of
    // vertices at one place, which make degenerate "boxes" of two points otherwise.)
    let corner = |x: f32, y: f32| usize::from(x == x_hi) + 2 * usize::from(y == y_hi);
    let mut seen = [false; 4];
    for (&x, &y) in xs.iter().zip(&ys) {
        if (x != x_lo && x != x_hi) || (y != y_lo && y != y_hi) || x_lo == x_hi || y_lo == y_hi {
            return None;
        }
        let c = corner(x, y);
        if seen[c] {
            return None;
        }
        seen[c] = true;
    }
    let mut shared = pair[0].iter().copied().filter(|i| pair[1].contains(i));
    let (Some(a), Some(b), None) = (shared.next(), shared.next(), shared.next()) else {
        return None;
    };
    let (a, b) = (&mesh.vertices[a as usize], &mesh.vertices[b as usize]);
    if a.pos.x == b.pos.x || a.pos.y == b.pos.y {
        return None;
    }
    let texel = texture.map_or([255.0; 4], |t| t.sample(first.uv));
    let colour = first.color.to_array().map(f32::from);
    let source = std::array::from_fn(|k| colour[k] * texel[k] / 255.0);
    Some((
        Rect::from_min_max(Pos2::new(x_lo, y_lo), Pos2::new(x_hi, y_hi)),
        source,
    ))
}

/// Blends `source` into the pixels whose centres are in `rect` and in `clip`.
fn fill_rectangle(canvas: &mut Canvas, clip: Rect, rect: Rect, source: &[f32; 4]) {
    let rect = rect.intersect(clip);
    // Pixel x is covered when its centre x + 0.5 is in [min, max).
    let first = |v: f32| (v - 0.5).ceil().max(0.0) as usize;
    let (x0, x1) = (first(rect.min.x), first(rect.max.x).min(canvas.width));
    let (y0, y1) = (first(rect.min.y), first(rect.max.y).min(canvas.height));
    if x0 >= x1 || y0 >= y1 {
        return;
    }
    if source[3] >= 254.5 {
        let pixel = source.map(|v| v.round().clamp(0.0, 255.0) as u8);
        for y in y0..y1 {
            canvas.pixels[y * canvas.width + x0..y * canvas.width + x1].fill(pixel);
        }
        return;
    }
    for y in y0..y1 {
        for dst in &mut canvas.pixels[y * canvas.width + x0..y * canvas.width + x1] {
            blend(dst, source);
        }
    }
}

fn edge(a: Vec2, b: Vec2, p: Vec2) -> f32 {
    (b.x - a.x) * (p.y - a.y) - (b.y - a.y) * (p.x - a.x)
}

/// One triangle, sampled at pixel centres; shared edges are owned by one side only (a top-left
/// rule) so that anti-aliasing feathers are not blended twice.
fn rasterise(canvas: &mut Canvas, clip: Rect, texture: Option<&Texture>, v: [Vertex; 3], ppp: f32) {
    let p = v.map(|v| v.pos.to_vec2() * ppp);
    let area = edge(p[0], p[1], p[2]);
    if !area.is_finite() || area.abs() < 1e-12 {
        return;
    }
    // Counter-clockwise in screen coordinates (y down), whatever the input order.
    let (p, v) = if area < 0.0 {
        ([p[0], p[2], p[1]], [v[0], v[2], v[1]])
    } else {
        (p, v)
    };
    let area = area.abs();
    let min_x = p
        .iter()
        .map(|q| q.x)
        .fold(f32::INFINITY, f32::min)
        .max(clip.min.x)
        .max(0.0);
    let max_x = p
        .iter()
        .map(|q| q.x)
        .fold(f32::NEG_INFINITY, f32::max)
        .min(clip.max.x)
        .min(canvas.width as f32);
    let min_y = p
        .iter()
        .map(|q| q.y)
        .fold(f32::INFINITY, f32::min)
        .max(clip.min.y)
        .max(0.0);
    let max_y = p
        .iter()
        .map(|q| q.y)
        .fold(f32::NEG_INFINITY, f32::max)
        .min(clip.max.y)
        .min(canvas.height as f32);
    if min_x >= max_x || min_y >= max_y {
        return;
    }
    let (x0, x1) = (
        min_x.floor() as usize,
        (max_x.ceil() as usize).min(canvas.width),
    );
    let (y0, y1) = (
        min_y.floor() as usize,
        (max_y.ceil() as usize).min(canvas.height),
    );
    // Edge i is opposite vertex i; a pixel exactly on an edge belongs to it when the edge is a
    // top or a left edge.
    let edges = [(p[1], p[2]), (p[2], p[0]), (p[0], p[1])];
    let owns = edges.map(|(a, b)| {
        let d = b - a;
        (d.y == 0.0 && d.x < 0.0) || d.y > 0.0
    });
    let colours = v.map(|v| v.color.to_array().map(f32::from));
    let flat_colour = v[0].color == v[1].color && v[1].color == v[2].color;
    let flat_uv = v[0].uv == v[1].uv && v[1].uv == v[2].uv;
    let flat_texel = match (flat_uv, texture) {
        (true, Some(t)) => Some(t.sample(v[0].uv)),
        (true, None) => Some([255.0; 4]),
        _ => None,
    };
    // Flat triangles (most of them: fills, lines, point squares) blend one colour.
    let flat_source: Option<[f32; 4]> = match (flat_colour, flat_texel) {
        (true, Some(texel)) => Some(std::array::from_fn(|k| colours[0][k] * texel[k] / 255.0)),
        _ => None,
    };
    for y in y0..y1 {
        let py = y as f32 + 0.5;
        if py < clip.min.y || py >= clip.max.y {
            continue;
        }
        // Each edge function is linear in x along the row: w = c - dy·x. The span where all
        // three are ≥ 0, widened by a pixel, bounds the pixels tested exactly below.
        let (mut lo, mut hi) = (x0 as f32, x1 as f32);
        for (a, b) in edges {
            let dy = b.y - a.y;
            let c = (b.x - a.x) * (py - a.y) + dy * a.x;
            if dy > 0.0 {
                hi = hi.min(c / dy + 1.0);
            } else if dy < 0.0 {
                lo = lo.max(c / dy - 1.0);
            } else if c < 0.0 {
                hi = lo;
            }
        }
        if lo.is_nan() || hi.is_nan() || lo >= hi {
            continue;
        }
        let (span_start, span_end) = ((lo.floor() as usize).max(x0), (hi.ceil() as usize).min(x1));
        let row = y * canvas.width;
        for x in span_start..span_end {
            let px = x as f32 + 0.5;
            if px < clip.min.x || px >= clip.max.x {
                continue;
            }
            let q = Vec2::new(px, py);
            let w = [
                edge(edges[0].0, edges[0].1, q),
                edge(edges[1].0, edges[1].1, q),
                edge(edges[2].0, edges[2].1, q),
            ];
            if (0..3).any(|i| w[i] < 0.0 || (w[i] == 0.0 && !owns[i])) {
                continue;
            }
            let src = match flat_source {
                Some(src) => src,
                None => {
                    let b = w.map(|w| w / area);
                    let colour: [f32; 4] = if flat_colour {
                        colours[0]
                    } else {
                        std::array::from_fn(|k| {
                            b[0] * colours[0][k] + b[1] * colours[1][k] + b[2] * colours[2][k]
                        })
                    };
                    let texel = match flat_texel {
                        Some(t) => t,
                        None => {
                            let uv = Pos2::new(
                                b[0] * v[0].uv.x + b[1] * v[1].uv.x + b[2] * v[2].uv.x,
                                b[0] * v[0].uv.y + b[1] * v[1].uv.y + b[2] * v[2].uv.y,
                            );
                            texture.map_or([255.0; 4], |t| t.sample(uv))
                        }
                    };
                    std::array::from_fn(|k| colour[k] * texel[k] / 255.0)
                }
            };
            blend(&mut canvas.pixels[row + x], &src);
        }
    }
}

/// Premultiplied "over": `dst = src + dst · (1 − src alpha)`.
fn blend(dst: &mut [u8; 4], src: &[f32; 4]) {
    if src[3] >= 254.5 {
        *dst = src.map(|v| v.round().clamp(0.0, 255.0) as u8);
        return;
    }
    let keep = 1.0 - src[3] / 255.0;
    for k in 0..4 {
        dst[k] = (src[k] + f32::from(dst[k]) * keep)
            .round()
            .clamp(0.0, 255.0) as u8;
    }
}

/// Time spent on one headless frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameTime {
    /// The UI code and egui's layout (`Context::run_ui`).
    pub ui: Duration,
    /// Shapes into triangles.
    pub tessellate: Duration,
    /// Triangles into pixels on the CPU.
    pub rasterise: Duration,
}

impl FrameTime {
    pub fn total(&self) -> Duration {
        self.ui + self.tessellate + self.rasterise
    }
}

/// An egui context with no window: each [`Headless::frame`] runs the UI at a fixed size and
/// paints it on the CPU.
pub struct Headless {
    pub ctx: egui::Context,
    renderer: SoftwareRenderer,
    width: usize,
    height: usize,
    pixels_per_point: f32,
    frames: u64,
}

impl std::fmt::Debug for Headless {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Headless")
            .field("width", &self.width)
            .field("height", &self.height)
            .finish()
    }
}

/// The background behind every panel (egui's dark theme's window fill is painted over it).
pub const CLEAR: Color32 = Color32::from_rgb(27, 27, 27);

impl Headless {
    /// A `width × height` pixel screen; egui's animations are off so that frames repeat.
    pub fn new(width: usize, height: usize, pixels_per_point: f32) -> Self {
        let ctx = egui::Context::default();
        ctx.set_theme(egui::Theme::Dark);
        ctx.all_styles_mut(|style| style.animation_time = 0.0);
        Self {
            ctx,
            renderer: SoftwareRenderer::default(),
            width,
            height,
            pixels_per_point,
            frames: 0,
        }
    }

    fn input(&self, events: Vec<egui::Event>) -> egui::RawInput {
        let size = Vec2::new(self.width as f32, self.height as f32) / self.pixels_per_point;
        let mut input = egui::RawInput {
            screen_rect: Some(Rect::from_min_size(Pos2::ZERO, size)),
            max_texture_side: Some(16384),
            // A fixed step: the same frames give the same pictures.
            time: Some(self.frames as f64 / 60.0),
            predicted_dt: 1.0 / 60.0,
            events,
            ..Default::default()
        };
        if let Some(viewport) = input.viewports.get_mut(&egui::ViewportId::ROOT) {
            viewport.native_pixels_per_point = Some(self.pixels_per_point);
        } else {
            input.viewports.insert(
                egui::ViewportId::ROOT,
                egui::ViewportInfo {
                    native_pixels_per_point: Some(self.pixels_per_point),
                    ..Default::default()
                },
            );
        }
        input
    }

    /// Runs `ui` once with `events` and paints the result.
    pub fn frame_with(
        &mut self,
        events: Vec<egui::Event>,
        ui: impl FnMut(&mut egui::Ui),
    ) -> (Canvas, FrameTime) {
        let input = self.input(events);
        self.frames += 1;
        let started = Instant::now();
        let output = self.ctx.run_ui(input, ui);
        let ui_done = Instant::now();
        let primitives = self.ctx.tessellate(output.shapes, output.pixels_per_point);
        let tessellated = Instant::now();
        self.renderer.set_textures(&output.textures_delta);
        let mut canvas = Canvas::new(self.width, self.height, CLEAR);
        self.renderer
            .paint(&mut canvas, &primitives, output.pixels_per_point);
        self.renderer.free_textures(&output.textures_delta);
        let painted = Instant::now();
        (
            canvas,
            FrameTime {
                ui: ui_done - started,
                tessellate: tessellated - ui_done,
                rasterise: painted - tessellated,
            },
        )
    }

    pub fn frame(&mut self, ui: impl FnMut(&mut egui::Ui)) -> (Canvas, FrameTime) {
        self.frame_with(Vec::new(), ui)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_filled_rectangle_covers_exactly_its_pixels() {
        let mut headless = Headless::new(64, 48, 1.0);
        let red = Color32::from_rgb(200, 10, 20);
        let draw = |ui: &mut egui::Ui| {
            ui.painter().rect_filled(
                Rect::from_min_size(Pos2::new(10.0, 8.0), Vec2::new(20.0, 12.0)),
                0.0,
                red,
            );
        };
        headless.frame(draw);
        let (canvas, _) = headless.frame(draw);
        let count = canvas
            .pixels
            .iter()
            .filter(|p| **p == red.to_array())
            .count();
        // egui feathers the rectangle's edge by one pixel (half inside, half outside).
        assert!((19 * 11..=21 * 13).contains(&count), "{count} red pixels");
        assert_eq!(canvas.pixels[15 * 64 + 20], red.to_array());
        assert_eq!(canvas.pixels[2 * 64 + 2], CLEAR.to_array());
    }

    #[test]
    fn a_thin_diagonal_line_is_not_taken_for_a_rectangle() {
        let mut headless = Headless::new(40, 30, 1.0);
        let red = Color32::from_rgb(200, 10, 20);
        let draw = |ui: &mut egui::Ui| {
            ui.painter().line_segment(
                [Pos2::new(10.0, 10.0), Pos2::new(30.0, 17.0)],
                egui::Stroke::new(1.0, red),
            );
        };
        headless.frame(draw);
        let (canvas, _) = headless.frame(draw);
        // The corner of the segment's bounding box away from the line stays background.
        assert_eq!(canvas.pixels[16 * 40 + 11], CLEAR.to_array());
    }

    #[test]
    fn text_puts_glyph_pixels_on_the_canvas() {
        let mut headless = Headless::new(200, 40, 1.0);
        let draw = |ui: &mut egui::Ui| {
            ui.painter().text(
                Pos2::new(4.0, 4.0),
                egui::Align2::LEFT_TOP,
                "MMMM",
                egui::FontId::proportional(20.0),
                Color32::WHITE,
            );
        };
        headless.frame(draw);
        let (canvas, _) = headless.frame(draw);
        let bright = canvas.pixels.iter().filter(|p| p[0] > 200).count();
        assert!(
            bright > 40,
            "{bright} bright pixels: the font atlas was not sampled"
        );
    }
}
