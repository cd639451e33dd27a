//! Grey images as `f32`, area resampling to the tracking resolution, and image pyramids whose
//! levels carry interleaved (intensity, ∂x, ∂y) texels for the tracker's bilinear lookups.

use geometry::PinholeCamera;
use image::GrayImage;

use crate::error::DirectError;

/// A grey image with `f32` intensities (0–255 for 8-bit input), row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct GrayF32 {
    pub width: u32,
    pub height: u32,
    pub data: Vec<f32>,
}

impl GrayF32 {
    pub fn new(width: u32, height: u32, data: Vec<f32>) -> Result<Self, DirectError> {
        if data.len() != width as usize * height as usize {
            return Err(DirectError::BufferSize {
                got: data.len(),
                width,
                height,
            });
        }
        Ok(Self {
            width,
            height,
            data,
        })
    }

    pub fn from_gray(image: &GrayImage) -> Self {
        Self {
            width: image.width(),
            height: image.height(),
            data: image.as_raw().iter().map(|&v| f32::from(v)).collect(),
        }
    }

    #[inline]
    pub fn at(&self, x: u32, y: u32) -> f32 {
        self.data[y as usize * self.width as usize + x as usize]
    }

    /// 2×2 box average (odd trailing rows/columns are dropped).
    pub fn halve(&self) -> Self {
        let (w, h) = ((self.width / 2).max(1), (self.height / 2).max(1));
        let src_w = self.width as usize;
        let mut data = Vec::with_capacity(w as usize * h as usize);
        for y in 0..h as usize {
            let r0 = &self.data[2 * y * src_w..];
            let r1 = &self.data[(2 * y + 1).min(self.height as usize - 1) * src_w..];
            for x in 0..w as usize {
                let x1 = (2 * x + 1).min(src_w - 1);
                data.push(0.25 * (r0[2 * x] + r0[x1] + r1[2 * x] + r1[x1]));
            }
        }
        Self {
            width: w,
            height: h,
            data,
        }
    }

    /// Area-average resampling to `width`×`height` (each output pixel averages the source area
    /// it covers, with fractional weights at its edges): no aliasing when shrinking by
    /// non-integer factors (KITTI's 1241×376 to 320×97).
    pub fn resample_area(&self, width: u32, height: u32) -> Self {
        if width == self.width && height == self.height {
            return self.clone();
        }
        let columns = area_weights(self.width as usize, width as usize);
        let rows = area_weights(self.height as usize, height as usize);
        let src_w = self.width as usize;
        // Horizontal pass, then vertical.
        let mut horizontal = vec![0.0f32; width as usize * self.height as usize];
        for y in 0..self.height as usize {
            let src = &self.data[y * src_w..(y + 1) * src_w];
            let dst = &mut horizontal[y * width as usize..(y + 1) * width as usize];
            for (out, taps) in dst.iter_mut().zip(&columns) {
                *out = taps.iter().map(|&(i, w)| src[i] * w).sum();
            }
        }
        let mut data = vec![0.0f32; width as usize * height as usize];
        for (y, taps) in rows.iter().enumerate() {
            let dst = &mut data[y * width as usize..(y + 1) * width as usize];
            for &(i, w) in taps {
                let src = &horizontal[i * width as usize..(i + 1) * width as usize];
                for (out, &value) in dst.iter_mut().zip(src) {
                    *out += w * value;
                }
            }
        }
        Self {
            width,
            height,
            data,
        }
    }
}

/// Per output index, the (source index, weight) pairs of an area-average from `src` to `dst`
/// samples; the weights of one output sum to 1.
fn area_weights(src: usize, dst: usize) -> Vec<Vec<(usize, f32)>> {
    let scale = src as f64 / dst as f64;
    (0..dst)
        .map(|o| {
            let (start, end) = (o as f64 * scale, (o as f64 + 1.0) * scale);
            let mut taps = Vec::new();
            let mut i = start.floor() as usize;
            while (i as f64) < end && i < src {
                let overlap = (end.min(i as f64 + 1.0) - start.max(i as f64)).max(0.0);
                if overlap > 0.0 {
                    taps.push((i, (overlap / scale) as f32));
                }
                i += 1;
            }
            taps
        })
        .collect()
}

