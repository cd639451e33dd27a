//! Image files: decoding to grey, listing a folder in natural order, and the image-folder loader.

use std::cmp::Ordering;
use std::path::{Path, PathBuf};

use geometry::CalibrationError;
use image::{DynamicImage, GrayImage, ImageReader};

use crate::text::seconds_of_nanoseconds;
use crate::{DatasetError, FrameSource, Sequence};

/// Extensions (case-insensitive) treated as images when listing a folder.
pub const IMAGE_EXTENSIONS: &[&str] = &[
    "png", "jpg", "jpeg", "pgm", "ppm", "pnm", "tif", "tiff", "bmp",
];

/// A numeric file stem above this is nanoseconds, below it seconds: 10¹² s is 31 700 years, while
/// nanosecond Unix stamps (EuRoC-style names) are ~1.4·10¹⁸.
pub const NANOSECOND_STEM_THRESHOLD: f64 = 1e12;

/// ITU-R BT.601 luma weights in 14-bit fixed point, as OpenCV's `cvtColor(RGB2GRAY)` uses them
/// (R 0.299, G 0.587, B 0.114). ORB-SLAM-family systems see the grey that OpenCV produces; the
/// `image` crate's `to_luma8` uses the BT.709 weights (0.2126, 0.7152, 0.0722) instead, which
/// gives visibly different grey levels on saturated colours.
const BT601_FIXED: [u32; 3] = [4899, 9617, 1868];
const BT601_SHIFT: u32 = 14;

/// Frames stored as one image file each, decoded on demand.
#[derive(Debug, Clone)]
pub struct ImageFiles {
    paths: Vec<PathBuf>,
}

impl ImageFiles {
    pub fn new(paths: Vec<PathBuf>) -> Self {
        Self { paths }
    }

    pub fn paths(&self) -> &[PathBuf] {
        &self.paths
    }
}

impl FrameSource for ImageFiles {
    fn load(&self, index: usize) -> Result<GrayImage, DatasetError> {
        let path = self
            .paths
            .get(index)
            .ok_or_else(|| DatasetError::FrameOutOfRange {
                name: "image list".to_string(),
                index,
                len: self.paths.len(),
            })?;
        decode_grey(path)
    }

    fn describe(&self, index: usize) -> String {
        match self.paths.get(index) {
            Some(path) => format!("image {}", path.display()),
            None => format!("frame {index}"),
        }
    }
}

/// Decodes an image file to 8-bit grey (colour via BT.601 weights, 16-bit scaled to 8).
pub fn decode_grey(path: &Path) -> Result<GrayImage, DatasetError> {
    let reader = ImageReader::open(path)
        .map_err(|source| DatasetError::from_io(path, "image", source))?
        .with_guessed_format()
        .map_err(|source| DatasetError::Io {
            path: path.to_path_buf(),
            source,
        })?;
    let image = reader
        .decode()
        .map_err(|source| DatasetError::ImageDecode {
            path: path.to_path_buf(),
            source,
        })?;
    Ok(to_grey(image))
}

/// Reads only an image's header for its size.
pub fn image_size(path: &Path) -> Result<(u32, u32), DatasetError> {
    ImageReader::open(path)
        .map_err(|source| DatasetError::from_io(path, "image", source))?
        .with_guessed_format()
        .map_err(|source| DatasetError::Io {
            path: path.to_path_buf(),
            source,
        })?
        .into_dimensions()
        .map_err(|source| DatasetError::ImageDecode {
            path: path.to_path_buf(),
            source,
        })
}

/// Converts any decoded image to 8-bit grey.
pub fn to_grey(image: DynamicImage) -> GrayImage {
    match image {
        DynamicImage::ImageLuma8(grey) => grey,
        DynamicImage::ImageRgb8(rgb) => {
            let (w, h) = rgb.dimensions();
            grey_from_interleaved(rgb.as_raw(), 3, w, h)
        }
        DynamicImage::ImageRgba8(rgba) => {
            let (w, h) = rgba.dimensions();
            grey_from_interleaved(rgba.as_raw(), 4, w, h)
        }
        // Grey with alpha or 16 bits: already luma, the image crate only rescales it.
        grey @ (DynamicImage::ImageLumaA8(_)
        | DynamicImage::ImageLuma16(_)
        | DynamicImage::ImageLumaA16(_)) => grey.to_luma8(),
        other => {
            let rgb = other.to_rgb8();
            let (w, h) = rgb.dimensions();
            grey_from_interleaved(rgb.as_raw(), 3, w, h)
        }
    }
}

