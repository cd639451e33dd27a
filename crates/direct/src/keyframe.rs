//! Keyframes: semi-dense pixel selection (gradient magnitude above a threshold) with an
//! inverse depth per selected pixel, on every pyramid level; and the two depth sources
//! (a per-pixel depth image such as the synthetic renderer's, or map points propagated to
//! nearby high-gradient pixels).

use geometry::PinholeCamera;
use nalgebra::Point3;

use crate::error::DirectError;
use crate::pyramid::{GrayF32, Pyramid, PyramidConfig, PyramidLevel};

/// One selected keyframe pixel: its point in the keyframe's camera frame (metres, from the
/// pixel's bearing and inverse depth) and its intensity (the paper's per-Keypoint vector).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KeyPoint {
    pub point_in_keyframe: [f32; 3],
    pub intensity: f32,
    /// Pixel of the level it was selected on, and its inverse depth (1/m).
    pub pixel: [u16; 2],
    pub inverse_depth: f32,
}

/// How keyframe pixels are selected.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KeyframeConfig {
    pub pyramid: PyramidConfig,
    /// Smallest gradient magnitude (grey levels per pixel, central differences / 2) of a
    /// selected pixel at the finest level.
    pub gradient_threshold: f32,
    /// Per coarser level the threshold is multiplied by this: box averaging smooths edges, so
    /// the same threshold would select ever fewer pixels.
    pub threshold_per_level: f32,
    /// Neighbouring inverse depths averaged into one coarser pixel must agree within this
    /// ratio; across a depth edge the average would be a depth that exists nowhere.
    pub max_inverse_depth_ratio: f32,
    /// At most this many points at the finest level, half as many per coarser level: where
    /// more pixels pass the threshold, it is raised (by a gradient histogram) until this many
    /// do. Textured scenes pass 40 % of all pixels, and the cost is linear in points.
    pub max_points: usize,
}

impl Default for KeyframeConfig {
    fn default() -> Self {
        Self {
            pyramid: PyramidConfig::default(),
            gradient_threshold: 5.0,
            threshold_per_level: 0.8,
            max_inverse_depth_ratio: 1.25,
            max_points: 6000,
        }
    }
}

/// A keyframe: its pyramid and, per level, the selected points.
#[derive(Debug, Clone)]
pub struct Keyframe {
    pub pyramid: Pyramid,
    pub points: Vec<Vec<KeyPoint>>,
}

impl Keyframe {
    /// Builds the keyframe from its image, camera and per-pixel inverse depth (`image`'s
    /// size; 0 means unknown). Non-finite or negative inverse depths are an error.
    pub fn new(
        image: &GrayF32,
        camera: &PinholeCamera,
        inverse_depth: &[f32],
        config: &KeyframeConfig,
    ) -> Result<Self, DirectError> {
        let pyramid = Pyramid::new(image, camera, &config.pyramid)?;
        Self::from_pyramid(pyramid, image.width, image.height, inverse_depth, config)
    }

    /// As [`Keyframe::new`] for a frame whose pyramid is built already (a tracked frame
    /// promoted to keyframe); `inverse_depth` is `width`×`height`, the size of the image the
    /// pyramid was built from.
    pub fn from_pyramid(
        pyramid: Pyramid,
        width: u32,
        height: u32,
        inverse_depth: &[f32],
        config: &KeyframeConfig,
    ) -> Result<Self, DirectError> {
        if inverse_depth.len() != width as usize * height as usize {
            return Err(DirectError::BufferSize {
                got: inverse_depth.len(),
                width,
                height,
            });
        }
        if let Some(i) = inverse_depth
            .iter()
            .position(|&v| !v.is_finite() || v < 0.0)
        {
            return Err(DirectError::NonFiniteDepth {
                x: (i % width as usize) as u32,
                y: (i / width as usize) as u32,
                value: inverse_depth[i],
            });
        }
        let mut level_depth = GrayF32::new(width, height, inverse_depth.to_vec())?;
        let mut points = Vec::with_capacity(pyramid.levels.len());
        let mut threshold = config.gradient_threshold;
        let mut max_points = config.max_points.max(1);
        for level in &pyramid.levels {
            level_depth = downsample_inverse_depth(
                &level_depth,
                level.camera.width,
                level.camera.height,
                config.max_inverse_depth_ratio,
            );
            points.push(select(level, &level_depth.data, threshold, max_points));
            threshold *= config.threshold_per_level;
            max_points = (max_points / 2).max(1);
        }
        if points[0].is_empty() {
            return Err(DirectError::NoSelectedPixels {
                threshold: config.gradient_threshold,
            });
        }
        Ok(Self { pyramid, points })
    }

