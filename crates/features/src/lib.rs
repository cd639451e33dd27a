//! features: the tracker's hot path — ORB extraction, Hamming matching and bag of words.
//!
//! * **Extraction** ([`OrbExtractor`]): an image pyramid (scale factor and level count
//!   configurable, defaults 1.2 and 8), FAST-9 with an initial and a fallback threshold per
//!   30 px cell (as ORB-SLAM), Harris ranking through a max-heap, intensity-centroid
//!   orientation and rotated BRIEF with ORB's 256-pair pattern (bit-compatible with OpenCV and
//!   ORB-SLAM: the pattern was measured from OpenCV by `tools/derive_orb_pattern.py`). Per level
//!   it follows edgeSLAM2's reordered pipeline (§III-D: detect and describe, then filter);
//!   levels run in parallel on request. Frames short of features are re-extracted with relaxed
//!   thresholds / more levels ([`AdaptiveConfig`], after the adaptive-ORB paper).
//!   Per sequence, [`adaptive::choose_parameters`] picks scale factor, levels, feature count
//!   and matching thresholds on the first frames from a bounded list of candidates (the
//!   paper's "repeat until the most features", off the per-frame path).
//!   Output: [`Features`] with level-0 keypoints in OpenCV's conventions, undistorted positions
//!   (through `geometry::PinholeCamera::undistort_pixel`) and contiguous 32-byte descriptors.
//! * **Matching** ([`matching`]): brute-force k=2 over four 64-bit popcount lanes with a 4-way
//!   unroll (edgeSLAM2's Algorithm 1), ratio test, cross-check, ORB-SLAM's 30-bin rotation
//!   consistency, projection-guided search through a [`grid::FeatureGrid`]
//!   (`features_in_area`), and BoW-guided matching ([`bow::match_by_bow`]).
//! * **Bag of words** ([`bow`]): hierarchical k-medians vocabulary, TF-IDF, L1 score, inverse
//!   index database and direct index; a compact checksummed binary format and DBoW2's text
//!   format (`ORBvoc.txt`).
//!
//! Input images are borrowed ([`GrayView`], zero-copy over `&[u8]` + width, height, stride).
//! Kernels are written once as fixed-width lane loops and compiled twice (AVX2, chosen at run
//! time with `is_x86_feature_detected!`, and portable for ARM/NEON and older x86); the pyramid
//! shuffle and the blur's vertical pass use explicit SSSE3/AVX2 intrinsics with scalar twins.
//!
//! The comparison with OpenCV (timings, descriptor agreement, match quality) is
//! `scripts/features_vs_opencv.py`; per-kernel criterion benches are in `benches/`.

// Lane loops over fixed-width arrays are written as index loops: that is the form LLVM
// vectorises reliably (checked with perf annotate on the FAST and descriptor kernels).
#![allow(clippy::needless_range_loop)]

pub mod adaptive;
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

pub use adaptive::{AdaptiveChoice, AdaptiveOrbSettings, FeatureMode, MatchDistances};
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