fn grey_from_interleaved(raw: &[u8], channels: usize, width: u32, height: u32) -> GrayImage {
    let [r, g, b] = BT601_FIXED;
    let half = 1u32 << (BT601_SHIFT - 1);
    let grey: Vec<u8> = raw
        .chunks_exact(channels)
        .map(|px| {
            let luma = u32::from(px[0]) * r + u32::from(px[1]) * g + u32::from(px[2]) * b + half;
            // The weights sum to 2^14, so the result is at most 255.
            (luma >> BT601_SHIFT) as u8
        })
        .collect();
    GrayImage::from_raw(width, height, grey)
        .unwrap_or_else(|| unreachable!("one grey byte per pixel of a {width}x{height} image"))
}

/// Compares names so that digit runs order by their value: `img9 < img10`, `9.png < 010.png`.
/// Names equal in that order (`1.png`, `01.png`) fall back to plain string order.
///
/// Hand-written because the strnatcmp-style crate (natord 1.0.9) reads a digit run with a leading
/// zero as a fraction: we checked that it puts `010.png` before `9.png`.
pub fn natural_cmp(a: &str, b: &str) -> Ordering {
    let (a_bytes, b_bytes) = (a.as_bytes(), b.as_bytes());
    let (mut i, mut j) = (0, 0);
    while i < a_bytes.len() && j < b_bytes.len() {
        if a_bytes[i].is_ascii_digit() && b_bytes[j].is_ascii_digit() {
            let run_end = |bytes: &[u8], start: usize| {
                start
                    + bytes[start..]
                        .iter()
                        .take_while(|c| c.is_ascii_digit())
                        .count()
            };
            let (a_end, b_end) = (run_end(a_bytes, i), run_end(b_bytes, j));
            let strip = |run: &[u8]| {
                let zeros = run.iter().take_while(|&&c| c == b'0').count();
                run[zeros..].to_vec()
            };
            let (a_value, b_value) = (strip(&a_bytes[i..a_end]), strip(&b_bytes[j..b_end]));
            let order = a_value
                .len()
                .cmp(&b_value.len())
                .then_with(|| a_value.cmp(&b_value));
            if order != Ordering::Equal {
                return order;
            }
            (i, j) = (a_end, b_end);
        } else {
            if a_bytes[i] != b_bytes[j] {
                return a_bytes[i].cmp(&b_bytes[j]);
            }
            i += 1;
            j += 1;
        }
    }
    (a_bytes.len() - i)
        .cmp(&(b_bytes.len() - j))
        .then_with(|| a.cmp(b))
}

/// The image files of a folder (by [`IMAGE_EXTENSIONS`]), in [`natural_cmp`] order of file name.
pub fn list_images(dir: &Path) -> Result<Vec<PathBuf>, DatasetError> {
    let entries = std::fs::read_dir(dir)
        .map_err(|source| DatasetError::from_io(dir, "image folder", source))?;
    let mut named = Vec::new();
    for entry in entries {
        let entry = entry.map_err(|source| DatasetError::Io {
            path: dir.to_path_buf(),
            source,
        })?;
        let path = entry.path();
        let is_image = path.extension().is_some_and(|ext| {
            IMAGE_EXTENSIONS
                .iter()
                .any(|known| ext.eq_ignore_ascii_case(known))
        });
        if is_image && path.is_file() {
            named.push((entry.file_name().to_string_lossy().into_owned(), path));
        }
    }
    named.sort_by(|(a, _), (b, _)| natural_cmp(a, b));
    Ok(named.into_iter().map(|(_, path)| path).collect())
}

/// The stem as a timestamp in seconds, when it is a plain decimal number (`123`, `0.25`).
fn numeric_stem_seconds(path: &Path) -> Option<f64> {
    let stem = path.file_stem()?.to_str()?;
    let (whole, fraction) = stem.split_once('.').unwrap_or((stem, ""));
    let digits = |s: &str| s.bytes().all(|b| b.is_ascii_digit());
    if whole.is_empty()
        || !digits(whole)
        || !digits(fraction)
        || (stem.contains('.') && fraction.is_empty())
    {
        return None;
    }
    let value: f64 = stem.parse().ok()?;
    if value <= NANOSECOND_STEM_THRESHOLD {
        return Some(value);
    }
    match (fraction.is_empty(), whole.parse::<i64>()) {
        (true, Ok(ns)) => Some(seconds_of_nanoseconds(ns)),
        _ => Some(value * 1e-9),
    }
}