    pub fn selected(&self) -> usize {
        self.points.iter().map(Vec::len).sum()
    }
}

/// Pixels of `level` with a gradient magnitude ≥ `threshold` (raised so that at most about
/// `max_points` pass) and a known inverse depth.
fn select(
    level: &PyramidLevel,
    inverse_depth: &[f32],
    threshold: f32,
    max_points: usize,
) -> Vec<KeyPoint> {
    let c = level.camera;
    let (w, h) = (c.width as usize, c.height as usize);
    let threshold = adapted_threshold(level, inverse_depth, threshold, max_points);
    let threshold_sq = threshold * threshold;
    let mut points = Vec::new();
    for y in 1..h.saturating_sub(1) {
        for x in 1..w.saturating_sub(1) {
            let i = y * w + x;
            let [intensity, gx, gy, _] = level.texels[i];
            let rho = inverse_depth[i];
            if rho > 0.0 && gx * gx + gy * gy >= threshold_sq {
                let (xn, yn) = ((x as f32 - c.cx) / c.fx, (y as f32 - c.cy) / c.fy);
                points.push(KeyPoint {
                    point_in_keyframe: [xn / rho, yn / rho, 1.0 / rho],
                    intensity,
                    pixel: [x as u16, y as u16],
                    inverse_depth: rho,
                });
            }
        }
    }
    points
}

/// The smallest threshold ≥ `threshold` (in steps of 1/4 grey level) that at most
/// `max_points` interior pixels with depth pass.
fn adapted_threshold(
    level: &PyramidLevel,
    inverse_depth: &[f32],
    threshold: f32,
    max_points: usize,
) -> f32 {
    const BINS: usize = 1024;
    const BIN: f32 = 0.25;
    let mut histogram = vec![0usize; BINS];
    let (w, h) = (level.camera.width as usize, level.camera.height as usize);
    for y in 1..h.saturating_sub(1) {
        for x in 1..w.saturating_sub(1) {
            let i = y * w + x;
            let [_, gx, gy, _] = level.texels[i];
            let magnitude = gx.hypot(gy);
            if inverse_depth[i] > 0.0 && magnitude >= threshold {
                histogram[((magnitude / BIN) as usize).min(BINS - 1)] += 1;
            }
        }
    }
    let mut above = 0;
    for bin in (0..BINS).rev() {
        if above + histogram[bin] > max_points {
            return threshold.max((bin + 1) as f32 * BIN);
        }
        above += histogram[bin];
    }
    threshold
}

/// Area-average of the known (> 0) inverse depths to `width`×`height`; an output pixel is
/// known when at least half its area is and its contributions agree within `max_ratio`.
fn downsample_inverse_depth(src: &GrayF32, width: u32, height: u32, max_ratio: f32) -> GrayF32 {
    if src.width == width && src.height == height {
        return src.clone();
    }
    let sx = src.width as f32 / width as f32;
    let sy = src.height as f32 / height as f32;
    let mut data = vec![0.0f32; width as usize * height as usize];
    for y in 0..height {
        let (y0, y1) = (
            (y as f32 * sy) as u32,
            (((y + 1) as f32 * sy).ceil() as u32).min(src.height),
        );
        for x in 0..width {
            let (x0, x1) = (
                (x as f32 * sx) as u32,
                (((x + 1) as f32 * sx).ceil() as u32).min(src.width),
            );
            let (mut sum, mut known, mut total) = (0.0f32, 0u32, 0u32);
            let (mut lo, mut hi) = (f32::INFINITY, 0.0f32);
            for yy in y0..y1 {
                for xx in x0..x1 {
                    total += 1;
                    let v = src.at(xx, yy);
                    if v > 0.0 {
                        sum += v;
                        known += 1;
                        lo = lo.min(v);
                        hi = hi.max(v);
                    }
                }
            }
            if known > 0 && 2 * known >= total && hi <= lo * max_ratio {
                data[y as usize * width as usize + x as usize] = sum / known as f32;
            }
        }
    }
    GrayF32 {
        width,
        height,
        data,
    }
}

