//! SwarmMap's Mapit (§3.2, Table 3): map changes as a log of typed operations, aggregated and
//! pushed every [`MAPIT_PERIOD_S`], replayed by the edge.
//!
//! SwarmMap registers hooks on ORB-SLAM's map-changing functions. Our map has no hooks (local
//! mapping owns it and publishes snapshots), so the log of one local-mapping step is the
//! difference between the map before and after it, written as the operations Table 3 lists:
//! `SetPose`/`SetWorldPos`/`UpdateNormalAndDepth` (overwritten), `AddMapPoint`/
//! `AddObservation`/`EraseObservation`/`SetBadFlag` (unique), `IncreaseVisible`/
//! `IncreaseFound` (stackable). Aggregation then does what SwarmMap's does over a period.

use std::collections::{BTreeMap, HashMap};

use local_ba::StepReport;
use map::{KeyframeId, Map, MapPointId};
use map_codec::Descriptor;
use nalgebra::Isometry3;

use crate::messages::PAYLOAD_VERSION;
use crate::replica::{Applied, MapReplica, ReplicaKeyframe, ReplicaPoint};
use crate::wire::{Reader, Writer};
use crate::{EventCounts, PayloadError, SyncError, SyncPolicy, Upload, UploadKind};

/// "Similar to current practice, we empirically set the period to 2s" (SwarmMap, footnote 4).
pub const MAPIT_PERIOD_S: f64 = 2.0;

/// One map operation.
#[derive(Clone, Debug, PartialEq)]
pub enum MapOp {
    /// A new keyframe with every feature (later observations name features by index).
    AddKeyframe {
        id: u64,
        pose: Isometry3<f64>,
        features: Vec<([f32; 2], Descriptor)>,
    },
    SetKeyframePose {
        id: u64,
        pose: Isometry3<f64>,
    },
    EraseKeyframe {
        id: u64,
    },
    AddPoint {
        id: u64,
        position: [f32; 3],
        descriptor: Descriptor,
    },
    SetPointPosition {
        id: u64,
        position: [f32; 3],
    },
    SetPointDescriptor {
        id: u64,
        descriptor: Descriptor,
    },
    AddObservation {
        point: u64,
        keyframe: u64,
        feature: u32,
    },
    EraseObservation {
        point: u64,
        keyframe: u64,
    },
    ErasePoint {
        id: u64,
    },
    IncreaseVisible {
        point: u64,
        n: u32,
    },
    IncreaseFound {
        point: u64,
        n: u32,
    },
}

/// How an operation aggregates (SwarmMap's Table 3 types).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
enum Class {
    /// Only the last one on the same element counts.
    Overwritten(u8, u64),
    /// Ones on the same element add up.
    Stackable(u8, u64),
    Unique,
}

impl MapOp {
    fn tag(&self) -> u8 {
        match self {
            MapOp::AddKeyframe { .. } => 1,
            MapOp::SetKeyframePose { .. } => 2,
            MapOp::EraseKeyframe { .. } => 3,
            MapOp::AddPoint { .. } => 4,
            MapOp::SetPointPosition { .. } => 5,
            MapOp::SetPointDescriptor { .. } => 6,
            MapOp::AddObservation { .. } => 7,
            MapOp::EraseObservation { .. } => 8,
            MapOp::ErasePoint { .. } => 9,
            MapOp::IncreaseVisible { .. } => 10,
            MapOp::IncreaseFound { .. } => 11,
        }
    }

    fn class(&self) -> Class {
        let t = self.tag();
        match *self {
            MapOp::SetKeyframePose { id, .. }
            | MapOp::SetPointPosition { id, .. }
            | MapOp::SetPointDescriptor { id, .. } => Class::Overwritten(t, id),
            MapOp::IncreaseVisible { point, .. } | MapOp::IncreaseFound { point, .. } => {
                Class::Stackable(t, point)
            }
            _ => Class::Unique,
        }
    }

