//! Property tests: Umeyama recovers random similarities, TUM text round-trips random poses.

use eval::{Trajectory, umeyama};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use proptest::prelude::*;

fn vector(range: f64) -> impl Strategy<Value = Vector3<f64>> {
    (-range..range, -range..range, -range..range).prop_map(|(x, y, z)| Vector3::new(x, y, z))
}

proptest! {
    #[test]
    fn umeyama_recovers_random_similarity(
        points in prop::collection::vec(vector(50.0), 4..60),
        axis_angle in vector(3.0),
        translation in vector(100.0),
        log_scale in -3.0f64..3.0,
    ) {
        let rotation = UnitQuaternion::from_scaled_axis(axis_angle);
        let scale = log_scale.exp();
        let dst: Vec<_> = points.iter().map(|p| scale * (rotation * p) + translation).collect();
        match umeyama(&points, &dst, true) {
            Ok(s) => {
                prop_assert!((s.scale / scale - 1.0).abs() < 1e-9, "{} vs {}", s.scale, scale);
                prop_assert!(s.rotation.angle_to(&rotation) < 1e-8);
                let residual = points
                    .iter()
                    .zip(&dst)
                    .map(|(p, d)| (s.scale * (s.rotation * p) + s.translation - d).norm())
                    .fold(0.0, f64::max);
                prop_assert!(residual < 1e-8 * (1.0 + scale * 100.0), "{residual}");
            }
            // Random points are almost never collinear; if they are, saying so is correct.
            Err(e) => prop_assert!(matches!(e, eval::EvalError::Degenerate(_)), "{e}"),
        }
    }

    #[test]
    fn tum_text_round_trips(
        poses in prop::collection::vec((-1e9f64..1e9, vector(1e4), vector(3.1)), 0..30),
    ) {
        let mut trajectory = Trajectory::default();
        for (stamp, t, r) in &poses {
            trajectory.push(*stamp, Isometry3::from_parts(Translation3::from(*t), UnitQuaternion::from_scaled_axis(*r)));
        }
        let text = trajectory.to_tum_string();
        let back = Trajectory::parse_tum(&text, std::path::Path::new("mem.tum")).unwrap();
        prop_assert_eq!(&back.stamps, &trajectory.stamps);
        for (a, b) in back.poses.iter().zip(&trajectory.poses) {
            prop_assert_eq!(a.translation, b.translation);
            prop_assert!((a.rotation.coords - b.rotation.coords).amax() < 1e-15);
        }
    }
}