/// Inverse depth from a metric depth image (`f32::INFINITY` or 0 where nothing is, as the
/// synthetic renderer writes): 1/z, 0 where unknown. NaN or negative depth is an error.
pub fn inverse_depth_from_depth(
    depth: &[f32],
    width: u32,
    height: u32,
) -> Result<Vec<f32>, DirectError> {
    if depth.len() != width as usize * height as usize {
        return Err(DirectError::BufferSize {
            got: depth.len(),
            width,
            height,
        });
    }
    depth
        .iter()
        .enumerate()
        .map(|(i, &z)| {
            if z.is_nan() || z < 0.0 {
                Err(DirectError::NonFiniteDepth {
                    x: (i % width as usize) as u32,
                    y: (i / width as usize) as u32,
                    value: z,
                })
            } else if z == 0.0 || z.is_infinite() {
                Ok(0.0)
            } else {
                Ok(1.0 / z)
            }
        })
        .collect()
}

/// How map points become a keyframe depth image.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PropagationConfig {
    /// Pixels (of the input image) around a projected point that may take its inverse depth.
    pub radius: u32,
    /// Only pixels with at least this gradient magnitude take a propagated depth (the point's
    /// own pixel always does): those are the pixels the tracker can select.
    pub gradient_threshold: f32,
}

impl Default for PropagationConfig {
    fn default() -> Self {
        Self {
            radius: 4,
            gradient_threshold: 5.0,
        }
    }
}