    fn write(&self, w: &mut Writer) {
        w.u8(self.tag());
        match self {
            MapOp::AddKeyframe { id, pose, features } => {
                w.u64(*id);
                w.pose(pose);
                w.len(features.len());
                for (k, d) in features {
                    w.f32(k[0]);
                    w.f32(k[1]);
                    w.raw(d);
                }
            }
            MapOp::SetKeyframePose { id, pose } => {
                w.u64(*id);
                w.pose(pose);
            }
            MapOp::EraseKeyframe { id } | MapOp::ErasePoint { id } => w.u64(*id),
            MapOp::AddPoint {
                id,
                position,
                descriptor,
            } => {
                w.u64(*id);
                position.iter().for_each(|v| w.f32(*v));
                w.raw(descriptor);
            }
            MapOp::SetPointPosition { id, position } => {
                w.u64(*id);
                position.iter().for_each(|v| w.f32(*v));
            }
            MapOp::SetPointDescriptor { id, descriptor } => {
                w.u64(*id);
                w.raw(descriptor);
            }
            MapOp::AddObservation {
                point,
                keyframe,
                feature,
            } => {
                w.u64(*point);
                w.u64(*keyframe);
                w.u32(*feature);
            }
            MapOp::EraseObservation { point, keyframe } => {
                w.u64(*point);
                w.u64(*keyframe);
            }
            MapOp::IncreaseVisible { point, n } | MapOp::IncreaseFound { point, n } => {
                w.u64(*point);
                w.u32(*n);
            }
        }
    }

    fn read(r: &mut Reader<'_>) -> Result<MapOp, PayloadError> {
        let position = |r: &mut Reader<'_>| -> Result<[f32; 3], PayloadError> {
            Ok([r.f32()?, r.f32()?, r.f32()?])
        };
        Ok(match r.u8()? {
            1 => {
                let id = r.u64()?;
                let pose = r.pose()?;
                let n = r.len(40)?;
                let mut features = Vec::with_capacity(n);
                for _ in 0..n {
                    features.push(([r.f32()?, r.f32()?], r.array::<32>()?));
                }
                MapOp::AddKeyframe { id, pose, features }
            }
            2 => MapOp::SetKeyframePose {
                id: r.u64()?,
                pose: r.pose()?,
            },
            3 => MapOp::EraseKeyframe { id: r.u64()? },
            4 => MapOp::AddPoint {
                id: r.u64()?,
                position: position(r)?,
                descriptor: r.array::<32>()?,
            },
            5 => MapOp::SetPointPosition {
                id: r.u64()?,
                position: position(r)?,
            },
            6 => MapOp::SetPointDescriptor {
                id: r.u64()?,
                descriptor: r.array::<32>()?,
            },
            7 => MapOp::AddObservation {
                point: r.u64()?,
                keyframe: r.u64()?,
                feature: r.u32()?,
            },
            8 => MapOp::EraseObservation {
                point: r.u64()?,
                keyframe: r.u64()?,
            },
            9 => MapOp::ErasePoint { id: r.u64()? },
            10 => MapOp::IncreaseVisible {
                point: r.u64()?,
                n: r.u32()?,
            },
            11 => MapOp::IncreaseFound {
                point: r.u64()?,
                n: r.u32()?,
            },
            t => {
                return Err(PayloadError::Invalid {
                    what: "map ops",
                    why: format!("unknown operation {t}"),
                });
            }
        })
    }
}

/// SwarmMap's aggregation over one period: of overwritten operations on the same element only
/// the last is kept, stackable ones on the same element are summed (at the place of the last),
/// unique ones are all kept; the order is otherwise the log's.
pub fn aggregate(log: &[MapOp]) -> Vec<MapOp> {
    let mut keep = vec![false; log.len()];
    let mut seen: HashMap<Class, usize> = HashMap::new();
    let mut sums: HashMap<Class, u32> = HashMap::new();
    for (i, op) in log.iter().enumerate().rev() {
        match op.class() {
            Class::Unique => keep[i] = true,
            c @ Class::Overwritten(..) => {
                if seen.insert(c, i).is_none() {
                    keep[i] = true;
                }
            }
            c @ Class::Stackable(..) => {
                let n = match op {
                    MapOp::IncreaseVisible { n, .. } | MapOp::IncreaseFound { n, .. } => *n,
                    _ => 0,
                };
                *sums.entry(c).or_default() += n;
                if seen.insert(c, i).is_none() {
                    keep[i] = true;
                }
            }
        }
    }
    log.iter()
        .zip(keep)
        .filter(|(_, k)| *k)
        .map(|(op, _)| match (op.class(), op) {
            (c @ Class::Stackable(..), MapOp::IncreaseVisible { point, .. }) => {
                MapOp::IncreaseVisible {
                    point: *point,
                    n: sums[&c],
                }
            }
            (c @ Class::Stackable(..), MapOp::IncreaseFound { point, .. }) => {
                MapOp::IncreaseFound {
                    point: *point,
                    n: sums[&c],
                }
            }
            _ => op.clone(),
        })
        .collect()
}

pub fn encode_ops(map_id: u32, ops: &[MapOp]) -> Vec<u8> {
    let mut w = Writer::default();
    w.u8(PAYLOAD_VERSION);
    w.u32(map_id);
    w.len(ops.len());
    for op in ops {
        op.write(&mut w);
    }
    w.bytes
}

