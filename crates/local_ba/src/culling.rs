//! Culling of recent map points and of redundant keyframes (ORB-SLAM's `MapPointCulling` and
//! `KeyFrameCulling`).

use map::{KeyframeId, Map, MapPointId};

use crate::LocalMappingError;
use crate::settings::LocalMappingSettings;

/// A point created by local mapping that is still on probation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RecentPoint {
    pub point: MapPointId,
    /// The local-mapping step (keyframes processed) in which it was created.
    pub created_at: u64,
}

/// ORB-SLAM's `MapPointCulling` at step `step`: a recent point is erased when tracking found it
/// in fewer than a quarter of the frames that should have seen it, or when, two keyframes
/// after its creation, fewer than three keyframes observe it; points three keyframes old
/// leave probation. Returns the number of points erased.
pub fn cull_recent_points(
    map: &mut Map,
    recent: &mut Vec<RecentPoint>,
    step: u64,
    settings: &LocalMappingSettings,
) -> Result<usize, LocalMappingError> {
    let mut culled = 0;
    let mut kept = Vec::with_capacity(recent.len());
    for r in recent.drain(..) {
        let Some(point) = map.point(r.point) else {
            continue;
        };
        let age = step.saturating_sub(r.created_at);
        if point.found_ratio() < settings.recent_point_min_found_ratio
            || (age >= settings.recent_point_observation_age
                && point.n_observations() < settings.recent_point_min_observations)
        {
            map.erase_point(r.point)?;
            culled += 1;
        } else if age < settings.recent_point_probation {
            kept.push(r);
        }
    }
    *recent = kept;
    Ok(culled)
}

/// ORB-SLAM's `KeyFrameCulling`: erases each keyframe covisible with `current` (never the
/// origin, never `current` itself) of which more than `keyframe_redundancy` of the points are
/// seen by at least `keyframe_redundant_observers` other keyframes at the same, a finer or at
/// most `keyframe_culling_scale_slack` coarser pyramid level. Keyframes are examined in
/// covisibility order against the map as it is after the previous erasures.
pub fn cull_keyframes(
    map: &mut Map,
    current: KeyframeId,
    settings: &LocalMappingSettings,
) -> Result<Vec<KeyframeId>, LocalMappingError> {
    let mut culled = Vec::new();
    for candidate in map.covisible_keyframes(current, usize::MAX) {
        if Some(candidate) == map.origin() || candidate == current {
            continue;
        }
        if is_redundant(map, candidate, settings) {
            map.erase_keyframe(candidate)?;
            culled.push(candidate);
        }
    }
    Ok(culled)
}

fn is_redundant(map: &Map, keyframe: KeyframeId, settings: &LocalMappingSettings) -> bool {
    let Some(kf) = map.keyframe(keyframe) else {
        return false;
    };
    let keypoints = &kf.features.features.keypoints;
    let needed = settings.keyframe_redundant_observers;
    let mut n_points = 0usize;
    let mut redundant = 0usize;
    for (index, id) in kf.points().iter().enumerate() {
        let Some(point) = id.and_then(|id| map.point(id)) else {
            continue;
        };
        n_points += 1;
        if point.n_observations() <= needed {
            continue;
        }
        let Some(level) = keypoints.get(index).map(|k| k.octave) else {
            continue;
        };
        let mut observers = 0;
        for (&other, &other_index) in point.observations() {
            if other == keyframe {
                continue;
            }
            let Some(other_level) = map
                .keyframe(other)
                .and_then(|k| k.features.features.keypoints.get(other_index))
                .map(|k| k.octave)
            else {
                continue;
            };
            if u32::from(other_level)
                <= u32::from(level) + u32::from(settings.keyframe_culling_scale_slack)
            {
                observers += 1;
                if observers >= needed {
                    break;
                }
            }
        }
        if observers >= needed {
            redundant += 1;
        }
    }
    redundant as f64 > settings.keyframe_redundancy * n_points as f64
}