/// Inverse depth image (the image's size, 0 where unknown) from map points in the keyframe's
/// camera frame. Each point is projected (a z-buffer keeps the nearest per pixel); then each
/// projected point hands its inverse depth to the high-gradient pixels within `radius`, and a
/// pixel reached by several takes the one closest in the image (ties: the nearer point). A
/// fronto-parallel patch per map point: simple, and wrong across depth edges within `radius`,
/// which the tracker's Huber weights absorb.
pub fn inverse_depth_from_points(
    image: &GrayF32,
    camera: &PinholeCamera,
    points_in_keyframe: &[Point3<f64>],
    config: &PropagationConfig,
) -> Result<Vec<f32>, DirectError> {
    if camera.width != image.width || camera.height != image.height {
        return Err(DirectError::CameraMismatch {
            camera_width: camera.width,
            camera_height: camera.height,
            width: image.width,
            height: image.height,
        });
    }
    let (w, h) = (image.width as usize, image.height as usize);
    let mut seeds = vec![0.0f32; w * h];
    for p in points_in_keyframe {
        if !p.coords.iter().all(|c| c.is_finite()) || p.z <= 1e-6 {
            continue;
        }
        let u = (camera.fx * p.x / p.z + camera.cx).round();
        let v = (camera.fy * p.y / p.z + camera.cy).round();
        if u < 0.0 || v < 0.0 || u >= w as f64 || v >= h as f64 {
            continue;
        }
        let i = v as usize * w + u as usize;
        seeds[i] = seeds[i].max((1.0 / p.z) as f32);
    }
    let d = &image.data;
    let gradient_sq = |x: usize, y: usize| {
        if x == 0 || y == 0 || x + 1 >= w || y + 1 >= h {
            return 0.0;
        }
        let i = y * w + x;
        let (gx, gy) = (0.5 * (d[i + 1] - d[i - 1]), 0.5 * (d[i + w] - d[i - w]));
        gx * gx + gy * gy
    };
    let threshold_sq = config.gradient_threshold * config.gradient_threshold;
    let r = config.radius as i64;
    let mut inverse_depth = vec![0.0f32; w * h];
    let mut distance = vec![i64::MAX; w * h];
    for (i, &rho) in seeds.iter().enumerate() {
        if rho <= 0.0 {
            continue;
        }
        let (sx, sy) = ((i % w) as i64, (i / w) as i64);
        for y in (sy - r).max(0)..=(sy + r).min(h as i64 - 1) {
            for x in (sx - r).max(0)..=(sx + r).min(w as i64 - 1) {
                let d2 = (x - sx).pow(2) + (y - sy).pow(2);
                if d2 > r * r {
                    continue;
                }
                let j = y as usize * w + x as usize;
                if d2 > 0 && gradient_sq(x as usize, y as usize) < threshold_sq {
                    continue;
                }
                if d2 < distance[j] || (d2 == distance[j] && rho > inverse_depth[j]) {
                    distance[j] = d2;
                    inverse_depth[j] = rho;
                }
            }
        }
    }
    Ok(inverse_depth)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn checker(width: u32, height: u32) -> GrayF32 {
        let data = (0..height)
            .flat_map(|y| {
                (0..width).map(move |x| {
                    if (x / 8 + y / 8) % 2 == 0 {
                        40.0
                    } else {
                        200.0
                    }
                })
            })
            .collect();
        GrayF32::new(width, height, data).unwrap()
    }

    #[test]
    fn selection_needs_gradient_and_depth_and_rejects_nan() {
        let image = checker(320, 240);
        let camera = PinholeCamera::ideal(320, 240, 250.0, 250.0, 159.5, 119.5).unwrap();
        let mut rho = vec![0.5f32; 320 * 240];
        let keyframe = Keyframe::new(&image, &camera, &rho, &KeyframeConfig::default()).unwrap();
        for p in &keyframe.points[0] {
            let [_, gx, gy, _] =
                keyframe.pyramid.levels[0].texels[p.pixel[1] as usize * 320 + p.pixel[0] as usize];
            assert!(gx.hypot(gy) >= 5.0);
            assert!((p.point_in_keyframe[2] - 2.0).abs() < 1e-6);
        }
        // Checker edges every 8 px: a few thousand edge pixels, no flat ones.
        assert!(keyframe.points[0].len() > 1000 && keyframe.points[0].len() < 320 * 240 / 2);
        let flat = GrayF32::new(320, 240, vec![100.0; 320 * 240]).unwrap();
        assert!(matches!(
            Keyframe::new(&flat, &camera, &rho, &KeyframeConfig::default()),
            Err(DirectError::NoSelectedPixels { .. })
        ));
        rho[1000] = f32::NAN;
        assert!(matches!(
            Keyframe::new(&image, &camera, &rho, &KeyframeConfig::default()),
            Err(DirectError::NonFiniteDepth { x: 40, y: 3, .. })
        ));
    }

    #[test]
    fn propagation_reaches_edge_pixels_near_a_point_only() {
        let image = checker(160, 120);
        let camera = PinholeCamera::ideal(160, 120, 125.0, 125.0, 79.5, 59.5).unwrap();
        // A point at depth 4 m projecting to pixel (80, 60), next to a checker edge at x = 80.
        let point = Point3::new(
            (80.0 - 79.5) / 125.0 * 4.0,
            (60.0 - 59.5) / 125.0 * 4.0,
            4.0,
        );
        let rho =
            inverse_depth_from_points(&image, &camera, &[point], &PropagationConfig::default())
                .unwrap();
        assert_eq!(rho[60 * 160 + 80], 0.25);
        assert_eq!(rho[60 * 160 + 79], 0.25, "edge pixel next to it");
        assert_eq!(rho[60 * 160 + 82], 0.0, "flat pixel within the radius");
        assert_eq!(rho[60 * 160 + 90], 0.0, "beyond the radius");
    }
}
