//! [`Recorder`]: an MCAP writer on its own thread.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::mpsc::{Receiver, SyncSender, sync_channel};
use std::thread::JoinHandle;

use base64::Engine;
use image::GrayImage;
use mcap::records::MessageHeader;
use nalgebra::{Isometry3, Point3};
use serde_json::Value;

use crate::messages::{self, FrameStats, LogLevel, SequenceInfo, SyncSample};
use crate::{CHANNELS, RECORDING_FORMAT_VERSION, RecordingError, SCHEMAS, topics};

/// What a recording keeps.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RecordOptions {
    /// Record every n-th frame's image (1: every frame, which replay needs; 0: none).
    pub images_every: usize,
    /// Messages waiting for the writer thread before the caller blocks (nothing is dropped).
    pub queue: usize,
}

impl Default for RecordOptions {
    fn default() -> Self {
        Self {
            images_every: 1,
            queue: 64,
        }
    }
}

/// What a finished recording holds.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordingSummary {
    pub path: PathBuf,
    pub bytes: u64,
    pub messages: u64,
    /// Messages per topic.
    pub per_topic: BTreeMap<String, u64>,
    /// Time span of the frames recorded (seconds).
    pub duration_s: f64,
}

impl RecordingSummary {
    /// File size per minute of recorded time (MB/min), when the recording spans any time.
    pub fn mb_per_minute(&self) -> Option<f64> {
        (self.duration_s > 0.0).then(|| self.bytes as f64 / 1e6 / (self.duration_s / 60.0))
    }
}

enum Record {
    Frame {
        index: usize,
        timestamp_s: f64,
        image: Option<GrayImage>,
        ground_truth: Option<Isometry3<f64>>,
    },
    Stats(Box<FrameStats>),
    Sync(Box<SyncSample>),
    Keyframes {
        timestamp_s: f64,
        poses: Vec<Isometry3<f64>>,
    },
    Points {
        timestamp_s: f64,
        points: Vec<Point3<f64>>,
    },
    Log {
        timestamp_s: f64,
        level: LogLevel,
        message: String,
    },
}

/// Writes a recording on a thread of its own: each call hands its data over a bounded queue
/// (the caller blocks when the writer is that far behind, so nothing is dropped). Errors of the
/// writer come back on the next call, or from [`Recorder::finish`].
pub struct Recorder {
    path: PathBuf,
    options: RecordOptions,
    sender: Option<SyncSender<Record>>,
    thread: Option<JoinHandle<Result<RecordingSummary, RecordingError>>>,
}

impl std::fmt::Debug for Recorder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Recorder")
            .field("path", &self.path)
            .field("options", &self.options)
            .finish_non_exhaustive()
    }
}

impl Recorder {
    /// Creates `path` (replacing it) and writes the sequence's description.
    pub fn create(
        path: impl AsRef<Path>,
        info: &SequenceInfo,
        options: RecordOptions,
    ) -> Result<Self, RecordingError> {
        let path = path.as_ref().to_path_buf();
        let mut writer = McapFile::create(&path)?;
        writer.write(
            topics::SEQUENCE,
            0,
            0,
            &messages::sequence(info, options.images_every, RECORDING_FORMAT_VERSION),
        )?;
        writer.write(
            topics::CALIBRATION,
            0,
            0,
            &messages::calibration(&info.camera),
        )?;
        let (sender, receiver) = sync_channel(options.queue.max(1));
        let thread = std::thread::Builder::new()
            .name("recorder".into())
            .spawn(move || write_loop(writer, receiver))
            .map_err(|source| RecordingError::Io {
                what: "start the recorder thread for",
                path: path.clone(),
                source,
            })?;
        Ok(Self {
            path,
            options,
            sender: Some(sender),
            thread: Some(thread),
        })
    }

    /// A frame as SLAM gets it: its image is kept when the options say so.
    pub fn frame(
        &mut self,
        index: usize,
        timestamp_s: f64,
        image: &GrayImage,
        ground_truth: Option<Isometry3<f64>>,
    ) -> Result<(), RecordingError> {
        let every = self.options.images_every;
        let image = (every > 0 && index.is_multiple_of(every)).then(|| image.clone());
        self.send(Record::Frame {
            index,
            timestamp_s,
            image,
            ground_truth,
        })
    }

    /// What tracking made of a frame.
    pub fn stats(&mut self, stats: FrameStats) -> Result<(), RecordingError> {
        self.send(Record::Stats(Box::new(stats)))
    }

    /// The link to the edge after a frame.
    pub fn sync(&mut self, sample: SyncSample) -> Result<(), RecordingError> {
        self.send(Record::Sync(Box::new(sample)))
    }