pub fn decode_ops(bytes: &[u8]) -> Result<(u32, Vec<MapOp>), PayloadError> {
    let mut r = Reader::new(bytes, "map ops");
    let v = r.u8()?;
    if v != PAYLOAD_VERSION {
        return Err(PayloadError::Version {
            what: "map ops",
            got: v,
        });
    }
    let map_id = r.u32()?;
    // The smallest operation (an erase) is 9 bytes.
    let n = r.len(9)?;
    let mut ops = Vec::with_capacity(n);
    for _ in 0..n {
        ops.push(MapOp::read(&mut r)?);
    }
    r.finish()?;
    Ok((map_id, ops))
}

/// Replays a pushed log on the edge's replica; operations on elements it does not have are
/// counted and skipped.
pub fn apply(replica: &mut MapReplica, payload: &[u8]) -> Result<Applied, PayloadError> {
    let (map_id, ops) = decode_ops(payload)?;
    let map = replica.map_mut(map_id);
    let mut a = Applied::default();
    for op in ops {
        let ok = match op {
            MapOp::AddKeyframe { id, pose, features } => {
                a.keyframes += 1;
                map.keyframes.insert(
                    id,
                    ReplicaKeyframe {
                        camera_from_world: pose,
                        observations: BTreeMap::new(),
                        features,
                    },
                );
                true
            }
            MapOp::SetKeyframePose { id, pose } => map
                .keyframes
                .get_mut(&id)
                .map(|k| k.camera_from_world = pose)
                .is_some(),
            MapOp::EraseKeyframe { id } => {
                a.removed += 1;
                map.keyframes.remove(&id).is_some()
            }
            MapOp::AddPoint {
                id,
                position,
                descriptor,
            } => {
                a.points += 1;
                map.points.insert(
                    id,
                    ReplicaPoint {
                        position,
                        descriptor,
                    },
                );
                true
            }
            MapOp::SetPointPosition { id, position } => map
                .points
                .get_mut(&id)
                .map(|p| p.position = position)
                .is_some(),
            MapOp::SetPointDescriptor { id, descriptor } => map
                .points
                .get_mut(&id)
                .map(|p| p.descriptor = descriptor)
                .is_some(),
            MapOp::AddObservation {
                point,
                keyframe,
                feature,
            } => match map.keyframes.get_mut(&keyframe) {
                Some(kf) => match kf.features.get(feature as usize).copied() {
                    Some(f) => {
                        kf.observations.insert(point, f);
                        true
                    }
                    None => false,
                },
                None => false,
            },
            MapOp::EraseObservation { point, keyframe } => map
                .keyframes
                .get_mut(&keyframe)
                .map(|k| k.observations.remove(&point))
                .is_some(),
            MapOp::ErasePoint { id } => {
                a.removed += 1;
                map.points.remove(&id).is_some()
            }
            // The replica keeps no counters; they cross the link all the same.
            MapOp::IncreaseVisible { .. } | MapOp::IncreaseFound { .. } => true,
        };
        if !ok {
            a.skipped += 1;
        }
    }
    Ok(a)
}

/// What the edge was last told of each element.
#[derive(Clone, Debug, Default)]
struct Mirror {
    keyframes: BTreeMap<KeyframeId, (Isometry3<f64>, BTreeMap<MapPointId, usize>)>,
    points: BTreeMap<MapPointId, ([f32; 3], Descriptor, u32, u32)>,
}

fn f32_position(p: &map::MapPoint) -> [f32; 3] {
    [
        p.position.x as f32,
        p.position.y as f32,
        p.position.z as f32,
    ]
}

fn associations(kf: &map::Keyframe, map: &Map) -> BTreeMap<MapPointId, usize> {
    kf.points()
        .iter()
        .enumerate()
        .filter_map(|(i, p)| p.filter(|p| map.point(*p).is_some()).map(|p| (p, i)))
        .collect()
}

