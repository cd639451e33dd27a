//! `--offload-frames dct:Q|jpeg:QUALITY`: the frame-offload baseline of the adaptive-ORB paper.
//! Every frame goes through the codec (encoded, its bytes counted, decoded) before tracking, so
//! tracking sees what an edge server would get if the device sent it frames instead of map
//! updates. The sequence is wrapped, not the pipeline: the tracker is unchanged.
//!
//! With a link (`--link PRESET`, default `wifi` as for `--edge`), the encoded bytes cross the
//! emulated link (`net::LinkEmulator`, a TCP proxy with the preset's rate, delay, loss and
//! stalls) to a receiver on loopback — the edge's stand-in — which acknowledges each frame;
//! the frame tracking sees is decoded from the bytes that arrived. Frames go one at a time
//! (send, wait for the acknowledgement): the time per frame is the frame's transfer plus one
//! round trip of the delay, what a device streaming frames to an edge that tracks would wait.
//! report.json gives bytes per frame, the bytes that crossed the link and that time.

use std::collections::BTreeMap;
use std::io::{Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::sync::mpsc::{Receiver, Sender, channel};
use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use dataset::{DatasetError, FrameSource, Sequence};
use frame_codec::Codec;
use image::GrayImage;
use net::{LinkEmulator, LinkProfile};

/// Bytes in front of each frame on the link: its length, u32 little-endian.
const FRAME_HEADER_BYTES: usize = 4;
/// A frame larger than this is refused by the receiver (a 16-Mpixel raw frame; the codecs
/// cap images at 16 M pixels).
const MAX_FRAME_BYTES: usize = 16 << 20;

/// The receiving end on loopback: reads length-prefixed frames, hands each to the sender's
/// side through `delivered`, then acknowledges it with one byte.
fn receive_frames(listener: &TcpListener, delivered: &Sender<Vec<u8>>) -> std::io::Result<()> {
    let (mut stream, _) = listener.accept()?;
    stream.set_nodelay(true)?;
    loop {
        let mut header = [0u8; FRAME_HEADER_BYTES];
        match stream.read_exact(&mut header) {
            Ok(()) => {}
            // The sender closed the link: the run is over.
            Err(e) if e.kind() == std::io::ErrorKind::UnexpectedEof => return Ok(()),
            Err(e) => return Err(e),
        }
        let len = u32::from_le_bytes(header) as usize;
        if len > MAX_FRAME_BYTES {
            return Err(std::io::Error::new(
                std::io::ErrorKind::InvalidData,
                format!("frame of {len} bytes announced (at most {MAX_FRAME_BYTES})"),
            ));
        }
        let mut frame = vec![0u8; len];
        stream.read_exact(&mut frame)?;
        if delivered.send(frame).is_err() {
            return Ok(());
        }
        stream.write_all(&[1])?;
    }
}

/// Frames through the emulated link, one at a time.
struct FrameLink {
    stream: TcpStream,
    delivered: Receiver<Vec<u8>>,
    emulator: LinkEmulator,
}

impl FrameLink {
    fn start(profile: LinkProfile) -> Result<Self> {
        let listener = TcpListener::bind(SocketAddr::from(([127, 0, 0, 1], 0)))
            .context("--offload-frames: binding the frame receiver")?;
        let upstream = listener.local_addr()?;
        let (sender, delivered) = channel();
        std::thread::Builder::new()
            .name("frame-receiver".into())
            .spawn(move || {
                if let Err(e) = receive_frames(&listener, &sender) {
                    eprintln!("frame offload: the receiver stopped: {e}");
                }
            })
            .context("--offload-frames: starting the frame receiver")?;
        let emulator =
            LinkEmulator::start(SocketAddr::from(([127, 0, 0, 1], 0)), upstream, profile)
                .context("--offload-frames: starting the link emulator")?;
        let stream = TcpStream::connect(emulator.local_addr())
            .context("--offload-frames: connecting through the link emulator")?;
        stream.set_nodelay(true)?;
        Ok(Self {
            stream,
            delivered,
            emulator,
        })
    }

    /// Sends `bytes` and waits for the receiver's acknowledgement: the bytes that arrived and
    /// the time from the first byte sent to the acknowledgement.
    fn send(&mut self, bytes: &[u8]) -> std::io::Result<(Vec<u8>, Duration)> {
        let start = Instant::now();
        let len = u32::try_from(bytes.len())
            .ok()
            .filter(|&n| n as usize <= MAX_FRAME_BYTES)
            .ok_or_else(|| {
                std::io::Error::new(std::io::ErrorKind::InvalidInput, "frame too large")
            })?;
        self.stream.write_all(&len.to_le_bytes())?;
        self.stream.write_all(bytes)?;
        let mut ack = [0u8; 1];
        self.stream.read_exact(&mut ack)?;
        let elapsed = start.elapsed();
        let received = self.delivered.recv().map_err(|_| {
            std::io::Error::new(std::io::ErrorKind::BrokenPipe, "the frame receiver stopped")
        })?;
        Ok((received, elapsed))
    }
}

/// What one frame cost.
#[derive(Debug, Clone, Copy)]
struct FrameCost {
    bytes: usize,
    encode_ms: f64,
    decode_ms: f64,
    psnr_db: f64,
    /// Send → acknowledgement over the emulated link, when there is one.
    link_ms: Option<f64>,
}

type Costs = Arc<Mutex<BTreeMap<usize, FrameCost>>>;

/// A sequence's frames through a codec.
struct OffloadSource {
    inner: Sequence,
    codec: Codec,
    costs: Costs,
    link: Option<Mutex<FrameLink>>,
}

impl OffloadSource {
    fn codec_error(
        &self,
        index: usize,
        e: impl std::error::Error + Send + Sync + 'static,
    ) -> DatasetError {
        DatasetError::ImageDecode {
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
        }
    }
}

impl FrameSource for OffloadSource {
    fn load(&self, index: usize) -> Result<GrayImage, DatasetError> {
        let original = self.inner.frame(index)?.image;
        let start = Instant::now();
        let bytes = self
            .codec
            .encode(&original)
            .map_err(|e| self.codec_error(index, e))?;
        let encode_ms = start.elapsed().as_secs_f64() * 1e3;
        let (arrived, link_ms) = match &self.link {
            Some(link) => {
                let (arrived, elapsed) = link
                    .lock()
                    .unwrap_or_else(PoisonError::into_inner)
                    .send(&bytes)
                    .map_err(|source| DatasetError::Io {
                        path: format!(
                            "{} over the emulated link",
                            self.inner.describe_frame(index)
                        )
                        .into(),
                        source,
                    })?;
                (arrived, Some(elapsed.as_secs_f64() * 1e3))
            }
            None => (bytes, None),
        };
        let start = Instant::now();
        let decoded = self
            .codec
            .decode(&arrived)
            .map_err(|e| self.codec_error(index, e))?;
        let decode_ms = start.elapsed().as_secs_f64() * 1e3;
        // Same size in, same size out; PSNR cannot fail.
        let psnr_db = frame_codec::metrics::psnr(&original, &decoded).unwrap_or(f64::NAN);
        self.costs
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .insert(
                index,
                FrameCost {
                    bytes: arrived.len(),
                    encode_ms,
                    decode_ms,
                    psnr_db,
                    link_ms,
                },
            );
        Ok(decoded)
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
    /// The link's profile and its byte counters (the emulator lives in the source).
    link: Option<(LinkProfile, Arc<net::emulator::LinkCounters>)>,
}

/// `sequence` with every frame through `codec` (same name, camera, stamps and ground truth),
/// and across the emulated `link` when given.
pub fn wrap(
    sequence: Sequence,
    codec: Codec,
    link: Option<LinkProfile>,
) -> Result<(Sequence, Offload)> {
    let link = link.map(FrameLink::start).transpose()?;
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
        link: link.as_ref().map(|l| {
            (
                l.emulator.profile().clone(),
                Arc::clone(l.emulator.counters()),
            )
        }),
    };
    let source = OffloadSource {
        inner: sequence,
        codec,
        costs,
        link: link.map(Mutex::new),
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
        let link = self.link.as_ref().map(|(profile, counters)| {
            let link_ms: Vec<f64> = costs.values().filter_map(|c| c.link_ms).collect();
            let stats = eval::LatencyStats::from_samples(&link_ms);
            let load =
                |c: &std::sync::atomic::AtomicU64| c.load(std::sync::atomic::Ordering::Relaxed);
            serde_json::json!({
                "profile": profile.name,
                "rate_mb_s": profile.rate_bytes_per_s.map(|r| r / 1e6),
                "one_way_delay_ms": profile.one_way_delay.as_secs_f64() * 1e3,
                "loss": profile.loss,
                // What the emulator forwarded: frames with their length prefixes up, one
                // acknowledgement byte per frame down.
                "bytes_up": load(&counters.up_bytes),
                "bytes_down": load(&counters.down_bytes),
                "header_bytes_per_frame": FRAME_HEADER_BYTES,
                "frame_ms": {
                    "mean": stats.mean, "p50": stats.p50, "p95": stats.p95,
                    "p99": stats.p99, "max": stats.max,
                },
                "frame_ms_list": link_ms,
            })
        });
        serde_json::json!({
            "link": link,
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

    /// One line for the run summary (two with a link).
    pub fn summary(&self) -> String {
        let report = self.report();
        let link = &report["link"];
        let link_line = if link.is_null() {
            String::new()
        } else {
            let ms = &link["frame_ms"];
            format!(
                "\noffload link        {}: {} bytes up, send → acknowledged per frame mean {:.2} / p50 {:.2} / p95 {:.2} / max {:.2} ms",
                link["profile"].as_str().unwrap_or("?"),
                link["bytes_up"],
                ms["mean"].as_f64().unwrap_or(f64::NAN),
                ms["p50"].as_f64().unwrap_or(f64::NAN),
                ms["p95"].as_f64().unwrap_or(f64::NAN),
                ms["max"].as_f64().unwrap_or(f64::NAN),
            )
        };
        format!(
            "frame offload       {}: {} bytes/frame mean ({:.2} % of raw), PSNR {:.2} dB, encode {:.2} / decode {:.2} ms{link_line}",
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
        let (wrapped, offload) = wrap(original, Codec::Dct { q: 50 }, None).expect("wraps");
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
        assert!(report["link"].is_null());
    }

    #[test]
    fn frames_cross_the_emulated_link_and_its_bytes_are_counted() {
        let original = synthetic(3);
        let first = original.frame(2).expect("frame").image;
        let codec = Codec::Jpeg { quality: 75 };
        let expected = codec.encode(&first).expect("encodes");
        // 2 ms each way: the acknowledged frame took at least the round trip.
        let profile = LinkProfile::parse("rate=10,delay=2").expect("profile");
        let (wrapped, offload) = wrap(original, codec, Some(profile)).expect("wraps");
        let decoded = wrapped.frame(2).expect("frame").image;
        assert_eq!(decoded, codec.decode(&expected).expect("decodes"));
        // The emulator counts a chunk just after writing it on: the acknowledgement's byte can
        // reach us a moment before its count does.
        let mut report = offload.report();
        for _ in 0..100 {
            let link = &report["link"];
            if link["bytes_down"].as_u64() == Some(1)
                && link["bytes_up"].as_u64() == Some((expected.len() + FRAME_HEADER_BYTES) as u64)
            {
                break;
            }
            std::thread::sleep(Duration::from_millis(10));
            report = offload.report();
        }
        let link = &report["link"];
        assert_eq!(link["profile"], "rate=10,delay=2");
        assert_eq!(
            link["bytes_up"].as_u64(),
            Some((expected.len() + FRAME_HEADER_BYTES) as u64)
        );
        assert_eq!(link["bytes_down"].as_u64(), Some(1));
        let ms = link["frame_ms_list"][0].as_f64().expect("link time");
        assert!(ms >= 4.0, "{ms} ms < the 4 ms round trip");
        assert_eq!(report["bytes_per_frame_list"][0], expected.len());
    }
}
