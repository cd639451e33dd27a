//! Scene representation: convex planar polygons with affine texture maps and per-polygon
//! (or, on cylinders, linearly varying) shading, grouped in objects with bounding spheres.

use std::f64::consts::PI;
use std::ops::Range;

use nalgebra::{Point3, Vector2, Vector3};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use crate::materials::{self, Material};
use crate::texture::{Canvas, TextureSet, mip_pyramid, texture_side};

/// Ground-truth marker: a dark Gaussian spot (σ below) on a light square patch 6 σ wide
/// each side, so that a window of ~3 σ stays on the patch even at 60° from the normal.
const MARKER_SIGMA: f64 = 0.015;
const MARKER_PATCH_HALF: f64 = 0.09;
const MARKER_PATCH_ALBEDO: f32 = 0.92;
const MARKER_SPOT_ALBEDO: f32 = 0.05;
/// Markers keep this far from a face's border and from each other (m).
const MARKER_BORDER: f64 = 0.12;
const MARKER_SPACING: f64 = 0.6;

/// A point of the scene whose rendering is known exactly: the centre of a dark Gaussian spot
/// painted on a flat surface. Tests locate it in images to check the ground truth.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Landmark {
    /// World position of the spot's centre.
    pub position: Point3<f64>,
    /// Unit normal of the surface it is painted on (pointing to the side it is seen from).
    pub normal: Vector3<f64>,
    /// Standard deviation of the spot (m).
    pub sigma: f64,
    /// Half side of the light square patch around it (m).
    pub patch_half: f64,
}

/// Simple lighting: ambient plus one directional light, per surface normal.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Lighting {
    /// Unit vector toward the light.
    pub toward_light: Vector3<f64>,
    pub ambient: f64,
    pub diffuse: f64,
}

impl Lighting {
    pub fn shade(&self, normal: &Vector3<f64>) -> f64 {
        self.ambient + self.diffuse * normal.dot(&self.toward_light).max(0.0)
    }
}

/// Background seen where no surface is: a sky gradient by elevation (albedo units).
#[derive(Debug, Clone, Copy)]
pub(crate) struct Sky {
    pub horizon: f32,
    pub zenith: f32,
}

#[derive(Debug, Clone)]
pub(crate) struct Polygon {
    pub vertices: Range<u32>,
    pub normal: Vector3<f64>,
    pub origin: Point3<f64>,
    /// Level-0 texel coordinates: `U = u_offset + (X − origin) · u_axis`, same for V.
    pub u_axis: Vector3<f64>,
    pub v_axis: Vector3<f64>,
    pub u_offset: f64,
    pub v_offset: f64,
    /// Shading factor: `shade + (X − origin) · shade_axis`.
    pub shade: f64,
    pub shade_axis: Vector3<f64>,
    pub texture: u32,
}

#[derive(Debug, Clone)]
pub(crate) struct Object {
    pub polygons: Range<u32>,
    pub center: Point3<f64>,
    pub radius: f64,
}

#[derive(Debug)]
pub(crate) struct Scene {
    pub vertices: Vec<Point3<f64>>,
    pub polygons: Vec<Polygon>,
    pub objects: Vec<Object>,
    pub textures: TextureSet,
    pub landmarks: Vec<Landmark>,
    pub sky: Option<Sky>,
}

impl Scene {
    /// Distance from a point to the nearest polygon (brute force; for tests and checks).
    pub fn distance_to_surfaces(&self, point: &Point3<f64>) -> f64 {
        self.polygons
            .iter()
            .map(|polygon| {
                let vertices =
                    &self.vertices[polygon.vertices.start as usize..polygon.vertices.end as usize];
                distance_to_convex_polygon(point, vertices, &polygon.normal)
            })
            .fold(f64::INFINITY, f64::min)
    }
}

