//! The renderer: a deferred scanline rasteriser of convex planar polygons.
//!
//! Pass 1 rasterises every visible polygon into an inverse-depth buffer and a polygon-id
//! buffer (pixel `(u, v)` covers `[u−0.5, u+0.5)`, so coverage is tested at integer
//! coordinates; shared edges follow a top-left rule so that no pixel is drawn twice or
//! missed). Pass 2 shades each output pixel once: inverse depth and the texture coordinates
//! divided by depth are exact linear functions of the pixel position for a planar polygon,
//! so perspective-correct texture coordinates and their derivatives (for the mip level)
//! come in closed form. With distortion, pass 2 evaluates those functions at the exact
//! undistorted position of each distorted pixel, so the distortion is applied exactly (only
//! the polygon id is looked up at the nearest raster pixel).
//!
//! Pixels on polygon boundaries are then re-sampled at four sub-pixel positions (box-filter
//! area sampling), so geometric edges move smoothly with the camera instead of stepping by
//! whole pixels; texture detail is anti-aliased by the mip maps.
//!
//! Deferred shading was chosen because warehouse views have 2-4× overdraw (racks in front of
//! walls): shading only the front-most surface keeps the per-pixel cost at one trilinear
//! texture lookup.

use std::cell::RefCell;

use geometry::PinholeCamera;
use image::GrayImage;
use nalgebra::{Isometry3, Point2, Point3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::scene::{Scene, mix_seed};
use crate::texture::TextureSet;

/// Near clipping plane (m): closer surfaces are cut away (the paths keep ≥ 0.5 m clearance).
const NEAR_PLANE: f64 = 0.05;
/// Marks a pixel no polygon covers.
const NO_POLYGON: u32 = u32::MAX;
/// Motion blur: exposure as a fraction of the frame interval (10 ms at 30 fps, what a
/// machine-vision camera uses in a lit hall), and at most this many sub-frames (each moving
/// the image by ≤ `BLUR_STEP_PIXELS`).
pub(crate) const EXPOSURE_FRACTION: f64 = 0.3;
const MAX_BLUR_SUBFRAMES: usize = 32;
/// Exposures whose image moves by more than this (pixels) are integrated at half resolution:
/// the blur removes detail much finer than 2 px anyway, and sub-frames cost 4× less.
const COARSE_BLUR_PIXELS: f64 = 12.0;
/// Smallest output width that gets a half-resolution renderer.
const MIN_COARSE_WIDTH: u32 = 64;
const BLUR_STEP_PIXELS: f64 = 2.0;
/// Depth at which image motion is estimated for the sub-frame count: a typical depth of the
/// views (racks pass at 1.2-3 m); nearer surfaces get steps of a few pixels, which the
/// averaging still smooths.
const BLUR_PROBE_DEPTH: f64 = 2.5;
/// The noise table resolution: 2^16 quantiles of the standard normal.
const NOISE_TABLE_BITS: u32 = 16;
/// Separates the noise random stream from the scene's.
const NOISE_STREAM: u64 = 0x0015_E5E0_0000_0000;

/// Per-polygon linear functions of the pixel position `(x, y)` relative to the raster's
/// principal point: inverse depth, U/z, V/z and shade/z.
#[derive(Debug, Clone, Copy)]
struct Coefficients {
    p: [f32; 3],
    u: [f32; 3],
    v: [f32; 3],
    s: [f32; 3],
    texture: u32,
}

#[derive(Debug, Clone, Copy)]
struct MapEntry {
    x: f32,
    y: f32,
    /// Index of the nearest raster pixel, or `NO_POLYGON` when it is off the raster.
    nearest: u32,
    /// Squared magnification (raster pixels per output pixel) for the mip level.
    scale2: f32,
}

/// The ideal pinhole camera that rasterisation uses (the output camera itself when there is
/// no distortion; a larger one covering the undistorted field of view otherwise).
#[derive(Debug, Clone, Copy)]
struct RasterCamera {
    width: usize,
    height: usize,
    fx: f64,
    fy: f64,
    cx: f64,
    cy: f64,
}

#[derive(Debug)]
pub(crate) struct Renderer {
    output: PinholeCamera,
    raster: RasterCamera,
    map: Option<Vec<MapEntry>>,
    /// Half-resolution renderer for strongly blurred exposures.
    coarse: Option<Box<Renderer>>,
}

#[derive(Default)]
struct Scratch {
    inv_z: Vec<f32>,
    ids: Vec<u32>,
    coefficients: Vec<Coefficients>,
    clip_in: Vec<Point3<f64>>,
    clip_out: Vec<Point3<f64>>,
    screen: Vec<(f64, f64)>,
    /// Edge lines of the drawn polygons' screen outlines, by id, for edge anti-aliasing:
    /// `a x + b y + c` is the signed distance (pixels, positive inside) of the point at
    /// `(x, y)` from the principal point.
    edge_lines: Vec<[f32; 3]>,
    outlines: Vec<(u32, u32)>,
    edges: Vec<bool>,
}

/// Sub-pixel sample offsets for edge pixels: a rotated 4-sample grid over the pixel's
/// `[−½, ½)²` footprint (box-filter area sampling of geometric edges).
const EDGE_SAMPLES: [(f32, f32); 4] = [
    (-0.375, -0.125),
    (0.125, -0.375),
    (0.375, 0.125),
    (-0.125, 0.375),
];

impl Scratch {
    fn inside(&self, id: u32, x: f32, y: f32) -> bool {
        let (start, end) = self.outlines[id as usize];
        self.edge_lines[start as usize..end as usize]
            .iter()
            .all(|[a, b, c]| a * x + b * y + c >= 0.0)
    }
}

thread_local! {
    static SCRATCH: RefCell<Scratch> = RefCell::new(Scratch::default());
}

/// log2 to ~0.01: enough for a mip level, and several times cheaper than `f32::log2`.
#[inline]
fn fast_log2(x: f32) -> f32 {
    let bits = x.to_bits();
    let exponent = ((bits >> 23) & 0xff) as f32 - 127.0;
    let mantissa = f32::from_bits((bits & 0x007f_ffff) | 0x3f80_0000);
    exponent + (-0.344_848_43 * mantissa + 2.024_665_8) * mantissa - 1.674_877_6
}

impl Renderer {
    pub fn new(output: PinholeCamera) -> Self {
        let mut renderer = Self::single(output);
        if output.width >= MIN_COARSE_WIDTH && output.height >= MIN_COARSE_WIDTH {
            renderer.coarse = Some(Box::new(Self::single(output.scaled(0.5))));
        }
        renderer
    }

    fn single(output: PinholeCamera) -> Self {
        if output.distortion.is_zero() {
            return Self {
                output,
                raster: RasterCamera {
                    width: output.width as usize,
                    height: output.height as usize,
                    fx: output.fx,
                    fy: output.fy,
                    cx: output.cx,
                    cy: output.cy,
                },
                map: None,
                coarse: None,
            };
        }
        // Undistorted positions (pixels of an ideal camera with the same focal length,
        // relative to its principal point) of every output pixel centre.
        let (w, h) = (output.width as usize, output.height as usize);
        let mut positions: Vec<Option<(f64, f64)>> = Vec::with_capacity(w * h);
        for v in 0..h {
            for u in 0..w {
                let n = output.normalised_of_pixel(&Point2::new(u as f64, v as f64));
                positions.push(n.map(|n| (output.fx * n.x, output.fy * n.y)));
            }
        }
        let (mut lo_x, mut lo_y, mut hi_x, mut hi_y) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
        for p in positions.iter().flatten() {
            lo_x = lo_x.min(p.0);
            lo_y = lo_y.min(p.1);
            hi_x = hi_x.max(p.0);
            hi_y = hi_y.max(p.1);
        }
        let margin = 2.0;
        let cx = (-lo_x + margin).ceil();
        let cy = (-lo_y + margin).ceil();
        let raster = RasterCamera {
            width: (cx + hi_x + margin).ceil() as usize + 1,
            height: (cy + hi_y + margin).ceil() as usize + 1,
            fx: output.fx,
            fy: output.fy,
            cx,
            cy,
        };
        let at = |u: usize, v: usize| positions[v * w + u];
        let mut map = Vec::with_capacity(w * h);
        for v in 0..h {
            for u in 0..w {
                let Some((x, y)) = at(u, v) else {
                    map.push(MapEntry {
                        x: 0.0,
                        y: 0.0,
                        nearest: NO_POLYGON,
                        scale2: 1.0,
                    });
                    continue;
                };
                // Local magnification from the neighbours (one-sided at the border).
                let neighbour = |du: isize, dv: isize| {
                    let (nu, nv) = (u as isize + du, v as isize + dv);
                    if nu < 0 || nv < 0 || nu >= w as isize || nv >= h as isize {
                        None
                    } else {
                        at(nu as usize, nv as usize)
                    }
                };
                let step = |a: Option<(f64, f64)>, b: Option<(f64, f64)>, span: f64| {
                    a.zip(b)
                        .map(|(a, b)| ((a.0 - b.0) / span).hypot((a.1 - b.1) / span))
                };
                let sx = step(neighbour(1, 0), neighbour(-1, 0), 2.0)
                    .or_else(|| step(neighbour(1, 0), Some((x, y)), 1.0))
                    .or_else(|| step(Some((x, y)), neighbour(-1, 0), 1.0))
                    .unwrap_or(1.0);
                let sy = step(neighbour(0, 1), neighbour(0, -1), 2.0)
                    .or_else(|| step(neighbour(0, 1), Some((x, y)), 1.0))
                    .or_else(|| step(Some((x, y)), neighbour(0, -1), 1.0))
                    .unwrap_or(1.0);
                let scale = sx.max(sy);
                let (rx, ry) = ((x + cx).round(), (y + cy).round());
                let nearest = if rx >= 0.0
                    && ry >= 0.0
                    && (rx as usize) < raster.width
                    && (ry as usize) < raster.height
                {
                    (ry as usize * raster.width + rx as usize) as u32
                } else {
                    NO_POLYGON
                };
                map.push(MapEntry {
                    x: x as f32,
                    y: y as f32,
                    nearest,
                    scale2: (scale * scale) as f32,
                });
            }
        }
        Self {
            output,
            raster,
            map: Some(map),
            coarse: None,
        }
    }

    pub fn pixel_count(&self) -> usize {
        self.output.width as usize * self.output.height as usize
    }

    /// Adds `weight ×` the radiance (grey levels) seen from `camera_from_world` to `out`.
    /// `antialias`: re-sample polygon edges (not needed under motion blur, whose sub-frames
    /// already spread every edge over several pixels).
    pub fn accumulate(
        &self,
        scene: &Scene,
        camera_from_world: &Isometry3<f64>,
        weight: f32,
        antialias: bool,
        out: &mut [f32],
    ) {
        SCRATCH.with(|scratch| {
            let scratch_mut = &mut *scratch.borrow_mut();
            self.rasterise(scene, camera_from_world, scratch_mut);
            let mut edges = std::mem::take(&mut scratch_mut.edges);
            let scratch = &*scratch_mut;
            let up = camera_from_world.rotation * Vector3::z();
            let sky = scene.sky.map(|sky| {
                (
                    [
                        up.x as f32 / self.raster.fx as f32,
                        up.y as f32 / self.raster.fy as f32,
                        up.z as f32,
                    ],
                    sky,
                )
            });
            let background = |x: f32, y: f32| -> f32 {
                let Some((up, sky)) = sky else {
                    return 0.0;
                };
                let (dx, dy) = (x / self.raster.fx as f32, y / self.raster.fy as f32);
                let elevation = (up[0] * x + up[1] * y + up[2]) / (dx * dx + dy * dy + 1.0).sqrt();
                255.0 * (sky.horizon + (sky.zenith - sky.horizon) * elevation.clamp(0.0, 1.0))
            };
            let shade = |id: u32, x: f32, y: f32, scale2: f32| -> f32 {
                let c = &scratch.coefficients[id as usize];
                let iz = c.p[0] + c.p[1] * x + c.p[2] * y;
                let z = 1.0 / iz;
                let u = (c.u[0] + c.u[1] * x + c.u[2] * y) * z;
                let v = (c.v[0] + c.v[1] * x + c.v[2] * y) * z;
                let du_dx = (c.u[1] - u * c.p[1]) * z;
                let dv_dx = (c.v[1] - v * c.p[1]) * z;
                let du_dy = (c.u[2] - u * c.p[2]) * z;
                let dv_dy = (c.v[2] - v * c.p[2]) * z;
                let rho2 =
                    (du_dx * du_dx + dv_dx * dv_dx).max(du_dy * du_dy + dv_dy * dv_dy) * scale2;
                let lod = 0.5 * fast_log2(rho2);
                let texture = scene.textures.get(c.texture);
                let albedo = scene.textures.sample(texture, u, v, lod);
                let shading = (c.s[0] + c.s[1] * x + c.s[2] * y) * z;
                albedo * shading
            };
            match &self.map {
                None => {
                    let (w, cx, cy) = (
                        self.raster.width,
                        self.raster.cx as f32,
                        self.raster.cy as f32,
                    );
                    for (row, (out_row, id_row)) in
                        out.chunks_mut(w).zip(scratch.ids.chunks(w)).enumerate()
                    {
                        let y = row as f32 - cy;
                        // Runs of one polygon share their coefficients and texture.
                        let mut start = 0;
                        while start < w {
                            let id = id_row[start];
                            let end = id_row[start..]
                                .iter()
                                .position(|&other| other != id)
                                .map_or(w, |n| start + n);
                            let span = &mut out_row[start..end];
                            if id == NO_POLYGON {
                                for (k, o) in span.iter_mut().enumerate() {
                                    *o += weight * background((start + k) as f32 - cx, y);
                                }
                            } else {
                                shade_span(
                                    &scratch.coefficients[id as usize],
                                    &scene.textures,
                                    start as f32 - cx,
                                    y,
                                    weight,
                                    span,
                                );
                            }
                            start = end;
                        }
                    }
                }
                Some(map) => {
                    for (o, entry) in out.iter_mut().zip(map) {
                        let id = if entry.nearest == NO_POLYGON {
                            NO_POLYGON
                        } else {
                            scratch.ids[entry.nearest as usize]
                        };
                        let value = if id == NO_POLYGON {
                            background(entry.x, entry.y)
                        } else {
                            shade(id, entry.x, entry.y, entry.scale2)
                        };
                        *o += weight * value;
                    }
                }
            }
            if antialias {
                self.antialias_edges(scratch, &mut edges, weight, out, &shade, &background);
            }
            scratch_mut.edges = edges;
        });
    }

    /// Re-samples pixels on polygon boundaries (where the id changes between neighbours)
    /// with `EDGE_SAMPLES`, each taking the nearest polygon among those of the 3×3
    /// neighbourhood that covers it, and replaces their centre sample by the average: edges
    /// move smoothly with sub-pixel motion instead of stepping a whole pixel (flicker).
    fn antialias_edges(
        &self,
        scratch: &Scratch,
        edges: &mut Vec<bool>,
        weight: f32,
        out: &mut [f32],
        shade: &impl Fn(u32, f32, f32, f32) -> f32,
        background: &impl Fn(f32, f32) -> f32,
    ) {
        let (w, h) = (self.output.width as usize, self.output.height as usize);
        let r = &self.raster;
        // Per output pixel: raster position relative to the principal point, id, scale.
        let sample_at = |i: usize| -> (f32, f32, u32, f32) {
            match &self.map {
                None => (
                    (i % w) as f32 - r.cx as f32,
                    (i / w) as f32 - r.cy as f32,
                    scratch.ids[i],
                    1.0,
                ),
                Some(map) => {
                    let e = &map[i];
                    let id = if e.nearest == NO_POLYGON {
                        NO_POLYGON
                    } else {
                        scratch.ids[e.nearest as usize]
                    };
                    (e.x, e.y, id, e.scale2.sqrt())
                }
            }
        };
        let mapped: Vec<u32>;
        let ids: &[u32] = if self.map.is_some() {
            mapped = (0..w * h).map(|i| sample_at(i).2).collect();
            &mapped
        } else {
            &scratch.ids
        };
        edges.clear();
        edges.resize(w * h, false);
        for y in 0..h {
            for x in 0..w {
                let i = y * w + x;
                if x + 1 < w && ids[i] != ids[i + 1] {
                    edges[i] = true;
                    edges[i + 1] = true;
                }
                if y + 1 < h && ids[i] != ids[i + w] {
                    edges[i] = true;
                    edges[i + w] = true;
                }
            }
        }
        let mut candidates: Vec<u32> = Vec::with_capacity(9);
        for i in (0..w * h).filter(|&i| edges[i]) {
            let (x, y, id, scale) = sample_at(i);
            let (px, py) = (i % w, i / w);
            candidates.clear();
            for ny in py.saturating_sub(1)..(py + 2).min(h) {
                for nx in px.saturating_sub(1)..(px + 2).min(w) {
                    let c = ids[ny * w + nx];
                    if c != NO_POLYGON && !candidates.contains(&c) {
                        candidates.push(c);
                    }
                }
            }
            // Samples on the centre's own polygon keep the centre's value (the mip level
            // already averages the texture over the pixel); only the others are shaded.
            let mut others = 0.0;
            let mut count = 0;
            for (ox, oy) in EDGE_SAMPLES {
                let (sx, sy) = (x + scale * ox, y + scale * oy);
                // A sample no candidate covers sees something hidden at all nine pixel
                // centres (a sliver between two front surfaces): the centre's surface
                // stands in for it, as without anti-aliasing.
                let mut best = (id, 0.0f32);
                let mut covered = false;
                for &c in &candidates {
                    let k = &scratch.coefficients[c as usize];
                    let iz = k.p[0] + k.p[1] * sx + k.p[2] * sy;
                    if (!covered || iz > best.1) && scratch.inside(c, sx, sy) {
                        best = (c, iz);
                        covered = true;
                    }
                }
                if best.0 != id {
                    count += 1;
                    others += if best.0 == NO_POLYGON {
                        background(sx, sy)
                    } else {
                        shade(best.0, sx, sy, scale * scale)
                    };
                }
            }
            if count > 0 {
                let centre = if id == NO_POLYGON {
                    background(x, y)
                } else {
                    shade(id, x, y, scale * scale)
                };
                let samples = EDGE_SAMPLES.len() as f32;
                out[i] += weight * (others - count as f32 * centre) / samples;
            }
        }
    }

    /// Camera-frame depth (z, metres) of every output pixel; infinity where nothing is.
    pub fn depth(&self, scene: &Scene, camera_from_world: &Isometry3<f64>) -> Vec<f32> {
        SCRATCH.with(|scratch| {
            let scratch = &mut *scratch.borrow_mut();
            self.rasterise(scene, camera_from_world, scratch);
            let depth_at = |id: u32, x: f32, y: f32| {
                if id == NO_POLYGON {
                    f32::INFINITY
                } else {
                    let c = &scratch.coefficients[id as usize];
                    1.0 / (c.p[0] + c.p[1] * x + c.p[2] * y)
                }
            };
            match &self.map {
                None => {
                    let (w, cx, cy) = (
                        self.raster.width,
                        self.raster.cx as f32,
                        self.raster.cy as f32,
                    );
                    scratch
                        .ids
                        .iter()
                        .enumerate()
                        .map(|(i, &id)| depth_at(id, (i % w) as f32 - cx, (i / w) as f32 - cy))
                        .collect()
                }
                Some(map) => map
                    .iter()
                    .map(|e| {
                        let id = if e.nearest == NO_POLYGON {
                            NO_POLYGON
                        } else {
                            scratch.ids[e.nearest as usize]
                        };
                        depth_at(id, e.x, e.y)
                    })
                    .collect(),
            }
        })
    }

    fn rasterise(&self, scene: &Scene, camera_from_world: &Isometry3<f64>, scratch: &mut Scratch) {
        let r = &self.raster;
        let pixels = r.width * r.height;
        scratch.inv_z.clear();
        scratch.inv_z.resize(pixels, 0.0);
        scratch.ids.clear();
        scratch.ids.resize(pixels, NO_POLYGON);
        scratch.coefficients.clear();
        scratch.edge_lines.clear();
        scratch.outlines.clear();
        let rotation = camera_from_world.rotation.to_rotation_matrix();
        let translation = camera_from_world.translation.vector;
        let camera_in_world = camera_from_world.inverse().translation.vector;
        // Inward normals of the four side planes of the view frustum (through the pixel
        // borders at −0.5 and size − 0.5).
        let planes = [
            Vector3::new(1.0, 0.0, (r.cx + 0.5) / r.fx).normalize(),
            Vector3::new(-1.0, 0.0, (r.width as f64 - 0.5 - r.cx) / r.fx).normalize(),
            Vector3::new(0.0, 1.0, (r.cy + 0.5) / r.fy).normalize(),
            Vector3::new(0.0, -1.0, (r.height as f64 - 0.5 - r.cy) / r.fy).normalize(),
        ];
        for object in &scene.objects {
            let c = rotation * object.center.coords + translation;
            if c.z < NEAR_PLANE - object.radius || planes.iter().any(|n| n.dot(&c) < -object.radius)
            {
                continue;
            }
            for index in object.polygons.clone() {
                let polygon = &scene.polygons[index as usize];
                if (camera_in_world - polygon.origin.coords).dot(&polygon.normal) <= 0.0 {
                    continue;
                }
                scratch.clip_in.clear();
                let vertices =
                    &scene.vertices[polygon.vertices.start as usize..polygon.vertices.end as usize];
                scratch.clip_in.extend(
                    vertices
                        .iter()
                        .map(|v| Point3::from(rotation * v.coords + translation)),
                );
                if scratch.clip_in.iter().all(|v| v.z < NEAR_PLANE) {
                    continue;
                }
                if scratch.clip_in.iter().any(|v| v.z < NEAR_PLANE) {
                    clip_near(&scratch.clip_in, &mut scratch.clip_out);
                    std::mem::swap(&mut scratch.clip_in, &mut scratch.clip_out);
                    if scratch.clip_in.len() < 3 {
                        continue;
                    }
                }
                scratch.screen.clear();
                scratch.screen.extend(
                    scratch
                        .clip_in
                        .iter()
                        .map(|v| (r.fx * v.x / v.z + r.cx, r.fy * v.y / v.z + r.cy)),
                );
                let coefficients = self.coefficients(polygon, &rotation, &translation);
                let id = scratch.coefficients.len() as u32;
                if scan_polygon(
                    &scratch.screen,
                    r,
                    &coefficients,
                    id,
                    &mut scratch.inv_z,
                    &mut scratch.ids,
                ) {
                    scratch.coefficients.push(coefficients);
                    let n = scratch.screen.len();
                    let area: f64 = (0..n)
                        .map(|i| {
                            let (a, b) = (scratch.screen[i], scratch.screen[(i + 1) % n]);
                            a.0 * b.1 - b.0 * a.1
                        })
                        .sum();
                    let start = scratch.edge_lines.len() as u32;
                    for i in 0..n {
                        let (p, q) = (scratch.screen[i], scratch.screen[(i + 1) % n]);
                        let (dx, dy) = (q.0 - p.0, q.1 - p.1);
                        let length = dx.hypot(dy);
                        if length == 0.0 {
                            continue;
                        }
                        let sign = area.signum() / length;
                        let (a, b) = (-dy * sign, dx * sign);
                        let c = -(a * (p.0 - r.cx) + b * (p.1 - r.cy));
                        scratch.edge_lines.push([a as f32, b as f32, c as f32]);
                    }
                    scratch
                        .outlines
                        .push((start, scratch.edge_lines.len() as u32));
                }
            }
        }
    }

    fn coefficients(
        &self,
        polygon: &crate::scene::Polygon,
        rotation: &nalgebra::Rotation3<f64>,
        translation: &Vector3<f64>,
    ) -> Coefficients {
        let r = &self.raster;
        let n = rotation * polygon.normal;
        let o = rotation * polygon.origin.coords + translation;
        let h = n.dot(&o);
        let p = [n.z / h, n.x / (r.fx * h), n.y / (r.fy * h)];
        let linear = |offset: f64, axis: &Vector3<f64>| {
            let g = rotation * axis;
            let k = offset - o.dot(&g);
            [
                (k * p[0] + g.z) as f32,
                (k * p[1] + g.x / r.fx) as f32,
                (k * p[2] + g.y / r.fy) as f32,
            ]
        };
        Coefficients {
            p: p.map(|x| x as f32),
            u: linear(polygon.u_offset, &polygon.u_axis),
            v: linear(polygon.v_offset, &polygon.v_axis),
            s: linear(polygon.shade, &polygon.shade_axis),
            texture: polygon.texture,
        }
    }

    /// Largest image displacement (pixels) of a point at `BLUR_PROBE_DEPTH` between two
    /// poses, over the image centre and corners.
    fn image_motion(
        &self,
        world_from_start: &Isometry3<f64>,
        world_from_end: &Isometry3<f64>,
    ) -> f64 {
        let end_from_start = world_from_end.inverse() * world_from_start;
        let (w, h) = (f64::from(self.output.width), f64::from(self.output.height));
        let probes = [(0.5, 0.5), (0.0, 0.0), (1.0, 0.0), (0.0, 1.0), (1.0, 1.0)];
        let mut motion: f64 = 0.0;
        for (a, b) in probes {
            let (x, y) = (
                a * (w - 1.0) - self.raster.cx,
                b * (h - 1.0) - self.raster.cy,
            );
            let point = Point3::new(
                x / self.raster.fx * BLUR_PROBE_DEPTH,
                y / self.raster.fy * BLUR_PROBE_DEPTH,
                BLUR_PROBE_DEPTH,
            );
            let moved = end_from_start * point;
            if moved.z <= NEAR_PLANE {
                return f64::INFINITY;
            }
            let (mx, my) = (
                self.raster.fx * moved.x / moved.z,
                self.raster.fy * moved.y / moved.z,
            );
            motion = motion.max((mx - x).hypot(my - y));
        }
        motion
    }

    /// Integrates the radiance over an exposure from `start` to `end` (seconds) with enough
    /// sub-frames that the image moves ≤ `BLUR_STEP_PIXELS` between them, into `out`.
    pub fn expose(
        &self,
        scene: &Scene,
        world_from_camera: impl Fn(f64) -> Isometry3<f64>,
        start: f64,
        end: f64,
        out: &mut [f32],
    ) {
        let motion = self.image_motion(&world_from_camera(start), &world_from_camera(end));
        let coarse = self
            .coarse
            .as_deref()
            .filter(|_| motion > COARSE_BLUR_PIXELS);
        let (renderer, step) = match coarse {
            Some(coarse) => (coarse, 2.0 * BLUR_STEP_PIXELS),
            None => (self, BLUR_STEP_PIXELS),
        };
        let subframes = if motion.is_finite() {
            ((motion / step).ceil() as usize).clamp(1, MAX_BLUR_SUBFRAMES)
        } else {
            MAX_BLUR_SUBFRAMES
        };
        let mut coarse_buffer = vec![
            0.0f32;
            if coarse.is_some() {
                renderer.pixel_count()
            } else {
                0
            }
        ];
        let target: &mut [f32] = if coarse.is_some() {
            &mut coarse_buffer
        } else {
            out
        };
        let weight = 1.0 / subframes as f32;
        for k in 0..subframes {
            let time = start + (end - start) * (k as f64 + 0.5) / subframes as f64;
            renderer.accumulate(
                scene,
                &world_from_camera(time).inverse(),
                weight,
                subframes == 1,
                target,
            );
        }
        if let Some(coarse) = coarse {
            upsample_add(&coarse_buffer, &coarse.output, &self.output, out);
        }
    }
}

/// Adds a half-resolution image to a full-resolution one by bilinear interpolation, with
/// the pixel-centre convention (full pixel `u` is at half-resolution `(u + ½)/2 − ½`).
fn upsample_add(
    small: &[f32],
    small_camera: &PinholeCamera,
    camera: &PinholeCamera,
    out: &mut [f32],
) {
    let (sw, sh) = (small_camera.width as usize, small_camera.height as usize);
    let (w, h) = (camera.width as usize, camera.height as usize);
    let (ratio_x, ratio_y) = (sw as f32 / w as f32, sh as f32 / h as f32);
    for v in 0..h {
        let y = ((v as f32 + 0.5) * ratio_y - 0.5).clamp(0.0, (sh - 1) as f32);
        let (y0, fy) = (y as usize, y.fract());
        let y1 = (y0 + 1).min(sh - 1);
        for u in 0..w {
            let x = ((u as f32 + 0.5) * ratio_x - 0.5).clamp(0.0, (sw - 1) as f32);
            let (x0, fx) = (x as usize, x.fract());
            let x1 = (x0 + 1).min(sw - 1);
            let top = small[y0 * sw + x0] + (small[y0 * sw + x1] - small[y0 * sw + x0]) * fx;
            let bottom = small[y1 * sw + x0] + (small[y1 * sw + x1] - small[y1 * sw + x0]) * fx;
            out[v * w + u] += top + (bottom - top) * fy;
        }
    }
}

/// Shades consecutive pixels of one polygon in a row, from `x0` (relative to the principal
/// point) on, adding `weight ×` radiance to `out`.
fn shade_span(
    c: &Coefficients,
    textures: &TextureSet,
    x0: f32,
    y: f32,
    weight: f32,
    out: &mut [f32],
) {
    let texture = textures.get(c.texture);
    let (p_row, u_row, v_row, s_row) = (
        c.p[0] + c.p[2] * y,
        c.u[0] + c.u[2] * y,
        c.v[0] + c.v[2] * y,
        c.s[0] + c.s[2] * y,
    );
    for (k, o) in out.iter_mut().enumerate() {
        let x = x0 + k as f32;
        let z = 1.0 / (p_row + c.p[1] * x);
        let u = (u_row + c.u[1] * x) * z;
        let v = (v_row + c.v[1] * x) * z;
        let du_dx = (c.u[1] - u * c.p[1]) * z;
        let dv_dx = (c.v[1] - v * c.p[1]) * z;
        let du_dy = (c.u[2] - u * c.p[2]) * z;
        let dv_dy = (c.v[2] - v * c.p[2]) * z;
        let rho2 = (du_dx * du_dx + dv_dx * dv_dx).max(du_dy * du_dy + dv_dy * dv_dy);
        let albedo = textures.sample(texture, u, v, 0.5 * fast_log2(rho2));
        *o += weight * albedo * (s_row + c.s[1] * x) * z;
    }
}

/// Sutherland-Hodgman against `z ≥ NEAR_PLANE`.
fn clip_near(input: &[Point3<f64>], output: &mut Vec<Point3<f64>>) {
    output.clear();
    let n = input.len();
    for i in 0..n {
        let a = input[i];
        let b = input[(i + 1) % n];
        let (a_in, b_in) = (a.z >= NEAR_PLANE, b.z >= NEAR_PLANE);
        if a_in {
            output.push(a);
        }
        if a_in != b_in {
            let t = (NEAR_PLANE - a.z) / (b.z - a.z);
            output.push(a + (b - a) * t);
        }
    }
}

/// Scan-converts a convex polygon (raster pixel coordinates) with a depth test; returns
/// whether any pixel was written.
fn scan_polygon(
    screen: &[(f64, f64)],
    r: &RasterCamera,
    c: &Coefficients,
    id: u32,
    inv_z: &mut [f32],
    ids: &mut [u32],
) -> bool {
    let n = screen.len();
    let mut area = 0.0;
    let (mut y_lo, mut y_hi) = (f64::INFINITY, f64::NEG_INFINITY);
    let (mut x_lo, mut x_hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for i in 0..n {
        let (a, b) = (screen[i], screen[(i + 1) % n]);
        area += a.0 * b.1 - b.0 * a.1;
        y_lo = y_lo.min(a.1);
        y_hi = y_hi.max(a.1);
        x_lo = x_lo.min(a.0);
        x_hi = x_hi.max(a.0);
    }
    if area.abs() < 1e-12
        || x_hi < 0.0
        || y_hi < 0.0
        || x_lo > (r.width - 1) as f64
        || y_lo > (r.height - 1) as f64
    {
        return false;
    }
    // With positive shoelace area (y down), edges that go down are right edges.
    let right_when_down = area > 0.0;
    let row_start = y_lo.ceil().max(0.0) as usize;
    let row_end = ((y_hi.ceil() as i64) - 1).min(r.height as i64 - 1);
    if row_end < row_start as i64 {
        return false;
    }
    let mut written = false;
    let (px, py, p0) = (c.p[1], c.p[2], c.p[0]);
    let cx = r.cx as f32;
    for row in row_start..=row_end as usize {
        let y = row as f64;
        let mut left = f64::NEG_INFINITY;
        let mut right = f64::INFINITY;
        for i in 0..n {
            let (a, b) = (screen[i], screen[(i + 1) % n]);
            if a.1 == b.1 {
                continue;
            }
            // Canonical endpoint order so that both polygons sharing an edge compute the
            // identical crossing.
            let (p, q) = if (a.1, a.0) < (b.1, b.0) {
                (a, b)
            } else {
                (b, a)
            };
            if y < p.1 || y > q.1 {
                continue;
            }
            let x = p.0 + (y - p.1) * (q.0 - p.0) / (q.1 - p.1);
            let goes_down = b.1 > a.1;
            if goes_down == right_when_down {
                right = right.min(x);
            } else {
                left = left.max(x);
            }
        }
        // Left edges include pixel centres on them, right edges exclude them.
        let first = left.ceil().max(0.0);
        let last = (right.ceil() - 1.0).min((r.width - 1) as f64);
        if first > last || first.is_nan() || last.is_nan() {
            continue;
        }
        let base = p0 + py * (y as f32 - r.cy as f32);
        let offset = row * r.width;
        let (first, last) = (first as usize, last as usize);
        let depth_row = &mut inv_z[offset + first..=offset + last];
        let id_row = &mut ids[offset + first..=offset + last];
        for (k, (d, slot)) in depth_row.iter_mut().zip(id_row.iter_mut()).enumerate() {
            let iz = base + px * ((first + k) as f32 - cx);
            if iz > *d {
                *d = iz;
                *slot = id;
                written = true;
            }
        }
    }
    written
}

/// Gaussian quantiles for noise: entry k is Φ⁻¹((k + ½) / 2^16).
fn noise_table() -> &'static [f32] {
    static TABLE: std::sync::OnceLock<Vec<f32>> = std::sync::OnceLock::new();
    TABLE.get_or_init(|| {
        let n = 1usize << NOISE_TABLE_BITS;
        (0..n)
            .map(|k| inverse_normal_cdf((k as f64 + 0.5) / n as f64) as f32)
            .collect()
    })
}

/// Acklam's rational approximation of the standard normal quantile (relative error
/// < 1.2e-9), plus one Halley step on erfc-free form is unnecessary at that accuracy.
fn inverse_normal_cdf(p: f64) -> f64 {
    const A: [f64; 6] = [
        -3.969_683_028_665_376e1,
        2.209_460_984_245_205e2,
        -2.759_285_104_469_687e2,
        1.383_577_518_672_69e2,
        -3.066_479_806_614_716e1,
        2.506_628_277_459_239,
    ];
    const B: [f64; 5] = [
        -5.447_609_879_822_406e1,
        1.615_858_368_580_409e2,
        -1.556_989_798_598_866e2,
        6.680_131_188_771_972e1,
        -1.328_068_155_288_572e1,
    ];
    const C: [f64; 6] = [
        -7.784_894_002_430_293e-3,
        -3.223_964_580_411_365e-1,
        -2.400_758_277_161_838,
        -2.549_732_539_343_734,
        4.374_664_141_464_968,
        2.938_163_982_698_783,
    ];
    const D: [f64; 4] = [
        7.784_695_709_041_462e-3,
        3.224_671_290_700_398e-1,
        2.445_134_137_142_996,
        3.754_408_661_907_416,
    ];
    const LOW: f64 = 0.02425;
    let tail = |q: f64| {
        (((((C[0] * q + C[1]) * q + C[2]) * q + C[3]) * q + C[4]) * q + C[5])
            / ((((D[0] * q + D[1]) * q + D[2]) * q + D[3]) * q + 1.0)
    };
    if p < LOW {
        tail((-2.0 * p.ln()).sqrt())
    } else if p > 1.0 - LOW {
        -tail((-2.0 * (1.0 - p).ln()).sqrt())
    } else {
        let q = p - 0.5;
        let r = q * q;
        (((((A[0] * r + A[1]) * r + A[2]) * r + A[3]) * r + A[4]) * r + A[5]) * q
            / (((((B[0] * r + B[1]) * r + B[2]) * r + B[3]) * r + B[4]) * r + 1.0)
    }
}

/// Adds Gaussian noise (σ grey levels, from `(seed, frame)` only) and quantises to 8 bits.
pub(crate) fn quantise(
    radiance: &[f32],
    width: u32,
    height: u32,
    sigma: f64,
    seed: u64,
    frame: usize,
) -> GrayImage {
    let mut bytes = vec![0u8; radiance.len()];
    if sigma > 0.0 {
        let table = noise_table();
        let sigma = sigma as f32;
        let mut rng = ChaCha8Rng::seed_from_u64(mix_seed(seed ^ NOISE_STREAM, frame as u64));
        for (out, input) in bytes.chunks_mut(4).zip(radiance.chunks(4)) {
            let bits = rng.next_u64();
            for (k, (o, &value)) in out.iter_mut().zip(input).enumerate() {
                let noise = table[((bits >> (16 * k)) & 0xffff) as usize];
                *o = (value + sigma * noise + 0.5).clamp(0.0, 255.0) as u8;
            }
        }
    } else {
        for (o, &value) in bytes.iter_mut().zip(radiance) {
            *o = (value + 0.5).clamp(0.0, 255.0) as u8;
        }
    }
    // The buffer has exactly width × height bytes by construction.
    GrayImage::from_raw(width, height, bytes).unwrap_or_else(|| GrayImage::new(width, height))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::{Object, Polygon};
    use crate::texture::{Canvas, TextureSet, mip_pyramid};

    /// A white wall at z = 5 m whose left edge projects to column `edge` of a 64×32 image.
    fn wall_scene(edge: f64, camera: &PinholeCamera) -> Scene {
        let x0 = (edge - camera.cx) / camera.fx * 5.0;
        let vertices = vec![
            Point3::new(x0, -10.0, 5.0),
            Point3::new(10.0, -10.0, 5.0),
            Point3::new(10.0, 10.0, 5.0),
            Point3::new(x0, 10.0, 5.0),
        ];
        let mut textures = TextureSet::default();
        textures.push(mip_pyramid(&Canvas::new(8, 8, 1.0, 1.0, 1.0)));
        Scene {
            vertices,
            polygons: vec![Polygon {
                vertices: 0..4,
                normal: -Vector3::z(),
                origin: Point3::new(x0, -10.0, 5.0),
                u_axis: Vector3::x() * 0.1,
                v_axis: Vector3::y() * 0.1,
                u_offset: 0.0,
                v_offset: 0.0,
                shade: 1.0,
                shade_axis: Vector3::zeros(),
                texture: 0,
            }],
            objects: vec![Object {
                polygons: 0..1,
                center: Point3::new(5.0, 0.0, 5.0),
                radius: 20.0,
            }],
            textures,
            landmarks: Vec::new(),
            sky: None,
        }
    }

    #[test]
    fn edges_are_area_sampled_and_move_with_sub_pixel_motion() {
        let camera = PinholeCamera::ideal(64, 32, 50.0, 50.0, 31.5, 15.5).unwrap();
        let renderer = Renderer::new(camera);
        let mut levels = Vec::new();
        for step in 0..10 {
            // The edge sweeps across pixel 20's footprint [19.5, 20.5).
            let edge = 19.55 + 0.1 * step as f64;
            let scene = wall_scene(edge, &camera);
            let mut out = vec![0.0f32; 64 * 32];
            renderer.accumulate(&scene, &Isometry3::identity(), 1.0, true, &mut out);
            let row = &out[16 * 64..17 * 64];
            assert!(
                row[18] == 0.0 && (row[22] - 255.0).abs() < 0.5,
                "{:?}",
                &row[17..23]
            );
            levels.push(row[20]);
        }
        // Coverage falls as the edge moves right, in four sample steps (no AA: one step).
        assert!(levels.windows(2).all(|w| w[1] <= w[0] + 1e-3), "{levels:?}");
        let mut distinct: Vec<i32> = levels
            .iter()
            .map(|v| (v / 255.0 * 4.0).round() as i32)
            .collect();
        distinct.dedup();
        assert!(distinct.len() >= 4, "{levels:?}");
    }

    #[test]
    fn fast_log2_is_close() {
        for x in [1e-6f32, 0.01, 0.5, 1.0, 1.5, 3.0, 1000.0, 123456.0] {
            assert!((fast_log2(x) - x.log2()).abs() < 0.01, "{x}");
        }
    }

    #[test]
    fn noise_table_is_standard_normal() {
        let table = noise_table();
        let n = table.len() as f64;
        let mean: f64 = table.iter().map(|&x| f64::from(x)).sum::<f64>() / n;
        let var: f64 = table.iter().map(|&x| f64::from(x).powi(2)).sum::<f64>() / n;
        assert!(mean.abs() < 1e-6, "{mean}");
        assert!((var - 1.0).abs() < 2e-3, "{var}");
        assert!((inverse_normal_cdf(0.975) - 1.959_963_985).abs() < 1e-8);
    }
}
