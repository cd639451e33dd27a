//! The ground truth is exact: scene points appear in the rendered image where the camera
//! model projects them. Each landmark is a dark Gaussian spot painted at a known world point;
//! we locate it by sub-pixel mean shift in the image and compare with
//! `camera.project(camera_from_world * X)`. A half-pixel slip in the pixel-centre convention
//! (pixel (u, v) covers [u−½, u+½)) or a wrong distortion would show as ≥ 0.5 px.

use geometry::PinholeCamera;
use image::GrayImage;
use nalgebra::{Point2, Point3};
use synth::{DepthImage, Landmark, SyntheticSequence, SyntheticSpec};

/// The tolerance for a single landmark.
const MAX_ERROR_PX: f64 = 0.3;
/// Mean error over all landmarks; sub-pixel localisation of a σ ≥ 1 px spot does ~0.05 px.
const MAX_MEAN_ERROR_PX: f64 = 0.12;
/// Landmarks measured: close enough that the spot is ≥ 1 px wide, seen within 60° of the
/// normal (the patch is 6 σ wide, so the window stays on it), fully unoccluded.
const MIN_DEPTH: f64 = 0.8;
const MIN_SPOT_SIGMA_PX: f64 = 1.0;
const MAX_VIEW_ANGLE_DEGREES: f64 = 60.0;
/// Window (in spot σ) used by the mean shift, and the occlusion tolerance on depth.
const WINDOW_SIGMAS: f64 = 2.5;
const DEPTH_TOLERANCE: f64 = 0.01;

struct Measured {
    error: f64,
}

/// Depth of the landmark's plane along the ray of `pixel`.
fn plane_depth(
    camera: &PinholeCamera,
    pixel: &Point2<f64>,
    point_c: &Point3<f64>,
    normal_c: &nalgebra::Vector3<f64>,
) -> Option<f64> {
    let n = camera.normalised_of_pixel(pixel)?;
    let ray = nalgebra::Vector3::new(n.x, n.y, 1.0);
    let denominator = normal_c.dot(&ray);
    (denominator.abs() > 1e-9).then(|| normal_c.dot(&point_c.coords) / denominator)
}

/// Mean shift with a Gaussian kernel on the darkness `background − I` (a symmetric spot's
/// fixed point is its centre).
fn locate(image: &GrayImage, start: Point2<f64>, sigma_px: f64, background: f64) -> Point2<f64> {
    let radius = (WINDOW_SIGMAS * sigma_px).ceil() as i64 + 1;
    let kernel = 1.5 * sigma_px;
    let mut estimate = start;
    for _ in 0..30 {
        let (mut sw, mut sx, mut sy) = (0.0, 0.0, 0.0);
        let (cu, cv) = (estimate.x.round() as i64, estimate.y.round() as i64);
        for v in cv - radius..=cv + radius {
            for u in cu - radius..=cu + radius {
                let darkness = background - f64::from(image.get_pixel(u as u32, v as u32).0[0]);
                let (du, dv) = (u as f64 - estimate.x, v as f64 - estimate.y);
                let w = darkness.max(0.0) * (-(du * du + dv * dv) / (2.0 * kernel * kernel)).exp();
                sw += w;
                sx += w * u as f64;
                sy += w * v as f64;
            }
        }
        let next = Point2::new(sx / sw, sy / sw);
        let moved = (next - estimate).norm();
        estimate = next;
        if moved < 1e-4 {
            break;
        }
    }
    estimate
}

fn measure_frame(sequence: &SyntheticSequence, index: usize, out: &mut Vec<Measured>) {
    let camera = sequence.camera();
    let camera_from_world = sequence.world_from_camera(index).inverse();
    let image = sequence.render(index);
    let depth: DepthImage = sequence.render_depth(index);
    for landmark in sequence.landmarks() {
        if let Some(m) = measure(&camera, &camera_from_world, &image, &depth, landmark) {
            out.push(m);
        }
    }
}

