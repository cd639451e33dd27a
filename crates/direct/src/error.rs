use thiserror::Error;

/// What can go wrong building a keyframe or tracking a frame.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum DirectError {
    #[error(
        "image of {width}x{height} is too small: the pyramid needs at least {min_width}x{min_height}"
    )]
    ImageTooSmall {
        width: u32,
        height: u32,
        min_width: u32,
        min_height: u32,
    },
    #[error("buffer of {got} values for a {width}x{height} image")]
    BufferSize { got: usize, width: u32, height: u32 },
    #[error("{what} is {got_width}x{got_height}, expected {width}x{height}")]
    SizeMismatch {
        what: &'static str,
        got_width: u32,
        got_height: u32,
        width: u32,
        height: u32,
    },
    #[error("camera is {camera_width}x{camera_height} but the image is {width}x{height}")]
    CameraMismatch {
        camera_width: u32,
        camera_height: u32,
        width: u32,
        height: u32,
    },
    #[error(
        "the camera has lens distortion: undistort the images first (the tracker is pinhole only)"
    )]
    DistortedCamera,
    #[error("non-finite or negative depth {value} at pixel ({x}, {y})")]
    NonFiniteDepth { x: u32, y: u32, value: f32 },
    #[error("no keyframe pixel has both a gradient above {threshold} and a depth")]
    NoSelectedPixels { threshold: f32 },
    #[error(
        "only {valid} of {selected} keyframe points project into the frame at pyramid level {level}"
    )]
    TooFewResiduals {
        level: usize,
        valid: usize,
        selected: usize,
    },
    #[error("invalid parameter: {0}")]
    InvalidParameter(String),
    #[error("the normal equations are singular (degenerate point set)")]
    Singular,
}
