//! Two-view initialisation beside tracking (issue 23): a worker thread owns the initialisation
//! extractor and the [`Initializer`]; the tracking thread only copies each frame's image to it
//! and picks up what it decided. Before the map exists the tracking thread then spends no
//! extraction and no two-view attempt of its own on a frame.

use std::sync::Arc;
use std::sync::mpsc::{self, Receiver, Sender, TryRecvError};
use std::thread::JoinHandle;

use features::{FeatureError, GrayView, OrbExtractor};
use geometry::PinholeCamera;
use map::KeyframeFeatures;

use crate::frame::Frame;
use crate::initializer::{InitOutcome, InitialMap, Initializer};
use crate::tracker::TrackerError;

/// Called first on the worker thread: a deployment places it (cores, scheduling) there. A
/// thread inherits its spawner's placement, which is the tracking core.
pub type WorkerPlacement = Arc<dyn Fn() + Send + Sync>;

/// One frame handed over.
struct Job {
    /// The tracker's initialisation round: a new round starts the initialiser afresh.
    round: u64,
    index: usize,
    timestamp: f64,
    /// Packed rows of the image (the buffer goes back with the answer, for reuse).
    pixels: Vec<u8>,
    width: usize,
    height: usize,
    next_keyframe_id: u64,
}

/// What the worker made of one frame.
pub(crate) struct Decided {
    pub round: u64,
    /// The frame as the worker extracted it (the second keyframe when `outcome` is a map).
    pub frame: Frame,
    pub outcome: Result<InitialMap, InitOutcome>,
    /// The initialiser had a first frame before this one (for the notes, as inline).
    pub had_first: bool,
    pub pixels: Vec<u8>,
}

type Answer = Result<Decided, (u64, Vec<u8>, FeatureError)>;

/// The worker and the one frame it may be working on.
pub(crate) struct InitWorker {
    jobs: Sender<Job>,
    answers: Receiver<Answer>,
    /// Keeps the thread's handle; the thread ends when `jobs` is dropped.
    _thread: JoinHandle<()>,
    /// Round of the frame handed over and not yet answered.
    pending: Option<u64>,
    round: u64,
    spare: Vec<u8>,
}

/// What [`InitWorker::pick_up`] found.
pub(crate) enum PickUp {
    /// Nothing was pending (or only an answer of an abandoned round).
    Idle,
    /// The worker is still on the frame handed over (only without waiting).
    Busy,
    Decided(Box<Decided>),
}

impl InitWorker {
    pub fn spawn(
        extractor: OrbExtractor,
        initializer: Initializer,
        camera: PinholeCamera,
        placement: Option<WorkerPlacement>,
    ) -> std::io::Result<Self> {
        let (jobs, job_inbox) = mpsc::channel::<Job>();
        let (answer_tx, answers) = mpsc::channel::<Answer>();
        let thread = std::thread::Builder::new()
            .name("initialisation".into())
            .spawn(move || {
                if let Some(place) = placement {
                    place();
                }
                work(job_inbox, answer_tx, extractor, initializer, camera);
            })?;
        Ok(Self {
            jobs,
            answers,
            _thread: thread,
            pending: None,
            round: 0,
            spare: Vec::new(),
        })
    }

    /// Abandons the current round: the next frame handed over starts the initialiser afresh;
    /// an answer still to come for the old round is dropped.
    pub fn restart(&mut self) {
        self.round += 1;
    }

    /// The answer to the frame handed over, waiting for it when `wait`.
    pub fn pick_up(&mut self, wait: bool) -> Result<PickUp, TrackerError> {
        loop {
            if self.pending.is_none() {
                return Ok(PickUp::Idle);
            }
            let answer = if wait {
                self.answers.recv().map_err(|_| worker_gone())?
            } else {
                match self.answers.try_recv() {
                    Ok(a) => a,
                    Err(TryRecvError::Empty) => return Ok(PickUp::Busy),
                    Err(TryRecvError::Disconnected) => return Err(worker_gone()),
                }
            };
            self.pending = None;
            match answer {
                Ok(mut decided) => {
                    self.spare = std::mem::take(&mut decided.pixels);
                    if decided.round == self.round {
                        return Ok(PickUp::Decided(Box::new(decided)));
                    }
                }
                Err((round, pixels, e)) => {
                    self.spare = pixels;
                    if round == self.round {
                        return Err(e.into());
                    }
                }
            }
        }
    }