    /// The keyframes' poses (`world_from_camera`) at `timestamp_s`.
    pub fn keyframes(
        &mut self,
        timestamp_s: f64,
        poses: Vec<Isometry3<f64>>,
    ) -> Result<(), RecordingError> {
        self.send(Record::Keyframes { timestamp_s, poses })
    }

    /// The map's points (world frame) at `timestamp_s`.
    pub fn points(
        &mut self,
        timestamp_s: f64,
        points: Vec<Point3<f64>>,
    ) -> Result<(), RecordingError> {
        self.send(Record::Points {
            timestamp_s,
            points,
        })
    }

    pub fn log(
        &mut self,
        timestamp_s: f64,
        level: LogLevel,
        message: impl Into<String>,
    ) -> Result<(), RecordingError> {
        self.send(Record::Log {
            timestamp_s,
            level,
            message: message.into(),
        })
    }

    /// Waits for the writer, writes the MCAP summary and closes the file.
    pub fn finish(mut self) -> Result<RecordingSummary, RecordingError> {
        self.sender = None;
        self.join()
    }

    fn send(&mut self, record: Record) -> Result<(), RecordingError> {
        let sent = match &self.sender {
            Some(sender) => sender.send(record).is_ok(),
            None => false,
        };
        if sent {
            return Ok(());
        }
        // The writer stopped: its error says why.
        self.sender = None;
        match self.join() {
            Err(e) => Err(e),
            Ok(_) => Err(RecordingError::Writer {
                path: self.path.clone(),
                why: "the recorder was already finished".into(),
            }),
        }
    }

    fn join(&mut self) -> Result<RecordingSummary, RecordingError> {
        let Some(thread) = self.thread.take() else {
            return Err(RecordingError::Writer {
                path: self.path.clone(),
                why: "the recorder thread already ended".into(),
            });
        };
        thread.join().unwrap_or_else(|_| {
            Err(RecordingError::Writer {
                path: self.path.clone(),
                why: "the recorder thread panicked".into(),
            })
        })
    }
}

impl Drop for Recorder {
    fn drop(&mut self) {
        // An unfinished recorder still closes its file properly.
        self.sender = None;
        if self.thread.is_some() {
            let _ = self.join();
        }
    }
}

fn write_loop(
    mut file: McapFile,
    receiver: Receiver<Record>,
) -> Result<RecordingSummary, RecordingError> {
    let base64 = base64::engine::general_purpose::STANDARD;
    let mut first_s: Option<f64> = None;
    let mut last_s = 0.0f64;
    for record in receiver {
        match record {
            Record::Frame {
                index,
                timestamp_s,
                image,
                ground_truth,
            } => {
                first_s.get_or_insert(timestamp_s);
                last_s = last_s.max(timestamp_s);
                let seq = u32::try_from(index).unwrap_or(u32::MAX);
                let t = messages::nanos(timestamp_s);
                file.write(
                    topics::FRAME_INPUT,
                    seq,
                    t,
                    &messages::frame_input(index, timestamp_s),
                )?;
                if let Some(image) = image {
                    let mut png = Vec::new();
                    image
                        .write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
                        .map_err(|source| RecordingError::Image { index, source })?;
                    file.write(
                        topics::IMAGE,
                        seq,
                        t,
                        &messages::compressed_image(timestamp_s, base64.encode(&png)),
                    )?;
                }
                if let Some(gt) = ground_truth {
                    file.write(
                        topics::GROUND_TRUTH_POSE,
                        seq,
                        t,
                        &messages::pose_in_frame(timestamp_s, &gt),
                    )?;
                    file.write(
                        topics::GROUND_TRUTH,
                        seq,
                        t,
                        &messages::ground_truth(index, timestamp_s, &gt),
                    )?;
                }
            }
            Record::Stats(stats) => {
                let seq = u32::try_from(stats.index).unwrap_or(u32::MAX);
                let t = messages::nanos(stats.timestamp_s);
                let value = serde_json::to_value(&*stats).map_err(|e| RecordingError::Writer {
                    path: file.path.clone(),
                    why: format!("frame stats: {e}"),
                })?;
                file.write(topics::FRAME, seq, t, &value)?;
                if let Some(pose) = stats.world_from_camera {
                    file.write(
                        topics::POSE,
                        seq,
                        t,
                        &messages::pose_in_frame(stats.timestamp_s, &pose),
                    )?;
                    file.write(
                        topics::TF,
                        seq,
                        t,
                        &messages::frame_transform(stats.timestamp_s, &pose),
                    )?;
                }
            }
            Record::Sync(sample) => {
                let seq = u32::try_from(sample.index).unwrap_or(u32::MAX);
                let t = messages::nanos(sample.timestamp_s);
                let value = serde_json::to_value(&*sample).map_err(|e| RecordingError::Writer {
                    path: file.path.clone(),
                    why: format!("sync sample: {e}"),
                })?;
                file.write(topics::SYNC, seq, t, &value)?;
            }
            Record::Keyframes { timestamp_s, poses } => {
                let t = messages::nanos(timestamp_s);
                file.write(
                    topics::KEYFRAMES,
                    0,
                    t,
                    &messages::poses_in_frame(timestamp_s, &poses),
                )?;
            }
            Record::Points {
                timestamp_s,
                points,
            } => {
                let t = messages::nanos(timestamp_s);
                let data = base64.encode(messages::point_bytes(&points));
                file.write(
                    topics::POINTS,
                    0,
                    t,
                    &messages::point_cloud(timestamp_s, data),
                )?;
            }
            Record::Log {
                timestamp_s,
                level,
                message,
            } => {
                let t = messages::nanos(timestamp_s);
                file.write(
                    topics::LOG,
                    0,
                    t,
                    &messages::log(timestamp_s, level, &message),
                )?;
            }
        }
    }
    file.finish(first_s.map_or(0.0, |first| last_s - first))
}

