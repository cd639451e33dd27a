//! The in-process pipeline with a sync step: tracking, local mapping (on the device, or on the
//! edge for `periodic`) and a [`SyncPolicy`] whose uploads go to a [`SyncLink`], all in one
//! thread and in sequence — the deterministic deployment. The sync step runs after local
//! mapping, off the frame's tracking path: a frame's latency is tracking alone, as in
//! `slam::Slam`'s sequential mode.
//!
//! With `periodic`, the device runs no local mapping: tracking's messages go to the edge and the
//! tracker follows the local maps the link hands back ([`SyncLink::map_updates`]).

use features::GrayView;
use geometry::PinholeCamera;
use local_ba::{LocalMapper, LocalMappingSettings, StepReport};
use map::{Map, MapSnapshot};
use slam::{FrameRecord, SlamRun, place_late_frames};
use tracker::{RelativePose, TrackResult, Tracker, TrackerSettings};

use crate::{EventCounts, LoopCorrection, LoopHint, SyncError, SyncPolicy, Upload};

/// The mobile's half of loop closing: the detector fed every keyframe local mapping makes, and
/// what became of the corrections the edge sent back.
#[derive(Debug)]
pub struct LoopClosing {
    pub detector: loop_detect::LoopDetector,
    /// Detection time per keyframe, ms.
    pub detect_ms: Vec<f64>,
    /// Events raised (Event 1) and candidates in them.
    pub events: usize,
    pub candidates: usize,
    /// Corrections applied: (frame index before which it was applied, what it changed).
    pub applied: Vec<(usize, map::CorrectionApplied)>,
    /// Corrections that could not be applied (another map, a map error), with the reason.
    pub refused: Vec<String>,
    /// Screen each candidate on the device's map before raising Event 1
    /// ([`loop_closing::screen_loop`]: BoW matches and Sim(3) RANSAC), so that a hint whose
    /// candidates all fail there costs no upload. `None`: every consistent candidate is raised.
    pub screening: Option<loop_closing::VerificationSettings>,
    /// Consistent candidates the screening turned down (no event raised), and its time, ms.
    pub screened_out: usize,
    pub screen_ms: Vec<f64>,
    /// The screening's keyframe direct indexes, kept across hints.
    feature_vectors: loop_closing::FeatureVectors,
}

impl LoopClosing {
    pub fn new(detector: loop_detect::LoopDetector) -> Self {
        Self {
            detector,
            detect_ms: Vec::new(),
            events: 0,
            candidates: 0,
            applied: Vec::new(),
            refused: Vec::new(),
            screening: Some(loop_closing::VerificationSettings::default()),
            screened_out: 0,
            screen_ms: Vec::new(),
            feature_vectors: loop_closing::FeatureVectors::default(),
        }
    }

    /// Every consistent candidate raised, unscreened (the behaviour before screening).
    pub fn without_screening(mut self) -> Self {
        self.screening = None;
        self
    }
}

/// Where uploads go and map updates come from (the network, or an edge in memory in tests).
pub trait SyncLink {
    /// A frame at sequence time `timestamp` is about to be processed (the link's clock and
    /// its chance to handle what arrived).
    fn frame(&mut self, _timestamp: f64) {}
    /// Hands one upload to the link (it may queue it; it must not drop it).
    fn send(&mut self, upload: Upload) -> Result<(), PipelineError>;
    /// Payloads of the map updates (`map_sync::MapUpdate`) that arrived since the last call.
    fn map_updates(&mut self) -> Result<Vec<Vec<u8>>, PipelineError>;
    /// The run ends: everything handed over must reach the edge before this returns (or fail).
    fn flush(&mut self) -> Result<(), PipelineError> {
        Ok(())
    }
}

