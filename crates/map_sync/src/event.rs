//! The paper's event-responsive map synchronisation (§III-B).

use std::collections::{BTreeSet, VecDeque};

use local_ba::StepReport;
use map::{KeyframeId, Map, MapPointId};
use map_codec::{CodecConfig, Submap, TrimConfig};

use crate::fingerprint::{self, Synced};
use crate::messages::{SubmapUpload, UploadEvent};
use crate::{EventCounts, SyncError, SyncPolicy, Upload, UploadKind};

/// "We upload such a submap when it contains more than 20 keyframes (Event #2)."
pub const STABLE_SUBMAP_KEYFRAMES: usize = 20;
/// A keyframe local BA has not touched for this many mapping steps has "cooled down". Local
/// BA optimises the new keyframe and its covisible keyframes; on the synthetic sequences and
/// KITTI a keyframe stays in those windows for about 5–10 later keyframes, so 10 steps without
/// a touch means it has left the active region (the paper gives no number).
pub const COOL_DOWN_STEPS: u64 = 10;

/// Settings of [`EventPolicy`].
#[derive(Clone, Debug)]
pub struct EventConfig {
    pub codec: CodecConfig,
    /// Map point trimming (§III-C); `None` sends every point.
    pub trim: Option<TrimConfig>,
    pub stable_keyframes: usize,
    pub cool_down_steps: u64,
    /// With trimming, what Event 1 sends of the points trimming left out. Why: trimmed uploads
    /// alone starved the edge's verification (warehouse-loop?laps=2: 99 of 100 hints
    /// rejected, 41–76 projection matches of the 50 and 80 needed), and sending every upload
    /// untrimmed cost 4.5× the bytes on a sequence with no loop.
    pub loop_upload: LoopUpload,
}

/// What Event 1 adds, untrimmed, to the trimmed upload of everything not yet synced. Measured
/// with `scripts/loops.py` (wifi, one run each, 2026-12-25; refined ATE, MB up):
/// warehouse-figure8 untrimmed uploads 0.0340 m / 3.76 MB, `Windows` 0.0466 / 1.76, `Map`
/// (before later uploads went untrimmed too) 0.0334 / 4.70; warehouse-loop?laps=3 0.0119 /
/// 1.78, 0.0210 / 1.04, 0.0118 / 1.75; warehouse-drive (no hint raised) 0.94 MB untrimmed,
/// 0.21 with either. `Windows` verifies as many loops but corrects them on a trimmed map,
/// and the global BA on it is worse; `Map` is the default.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LoopUpload {
    /// Nothing: the edge verifies and corrects on the trimmed map.
    Trimmed,
    /// The keyframes the edge's verification reads ([`verification_window`] with this many
    /// covisible keyframes each) with every point they observe.
    Windows(usize),
    /// Every keyframe with a point trimming left out, and every later upload of the map
    /// untrimmed: the edge then holds the whole map it corrects.
    Map,
}

impl LoopUpload {
    /// [`LoopUpload::Windows`] as wide as verification's own window.
    pub fn verification_windows() -> Self {
        Self::Windows(loop_closing::VerificationSettings::default().window)
    }
}

impl Default for EventConfig {
    fn default() -> Self {
        Self {
            codec: CodecConfig::default(),
            trim: Some(TrimConfig::default()),
            stable_keyframes: STABLE_SUBMAP_KEYFRAMES,
            cool_down_steps: COOL_DOWN_STEPS,
            loop_upload: LoopUpload::Map,
        }
    }
}

/// Event-responsive sync; see the crate documentation.
#[derive(Debug)]
pub struct EventPolicy {
    agent: u32,
    config: EventConfig,
    map_id: u32,
    step: u64,
    /// Front: most recently touched. (keyframe, step of its last touch.)
    lru: VecDeque<(KeyframeId, u64)>,
    stable: BTreeSet<KeyframeId>,
    synced: Synced,
    /// Points the device holds that trimming left out of their last upload (the edge lacks
    /// them, or holds an older version).
    trimmed_out: BTreeSet<MapPointId>,
    /// [`LoopUpload::Map`] after a hint: the rest of this map goes up untrimmed.
    untrimmed_after_loop: bool,
    events: EventCounts,
}

impl EventPolicy {
    pub fn new(agent: u32, config: EventConfig) -> Self {
        Self {
            agent,
            config,
            map_id: 0,
            step: 0,
            lru: VecDeque::new(),
            stable: BTreeSet::new(),
            synced: Synced::default(),
            trimmed_out: BTreeSet::new(),
            untrimmed_after_loop: false,
            events: EventCounts::default(),
        }
    }

    /// Points trimming left out of their last upload (for tests and logs).
    pub fn trimmed_out_len(&self) -> usize {
        self.trimmed_out.len()
    }

    /// Keyframes in the stable submap now (for tests and logs).
    pub fn stable_len(&self) -> usize {
        self.stable.len()
    }

    fn touch(&mut self, id: KeyframeId) {
        self.lru.retain(|(k, _)| *k != id);
        self.stable.remove(&id);
        self.lru.push_front((id, self.step));
    }