impl Mirror {
    /// The operations that turn the mirrored state into `map`'s; the mirror follows.
    fn diff(&mut self, map: &Map) -> Vec<MapOp> {
        let mut ops = Vec::new();
        let mut observation_ops = Vec::new();
        for kf in map.keyframes() {
            let now = associations(kf, map);
            match self.keyframes.get(&kf.id) {
                None => {
                    let f = &kf.features.features;
                    ops.push(MapOp::AddKeyframe {
                        id: kf.id.0,
                        pose: kf.camera_from_world,
                        features: f
                            .keypoints
                            .iter()
                            .zip(&f.descriptors)
                            .map(|(k, d)| ([k.x, k.y], *d))
                            .collect(),
                    });
                    for (p, i) in &now {
                        observation_ops.push(MapOp::AddObservation {
                            point: p.0,
                            keyframe: kf.id.0,
                            feature: *i as u32,
                        });
                    }
                }
                Some((pose, before)) => {
                    if *pose != kf.camera_from_world {
                        ops.push(MapOp::SetKeyframePose {
                            id: kf.id.0,
                            pose: kf.camera_from_world,
                        });
                    }
                    for (p, i) in &now {
                        if before.get(p) != Some(i) {
                            observation_ops.push(MapOp::AddObservation {
                                point: p.0,
                                keyframe: kf.id.0,
                                feature: *i as u32,
                            });
                        }
                    }
                    for p in before.keys() {
                        if !now.contains_key(p) {
                            observation_ops.push(MapOp::EraseObservation {
                                point: p.0,
                                keyframe: kf.id.0,
                            });
                        }
                    }
                }
            }
            self.keyframes.insert(kf.id, (kf.camera_from_world, now));
        }
        let mut points: Vec<&map::MapPoint> = map.points().collect();
        points.sort_unstable_by_key(|p| p.id);
        for p in points {
            let position = f32_position(p);
            match self.points.get(&p.id) {
                None => ops.push(MapOp::AddPoint {
                    id: p.id.0,
                    position,
                    descriptor: p.descriptor,
                }),
                Some(&(pos, desc, visible, found)) => {
                    if pos != position {
                        ops.push(MapOp::SetPointPosition {
                            id: p.id.0,
                            position,
                        });
                    }
                    if desc != p.descriptor {
                        ops.push(MapOp::SetPointDescriptor {
                            id: p.id.0,
                            descriptor: p.descriptor,
                        });
                    }
                    if p.visible > visible {
                        ops.push(MapOp::IncreaseVisible {
                            point: p.id.0,
                            n: p.visible - visible,
                        });
                    }
                    if p.found > found {
                        ops.push(MapOp::IncreaseFound {
                            point: p.id.0,
                            n: p.found - found,
                        });
                    }
                }
            }
            self.points
                .insert(p.id, (position, p.descriptor, p.visible, p.found));
        }
        ops.append(&mut observation_ops);
        let gone_points: Vec<MapPointId> = self
            .points
            .keys()
            .copied()
            .filter(|p| map.point(*p).is_none())
            .collect();
        for p in gone_points {
            self.points.remove(&p);
            ops.push(MapOp::ErasePoint { id: p.0 });
        }
        let gone_keyframes: Vec<KeyframeId> = self
            .keyframes
            .keys()
            .copied()
            .filter(|k| map.keyframe(*k).is_none())
            .collect();
        for k in gone_keyframes {
            self.keyframes.remove(&k);
            ops.push(MapOp::EraseKeyframe { id: k.0 });
        }
        ops
    }
}

/// The overwritable values last pushed, by element.
#[derive(Clone, Debug, Default)]
struct Pushed {
    poses: HashMap<u64, Isometry3<f64>>,
    positions: HashMap<u64, [f32; 3]>,
    descriptors: HashMap<u64, Descriptor>,
}

impl Pushed {
    /// Drops overwriting ops that would set what the edge already has; notes what is sent.
    fn filter(&mut self, ops: Vec<MapOp>) -> Vec<MapOp> {
        ops.into_iter()
            .filter(|op| match op {
                MapOp::AddKeyframe { id, pose, .. } => {
                    self.poses.insert(*id, *pose);
                    true
                }
                MapOp::SetKeyframePose { id, pose } => self.poses.insert(*id, *pose) != Some(*pose),
                MapOp::AddPoint {
                    id,
                    position,
                    descriptor,
                } => {
                    self.positions.insert(*id, *position);
                    self.descriptors.insert(*id, *descriptor);
                    true
                }
                MapOp::SetPointPosition { id, position } => {
                    self.positions.insert(*id, *position) != Some(*position)
                }
                MapOp::SetPointDescriptor { id, descriptor } => {
                    self.descriptors.insert(*id, *descriptor) != Some(*descriptor)
                }
                MapOp::EraseKeyframe { id } => {
                    self.poses.remove(id);
                    true
                }
                MapOp::ErasePoint { id } => {
                    self.positions.remove(id);
                    self.descriptors.remove(id);
                    true
                }
                _ => true,
            })
            .collect()
    }
}

/// Mapit; see the module documentation.
#[derive(Debug, Default)]
pub struct MapitPolicy {
    map_id: u32,
    mirror: Mirror,
    /// What the edge was last pushed of each overwritable value (pose, position, descriptor):
    /// a change and its undo within one period aggregate to an op that changes nothing, which
    /// is not sent.
    pushed: Pushed,
    log: Vec<MapOp>,
    first_logged: Option<f64>,
    next_push: Option<f64>,
    events: EventCounts,
}