fn measure(
    camera: &PinholeCamera,
    camera_from_world: &nalgebra::Isometry3<f64>,
    image: &GrayImage,
    depth: &DepthImage,
    landmark: &Landmark,
) -> Option<Measured> {
    let point_c = camera_from_world * landmark.position;
    if point_c.z < MIN_DEPTH {
        return None;
    }
    let normal_c = camera_from_world.rotation * landmark.normal;
    let view = -point_c.coords.normalize();
    if normal_c.dot(&view) < MAX_VIEW_ANGLE_DEGREES.to_radians().cos() {
        return None;
    }
    let sigma_px = camera.fx * landmark.sigma / point_c.z;
    if sigma_px < MIN_SPOT_SIGMA_PX {
        return None;
    }
    let predicted = camera.project(&point_c)?;
    let patch_px = camera.fx * landmark.patch_half / point_c.z;
    let margin = patch_px + 3.0;
    if !camera.contains(&predicted, margin) {
        return None;
    }
    // Unoccluded: every pixel of the patch sees the landmark's plane.
    let reach = patch_px.floor() as i64;
    let (cu, cv) = (predicted.x.round() as i64, predicted.y.round() as i64);
    for v in cv - reach..=cv + reach {
        for u in cu - reach..=cu + reach {
            let expected = plane_depth(
                camera,
                &Point2::new(u as f64, v as f64),
                &point_c,
                &normal_c,
            )?;
            let rendered = f64::from(depth.get_pixel(u as u32, v as u32).0[0]);
            if (rendered - expected).abs() > DEPTH_TOLERANCE * expected {
                return None;
            }
        }
    }
    // Background: the patch's brightness just outside the spot (2.5 σ, where the spot has
    // faded to 4 %; foreshortened by ≤ 60° that is still on the 6 σ patch).
    let ring = 2.5 * sigma_px;
    let mut samples: Vec<f64> = (0..16)
        .map(|k| {
            let a = k as f64 * std::f64::consts::TAU / 16.0;
            let (u, v) = (
                (predicted.x + ring * a.cos()).round(),
                (predicted.y + ring * a.sin()).round(),
            );
            f64::from(image.get_pixel(u as u32, v as u32).0[0])
        })
        .collect();
    samples.sort_by(f64::total_cmp);
    let background = samples[samples.len() / 2];
    let found = locate(image, predicted, sigma_px, background);
    Some(Measured {
        error: (found - predicted).norm(),
    })
}

fn check(spec: &str, frame_step: usize, min_measured: usize) {
    let spec: SyntheticSpec = spec.parse().unwrap();
    let sequence = SyntheticSequence::new(&spec).unwrap();
    let mut measured = Vec::new();
    for index in (0..sequence.len()).step_by(frame_step) {
        measure_frame(&sequence, index, &mut measured);
    }
    let worst = measured.iter().map(|m| m.error).fold(0.0, f64::max);
    let mean = measured.iter().map(|m| m.error).sum::<f64>() / measured.len().max(1) as f64;
    println!(
        "{}: {} landmarks measured, mean error {mean:.3} px, worst {worst:.3} px",
        sequence.name(),
        measured.len()
    );
    assert!(
        measured.len() >= min_measured,
        "only {} landmarks visible",
        measured.len()
    );
    assert!(worst <= MAX_ERROR_PX, "worst landmark error {worst:.3} px");
    assert!(
        mean <= MAX_MEAN_ERROR_PX,
        "mean landmark error {mean:.3} px"
    );
}

#[test]
fn warehouse_landmarks_appear_where_the_camera_projects_them() {
    check("warehouse-loop?noise=0", 20, 100);
}

#[test]
fn yard_landmarks_appear_where_the_camera_projects_them() {
    check("yard-loop?noise=0", 10, 40);
}

#[test]
fn distorted_landmarks_appear_where_the_distorted_camera_projects_them() {
    check("warehouse-loop?noise=0&distortion=1", 20, 100);
}

#[test]
fn landmarks_survive_sensor_noise() {
    // Default noise (σ = 2 grey levels) on a 60-level-deep spot moves the centroid ≪ 0.3 px.
    check("warehouse-drive", 30, 40);
}