fn distance_to_convex_polygon(
    p: &Point3<f64>,
    vertices: &[Point3<f64>],
    normal: &Vector3<f64>,
) -> f64 {
    let height = (p - vertices[0]).dot(normal);
    let foot = p - normal * height;
    let n = vertices.len();
    let edges = (0..n).map(|i| (vertices[i], vertices[(i + 1) % n]));
    // Inside when the foot is on the same side of every edge (either winding).
    let sides: Vec<f64> = edges
        .clone()
        .map(|(a, b)| (b - a).cross(&(foot - a)).dot(normal))
        .collect();
    if sides.iter().all(|&s| s >= 0.0) || sides.iter().all(|&s| s <= 0.0) {
        return height.abs();
    }
    edges
        .map(|(a, b)| {
            let ab = b - a;
            let t = ((p - a).dot(&ab) / ab.norm_squared()).clamp(0.0, 1.0);
            (p - (a + ab * t)).norm()
        })
        .fold(f64::INFINITY, f64::min)
}

/// A texture to paint: size, material and where markers go (metres in face coordinates).
struct TextureJob {
    width: usize,
    height: usize,
    size_m: (f64, f64),
    material: Material,
    seed: u64,
    markers: Vec<Vector2<f64>>,
}

/// Texel densities (texels per metre): fine for things seen at 1-3 m, coarser for big
/// surfaces (capped by the texture size anyway).
pub(crate) const DENSITY_NEAR: f64 = 128.0;
pub(crate) const DENSITY_MEDIUM: f64 = 64.0;
pub(crate) const DENSITY_FAR: f64 = 24.0;

/// Builds a scene deterministically from a seed.
pub(crate) struct SceneBuilder {
    seed: u64,
    pub rng: ChaCha8Rng,
    vertices: Vec<Point3<f64>>,
    polygons: Vec<Polygon>,
    objects: Vec<Object>,
    jobs: Vec<TextureJob>,
    landmarks: Vec<Landmark>,
    lighting: Lighting,
    object_start: usize,
    sky: Option<Sky>,
}

/// splitmix64 finaliser: decorrelates seeds derived from (seed, index).
pub(crate) fn mix_seed(seed: u64, index: u64) -> u64 {
    let mut z = seed
        .wrapping_add(index.wrapping_mul(0x9E37_79B9_7F4A_7C15))
        .wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Which faces of a box to build (faces never seen cost texture memory for nothing).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Faces {
    All,
    /// Standing on something: no bottom.
    NoBottom,
    /// Taller than any camera and standing: sides only.
    Sides,
}

/// Which face of a box.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Face {
    Top,
    Bottom,
    Side,
}

impl SceneBuilder {
    pub fn new(seed: u64, lighting: Lighting, sky: Option<Sky>) -> Self {
        Self {
            seed,
            rng: ChaCha8Rng::seed_from_u64(mix_seed(seed, 0x5CE7E)),
            vertices: Vec::new(),
            polygons: Vec::new(),
            objects: Vec::new(),
            jobs: Vec::new(),
            landmarks: Vec::new(),
            lighting,
            object_start: 0,
            sky,
        }
    }

    fn texture(&mut self, size_m: (f64, f64), density: f64, material: Material) -> u32 {
        let width = texture_side(size_m.0, density);
        let height = texture_side(size_m.1, density);
        let index = self.jobs.len();
        self.jobs.push(TextureJob {
            width,
            height,
            size_m,
            material,
            seed: mix_seed(self.seed, 1 + index as u64),
            markers: Vec::new(),
        });
        index as u32
    }

    /// Closes the current object (the polygons added since the last call).
    pub fn end_object(&mut self) {
        let range = self.object_start..self.polygons.len();
        self.object_start = self.polygons.len();
        if range.is_empty() {
            return;
        }
        let mut lo = Vector3::repeat(f64::INFINITY);
        let mut hi = Vector3::repeat(f64::NEG_INFINITY);
        for polygon in &self.polygons[range.clone()] {
            for v in &self.vertices[polygon.vertices.start as usize..polygon.vertices.end as usize]
            {
                lo = lo.inf(&v.coords);
                hi = hi.sup(&v.coords);
            }
        }
        let center = Point3::from((lo + hi) * 0.5);
        let radius = (hi - lo).norm() * 0.5;
        self.objects.push(Object {
            polygons: range.start as u32..range.end as u32,
            center,
            radius,
        });
    }

