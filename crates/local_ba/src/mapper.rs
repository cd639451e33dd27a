//! The local-mapping loop body: one call per message from tracking.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use features::bow::Vocabulary;
use map::{Keyframe, Map, MapSnapshot, MappingInput, PointStatistics};

use crate::LocalMappingError;
use crate::culling::{RecentPoint, cull_keyframes, cull_recent_points};
use crate::fusion::fuse_neighbours;
use crate::local_ba::local_bundle_adjustment;
use crate::settings::LocalMappingSettings;
use crate::triangulation::{BowIndex, create_new_points};
use map::StepReport;

/// Local BA needs more than the two keyframes of the initial map, which tracking has already
/// bundle adjusted (ORB-SLAM's `KeyFramesInMap() > 2`).
const MIN_KEYFRAMES_FOR_LOCAL_BA: usize = 3;

/// Owns the map and runs local mapping on it; see the crate documentation.
#[derive(Debug)]
pub struct LocalMapper {
    settings: LocalMappingSettings,
    map: Map,
    /// The map given up by the last reset or re-initialisation, until someone takes it.
    retired: Option<Map>,
    recent: Vec<RecentPoint>,
    /// Direct indices for the triangulation search, when a vocabulary was given.
    bow: Option<BowIndex>,
    /// Keyframes processed since the current map started.
    step: u64,
    abort: Arc<AtomicBool>,
    last: StepReport,
}

impl LocalMapper {
    /// A mapper with `settings`; with `bow_triangulation` it indexes keyframes with the
    /// project's embedded default vocabulary (decoded once; its decoding is tested in
    /// `features`, so a failure here is a broken build, not bad input).
    pub fn new(settings: LocalMappingSettings) -> Self {
        let bow = settings.bow_triangulation.then(|| {
            BowIndex::new(
                features::bow::default_vocabulary()
                    .expect("the embedded default vocabulary decodes (features::bow tests)"),
            )
        });
        Self {
            settings,
            map: Map::new(),
            retired: None,
            recent: Vec::new(),
            bow,
            step: 0,
            abort: Arc::new(AtomicBool::new(false)),
            last: StepReport::default(),
        }
    }

    /// A mapper whose triangulation search pairs only features under the same vocabulary node,
    /// as ORB-SLAM's does (without a vocabulary every unmatched pair is tried).
    pub fn with_vocabulary(settings: LocalMappingSettings, vocabulary: Arc<Vocabulary>) -> Self {
        Self {
            bow: Some(BowIndex::new(vocabulary)),
            ..Self::new(LocalMappingSettings {
                bow_triangulation: false,
                ..settings
            })
        }
    }

    /// [`LocalMapper::new`] after checking the settings.
    pub fn with_checked_settings(
        settings: LocalMappingSettings,
    ) -> Result<Self, LocalMappingError> {
        settings.validate()?;
        if settings.bow_triangulation {
            let vocabulary = features::bow::default_vocabulary()?;
            return Ok(Self::with_vocabulary(settings, vocabulary));
        }
        Ok(Self::new(settings))
    }

    pub fn settings(&self) -> &LocalMappingSettings {
        &self.settings
    }

    /// The map as local mapping currently holds it (empty before the first initial map).
    pub fn map(&self) -> &Map {
        &self.map
    }

    /// "A newer keyframe is waiting" (ORB-SLAM's `mbAbortBA` and `CheckNewKeyFrames`). While it
    /// is set, local BA stops before its next iteration, triangulation stops after the first
    /// neighbour, and fusion, local BA and keyframe culling are skipped if they have not
    /// started. The pipeline owns it: set it *before* queueing a keyframe for local mapping,
    /// clear it when taking a message off the queue to `process` it (and set it again if more
    /// are queued). `process` never changes it.
    pub fn abort_flag(&self) -> Arc<AtomicBool> {
        Arc::clone(&self.abort)
    }

    /// What the last `process` call did.
    pub fn last_step(&self) -> &StepReport {
        &self.last
    }

    /// The map given up by the last [`MappingInput::Reset`] (or by an initial map replacing a
    /// non-empty one), for the sync role to upload; `None` once taken.
    pub fn take_retired_map(&mut self) -> Option<Map> {
        self.retired.take()
    }

