//! The uncompressed baseline that size ratios and MB/s figures are quoted against.
//!
//! `to_raw_bytes` is a plain fixed-width serialisation of the *streamlined* submap (features
//! without a map point already dropped, so ratios measure coding, not dropping), holding what
//! an Edge-SLAM-style system sends for a keyframe and its map points. Little-endian:
//!
//! ```text
//! agent u32, map u32, epoch u64, keyframe count u32, point count u32
//! per keyframe (72 B + 48 B per feature + 12 B per edge):
//!   id u64, rotation quaternion (i, j, k, w) 4×f64, translation 3×f64   (camera_from_world)
//!   feature count u32, per feature: x f32, y f32, descriptor 32 B, point id u64
//!   edge count u32, per edge: keyframe id u64, weight u32
//! per map point (56 B + 12 B per observation):
//!   id u64, position 3×f32, descriptor 32 B,
//!   observation count u32, per observation: keyframe id u64, feature index u32
//! ```
//!
//! Per observation that is 60 bytes (48 in the keyframe, 12 in the point's observation list).

use crate::error::ModelError;
use crate::model::Submap;

/// Raw bytes of `submap.streamlined()`.
pub fn to_raw_bytes(submap: &Submap) -> Result<Vec<u8>, ModelError> {
    let s = submap.streamlined()?;
    let index = s.observation_index()?;
    let mut out = Vec::with_capacity(raw_len(&s));
    out.extend_from_slice(&s.agent_id.to_le_bytes());
    out.extend_from_slice(&s.map_id.to_le_bytes());
    out.extend_from_slice(&s.epoch.to_le_bytes());
    out.extend_from_slice(&(s.keyframes.len() as u32).to_le_bytes());
    out.extend_from_slice(&(s.points.len() as u32).to_le_bytes());
    for kf in &s.keyframes {
        out.extend_from_slice(&kf.id.to_le_bytes());
        let q = kf.camera_from_world.rotation.coords;
        let t = kf.camera_from_world.translation.vector;
        for v in [q[0], q[1], q[2], q[3], t[0], t[1], t[2]] {
            out.extend_from_slice(&v.to_le_bytes());
        }
        out.extend_from_slice(&(kf.features.len() as u32).to_le_bytes());
        for f in &kf.features {
            out.extend_from_slice(&f.keypoint[0].to_le_bytes());
            out.extend_from_slice(&f.keypoint[1].to_le_bytes());
            out.extend_from_slice(&f.descriptor);
            out.extend_from_slice(&f.point_id.unwrap_or(u64::MAX).to_le_bytes());
        }
        out.extend_from_slice(&(kf.covisibility.len() as u32).to_le_bytes());
        for e in &kf.covisibility {
            out.extend_from_slice(&e.keyframe_id.to_le_bytes());
            out.extend_from_slice(&e.weight.to_le_bytes());
        }
    }
    for (p, point) in s.points.iter().enumerate() {
        out.extend_from_slice(&point.id.to_le_bytes());
        for v in point.position {
            out.extend_from_slice(&v.to_le_bytes());
        }
        out.extend_from_slice(&point.descriptor);
        let refs = index.of_point(p);
        out.extend_from_slice(&(refs.len() as u32).to_le_bytes());
        for r in refs {
            out.extend_from_slice(&s.keyframes[r.keyframe as usize].id.to_le_bytes());
            out.extend_from_slice(&r.feature.to_le_bytes());
        }
    }
    Ok(out)
}

/// Length of the raw serialisation of a streamlined submap.
pub fn raw_len(s: &Submap) -> usize {
    let observations = s.num_observations();
    let edges: usize = s.keyframes.iter().map(|k| k.covisibility.len()).sum();
    24 + s.keyframes.len() * 72 + observations * 60 + edges * 12 + s.points.len() * 56
}
