//! Submaps of a SLAM map (`map::Map`, feature `map`): what a client uploads, and the map a
//! receiver rebuilds from one.
//!
//! A submap holds the chosen keyframes (pose, covisibility edges as the map has them, and their
//! features), the map points those keyframes observe, and only the observations made by the
//! chosen keyframes. Positions become f32 (the wire type); everything else is copied.
//!
//! [`Submap::to_map`] goes the other way. The wire carries no camera, pyramid, frame index,
//! timestamp, keypoint orientation or response, so the caller gives the camera and pyramid and
//! the rest is rebuilt (see the method).

use std::collections::{BTreeMap, BTreeSet};
use std::sync::Arc;

use features::{Features, KeyPoint};
use geometry::PinholeCamera;
use map::{
    KeyframeFeatures, KeyframeId, KeyframeParts, MIN_POINT_OBSERVATIONS, Map, MapError, MapParts,
    MapPointId, PointParts,
};
use nalgebra::{Point2, Point3, Vector3};
use thiserror::Error;

use crate::error::ModelError;
use crate::keypoints::KeypointLattice;
use crate::model::{CovisibilityEdge, Feature, Keyframe, MapPoint, Submap};

/// ORB's patch diameter at level 0 (`KeyPoint::size` is this times the level scale).
const ORB_PATCH_DIAMETER_PX: f32 = 31.0;

/// Why a submap could not become a map.
#[derive(Debug, Error)]
pub enum ToMapError {
    #[error(transparent)]
    Model(#[from] ModelError),
    #[error("rebuilt map is inconsistent: {0}")]
    Map(#[from] MapError),
    #[error(
        "keypoint lattice must have 1..=32 levels and a scale factor > 1, got {levels} levels, factor {scale_factor}"
    )]
    Lattice { levels: u8, scale_factor: f32 },
}

/// A map rebuilt from a submap, with what could not be carried over.
#[derive(Debug)]
pub struct RebuiltMap {
    pub map: Map,
    /// Points observed by fewer than [`MIN_POINT_OBSERVATIONS`] keyframes of the submap (a map
    /// point needs that many).
    pub points_dropped: usize,
    /// Features whose keypoint the camera cannot undistort (the extractor drops those too).
    pub features_dropped: usize,
    /// Keypoints on no level of the pyramid lattice (given octave 0).
    pub keypoints_off_lattice: usize,
}

impl Submap {
    /// The whole map as a submap.
    pub fn from_map(map: &Map, agent_id: u32, map_id: u32, epoch: u64) -> Submap {
        let all: Vec<KeyframeId> = map.keyframe_ids().collect();
        Submap::from_map_keyframes(map, &all, agent_id, map_id, epoch)
    }

    /// The keyframes `keyframes` of `map` (ids that are not in the map are skipped) and the
    /// points they observe. Features that observe no point are kept: [`Submap::streamlined`]
    /// drops them, and the raw baseline is measured after that.
    pub fn from_map_keyframes(
        map: &Map,
        keyframes: &[KeyframeId],
        agent_id: u32,
        map_id: u32,
        epoch: u64,
    ) -> Submap {
        let chosen: BTreeSet<KeyframeId> = keyframes
            .iter()
            .copied()
            .filter(|id| map.keyframe(*id).is_some())
            .collect();
        let mut observed = BTreeSet::new();
        let mut out_keyframes = Vec::with_capacity(chosen.len());
        for &id in &chosen {
            let Some(kf) = map.keyframe(id) else { continue };
            let f = &kf.features.features;
            let features = f
                .keypoints
                .iter()
                .zip(&f.descriptors)
                .enumerate()
                .map(|(i, (kp, d))| {
                    // A point id only if the map still has that point (two-way observation).
                    let point_id = kf.point(i).filter(|p| map.point(*p).is_some()).map(|p| p.0);
                    if let Some(p) = point_id {
                        observed.insert(p);
                    }
                    Feature {
                        keypoint: [kp.x, kp.y],
                        descriptor: *d,
                        point_id,
                    }
                })
                .collect();
            let covisibility = kf
                .covisible()
                .iter()
                .map(|&(other, weight)| CovisibilityEdge {
                    keyframe_id: other.0,
                    weight,
                })
                .collect();
            out_keyframes.push(Keyframe {
                id: id.0,
                camera_from_world: kf.camera_from_world,
                features,
                covisibility,
            });
        }
        let points = observed
            .iter()
            .filter_map(|&id| map.point(map::MapPointId(id)))
            .map(|p| MapPoint {
                id: p.id.0,
                position: [
                    p.position.x as f32,
                    p.position.y as f32,
                    p.position.z as f32,
                ],
                descriptor: p.descriptor,
            })
            .collect();
        Submap {
            agent_id,
            map_id,
            epoch,
            keyframes: out_keyframes,
            points,
        }
    }
}

