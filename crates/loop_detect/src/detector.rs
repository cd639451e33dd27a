//! The loop detector local mapping feeds with its keyframes (ORB-SLAM2's
//! `LoopClosing::DetectLoop`, the mobile half of the paper's progressive cross-tier loop
//! detection).

use std::collections::BTreeSet;
use std::sync::Arc;

use features::bow::{BowVector, Vocabulary};
use map::{KeyframeId, Map};

use crate::LoopDetectError;
use crate::database::{KeyframeDatabase, LoopCandidate};

/// ORB-SLAM2 looks for loops only once the map holds this many keyframes, and again only this
/// many keyframes after the last loop it closed (`mnId < mLastLoopKFid + 10`).
pub const MIN_KEYFRAMES: usize = 10;
/// A candidate group must have been seen this many consecutive times before it is reported
/// (ORB-SLAM2's `mnCovisibilityConsistencyTh = 3`: consistency counts 0, 1, 2, 3, so the group
/// is found for the current keyframe and the three before it).
pub const CONSISTENCY_THRESHOLD: usize = 3;

/// Settings of [`LoopDetector`]; the defaults are ORB-SLAM2's.
#[derive(Clone, Debug, PartialEq)]
pub struct LoopDetectorSettings {
    pub min_keyframes: usize,
    pub keyframes_after_loop: usize,
    pub consistency_threshold: usize,
    /// Words of a keyframe with more features than this come from its strongest this many
    /// (`None`: all). The two keyframes of a monocular initial map carry the initialiser's
    /// doubled feature count: with all of them they share the most words with every later
    /// keyframe, set the common-word bar (0.8 of the best count) that no ordinary keyframe
    /// reaches, and come back as the candidates of most detections — 110 events for 98
    /// keyframes on KITTI 07 with no revisit, each one an Event 1 upload.
    pub max_features: Option<usize>,
}

impl Default for LoopDetectorSettings {
    fn default() -> Self {
        Self {
            min_keyframes: MIN_KEYFRAMES,
            keyframes_after_loop: MIN_KEYFRAMES,
            consistency_threshold: CONSISTENCY_THRESHOLD,
            max_features: None,
        }
    }
}

/// Event 1 of the paper's sync policy: a loop candidate for `query`, to be verified on the edge.
#[derive(Clone, Debug, PartialEq)]
pub struct LoopEvent {
    pub query: KeyframeId,
    /// Candidates whose group was consistent over enough consecutive keyframes, best first.
    pub candidates: Vec<LoopCandidate>,
    /// The lowest BoW score between the query and its covisible keyframes (the bar the
    /// candidates passed).
    pub min_score: f32,
}

/// What one call of [`LoopDetector::process`] found (for logs and reports).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct DetectionReport {
    pub keyframe: Option<KeyframeId>,
    /// Candidates from the database before the consistency check.
    pub raw_candidates: usize,
    /// Candidates that passed the consistency check (the event's).
    pub consistent_candidates: usize,
    /// Detection did not run: too few keyframes in the map or since the last loop.
    pub skipped: bool,
    /// Keyframes erased from the database because the map no longer has them.
    pub erased: usize,
}

/// Loop detection over a keyframe database.
#[derive(Clone)]
pub struct LoopDetector {
    vocabulary: Arc<Vocabulary>,
    database: KeyframeDatabase,
    settings: LoopDetectorSettings,
    /// Covisibility groups of the previous keyframe's candidates and how many consecutive
    /// keyframes each has been seen for.
    consistent_groups: Vec<(BTreeSet<KeyframeId>, usize)>,
    keyframes_since_loop: usize,
    last: DetectionReport,
}

impl std::fmt::Debug for LoopDetector {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LoopDetector")
            .field("vocabulary_words", &self.vocabulary.len())
            .field("keyframes", &self.database.len())
            .field("consistent_groups", &self.consistent_groups.len())
            .finish()
    }
}

impl LoopDetector {
    pub fn new(vocabulary: Arc<Vocabulary>, settings: LoopDetectorSettings) -> Self {
        let database = KeyframeDatabase::new(&vocabulary);
        Self {
            vocabulary,
            database,
            settings,
            consistent_groups: Vec::new(),
            // The first loop may be found as soon as the map is large enough.
            keyframes_since_loop: usize::MAX,
            last: DetectionReport::default(),
        }
    }

    pub fn database(&self) -> &KeyframeDatabase {
        &self.database
    }

    pub fn vocabulary(&self) -> &Arc<Vocabulary> {
        &self.vocabulary
    }

    pub fn settings(&self) -> &LoopDetectorSettings {
        &self.settings
    }

    /// What the last [`LoopDetector::process`] did.
    pub fn last_report(&self) -> &DetectionReport {
        &self.last
    }

