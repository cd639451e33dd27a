//! Dumped local-BA windows: a text format local mapping can write before a BA call, so the
//! `local_window` benchmark (and regression tests) can replay real windows.
//!
//! ```text
//! # comments and blank lines are ignored
//! ba_window 1
//! cameras <N>
//! camera <i> <fixed 0|1> <width> <height> <fx> <fy> <cx> <cy> <tx> <ty> <tz> <qw> <qx> <qy> <qz>
//! points <M>
//! point <j> <fixed 0|1> <x> <y> <z>
//! observations <K>
//! obs <camera> <point> <u> <v> <information>
//! ```
//!
//! Poses are `camera_from_world` (translation, then unit quaternion w x y z); observations are
//! undistorted pixels; indices run 0.. in order. Numbers are written with Rust's shortest
//! round-trip formatting, so a window reads back bit for bit.

use std::fmt::Write as _;
use std::path::Path;

use geometry::PinholeCamera;
use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector2, Vector3};

use crate::camera::PoseCamera;
use crate::error::BaError;
use crate::problem::PoseProblem;

const MAGIC: &str = "ba_window";
const VERSION: &str = "1";
/// A stored quaternion must have unit norm to this tolerance (it is renormalised on reading);
/// 1e-9 is far above the rounding of 17 printed digits and far below any real corruption.
const QUATERNION_NORM_TOLERANCE: f64 = 1e-9;

/// Writes a window to a string.
pub fn format_window(problem: &PoseProblem) -> String {
    let mut out = String::new();
    let _ = writeln!(out, "# edgeslam2 local-BA window");
    let _ = writeln!(out, "{MAGIC} {VERSION}");
    let _ = writeln!(out, "cameras {}", problem.cameras().len());
    for (i, c) in problem.cameras().iter().enumerate() {
        let k = &c.intrinsics;
        let t = &c.camera_from_world.translation.vector;
        let q = c.camera_from_world.rotation.quaternion();
        let _ = writeln!(
            out,
            "camera {i} {} {} {} {} {} {} {} {} {} {} {} {} {} {}",
            u8::from(problem.is_camera_fixed(i)),
            k.width,
            k.height,
            k.fx,
            k.fy,
            k.cx,
            k.cy,
            t.x,
            t.y,
            t.z,
            q.w,
            q.i,
            q.j,
            q.k
        );
    }
    let _ = writeln!(out, "points {}", problem.points().len());
    for (j, p) in problem.points().iter().enumerate() {
        let _ = writeln!(
            out,
            "point {j} {} {} {} {}",
            u8::from(problem.is_point_fixed(j)),
            p.x,
            p.y,
            p.z
        );
    }
    let _ = writeln!(out, "observations {}", problem.observations().len());
    for o in problem.observations() {
        let _ = writeln!(
            out,
            "obs {} {} {} {} {}",
            o.camera, o.point, o.measurement.x, o.measurement.y, o.information
        );
    }
    out
}

/// Writes a window file.
pub fn write_window(problem: &PoseProblem, path: impl AsRef<Path>) -> Result<(), BaError> {
    let path = path.as_ref();
    std::fs::write(path, format_window(problem)).map_err(|source| BaError::Io {
        path: path.to_path_buf(),
        source,
    })
}

