//! Helpers shared by the integration tests: tiny image files and text files in temp folders.
#![allow(dead_code)]

use std::path::Path;

use image::{GrayImage, Luma, Rgb, RgbImage};

/// Writes a `width`×`height` grey PNG whose every pixel is `value`.
pub fn write_grey_png(path: &Path, width: u32, height: u32, value: u8) {
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent).unwrap();
    }
    GrayImage::from_pixel(width, height, Luma([value]))
        .save(path)
        .unwrap();
}

/// Writes a `width`×`height` RGB PNG whose every pixel is `rgb`.
pub fn write_rgb_png(path: &Path, width: u32, height: u32, rgb: [u8; 3]) {
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent).unwrap();
    }
    RgbImage::from_pixel(width, height, Rgb(rgb))
        .save(path)
        .unwrap();
}

pub fn write(path: &Path, text: &str) {
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent).unwrap();
    }
    std::fs::write(path, text).unwrap();
}

/// A flat calibration for an 8×6 camera.
pub const FLAT_CALIBRATION: &str =
    "width: 8\nheight: 6\nfx: 10.0\nfy: 11.0\ncx: 3.5\ncy: 2.5\nk1: 0.0\nfps: 30\n";

/// Like `assert!(message.contains(part))` for each part, printing the message on failure.
pub fn assert_mentions(message: &str, parts: &[&str]) {
    for part in parts {
        assert!(
            message.contains(part),
            "`{message}` does not mention `{part}`"
        );
    }
}
