//! Frame-to-keyframe visual odometry with the direct tracker: each frame is tracked against
//! the current keyframe from a constant-velocity prediction; a tracked frame becomes the next
//! keyframe when the keyframe is `max_keyframe_age` frames old or too few of its points are
//! still in view. The caller supplies the keyframe depth (renderer or map), so this module
//! knows nothing about where depth comes from.

use std::time::Instant;

use geometry::PinholeCamera;
use nalgebra::Isometry3;

use crate::error::DirectError;
use crate::keyframe::{Keyframe, KeyframeConfig};
use crate::pyramid::{GrayF32, Pyramid};
use crate::tracker::{TrackResult, TrackerConfig, track};

/// When to take a new keyframe.
#[derive(Debug, Clone, PartialEq)]
pub struct OdometryConfig {
    pub keyframe: KeyframeConfig,
    pub tracker: TrackerConfig,
    /// A new keyframe after this many tracked frames.
    pub max_keyframe_age: usize,
    /// …or as soon as fewer of the keyframe's finest points than this project into the frame.
    pub min_overlap: f64,
}

impl Default for OdometryConfig {
    fn default() -> Self {
        Self {
            keyframe: KeyframeConfig::default(),
            tracker: TrackerConfig::default(),
            max_keyframe_age: 10,
            min_overlap: 0.7,
        }
    }
}

/// What happened to one frame.
#[derive(Debug, Clone, PartialEq)]
pub enum FrameOutcome {
    /// Tracked against the keyframe; `wants_keyframe`: the caller should make this frame the
    /// next keyframe ([`Odometry::promote`]) with its depth.
    Tracked {
        world_from_camera: Isometry3<f64>,
        result: TrackResult,
        wants_keyframe: bool,
    },
    /// No keyframe yet, or tracking failed: the caller should make this frame a keyframe
    /// (the pose then continues from the last tracked one).
    NeedsKeyframe { error: Option<DirectError> },
}

/// Wall-clock milliseconds of the last [`Odometry::track`] call, by part (a run's per-stage
/// latency; the keyframe's creation is the caller's [`Odometry::promote`] and timed there).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct TrackTimings {
    /// Resampling to the base size and building the pyramid with its gradients.
    pub pyramid_ms: f64,
    /// Coarse-to-fine Gauss–Newton against the keyframe (0 without a keyframe).
    pub alignment_ms: f64,
}

/// The odometry state.
#[derive(Debug)]
pub struct Odometry {
    camera: PinholeCamera,
    config: OdometryConfig,
    keyframe: Option<Keyframe>,
    world_from_keyframe: Isometry3<f64>,
    camera_from_keyframe: Isometry3<f64>,
    /// `camera(k) from camera(k−1)` of the last tracked pair, for the prediction.
    velocity: Isometry3<f64>,
    keyframe_age: usize,
    /// The last frame's pyramid, kept so that [`Odometry::promote`] need not rebuild it.
    last_pyramid: Option<Pyramid>,
    last_timings: TrackTimings,
}

impl Odometry {
    pub fn new(camera: PinholeCamera, config: OdometryConfig) -> Self {
        Self {
            camera,
            config,
            keyframe: None,
            world_from_keyframe: Isometry3::identity(),
            camera_from_keyframe: Isometry3::identity(),
            velocity: Isometry3::identity(),
            keyframe_age: 0,
            last_pyramid: None,
            last_timings: TrackTimings::default(),
        }
    }

    /// The last estimated pose (the keyframe's when nothing was tracked since).
    pub fn world_from_camera(&self) -> Isometry3<f64> {
        self.world_from_keyframe * self.camera_from_keyframe.inverse()
    }

    /// How long the parts of the last [`Odometry::track`] took.
    pub fn last_timings(&self) -> TrackTimings {
        self.last_timings
    }

    /// Tracks `image` against the keyframe.
    pub fn track(&mut self, image: &GrayF32) -> Result<FrameOutcome, DirectError> {
        let start = Instant::now();
        let pyramid = Pyramid::new(image, &self.camera, &self.config.keyframe.pyramid)?;
        let built = Instant::now();
        self.last_timings = TrackTimings {
            pyramid_ms: (built - start).as_secs_f64() * 1e3,
            alignment_ms: 0.0,
        };
        let Some(keyframe) = &self.keyframe else {
            self.last_pyramid = Some(pyramid);
            return Ok(FrameOutcome::NeedsKeyframe { error: None });
        };
        let prediction = self.velocity * self.camera_from_keyframe;
        let tracked = track(keyframe, &pyramid, &prediction, &self.config.tracker);
        self.last_timings.alignment_ms = built.elapsed().as_secs_f64() * 1e3;
        let outcome = match tracked {
            Ok(result) => {
                self.velocity = result.camera_from_keyframe * self.camera_from_keyframe.inverse();
                self.camera_from_keyframe = result.camera_from_keyframe;
                self.keyframe_age += 1;
                let wants_keyframe = self.keyframe_age >= self.config.max_keyframe_age
                    || result.valid_fraction() < self.config.min_overlap;
                FrameOutcome::Tracked {
                    world_from_camera: self.world_from_camera(),
                    result,
                    wants_keyframe,
                }
            }
            // Bad input is the caller's to see; a failed alignment asks for a keyframe.
            Err(e @ (DirectError::TooFewResiduals { .. } | DirectError::Singular)) => {
                self.velocity = Isometry3::identity();
                FrameOutcome::NeedsKeyframe { error: Some(e) }
            }
            Err(e) => return Err(e),
        };
        self.last_pyramid = Some(pyramid);
        Ok(outcome)
    }

    /// Makes the last tracked frame the keyframe, with its inverse depth (the input image's
    /// size, 0 where unknown). Its pose is the last estimate, or `world_from_camera` when
    /// given (the first keyframe, or a re-anchoring).
    pub fn promote(
        &mut self,
        inverse_depth: &[f32],
        world_from_camera: Option<Isometry3<f64>>,
    ) -> Result<(), DirectError> {
        let Some(pyramid) = self.last_pyramid.take() else {
            return Err(DirectError::InvalidParameter(
                "promote before any frame was given to track".into(),
            ));
        };
        let keyframe = Keyframe::from_pyramid(
            pyramid,
            self.camera.width,
            self.camera.height,
            inverse_depth,
            &self.config.keyframe,
        )?;
        self.world_from_keyframe = world_from_camera.unwrap_or_else(|| self.world_from_camera());
        self.camera_from_keyframe = Isometry3::identity();
        self.keyframe = Some(keyframe);
        self.keyframe_age = 0;
        Ok(())
    }
}