    /// Uploads the dirty ones of `keyframes` (with the points they observe); with `everything`
    /// also the dirty points no uploaded keyframe observes. `None` when nothing changed.
    fn upload(
        &mut self,
        map: &Map,
        keyframes: impl IntoIterator<Item = KeyframeId>,
        everything: bool,
        event: UploadEvent,
        now: f64,
    ) -> Result<Option<Upload>, SyncError> {
        let chosen: Vec<KeyframeId> = keyframes
            .into_iter()
            .filter(|k| {
                map.keyframe(*k)
                    .is_some_and(|kf| self.synced.keyframe_dirty(map, kf))
            })
            .collect();
        let mut submap =
            Submap::from_map_keyframes(map, &chosen, self.agent, self.map_id, map.epoch());
        if everything {
            let present: BTreeSet<u64> = submap.points.iter().map(|p| p.id).collect();
            let mut extra: Vec<_> = map
                .points()
                .filter(|p| !present.contains(&p.id.0) && self.synced.point_dirty(p))
                .map(|p| map_codec::MapPoint {
                    id: p.id.0,
                    position: [
                        p.position.x as f32,
                        p.position.y as f32,
                        p.position.z as f32,
                    ],
                    descriptor: p.descriptor,
                })
                .collect();
            submap.points.append(&mut extra);
            submap.points.sort_by_key(|p| p.id);
        }
        let (removed_keyframes, removed_points) = self.synced.removed(map);
        if submap.keyframes.is_empty()
            && submap.points.is_empty()
            && removed_keyframes.is_empty()
            && removed_points.is_empty()
        {
            return Ok(None);
        }
        let trim = self.config.trim.filter(|_| !self.untrimmed_after_loop);
        let codec = match &trim {
            Some(trim) if !submap.keyframes.is_empty() => {
                let (bytes, _, kept) =
                    map_codec::encode_trimmed_with_submap(&submap, trim, &self.config.codec)?;
                let kept: BTreeSet<u64> = kept.points.iter().map(|p| p.id).collect();
                for p in &submap.points {
                    if kept.contains(&p.id) {
                        self.trimmed_out.remove(&MapPointId(p.id));
                    } else {
                        self.trimmed_out.insert(MapPointId(p.id));
                    }
                }
                bytes
            }
            _ => {
                for p in &submap.points {
                    self.trimmed_out.remove(&MapPointId(p.id));
                }
                map_codec::encode(&submap, &self.config.codec)?
            }
        };
        let changed_at = chosen
            .iter()
            .filter_map(|k| self.synced.dirty_since.get(k))
            .fold(now, |a, &b| a.min(b));
        for &k in &chosen {
            if let Some(kf) = map.keyframe(k) {
                self.synced
                    .keyframes
                    .insert(k, fingerprint::keyframe(map, kf));
            }
            self.synced.dirty_since.remove(&k);
        }
        // Trimmed points count as sent: trimming decided the edge does without them (until
        // they change).
        for p in &submap.points {
            if let Some(point) = map.point(MapPointId(p.id)) {
                self.synced
                    .points
                    .insert(point.id, fingerprint::point(point));
            }
        }
        Ok(Some(Upload {
            kind: UploadKind::Submap,
            payload: SubmapUpload {
                event,
                map_id: self.map_id,
                removed_keyframes,
                removed_points,
                codec,
            }
            .encode(),
            changed_at,
            keyframes: submap.keyframes.len(),
            points: submap.points.len(),
        }))
    }

    /// The keyframes of [`EventConfig::loop_upload`] that observe a point the edge lacks, sent
    /// untrimmed with every point they observe.
    fn verification_supplement(
        &mut self,
        map: &Map,
        hint: &crate::LoopHint,
        now: f64,
    ) -> Result<Option<Upload>, SyncError> {
        self.trimmed_out.retain(|p| map.point(*p).is_some());
        if self.trimmed_out.is_empty() {
            return Ok(None);
        }
        let keyframes: BTreeSet<KeyframeId> = match self.config.loop_upload {
            LoopUpload::Trimmed => return Ok(None),
            LoopUpload::Windows(window) => verification_window(map, hint, window),
            LoopUpload::Map => map.keyframe_ids().collect(),
        };
        let chosen: Vec<KeyframeId> = keyframes
            .into_iter()
            .filter(|k| {
                map.keyframe(*k).is_some_and(|kf| {
                    kf.points()
                        .iter()
                        .flatten()
                        .any(|p| self.trimmed_out.contains(p))
                })
            })
            .collect();
        if chosen.is_empty() {
            return Ok(None);
        }
        let submap = Submap::from_map_keyframes(map, &chosen, self.agent, self.map_id, map.epoch());
        let codec = map_codec::encode(&submap, &self.config.codec)?;
        for p in &submap.points {
            self.trimmed_out.remove(&MapPointId(p.id));
        }
        Ok(Some(Upload {
            kind: UploadKind::Submap,
            payload: SubmapUpload {
                event: UploadEvent::Loop,
                map_id: self.map_id,
                removed_keyframes: Vec::new(),
                removed_points: Vec::new(),
                codec,
            }
            .encode(),
            changed_at: now,
            keyframes: submap.keyframes.len(),
            points: submap.points.len(),
        }))
    }