impl MapitPolicy {
    pub fn new() -> Self {
        Self::default()
    }

    fn record(&mut self, map: &Map, now: f64) {
        let mut ops = self.mirror.diff(map);
        if !ops.is_empty() {
            self.first_logged.get_or_insert(now);
            self.log.append(&mut ops);
        }
    }

    fn push(&mut self, now: f64) -> Vec<Upload> {
        let mut out = Vec::new();
        if !self.log.is_empty() {
            let ops = self.pushed.filter(aggregate(&self.log));
            let keyframes = ops
                .iter()
                .filter(|o| matches!(o, MapOp::AddKeyframe { .. }))
                .count();
            let points = ops
                .iter()
                .filter(|o| matches!(o, MapOp::AddPoint { .. }))
                .count();
            if !ops.is_empty() {
                out.push(Upload {
                    kind: UploadKind::MapOps,
                    payload: encode_ops(self.map_id, &ops),
                    changed_at: self.first_logged.unwrap_or(now),
                    keyframes,
                    points,
                });
            }
            self.log.clear();
            self.first_logged = None;
        }
        out
    }
}

impl SyncPolicy for MapitPolicy {
    fn name(&self) -> &'static str {
        "mapit"
    }

    fn on_mapping_step(
        &mut self,
        map: &Map,
        _step: &StepReport,
        now: f64,
    ) -> Result<Vec<Upload>, SyncError> {
        self.record(map, now);
        Ok(Vec::new())
    }

    fn on_loop_candidate(
        &mut self,
        _map: &Map,
        _hint: &crate::LoopHint,
        _now: f64,
    ) -> Result<Vec<Upload>, SyncError> {
        // Mapit has no loop event: loops are detected on the edge from what it was pushed.
        Ok(Vec::new())
    }

    fn on_map_retired(&mut self, retired: &Map, now: f64) -> Result<Vec<Upload>, SyncError> {
        self.record(retired, now);
        let out = self.push(now);
        self.map_id += 1;
        self.mirror = Mirror::default();
        self.pushed = Pushed::default();
        Ok(out)
    }

    fn on_frame(&mut self, _map: &Map, now: f64) -> Result<Vec<Upload>, SyncError> {
        let due = *self.next_push.get_or_insert(now + MAPIT_PERIOD_S);
        if now < due {
            return Ok(Vec::new());
        }
        self.next_push = Some(due + MAPIT_PERIOD_S);
        self.events.periodic += 1;
        let mut out = self.push(now);
        // Pull: the edge answers with its own operations since the last pull.
        out.push(Upload {
            kind: UploadKind::Control,
            payload: crate::Control::Pull.encode(),
            changed_at: now,
            keyframes: 0,
            points: 0,
        });
        Ok(out)
    }

    fn finish(&mut self, map: &Map, now: f64) -> Result<Vec<Upload>, SyncError> {
        self.record(map, now);
        let out = self.push(now);
        self.events.final_uploads += out.len() as u64;
        Ok(out)
    }

    fn events(&self) -> EventCounts {
        self.events
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn aggregation_keeps_last_overwritten_sums_stackable_keeps_unique() {
        let p = |x: f32| MapOp::SetPointPosition {
            id: 1,
            position: [x, 0.0, 0.0],
        };
        let log = vec![
            MapOp::AddPoint {
                id: 1,
                position: [0.0; 3],
                descriptor: [0; 32],
            },
            p(1.0),
            MapOp::IncreaseVisible { point: 1, n: 2 },
            p(2.0),
            MapOp::IncreaseVisible { point: 1, n: 3 },
            MapOp::IncreaseVisible { point: 2, n: 1 },
            MapOp::EraseObservation {
                point: 1,
                keyframe: 4,
            },
            MapOp::EraseObservation {
                point: 1,
                keyframe: 4,
            },
            p(3.0),
        ];
        let out = aggregate(&log);
        assert_eq!(
            out,
            vec![
                log[0].clone(),
                MapOp::IncreaseVisible { point: 1, n: 5 },
                MapOp::IncreaseVisible { point: 2, n: 1 },
                log[6].clone(),
                log[7].clone(),
                p(3.0),
            ]
        );
        let bytes = encode_ops(3, &out);
        assert_eq!(decode_ops(&bytes).unwrap(), (3, out));
        for len in 0..bytes.len() {
            assert!(decode_ops(&bytes[..len]).is_err());
        }
    }
}
