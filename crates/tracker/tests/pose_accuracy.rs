//! Pose optimisation against ground-truth 3-D points on rendered frames: isolates features,
//! camera conventions and pose optimisation from mapping.

use features::{GrayView, OrbConfig, OrbExtractor, matching::hamming};
use multiview::{PoseObservation, PoseOptimizationSettings, optimize_pose, sigma2_of_octave};
use nalgebra::{Isometry3, Point2, Point3, Translation3, UnitQuaternion, Vector3};
use synth::{SyntheticSequence, SyntheticSpec};

#[test]
fn pose_from_true_points_is_accurate() {
    let spec: SyntheticSpec = "warehouse-loop".parse().unwrap();
    let sequence = SyntheticSequence::new(&spec).unwrap();
    let camera = sequence.camera();
    let mut extractor = OrbExtractor::new(OrbConfig::default()).unwrap();
    let mut worst: f64 = 0.0;
    let mut worst_distance: f64 = 0.0;
    for i in (10..100).step_by(10) {
        // 3-D points of frame i's features from the rendered depth.
        let image = sequence.render(i);
        let depth = sequence.render_depth(i);
        let fa = extractor
            .extract(GrayView::from_image(&image).unwrap(), Some(&camera))
            .unwrap();
        let world_from_a = sequence.world_from_camera(i);
        let mut points = Vec::new();
        for (k, p) in fa.undistorted.iter().enumerate() {
            let kp = fa.keypoints[k];
            let (u, v) = (kp.x.round() as u32, kp.y.round() as u32);
            if u >= camera.width || v >= camera.height {
                continue;
            }
            let z = f64::from(depth.get_pixel(u, v)[0]);
            if !(z.is_finite() && z > 0.1) {
                continue;
            }
            let ray = Vector3::new(
                (p.x - camera.cx) / camera.fx,
                (p.y - camera.cy) / camera.fy,
                1.0,
            );
            points.push((
                world_from_a * Point3::from(ray * z),
                fa.descriptors[k],
                kp.octave,
            ));
        }
        // Match into frame i+2 by projecting with the true pose.
        let j = i + 2;
        let image_b = sequence.render(j);
        let fb = extractor
            .extract(GrayView::from_image(&image_b).unwrap(), Some(&camera))
            .unwrap();
        let b_from_world = sequence.world_from_camera(j).inverse();
        let mut observations = Vec::new();
        for (x, d, _) in &points {
            let Some(px) = multiview::project_ideal(&camera, &(b_from_world * x)) else {
                continue;
            };
            let mut best = (u32::MAX, 0);
            for (k, q) in fb.undistorted.iter().enumerate() {
                if (q - px).norm() < 4.0 {
                    let h = hamming(d, &fb.descriptors[k]);
                    if h < best.0 {
                        best = (h, k);
                    }
                }
            }
            if best.0 <= 50 {
                let k = best.1;
                let pixel = Point2::from(fb.undistorted[k].coords);
                let inv = 1.0 / sigma2_of_octave(1.2, fb.keypoints[k].octave);
                observations.push(PoseObservation::new(*x, pixel, inv));
            }
        }
        let perturbed = Isometry3::from_parts(
            Translation3::new(0.05, -0.03, 0.02),
            UnitQuaternion::from_euler_angles(0.01, -0.01, 0.005),
        ) * b_from_world;
        let result = optimize_pose(
            &camera,
            &perturbed,
            &observations,
            &PoseOptimizationSettings::default(),
        )
        .unwrap();
        let error = result.camera_from_world * b_from_world.inverse();
        let angle = error.rotation.angle().to_degrees();
        let distance = (result.camera_from_world.inverse().translation.vector
            - b_from_world.inverse().translation.vector)
            .norm();
        eprintln!(
            "frame {j}: {} obs, {} inliers, rotation error {angle:.4}°, position error {distance:.4} m",
            observations.len(),
            result.n_inliers
        );
        worst = worst.max(angle);
        worst_distance = worst_distance.max(distance);
    }
    // FAST corners are integer pixels of their level (no sub-pixel refinement), and the true
    // points come from the depth at the rounded keypoint: 0.02–0.05° and 2–5 mm were measured.
    assert!(worst < 0.1, "worst rotation error {worst}°");
    assert!(
        worst_distance < 0.01,
        "worst position error {worst_distance} m"
    );
}
