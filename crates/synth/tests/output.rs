//! Determinism, noise, streaming and the TUM RGB-D layout on disk.

use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use synth::{SyntheticSequence, SyntheticSpec};

fn sequence(spec: &str) -> SyntheticSequence {
    SyntheticSequence::new(&spec.parse::<SyntheticSpec>().unwrap()).unwrap()
}

#[test]
fn same_spec_gives_identical_images_and_another_seed_does_not() {
    let first = sequence("yard-drive?frames=40").render(17);
    // A fresh build of the scene (the cached one is dropped with its last sequence).
    let second = sequence("yard-drive?frames=40").render(17);
    assert_eq!(first.as_raw(), second.as_raw());
    let other = sequence("yard-drive?frames=40&seed=2").render(17);
    let differing = first
        .as_raw()
        .iter()
        .zip(other.as_raw())
        .filter(|(a, b)| a != b)
        .count();
    assert!(
        differing > first.as_raw().len() / 2,
        "{differing} pixels differ"
    );
    // Same trajectory whatever the seed.
    let (a, b) = (
        sequence("yard-drive?frames=40"),
        sequence("yard-drive?frames=40&seed=2"),
    );
    assert_eq!(a.world_from_camera(17), b.world_from_camera(17));
}

#[test]
fn sensor_noise_has_the_requested_sigma_and_changes_every_frame() {
    let clean = sequence("warehouse-loop?frames=60&noise=0");
    let noisy = sequence("warehouse-loop?frames=60&noise=3");
    let (c, n) = (clean.render(5), noisy.render(5));
    // Away from saturation the difference is the noise itself (plus ±½ quantisation).
    let diffs: Vec<f64> = c
        .as_raw()
        .iter()
        .zip(n.as_raw())
        .filter(|(a, _)| (20..235).contains(*a))
        .map(|(a, b)| f64::from(*b) - f64::from(*a))
        .collect();
    let mean = diffs.iter().sum::<f64>() / diffs.len() as f64;
    let sigma = (diffs.iter().map(|d| (d - mean).powi(2)).sum::<f64>() / diffs.len() as f64).sqrt();
    assert!(mean.abs() < 0.05, "noise mean {mean}");
    // Rounding the noisy value adds 1/12 to the variance.
    let expected = (9.0f64 + 1.0 / 12.0).sqrt();
    assert!(
        (sigma - expected).abs() < 0.05 * expected,
        "noise σ {sigma:.3}, expected {expected:.3}"
    );
    // Frames get independent noise: the same pose twice differs only by noise.
    let noise_a: Vec<i16> = n
        .as_raw()
        .iter()
        .zip(c.as_raw())
        .map(|(x, y)| i16::from(*x) - i16::from(*y))
        .collect();
    let n6 = noisy.render(6);
    let c6 = clean.render(6);
    let noise_b: Vec<i16> = n6
        .as_raw()
        .iter()
        .zip(c6.as_raw())
        .map(|(x, y)| i16::from(*x) - i16::from(*y))
        .collect();
    let same = noise_a.iter().zip(&noise_b).filter(|(a, b)| a == b).count();
    assert!(
        same < noise_a.len() / 3,
        "noise repeats between frames ({same} equal)"
    );
}

#[test]
fn frames_stream_in_order_and_match_render() {
    let s = sequence("warehouse-figure8?frames=12");
    let frames: Vec<_> = s.frames().collect();
    assert_eq!(frames.len(), 12);
    for (k, frame) in frames.iter().enumerate() {
        assert_eq!(frame.index, k);
        assert_eq!(frame.timestamp, s.timestamp(k));
        assert_eq!(frame.world_from_camera, s.world_from_camera(k));
        assert_eq!(frame.image.as_raw(), s.render(k).as_raw());
    }
}

