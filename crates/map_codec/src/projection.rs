//! Keypoints predicted by projecting their map point into the keyframe.
//!
//! A submap carries no camera model, so the encoder fits pinhole intrinsics (fx, fy, cx, cy)
//! to the submap itself — least squares of each keypoint coordinate against its point's
//! normalised camera coordinate — and stores them in the `meta` section. They only shape the
//! prediction, so whatever values a container declares decode exactly. Measured on the
//! benchmark's submaps: the median distance from a keypoint to its projection is 0.7–0.9 px on
//! KITTI 07, ICL-NUIM and the rendered sequences (1.6 px on the synthetic submaps), far closer
//! than the extrapolation along the track, and it predicts a point's first observation too.
//!
//! Both sides compute the projection with the same f64 operations (+, −, ×, ÷ only, never
//! fused), so the prediction is bit-identical on every IEEE-754 machine.

use nalgebra::{Isometry3, Point3};

use crate::model::{ObservationIndex, Submap};

#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Pinhole {
    pub(crate) fx: f64,
    pub(crate) fy: f64,
    pub(crate) cx: f64,
    pub(crate) cy: f64,
}

/// Fewest observations (in front of their camera) to fit intrinsics from.
const MIN_FIT_OBSERVATIONS: usize = 16;
/// Projections farther out than this (pixels) are not used as predictions (a point almost in
/// the camera plane; keeps the f32 conversion and the lattice rounding in range).
const MAX_PROJECTION_PX: f64 = 1e6;
/// Smallest camera-frame depth projected (relative to nothing: positions are metric, and no
/// map point lies within a micrometre of a camera centre).
const MIN_DEPTH: f64 = 1e-6;

impl Pinhole {
    /// Least-squares intrinsics of the submap's observations, if there are enough of them and
    /// they determine the fit.
    pub(crate) fn fit(s: &Submap, index: &ObservationIndex) -> Option<Pinhole> {
        // Sums for u = fx·a + cx and v = fy·b + cy, with (a, b) = (x/z, y/z) in the camera.
        let mut n = 0usize;
        let (mut sa, mut saa, mut su, mut sau) = (0.0, 0.0, 0.0, 0.0);
        let (mut sb, mut sbb, mut sv, mut sbv) = (0.0, 0.0, 0.0, 0.0);
        for (p, point) in s.points.iter().enumerate() {
            for r in index.of_point(p) {
                let kf = &s.keyframes[r.keyframe as usize];
                let kp = kf.features[r.feature as usize].keypoint;
                let c = camera_point(&kf.camera_from_world, point.position);
                if c.z.is_nan() || c.z <= MIN_DEPTH || !kp.iter().all(|x| x.is_finite()) {
                    continue;
                }
                let (a, b) = (c.x / c.z, c.y / c.z);
                let (u, v) = (kp[0] as f64, kp[1] as f64);
                if !(a.is_finite() && b.is_finite()) {
                    continue;
                }
                n += 1;
                sa += a;
                saa += a * a;
                su += u;
                sau += a * u;
                sb += b;
                sbb += b * b;
                sv += v;
                sbv += b * v;
            }
        }
        if n < MIN_FIT_OBSERVATIONS {
            return None;
        }
        let nf = n as f64;
        let fx = (nf * sau - sa * su) / (nf * saa - sa * sa);
        let fy = (nf * sbv - sb * sv) / (nf * sbb - sb * sb);
        let cam = Pinhole {
            fx,
            fy,
            cx: (su - fx * sa) / nf,
            cy: (sv - fy * sb) / nf,
        };
        cam.is_valid().then_some(cam)
    }

    /// Finite and non-zero focal lengths: what the decoder accepts from a container.
    pub(crate) fn is_valid(&self) -> bool {
        [self.fx, self.fy, self.cx, self.cy]
            .iter()
            .all(|v| v.is_finite())
            && self.fx != 0.0
            && self.fy != 0.0
    }

    /// The pixel `position` projects to in the keyframe, if it lies in front of the camera and
    /// projects to a sane pixel.
    #[inline]
    pub(crate) fn project(
        &self,
        camera_from_world: &Isometry3<f64>,
        position: [f32; 3],
    ) -> Option<[f32; 2]> {
        let c = camera_point(camera_from_world, position);
        if c.z.is_nan() || c.z <= MIN_DEPTH {
            return None;
        }
        let u = self.fx * (c.x / c.z) + self.cx;
        let v = self.fy * (c.y / c.z) + self.cy;
        (u.abs() < MAX_PROJECTION_PX && v.abs() < MAX_PROJECTION_PX).then_some([u as f32, v as f32])
    }
}

#[inline]
fn camera_point(camera_from_world: &Isometry3<f64>, position: [f32; 3]) -> Point3<f64> {
    camera_from_world * Point3::new(position[0] as f64, position[1] as f64, position[2] as f64)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::{SyntheticConfig, synthetic_submap};

    #[test]
    fn fit_recovers_the_synthetic_camera() {
        let cfg = SyntheticConfig::default();
        let s = synthetic_submap(&cfg).streamlined().unwrap();
        let index = s.observation_index().unwrap();
        let cam = Pinhole::fit(&s, &index).expect("enough observations");
        // Keypoints carry noise and lattice rounding; the fit averages it out.
        assert!(
            (cam.fx - cfg.focal_px).abs() < 0.01 * cfg.focal_px,
            "{cam:?}"
        );
        assert!(
            (cam.fy - cfg.focal_px).abs() < 0.01 * cfg.focal_px,
            "{cam:?}"
        );
        assert!(
            (cam.cx - cfg.image_width as f64 / 2.0).abs() < 2.0,
            "{cam:?}"
        );
        assert!(
            (cam.cy - cfg.image_height as f64 / 2.0).abs() < 2.0,
            "{cam:?}"
        );
    }

    #[test]
    fn points_behind_or_in_the_camera_plane_are_not_projected() {
        let cam = Pinhole {
            fx: 500.0,
            fy: 500.0,
            cx: 320.0,
            cy: 240.0,
        };
        let pose = Isometry3::identity();
        assert_eq!(cam.project(&pose, [0.0, 0.0, 2.0]), Some([320.0, 240.0]));
        assert_eq!(cam.project(&pose, [0.0, 0.0, -2.0]), None);
        assert_eq!(cam.project(&pose, [1.0, 0.0, 0.0]), None);
        assert_eq!(cam.project(&pose, [f32::NAN, 0.0, 1.0]), None);
        assert_eq!(cam.project(&pose, [1e30, 0.0, 1.0]), None);
    }
}
