//! `--offload-frames dct:Q|jpeg:QUALITY`: the frame-offload baseline of the adaptive-ORB paper.
//! Every frame goes through the codec (encoded, its bytes counted, decoded) before tracking, so
//! tracking sees what an edge server would get if the device sent it frames instead of map
//! updates. The sequence is wrapped, not the pipeline: the tracker is unchanged.
//!
//! No network is emulated here (the link emulator in `net` is a TCP proxy for zenoh sessions);
//! report.json gives bytes per frame and the rate they need at the sequence's frame rate, which
//! is what a link has to carry.

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex, PoisonError};

use anyhow::Result;
use dataset::{DatasetError, FrameSource, Sequence};
use frame_codec::Codec;
use image::GrayImage;

/// What one frame cost.
#[derive(Debug, Clone, Copy)]
struct FrameCost {
    bytes: usize,
    encode_ms: f64,
    decode_ms: f64,
    psnr_db: f64,
}

type Costs = Arc<Mutex<BTreeMap<usize, FrameCost>>>;

/// A sequence's frames through a codec.
struct OffloadSource {
    inner: Sequence,
    codec: Codec,
    costs: Costs,
}

impl FrameSource for OffloadSource {
    fn load(&self, index: usize) -> Result<GrayImage, DatasetError> {
        let original = self.inner.frame(index)?.image;
        let trip = self
            .codec
            .round_trip(&original)
            .map_err(|e| DatasetError::ImageDecode {
                path: format!(
                    "{} through {}",
                    self.inner.describe_frame(index),
                    self.codec
                )
                .into(),
                source: image::ImageError::Decoding(image::error::DecodingError::new(
                    image::error::ImageFormatHint::Name(self.codec.to_string()),
                    e,
                )),
            })?;
        // Same size in, same size out; PSNR cannot fail.
        let psnr_db = frame_codec::metrics::psnr(&original, &trip.decoded).unwrap_or(f64::NAN);
        self.costs
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .insert(
                index,
                FrameCost {
                    bytes: trip.bytes,
                    encode_ms: trip.encode_time.as_secs_f64() * 1e3,
                    decode_ms: trip.decode_time.as_secs_f64() * 1e3,
                    psnr_db,
                },
            );
        Ok(trip.decoded)
    }

    fn describe(&self, index: usize) -> String {
        format!("{} ({})", self.inner.describe_frame(index), self.codec)
    }
}

/// The frames' costs, for report.json.
pub struct Offload {
    codec: Codec,
    frame_rate_hz: f64,
    raw_bytes: usize,
    costs: Costs,
}

/// `sequence` with every frame through `codec` (same name, camera, stamps and ground truth).
pub fn wrap(sequence: Sequence, codec: Codec) -> Result<(Sequence, Offload)> {
    let costs = Costs::default();
    let name = sequence.name.clone();
    let camera = sequence.camera;
    let frame_rate_hz = sequence.frame_rate_hz;
    let timestamps = sequence.timestamps.clone();
    let ground_truth = sequence.ground_truth.clone();
    let offload = Offload {
        codec,
        frame_rate_hz: frame_rate_hz.unwrap_or(30.0),
        raw_bytes: camera.width as usize * camera.height as usize,
        costs: costs.clone(),
    };
    let source = OffloadSource {
        inner: sequence,
        codec,
        costs,
    };
    let wrapped = Sequence::new(
        name,
        camera,
        frame_rate_hz,
        timestamps,
        ground_truth,
        Box::new(source),
    )?;
    Ok((wrapped, offload))
}

fn mean(values: impl Iterator<Item = f64>) -> Option<f64> {
    let (sum, n) = values.fold((0.0, 0usize), |(s, n), v| (s + v, n + 1));
    (n > 0).then(|| sum / n as f64)
}

impl Offload {
    /// The `offload` object of report.json.
    pub fn report(&self) -> serde_json::Value {
        let costs = self.costs.lock().unwrap_or_else(PoisonError::into_inner);
        let bytes: Vec<usize> = costs.values().map(|c| c.bytes).collect();
        let mean_bytes = mean(bytes.iter().map(|&b| b as f64));
        serde_json::json!({
            "codec": self.codec.to_string(),
            "frames": costs.len(),
            "raw_bytes_per_frame": self.raw_bytes,
            "bytes_per_frame": {
                "mean": mean_bytes,
                "min": bytes.iter().min(),
                "max": bytes.iter().max(),
                "total": bytes.iter().sum::<usize>(),
            },
            "fraction_of_raw": mean_bytes.map(|b| b / self.raw_bytes as f64),
            "megabytes_per_second_at_frame_rate": mean_bytes.map(|b| b * self.frame_rate_hz / 1e6),
            "psnr_db_mean": mean(costs.values().map(|c| c.psnr_db)),
            "encode_ms_mean": mean(costs.values().map(|c| c.encode_ms)),
            "decode_ms_mean": mean(costs.values().map(|c| c.decode_ms)),
            "bytes_per_frame_list": bytes,
        })
    }

    /// One line for the run summary.
    pub fn summary(&self) -> String {
        let report = self.report();
        format!(
            "frame offload       {}: {} bytes/frame mean ({:.2} % of raw), PSNR {:.2} dB, encode {:.2} / decode {:.2} ms",
            self.codec,
            report["bytes_per_frame"]["mean"]
                .as_f64()
                .map_or(0.0, f64::round),
            100.0 * report["fraction_of_raw"].as_f64().unwrap_or(f64::NAN),
            report["psnr_db_mean"].as_f64().unwrap_or(f64::NAN),
            report["encode_ms_mean"].as_f64().unwrap_or(f64::NAN),
            report["decode_ms_mean"].as_f64().unwrap_or(f64::NAN),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn synthetic(frames: usize) -> Sequence {
        let spec = format!("synthetic:warehouse-loop?frames={frames}");
        dataset::open_spec_with(&spec, &dataset::SpecOptions::default(), &[synth::SYNTHETIC])
            .expect("synthetic sequence")
    }

    #[test]
    fn frames_come_back_decoded_and_their_bytes_are_counted() {
        let original = synthetic(3);
        let first = original.frame(1).expect("frame").image;
        let (wrapped, offload) = wrap(original, Codec::Dct { q: 50 }).expect("wraps");
        assert_eq!(wrapped.len(), 3);
        let decoded = wrapped.frame(1).expect("frame").image;
        assert_eq!(decoded.dimensions(), first.dimensions());
        // Q = 50 loses detail: the frame tracking sees is not the original.
        assert_ne!(decoded, first);
        let expected = frame_codec::encode_dct(&first, 50)
            .expect("encodes")
            .bytes
            .len();
        let report = offload.report();
        assert_eq!(report["frames"], 1);
        assert_eq!(report["bytes_per_frame_list"][0], expected);
        assert_eq!(report["codec"], "dct:50");
    }
}
