//! The submap that goes on the wire, and its canonical ("streamlined") form.

// Point ids → indices on the encoder's path: SipHash lookups measured ≈ 3 % of encoding
// KITTI 07 window 1 (two indexes of 3301 points, 19k lookups each).
use rustc_hash::FxHashMap as HashMap;

use nalgebra::Isometry3;

use crate::error::ModelError;

/// A 256-bit ORB descriptor.
pub type Descriptor = [u8; 32];

/// One detected feature of a keyframe.
#[derive(Debug, Clone, PartialEq)]
pub struct Feature {
    /// Pixel coordinates (x, y).
    pub keypoint: [f32; 2],
    pub descriptor: Descriptor,
    /// The map point this feature observes, if any.
    pub point_id: Option<u64>,
}

/// A covisibility edge of a keyframe: another keyframe and the number of map points they share.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub struct CovisibilityEdge {
    pub keyframe_id: u64,
    pub weight: u32,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Keyframe {
    pub id: u64,
    pub camera_from_world: Isometry3<f64>,
    pub features: Vec<Feature>,
    pub covisibility: Vec<CovisibilityEdge>,
}

#[derive(Debug, Clone, PartialEq)]
pub struct MapPoint {
    pub id: u64,
    /// Position in the world frame.
    pub position: [f32; 3],
    /// Representative descriptor (ORB-SLAM's "distinctive descriptor").
    pub descriptor: Descriptor,
}

/// A set of keyframes and map points of one agent's map. Observations are the features'
/// `point_id`s: feature `f` of keyframe `k` observes point `f.point_id`.
#[derive(Debug, Clone, PartialEq)]
pub struct Submap {
    pub agent_id: u32,
    pub map_id: u32,
    pub epoch: u64,
    pub keyframes: Vec<Keyframe>,
    pub points: Vec<MapPoint>,
}

/// One observation of a map point, by index into the canonical submap.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ObservationRef {
    /// Index of the keyframe in `Submap::keyframes`.
    pub keyframe: u32,
    /// Index of the feature in that keyframe's `features`.
    pub feature: u32,
}

/// Observations grouped by map point (points in the order of `Submap::points`, each list in
/// keyframe order). Built once and shared by the encoder and the trimming.
#[derive(Debug, Clone)]
pub struct ObservationIndex {
    /// `offsets[p]..offsets[p + 1]` indexes `refs` for point `p`.
    pub offsets: Vec<u32>,
    pub refs: Vec<ObservationRef>,
}

impl ObservationIndex {
    pub fn of_point(&self, point: usize) -> &[ObservationRef] {
        let (start, end) = (
            self.offsets[point] as usize,
            self.offsets[point + 1] as usize,
        );
        &self.refs[start..end]
    }

    pub fn num_points(&self) -> usize {
        self.offsets.len().saturating_sub(1)
    }
}

impl Submap {
    /// Number of features that observe a map point.
    pub fn num_observations(&self) -> usize {
        self.keyframes
            .iter()
            .map(|kf| kf.features.iter().filter(|f| f.point_id.is_some()).count())
            .sum()
    }

    /// The canonical form that the codec reproduces exactly (streamlining of §III-C):
    /// features without a map point are dropped; keyframes, points and covisibility edges are
    /// sorted by id; the features of a keyframe are sorted by point id.
    ///
    /// Fails if ids repeat, a feature names a point that is not in the submap, or a keyframe
    /// observes the same point twice.
    pub fn streamlined(&self) -> Result<Submap, ModelError> {
        let mut out = self.clone();
        out.keyframes.sort_by_key(|kf| kf.id);
        out.points.sort_by_key(|p| p.id);
        check_unique_sorted(out.keyframes.iter().map(|kf| kf.id), "keyframe")?;
        check_unique_sorted(out.points.iter().map(|p| p.id), "map point")?;
        out.check_point_ids()?;
        for kf in &mut out.keyframes {
            kf.features.retain(|f| f.point_id.is_some());
            kf.features.sort_by_key(|f| f.point_id);
            if let Some(w) = kf
                .features
                .windows(2)
                .find(|w| w[0].point_id == w[1].point_id)
            {
                return Err(ModelError::DuplicateObservation {
                    keyframe_id: kf.id,
                    point_id: w[0].point_id.unwrap_or_default(),
                });
            }
            kf.covisibility.sort();
        }
        Ok(out)
    }