    /// The BoW vector the detector stores for a keyframe's descriptors.
    pub fn words(&self, descriptors: &[features::Descriptor]) -> BowVector {
        self.vocabulary.transform(descriptors, 0).0
    }

    /// Forgets a keyframe (culled by local mapping).
    pub fn forget(&mut self, keyframe: KeyframeId) -> bool {
        self.database.erase(keyframe)
    }

    /// Starts over (a new active map).
    pub fn reset(&mut self) {
        self.database.clear();
        self.consistent_groups.clear();
        self.keyframes_since_loop = usize::MAX;
    }

    /// The edge closed a loop at `keyframe`'s time: no new detection for the next
    /// `keyframes_after_loop` keyframes.
    pub fn loop_closed(&mut self) {
        self.keyframes_since_loop = 0;
        self.consistent_groups.clear();
    }

    /// Takes keyframe `keyframe` of `map` (just processed by local mapping): erases keyframes
    /// the map culled, looks for a loop candidate, then adds the keyframe to the database.
    pub fn process(
        &mut self,
        map: &Map,
        keyframe: KeyframeId,
    ) -> Result<Option<LoopEvent>, LoopDetectError> {
        let kf = map
            .keyframe(keyframe)
            .ok_or(LoopDetectError::UnknownKeyframe(keyframe))?;
        if self.database.contains(keyframe) {
            return Err(LoopDetectError::DuplicateKeyframe(keyframe));
        }
        let mut report = DetectionReport {
            keyframe: Some(keyframe),
            erased: self.database.retain_in(map),
            ..DetectionReport::default()
        };
        let features = &kf.features.features;
        let bow = match self.settings.max_features {
            Some(n) if features.len() > n => {
                let mut order: Vec<usize> = (0..features.len()).collect();
                order.sort_by(|&a, &b| {
                    features.keypoints[b]
                        .response
                        .total_cmp(&features.keypoints[a].response)
                        .then(a.cmp(&b))
                });
                let strongest: Vec<features::Descriptor> = order[..n]
                    .iter()
                    .filter_map(|&i| features.descriptors.get(i).copied())
                    .collect();
                self.words(&strongest)
            }
            _ => self.words(&features.descriptors),
        };
        self.keyframes_since_loop = self.keyframes_since_loop.saturating_add(1);
        let event = if map.n_keyframes() < self.settings.min_keyframes
            || self.keyframes_since_loop <= self.settings.keyframes_after_loop
        {
            report.skipped = true;
            None
        } else {
            self.detect(map, keyframe, &bow, &mut report)
        };
        self.database.add(keyframe, bow)?;
        self.last = report;
        Ok(event)
    }

    fn detect(
        &mut self,
        map: &Map,
        keyframe: KeyframeId,
        bow: &BowVector,
        report: &mut DetectionReport,
    ) -> Option<LoopEvent> {
        // The lowest score against the covisible keyframes: a loop candidate must look at least
        // as much like the keyframe as its own neighbours do (ORB-SLAM starts from 1).
        let min_score = map
            .covisible_keyframes(keyframe, usize::MAX)
            .into_iter()
            .filter_map(|k| self.database.bow(k))
            .map(|other| bow.score(other))
            .fold(1.0f32, f32::min);
        let candidates = self.database.loop_candidates(map, keyframe, bow, min_score);
        report.raw_candidates = candidates.len();
        if candidates.is_empty() {
            self.consistent_groups.clear();
            return None;
        }
        let mut enough = Vec::new();
        let mut current_groups: Vec<(BTreeSet<KeyframeId>, usize)> = Vec::new();
        let mut group_taken = vec![false; self.consistent_groups.len()];
        for candidate in &candidates {
            let group: BTreeSet<KeyframeId> = map
                .covisible_keyframes(candidate.keyframe, usize::MAX)
                .into_iter()
                .chain(std::iter::once(candidate.keyframe))
                .collect();
            let mut enough_for_this = false;
            let mut consistent_with_any = false;
            for (i, (previous, consistency)) in self.consistent_groups.iter().enumerate() {
                if previous.is_disjoint(&group) {
                    continue;
                }
                consistent_with_any = true;
                let current = consistency + 1;
                if !group_taken[i] {
                    current_groups.push((group.clone(), current));
                    group_taken[i] = true;
                }
                if current >= self.settings.consistency_threshold && !enough_for_this {
                    enough.push(*candidate);
                    enough_for_this = true;
                }
            }
            if !consistent_with_any {
                current_groups.push((group, 0));
            }
        }
        self.consistent_groups = current_groups;
        report.consistent_candidates = enough.len();
        (!enough.is_empty()).then_some(LoopEvent {
            query: keyframe,
            candidates: enough,
            min_score,
        })
    }
}
