//! The tracker against the synthetic renderer: the streamed normal equations against a dense
//! reference on a real rendered pair, and recovery of the known motion between frames.

use direct::{
    GrayF32, Keyframe, KeyframeConfig, Pyramid, PyramidConfig, TrackerConfig,
    inverse_depth_from_depth, linearise, residual_row, track,
};
use geometry::se3::{pose_distance, se3_exp};
use nalgebra::{DMatrix, DVector, Isometry3, Vector6};
use synth::{SyntheticSequence, SyntheticSpec};

fn sequence(spec: &str) -> SyntheticSequence {
    let spec: SyntheticSpec = spec.parse().expect("spec");
    SyntheticSequence::new(&spec).expect("sequence")
}

fn keyframe_of(sequence: &SyntheticSequence, index: usize) -> Keyframe {
    let camera = sequence.camera();
    let depth = sequence.render_depth(index);
    let rho = inverse_depth_from_depth(depth.as_raw(), camera.width, camera.height).unwrap();
    let image = GrayF32::from_gray(&sequence.render(index));
    Keyframe::new(&image, &camera, &rho, &KeyframeConfig::default()).unwrap()
}

fn pyramid_of(sequence: &SyntheticSequence, index: usize) -> Pyramid {
    let image = GrayF32::from_gray(&sequence.render(index));
    Pyramid::new(&image, &sequence.camera(), &PyramidConfig::default()).unwrap()
}

fn true_camera_from_keyframe(
    s: &SyntheticSequence,
    keyframe: usize,
    frame: usize,
) -> Isometry3<f64> {
    s.world_from_camera(frame).inverse() * s.world_from_camera(keyframe)
}

#[test]
fn streamed_normal_equations_equal_the_dense_reference_on_a_rendered_pair() {
    let s = sequence("warehouse-loop?width=320&height=240");
    let keyframe = keyframe_of(&s, 0);
    let frame = pyramid_of(&s, 4);
    let config = TrackerConfig::default();
    // Off the true pose, so that residuals and weights below 1 are in the sums.
    let pose = se3_exp(&Vector6::new(0.01, -0.005, 0.02, 0.002, -0.003, 0.001))
        * true_camera_from_keyframe(&s, 0, 4);
    for level in 0..keyframe.points.len() {
        let points = &keyframe.points[level];
        let frame_level = &frame.levels[level];
        let streamed = linearise(points, frame_level, &pose, &config);
        let pose32 = direct::tracker::PoseF32::new(&pose);
        let rows: Vec<_> = points
            .iter()
            .filter_map(|p| {
                residual_row(
                    p,
                    frame_level,
                    &pose32,
                    config.huber_delta,
                    config.min_depth,
                )
            })
            .map(|(row, _)| row)
            .collect();
        assert!(rows.len() > 20, "level {level}: {} rows", rows.len());
        assert!(
            rows.iter().any(|r| r.weight < 1.0),
            "no down-weighted residual at level {level}"
        );
        let n = rows.len();
        let j = DMatrix::from_fn(n, 6, |i, c| rows[i].jacobian[c]);
        // W J without the n×n diagonal matrix (n is ~10⁴ at the finest level).
        let weighted_j = DMatrix::from_fn(n, 6, |i, c| rows[i].weight * rows[i].jacobian[c]);
        let r = DVector::from_fn(n, |i, _| rows[i].residual);
        let a = weighted_j.transpose() * &j;
        let b = weighted_j.transpose() * r;
        let a_err = (streamed.normal.matrix() - a.fixed_view::<6, 6>(0, 0)).norm() / a.norm();
        let b_err = (streamed.normal.vector() - b.fixed_rows::<6>(0)).norm() / b.norm();
        assert_eq!(streamed.valid, n);
        assert!(a_err < 1e-9, "level {level}: A relative error {a_err}");
        assert!(b_err < 1e-9, "level {level}: b relative error {b_err}");
    }
}

