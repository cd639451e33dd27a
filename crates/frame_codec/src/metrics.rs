//! Image quality of a decoded frame against the original (8-bit grey).
//!
//! * PSNR: `10 log10(255² / MSE)`, infinite for identical images.
//! * SSIM: Wang, Bovik, Sheikh & Simoncelli (2004) with their published parameters: an 11 x 11
//!   Gaussian window of σ = 1.5 (normalised), K1 = 0.01, K2 = 0.03, L = 255, averaged over the
//!   window positions that lie wholly inside the image ("valid", as their `ssim_index.m`). Their
//!   script also first downsamples large images by `round(min(w, h) / 256)`; we do not, so the
//!   figures are SSIM at the frame's own resolution, which is what tracking sees.

use image::GrayImage;

#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum MetricError {
    #[error("images differ in size: {0}x{1} against {2}x{3}")]
    SizeMismatch(u32, u32, u32, u32),
    #[error("image {0}x{1} is smaller than the 11 x 11 SSIM window")]
    TooSmall(u32, u32),
}

fn same_size(a: &GrayImage, b: &GrayImage) -> Result<(), MetricError> {
    if a.dimensions() != b.dimensions() {
        return Err(MetricError::SizeMismatch(
            a.width(),
            a.height(),
            b.width(),
            b.height(),
        ));
    }
    Ok(())
}

/// Mean squared error per pixel.
pub fn mse(a: &GrayImage, b: &GrayImage) -> Result<f64, MetricError> {
    same_size(a, b)?;
    let sum: u64 = a
        .as_raw()
        .iter()
        .zip(b.as_raw())
        .map(|(&x, &y)| {
            let d = i64::from(x) - i64::from(y);
            (d * d) as u64
        })
        .sum();
    Ok(sum as f64 / a.as_raw().len().max(1) as f64)
}

/// Peak signal-to-noise ratio in dB (8-bit peak 255).
pub fn psnr(a: &GrayImage, b: &GrayImage) -> Result<f64, MetricError> {
    let mse = mse(a, b)?;
    Ok(if mse == 0.0 {
        f64::INFINITY
    } else {
        10.0 * (255.0f64 * 255.0 / mse).log10()
    })
}

const WINDOW: usize = 11;
const SIGMA: f64 = 1.5;

fn gaussian() -> [f64; WINDOW] {
    let mut w = [0.0; WINDOW];
    let centre = (WINDOW / 2) as f64;
    for (i, value) in w.iter_mut().enumerate() {
        let d = i as f64 - centre;
        *value = (-d * d / (2.0 * SIGMA * SIGMA)).exp();
    }
    let sum: f64 = w.iter().sum();
    w.map(|v| v / sum)
}

/// The separable Gaussian filter of `image` (w x h, row-major), valid part only:
/// (w − 10) x (h − 10).
fn filter_valid(image: &[f64], w: usize, h: usize, kernel: &[f64; WINDOW]) -> Vec<f64> {
    let (vw, vh) = (w - WINDOW + 1, h - WINDOW + 1);
    let mut rows = vec![0.0; vw * h];
    for y in 0..h {
        let line = &image[y * w..(y + 1) * w];
        for x in 0..vw {
            rows[y * vw + x] = kernel
                .iter()
                .zip(&line[x..x + WINDOW])
                .map(|(k, v)| k * v)
                .sum();
        }
    }
    let mut out = vec![0.0; vw * vh];
    for y in 0..vh {
        for x in 0..vw {
            let mut sum = 0.0;
            for (i, k) in kernel.iter().enumerate() {
                sum += k * rows[(y + i) * vw + x];
            }
            out[y * vw + x] = sum;
        }
    }
    out
}