#[test]
fn blur_averages_the_exposure() {
    let sharp = sequence("warehouse-fastrot?blur=0&noise=0");
    let blurred = sequence("warehouse-fastrot?noise=0");
    let lost = blurred.lost_segment().unwrap();
    let middle = (lost.start + lost.end) / 2;
    // Mean gradient energy drops a lot during the spin, hardly at walking speed.
    let energy = |image: &image::GrayImage| {
        let (w, h) = image.dimensions();
        let mut sum = 0.0;
        for y in 0..h {
            for x in 1..w {
                let d = f64::from(image.get_pixel(x, y).0[0])
                    - f64::from(image.get_pixel(x - 1, y).0[0]);
                sum += d * d;
            }
        }
        sum / f64::from(w * h)
    };
    let spin_ratio = energy(&blurred.render(middle)) / energy(&sharp.render(middle));
    let walk_ratio = energy(&blurred.render(10)) / energy(&sharp.render(10));
    assert!(
        spin_ratio < 0.25,
        "spin blur keeps {spin_ratio:.2} of the gradient energy"
    );
    assert!(walk_ratio > 0.6, "walking blur keeps only {walk_ratio:.2}");
}

#[test]
fn writes_the_tum_layout() {
    let s = sequence("warehouse-agents?agent=1&frames=6&distortion=1");
    let dir = tempfile::tempdir().unwrap();
    s.write_tum(dir.path()).unwrap();
    let rgb = std::fs::read_to_string(dir.path().join("rgb.txt")).unwrap();
    let entries: Vec<&str> = rgb.lines().filter(|l| !l.starts_with('#')).collect();
    assert_eq!(entries.len(), 6);
    for (k, line) in entries.iter().enumerate() {
        let (t, file) = line.split_once(' ').unwrap();
        assert!((t.parse::<f64>().unwrap() - s.timestamp(k)).abs() < 1e-6);
        let image = image::open(dir.path().join(file)).unwrap().into_luma8();
        assert_eq!(image.as_raw(), s.render(k).as_raw(), "frame {k}");
    }
    let truth = std::fs::read_to_string(dir.path().join("groundtruth.txt")).unwrap();
    let poses: Vec<Vec<f64>> = truth
        .lines()
        .filter(|l| !l.starts_with('#'))
        .map(|l| l.split_whitespace().map(|v| v.parse().unwrap()).collect())
        .collect();
    assert_eq!(poses.len(), 6);
    for (k, v) in poses.iter().enumerate() {
        let expected = s.world_from_camera(k);
        let translation = Vector3::new(v[1], v[2], v[3]);
        let rotation = UnitQuaternion::from_quaternion(Quaternion::new(v[7], v[4], v[5], v[6]));
        assert!((translation - expected.translation.vector).norm() < 1e-8);
        assert!(rotation.angle_to(&expected.rotation) < 1e-8);
    }
    let calibration = geometry::load_calibration(dir.path().join("camera.yaml")).unwrap();
    assert_eq!(calibration.camera, s.camera());
    assert_eq!(calibration.frame_rate_hz, Some(s.frame_rate_hz()));
    let name = std::fs::read_to_string(dir.path().join("synthetic.txt")).unwrap();
    assert_eq!(
        name.trim(),
        "synthetic:warehouse-agents?frames=6&distortion=1&agent=1"
    );
    assert_eq!(name.trim(), s.name());
}

#[test]
fn write_errors_name_the_path() {
    let s = sequence("warehouse-loop?frames=2");
    let dir = tempfile::tempdir().unwrap();
    let blocker = dir.path().join("file");
    std::fs::write(&blocker, "not a directory").unwrap();
    let err = s.write_tum(&blocker.join("out")).unwrap_err();
    assert!(err.to_string().contains("file"), "{err}");
}

#[test]
fn every_scene_and_trajectory_renders_at_odd_sizes_with_every_option() {
    for scene in synth::SceneKind::ALL {
        for trajectory in synth::TrajectoryKind::ALL {
            let mut spec = SyntheticSpec::new(scene, trajectory);
            spec.width = 33;
            spec.height = 17;
            spec.blur = true;
            spec.distortion = true;
            spec.frames = 150;
            let s = SyntheticSequence::new(&spec).unwrap();
            for k in [0, 75, 149] {
                let image = s.render(k);
                assert_eq!(image.dimensions(), (33, 17));
                assert_eq!(s.render_depth(k).dimensions(), (33, 17));
            }
            assert!((s.camera().cx - 16.0).abs() < 1e-12 && (s.camera().cy - 8.0).abs() < 1e-12);
        }
    }
}
