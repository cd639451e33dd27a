//! Calibration files.
//!
//! Three spellings of the same pinhole + radial-tangential camera are read:
//! * ORB-SLAM3 settings files (`%YAML:1.0`): `Camera1.fx` … `Camera1.k3` (v1.0 layout) or
//!   `Camera.fx` … (the older layout), with `Camera.width` / `Camera.height`. Only the
//!   `PinHole` camera type is supported; `KannalaBrandt8` is refused by name.
//! * Our own flat YAML: `width height fx fy cx cy` and optionally `k1 k2 p1 p2 k3 fps`.
//! * The same keys in TOML (`.toml`), at the top level or under `[camera]`.
//!
//! OpenCV-style YAML (`%YAML:1.0` directive, `!!opencv-matrix` tags) is rejected by YAML 1.2
//! parsers, so the YAML forms are read by a small line parser of top-level `key: value` scalars:
//! that is all a pinhole calibration needs, and it lets errors name the line.

use std::collections::HashMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use crate::camera::{Distortion, PinholeCamera};

/// Errors from reading or validating a calibration.
#[derive(Debug, thiserror::Error)]
pub enum CalibrationError {
    /// The file could not be read.
    #[error("cannot read calibration {path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A required field is absent.
    #[error("calibration {path}: missing field `{field}`")]
    Missing { path: PathBuf, field: String },
    /// A field's value is not a number (or not the expected type).
    #[error("calibration {path}:{line}: field `{field}` has value `{value}`, expected a number")]
    NotANumber {
        path: PathBuf,
        line: usize,
        field: String,
        value: String,
    },
    /// The file is not valid TOML.
    #[error("calibration {path}: invalid TOML: {message}")]
    Toml { path: PathBuf, message: String },
    /// The camera model is one we do not implement.
    #[error("calibration {path}: unsupported camera type `{camera_type}` (only PinHole)")]
    UnsupportedModel { path: PathBuf, camera_type: String },
    /// A value no real camera has (zero size, focal length ≤ 0, principal point off the image).
    #[error("calibration field `{field}` = {value} is absurd: {why}")]
    Absurd {
        field: String,
        value: f64,
        why: &'static str,
    },
    /// An absurd value found in a file.
    #[error("calibration {path}: {source}")]
    InFile {
        path: PathBuf,
        #[source]
        source: Box<CalibrationError>,
    },
}

/// A camera read from a file, plus the frame rate when the file states one.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Calibration {
    pub camera: PinholeCamera,
    pub frame_rate_hz: Option<f64>,
}

