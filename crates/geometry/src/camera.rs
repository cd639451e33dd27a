//! Pinhole camera with radial-tangential distortion.

use nalgebra::{Matrix2, Matrix2x3, Matrix3, Point2, Point3, Vector2, Vector3};
use serde::{Deserialize, Serialize};

use crate::calibration::CalibrationError;

/// Points closer to the camera plane than this (in the camera's depth unit) are not projected:
/// below it the projection Jacobian blows up and the point is behind or inside the lens anyway.
pub const MIN_PROJECTION_DEPTH: f64 = 1e-6;

/// Newton iterations for undistortion. Converges in 3-6 iterations for the distortions of
/// EuRoC (k1 = -0.28) at the image corners; 20 leaves room for harsher lenses.
const UNDISTORT_MAX_ITERATIONS: usize = 20;
/// Undistortion stops when the normalised-coordinate step is below this (~1e-9 px at f = 500).
const UNDISTORT_TOLERANCE: f64 = 1e-12;

/// Radial-tangential (Brown-Conrady, OpenCV "plumb bob") distortion coefficients.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Distortion {
    pub k1: f64,
    pub k2: f64,
    pub p1: f64,
    pub p2: f64,
    pub k3: f64,
}

impl Distortion {
    pub fn is_zero(&self) -> bool {
        self.k1 == 0.0 && self.k2 == 0.0 && self.p1 == 0.0 && self.p2 == 0.0 && self.k3 == 0.0
    }

    /// Distorts a point on the normalised image plane (z = 1).
    pub fn distort(&self, n: &Vector2<f64>) -> Vector2<f64> {
        let (x, y) = (n.x, n.y);
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3));
        Vector2::new(
            x * radial + 2.0 * self.p1 * x * y + self.p2 * (r2 + 2.0 * x * x),
            y * radial + self.p1 * (r2 + 2.0 * y * y) + 2.0 * self.p2 * x * y,
        )
    }

    /// Distorted point and the Jacobian `∂distort(n)/∂n`.
    pub fn distort_with_jacobian(&self, n: &Vector2<f64>) -> (Vector2<f64>, Matrix2<f64>) {
        let (x, y) = (n.x, n.y);
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3));
        // d(radial)/d(r2) * 2 — so that d(radial)/dx = dradial * x.
        let dradial = 2.0 * self.k1 + r2 * (4.0 * self.k2 + 6.0 * self.k3 * r2);
        let distorted = Vector2::new(
            x * radial + 2.0 * self.p1 * x * y + self.p2 * (r2 + 2.0 * x * x),
            y * radial + self.p1 * (r2 + 2.0 * y * y) + 2.0 * self.p2 * x * y,
        );
        let jacobian = Matrix2::new(
            radial + dradial * x * x + 2.0 * self.p1 * y + 6.0 * self.p2 * x,
            dradial * x * y + 2.0 * self.p1 * x + 2.0 * self.p2 * y,
            dradial * x * y + 2.0 * self.p1 * x + 2.0 * self.p2 * y,
            radial + dradial * y * y + 6.0 * self.p1 * y + 2.0 * self.p2 * x,
        );
        (distorted, jacobian)
    }

    /// Inverts [`Distortion::distort`] by Newton's method. `None` when it does not converge
    /// (a point far outside the region where the polynomial is invertible).
    pub fn undistort(&self, distorted: &Vector2<f64>) -> Option<Vector2<f64>> {
        if self.is_zero() {
            return Some(*distorted);
        }
        let mut n = *distorted;
        for _ in 0..UNDISTORT_MAX_ITERATIONS {
            let (d, jacobian) = self.distort_with_jacobian(&n);
            let step = jacobian.lu().solve(&(d - distorted))?;
            n -= step;
            if !n.x.is_finite() || !n.y.is_finite() {
                return None;
            }
            if step.norm_squared() < UNDISTORT_TOLERANCE * UNDISTORT_TOLERANCE {
                return Some(n);
            }
        }
        None
    }
}

/// A pinhole camera: image size, intrinsics and distortion. Construct it with
/// [`PinholeCamera::new`] (or a calibration file), which rejects absurd values.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PinholeCamera {
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    #[serde(default)]
    pub distortion: Distortion,
}

impl PinholeCamera {
    /// Checks the values and builds the camera. Errors name the offending field.
    pub fn new(
        width: u32,
        height: u32,
        fx: f64,
        fy: f64,
        cx: f64,
        cy: f64,
        distortion: Distortion,
    ) -> Result<Self, CalibrationError> {
        let camera = Self {
            width,
            height,
            fx,
            fy,
            cx,
            cy,
            distortion,
        };
        camera.validate()?;
        Ok(camera)
    }

    /// An undistorted camera; see [`PinholeCamera::new`].
    pub fn ideal(
        width: u32,
        height: u32,
        fx: f64,
        fy: f64,
        cx: f64,
        cy: f64,
    ) -> Result<Self, CalibrationError> {
        Self::new(width, height, fx, fy, cx, cy, Distortion::default())
    }

