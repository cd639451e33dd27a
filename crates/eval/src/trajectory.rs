//! Timestamped pose sequences and the TUM trajectory format.
//!
//! TUM format: one pose a line, `timestamp tx ty tz qx qy qz qw`, the pose being
//! `world_from_camera` (the camera's position and orientation in the world). Reading follows
//! evo's `read_tum_trajectory_file` (lines starting with `#` are comments, exactly 8 numbers a
//! line) and is stricter or more lenient where that helps:
//! * any run of spaces or tabs separates fields, and blank lines are skipped (evo needs single
//!   spaces and fails on blank lines);
//! * a field that is not a number, a wrong field count, a non-finite value, or a quaternion whose
//!   norm is not within [`QUATERNION_NORM_TOLERANCE`] of 1 is an error naming file and line;
//! * quaternions within the tolerance are normalised. evo keeps them as read (its `check()` only
//!   reports non-unit ones); translation-part APE does not use them, and its rotation matrices
//!   normalise, so the two agree.
//! * timestamps need not be sorted (evo then matches by linear search; so does [`crate::associate`]).

use std::fmt::Write as _;
use std::path::Path;

use geometry::Sim3;
use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};

use crate::EvalError;

/// How far from 1 a quaternion's norm may be before the line is rejected. Files written with 4
/// decimals are off by at most ~2e-4; anything beyond 1e-2 is not a rounded rotation but a
/// wrong value (e.g. `0 0 0 0`, or columns in the wrong order).
pub const QUATERNION_NORM_TOLERANCE: f64 = 1e-2;

/// A trajectory: `poses[i]` is `world_from_camera` at time `stamps[i]` (seconds, or whatever unit
/// the source uses; ICL-NUIM uses frame indices).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Trajectory {
    pub stamps: Vec<f64>,
    pub poses: Vec<Isometry3<f64>>,
}

impl Trajectory {
    /// A trajectory from parallel vectors, checked with [`Trajectory::validate`].
    pub fn new(stamps: Vec<f64>, poses: Vec<Isometry3<f64>>) -> Result<Self, EvalError> {
        let trajectory = Self { stamps, poses };
        trajectory.validate()?;
        Ok(trajectory)
    }

    /// Checks that `stamps` and `poses` have the same length and hold finite numbers.
    pub fn validate(&self) -> Result<(), EvalError> {
        if self.stamps.len() != self.poses.len() {
            return Err(EvalError::InvalidInput(format!(
                "trajectory has {} stamps but {} poses",
                self.stamps.len(),
                self.poses.len()
            )));
        }
        for (i, (stamp, pose)) in self.stamps.iter().zip(&self.poses).enumerate() {
            let finite = stamp.is_finite()
                && pose.translation.vector.iter().all(|v| v.is_finite())
                && pose.rotation.coords.iter().all(|v| v.is_finite());
            if !finite {
                return Err(EvalError::InvalidInput(format!(
                    "trajectory pose {i} (stamp {stamp}) has a non-finite value"
                )));
            }
        }
        Ok(())
    }

    pub fn push(&mut self, stamp: f64, world_from_camera: Isometry3<f64>) {
        self.stamps.push(stamp);
        self.poses.push(world_from_camera);
    }

    pub fn len(&self) -> usize {
        self.poses.len()
    }

    pub fn is_empty(&self) -> bool {
        self.poses.is_empty()
    }

    /// Camera centres in the world frame.
    pub fn positions(&self) -> Vec<Vector3<f64>> {
        self.poses.iter().map(|p| p.translation.vector).collect()
    }

    /// Sum of distances between consecutive positions (metres if the poses are metric).
    pub fn path_length(&self) -> f64 {
        self.poses
            .windows(2)
            .map(|w| (w[1].translation.vector - w[0].translation.vector).norm())
            .sum()
    }

    /// The poses seen from another world frame: `world'_from_camera = s · world'_from_world ·
    /// world_from_camera`, i.e. positions map to `s R p + t` and orientations to `R q`. This is
    /// how evo applies an alignment (scale the translations, then left-multiply).
    pub fn transformed(&self, new_world_from_world: &Sim3) -> Trajectory {
        let poses = self
            .poses
            .iter()
            .map(|pose| {
                let position = new_world_from_world.scale
                    * (new_world_from_world.rotation * pose.translation.vector)
                    + new_world_from_world.translation;
                Isometry3::from_parts(
                    Translation3::from(position),
                    new_world_from_world.rotation * pose.rotation,
                )
            })
            .collect();
        Trajectory {
            stamps: self.stamps.clone(),
            poses,
        }
    }

