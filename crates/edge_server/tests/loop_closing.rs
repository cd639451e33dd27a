//! Loop closing across the tiers without the network: the in-process pipeline (event policy,
//! loop detection on the device) hands its uploads straight to an edge [`AgentSession`], whose
//! loop corrections come back as map updates. On a sequence that revisits its start the loop
//! is detected, verified and corrected, the device applies it, and the keyframe trajectory
//! ends closer to the ground truth than the same run with loop closing off; on a route with no
//! revisit nothing is corrected.

use dataset::SpecOptions;
use edge_server::AgentSession;
use eval::{Alignment, Trajectory};
use features::GrayView;
use map_sync::event::{EventConfig, EventPolicy};
use map_sync::network::message_kind;
use map_sync::pipeline::{LoopClosing, PipelineError};
use map_sync::{SyncLink, SyncedSlam, Upload};
use net::{Envelope, MessageKind};

/// The edge's session behind a function call.
struct SessionLink {
    session: AgentSession,
    sequence: u64,
    updates: Vec<Vec<u8>>,
}

impl SyncLink for SessionLink {
    fn send(&mut self, upload: Upload) -> Result<(), PipelineError> {
        self.sequence += 1;
        let envelope = Envelope {
            kind: message_kind(upload.kind),
            agent: self.session.agent(),
            sequence: self.sequence,
            stamp_us: 0,
            payload: upload.payload,
        };
        let mut replies = self
            .session
            .receive(&envelope)
            .map_err(|e| PipelineError::Link(e.to_string()))?;
        // The server's way (verification on a worker thread), waited for so that the run is
        // the same every time.
        if self.session.loops_in_progress() > 0 {
            replies.extend(self.session.poll_loops(true));
        }
        self.updates.extend(
            replies
                .into_iter()
                .filter(|r| r.kind == MessageKind::MapUpdate)
                .map(|r| r.payload),
        );
        Ok(())
    }

    fn map_updates(&mut self) -> Result<Vec<Vec<u8>>, PipelineError> {
        Ok(std::mem::take(&mut self.updates))
    }
}

struct Outcome {
    keyframe_ate: f64,
    tracked: usize,
    frames: usize,
    corrections: usize,
    session: AgentSession,
}

fn run(spec: &str, loop_closing: bool) -> Outcome {
    let sequence = synth::open_sequence(spec, &SpecOptions::default()).unwrap();
    let tracker = tracker::TrackerSettings::new(sequence.camera, 30.0);
    let n_features = tracker.orb.n_features;
    let mut session = AgentSession::new(1, None);
    session.set_background_loops(true);
    let link = SessionLink {
        session,
        sequence: 0,
        updates: Vec::new(),
    };
    let mut slam = SyncedSlam::new(
        tracker,
        local_ba::LocalMappingSettings::default(),
        // Trimmed uploads, and what a raised hint adds by default.
        Box::new(EventPolicy::new(1, EventConfig::default())),
        link,
    )
    .unwrap();
    if loop_closing {
        let vocabulary = features::bow::default_vocabulary().unwrap();
        slam = slam.with_loop_closing(LoopClosing::new(loop_detect::LoopDetector::new(
            vocabulary,
            loop_detect::LoopDetectorSettings {
                max_features: Some(n_features),
                ..loop_detect::LoopDetectorSettings::default()
            },
        )));
    }
    for index in 0..sequence.len() {
        let frame = sequence.frame(index).unwrap();
        let view = GrayView::from_image(&frame.image).unwrap();
        slam.track(frame.index, frame.timestamp, view).unwrap();
    }
    let corrections = slam.loop_closing().map_or(0, |l| l.applied.len());
    let (run, link) = slam.finish().unwrap();
    let mut estimate = Trajectory::default();
    for kf in run.map.keyframes() {
        estimate.push(kf.timestamp, kf.world_from_camera());
    }
    let mut truth = Trajectory::default();
    for (i, pose) in sequence.ground_truth.iter().enumerate() {
        if let Some(pose) = pose {
            truth.push(sequence.timestamps[i], *pose);
        }
    }
    let keyframe_ate = eval::ate(&estimate, &truth, Alignment::Sim3).unwrap().rmse;
    Outcome {
        keyframe_ate,
        tracked: run.online.len(),
        frames: sequence.len(),
        corrections,
        session: link.session,
    }
}

#[test]
fn a_revisit_is_corrected_on_the_edge_and_applied_on_the_device() {
    let spec = "synthetic:warehouse-loop?laps=2";
    let off = run(spec, false);
    let on = run(spec, true);
    let stats = &on.session.loops.stats;
    eprintln!(
        "{spec}: keyframe ATE off {:.4} m, on {:.4} m; tracked {}/{} vs {}/{}; hints {}, verified {}, rejected {}, corrected {}, applied {}; rejections {:?}",
        off.keyframe_ate,
        on.keyframe_ate,
        on.tracked,
        on.frames,
        off.tracked,
        off.frames,
        stats.hints,
        stats.verified,
        stats.rejected,
        stats.corrected,
        on.corrections,
        stats.last_rejections
    );
    assert!(stats.hints > 0, "the device raised no loop candidate");
    assert!(stats.corrected > 0, "the edge corrected no loop");
    assert_eq!(
        on.corrections as u64, stats.corrected,
        "every correction reached the device"
    );
    assert!(
        on.keyframe_ate < off.keyframe_ate,
        "correction did not help: {:.4} m with, {:.4} m without",
        on.keyframe_ate,
        off.keyframe_ate
    );
    assert!(on.tracked + on.frames / 200 >= off.tracked);
}

#[test]
fn a_route_without_revisits_is_never_corrected() {
    let on = run("synthetic:warehouse-drive", true);
    let stats = &on.session.loops.stats;
    eprintln!(
        "warehouse-drive: hints {}, verified {}, rejected {}, corrected {}; {:?}",
        stats.hints, stats.verified, stats.rejected, stats.corrected, stats.last_rejections
    );
    assert_eq!(stats.corrected, 0);
    assert_eq!(on.corrections, 0);
}
