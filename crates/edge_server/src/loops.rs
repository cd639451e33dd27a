//! Loop closing on the edge (the paper's Event 1, edge half): a candidate the mobile's detector
//! raised is verified on the agent's map as the edge holds it, corrected (Sim(3) propagation,
//! fusion, essential graph, global BA: `loop_closing`), and the correction goes back to the
//! agent as a [`map_sync::LoopCorrection`].

use std::collections::BTreeMap;
use std::sync::{Arc, OnceLock};
use std::time::Instant;

use features::bow::Vocabulary;
use geometry::PinholeCamera;
use loop_closing::{CorrectionSettings, VerificationSettings, correct_loop, verify_loop};
use map::{KeyframeId, Map, MapCorrection};
use map_sync::{LoopCorrection, ReplicaMap};

use crate::session::to_submap;

/// What loop closing did for one agent.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct LoopStats {
    /// Loop hints received, candidates in them.
    pub hints: u64,
    pub candidates: u64,
    pub verified: u64,
    /// Hints none of whose candidates passed verification.
    pub rejected: u64,
    pub corrected: u64,
    /// Verified loops whose correction failed, or maps that could not be rebuilt.
    pub failed: u64,
    pub verify_ms: Vec<f64>,
    pub correct_ms: Vec<f64>,
    /// The last few reasons (for logs and reports).
    pub last_rejections: Vec<String>,
}

const KEPT_REJECTIONS: usize = 8;

impl LoopStats {
    fn reject(&mut self, why: String) {
        if self.last_rejections.len() == KEPT_REJECTIONS {
            self.last_rejections.remove(0);
        }
        self.last_rejections.push(why);
    }
}

/// One agent's loop closing state: loop edges and versions per map.
#[derive(Debug, Default)]
pub struct LoopCloser {
    loop_edges: BTreeMap<u32, Vec<(KeyframeId, KeyframeId)>>,
    versions: BTreeMap<u32, u64>,
    pub verification: VerificationSettings,
    pub correction: CorrectionSettings,
    pub stats: LoopStats,
}

fn vocabulary() -> Result<Arc<Vocabulary>, String> {
    static VOCABULARY: OnceLock<Result<Arc<Vocabulary>, String>> = OnceLock::new();
    VOCABULARY
        .get_or_init(|| features::bow::default_vocabulary().map_err(|e| e.to_string()))
        .clone()
}

/// The edge's map of `replica` as a [`Map`] the loop-closing calls work on (features are the
/// ones that observe points: what the submaps carry).
fn rebuild(
    replica: &ReplicaMap,
    agent: u32,
    map_id: u32,
    camera: &PinholeCamera,
) -> Result<Map, String> {
    let submap = to_submap(replica, agent, map_id);
    submap
        .to_map(camera, map_codec::ORB_SLAM_LATTICE)
        .map(|r| r.map)
        .map_err(|e| format!("rebuilding map {map_id}: {e}"))
}

/// The correction as the device applies it: every pose and position of the corrected map, and
/// the points fused away (followed through the map's replacement record).
fn correction_of(before: &Map, after: &Map) -> MapCorrection {
    let mut c = MapCorrection {
        keyframes: after
            .keyframes()
            .map(|kf| (kf.id, kf.camera_from_world))
            .collect(),
        points: after.points().map(|p| (p.id, p.position)).collect(),
        fused: Vec::new(),
    };
    for p in before.points() {
        if after.point(p.id).is_none()
            && let Some(survivor) = after.resolve(p.id)
            && survivor != p.id
        {
            c.fused.push((p.id, survivor));
        }
    }
    c
}

/// A loop hint taken, with what its verification and correction need: the edge's map as it
/// stood when the hint arrived, rebuilt, and the loop edges known then.
pub struct LoopWork {
    map_id: u32,
    query: u64,
    candidates: Vec<KeyframeId>,
    map: Map,
    vocabulary: Arc<Vocabulary>,
    edges: Vec<(KeyframeId, KeyframeId)>,
    verification: VerificationSettings,
    correction: CorrectionSettings,
}

/// What [`LoopWork::run`] found.
pub struct LoopOutcome {
    map_id: u32,
    query: u64,
    verify_ms: f64,
    correct_ms: Option<f64>,
    result: Result<(Map, loop_closing::CorrectedMap, KeyframeId), String>,
    rejected: bool,
}

impl LoopOutcome {
    pub fn map_id(&self) -> u32 {
        self.map_id
    }
}

