//! Camera geometry for edgeslam2.
//!
//! * [`PinholeCamera`]: pinhole intrinsics with radial-tangential (k1 k2 p1 p2 k3) distortion;
//!   projection, unprojection and undistortion of points, with the Jacobians optimisers need.
//! * [`calibration`]: reading calibration files (ORB-SLAM3 YAML `Camera1.fx`/`Camera.fx` keys, a
//!   flat YAML of our own, or TOML) with errors that name the file and the field.
//! * [`se3`] and [`Sim3`]: exp/log maps, adjoints and Jacobians on nalgebra types. Poses are
//!   `nalgebra::Isometry3<f64>` named by their frames (`world_from_camera`).
//!
//! Tangent-space conventions used throughout the workspace:
//! * se(3) vectors are `[ρ; φ]` (translation part first, then rotation), perturbations are applied
//!   on the left: `T' = exp(δ) · T`.
//! * sim(3) vectors are `[ρ; φ; σ]` with scale `s = e^σ`.

pub mod calibration;
mod camera;
pub mod se3;
mod sim3;

pub use calibration::{CalibrationError, load_calibration};
pub use camera::{Distortion, PinholeCamera};
pub use sim3::{Matrix7, Sim3, Vector7};

/// Skew-symmetric matrix `[v]×` such that `hat(a) * b == a.cross(&b)`.
pub fn hat(v: &nalgebra::Vector3<f64>) -> nalgebra::Matrix3<f64> {
    nalgebra::Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}