#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    #[error("tracking: {0}")]
    Tracker(#[from] tracker::TrackerError),
    #[error("local mapping: {0}")]
    Mapping(#[from] local_ba::LocalMappingError),
    #[error("sync: {0}")]
    Sync(#[from] SyncError),
    #[error("link: {0}")]
    Link(String),
    #[error("loop detection: {0}")]
    LoopDetect(#[from] loop_detect::LoopDetectError),
}

/// Tracking + local mapping + sync, one frame at a time.
pub struct SyncedSlam<L: SyncLink> {
    tracker: Tracker,
    /// `None` when local mapping runs on the edge.
    mapper: Option<LocalMapper>,
    policy: Box<dyn SyncPolicy>,
    link: L,
    camera: PinholeCamera,
    frames: Vec<FrameRecord>,
    relative: Vec<RelativePose>,
    retired: Vec<Map>,
    mapping_ms: Vec<f64>,
    mapping_steps: Vec<StepReport>,
    /// The newest map received from the edge (periodic), for the run's outputs.
    edge_map: Option<Map>,
    /// Map updates that could not be used (logged).
    pub bad_map_updates: usize,
    pub map_updates_applied: usize,
    /// Milliseconds spent in the sync step (policy + hand-over to the link), per frame.
    pub sync_ms: Vec<f64>,
    last_time: f64,
    loops: Option<LoopClosing>,
}

impl<L: SyncLink> std::fmt::Debug for SyncedSlam<L> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SyncedSlam")
            .field("policy", &self.policy.name())
            .field("frames", &self.frames.len())
            .finish_non_exhaustive()
    }
}

impl<L: SyncLink> SyncedSlam<L> {
    pub fn new(
        tracker: TrackerSettings,
        mapping: LocalMappingSettings,
        policy: Box<dyn SyncPolicy>,
        link: L,
    ) -> Result<Self, PipelineError> {
        let camera = tracker.camera;
        let mapper = if policy.maps_on_device() {
            Some(LocalMapper::with_checked_settings(mapping)?)
        } else {
            None
        };
        Ok(Self {
            tracker: Tracker::new(tracker)?,
            mapper,
            policy,
            link,
            camera,
            frames: Vec::new(),
            relative: Vec::new(),
            retired: Vec::new(),
            mapping_ms: Vec::new(),
            mapping_steps: Vec::new(),
            edge_map: None,
            bad_map_updates: 0,
            map_updates_applied: 0,
            sync_ms: Vec::new(),
            last_time: 0.0,
            loops: None,
        })
    }

    /// Runs loop detection on every keyframe local mapping makes (on the device: not with
    /// `periodic`) and applies the corrections the edge sends back.
    pub fn with_loop_closing(mut self, loops: LoopClosing) -> Self {
        if self.mapper.is_some() {
            self.loops = Some(loops);
        }
        self
    }

    pub fn loop_closing(&self) -> Option<&LoopClosing> {
        self.loops.as_ref()
    }

    pub fn policy(&self) -> &dyn SyncPolicy {
        self.policy.as_ref()
    }

    pub fn link(&self) -> &L {
        &self.link
    }

    pub fn link_mut(&mut self) -> &mut L {
        &mut self.link
    }

    fn send_all(&mut self, uploads: Vec<Upload>) -> Result<(), PipelineError> {
        for u in uploads {
            self.link.send(u)?;
        }
        Ok(())
    }

    /// The map the device holds now (its own, or the edge's last local map for `periodic`).
    pub fn device_map(&self) -> Option<&Map> {
        match &self.mapper {
            Some(m) => Some(m.map()),
            None => self.edge_map.as_ref(),
        }
    }

    /// Tracks one frame, then runs local mapping and the sync step.
    pub fn track(
        &mut self,
        frame_index: usize,
        timestamp: f64,
        image: GrayView<'_>,
    ) -> Result<TrackResult, PipelineError> {
        let received = std::time::Instant::now();
        self.last_time = timestamp;
        self.link.frame(timestamp);
        if self.mapper.is_none() {
            self.take_map_updates()?;
        } else {
            self.take_corrections(frame_index)?;
        }
        let (result, messages) = self.tracker.track(frame_index, timestamp, image, true)?;
        let mut sync_s = 0.0;
        for message in messages {
            let t = std::time::Instant::now();
            let uploads = self.policy.on_mapping_input(&message, timestamp)?;
            self.send_all(uploads)?;
            sync_s += t.elapsed().as_secs_f64();
            let Some(mapper) = self.mapper.as_mut() else {
                continue;
            };
            let start = std::time::Instant::now();
            let snapshot = mapper.process(message)?;
            self.mapping_ms.push(start.elapsed().as_secs_f64() * 1e3);
            let step = mapper.last_step().clone();
            let t = std::time::Instant::now();
            if let Some(retired) = mapper.take_retired_map() {
                let uploads = self.policy.on_map_retired(&retired, timestamp)?;
                self.retired.push(retired);
                self.send_all(uploads)?;
            }
            let mapper = self
                .mapper
                .as_ref()
                .ok_or_else(|| PipelineError::Link("local mapping vanished".into()))?;
            let uploads = self
                .policy
                .on_mapping_step(mapper.map(), &step, timestamp)?;
            self.send_all(uploads)?;
            if let Some(keyframe) = step.keyframe {
                self.detect_loop(keyframe, timestamp)?;
            }
            sync_s += t.elapsed().as_secs_f64();
            self.mapping_steps.push(step);
            if let Some(snapshot) = snapshot {
                self.tracker.set_snapshot(snapshot);
            }
        }
        let t = std::time::Instant::now();
        let empty = Map::default();
        let map = match (&self.mapper, &self.edge_map) {
            (Some(m), _) => m.map(),
            (None, Some(e)) => e,
            (None, None) => &empty,
        };
        let uploads = self.policy.on_frame(map, timestamp)?;
        self.send_all(uploads)?;
        sync_s += t.elapsed().as_secs_f64();
        self.sync_ms.push(sync_s * 1e3);
        if let Some(initial) = result.initial_frame {
            self.relative.push(initial);
        }
        if let Some(relative) = result.relative {
            self.relative.push(relative);
        }
        place_late_frames(&result, &mut self.frames, &mut self.relative);
        self.frames.push(FrameRecord {
            result: result.clone(),
            received,
            late: false,
        });
        Ok(result)
    }

    /// Event 1 into the policy: `hint` names the query keyframe and its candidates.
    pub fn loop_candidate(&mut self, hint: &LoopHint) -> Result<(), PipelineError> {
        let map = match (&self.mapper, &self.edge_map) {
            (Some(m), _) => m.map(),
            (None, Some(e)) => e,
            (None, None) => return Ok(()),
        };
        let uploads = self.policy.on_loop_candidate(map, hint, self.last_time)?;
        self.send_all(uploads)
    }

    /// The loop detector takes the keyframe local mapping just processed; a consistent
    /// candidate is Event 1.
    fn detect_loop(&mut self, keyframe: map::KeyframeId, now: f64) -> Result<(), PipelineError> {
        let (Some(loops), Some(mapper)) = (self.loops.as_mut(), self.mapper.as_ref()) else {
            return Ok(());
        };
        let map = mapper.map();
        if map.keyframe(keyframe).is_none() {
            // Culled within its own step.
            return Ok(());
        }
        let start = std::time::Instant::now();
        let event = loops.detector.process(map, keyframe)?;
        loops.detect_ms.push(start.elapsed().as_secs_f64() * 1e3);
        let Some(event) = event else {
            return Ok(());
        };
        let mut candidates: Vec<map::KeyframeId> =
            event.candidates.iter().map(|c| c.keyframe).collect();
        if let Some(settings) = &loops.screening {
            let start = std::time::Instant::now();
            loops.feature_vectors.retain_in(map);
            let screening = loop_closing::screen_loop(
                map,
                event.query,
                &candidates,
                loops.detector.vocabulary(),
                settings,
                &mut loops.feature_vectors,
            );
            loops.screen_ms.push(start.elapsed().as_secs_f64() * 1e3);
            if screening.passed.is_empty() {
                loops.screened_out += 1;
                return Ok(());
            }
            candidates = screening.passed.into_iter().map(|(k, _)| k).collect();
        }
        loops.events += 1;
        loops.candidates += candidates.len();
        let hint = LoopHint {
            query: event.query,
            candidates,
            camera: self.camera,
        };
        let uploads = self.policy.on_loop_candidate(map, &hint, now)?;
        self.send_all(uploads)
    }

    /// Loop corrections from the edge, applied between frames (the tracker picks the new
    /// snapshot up before this frame and re-places its last frame on its corrected reference).
    fn take_corrections(&mut self, frame_index: usize) -> Result<(), PipelineError> {
        let updates = self.link.map_updates()?;
        for payload in updates {
            let Some(loops) = self.loops.as_mut() else {
                self.bad_map_updates += 1;
                eprintln!("sync: a map update arrived with loop closing off: ignored");
                continue;
            };
            let correction = match LoopCorrection::decode(&payload) {
                Ok(c) => c,
                Err(e) => {
                    self.bad_map_updates += 1;
                    loops.refused.push(format!("undecodable: {e}"));
                    eprintln!("sync: map update not used: {e}");
                    continue;
                }
            };
            // The policies number maps from 0, one more per map given up.
            let active = self.retired.len() as u32;
            if correction.map_id != active {
                loops.refused.push(format!(
                    "correction of map {} arrived while map {active} is active",
                    correction.map_id
                ));
                continue;
            }
            let Some(mapper) = self.mapper.as_mut() else {
                continue;
            };
            match mapper.apply_correction(&correction.correction) {
                Ok((applied, snapshot)) => {
                    self.tracker.set_snapshot(snapshot);
                    loops.detector.loop_closed();
                    loops.applied.push((frame_index, applied));
                    self.map_updates_applied += 1;
                    eprintln!(
                        "sync: loop {} ↔ {} corrected (map version {}): {} keyframes set, {} moved, {} points set, {} moved, {} fused",
                        correction.query,
                        correction.candidate,
                        correction.version,
                        applied.keyframes_set,
                        applied.keyframes_moved,
                        applied.points_set,
                        applied.points_moved,
                        applied.points_fused
                    );
                }
                Err(e) => {
                    self.bad_map_updates += 1;
                    loops.refused.push(format!("not applied: {e}"));
                    eprintln!("sync: loop correction not applied: {e}");
                }
            }
        }
        Ok(())
    }

    fn take_map_updates(&mut self) -> Result<(), PipelineError> {
        for payload in self.link.map_updates()? {
            match crate::periodic::rebuild_map_update(
                &payload,
                &self.camera,
                map_codec::ORB_SLAM_LATTICE,
            ) {
                Ok((_, map)) => {
                    self.map_updates_applied += 1;
                    self.tracker
                        .set_snapshot(MapSnapshot::from_map(map.clone()));
                    self.edge_map = Some(map);
                }
                Err(e) => {
                    self.bad_map_updates += 1;
                    eprintln!("sync: map update not used: {e}");
                }
            }
        }
        Ok(())
    }

    /// Ends the run: the policy's last uploads, the link flushed. Returns the run (for
    /// `periodic` its map is the edge's last local map) and the link.
    pub fn finish(self) -> Result<(SlamRun, L), PipelineError> {
        self.finish_counting().map(|(run, link, _)| (run, link))
    }

    /// [`finish`](Self::finish), with the policy's event counts taken after its final
    /// uploads (counted before, `final` would always read 0).
    pub fn finish_counting(mut self) -> Result<(SlamRun, L, EventCounts), PipelineError> {
        let empty = Map::default();
        let map = match (&self.mapper, &self.edge_map) {
            (Some(m), _) => m.map(),
            (None, Some(e)) => e,
            (None, None) => &empty,
        };
        let uploads = self.policy.finish(map, self.last_time)?;
        self.send_all(uploads)?;
        self.link.flush()?;
        if self.mapper.is_none() {
            self.take_map_updates()?;
        } else {
            // A correction that arrives after the last frame still corrects the final map.
            let after_last = self.frames.last().map_or(0, |f| f.result.frame_index + 1);
            self.take_corrections(after_last)?;
        }
        let map = self.device_map().cloned().unwrap_or(empty);
        let run = SlamRun::assemble(
            self.frames,
            &self.relative,
            map,
            self.retired,
            self.mapping_ms,
            self.mapping_steps,
        );
        let events = self.policy.events();
        Ok((run, self.link, events))
    }
}
