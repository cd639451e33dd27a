//! Reading "Bundle Adjustment in the Large" problem files.
//!
//! Layout: a header `num_cameras num_points num_observations`, then one
//! `camera_index point_index x y` line per observation, then 9 numbers per camera
//! ([`BalCamera`]), then 3 per point. The numbers after the observations may be split over lines
//! in any way (the published files put one per line).

use std::path::{Path, PathBuf};

use nalgebra::{SVector, Vector2, Vector3};

use crate::camera::BalCamera;
use crate::error::BaError;
use crate::problem::BalProblem;

/// Reads a BAL file.
pub fn load_bal(path: impl AsRef<Path>) -> Result<BalProblem, BaError> {
    let path = path.as_ref();
    let text = std::fs::read_to_string(path).map_err(|source| BaError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    parse_bal(&text, path)
}

/// Parses the text of a BAL file; `path` only names the file in errors.
pub fn parse_bal(text: &str, path: impl AsRef<Path>) -> Result<BalProblem, BaError> {
    let path = path.as_ref().to_path_buf();
    let mut tokens = Tokens::new(text, path.clone());
    let (header_line, header) = tokens.line()?.ok_or_else(|| BaError::Parse {
        path: path.clone(),
        line: 1,
        message: "empty file: expected the header `num_cameras num_points num_observations`".into(),
    })?;
    if header.len() != 3 {
        return Err(tokens.error(
            header_line,
            format!(
                "header must be `num_cameras num_points num_observations`, found {} fields",
                header.len()
            ),
        ));
    }
    let count = |k: usize, name: &str| -> Result<usize, BaError> {
        header[k].parse::<usize>().map_err(|_| BaError::Parse {
            path: path.clone(),
            line: header_line,
            message: format!("{name} `{}` is not a non-negative integer", header[k]),
        })
    };
    let n_cameras = count(0, "num_cameras")?;
    let n_points = count(1, "num_points")?;
    let n_observations = count(2, "num_observations")?;

    let mut observations = Vec::with_capacity(n_observations);
    for k in 0..n_observations {
        let (line, fields) = tokens.line()?.ok_or_else(|| {
            tokens.error(
                tokens.last_line,
                format!("file ends after {k} of {n_observations} observations"),
            )
        })?;
        if fields.len() != 4 {
            return Err(tokens.error(
                line,
                format!(
                    "observation must be `camera_index point_index x y`, found {} fields",
                    fields.len()
                ),
            ));
        }
        let index = |s: &str, name: &str, limit: usize| -> Result<usize, BaError> {
            let value = s.parse::<usize>().map_err(|_| BaError::Parse {
                path: path.clone(),
                line,
                message: format!("{name} `{s}` is not a non-negative integer"),
            })?;
            if value >= limit {
                return Err(BaError::Parse {
                    path: path.clone(),
                    line,
                    message: format!("{name} {value} is out of range (the header says {limit})"),
                });
            }
            Ok(value)
        };
        let camera = index(fields[0], "camera_index", n_cameras)?;
        let point = index(fields[1], "point_index", n_points)?;
        let x = parse_float(fields[2], "x", line, &path)?;
        let y = parse_float(fields[3], "y", line, &path)?;
        observations.push((camera, point, Vector2::new(x, y)));
    }

    let mut problem = BalProblem::new();
    for c in 0..n_cameras {
        let mut parameters = SVector::<f64, 9>::zeros();
        for (k, value) in parameters.iter_mut().enumerate() {
            *value = tokens.number(|| format!("parameter {k} of camera {c}"))?;
        }
        problem.add_camera(BalCamera::new(parameters), false);
    }
    for p in 0..n_points {
        let mut point = Vector3::zeros();
        for (k, value) in point.iter_mut().enumerate() {
            *value = tokens.number(|| format!("coordinate {k} of point {p}"))?;
        }
        problem.add_point(point, false);
    }
    if let Some((line, _)) = tokens.line()? {
        return Err(tokens.error(line, "unexpected data after the last point".to_string()));
    }
    for (camera, point, measurement) in observations {
        problem.add_observation(camera, point, measurement, 1.0)?;
    }
    Ok(problem)
}

fn parse_float(s: &str, what: &str, line: usize, path: &Path) -> Result<f64, BaError> {
    match s.parse::<f64>() {
        Ok(v) if v.is_finite() => Ok(v),
        _ => Err(BaError::Parse {
            path: path.to_path_buf(),
            line,
            message: format!("{what} `{s}` is not a finite number"),
        }),
    }
}

/// Whitespace-separated fields with their line numbers (1-based); blank lines are skipped.
struct Tokens<'a> {
    lines: std::iter::Enumerate<std::str::Lines<'a>>,
    pending: Vec<&'a str>,
    pending_line: usize,
    last_line: usize,
    path: PathBuf,
}

impl<'a> Tokens<'a> {
    fn new(text: &'a str, path: PathBuf) -> Self {
        Self {
            lines: text.lines().enumerate(),
            pending: Vec::new(),
            pending_line: 0,
            last_line: 0,
            path,
        }
    }

