//! Fusion of duplicated map points (ORB-SLAM's `SearchInNeighbors` + `ORBmatcher::Fuse`).
//!
//! The new keyframe's points are projected into its first- and second-order neighbours, and
//! the neighbours' points into the new keyframe. A projected point that lands on a matching
//! feature either adds that observation (the feature had no point) or fuses with the feature's
//! point (the one with fewer observations is replaced by the other).

use std::collections::BTreeSet;
use std::sync::Arc;

use features::matching::hamming;
use map::{KeyframeFeatures, KeyframeId, Map, MapPointId};
use nalgebra::{Isometry3, Point3};

use crate::LocalMappingError;
use crate::common::feature_sigma2;
use crate::settings::LocalMappingSettings;

/// What fusion changed.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct FusionCounts {
    /// Points replaced by (merged into) another point.
    pub points_fused: usize,
    /// Observations added to existing points.
    pub observations_added: usize,
}

impl std::ops::AddAssign for FusionCounts {
    fn add_assign(&mut self, other: Self) {
        self.points_fused += other.points_fused;
        self.observations_added += other.observations_added;
    }
}

/// The keyframes `current` is fused with: its best covisible keyframes and theirs.
pub fn fusion_targets(
    map: &Map,
    current: KeyframeId,
    settings: &LocalMappingSettings,
) -> Vec<KeyframeId> {
    let mut seen = BTreeSet::from([current]);
    let first: Vec<KeyframeId> = map
        .covisible_keyframes(current, settings.fusion_neighbours)
        .into_iter()
        .filter(|&k| seen.insert(k))
        .collect();
    let mut targets = first.clone();
    for &k in &first {
        for second in map.covisible_keyframes(k, settings.fusion_second_order_neighbours) {
            if seen.insert(second) {
                targets.push(second);
            }
        }
    }
    targets
}

/// Fuses `current`'s points with its neighbours' both ways, then refreshes the descriptors,
/// viewing directions and covisibility of `current`.
pub fn fuse_neighbours(
    map: &mut Map,
    current: KeyframeId,
    settings: &LocalMappingSettings,
) -> Result<FusionCounts, LocalMappingError> {
    let mut counts = FusionCounts::default();
    if settings.fusion_neighbours == 0 {
        return Ok(counts);
    }
    let targets = fusion_targets(map, current, settings);
    let own = keyframe_points(map, current);
    for &target in &targets {
        counts += fuse_into(map, target, &own, settings)?;
    }
    let mut candidates = BTreeSet::new();
    for &target in &targets {
        candidates.extend(keyframe_points(map, target));
    }
    let candidates: Vec<MapPointId> = candidates.into_iter().collect();
    counts += fuse_into(map, current, &candidates, settings)?;
    for point in keyframe_points(map, current) {
        map.update_point(point);
    }
    map.update_connections(current)?;
    Ok(counts)
}

fn keyframe_points(map: &Map, keyframe: KeyframeId) -> Vec<MapPointId> {
    map.keyframe(keyframe)
        .map(|kf| kf.points().iter().flatten().copied().collect())
        .unwrap_or_default()
}

/// ORB-SLAM's `Fuse(pKF, vpMapPoints)`: projects each live point not yet seen by `keyframe`
/// into it and fuses it with the best matching feature.
pub fn fuse_into(
    map: &mut Map,
    keyframe: KeyframeId,
    points: &[MapPointId],
    settings: &LocalMappingSettings,
) -> Result<FusionCounts, LocalMappingError> {
    let mut counts = FusionCounts::default();
    let Some(kf) = map.keyframe(keyframe) else {
        return Ok(counts);
    };
    let camera_from_world: Isometry3<f64> = kf.camera_from_world;
    let center: Point3<f64> = kf.center();
    let features: Arc<KeyframeFeatures> = Arc::clone(&kf.features);
    let f = &features.features;
    let camera = &features.camera;
    let scale = f64::from(f.scale_factor);
    let mut candidates = Vec::new();
    for &id in points {
        // Points culled or replaced earlier in this pass are skipped (ORB-SLAM's `isBad`).
        let Some(point) = map.point(id) else { continue };
        if point.observations().contains_key(&keyframe) {
            continue;
        }
        let Some(pixel) = multiview::project_ideal(camera, &(camera_from_world * point.position))
        else {
            continue;
        };
        let ray = point.position - center;
        let distance = ray.norm();
        if distance < point.min_distance || distance > point.max_distance {
            continue;
        }
        if ray.dot(&point.normal) < settings.fusion_min_view_cosine * distance {
            continue;
        }
        let octave = point.predict_octave(distance, scale, f.n_levels);
        let radius = settings.fusion_radius_px * scale.powi(i32::from(octave));
        features.grid.features_in_area_into(
            pixel.x as f32,
            pixel.y as f32,
            radius as f32,
            octave.saturating_sub(1),
            octave,
            &mut candidates,
        );
        let mut best: Option<(usize, u32)> = None;
        for &index in &candidates {
            let error2 = (f.undistorted[index] - pixel).norm_squared();
            if error2 / feature_sigma2(&features, index) > settings.fusion_chi2 {
                continue;
            }
            let d = hamming(&point.descriptor, &f.descriptors[index]);
            if best.is_none_or(|(_, b)| d < b) {
                best = Some((index, d));
            }
        }
        let Some((index, distance)) = best else {
            continue;
        };
        if distance > settings.fusion_max_distance {
            continue;
        }
        let existing = map.keyframe(keyframe).and_then(|kf| kf.point(index));
        match existing {
            Some(other) if other != id => {
                let (n_other, n_this) = (
                    map.point(other).map_or(0, |p| p.n_observations()),
                    map.point(id).map_or(0, |p| p.n_observations()),
                );
                if n_other > n_this {
                    map.replace_point(id, other)?;
                } else {
                    map.replace_point(other, id)?;
                }
                counts.points_fused += 1;
            }
            Some(_) => {}
            None => {
                map.add_observation(id, keyframe, index)?;
                counts.observations_added += 1;
            }
        }
    }
    Ok(counts)
}
