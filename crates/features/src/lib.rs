//! features: ORB extraction, Hamming matching and bag of words for edgeslam2's tracker.
//! (docs in progress)

// Lane loops over fixed-width arrays are written as index loops: that is the form LLVM
// vectorises reliably (checked with perf annotate on the FAST and descriptor kernels).
#![allow(clippy::needless_range_loop)]

pub mod blur;
pub mod bow;
pub mod describe;
pub mod fast;
pub mod grid;
pub mod image;
pub mod matching;
pub mod orb;
mod orb_pattern;
pub mod pyramid;
mod simd;

pub use describe::Descriptor;
pub use image::{GrayImage, GrayView};
pub use orb::{
    AdaptiveConfig, AdaptiveOutcome, DescribeOrder, Features, KeyPoint, OrbConfig, OrbExtractor,
};

/// Errors of the features crate.
#[derive(Debug, thiserror::Error)]
pub enum FeatureError {
    /// An image with no pixels.
    #[error("empty image ({width}x{height})")]
    EmptyImage { width: usize, height: usize },
    /// Row stride shorter than the row.
    #[error("row stride {stride} is shorter than the width {width}")]
    BadStride { width: usize, stride: usize },
    /// Pixel buffer shorter than width, height and stride require.
    #[error("{width}x{height} image with stride {stride} needs {needed} bytes, got {got}")]
    ImageTooShort {
        width: usize,
        height: usize,
        stride: usize,
        needed: usize,
        got: usize,
    },
    /// An extractor / matcher / vocabulary setting out of range.
    #[error("bad setting `{field}`: {reason}")]
    BadConfig { field: &'static str, reason: String },
}