impl Submap {
    /// The map a receiver rebuilds from this submap, for tracking against it.
    ///
    /// `camera` is the camera the keyframes were taken with and `pyramid` the extractor's
    /// pyramid. Each keypoint's octave is recovered from the pyramid lattice (keypoints are
    /// `integer · scale^level`, the lossless coding of [`crate::keypoints`]; either rounding of
    /// the scale table, whichever more keypoints lie on); `size` follows from it; orientation and
    /// response are not on the wire and are 0 (tracking does not read them). Keyframes get
    /// frame index = id and timestamp 0. Only features that observe a point are kept
    /// (streamlining). A point's reference keyframe is the first (lowest id) that observes it;
    /// its descriptor is the wire's; its viewing direction and distance range are recomputed
    /// as the map does. Covisibility and the spanning tree are recomputed from the points kept
    /// (the wire's edges also count keyframes and points outside the submap).
    pub fn to_map(
        &self,
        camera: &PinholeCamera,
        pyramid: KeypointLattice,
    ) -> Result<RebuiltMap, ToMapError> {
        if pyramid.levels == 0
            || pyramid.levels > crate::keypoints::MAX_LATTICE_LEVELS
            || !(pyramid.scale_factor.is_finite() && pyramid.scale_factor > 1.0)
        {
            return Err(ToMapError::Lattice {
                levels: pyramid.levels,
                scale_factor: pyramid.scale_factor,
            });
        }
        let s = self.streamlined()?;
        let scales = pyramid.best_table(
            s.keyframes
                .iter()
                .flat_map(|kf| kf.features.iter().map(|f| f.keypoint)),
        );
        let mut observations: BTreeMap<u64, Vec<(KeyframeId, usize)>> = BTreeMap::new();
        let mut keyframe_features = BTreeMap::new();
        let mut keyframes = Vec::with_capacity(s.keyframes.len());
        let (mut features_dropped, mut keypoints_off_lattice) = (0, 0);
        for kf in &s.keyframes {
            let id = KeyframeId(kf.id);
            let mut features = Features {
                scale_factor: pyramid.scale_factor,
                n_levels: usize::from(pyramid.levels),
                width: camera.width as usize,
                height: camera.height as usize,
                ..Features::default()
            };
            for f in &kf.features {
                let [x, y] = f.keypoint;
                let Some(undistorted) =
                    camera.undistort_pixel(&Point2::new(f64::from(x), f64::from(y)))
                else {
                    features_dropped += 1;
                    continue;
                };
                let octave = match KeypointLattice::locate(&scales, f.keypoint, 0) {
                    Some((level, _)) => level,
                    None => {
                        keypoints_off_lattice += 1;
                        0
                    }
                };
                if let Some(point) = f.point_id {
                    observations
                        .entry(point)
                        .or_default()
                        .push((id, features.keypoints.len()));
                }
                features.keypoints.push(KeyPoint {
                    x,
                    y,
                    size: ORB_PATCH_DIAMETER_PX * scales[octave],
                    angle: 0.0,
                    octave: octave as u8,
                    response: 0.0,
                });
                features.undistorted.push(undistorted);
                features.descriptors.push(f.descriptor);
            }
            keyframe_features.insert(id, Arc::new(KeyframeFeatures::new(*camera, features)));
            keyframes.push(KeyframeParts {
                id,
                frame_index: usize::try_from(kf.id).unwrap_or(usize::MAX),
                timestamp: 0.0,
                camera_from_world: kf.camera_from_world,
                covisible: Vec::new(),
                parent: None,
            });
        }
        let mut points = Vec::with_capacity(s.points.len());
        let mut points_dropped = 0;
        for p in &s.points {
            let seen = observations.remove(&p.id).unwrap_or_default();
            if seen.len() < MIN_POINT_OBSERVATIONS {
                points_dropped += 1;
                continue;
            }
            // Keyframes are in id order, so the first observation is the lowest id.
            let reference = seen[0].0;
            points.push(PointParts {
                id: MapPointId(p.id),
                position: Point3::new(
                    f64::from(p.position[0]),
                    f64::from(p.position[1]),
                    f64::from(p.position[2]),
                ),
                descriptor: p.descriptor,
                normal: Vector3::zeros(),
                min_distance: 0.0,
                max_distance: 0.0,
                observations: seen,
                reference_keyframe: reference,
                first_keyframe: reference,
                visible: 1,
                found: 1,
            });
        }
        let next_point_id = s.points.last().map_or(0, |p| p.id.saturating_add(1));
        let parts = MapParts {
            origin: keyframes.first().map(|k| k.id),
            keyframes,
            points,
            next_point_id,
            replaced: Vec::new(),
            culled: Vec::new(),
            epoch: s.epoch,
        };
        let point_ids: Vec<(MapPointId, Point3<f64>)> =
            parts.points.iter().map(|p| (p.id, p.position)).collect();
        let keyframe_ids: Vec<KeyframeId> = parts.keyframes.iter().map(|k| k.id).collect();
        let mut map = Map::from_parts(parts, |id| keyframe_features.get(&id).cloned())?;
        for id in keyframe_ids {
            map.update_connections(id)?;
        }
        for (id, position) in point_ids {
            // Recomputes the viewing direction and distance range, keeps the descriptor.
            map.set_point_position(id, position)?;
        }
        map.check_invariants()?;
        Ok(RebuiltMap {
            map,
            points_dropped,
            features_dropped,
            keypoints_off_lattice,
        })
    }
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeMap;