    /// A rectangle seen from the side its normal points to: `top_left` corner, `right` and
    /// `down` edges as a viewer facing it sees them. `markers`: how many ground-truth markers
    /// to try to place on it.
    pub fn rect(
        &mut self,
        top_left: Point3<f64>,
        right: Vector3<f64>,
        down: Vector3<f64>,
        material: Material,
        density: f64,
        markers: usize,
    ) {
        let size_m = (right.norm(), down.norm());
        let texture = self.texture(size_m, density, material);
        let (width, height) = {
            let job = &self.jobs[texture as usize];
            (job.width as f64, job.height as f64)
        };
        let normal = down.cross(&right).normalize();
        let first = self.vertices.len() as u32;
        self.vertices.extend([
            top_left,
            top_left + right,
            top_left + right + down,
            top_left + down,
        ]);
        self.polygons.push(Polygon {
            vertices: first..first + 4,
            normal,
            origin: top_left,
            u_axis: right * (width / right.norm_squared()),
            v_axis: down * (height / down.norm_squared()),
            u_offset: 0.0,
            v_offset: 0.0,
            shade: self.lighting.shade(&normal),
            shade_axis: Vector3::zeros(),
            texture,
        });
        self.place_markers(texture, top_left, right, down, normal, markers);
    }

    fn place_markers(
        &mut self,
        texture: u32,
        top_left: Point3<f64>,
        right: Vector3<f64>,
        down: Vector3<f64>,
        normal: Vector3<f64>,
        count: usize,
    ) {
        let (w, h) = (right.norm(), down.norm());
        if count == 0 || w < 2.0 * MARKER_BORDER || h < 2.0 * MARKER_BORDER {
            return;
        }
        let mut placed: Vec<Vector2<f64>> = Vec::new();
        for _ in 0..count * 8 {
            if placed.len() == count {
                break;
            }
            let candidate = Vector2::new(
                self.rng.random_range(MARKER_BORDER..w - MARKER_BORDER),
                self.rng.random_range(MARKER_BORDER..h - MARKER_BORDER),
            );
            if placed
                .iter()
                .all(|p| (p - candidate).norm() >= MARKER_SPACING)
            {
                placed.push(candidate);
            }
        }
        for p in &placed {
            self.landmarks.push(Landmark {
                position: top_left + right * (p.x / w) + down * (p.y / h),
                normal,
                sigma: MARKER_SIGMA,
                patch_half: MARKER_PATCH_HALF,
            });
        }
        self.jobs[texture as usize].markers.extend(placed);
    }

    /// A box with edges along the rotated axes; `material(face, rng)` picks each face's
    /// material; `faces` says which faces exist; each side and the top get up to
    /// `markers_per_face` ground-truth markers.
    #[allow(clippy::too_many_arguments)]
    pub fn cuboid(
        &mut self,
        center: Point3<f64>,
        half: Vector3<f64>,
        yaw: f64,
        density: f64,
        faces: Faces,
        markers_per_face: usize,
        mut material: impl FnMut(Face, &mut ChaCha8Rng) -> Material,
    ) {
        let (sin, cos) = yaw.sin_cos();
        let ex = Vector3::new(cos, sin, 0.0);
        let ey = Vector3::new(-sin, cos, 0.0);
        let ez = Vector3::z();
        let axes = [(ex, half.x), (ey, half.y)];
        // Four sides: outward normal n, up = z, right = up × n.
        for (axis, extent) in axes {
            for sign in [1.0, -1.0] {
                let n = axis * sign;
                let right = ez.cross(&n);
                let right_extent = if axis == ex { half.y } else { half.x };
                let top_left = center + n * extent - right * right_extent + ez * half.z;
                let m = material(Face::Side, &mut self.rng);
                self.rect(
                    top_left,
                    right * (2.0 * right_extent),
                    -ez * (2.0 * half.z),
                    m,
                    density,
                    markers_per_face,
                );
            }
        }
        // Top: seen from above with "up" = +ey.
        if faces != Faces::Sides {
            let m = material(Face::Top, &mut self.rng);
            self.rect(
                center + ez * half.z - ex * half.x + ey * half.y,
                ex * (2.0 * half.x),
                -ey * (2.0 * half.y),
                m,
                density,
                markers_per_face,
            );
        }
        if faces == Faces::All {
            let m = material(Face::Bottom, &mut self.rng);
            self.rect(
                center - ez * half.z + ex * half.x + ey * half.y,
                -ex * (2.0 * half.x),
                -ey * (2.0 * half.y),
                m,
                density,
                0,
            );
        }
    }

