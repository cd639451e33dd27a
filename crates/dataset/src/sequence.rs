//! A sequence: camera, per-frame timestamps and ground truth, and frames decoded on demand.

use std::fmt;
use std::ops::Range;

use geometry::PinholeCamera;
use image::GrayImage;
use nalgebra::Isometry3;

use crate::DatasetError;

/// One frame of a sequence.
#[derive(Debug, Clone)]
pub struct Frame {
    /// Position in the [`Sequence`] it came from (0-based, after any truncation).
    pub index: usize,
    /// Seconds, as the dataset writes them (see the crate docs for ICL-NUIM's frame-index stamps).
    pub timestamp: f64,
    pub image: GrayImage,
}

/// Where a sequence's images come from. `load` is called on demand, from any thread.
pub trait FrameSource: Send + Sync {
    /// Decodes frame `index` (0-based in the source) to 8-bit grey.
    fn load(&self, index: usize) -> Result<GrayImage, DatasetError>;

    /// Names frame `index` for error messages (a file path where there is one).
    fn describe(&self, index: usize) -> String {
        format!("frame {index}")
    }
}

/// A sequence of frames with its camera and, where the dataset has it, ground truth.
pub struct Sequence {
    /// `kind:folder`, e.g. `kitti:07`, `tum:rgbd_dataset_freiburg1_xyz`.
    pub name: String,
    pub camera: PinholeCamera,
    /// Nominal rate from the dataset's metadata, when it states one.
    pub frame_rate_hz: Option<f64>,
    /// One per frame, seconds, strictly increasing.
    pub timestamps: Vec<f64>,
    /// `world_from_camera` per frame (`None` where no ground-truth sample was associated); an
    /// empty vector when the dataset has no ground truth.
    pub ground_truth: Vec<Option<Isometry3<f64>>>,
    source: Box<dyn FrameSource>,
    /// Index in `source` of this sequence's frame 0 (non-zero after [`Sequence::truncated`]).
    first_in_source: usize,
}

impl fmt::Debug for Sequence {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Sequence")
            .field("name", &self.name)
            .field("camera", &self.camera)
            .field("frame_rate_hz", &self.frame_rate_hz)
            .field("frames", &self.timestamps.len())
            .field(
                "ground_truth",
                &self.ground_truth.iter().filter(|g| g.is_some()).count(),
            )
            .field("first_in_source", &self.first_in_source)
            .finish_non_exhaustive()
    }
}

impl Sequence {
    /// Checks that `ground_truth` is empty or has one entry per timestamp, and that the
    /// timestamps are finite and strictly increasing.
    pub fn new(
        name: impl Into<String>,
        camera: PinholeCamera,
        frame_rate_hz: Option<f64>,
        timestamps: Vec<f64>,
        ground_truth: Vec<Option<Isometry3<f64>>>,
        source: Box<dyn FrameSource>,
    ) -> Result<Self, DatasetError> {
        let name = name.into();
        if !ground_truth.is_empty() && ground_truth.len() != timestamps.len() {
            return Err(DatasetError::LengthMismatch {
                name,
                what: "ground-truth entries",
                expected: timestamps.len(),
                found: ground_truth.len(),
            });
        }
        for (index, &current) in timestamps.iter().enumerate() {
            let previous = if index == 0 {
                f64::NEG_INFINITY
            } else {
                timestamps[index - 1]
            };
            if !(current.is_finite() && current > previous) {
                return Err(DatasetError::TimestampsNotIncreasing {
                    name,
                    index,
                    previous,
                    current,
                });
            }
        }
        Ok(Self {
            name,
            camera,
            frame_rate_hz,
            timestamps,
            ground_truth,
            source,
            first_in_source: 0,
        })
    }

    pub fn len(&self) -> usize {
        self.timestamps.len()
    }

    pub fn is_empty(&self) -> bool {
        self.timestamps.is_empty()
    }

    /// Decodes frame `index`; errors if it is out of range, cannot be decoded, or its size is
    /// not the camera's.
    pub fn frame(&self, index: usize) -> Result<Frame, DatasetError> {
        let timestamp =
            *self
                .timestamps
                .get(index)
                .ok_or_else(|| DatasetError::FrameOutOfRange {
                    name: self.name.clone(),
                    index,
                    len: self.len(),
                })?;
        let in_source = self.first_in_source + index;
        let image = self.source.load(in_source)?;
        if image.dimensions() != (self.camera.width, self.camera.height) {
            return Err(DatasetError::ImageSize {
                frame: self.source.describe(in_source),
                found_width: image.width(),
                found_height: image.height(),
                width: self.camera.width,
                height: self.camera.height,
            });
        }
        Ok(Frame {
            index,
            timestamp,
            image,
        })
    }

    /// All frames in order, each decoded when the iterator reaches it.
    pub fn frames(&self) -> impl Iterator<Item = Result<Frame, DatasetError>> + '_ {
        (0..self.len()).map(|index| self.frame(index))
    }

    /// Frames `range` only (e.g. `0..160`), renumbered from 0; the name is kept.
    pub fn truncated(mut self, range: Range<usize>) -> Result<Self, DatasetError> {
        if range.start > range.end || range.end > self.len() {
            return Err(DatasetError::BadRange {
                name: self.name,
                start: range.start,
                end: range.end,
                len: self.timestamps.len(),
            });
        }
        self.timestamps = self.timestamps[range.clone()].to_vec();
        if !self.ground_truth.is_empty() {
            self.ground_truth = self.ground_truth[range.clone()].to_vec();
        }
        self.first_in_source += range.start;
        Ok(self)
    }

    /// True when at least one frame has a ground-truth pose.
    pub fn has_ground_truth(&self) -> bool {
        self.ground_truth.iter().any(Option::is_some)
    }

    /// The source's name for frame `index` (its file path for the file-based layouts).
    pub fn describe_frame(&self, index: usize) -> String {
        self.source.describe(self.first_in_source + index)
    }
}