    /// [`Submap::streamlined`] without the copy when the submap already is in that form (as
    /// decoded submaps and the SLAM core's are): copying measured ≈ 3 % of encoding KITTI 07
    /// window 1. Same checks, same errors.
    pub(crate) fn streamlined_cow(&self) -> Result<std::borrow::Cow<'_, Submap>, ModelError> {
        let canonical = self.keyframes.windows(2).all(|w| w[0].id < w[1].id)
            && self.points.windows(2).all(|w| w[0].id < w[1].id)
            && self.keyframes.iter().all(|kf| {
                kf.features.iter().all(|f| f.point_id.is_some())
                    && kf
                        .features
                        .windows(2)
                        .all(|w| w[0].point_id < w[1].point_id)
                    && kf.covisibility.is_sorted()
            });
        if canonical {
            self.check_point_ids()?;
            Ok(std::borrow::Cow::Borrowed(self))
        } else {
            self.streamlined().map(std::borrow::Cow::Owned)
        }
    }

    /// Every feature's point is in the submap.
    fn check_point_ids(&self) -> Result<(), ModelError> {
        let point_index = point_index(&self.points);
        for kf in &self.keyframes {
            for (feature_index, f) in kf.features.iter().enumerate() {
                if let Some(pid) = f.point_id
                    && !point_index.contains_key(&pid)
                {
                    return Err(ModelError::UnknownPoint {
                        keyframe_id: kf.id,
                        feature_index,
                        point_id: pid,
                    });
                }
            }
        }
        Ok(())
    }

    /// Observations grouped by point. Requires a streamlined submap (see [`Submap::streamlined`]);
    /// point ids that are not in the submap are an error.
    pub fn observation_index(&self) -> Result<ObservationIndex, ModelError> {
        let point_index = point_index(&self.points);
        let mut counts = vec![0u32; self.points.len() + 1];
        let mut slots = Vec::with_capacity(self.num_observations());
        for kf in &self.keyframes {
            for (feature_index, f) in kf.features.iter().enumerate() {
                if let Some(pid) = f.point_id {
                    let p = *point_index.get(&pid).ok_or(ModelError::UnknownPoint {
                        keyframe_id: kf.id,
                        feature_index,
                        point_id: pid,
                    })?;
                    counts[p as usize + 1] += 1;
                    slots.push(p);
                }
            }
        }
        for i in 1..counts.len() {
            counts[i] += counts[i - 1];
        }
        let offsets = counts.clone();
        let mut cursor = counts;
        let mut refs = vec![
            ObservationRef {
                keyframe: 0,
                feature: 0
            };
            slots.len()
        ];
        let mut slot = 0;
        for (k, kf) in self.keyframes.iter().enumerate() {
            for (fi, f) in kf.features.iter().enumerate() {
                if f.point_id.is_some() {
                    let p = slots[slot] as usize;
                    slot += 1;
                    refs[cursor[p] as usize] = ObservationRef {
                        keyframe: k as u32,
                        feature: fi as u32,
                    };
                    cursor[p] += 1;
                }
            }
        }
        Ok(ObservationIndex { offsets, refs })
    }

    /// Keeps only the points whose `keep` flag is set (same order as `points`) and drops the
    /// features observing the others.
    pub fn retain_points(&self, keep: &[bool]) -> Submap {
        let kept: HashMap<u64, ()> = self
            .points
            .iter()
            .zip(keep)
            .filter(|(_, k)| **k)
            .map(|(p, _)| (p.id, ()))
            .collect();
        let mut out = self.clone();
        out.points.retain(|p| kept.contains_key(&p.id));
        for kf in &mut out.keyframes {
            kf.features
                .retain(|f| f.point_id.is_some_and(|id| kept.contains_key(&id)));
        }
        out
    }
}

fn point_index(points: &[MapPoint]) -> HashMap<u64, u32> {
    points
        .iter()
        .enumerate()
        .map(|(i, p)| (p.id, i as u32))
        .collect()
}

fn check_unique_sorted(
    ids: impl Iterator<Item = u64>,
    what: &'static str,
) -> Result<(), ModelError> {
    let mut previous = None;
    for id in ids {
        if previous == Some(id) {
            return Err(ModelError::DuplicateId { what, id });
        }
        previous = Some(id);
    }
    Ok(())
}

/// Hamming distance between two descriptors.
#[inline]
pub fn hamming(a: &Descriptor, b: &Descriptor) -> u32 {
    let mut d = 0;
    for i in 0..4 {
        let x = u64::from_le_bytes(word(a, i)) ^ u64::from_le_bytes(word(b, i));
        d += x.count_ones();
    }
    d
}

#[inline]
pub(crate) fn word(d: &Descriptor, i: usize) -> [u8; 8] {
    let mut w = [0u8; 8];
    w.copy_from_slice(&d[i * 8..i * 8 + 8]);
    w
}

#[inline]
pub(crate) fn xor(a: &Descriptor, b: &Descriptor) -> Descriptor {
    let mut out = [0u8; 32];
    for i in 0..32 {
        out[i] = a[i] ^ b[i];
    }
    out
}