    /// Applies a loop correction from the edge to the map and returns the snapshot to publish
    /// (the tracker takes it at its next frame boundary and follows its reference keyframe).
    /// Between two mapping steps, so no step sees half a correction.
    pub fn apply_correction(
        &mut self,
        correction: &map::MapCorrection,
    ) -> Result<(map::CorrectionApplied, MapSnapshot), LocalMappingError> {
        let applied = self.map.apply_correction(correction)?;
        Ok((applied, self.publish()))
    }

    /// Runs one full local-mapping step for the message (insert keyframe → cull recent points →
    /// triangulate new points → fuse duplicates → local BA → keyframe culling) and returns the
    /// snapshot to publish (`None` for a reset: there is nothing to publish until the next
    /// initial map).
    pub fn process(
        &mut self,
        input: MappingInput,
    ) -> Result<Option<MapSnapshot>, LocalMappingError> {
        let start = Instant::now();
        self.last = StepReport::default();
        let published = match input {
            MappingInput::Initial(map) => {
                self.retire();
                self.map = *map;
                Some(self.publish())
            }
            MappingInput::Reset => {
                self.retire();
                None
            }
            MappingInput::Keyframe {
                keyframe,
                statistics,
            } => {
                self.process_keyframe(*keyframe, &statistics)?;
                Some(self.publish())
            }
        };
        self.last.times.total = start.elapsed();
        self.last.n_keyframes = self.map.n_keyframes();
        self.last.n_points = self.map.n_points();
        Ok(published)
    }

    fn retire(&mut self) {
        let old = std::mem::take(&mut self.map);
        if old.n_keyframes() > 0 {
            self.retired = Some(old);
        }
        self.recent.clear();
        if let Some(bow) = &mut self.bow {
            bow.clear();
        }
        self.step = 0;
    }

    fn publish(&mut self) -> MapSnapshot {
        let t = Instant::now();
        let snapshot = self.map.snapshot();
        self.last.times.snapshot = t.elapsed();
        snapshot
    }

    fn process_keyframe(
        &mut self,
        keyframe: Keyframe,
        statistics: &[PointStatistics],
    ) -> Result<(), LocalMappingError> {
        let id = keyframe.id;
        if self.map.n_keyframes() == 0 {
            return Err(LocalMappingError::NotInitialised(id));
        }
        let settings = &self.settings;
        let map = &mut self.map;
        let report = &mut self.last;
        report.keyframe = Some(id);

        let t = Instant::now();
        report.associations_dropped = map.insert_keyframe(keyframe)?;
        for s in statistics {
            map.add_point_statistics(s.point, s.visible, s.found);
        }
        map.update_connections(id)?;
        self.step += 1;
        report.times.insert = t.elapsed();

        let t = Instant::now();
        report.points_culled = cull_recent_points(map, &mut self.recent, self.step, settings)?;
        report.times.point_culling = t.elapsed();

        let t = Instant::now();
        let created = create_new_points(map, id, settings, self.bow.as_mut(), &self.abort)?;
        report.points_created = created.len();
        self.recent
            .extend(created.into_iter().map(|point| RecentPoint {
                point,
                created_at: self.step,
            }));
        report.times.triangulation = t.elapsed();

        let t = Instant::now();
        if self.abort.load(Ordering::Relaxed) {
            report.skipped.push("fusion");
            map.update_connections(id)?;
        } else {
            let counts = fuse_neighbours(map, id, settings)?;
            report.points_fused = counts.points_fused;
            report.observations_fused = counts.observations_added;
        }
        report.times.fusion = t.elapsed();

        if self.abort.load(Ordering::Relaxed) {
            report.skipped.push("local_ba");
            report.skipped.push("keyframe_culling");
            return Ok(());
        }
        let t = Instant::now();
        if map.n_keyframes() >= MIN_KEYFRAMES_FOR_LOCAL_BA {
            report.ba = Some(local_bundle_adjustment(map, id, settings, &self.abort)?);
        }
        report.times.local_ba = t.elapsed();

        let t = Instant::now();
        report.keyframes_culled = cull_keyframes(map, id, settings)?;
        if let Some(bow) = &mut self.bow
            && !report.keyframes_culled.is_empty()
        {
            bow.retain_in(map);
        }
        report.times.keyframe_culling = t.elapsed();
        Ok(())
    }
}