    fn everything(
        &mut self,
        map: &Map,
        event: UploadEvent,
        now: f64,
    ) -> Result<Vec<Upload>, SyncError> {
        let all: Vec<KeyframeId> = map.keyframe_ids().collect();
        let upload = self.upload(map, all, true, event, now)?;
        self.stable.clear();
        Ok(upload.into_iter().collect())
    }
}

impl SyncPolicy for EventPolicy {
    fn name(&self) -> &'static str {
        "event"
    }

    fn on_mapping_step(
        &mut self,
        map: &Map,
        step: &StepReport,
        now: f64,
    ) -> Result<Vec<Upload>, SyncError> {
        self.step += 1;
        self.synced.note_dirty(map, now);
        let known: BTreeSet<KeyframeId> = self
            .lru
            .iter()
            .map(|(k, _)| *k)
            .chain(self.stable.iter().copied())
            .collect();
        // Keyframes of an initial map arrive without a step of their own.
        for id in map
            .keyframe_ids()
            .filter(|k| !known.contains(k))
            .collect::<Vec<_>>()
        {
            self.touch(id);
        }
        let touched = step.keyframe.into_iter().chain(
            step.ba
                .iter()
                .flat_map(|b| b.local_keyframes.iter().copied()),
        );
        for id in touched.collect::<Vec<_>>() {
            if map.keyframe(id).is_some() {
                self.touch(id);
            }
        }
        self.lru.retain(|(k, _)| map.keyframe(*k).is_some());
        self.stable.retain(|k| map.keyframe(*k).is_some());
        while let Some(&(k, last)) = self.lru.back() {
            if last + self.config.cool_down_steps > self.step {
                break;
            }
            self.lru.pop_back();
            self.stable.insert(k);
        }
        let dirty: Vec<KeyframeId> = self
            .stable
            .iter()
            .copied()
            .filter(|k| {
                map.keyframe(*k)
                    .is_some_and(|kf| self.synced.keyframe_dirty(map, kf))
            })
            .collect();
        if dirty.len() <= self.config.stable_keyframes {
            return Ok(Vec::new());
        }
        self.events.stable += 1;
        let upload = self.upload(map, dirty, false, UploadEvent::Stable, now)?;
        self.stable.clear();
        Ok(upload.into_iter().collect())
    }

    fn on_loop_candidate(
        &mut self,
        map: &Map,
        hint: &crate::LoopHint,
        now: f64,
    ) -> Result<Vec<Upload>, SyncError> {
        self.events.loop_candidates += 1;
        let mut out = self.everything(map, UploadEvent::Loop, now)?;
        if self.config.trim.is_some() {
            out.extend(self.verification_supplement(map, hint, now)?);
            // The edge corrects this map from now on: it gets all of it.
            self.untrimmed_after_loop |= self.config.loop_upload == LoopUpload::Map;
        }
        out.push(Upload {
            kind: UploadKind::Control,
            payload: crate::Control::LoopCandidate {
                map_id: self.map_id,
                query: hint.query.0,
                candidates: hint.candidates.iter().map(|k| k.0).collect(),
                camera: hint.camera,
            }
            .encode(),
            changed_at: now,
            keyframes: 0,
            points: 0,
        });
        Ok(out)
    }

    fn on_map_retired(&mut self, retired: &Map, now: f64) -> Result<Vec<Upload>, SyncError> {
        self.events.new_map += 1;
        self.synced.note_dirty(retired, now);
        let out = self.everything(retired, UploadEvent::NewMap, now)?;
        self.map_id += 1;
        self.lru.clear();
        self.stable.clear();
        self.synced = Synced::default();
        self.trimmed_out.clear();
        self.untrimmed_after_loop = false;
        Ok(out)
    }

    fn finish(&mut self, map: &Map, now: f64) -> Result<Vec<Upload>, SyncError> {
        self.synced.note_dirty(map, now);
        let out = self.everything(map, UploadEvent::Final, now)?;
        self.events.final_uploads += out.len() as u64;
        Ok(out)
    }

    fn events(&self) -> EventCounts {
        self.events
    }
}

/// The keyframes loop verification reads for `hint` (`loop_closing::verify`): the query and
/// its covisible keyframes (their points are the 3-D side of the Sim(3)), each candidate and
/// its `window` covisible keyframes (BoW matching), and the windows around those (any of them
/// may become the reference whose window is projected).
pub fn verification_window(
    map: &Map,
    hint: &crate::LoopHint,
    window: usize,
) -> BTreeSet<KeyframeId> {
    let mut out: BTreeSet<KeyframeId> = std::iter::once(hint.query)
        .chain(map.covisible_keyframes(hint.query, window))
        .collect();
    for &candidate in &hint.candidates {
        let matched: Vec<KeyframeId> = std::iter::once(candidate)
            .chain(map.covisible_keyframes(candidate, window))
            .collect();
        for &k in &matched {
            out.insert(k);
            out.extend(map.covisible_keyframes(k, window));
        }
    }
    out.retain(|k| map.keyframe(*k).is_some());
    out
}
