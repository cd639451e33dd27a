//! Direct (photometric) semi-dense tracking, after the LSD-SLAM tracker the FPGA paper
//! (`direct-tracking-core-fpga.txt`) accelerates: pixels of the keyframe with a gradient
//! above a threshold and a known inverse depth are aligned to the current frame by
//! Huber-weighted Gauss–Newton on SE(3), coarse to fine over a 320×240 … 40×30 pyramid, the
//! normal equations streamed into 21 + 6 accumulators.
//!
//! ```text
//! Keyframe::new(image, camera, inverse_depth)   // depth: renderer (inverse_depth_from_depth)
//!                                              //     or map points (inverse_depth_from_points)
//! Pyramid::new(frame, camera) → track(keyframe, pyramid, initial camera_from_keyframe)
//! ```

pub mod error;
pub mod keyframe;
pub mod normal;
pub mod odometry;
pub mod pyramid;
pub mod tracker;

pub use error::DirectError;
pub use keyframe::{
    KeyPoint, Keyframe, KeyframeConfig, PropagationConfig, inverse_depth_from_depth,
    inverse_depth_from_points,
};
pub use normal::{NormalEquations, ResidualRow};
pub use odometry::{FrameOutcome, Odometry, OdometryConfig, TrackTimings};
pub use pyramid::{GrayF32, LevelCamera, Pyramid, PyramidConfig, PyramidLevel};
pub use tracker::{
    LevelStats, Linearisation, TrackResult, TrackerConfig, linearise, residual_row, track,
};