    /// A cylinder from `base` along unit `axis` with `segments` facets, smooth-shaded; its
    /// side texture wraps around (U) and runs along the axis from the far end (V).
    #[allow(clippy::too_many_arguments)]
    pub fn cylinder(
        &mut self,
        base: Point3<f64>,
        axis: Vector3<f64>,
        radius: f64,
        length: f64,
        segments: usize,
        density: f64,
        side: Material,
        caps: Option<(Material, Material)>,
        markers: usize,
    ) {
        let axis = axis.normalize();
        let helper = if axis.z.abs() < 0.9 {
            Vector3::z()
        } else {
            Vector3::x()
        };
        let e1 = helper.cross(&axis).normalize();
        let e1 = if axis.z.abs() >= 0.9 {
            Vector3::x()
        } else {
            e1
        };
        let e2 = axis.cross(&e1);
        let circumference = 2.0 * PI * radius;
        let texture = self.texture((circumference, length), density, side);
        let (width, height) = {
            let job = &self.jobs[texture as usize];
            (job.width as f64, job.height as f64)
        };
        let top = base + axis * length;
        let radial = |k: usize| {
            let angle = 2.0 * PI * k as f64 / segments as f64;
            e1 * angle.cos() + e2 * angle.sin()
        };
        for k in 0..segments {
            let (ra, rb) = (radial(k), radial(k + 1));
            let top_left = top + ra * radius;
            let right = (rb - ra) * radius;
            let down = -axis * length;
            let normal = (ra + rb).normalize();
            let first = self.vertices.len() as u32;
            self.vertices.extend([
                top_left,
                top_left + right,
                top_left + right + down,
                top_left + down,
            ]);
            let (shade_a, shade_b) = (self.lighting.shade(&ra), self.lighting.shade(&rb));
            let u_per_metre = right / right.norm_squared();
            self.polygons.push(Polygon {
                vertices: first..first + 4,
                normal,
                origin: top_left,
                u_axis: u_per_metre * (width / segments as f64),
                v_axis: down * (height / down.norm_squared()),
                u_offset: width * k as f64 / segments as f64,
                v_offset: 0.0,
                shade: shade_a,
                shade_axis: u_per_metre * (shade_b - shade_a),
                texture,
            });
        }
        // Markers at facet centres (on the facet plane, where the texture is drawn).
        if length > 2.0 * MARKER_BORDER {
            for _ in 0..markers {
                let k = self.rng.random_range(0..segments);
                let t = self.rng.random_range(MARKER_BORDER..length - MARKER_BORDER);
                let (ra, rb) = (radial(k), radial(k + 1));
                let position = top + (ra + rb) * (0.5 * radius) - axis * t;
                self.landmarks.push(Landmark {
                    position,
                    normal: (ra + rb).normalize(),
                    sigma: MARKER_SIGMA,
                    patch_half: MARKER_PATCH_HALF,
                });
                let x = circumference * (k as f64 + 0.5) / segments as f64;
                self.jobs[texture as usize].markers.push(Vector2::new(x, t));
            }
        }
        if let Some((top_material, bottom_material)) = caps {
            for (center, normal, material) in
                [(top, axis, top_material), (base, -axis, bottom_material)]
            {
                let texture = self.texture((2.0 * radius, 2.0 * radius), density, material);
                let side = {
                    let job = &self.jobs[texture as usize];
                    job.width as f64
                };
                let first = self.vertices.len() as u32;
                let order: Vec<usize> = if normal == axis {
                    (0..segments).collect()
                } else {
                    (0..segments).rev().collect()
                };
                self.vertices
                    .extend(order.iter().map(|&k| center + radial(k) * radius));
                // Seen from outside, u along e1 (or −e1 on the bottom), v along ∓e2.
                let right = if normal == axis { e1 } else { -e1 };
                let down = normal.cross(&right);
                let down = -down;
                self.polygons.push(Polygon {
                    vertices: first..first + segments as u32,
                    normal,
                    origin: center,
                    u_axis: right * (side / (2.0 * radius)),
                    v_axis: down * (side / (2.0 * radius)),
                    u_offset: side * 0.5,
                    v_offset: side * 0.5,
                    shade: self.lighting.shade(&normal),
                    shade_axis: Vector3::zeros(),
                    texture,
                });
            }
        }
    }

