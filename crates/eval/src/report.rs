//! `report.json`: the summary of one run.

use std::path::Path;

use serde::{Deserialize, Deserializer, Serialize};

use crate::{Alignment, BandwidthSummary, EvalError, LatencyStats};

/// Latency figures of the report, milliseconds (the subset of [`LatencyStats`] it keeps).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LatencyMs {
    #[serde(deserialize_with = "nan_if_null")]
    pub mean: f64,
    #[serde(deserialize_with = "nan_if_null")]
    pub p50: f64,
    #[serde(deserialize_with = "nan_if_null")]
    pub p95: f64,
    #[serde(deserialize_with = "nan_if_null")]
    pub p99: f64,
    #[serde(deserialize_with = "nan_if_null")]
    pub max: f64,
}

impl Default for LatencyMs {
    /// No samples: every figure is NaN (written as `null`).
    fn default() -> Self {
        LatencyStats::from_samples(&[]).into()
    }
}

impl From<LatencyStats> for LatencyMs {
    fn from(s: LatencyStats) -> Self {
        Self {
            mean: s.mean,
            p50: s.p50,
            p95: s.p95,
            p99: s.p99,
            max: s.max,
        }
    }
}

/// The run summary written as `report.json`. Field names are part of the interface (scripts
/// read them). Keys this struct does not know are kept in `extra` and written back, so later
/// additions do not get lost by older readers; non-finite numbers are written as `null` and
/// read back as NaN.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Report {
    pub sequence: String,
    pub frames: u64,
    /// Fraction of frames with a tracked pose, in [0, 1].
    #[serde(deserialize_with = "nan_if_null")]
    pub tracked_fraction: f64,
    /// ATE RMSE in metres after `alignment`; `null` when it could not be computed.
    pub ate_rmse_m: Option<f64>,
    pub alignment: Alignment,
    pub latency_ms: LatencyMs,
    pub bandwidth: BandwidthSummary,
    pub keyframes: u64,
    pub map_points: u64,
    #[serde(flatten)]
    pub extra: serde_json::Map<String, serde_json::Value>,
}

impl Report {
    /// An empty report for `sequence`: no frames, unknown ATE, no latency samples.
    pub fn new(sequence: impl Into<String>, alignment: Alignment) -> Self {
        Self {
            sequence: sequence.into(),
            frames: 0,
            tracked_fraction: f64::NAN,
            ate_rmse_m: None,
            alignment,
            latency_ms: LatencyMs::default(),
            bandwidth: BandwidthSummary {
                up_mb_s: f64::NAN,
                down_mb_s: f64::NAN,
                total_mb_s: f64::NAN,
            },
            keyframes: 0,
            map_points: 0,
            extra: serde_json::Map::new(),
        }
    }

    pub fn to_json_string(&self) -> Result<String, serde_json::Error> {
        serde_json::to_string_pretty(self)
    }

    /// Writes pretty-printed JSON with a trailing newline.
    pub fn write_json(&self, path: impl AsRef<Path>) -> Result<(), EvalError> {
        let path = path.as_ref();
        let mut text = self.to_json_string().map_err(|source| EvalError::Json {
            path: path.to_path_buf(),
            source,
        })?;
        text.push('\n');
        std::fs::write(path, text).map_err(|source| EvalError::Io {
            path: path.to_path_buf(),
            source,
        })
    }

    pub fn read_json(path: impl AsRef<Path>) -> Result<Self, EvalError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|source| EvalError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        serde_json::from_str(&text).map_err(|source| EvalError::Json {
            path: path.to_path_buf(),
            source,
        })
    }
}

/// Reads `null` as NaN (serde_json writes non-finite floats as `null`).
pub(crate) fn nan_if_null<'de, D: Deserializer<'de>>(deserializer: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(deserializer)?.unwrap_or(f64::NAN))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> Report {
        let mut report = Report::new("kitti-07", Alignment::Sim3);
        report.frames = 160;
        report.tracked_fraction = 0.975;
        report.ate_rmse_m = Some(1.25);
        report.latency_ms = LatencyStats::from_samples(&[10.0, 12.0, 30.0]).into();
        report.bandwidth = BandwidthSummary {
            up_mb_s: 0.5,
            down_mb_s: 0.25,
            total_mb_s: 0.75,
        };
        report.keyframes = 42;
        report.map_points = 5000;
        report
    }

    #[test]
    fn schema_names_are_exact() {
        let value: serde_json::Value =
            serde_json::from_str(&sample().to_json_string().unwrap()).unwrap();
        let keys: Vec<&str> = value
            .as_object()
            .unwrap()
            .keys()
            .map(|k| k.as_str())
            .collect();
        for key in [
            "sequence",
            "frames",
            "tracked_fraction",
            "ate_rmse_m",
            "alignment",
            "latency_ms",
            "bandwidth",
            "keyframes",
            "map_points",
        ] {
            assert!(keys.contains(&key), "missing {key} in {keys:?}");
        }
        assert_eq!(keys.len(), 9);
        assert_eq!(value["alignment"], "sim3");
        assert_eq!(value["frames"], 160);
        assert_eq!(value["latency_ms"]["p50"], 12.0);
        let latency: Vec<&str> = value["latency_ms"]
            .as_object()
            .unwrap()
            .keys()
            .map(|k| k.as_str())
            .collect();
        assert_eq!(latency.len(), 5);
        for key in ["mean", "p50", "p95", "p99", "max"] {
            assert!(latency.contains(&key));
        }
        assert_eq!(value["bandwidth"]["total_mb_s"], 0.75);
        assert!(value["bandwidth"].get("up_mb_s").is_some());
        assert!(value["bandwidth"].get("down_mb_s").is_some());
    }

    #[test]
    fn round_trip_keeps_extra_fields_and_nulls() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("report.json");
        let mut report = sample();
        report
            .extra
            .insert("rpe_rmse_m".into(), serde_json::json!(0.031));
        report.write_json(&path).unwrap();
        let back = Report::read_json(&path).unwrap();
        assert_eq!(back, report);

        let mut empty = Report::new("x", Alignment::Se3);
        empty.ate_rmse_m = None;
        empty.write_json(&path).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(text.contains("\"ate_rmse_m\": null"), "{text}");
        assert!(text.contains("\"p99\": null"), "{text}");
        let back = Report::read_json(&path).unwrap();
        assert!(back.latency_ms.p99.is_nan() && back.tracked_fraction.is_nan());
        assert_eq!(back.alignment, Alignment::Se3);
    }

    #[test]
    fn bad_json_names_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("broken.json");
        std::fs::write(&path, "{\"sequence\": 3}").unwrap();
        let err = Report::read_json(&path).unwrap_err();
        assert!(err.to_string().contains("broken.json"), "{err}");
    }
}