/// Mean SSIM (see the module docs for the definition).
pub fn ssim(a: &GrayImage, b: &GrayImage) -> Result<f64, MetricError> {
    same_size(a, b)?;
    let (w, h) = (a.width() as usize, a.height() as usize);
    if w < WINDOW || h < WINDOW {
        return Err(MetricError::TooSmall(a.width(), a.height()));
    }
    let kernel = gaussian();
    let x: Vec<f64> = a.as_raw().iter().map(|&v| f64::from(v)).collect();
    let y: Vec<f64> = b.as_raw().iter().map(|&v| f64::from(v)).collect();
    let product =
        |p: &[f64], q: &[f64]| -> Vec<f64> { p.iter().zip(q).map(|(u, v)| u * v).collect() };
    let mu_x = filter_valid(&x, w, h, &kernel);
    let mu_y = filter_valid(&y, w, h, &kernel);
    let xx = filter_valid(&product(&x, &x), w, h, &kernel);
    let yy = filter_valid(&product(&y, &y), w, h, &kernel);
    let xy = filter_valid(&product(&x, &y), w, h, &kernel);
    let c1 = (0.01 * 255.0f64).powi(2);
    let c2 = (0.03 * 255.0f64).powi(2);
    let mut sum = 0.0;
    for i in 0..mu_x.len() {
        let (mx, my) = (mu_x[i], mu_y[i]);
        let var_x = xx[i] - mx * mx;
        let var_y = yy[i] - my * my;
        let cov = xy[i] - mx * my;
        sum += ((2.0 * mx * my + c1) * (2.0 * cov + c2))
            / ((mx * mx + my * my + c1) * (var_x + var_y + c2));
    }
    Ok(sum / mu_x.len() as f64)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pattern(w: u32, h: u32) -> GrayImage {
        GrayImage::from_fn(w, h, |x, y| {
            image::Luma([((x * 7 + y * 13 + x * y) % 256) as u8])
        })
    }

    #[test]
    fn identical_images_have_infinite_psnr_and_unit_ssim() {
        let a = pattern(40, 30);
        assert_eq!(psnr(&a, &a), Ok(f64::INFINITY));
        let s = ssim(&a, &a).expect("ssim");
        assert!((s - 1.0).abs() < 1e-12, "{s}");
    }

    #[test]
    fn psnr_of_a_uniform_offset_is_exact() {
        let a = GrayImage::from_pixel(20, 20, image::Luma([100]));
        let b = GrayImage::from_pixel(20, 20, image::Luma([110]));
        // MSE 100: 10 log10(65025 / 100) = 28.1308 dB.
        let p = psnr(&a, &b).expect("psnr");
        assert!((p - 10.0 * (650.25f64).log10()).abs() < 1e-12);
    }

    #[test]
    fn ssim_of_flat_images_follows_the_luminance_term() {
        // No variance: SSIM is (2 μx μy + C1) / (μx² + μy² + C1) exactly.
        let a = GrayImage::from_pixel(16, 16, image::Luma([100]));
        let b = GrayImage::from_pixel(16, 16, image::Luma([120]));
        let c1 = (0.01f64 * 255.0).powi(2);
        let expected = (2.0 * 100.0 * 120.0 + c1) / (100.0f64 * 100.0 + 120.0 * 120.0 + c1);
        let s = ssim(&a, &b).expect("ssim");
        assert!((s - expected).abs() < 1e-9, "{s} vs {expected}");
    }

    #[test]
    fn more_noise_gives_lower_scores() {
        let a = pattern(64, 48);
        let noisy = |amplitude: i32| {
            GrayImage::from_fn(64, 48, |x, y| {
                let n = ((x * 31 + y * 17) % 7) as i32 - 3;
                let v = i32::from(a.get_pixel(x, y)[0]) + n * amplitude;
                image::Luma([v.clamp(0, 255) as u8])
            })
        };
        let (b1, b2) = (noisy(1), noisy(4));
        assert!(psnr(&a, &b1).unwrap() > psnr(&a, &b2).unwrap());
        assert!(ssim(&a, &b1).unwrap() > ssim(&a, &b2).unwrap());
    }

    #[test]
    fn size_errors_are_typed() {
        assert_eq!(
            psnr(&pattern(10, 10), &pattern(10, 11)),
            Err(MetricError::SizeMismatch(10, 10, 10, 11))
        );
        assert_eq!(
            ssim(&pattern(10, 10), &pattern(10, 10)),
            Err(MetricError::TooSmall(10, 10))
        );
    }
}