/// Opens a folder of images as a sequence; see [`crate::open_images`].
pub(crate) fn open(
    dir: &Path,
    calibration_path: &Path,
    frame_rate_hz: Option<f64>,
) -> Result<Sequence, DatasetError> {
    let calibration = geometry::load_calibration(calibration_path)?;
    if let Some(rate) = frame_rate_hz
        && !(rate.is_finite() && rate > 0.0)
    {
        return Err(CalibrationError::Absurd {
            field: "frame rate".to_string(),
            value: rate,
            why: "frame rate must be finite and > 0",
        }
        .into());
    }
    let frame_rate_hz = frame_rate_hz.or(calibration.frame_rate_hz);
    let mut paths = list_images(dir)?;
    if paths.is_empty() {
        return Err(DatasetError::NoImages {
            dir: dir.to_path_buf(),
        });
    }

    let stems: Option<Vec<f64>> = paths.iter().map(|p| numeric_stem_seconds(p)).collect();
    let timestamps = match stems {
        Some(stems) => {
            // Sort by value: natural order is wrong for decimals (`1.5` vs `1.10`).
            let mut stamped: Vec<(f64, PathBuf)> = stems.into_iter().zip(paths).collect();
            stamped.sort_by(|a, b| a.0.total_cmp(&b.0));
            for pair in stamped.windows(2) {
                if pair[0].0 == pair[1].0 {
                    return Err(DatasetError::SameTimestamp {
                        first: pair[0].1.clone(),
                        second: pair[1].1.clone(),
                        stamp: pair[0].0,
                    });
                }
            }
            let timestamps = stamped.iter().map(|(t, _)| *t).collect();
            paths = stamped.into_iter().map(|(_, p)| p).collect();
            timestamps
        }
        None => {
            let rate = frame_rate_hz.ok_or_else(|| DatasetError::NoFrameRate {
                dir: dir.to_path_buf(),
            })?;
            (0..paths.len()).map(|i| i as f64 / rate).collect()
        }
    };
    Sequence::new(
        format!("images:{}", crate::text::folder_name(dir)),
        calibration.camera,
        frame_rate_hz,
        timestamps,
        Vec::new(),
        Box::new(ImageFiles::new(paths)),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn natural_order_by_value() {
        let mut names = vec![
            "img10.png",
            "img9.png",
            "img1.png",
            "010.png",
            "9.png",
            "b.png",
            "a2.png",
            "a10.png",
        ];
        names.sort_by(|a, b| natural_cmp(a, b));
        assert_eq!(
            names,
            vec![
                "9.png",
                "010.png",
                "a2.png",
                "a10.png",
                "b.png",
                "img1.png",
                "img9.png",
                "img10.png"
            ]
        );
        assert_eq!(natural_cmp("000010.png", "000009.png"), Ordering::Greater);
        assert_ne!(natural_cmp("01.png", "1.png"), Ordering::Equal);
    }

    #[test]
    fn numeric_stems() {
        let s = |name: &str| numeric_stem_seconds(Path::new(name));
        assert_eq!(s("000012.png"), Some(12.0));
        assert_eq!(s("1.25.png"), Some(1.25));
        assert_eq!(
            s("1403715273262142976.png"),
            Some(1_403_715_273.0 + 0.262_142_976)
        );
        assert_eq!(s("frame1.png"), None);
        assert_eq!(s("1e5.png"), None);
        assert_eq!(s("1..png"), None);
        assert_eq!(s(".5.png"), None);
    }

    #[test]
    fn rgb_to_grey_uses_bt601() {
        let rgb = image::RgbImage::from_raw(3, 1, vec![255, 0, 0, 0, 255, 0, 10, 20, 30]).unwrap();
        let grey = to_grey(DynamicImage::ImageRgb8(rgb));
        // 0.299 * 255 = 76.2, 0.587 * 255 = 149.7, 0.299*10 + 0.587*20 + 0.114*30 = 18.1
        assert_eq!(grey.as_raw(), &vec![76, 150, 18]);
    }
}