#[test]
fn recovers_the_rendered_motion_from_identity() {
    let s = sequence("warehouse-loop?width=320&height=240");
    let keyframe = keyframe_of(&s, 0);
    for frame_index in [3, 6] {
        let truth = true_camera_from_keyframe(&s, 0, frame_index);
        let (start_rot, start_trans) = pose_distance(&Isometry3::identity(), &truth);
        let result = track(
            &keyframe,
            &pyramid_of(&s, frame_index),
            &Isometry3::identity(),
            &TrackerConfig::default(),
        )
        .unwrap();
        let (rot, trans) = pose_distance(&result.camera_from_keyframe, &truth);
        // Start at least 5 cm / ~1° off; end within 5 mm and 0.1°.
        assert!(
            start_trans > 0.05 || start_rot > 0.017,
            "{start_trans} {start_rot}"
        );
        assert!(
            trans < 0.005,
            "frame {frame_index}: {trans} m off (start {start_trans})"
        );
        assert!(
            rot.to_degrees() < 0.1,
            "frame {frame_index}: {}° off",
            rot.to_degrees()
        );
        // As many points in view as at the true pose (none lost to a wrong convergence).
        let frame = pyramid_of(&s, frame_index);
        let at_truth = linearise(
            &keyframe.points[0],
            &frame.levels[0],
            &truth,
            &TrackerConfig::default(),
        );
        let expected = at_truth.valid as f64 / keyframe.points[0].len() as f64;
        assert!(
            (result.valid_fraction() - expected).abs() < 0.01,
            "{} valid, {expected} at the true pose",
            result.valid_fraction()
        );
    }
}

#[test]
fn a_wrong_keyframe_depth_gives_a_wrong_motion() {
    // The same pair with every depth doubled: the recovered translation must be off, so the
    // test above is not passing by luck of a translation-free motion.
    let s = sequence("warehouse-loop?width=320&height=240");
    let camera = s.camera();
    let depth = s.render_depth(0);
    let rho: Vec<f32> = inverse_depth_from_depth(depth.as_raw(), camera.width, camera.height)
        .unwrap()
        .iter()
        .map(|r| 0.5 * r)
        .collect();
    let image = GrayF32::from_gray(&s.render(0));
    let keyframe = Keyframe::new(&image, &camera, &rho, &KeyframeConfig::default()).unwrap();
    let truth = true_camera_from_keyframe(&s, 0, 6);
    let result = track(
        &keyframe,
        &pyramid_of(&s, 6),
        &Isometry3::identity(),
        &TrackerConfig::default(),
    );
    // It converges, to the motion of a scene twice as far: about twice the translation.
    let result = result.expect("tracking with scaled depth");
    let (_, trans) = pose_distance(&result.camera_from_keyframe, &truth);
    assert!(trans > 0.5 * truth.translation.vector.norm(), "{trans}");
}

#[test]
fn odometry_chains_keyframes_along_the_rendered_path() {
    let s = sequence("warehouse-loop?width=320&height=240");
    let camera = s.camera();
    let mut odometry = direct::Odometry::new(camera, direct::OdometryConfig::default());
    let mut promotions = 0;
    let mut last_error = f64::INFINITY;
    for index in 0..25 {
        let image = GrayF32::from_gray(&s.render(index));
        let depth = s.render_depth(index);
        let rho = inverse_depth_from_depth(depth.as_raw(), camera.width, camera.height).unwrap();
        match odometry.track(&image).unwrap() {
            direct::FrameOutcome::NeedsKeyframe { error } => {
                assert_eq!(index, 0, "lost at frame {index}: {error:?}");
                odometry
                    .promote(&rho, Some(s.world_from_camera(0)))
                    .unwrap();
            }
            direct::FrameOutcome::Tracked {
                world_from_camera,
                wants_keyframe,
                ..
            } => {
                let (_, trans) = pose_distance(&world_from_camera, &s.world_from_camera(index));
                last_error = trans;
                if wants_keyframe {
                    odometry.promote(&rho, None).unwrap();
                    promotions += 1;
                }
            }
        }
    }
    // 24 frames (~0.8 s of walking pace) chained over 3 keyframes: the drift stays below 1 cm.
    assert!(promotions >= 2, "{promotions} keyframes promoted");
    assert!(last_error < 0.01, "{last_error} m off at frame 24");
}