    /// Paints every texture (in parallel) and returns the scene.
    pub fn finish(mut self) -> Scene {
        self.end_object();
        let painted: Vec<Vec<(usize, usize, Vec<u8>)>> = self
            .jobs
            .par_iter()
            .map(|job| {
                let mut canvas = Canvas::new(
                    job.width,
                    job.height,
                    job.width as f64 / job.size_m.0,
                    job.height as f64 / job.size_m.1,
                    0.5,
                );
                let mut rng = ChaCha8Rng::seed_from_u64(job.seed);
                materials::paint(&job.material, &mut canvas, &mut rng);
                for p in &job.markers {
                    canvas.rect(
                        p.x - MARKER_PATCH_HALF,
                        p.y - MARKER_PATCH_HALF,
                        p.x + MARKER_PATCH_HALF,
                        p.y + MARKER_PATCH_HALF,
                        MARKER_PATCH_ALBEDO,
                        1.0,
                    );
                    canvas.gaussian(p.x, p.y, MARKER_SIGMA, MARKER_SPOT_ALBEDO, 1.0);
                }
                mip_pyramid(&canvas)
            })
            .collect();
        let mut textures = TextureSet::default();
        for levels in painted {
            textures.push(levels);
        }
        Scene {
            vertices: self.vertices,
            polygons: self.polygons,
            objects: self.objects,
            textures,
            landmarks: self.landmarks,
            sky: self.sky,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn distance_to_a_square() {
        let square = [
            Point3::new(0.0, 0.0, 0.0),
            Point3::new(1.0, 0.0, 0.0),
            Point3::new(1.0, 1.0, 0.0),
            Point3::new(0.0, 1.0, 0.0),
        ];
        let up = Vector3::z();
        assert!(
            (distance_to_convex_polygon(&Point3::new(0.5, 0.5, 2.0), &square, &up) - 2.0).abs()
                < 1e-12
        );
        assert!(
            (distance_to_convex_polygon(&Point3::new(2.0, 0.5, 0.0), &square, &up) - 1.0).abs()
                < 1e-12
        );
        let reversed: Vec<Point3<f64>> = square.iter().rev().copied().collect();
        assert!(
            (distance_to_convex_polygon(&Point3::new(0.5, 0.5, -3.0), &reversed, &up) - 3.0).abs()
                < 1e-12
        );
    }

    /// Every polygon is planar, faces along its normal, and maps its vertices inside its
    /// texture: what the renderer's closed-form texture coordinates rely on.
    #[test]
    fn scene_polygons_are_planar_and_textured_inside_their_maps() {
        for scene in [crate::warehouse::build(3), crate::yard::build(3)] {
            for polygon in &scene.polygons {
                let vertices =
                    &scene.vertices[polygon.vertices.start as usize..polygon.vertices.end as usize];
                assert!(vertices.len() >= 3);
                let texture = scene.textures.get(polygon.texture);
                let (w, h) = (f64::from(texture.width()), f64::from(texture.height()));
                for v in vertices {
                    let offset = v - polygon.origin;
                    assert!(
                        offset.dot(&polygon.normal).abs() < 1e-9,
                        "vertex off the plane"
                    );
                    let u = polygon.u_offset + offset.dot(&polygon.u_axis);
                    let t = polygon.v_offset + offset.dot(&polygon.v_axis);
                    assert!(
                        (-1e-6..=w + 1e-6).contains(&u) && (-1e-6..=h + 1e-6).contains(&t),
                        "({u}, {t}) outside {w}×{h}"
                    );
                }
                // Texture axes lie in the polygon's plane.
                assert!(
                    polygon.u_axis.dot(&polygon.normal).abs()
                        < 1e-9 * polygon.u_axis.norm().max(1.0)
                );
            }
            assert!(!scene.landmarks.is_empty());
            for landmark in &scene.landmarks {
                assert!(scene.distance_to_surfaces(&landmark.position) < 1e-9);
            }
        }
    }
}