    /// Copies `image` to the worker for the current round.
    pub fn hand_over(
        &mut self,
        index: usize,
        timestamp: f64,
        image: GrayView<'_>,
        next_keyframe_id: u64,
    ) -> Result<(), TrackerError> {
        let mut pixels = std::mem::take(&mut self.spare);
        pixels.clear();
        for y in 0..image.height() {
            pixels.extend_from_slice(image.row(y));
        }
        let job = Job {
            round: self.round,
            index,
            timestamp,
            pixels,
            width: image.width(),
            height: image.height(),
            next_keyframe_id,
        };
        self.jobs.send(job).map_err(|_| worker_gone())?;
        self.pending = Some(self.round);
        Ok(())
    }
}

fn worker_gone() -> TrackerError {
    TrackerError::InitWorker("the initialisation worker stopped".into())
}

fn work(
    jobs: Receiver<Job>,
    answers: Sender<Answer>,
    mut extractor: OrbExtractor,
    mut initializer: Initializer,
    camera: PinholeCamera,
) {
    let mut round = 0;
    while let Ok(job) = jobs.recv() {
        if job.round != round {
            initializer.reset();
            round = job.round;
        }
        let features = GrayView::new(&job.pixels, job.width, job.height)
            .and_then(|view| extractor.extract(view, Some(&camera)));
        let answer = match features {
            Ok(features) => {
                let frame = Frame::new(
                    job.index,
                    job.timestamp,
                    Arc::new(KeyframeFeatures::new(camera, features)),
                );
                let had_first = initializer.has_first_frame();
                let outcome = match initializer.prepare(&frame) {
                    // H and F one after the other: one thread beside tracking, no pool.
                    Ok(attempt) => {
                        let outcome = attempt.sequential().solve(job.next_keyframe_id);
                        initializer.settle(&frame, &outcome);
                        outcome
                    }
                    Err(outcome) => Err(outcome),
                };
                Ok(Decided {
                    round: job.round,
                    frame,
                    outcome,
                    had_first,
                    pixels: job.pixels,
                })
            }
            Err(e) => Err((job.round, job.pixels, e)),
        };
        if answers.send(answer).is_err() {
            return;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use features::{GrayImage, OrbConfig};
    use multiview::InitSettings;

    use crate::initializer::InitQualityGate;

    /// A textured test image: a pseudo-random checkerboard of 8 px blocks.
    fn image(width: usize, height: usize, seed: u64) -> GrayImage {
        let mut state = seed | 1;
        let mut blocks = Vec::new();
        for _ in 0..(width / 8 + 1) * (height / 8 + 1) {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            blocks.push(if state & 1 == 0 { 40u8 } else { 210 });
        }
        let data = (0..width * height)
            .map(|i| blocks[(i / width / 8) * (width / 8 + 1) + (i % width) / 8])
            .collect();
        GrayImage::from_vec(data, width, height).unwrap()
    }

    fn worker() -> InitWorker {
        let camera = PinholeCamera::ideal(320, 240, 300.0, 300.0, 160.0, 120.0).unwrap();
        let extractor = OrbExtractor::new(OrbConfig::default()).unwrap();
        let initializer = Initializer::new(InitSettings::default(), InitQualityGate::default());
        InitWorker::spawn(extractor, initializer, camera, None).unwrap()
    }

    #[test]
    fn answers_the_frame_handed_over_and_drops_abandoned_rounds() {
        let mut worker = worker();
        assert!(matches!(worker.pick_up(true), Ok(PickUp::Idle)));
        let first = image(320, 240, 7);
        worker.hand_over(3, 0.1, first.view(), 0).unwrap();
        // Abandoned before it was picked up: its answer must not come back.
        worker.restart();
        assert!(matches!(worker.pick_up(true), Ok(PickUp::Idle)));
        worker.hand_over(4, 0.2, first.view(), 0).unwrap();
        let Ok(PickUp::Decided(decided)) = worker.pick_up(true) else {
            panic!("no decision for the frame handed over");
        };
        assert_eq!(decided.frame.index, 4);
        assert!(
            !decided.frame.is_empty(),
            "the worker extracted no features"
        );
        // A fresh round: the frame became the first of an attempt.
        assert!(!decided.had_first);
        assert!(matches!(decided.outcome, Err(InitOutcome::Started)));
        assert!(matches!(worker.pick_up(false), Ok(PickUp::Idle)));
    }
}
