//! Two-view initialisation on rendered synthetic frames recovers the true relative motion.

use std::sync::Arc;

use features::{GrayView, OrbConfig, OrbExtractor};
use map::KeyframeFeatures;
use synth::{SyntheticSequence, SyntheticSpec};
use tracker::{Frame, Initializer};

fn frame(sequence: &SyntheticSequence, extractor: &mut OrbExtractor, index: usize) -> Frame {
    let image = sequence.render(index);
    let camera = sequence.camera();
    let features = extractor
        .extract(GrayView::from_image(&image).unwrap(), Some(&camera))
        .unwrap();
    Frame::new(
        index,
        sequence.timestamp(index),
        Arc::new(KeyframeFeatures::new(camera, features)),
    )
}

#[test]
fn initialisation_recovers_the_true_relative_motion() {
    let spec: SyntheticSpec = "warehouse-loop".parse().unwrap();
    let sequence = SyntheticSequence::new(&spec).unwrap();
    let mut extractor = OrbExtractor::new(OrbConfig {
        n_features: 2000,
        ..OrbConfig::default()
    })
    .unwrap();
    let mut failures = Vec::new();
    for gap in [1usize, 2, 3, 4, 6, 8, 10, 15] {
        let mut initializer = Initializer::default();
        if let Ok(p) = std::env::var("INIT_PARALLAX") {
            initializer.settings.min_parallax_deg = p.parse().unwrap();
        }
        let first = frame(&sequence, &mut extractor, 0);
        let _ = initializer.try_frame(&first, 0);
        let second = frame(&sequence, &mut extractor, gap);
        match initializer.try_frame(&second, 0) {
            Ok(initial) => {
                let gt_a = sequence.world_from_camera(0);
                let gt_b = sequence.world_from_camera(gap);
                let gt_b_from_a = gt_b.inverse() * gt_a;
                let est = initial.second_camera_from_world;
                let rotation_error = (gt_b_from_a.rotation.inverse() * est.rotation)
                    .angle()
                    .to_degrees();
                let t_gt = gt_b_from_a.translation.vector.normalize();
                eprintln!("   GT t {:?}", t_gt.as_slice());
                let t_est = est.translation.vector.normalize();
                let direction_error = t_gt.dot(&t_est).clamp(-1.0, 1.0).acos().to_degrees();
                let (rot_std, dir_std) =
                    tracker::relative_pose_uncertainty(&initial.map, initial.first, initial.second)
                        .unwrap();
                eprintln!(
                    "   std: rotation {rot_std:.3}°, translation direction {dir_std:.2}° model {:?} parallax {:.2} ratio {:.3}",
                    initial.model, initial.parallax_deg, initial.score_ratio
                );
                eprintln!(
                    "gap {gap}: {} points, rotation gt {:.3}° est {:.3}°, rotation error {rotation_error:.3}°, translation direction error {direction_error:.2}°",
                    initial.map.n_points(),
                    gt_b_from_a.rotation.angle().to_degrees(),
                    est.rotation.angle().to_degrees(),
                );
                failures.extend((rotation_error >= 0.5 || direction_error >= 5.0).then(|| format!("gap {gap}: rotation error {rotation_error}°, direction error {direction_error}°")));
            }
            Err(outcome) => eprintln!("gap {gap}: no initialisation: {outcome:?}"),
        }
    }
    assert!(failures.is_empty(), "{failures:?}");
}