/// How the tracking pyramid is built.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PyramidConfig {
    /// Inputs larger than this are area-resampled down to fit (aspect ratio kept) first.
    pub max_width: u32,
    pub max_height: u32,
    /// Number of levels: 4 takes 320×240 down to 40×30.
    pub levels: usize,
}

impl Default for PyramidConfig {
    fn default() -> Self {
        Self {
            max_width: 320,
            max_height: 240,
            levels: 4,
        }
    }
}

impl PyramidConfig {
    /// The base (finest) size for an input of `width`×`height`: at most `max_width`×`max_height`,
    /// the input's aspect ratio, both sides multiples of 2^(levels−1) so every level halves
    /// exactly.
    pub fn base_size(&self, width: u32, height: u32) -> Result<(u32, u32), DirectError> {
        if self.levels == 0 || self.levels > 8 {
            return Err(DirectError::InvalidParameter(format!(
                "pyramid levels must be 1..=8, not {}",
                self.levels
            )));
        }
        let step = 1u32 << (self.levels - 1);
        let scale = (f64::from(self.max_width) / f64::from(width))
            .min(f64::from(self.max_height) / f64::from(height))
            .min(1.0);
        let round_down = |v: f64| ((v + 1e-6).floor() as u32 / step) * step;
        let (w, h) = (
            round_down(f64::from(width) * scale),
            round_down(f64::from(height) * scale),
        );
        // The coarsest level must keep a few pixels inside the interpolation border.
        let min = 8 * step;
        if w < min || h < min {
            return Err(DirectError::ImageTooSmall {
                width,
                height,
                min_width: min,
                min_height: min,
            });
        }
        Ok((w, h))
    }
}

/// The camera of an image resampled from `camera`'s size to `width`×`height` (pixel-centre
/// convention, as [`PinholeCamera::scaled`]).
pub fn resampled_camera(
    camera: &PinholeCamera,
    width: u32,
    height: u32,
) -> Result<PinholeCamera, DirectError> {
    if !camera.distortion.is_zero() {
        return Err(DirectError::DistortedCamera);
    }
    let sx = f64::from(width) / f64::from(camera.width);
    let sy = f64::from(height) / f64::from(camera.height);
    PinholeCamera::ideal(
        width,
        height,
        camera.fx * sx,
        camera.fy * sy,
        (camera.cx + 0.5) * sx - 0.5,
        (camera.cy + 0.5) * sy - 0.5,
    )
    .map_err(|e| DirectError::InvalidParameter(format!("resampled camera: {e}")))
}

/// Pinhole intrinsics of one pyramid level, in `f32` for the inner loops.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LevelCamera {
    pub width: u32,
    pub height: u32,
    pub fx: f32,
    pub fy: f32,
    pub cx: f32,
    pub cy: f32,
}

impl LevelCamera {
    fn from_pinhole(camera: &PinholeCamera) -> Self {
        Self {
            width: camera.width,
            height: camera.height,
            fx: camera.fx as f32,
            fy: camera.fy as f32,
            cx: camera.cx as f32,
            cy: camera.cy as f32,
        }
    }
}

/// One level: the image and, per pixel, `[intensity, ∂x, ∂y, 0]` (central differences / 2,
/// the paper's gradients; zero on the one-pixel border).
#[derive(Debug, Clone)]
pub struct PyramidLevel {
    pub camera: LevelCamera,
    pub image: GrayF32,
    pub texels: Vec<[f32; 4]>,
}

impl PyramidLevel {
    fn new(camera: LevelCamera, image: GrayF32) -> Self {
        let (w, h) = (image.width as usize, image.height as usize);
        let d = &image.data;
        let mut texels = vec![[0.0f32; 4]; w * h];
        for y in 0..h {
            for x in 0..w {
                let i = y * w + x;
                texels[i][0] = d[i];
                if x > 0 && x + 1 < w && y > 0 && y + 1 < h {
                    texels[i][1] = 0.5 * (d[i + 1] - d[i - 1]);
                    texels[i][2] = 0.5 * (d[i + w] - d[i - w]);
                }
            }
        }
        Self {
            camera,
            image,
            texels,
        }
    }