    use geometry::{Distortion, PinholeCamera};

    use crate::keypoints::KeypointLattice;
    use crate::testing::{SyntheticConfig, synthetic_submap};
    use crate::{CodecConfig, Submap, decode, encode};

    fn camera(cfg: &SyntheticConfig) -> PinholeCamera {
        let (w, h) = (cfg.image_width, cfg.image_height);
        PinholeCamera::new(
            w,
            h,
            cfg.focal_px,
            cfg.focal_px,
            f64::from(w) / 2.0,
            f64::from(h) / 2.0,
            Distortion::default(),
        )
        .unwrap()
    }

    /// (point id → (keypoint, descriptor)) per keyframe id.
    type Observations = BTreeMap<u64, BTreeMap<u64, ([f32; 2], [u8; 32])>>;

    fn observations(s: &Submap) -> Observations {
        s.keyframes
            .iter()
            .map(|kf| {
                let seen = kf
                    .features
                    .iter()
                    .filter_map(|f| f.point_id.map(|p| (p, (f.keypoint, f.descriptor))))
                    .collect();
                (kf.id, seen)
            })
            .collect()
    }

    #[test]
    fn a_decoded_submap_becomes_the_same_map_again() {
        let cfg = SyntheticConfig {
            seed: 11,
            keyframes: 12,
            scene_points: 2500,
            ..SyntheticConfig::default()
        };
        let original = synthetic_submap(&cfg);
        let decoded = decode(&encode(&original, &CodecConfig::default()).unwrap()).unwrap();
        let pyramid = KeypointLattice {
            scale_factor: cfg.pyramid_scale,
            levels: cfg.pyramid_levels as u8,
        };
        let rebuilt = decoded.to_map(&camera(&cfg), pyramid).unwrap();
        let map = &rebuilt.map;
        map.check_invariants().unwrap();
        assert_eq!(rebuilt.features_dropped, 0);
        assert_eq!(
            rebuilt.keypoints_off_lattice, 0,
            "synthetic keypoints lie on the lattice"
        );
        assert_eq!(map.n_keyframes(), decoded.keyframes.len());

        // Points seen once are the only ones lost; everything else comes back exactly.
        let mut expected = decoded.streamlined().unwrap();
        let index = expected.observation_index().unwrap();
        let keep: Vec<bool> = (0..index.num_points())
            .map(|p| index.of_point(p).len() >= map::MIN_POINT_OBSERVATIONS)
            .collect();
        let dropped = keep.iter().filter(|k| !**k).count();
        expected = expected.retain_points(&keep);
        assert_eq!(rebuilt.points_dropped, dropped);
        assert_eq!(map.n_points(), expected.points.len());
        for p in &expected.points {
            let q = map.point(map::MapPointId(p.id)).unwrap();
            assert_eq!(q.descriptor, p.descriptor);
            let back = [
                q.position.x as f32,
                q.position.y as f32,
                q.position.z as f32,
            ];
            assert_eq!(back, p.position);
            assert!((q.normal.norm() - 1.0).abs() < 1e-9);
            assert!(0.0 < q.min_distance && q.min_distance < q.max_distance);
        }
        let again = Submap::from_map(map, 0, 0, 0);
        assert_eq!(observations(&again), observations(&expected));
        for (kf, e) in again.keyframes.iter().zip(&expected.keyframes) {
            assert_eq!(kf.camera_from_world, e.camera_from_world);
            // Octaves come back from the lattice.
            let mk = map.keyframe(map::KeyframeId(kf.id)).unwrap();
            for k in &mk.features.features.keypoints {
                let s = cfg.pyramid_scale.powi(i32::from(k.octave));
                assert!(((k.x / s).round() * s - k.x).abs() <= 1e-3 * s.max(1.0));
            }
        }
        // Covisibility is recomputed from the shared points.
        let mut shared: BTreeMap<(u64, u64), u32> = BTreeMap::new();
        let obs = observations(&expected);
        for (a, pa) in &obs {
            for (b, pb) in &obs {
                if a != b {
                    let n = pa.keys().filter(|p| pb.contains_key(p)).count() as u32;
                    if n > 0 {
                        shared.insert((*a, *b), n);
                    }
                }
            }
        }
        for kf in map.keyframes() {
            for &(other, w) in kf.covisible() {
                assert_eq!(shared.get(&(kf.id.0, other.0)), Some(&w));
            }
            let n = shared.keys().filter(|(a, _)| *a == kf.id.0).count();
            assert_eq!(kf.covisible().len(), n);
        }
    }

    #[test]
    fn a_bad_pyramid_is_refused() {
        let cfg = SyntheticConfig {
            keyframes: 3,
            scene_points: 200,
            ..SyntheticConfig::default()
        };
        let s = synthetic_submap(&cfg);
        for (levels, scale_factor) in [(0, 1.2), (8, 1.0), (8, f32::NAN), (40, 1.2)] {
            let e = s.to_map(
                &camera(&cfg),
                KeypointLattice {
                    levels,
                    scale_factor,
                },
            );
            assert!(
                matches!(e, Err(super::ToMapError::Lattice { .. })),
                "{levels} {scale_factor}"
            );
        }
    }
}