    /// Rejects values no real camera has: zero size, non-positive or non-finite focal lengths,
    /// a principal point outside the image, non-finite distortion.
    pub fn validate(&self) -> Result<(), CalibrationError> {
        let absurd = |field: &'static str, value: f64, why: &'static str| {
            Err(CalibrationError::Absurd {
                field: field.to_string(),
                value,
                why,
            })
        };
        if self.width == 0 {
            return absurd("width", 0.0, "image width must be > 0");
        }
        if self.height == 0 {
            return absurd("height", 0.0, "image height must be > 0");
        }
        for (field, value) in [("fx", self.fx), ("fy", self.fy)] {
            if !(value.is_finite() && value > 0.0) {
                return absurd(field, value, "focal length must be finite and > 0");
            }
        }
        if !(self.cx.is_finite() && self.cx > 0.0 && self.cx < f64::from(self.width)) {
            return absurd(
                "cx",
                self.cx,
                "principal point must lie inside the image (0 < cx < width)",
            );
        }
        if !(self.cy.is_finite() && self.cy > 0.0 && self.cy < f64::from(self.height)) {
            return absurd(
                "cy",
                self.cy,
                "principal point must lie inside the image (0 < cy < height)",
            );
        }
        let d = &self.distortion;
        for (field, value) in [
            ("k1", d.k1),
            ("k2", d.k2),
            ("p1", d.p1),
            ("p2", d.p2),
            ("k3", d.k3),
        ] {
            if !value.is_finite() {
                return absurd(field, value, "distortion coefficient must be finite");
            }
        }
        Ok(())
    }

    /// The intrinsic matrix K.
    pub fn k_matrix(&self) -> Matrix3<f64> {
        Matrix3::new(self.fx, 0.0, self.cx, 0.0, self.fy, self.cy, 0.0, 0.0, 1.0)
    }

    /// The same camera with every length in pixels multiplied by `factor` (image pyramids).
    /// Uses the pixel-centre convention: a pixel centre `u` maps to `(u + 0.5) * factor - 0.5`.
    pub fn scaled(&self, factor: f64) -> Self {
        Self {
            width: ((f64::from(self.width) * factor).round() as u32).max(1),
            height: ((f64::from(self.height) * factor).round() as u32).max(1),
            fx: self.fx * factor,
            fy: self.fy * factor,
            cx: (self.cx + 0.5) * factor - 0.5,
            cy: (self.cy + 0.5) * factor - 0.5,
            distortion: self.distortion,
        }
    }

    /// True when the pixel lies inside the image (with `margin` pixels kept free at the border).
    pub fn contains(&self, pixel: &Point2<f64>, margin: f64) -> bool {
        pixel.x >= margin
            && pixel.y >= margin
            && pixel.x < f64::from(self.width) - margin
            && pixel.y < f64::from(self.height) - margin
    }

    /// Pixel of a normalised-plane point, with distortion.
    pub fn pixel_of_normalised(&self, n: &Vector2<f64>) -> Point2<f64> {
        let d = self.distortion.distort(n);
        Point2::new(self.fx * d.x + self.cx, self.fy * d.y + self.cy)
    }

    /// Projects a point in the camera frame to a (distorted) pixel; `None` behind the camera.
    pub fn project(&self, point_in_camera: &Point3<f64>) -> Option<Point2<f64>> {
        if point_in_camera.z < MIN_PROJECTION_DEPTH {
            return None;
        }
        let n = Vector2::new(
            point_in_camera.x / point_in_camera.z,
            point_in_camera.y / point_in_camera.z,
        );
        Some(self.pixel_of_normalised(&n))
    }

    /// Projection and its Jacobian `∂pixel/∂point_in_camera` (2×3).
    pub fn project_with_jacobian(
        &self,
        point_in_camera: &Point3<f64>,
    ) -> Option<(Point2<f64>, Matrix2x3<f64>)> {
        let (x, y, z) = (point_in_camera.x, point_in_camera.y, point_in_camera.z);
        if z < MIN_PROJECTION_DEPTH {
            return None;
        }
        let inv_z = 1.0 / z;
        let n = Vector2::new(x * inv_z, y * inv_z);
        let (d, d_distort) = self.distortion.distort_with_jacobian(&n);
        let d_normalise = Matrix2x3::new(
            inv_z,
            0.0,
            -x * inv_z * inv_z,
            0.0,
            inv_z,
            -y * inv_z * inv_z,
        );
        let focal = Matrix2::new(self.fx, 0.0, 0.0, self.fy);
        let pixel = Point2::new(self.fx * d.x + self.cx, self.fy * d.y + self.cy);
        Some((pixel, focal * d_distort * d_normalise))
    }

    /// The undistorted normalised-plane coordinates (x/z, y/z) of a pixel.
    pub fn normalised_of_pixel(&self, pixel: &Point2<f64>) -> Option<Vector2<f64>> {
        let distorted = Vector2::new((pixel.x - self.cx) / self.fx, (pixel.y - self.cy) / self.fy);
        self.distortion.undistort(&distorted)
    }

    /// Unit bearing vector (camera frame) through a pixel.
    pub fn unproject(&self, pixel: &Point2<f64>) -> Option<Vector3<f64>> {
        self.normalised_of_pixel(pixel)
            .map(|n| Vector3::new(n.x, n.y, 1.0).normalize())
    }