    /// Bilinear (intensity, ∂x, ∂y) at a sub-pixel position, or `None` when the 2×2 window
    /// is not inside the gradient-valid interior.
    #[inline(always)]
    pub fn sample(&self, u: f32, v: f32) -> Option<[f32; 3]> {
        let (w, h) = (self.camera.width as f32, self.camera.height as f32);
        if !(u >= 1.0 && v >= 1.0 && u < w - 2.0 && v < h - 2.0) {
            return None;
        }
        let (x0, y0) = (u as usize, v as usize);
        let (ax, ay) = (u - x0 as f32, v - y0 as f32);
        let stride = self.camera.width as usize;
        let i = y0 * stride + x0;
        let t = &self.texels;
        let (t00, t01, t10, t11) = (t[i], t[i + 1], t[i + stride], t[i + stride + 1]);
        let w00 = (1.0 - ax) * (1.0 - ay);
        let w01 = ax * (1.0 - ay);
        let w10 = (1.0 - ax) * ay;
        let w11 = ax * ay;
        let mut out = [0.0f32; 3];
        for (c, o) in out.iter_mut().enumerate() {
            *o = w00 * t00[c] + w01 * t01[c] + w10 * t10[c] + w11 * t11[c];
        }
        Some(out)
    }
}

/// An image pyramid, finest level first.
#[derive(Debug, Clone)]
pub struct Pyramid {
    pub levels: Vec<PyramidLevel>,
}

impl Pyramid {
    /// Resamples `image` to the config's base size, then halves it `levels − 1` times.
    /// `camera` is the input image's camera (pinhole, no distortion).
    pub fn new(
        image: &GrayF32,
        camera: &PinholeCamera,
        config: &PyramidConfig,
    ) -> Result<Self, DirectError> {
        if camera.width != image.width || camera.height != image.height {
            return Err(DirectError::CameraMismatch {
                camera_width: camera.width,
                camera_height: camera.height,
                width: image.width,
                height: image.height,
            });
        }
        let (w, h) = config.base_size(image.width, image.height)?;
        let mut level_camera = resampled_camera(camera, w, h)?;
        let mut level_image = image.resample_area(w, h);
        let mut levels = Vec::with_capacity(config.levels);
        for l in 0..config.levels {
            if l > 0 {
                level_image = level_image.halve();
                level_camera = level_camera.scaled(0.5);
            }
            levels.push(PyramidLevel::new(
                LevelCamera::from_pinhole(&level_camera),
                level_image.clone(),
            ));
        }
        Ok(Self { levels })
    }

    pub fn base(&self) -> &PyramidLevel {
        &self.levels[0]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn area_resampling_keeps_the_mean_and_halving_matches_it() {
        let data: Vec<f32> = (0..64 * 48).map(|i| ((i * 37) % 251) as f32).collect();
        let image = GrayF32::new(64, 48, data).unwrap();
        let mean =
            |g: &GrayF32| g.data.iter().map(|&v| f64::from(v)).sum::<f64>() / g.data.len() as f64;
        let half = image.halve();
        let resampled = image.resample_area(32, 24);
        for (a, b) in half.data.iter().zip(&resampled.data) {
            assert!((a - b).abs() < 1e-3, "{a} vs {b}");
        }
        let odd = image.resample_area(40, 30);
        assert!((mean(&odd) - mean(&image)).abs() < 1e-2);
    }

    #[test]
    fn base_size_fits_and_divides() {
        let config = PyramidConfig::default();
        assert_eq!(config.base_size(640, 480).unwrap(), (320, 240));
        assert_eq!(config.base_size(320, 240).unwrap(), (320, 240));
        let (w, h) = config.base_size(1241, 376).unwrap();
        assert!(w <= 320 && h <= 240 && w % 8 == 0 && h % 8 == 0, "{w}x{h}");
        assert!(matches!(
            config.base_size(40, 30),
            Err(DirectError::ImageTooSmall { .. })
        ));
    }
}