    /// Reads a TUM trajectory file (see the module docs for the accepted syntax).
    pub fn read_tum(path: impl AsRef<Path>) -> Result<Self, EvalError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|source| EvalError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::parse_tum(&text, path)
    }

    /// Parses TUM text; `origin` names the source in error messages.
    pub fn parse_tum(text: &str, origin: &Path) -> Result<Self, EvalError> {
        let text = text.strip_prefix('\u{feff}').unwrap_or(text);
        let mut trajectory = Trajectory::default();
        for (index, line) in text.lines().enumerate() {
            let line_number = index + 1;
            let trimmed = line.trim();
            if trimmed.is_empty() || trimmed.starts_with('#') {
                continue;
            }
            let error = |message: String| EvalError::Parse {
                path: origin.to_path_buf(),
                line: line_number,
                message,
            };
            let fields: Vec<&str> = trimmed.split_whitespace().collect();
            if fields.len() != 8 {
                return Err(error(format!(
                    "expected 8 fields (timestamp tx ty tz qx qy qz qw), found {}",
                    fields.len()
                )));
            }
            const NAMES: [&str; 8] = ["timestamp", "tx", "ty", "tz", "qx", "qy", "qz", "qw"];
            let mut values = [0.0f64; 8];
            for ((value, field), name) in values.iter_mut().zip(&fields).zip(NAMES) {
                *value = field
                    .parse::<f64>()
                    .map_err(|_| error(format!("{name} {field:?} is not a number")))?;
                if !value.is_finite() {
                    return Err(error(format!("{name} is {field}, not a finite number")));
                }
            }
            let [stamp, tx, ty, tz, qx, qy, qz, qw] = values;
            let quaternion = Quaternion::new(qw, qx, qy, qz);
            let norm = quaternion.norm();
            if (norm - 1.0).abs() > QUATERNION_NORM_TOLERANCE {
                return Err(error(format!(
                    "quaternion (qx qy qz qw) = ({qx} {qy} {qz} {qw}) has norm {norm}, not 1 \
                     (tolerance {QUATERNION_NORM_TOLERANCE})"
                )));
            }
            trajectory.push(
                stamp,
                Isometry3::from_parts(
                    Translation3::new(tx, ty, tz),
                    UnitQuaternion::from_quaternion(quaternion),
                ),
            );
        }
        Ok(trajectory)
    }

    /// TUM text with a header comment. Numbers are written in Rust's shortest round-trip form, so
    /// reading the text back gives the same `f64`s (quaternions up to renormalisation, ~1 ulp).
    pub fn to_tum_string(&self) -> String {
        let mut text = String::from("# timestamp tx ty tz qx qy qz qw\n");
        for (stamp, pose) in self.stamps.iter().zip(&self.poses) {
            let t = &pose.translation.vector;
            let q = &pose.rotation.coords; // [x, y, z, w]
            // Writing to a String cannot fail.
            let _ = writeln!(
                text,
                "{stamp} {} {} {} {} {} {} {}",
                t.x, t.y, t.z, q.x, q.y, q.z, q.w
            );
        }
        text
    }

    /// Writes [`Trajectory::to_tum_string`] to `path`, after checking the trajectory is valid.
    pub fn write_tum(&self, path: impl AsRef<Path>) -> Result<(), EvalError> {
        self.validate()?;
        let path = path.as_ref();
        std::fs::write(path, self.to_tum_string()).map_err(|source| EvalError::Io {
            path: path.to_path_buf(),
            source,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::PathBuf;

    fn sample() -> Trajectory {
        let mut trajectory = Trajectory::default();
        for i in 0..20 {
            let t = i as f64 * 0.1 + 1_305_031_102.175_304;
            let rotation = UnitQuaternion::from_euler_angles(0.1 * i as f64, -0.05, 0.3);
            trajectory.push(
                t,
                Isometry3::from_parts(
                    Translation3::new(1.0 / 3.0 * i as f64, -2.5e-7, 1e6 + i as f64),
                    rotation,
                ),
            );
        }
        trajectory
    }

    #[test]
    fn tum_round_trip_is_exact() {
        let trajectory = sample();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("t.tum");
        trajectory.write_tum(&path).unwrap();
        let back = Trajectory::read_tum(&path).unwrap();
        assert_eq!(back.len(), trajectory.len());
        assert_eq!(back.stamps, trajectory.stamps);
        for (a, b) in back.poses.iter().zip(&trajectory.poses) {
            assert_eq!(a.translation, b.translation);
            assert!((a.rotation.coords - b.rotation.coords).amax() < 1e-15);
        }
    }

    #[test]
    fn parses_comments_blank_lines_tabs_and_normalises() {
        let text = "\u{feff}# header\n\n1.0 1 2 3 0 0 0 1.001\n  # indented comment\n2.5\t4 5 6  0 0 0.7071068 0.7071068\n";
        let t = Trajectory::parse_tum(text, Path::new("x.tum")).unwrap();
        assert_eq!(t.stamps, vec![1.0, 2.5]);
        assert_eq!(t.poses[0].translation.vector, Vector3::new(1.0, 2.0, 3.0));
        assert!((t.poses[0].rotation.coords.norm() - 1.0).abs() < 1e-15);
        assert!((t.poses[1].rotation.angle() - std::f64::consts::FRAC_PI_2).abs() < 1e-6);
    }

    fn parse_error(text: &str) -> String {
        let err = Trajectory::parse_tum(text, &PathBuf::from("bad.tum")).unwrap_err();
        assert!(matches!(err, EvalError::Parse { .. }), "{err:?}");
        err.to_string()
    }

    #[test]
    fn malformed_lines_name_file_line_and_field() {
        let good = "0 0 0 0 0 0 0 1\n";
        let msg = parse_error(&format!("{good}1 2 3 4 5 6 7\n"));
        assert!(
            msg.starts_with("bad.tum:2:") && msg.contains("found 7"),
            "{msg}"
        );
        let msg = parse_error(&format!("{good}# c\n1 2 x 4 0 0 0 1\n"));
        assert!(
            msg.starts_with("bad.tum:3:") && msg.contains("ty \"x\""),
            "{msg}"
        );
        let msg = parse_error("1 NaN 0 0 0 0 0 1\n");
        assert!(
            msg.starts_with("bad.tum:1:") && msg.contains("tx is NaN"),
            "{msg}"
        );
        let msg = parse_error("1 0 0 0 0 0 0 0\n");
        assert!(msg.contains("norm 0"), "{msg}");
        let msg = parse_error("1 0 0 0 0 0 0 1 9\n");
        assert!(msg.contains("found 9"), "{msg}");
        let msg = parse_error("1 0 inf 0 0 0 0 1\n");
        assert!(msg.contains("ty is inf"), "{msg}");
    }

    #[test]
    fn missing_file_names_path() {
        let err = Trajectory::read_tum("/nonexistent/dir/gt.tum").unwrap_err();
        assert!(err.to_string().contains("/nonexistent/dir/gt.tum"));
    }

    #[test]
    fn validate_rejects_nan_and_length_mismatch() {
        let mut t = sample();
        t.poses[3].translation.vector.y = f64::NAN;
        assert!(t.validate().unwrap_err().to_string().contains("pose 3"));
        assert!(t.write_tum(std::env::temp_dir().join("never.tum")).is_err());
        let t = Trajectory {
            stamps: vec![0.0],
            poses: vec![],
        };
        assert!(t.validate().is_err());
    }

    #[test]
    fn path_length_and_transform() {
        let mut t = Trajectory::default();
        t.push(0.0, Isometry3::translation(0.0, 0.0, 0.0));
        t.push(1.0, Isometry3::translation(3.0, 4.0, 0.0));
        t.push(2.0, Isometry3::translation(3.0, 4.0, 2.0));
        assert_eq!(t.path_length(), 7.0);
        let s = Sim3::new(
            UnitQuaternion::from_euler_angles(0.0, 0.0, std::f64::consts::FRAC_PI_2),
            Vector3::new(1.0, 0.0, 0.0),
            2.0,
        );
        let moved = t.transformed(&s);
        assert!((moved.path_length() - 14.0).abs() < 1e-12);
        let p = moved.poses[1].translation.vector;
        assert!(
            (p - Vector3::new(1.0 - 8.0, 6.0, 0.0)).norm() < 1e-12,
            "{p}"
        );
    }
}