/// Reads a calibration file; the format is chosen by extension (`.toml`) or content.
pub fn load_calibration(path: impl AsRef<Path>) -> Result<Calibration, CalibrationError> {
    let path = path.as_ref();
    let text = std::fs::read_to_string(path).map_err(|source| CalibrationError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let is_toml = path
        .extension()
        .is_some_and(|ext| ext.eq_ignore_ascii_case("toml"));
    if is_toml {
        parse_toml(&text, path)
    } else {
        parse_yaml(&text, path)
    }
}

/// Parses the YAML spellings (ORB-SLAM3 or flat); `origin` names the source in errors.
pub fn parse_yaml(text: &str, origin: &Path) -> Result<Calibration, CalibrationError> {
    let fields = FlatFields::from_yaml(text);
    let prefix = if fields.has_prefix("Camera1.") {
        "Camera1."
    } else if fields.has_prefix("Camera.") {
        "Camera."
    } else {
        ""
    };
    if let Some((_, camera_type)) = fields.get("Camera.type") {
        let camera_type = camera_type.trim_matches(['"', '\'']);
        if !camera_type.eq_ignore_ascii_case("pinhole") {
            return Err(CalibrationError::UnsupportedModel {
                path: origin.to_path_buf(),
                camera_type: camera_type.to_string(),
            });
        }
    }
    // ORB-SLAM3 keeps the image size under `Camera.` even when intrinsics are under `Camera1.`.
    let size_prefix = if prefix.is_empty() { "" } else { "Camera." };
    fields.build(origin, prefix, size_prefix)
}

/// Parses our TOML spelling; `origin` names the source in errors.
pub fn parse_toml(text: &str, origin: &Path) -> Result<Calibration, CalibrationError> {
    let table: toml::Table = text
        .parse()
        .map_err(|e: toml::de::Error| CalibrationError::Toml {
            path: origin.to_path_buf(),
            message: e.to_string(),
        })?;
    let table = match table.get("camera") {
        Some(toml::Value::Table(inner)) => inner.clone(),
        _ => table,
    };
    let mut fields = FlatFields::default();
    for (key, value) in &table {
        let text = match value {
            toml::Value::Integer(i) => i.to_string(),
            toml::Value::Float(f) => f.to_string(),
            other => other.to_string(),
        };
        fields.values.insert(key.clone(), (0, text));
    }
    fields.build(origin, "", "")
}

/// Writes a camera in our TOML spelling.
pub fn to_toml(calibration: &Calibration) -> String {
    let c = &calibration.camera;
    let d = &c.distortion;
    let mut out = String::from("# edgeslam2 calibration: pinhole + radial-tangential distortion\n");
    let _ = writeln!(out, "width = {}\nheight = {}", c.width, c.height);
    for (key, value) in [
        ("fx", c.fx),
        ("fy", c.fy),
        ("cx", c.cx),
        ("cy", c.cy),
        ("k1", d.k1),
        ("k2", d.k2),
        ("p1", d.p1),
        ("p2", d.p2),
        ("k3", d.k3),
    ] {
        // `{:?}` prints the shortest string that round-trips the f64, always with a '.'.
        let _ = writeln!(out, "{key} = {value:?}");
    }
    if let Some(rate) = calibration.frame_rate_hz {
        let _ = writeln!(out, "fps = {rate:?}");
    }
    out
}

/// Writes a camera in our flat YAML spelling (what the synthetic generator puts beside images).
pub fn to_yaml(calibration: &Calibration) -> String {
    to_toml(calibration).replace(" = ", ": ")
}

/// Top-level scalar fields with the line they came from (0 when not from a line-based file).
#[derive(Default)]
struct FlatFields {
    values: HashMap<String, (usize, String)>,
}

impl FlatFields {
    fn from_yaml(text: &str) -> Self {
        let mut values = HashMap::new();
        for (index, raw) in text.lines().enumerate() {
            // Only unindented lines are top-level keys; nested blocks (opencv-matrix) are skipped.
            if raw.starts_with([' ', '\t', '%', '#', '-']) {
                continue;
            }
            let line = strip_comment(raw);
            let Some((key, value)) = line.split_once(':') else {
                continue;
            };
            let value = value.trim();
            if value.is_empty() {
                continue;
            }
            values.insert(key.trim().to_string(), (index + 1, value.to_string()));
        }
        Self { values }
    }

    fn has_prefix(&self, prefix: &str) -> bool {
        self.values
            .keys()
            .any(|k| k.starts_with(prefix) && k[prefix.len()..].starts_with('f'))
    }

    fn get(&self, key: &str) -> Option<&(usize, String)> {
        self.values.get(key)
    }

    fn number(&self, origin: &Path, key: &str) -> Result<Option<f64>, CalibrationError> {
        let Some((line, text)) = self.values.get(key) else {
            return Ok(None);
        };
        let cleaned = text.trim_matches(['"', '\'']);
        cleaned
            .parse::<f64>()
            .map(Some)
            .map_err(|_| CalibrationError::NotANumber {
                path: origin.to_path_buf(),
                line: *line,
                field: key.to_string(),
                value: text.clone(),
            })
    }

    fn required(&self, origin: &Path, key: &str) -> Result<f64, CalibrationError> {
        self.number(origin, key)?
            .ok_or_else(|| CalibrationError::Missing {
                path: origin.to_path_buf(),
                field: key.to_string(),
            })
    }

    fn size(&self, origin: &Path, key: &str) -> Result<u32, CalibrationError> {
        let value = self.required(origin, key)?;
        if value.fract() != 0.0 || !(0.0..=f64::from(u32::MAX)).contains(&value) {
            let line = self.values.get(key).map_or(0, |(line, _)| *line);
            return Err(CalibrationError::NotANumber {
                path: origin.to_path_buf(),
                line,
                field: key.to_string(),
                value: value.to_string(),
            });
        }
        Ok(value as u32)
    }

    fn build(
        &self,
        origin: &Path,
        prefix: &str,
        size_prefix: &str,
    ) -> Result<Calibration, CalibrationError> {
        let key = |name: &str| format!("{prefix}{name}");
        let optional = |name: &str| -> Result<f64, CalibrationError> {
            Ok(self.number(origin, &key(name))?.unwrap_or(0.0))
        };
        let width = self.size(origin, &format!("{size_prefix}width"))?;
        let height = self.size(origin, &format!("{size_prefix}height"))?;
        let fx = self.required(origin, &key("fx"))?;
        let fy = self.required(origin, &key("fy"))?;
        let cx = self.required(origin, &key("cx"))?;
        let cy = self.required(origin, &key("cy"))?;
        let distortion = Distortion {
            k1: optional("k1")?,
            k2: optional("k2")?,
            p1: optional("p1")?,
            p2: optional("p2")?,
            k3: optional("k3")?,
        };
        let frame_rate_hz = self.number(origin, &format!("{size_prefix}fps"))?;
        let camera =
            PinholeCamera::new(width, height, fx, fy, cx, cy, distortion).map_err(|source| {
                CalibrationError::InFile {
                    path: origin.to_path_buf(),
                    source: Box::new(source),
                }
            })?;
        if let Some(rate) = frame_rate_hz
            && !(rate.is_finite() && rate > 0.0)
        {
            return Err(CalibrationError::InFile {
                path: origin.to_path_buf(),
                source: Box::new(CalibrationError::Absurd {
                    field: format!("{size_prefix}fps"),
                    value: rate,
                    why: "frame rate must be finite and > 0",
                }),
            });
        }
        Ok(Calibration {
            camera,
            frame_rate_hz,
        })
    }
}

fn strip_comment(line: &str) -> &str {
    // A '#' starts a comment unless it is inside quotes.
    let mut in_quotes = None;
    for (i, ch) in line.char_indices() {
        match (ch, in_quotes) {
            ('"' | '\'', None) => in_quotes = Some(ch),
            (c, Some(q)) if c == q => in_quotes = None,
            ('#', None) => return &line[..i],
            _ => {}
        }
    }
    line
}

#[cfg(test)]
mod tests {
    use super::*;

    const ORBSLAM3_V1: &str = r#"%YAML:1.0
File.version: "1.0"
Camera.type: "PinHole"
Camera1.fx: 458.654
Camera1.fy: 457.296
Camera1.cx: 367.215
Camera1.cy: 248.375
Camera1.k1: -0.28340811
Camera1.k2: 0.07395907
Camera1.p1: 0.00019359
Camera1.p2: 1.76187114e-05
Camera.width: 752
Camera.height: 480
Camera.fps: 20
Tbc: !!opencv-matrix
   rows: 4
   cols: 4
   dt: f
   data: [1,0,0,0, 0,1,0,0, 0,0,1,0, 0,0,0,1]
ORBextractor.nFeatures: 1000 # features per image
"#;

    fn origin() -> &'static Path {
        Path::new("test.yaml")
    }

    #[test]
    fn reads_orbslam3_v1_layout() {
        let calibration = parse_yaml(ORBSLAM3_V1, origin()).unwrap();
        let c = calibration.camera;
        assert_eq!((c.width, c.height), (752, 480));
        assert_eq!(c.fx, 458.654);
        assert_eq!(c.distortion.k1, -0.28340811);
        assert_eq!(c.distortion.k3, 0.0);
        assert_eq!(calibration.frame_rate_hz, Some(20.0));
    }

    #[test]
    fn reads_orbslam3_old_layout() {
        let text = ORBSLAM3_V1.replace("Camera1.", "Camera.");
        let c = parse_yaml(&text, origin()).unwrap().camera;
        assert_eq!(c.cy, 248.375);
        assert_eq!(c.distortion.p2, 1.76187114e-05);
    }

    #[test]
    fn reads_flat_yaml_and_toml_round_trip() {
        let text = "width: 640\nheight: 480\nfx: 481.2\nfy: 480\ncx: 319.5\ncy: 239.5\nk1: 0.1\n";
        let calibration = parse_yaml(text, origin()).unwrap();
        assert_eq!(calibration.camera.fy, 480.0);
        let toml_text = to_toml(&calibration);
        let back = parse_toml(&toml_text, Path::new("x.toml")).unwrap();
        assert_eq!(back, calibration);
        let back = parse_yaml(&to_yaml(&calibration), origin()).unwrap();
        assert_eq!(back, calibration);
    }

    #[test]
    fn toml_under_camera_table() {
        let text =
            "[camera]\nwidth = 640\nheight = 480\nfx = 500.0\nfy = 500\ncx = 320.0\ncy = 240.0\n";
        let c = parse_toml(text, Path::new("c.toml")).unwrap().camera;
        assert_eq!(c.fx, 500.0);
    }

    #[test]
    fn missing_field_is_named() {
        let text = ORBSLAM3_V1.replace("Camera1.cy: 248.375\n", "");
        let err = parse_yaml(&text, origin()).unwrap_err();
        assert!(matches!(&err, CalibrationError::Missing { field, .. } if field == "Camera1.cy"));
        assert!(err.to_string().contains("Camera1.cy"), "{err}");
    }

    #[test]
    fn non_number_names_field_and_line() {
        let text = ORBSLAM3_V1.replace("Camera1.fy: 457.296", "Camera1.fy: abc");
        let err = parse_yaml(&text, origin()).unwrap_err();
        let message = err.to_string();
        assert!(
            message.contains("Camera1.fy") && message.contains(":5:"),
            "{message}"
        );
    }

    #[test]
    fn absurd_values_are_refused() {
        let text = ORBSLAM3_V1.replace("Camera1.fx: 458.654", "Camera1.fx: -458.654");
        let err = parse_yaml(&text, origin()).unwrap_err();
        assert!(err.to_string().contains("fx"), "{err}");
        let text = ORBSLAM3_V1.replace("Camera.width: 752", "Camera.width: 0");
        let err = parse_yaml(&text, origin()).unwrap_err();
        assert!(err.to_string().contains("width"), "{err}");
        let text = ORBSLAM3_V1.replace("Camera.width: 752", "Camera.width: 75.2");
        assert!(parse_yaml(&text, origin()).is_err());
    }

    #[test]
    fn fisheye_is_refused_by_name() {
        let text = ORBSLAM3_V1.replace("\"PinHole\"", "\"KannalaBrandt8\"");
        let err = parse_yaml(&text, origin()).unwrap_err();
        assert!(err.to_string().contains("KannalaBrandt8"), "{err}");
    }

    #[test]
    fn missing_file_names_the_path() {
        let err = load_calibration("/nonexistent/calib.yaml").unwrap_err();
        assert!(err.to_string().contains("/nonexistent/calib.yaml"), "{err}");
    }

    #[test]
    fn reads_the_real_icl_nuim_camera_file() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../../shared/datasets/icl-nuim-livingroom-kt3-noisy-first200/camera.yaml");
        if !path.exists() {
            eprintln!(
                "skipping: {} not found (../shared/datasets absent)",
                path.display()
            );
            return;
        }
        let calibration = load_calibration(&path).unwrap();
        assert_eq!(calibration.camera.fx, 481.2);
        assert_eq!(calibration.camera.fy, 480.0);
        assert_eq!(calibration.frame_rate_hz, Some(30.0));
    }
}