/// The MCAP file with every channel added up front.
struct McapFile {
    path: PathBuf,
    writer: mcap::Writer<BufWriter<File>>,
    channels: BTreeMap<&'static str, u16>,
    per_topic: BTreeMap<String, u64>,
    messages: u64,
}

impl McapFile {
    fn create(path: &Path) -> Result<Self, RecordingError> {
        let mcap_error = |source| RecordingError::Mcap {
            path: path.to_path_buf(),
            source,
        };
        if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
            std::fs::create_dir_all(parent).map_err(|source| RecordingError::Io {
                what: "create the folder of",
                path: path.to_path_buf(),
                source,
            })?;
        }
        let file = File::create(path).map_err(|source| RecordingError::Io {
            what: "create",
            path: path.to_path_buf(),
            source,
        })?;
        // Chunks of 1 MB: a file cut short loses at most its last chunk.
        let options = mcap::WriteOptions::new()
            .profile("")
            .library(concat!("edgeslam2-recording/", env!("CARGO_PKG_VERSION")))
            .compression(Some(mcap::Compression::Zstd))
            .chunk_size(Some(1 << 20));
        let mut writer = options.create(BufWriter::new(file)).map_err(mcap_error)?;
        let mut schema_ids = BTreeMap::new();
        for (name, schema) in SCHEMAS {
            let id = writer
                .add_schema(name, "jsonschema", schema.as_bytes())
                .map_err(mcap_error)?;
            schema_ids.insert(*name, id);
        }
        let mut channels = BTreeMap::new();
        for (topic, schema) in CHANNELS {
            let schema_id = schema_ids.get(schema).copied().unwrap_or(0);
            let id = writer
                .add_channel(schema_id, topic, "json", &BTreeMap::new())
                .map_err(mcap_error)?;
            channels.insert(*topic, id);
        }
        Ok(Self {
            path: path.to_path_buf(),
            writer,
            channels,
            per_topic: BTreeMap::new(),
            messages: 0,
        })
    }

    fn write(
        &mut self,
        topic: &'static str,
        sequence: u32,
        log_time: u64,
        value: &Value,
    ) -> Result<(), RecordingError> {
        let Some(&channel_id) = self.channels.get(topic) else {
            return Err(RecordingError::Writer {
                path: self.path.clone(),
                why: format!("no channel for topic {topic}"),
            });
        };
        let data = serde_json::to_vec(value).map_err(|e| RecordingError::Writer {
            path: self.path.clone(),
            why: format!("{topic}: {e}"),
        })?;
        self.writer
            .write_to_known_channel(
                &MessageHeader {
                    channel_id,
                    sequence,
                    log_time,
                    publish_time: log_time,
                },
                &data,
            )
            .map_err(|source| RecordingError::Mcap {
                path: self.path.clone(),
                source,
            })?;
        self.messages += 1;
        *self.per_topic.entry(topic.to_string()).or_default() += 1;
        Ok(())
    }

    fn finish(mut self, duration_s: f64) -> Result<RecordingSummary, RecordingError> {
        self.writer
            .finish()
            .map_err(|source| RecordingError::Mcap {
                path: self.path.clone(),
                source,
            })?;
        let bytes = std::fs::metadata(&self.path)
            .map(|m| m.len())
            .map_err(|source| RecordingError::Io {
                what: "read the size of",
                path: self.path.clone(),
                source,
            })?;
        Ok(RecordingSummary {
            path: self.path,
            bytes,
            messages: self.messages,
            per_topic: self.per_topic,
            duration_s,
        })
    }
}