    fn error(&self, line: usize, message: String) -> BaError {
        BaError::Parse {
            path: self.path.clone(),
            line,
            message,
        }
    }

    /// The next non-blank line's fields (only valid where a whole line is expected).
    fn line(&mut self) -> Result<Option<(usize, Vec<&'a str>)>, BaError> {
        if !self.pending.is_empty() {
            return Err(self.error(
                self.pending_line,
                "a line is split where a record must be whole".into(),
            ));
        }
        for (index, text) in self.lines.by_ref() {
            self.last_line = index + 1;
            let fields: Vec<&str> = text.split_whitespace().collect();
            if !fields.is_empty() {
                return Ok(Some((index + 1, fields)));
            }
        }
        Ok(None)
    }

    /// The next number, across line breaks.
    fn number(&mut self, what: impl Fn() -> String) -> Result<f64, BaError> {
        while self.pending.is_empty() {
            let Some((index, text)) = self.lines.next() else {
                return Err(self.error(self.last_line, format!("file ends before {}", what())));
            };
            self.last_line = index + 1;
            self.pending_line = index + 1;
            self.pending = text.split_whitespace().rev().collect();
        }
        let token = self.pending.pop().unwrap_or_default();
        parse_float(token, &what(), self.pending_line, &self.path)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::CameraBlock;

    const TINY: &str = "2 3 4
0 0  -1.0e+01 2.5e+00
1 0  3.0 4.0
1 2  5.5 -6.5
0 1  0.0 1.0
0.01
-0.02
0.03
0.1 0.2 0.3
500.0
-1e-7
2e-13
0 0 0 0 0 0 400 0 0
1.0
2.0
-10.0
3 4 -5
-1 -2 -8
";

    #[test]
    fn loads_a_tiny_file() {
        let problem = parse_bal(TINY, "tiny.txt").unwrap();
        assert_eq!(problem.cameras().len(), 2);
        assert_eq!(problem.points().len(), 3);
        assert_eq!(problem.observations().len(), 4);
        let camera = problem.camera(0).unwrap();
        assert_eq!(camera.angle_axis(), Vector3::new(0.01, -0.02, 0.03));
        assert_eq!(camera.translation(), Vector3::new(0.1, 0.2, 0.3));
        assert_eq!(camera.focal(), 500.0);
        assert_eq!(camera.radial(), (-1e-7, 2e-13));
        assert_eq!(problem.camera(1).unwrap().focal(), 400.0);
        assert_eq!(problem.point(0), Some(&Vector3::new(1.0, 2.0, -10.0)));
        assert_eq!(problem.point(2), Some(&Vector3::new(-1.0, -2.0, -8.0)));
        let o = problem.observations()[2];
        assert_eq!((o.camera, o.point), (1, 2));
        assert_eq!(o.measurement, Vector2::new(5.5, -6.5));
        // Camera 1 is the identity with f = 400: point 2 projects to 400·(−(−1/−8), −(−2/−8)).
        let projection = BalCamera::project(
            &problem.camera(1).unwrap().prepare(),
            &Vector3::new(-1.0, -2.0, -8.0),
        );
        assert!((projection.predicted - Vector2::new(-50.0, -100.0)).norm() < 1e-12);
    }

    fn error_of(text: &str) -> (usize, String) {
        match parse_bal(text, "bad.txt") {
            Err(BaError::Parse { line, message, .. }) => (line, message),
            other => panic!("expected a parse error, got {other:?}"),
        }
    }

    #[test]
    fn errors_name_the_line() {
        let (line, message) = error_of("2 3\n");
        assert_eq!(line, 1);
        assert!(message.contains("header"), "{message}");

        let bad_observation = TINY.replacen("1 2  5.5 -6.5", "1 2  5.5 abc", 1);
        let (line, message) = error_of(&bad_observation);
        assert_eq!(line, 4);
        assert!(message.contains("`abc`"), "{message}");

        let out_of_range = TINY.replacen("1 2  5.5", "1 7  5.5", 1);
        let (line, message) = error_of(&out_of_range);
        assert_eq!(line, 4);
        assert!(message.contains("point_index 7"), "{message}");

        let bad_camera = TINY.replacen("500.0", "5x0", 1);
        let (line, message) = error_of(&bad_camera);
        assert_eq!(line, 10);
        assert!(message.contains("parameter 6 of camera 0"), "{message}");

        let truncated: String = TINY.lines().take(17).collect::<Vec<_>>().join("\n");
        let (line, message) = error_of(&truncated);
        assert_eq!(line, 17);
        assert!(message.contains("coordinate 0 of point 2"), "{message}");

        let (line, message) = error_of(&format!("{TINY}7\n"));
        assert_eq!(line, 19);
        assert!(message.contains("after the last point"), "{message}");

        let (_, message) = error_of("1 1 2\n0 0 1 2\n");
        assert!(message.contains("after 1 of 2 observations"), "{message}");
    }

    #[test]
    fn missing_file_is_an_io_error_naming_it() {
        let error = load_bal("/nonexistent/problem.txt").unwrap_err();
        assert!(
            error.to_string().contains("/nonexistent/problem.txt"),
            "{error}"
        );
    }
}