impl LoopWork {
    /// Verification and correction: no shared state, so it can run beside the message loop.
    pub fn run(self) -> LoopOutcome {
        let start = Instant::now();
        let verified = verify_loop(
            &self.map,
            KeyframeId(self.query),
            &self.candidates,
            &self.vocabulary,
            &self.verification,
        );
        let verify_ms = start.elapsed().as_secs_f64() * 1e3;
        let mut outcome = LoopOutcome {
            map_id: self.map_id,
            query: self.query,
            verify_ms,
            correct_ms: None,
            result: Err(String::new()),
            rejected: false,
        };
        let verified = match verified {
            Ok(v) => v,
            Err(rejections) => {
                let why: Vec<String> = rejections
                    .iter()
                    .map(|(c, r)| format!("KF{} ↔ {c}: {r}", self.query))
                    .collect();
                outcome.rejected = true;
                outcome.result = Err(why.join("; "));
                return outcome;
            }
        };
        let start = Instant::now();
        let corrected = correct_loop(&self.map, &verified, &self.edges, &self.correction);
        outcome.correct_ms = Some(start.elapsed().as_secs_f64() * 1e3);
        outcome.result = match corrected {
            Ok(c) => Ok((self.map, c, verified.candidate)),
            Err(e) => Err(format!(
                "KF{} ↔ {}: correction failed: {e}",
                self.query, verified.candidate
            )),
        };
        outcome
    }
}

impl LoopCloser {
    /// Takes a hint on map `map_id` of `replica`: `None` when there is nothing to verify (the
    /// failure is counted).
    pub fn prepare(
        &mut self,
        replica: &ReplicaMap,
        agent: u32,
        map_id: u32,
        query: u64,
        candidates: &[u64],
        camera: &PinholeCamera,
    ) -> Option<LoopWork> {
        self.stats.hints += 1;
        self.stats.candidates += candidates.len() as u64;
        let vocabulary = match vocabulary() {
            Ok(v) => v,
            Err(e) => {
                self.stats.failed += 1;
                self.stats.reject(format!("no vocabulary: {e}"));
                return None;
            }
        };
        let map = match rebuild(replica, agent, map_id, camera) {
            Ok(m) => m,
            Err(e) => {
                self.stats.failed += 1;
                self.stats.reject(e);
                return None;
            }
        };
        Some(LoopWork {
            map_id,
            query,
            candidates: candidates.iter().map(|&c| KeyframeId(c)).collect(),
            map,
            vocabulary,
            edges: self.loop_edges.get(&map_id).cloned().unwrap_or_default(),
            verification: self.verification.clone(),
            correction: self.correction.clone(),
        })
    }

    /// Counts what `outcome` found and, for a corrected loop, corrects `replica` (the map as
    /// it stands now: keyframes and points that arrived since the hint keep their values
    /// until the device sends them corrected) and returns the correction for the device.
    pub fn finish(
        &mut self,
        replica: Option<&mut ReplicaMap>,
        outcome: LoopOutcome,
    ) -> Option<LoopCorrection> {
        self.stats.verify_ms.push(outcome.verify_ms);
        if let Some(ms) = outcome.correct_ms {
            self.stats.verified += 1;
            self.stats.correct_ms.push(ms);
        }
        let (map, corrected, candidate) = match outcome.result {
            Ok(r) => r,
            Err(why) => {
                if outcome.rejected {
                    self.stats.rejected += 1;
                } else {
                    self.stats.failed += 1;
                }
                self.stats.reject(why);
                return None;
            }
        };
        let Some(replica) = replica else {
            self.stats.failed += 1;
            self.stats.reject(format!(
                "map {} is gone: correction dropped",
                outcome.map_id
            ));
            return None;
        };
        self.stats.corrected += 1;
        self.loop_edges
            .insert(outcome.map_id, corrected.loop_edges.clone());
        let version = self.versions.entry(outcome.map_id).or_insert(0);
        *version += 1;
        let correction = correction_of(&map, &corrected.map);
        replica.apply_correction(&correction);
        Some(LoopCorrection {
            map_id: outcome.map_id,
            version: *version,
            query: outcome.query,
            candidate: candidate.0,
            correction,
        })
    }

    /// Verifies the candidates of `query` in map `map_id` of `replica` and corrects the first
    /// that passes, all at once. `None`: rejected (counted, reasons kept). The replica is
    /// corrected in place when a correction is returned.
    pub fn close(
        &mut self,
        replica: &mut ReplicaMap,
        agent: u32,
        map_id: u32,
        query: u64,
        candidates: &[u64],
        camera: &PinholeCamera,
    ) -> Option<LoopCorrection> {
        let work = self.prepare(replica, agent, map_id, query, candidates, camera)?;
        self.finish(Some(replica), work.run())
    }

    pub fn stats_json(&self) -> serde_json::Value {
        let p = |ms: &[f64]| {
            let s = eval::LatencyStats::from_samples(ms);
            let f = |v: f64| {
                if v.is_finite() {
                    serde_json::json!(v)
                } else {
                    serde_json::Value::Null
                }
            };
            serde_json::json!({"p50": f(s.p50), "p95": f(s.p95), "max": f(s.max), "count": s.count})
        };
        serde_json::json!({
            "hints": self.stats.hints,
            "candidates": self.stats.candidates,
            "verified": self.stats.verified,
            "rejected": self.stats.rejected,
            "corrected": self.stats.corrected,
            "failed": self.stats.failed,
            "verify_ms": p(&self.stats.verify_ms),
            "correct_ms": p(&self.stats.correct_ms),
            "last_rejections": self.stats.last_rejections,
        })
    }
}