/// Reads a window file.
pub fn read_window(path: impl AsRef<Path>) -> Result<PoseProblem, BaError> {
    let path = path.as_ref();
    let text = std::fs::read_to_string(path).map_err(|source| BaError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    parse_window(&text, path)
}

/// Parses a window; `path` only names the source in errors.
pub fn parse_window(text: &str, path: impl AsRef<Path>) -> Result<PoseProblem, BaError> {
    let path = path.as_ref();
    let mut lines = text
        .lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l.trim()))
        .filter(|(_, l)| !l.is_empty() && !l.starts_with('#'));
    let mut last_line = 0;
    let error = |line: usize, message: String| BaError::Parse {
        path: path.to_path_buf(),
        line,
        message,
    };
    let mut next = |what: &str| -> Result<(usize, Vec<&str>), BaError> {
        match lines.next() {
            Some((n, l)) => {
                last_line = n;
                Ok((n, l.split_whitespace().collect()))
            }
            None => Err(BaError::Parse {
                path: path.to_path_buf(),
                line: last_line,
                message: format!("file ends where {what} was expected"),
            }),
        }
    };

    let (n, fields) = next("the `ba_window 1` header")?;
    if fields != [MAGIC, VERSION] {
        return Err(error(
            n,
            format!("expected `{MAGIC} {VERSION}`, found `{}`", fields.join(" ")),
        ));
    }
    let count = |n: usize, fields: &[&str], keyword: &str| -> Result<usize, BaError> {
        if fields.len() != 2 || fields[0] != keyword {
            return Err(error(n, format!("expected `{keyword} <count>`")));
        }
        fields[1].parse().map_err(|_| {
            error(
                n,
                format!("{keyword} count `{}` is not an integer", fields[1]),
            )
        })
    };
    let record = |n: usize, fields: &[&str], keyword: &str, len: usize, index: Option<usize>| {
        if fields.first() != Some(&keyword) || fields.len() != len {
            return Err(error(
                n,
                format!("expected a `{keyword}` record of {} fields", len - 1),
            ));
        }
        if let Some(index) = index
            && fields[1] != index.to_string()
        {
            return Err(error(
                n,
                format!(
                    "{keyword} index `{}` out of order (expected {index})",
                    fields[1]
                ),
            ));
        }
        Ok(())
    };
    let float = |n: usize, s: &str, what: &str| -> Result<f64, BaError> {
        s.parse::<f64>()
            .ok()
            .filter(|v| v.is_finite())
            .ok_or_else(|| error(n, format!("{what} `{s}` is not a finite number")))
    };
    let integer = |n: usize, s: &str, what: &str| -> Result<usize, BaError> {
        s.parse::<usize>()
            .map_err(|_| error(n, format!("{what} `{s}` is not a non-negative integer")))
    };
    let flag = |n: usize, s: &str| -> Result<bool, BaError> {
        match s {
            "0" => Ok(false),
            "1" => Ok(true),
            _ => Err(error(n, format!("fixed flag `{s}` must be 0 or 1"))),
        }
    };

    let mut problem = PoseProblem::new();
    let (n, fields) = next("`cameras <count>`")?;
    let n_cameras = count(n, &fields, "cameras")?;
    for i in 0..n_cameras {
        let (n, f) = next("a `camera` record")?;
        record(n, &f, "camera", 16, Some(i))?;
        let fixed = flag(n, f[2])?;
        let width = integer(n, f[3], "width")? as u32;
        let height = integer(n, f[4], "height")? as u32;
        let mut v = [0.0; 11];
        for (k, value) in v.iter_mut().enumerate() {
            *value = float(n, f[5 + k], "camera parameter")?;
        }
        let intrinsics = PinholeCamera::ideal(width, height, v[0], v[1], v[2], v[3])
            .map_err(|e| error(n, format!("camera {i}: {e}")))?;
        let q = Quaternion::new(v[7], v[8], v[9], v[10]);
        if (q.norm() - 1.0).abs() > QUATERNION_NORM_TOLERANCE {
            return Err(error(
                n,
                format!("camera {i}: quaternion norm {} is not 1", q.norm()),
            ));
        }
        // Keep a quaternion that is unit to rounding as it is, so a written window reads back
        // bit for bit; renormalise anything else.
        let rotation = if (q.norm() - 1.0).abs() <= 4.0 * f64::EPSILON {
            UnitQuaternion::new_unchecked(q)
        } else {
            UnitQuaternion::from_quaternion(q)
        };
        let pose = Isometry3::from_parts(Translation3::new(v[4], v[5], v[6]), rotation);
        problem.add_camera(PoseCamera::new(pose, intrinsics), fixed);
    }
    let (n, fields) = next("`points <count>`")?;
    let n_points = count(n, &fields, "points")?;
    for j in 0..n_points {
        let (n, f) = next("a `point` record")?;
        record(n, &f, "point", 6, Some(j))?;
        let fixed = flag(n, f[2])?;
        let p = Vector3::new(
            float(n, f[3], "x")?,
            float(n, f[4], "y")?,
            float(n, f[5], "z")?,
        );
        problem.add_point(p, fixed);
    }
    let (n, fields) = next("`observations <count>`")?;
    let n_observations = count(n, &fields, "observations")?;
    for _ in 0..n_observations {
        let (n, f) = next("an `obs` record")?;
        record(n, &f, "obs", 6, None)?;
        let camera = integer(n, f[1], "camera index")?;
        let point = integer(n, f[2], "point index")?;
        let measurement = Vector2::new(float(n, f[3], "u")?, float(n, f[4], "v")?);
        let information = float(n, f[5], "information")?;
        problem
            .add_observation(camera, point, measurement, information)
            .map_err(|e| error(n, e.to_string()))?;
    }
    if let Some((n, _)) = lines.next() {
        return Err(error(
            n,
            "unexpected data after the last observation".into(),
        ));
    }
    Ok(problem)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synthetic::{WindowConfig, local_window};

    #[test]
    fn windows_round_trip_exactly() {
        let config = WindowConfig {
            local_keyframes: 4,
            fixed_keyframes: 2,
            points_per_keyframe: 10,
            ..WindowConfig::default()
        };
        let window = local_window(&config, 3).unwrap();
        let text = format_window(&window.problem);
        let back = parse_window(&text, "window.txt").unwrap();
        assert_eq!(back.cameras(), window.problem.cameras());
        assert_eq!(back.points(), window.problem.points());
        assert_eq!(back.observations(), window.problem.observations());
        for i in 0..back.cameras().len() {
            assert_eq!(back.is_camera_fixed(i), window.problem.is_camera_fixed(i));
        }
        assert_eq!(format_window(&back), text);

        let dir = std::env::temp_dir().join(format!("ba-window-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("w.txt");
        write_window(&window.problem, &file).unwrap();
        assert_eq!(
            read_window(&file).unwrap().observations().len(),
            back.observations().len()
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn errors_name_the_line() {
        let good = "ba_window 1\ncameras 1\n\
            camera 0 1 640 480 500 500 320 240 0 0 0 1 0 0 0\n\
            points 1\npoint 0 0 0 0 5\nobservations 1\nobs 0 0 320 240 1\n";
        assert!(parse_window(good, "w").is_ok());
        let cases = [
            (
                good.replace("ba_window 1", "ba_window 2"),
                1,
                "expected `ba_window 1`",
            ),
            (good.replace("1 0 0 0\n", "2 0 0 0\n"), 3, "quaternion norm"),
            (good.replace("obs 0 0", "obs 3 0"), 7, "camera 3"),
            (
                good.replace("point 0 0 0 0 5", "point 0 0 0 nan 5"),
                5,
                "`nan`",
            ),
            (
                good.replace("point 0 0 0", "point 1 0 0"),
                5,
                "out of order",
            ),
            (good.replace("\nobs 0 0 320 240 1\n", "\n"), 6, "file ends"),
            (
                good.replace("obs 0 0 320 240 1", "obs 0 0 320 240 -1"),
                7,
                "information",
            ),
        ];
        for (text, line, needle) in cases {
            match parse_window(&text, "w") {
                Err(BaError::Parse {
                    line: got, message, ..
                }) => {
                    assert_eq!(got, line, "{message}");
                    assert!(message.contains(needle), "{message} lacks {needle}");
                }
                other => panic!("expected a parse error for {needle}, got {other:?}"),
            }
        }
    }
}