    /// Where the pixel would be in an ideal (distortion-free) camera with the same K — the
    /// "undistorted keypoint" coordinates tracking works with.
    pub fn undistort_pixel(&self, pixel: &Point2<f64>) -> Option<Point2<f64>> {
        self.normalised_of_pixel(pixel)
            .map(|n| Point2::new(self.fx * n.x + self.cx, self.fy * n.y + self.cy))
    }

    /// Projection to ideal (undistorted) pixel coordinates, with its Jacobian; what pose
    /// optimisation uses once keypoints have been undistorted.
    pub fn project_undistorted_with_jacobian(
        &self,
        point_in_camera: &Point3<f64>,
    ) -> Option<(Point2<f64>, Matrix2x3<f64>)> {
        let (x, y, z) = (point_in_camera.x, point_in_camera.y, point_in_camera.z);
        if z < MIN_PROJECTION_DEPTH {
            return None;
        }
        let inv_z = 1.0 / z;
        let pixel = Point2::new(self.fx * x * inv_z + self.cx, self.fy * y * inv_z + self.cy);
        let jacobian = Matrix2x3::new(
            self.fx * inv_z,
            0.0,
            -self.fx * x * inv_z * inv_z,
            0.0,
            self.fy * inv_z,
            -self.fy * y * inv_z * inv_z,
        );
        Some((pixel, jacobian))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    fn euroc_camera() -> PinholeCamera {
        PinholeCamera::new(
            752,
            480,
            458.654,
            457.296,
            367.215,
            248.375,
            Distortion {
                k1: -0.28340811,
                k2: 0.07395907,
                p1: 0.00019359,
                p2: 1.76187114e-05,
                k3: 0.0,
            },
        )
        .unwrap()
    }

    #[test]
    fn undistort_inverts_distort_over_the_whole_image() {
        let camera = euroc_camera();
        for v in (0..480).step_by(16) {
            for u in (0..752).step_by(16) {
                let pixel = Point2::new(f64::from(u), f64::from(v));
                let n = camera.normalised_of_pixel(&pixel).expect("converges");
                let back = camera.pixel_of_normalised(&n);
                assert!((back - pixel).norm() < 1e-8, "{pixel} -> {back}");
            }
        }
    }

    #[test]
    fn projection_jacobian_matches_finite_differences() {
        let camera = euroc_camera();
        let point = Point3::new(0.4, -0.3, 2.1);
        let (_, jacobian) = camera.project_with_jacobian(&point).unwrap();
        let eps = 1e-6;
        for axis in 0..3 {
            let mut plus = point;
            let mut minus = point;
            plus[axis] += eps;
            minus[axis] -= eps;
            let numeric =
                (camera.project(&plus).unwrap() - camera.project(&minus).unwrap()) / (2.0 * eps);
            assert_relative_eq!(numeric, jacobian.column(axis).into_owned(), epsilon = 1e-5);
        }
    }

    #[test]
    fn project_then_unproject_is_the_bearing() {
        let camera = euroc_camera();
        let point = Point3::new(-1.0, 0.7, 3.0);
        let pixel = camera.project(&point).unwrap();
        let bearing = camera.unproject(&pixel).unwrap();
        assert_relative_eq!(bearing, point.coords.normalize(), epsilon = 1e-10);
    }

    #[test]
    fn behind_camera_does_not_project() {
        let camera = euroc_camera();
        assert!(camera.project(&Point3::new(0.0, 0.0, -1.0)).is_none());
        assert!(camera.project(&Point3::new(0.0, 0.0, 0.0)).is_none());
    }

    #[test]
    fn absurd_values_are_rejected_by_name() {
        let err = PinholeCamera::ideal(640, 480, 0.0, 500.0, 320.0, 240.0).unwrap_err();
        assert!(err.to_string().contains("fx"), "{err}");
        let err = PinholeCamera::ideal(0, 480, 500.0, 500.0, 320.0, 240.0).unwrap_err();
        assert!(err.to_string().contains("width"), "{err}");
        let err = PinholeCamera::ideal(640, 480, 500.0, -1.0, 320.0, 240.0).unwrap_err();
        assert!(err.to_string().contains("fy"), "{err}");
        let err = PinholeCamera::ideal(640, 480, 500.0, 500.0, 320.0, 900.0).unwrap_err();
        assert!(err.to_string().contains("cy"), "{err}");
    }

    #[test]
    fn scaled_camera_projects_consistently() {
        let camera = PinholeCamera::ideal(640, 480, 500.0, 500.0, 319.5, 239.5).unwrap();
        let half = camera.scaled(0.5);
        let point = Point3::new(0.3, 0.2, 2.0);
        let full_px = camera.project(&point).unwrap();
        let half_px = half.project(&point).unwrap();
        assert_relative_eq!((full_px.x + 0.5) * 0.5 - 0.5, half_px.x, epsilon = 1e-12);
        assert_relative_eq!((full_px.y + 0.5) * 0.5 - 0.5, half_px.y, epsilon = 1e-12);
    }
}
