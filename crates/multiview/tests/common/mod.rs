//! Synthetic scenes with known ground truth for the solver tests and benches.
#![allow(dead_code)]

use geometry::PinholeCamera;
use nalgebra::{Isometry3, Point2, Point3, Translation3, UnitQuaternion, Vector2, Vector3};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

pub fn rng(seed: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed)
}

/// A VGA camera with a 65° horizontal field of view.
pub fn camera() -> PinholeCamera {
    PinholeCamera::ideal(640, 480, 500.0, 500.0, 319.5, 239.5).unwrap()
}

pub fn pose(rotation: [f64; 3], translation: [f64; 3]) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::from(Vector3::from(translation)),
        UnitQuaternion::from_scaled_axis(Vector3::from(rotation)),
    )
}

/// Standard normal sample (Box-Muller).
pub fn gaussian(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = rng.random_range(f64::EPSILON..1.0);
    let u2: f64 = rng.random_range(0.0..1.0);
    (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
}

pub fn pixel_noise(rng: &mut ChaCha8Rng, sigma: f64) -> Vector2<f64> {
    Vector2::new(gaussian(rng) * sigma, gaussian(rng) * sigma)
}

/// Ideal projection if the point is in front and inside the image.
pub fn project(
    camera: &PinholeCamera,
    camera_from_world: &Isometry3<f64>,
    world: &Point3<f64>,
) -> Option<Point2<f64>> {
    let p = camera_from_world * world;
    if p.z <= 0.1 {
        return None;
    }
    let pixel = Point2::new(
        camera.fx * p.x / p.z + camera.cx,
        camera.fy * p.y / p.z + camera.cy,
    );
    camera.contains(&pixel, 0.0).then_some(pixel)
}

pub fn random_pixel(rng: &mut ChaCha8Rng, camera: &PinholeCamera) -> Point2<f64> {
    Point2::new(
        rng.random_range(0.0..f64::from(camera.width)),
        rng.random_range(0.0..f64::from(camera.height)),
    )
}

/// Points spread over a box of depth 4–10 in front of the world origin (seen by an identity pose).
pub fn general_points(rng: &mut ChaCha8Rng, n: usize) -> Vec<Point3<f64>> {
    (0..n)
        .map(|_| {
            let z: f64 = rng.random_range(4.0..10.0);
            Point3::new(
                rng.random_range(-0.6..0.6) * z,
                rng.random_range(-0.45..0.45) * z,
                z,
            )
        })
        .collect()
}

/// Points on the tilted plane `z = 6 + 0.3·x − 0.2·y`.
pub fn planar_points(rng: &mut ChaCha8Rng, n: usize) -> Vec<Point3<f64>> {
    (0..n)
        .map(|_| {
            let x: f64 = rng.random_range(-3.0..3.0);
            let y: f64 = rng.random_range(-2.2..2.2);
            Point3::new(x, y, 6.0 + 0.3 * x - 0.2 * y)
        })
        .collect()
}

/// Rotation angle (deg) between two rotations.
pub fn rotation_error_deg(a: &UnitQuaternion<f64>, b: &UnitQuaternion<f64>) -> f64 {
    a.angle_to(b).to_degrees()
}

/// Angle (deg) between two translation directions.
pub fn direction_error_deg(a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
    (a.normalize().dot(&b.normalize()))
        .clamp(-1.0, 1.0)
        .acos()
        .to_degrees()
}
