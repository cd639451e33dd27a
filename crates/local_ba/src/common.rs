//! Small helpers shared by the stages.

use features::Descriptor;
use map::{Keyframe, KeyframeFeatures, Map};
use nalgebra::Point2;

/// σ² (px²) of feature `index`'s pyramid level.
pub(crate) fn feature_sigma2(features: &KeyframeFeatures, index: usize) -> f64 {
    let octave = features.features.keypoints[index].octave;
    multiview::sigma2_of_octave(f64::from(features.features.scale_factor), octave)
}

/// Undistorted pixel of feature `index`.
pub(crate) fn feature_pixel(features: &KeyframeFeatures, index: usize) -> Point2<f64> {
    features.features.undistorted[index]
}

/// ORB-SLAM's `KeyFrame::ComputeSceneMedianDepth(2)`: the median depth of the keyframe's map
/// points in its camera frame. `None` when it observes no point.
pub(crate) fn scene_median_depth(map: &Map, keyframe: &Keyframe) -> Option<f64> {
    let mut depths: Vec<f64> = keyframe
        .points()
        .iter()
        .flatten()
        .filter_map(|&id| map.point(id))
        .map(|p| (keyframe.camera_from_world * p.position).z)
        .collect();
    if depths.is_empty() {
        return None;
    }
    let middle = (depths.len() - 1) / 2;
    depths.select_nth_unstable_by(middle, f64::total_cmp);
    Some(depths[middle])
}

/// A descriptor as four 64-bit lanes, for tight Hamming loops.
pub(crate) fn lanes(d: &Descriptor) -> [u64; 4] {
    std::array::from_fn(|i| {
        let mut bytes = [0u8; 8];
        bytes.copy_from_slice(&d[8 * i..8 * i + 8]);
        u64::from_le_bytes(bytes)
    })
}

#[inline(always)]
pub(crate) fn lanes_distance(a: &[u64; 4], b: &[u64; 4]) -> u32 {
    (a[0] ^ b[0]).count_ones()
        + (a[1] ^ b[1]).count_ones()
        + (a[2] ^ b[2]).count_ones()
        + (a[3] ^ b[3]).count_ones()
}

/// `x > 0`, false for NaN.
pub(crate) fn is_positive(x: f64) -> bool {
    x.partial_cmp(&0.0) == Some(std::cmp::Ordering::Greater)
}
