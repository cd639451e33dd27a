//! Local-mapping settings. The defaults are ORB-SLAM's monocular numbers (ORB-SLAM2's
//! `LocalMapping.cc`, `ORBmatcher.cc`, `Optimizer::LocalBundleAdjustment`; ORB-SLAM3's where it
//! differs and measured better); each constant says where it comes from.

use std::path::PathBuf;

/// `CreateNewMapPoints`: the `nn` best covisible keyframes for a monocular camera: 30 as in
/// ORB-SLAM3 (ORB-SLAM2: 20). With BoW triangulation, 30 beat 20 and 10 on the accuracy
/// sequences (crates/slam/tests/accuracy.rs; the sweep is in the issue-4 note).
pub const TRIANGULATION_NEIGHBOURS: usize = 30;
/// `SearchInNeighbors`: `nn = 20` first-order neighbours for a monocular camera …
pub const FUSION_NEIGHBOURS: usize = 20;
/// … and the 5 best covisible keyframes of each of them.
pub const FUSION_SECOND_ORDER_NEIGHBOURS: usize = 5;
/// `MapPointCulling`: a recent point is erased when `found / visible < 0.25`.
pub const RECENT_POINT_MIN_FOUND_RATIO: f64 = 0.25;
/// `MapPointCulling`: after 2 keyframes a recent point must be seen by more than `cnThObs = 2`
/// keyframes (monocular).
pub const RECENT_POINT_MIN_OBSERVATIONS: usize = 3;
/// `MapPointCulling`: the observation test applies 2 keyframes after the point's creation …
pub const RECENT_POINT_OBSERVATION_AGE: u64 = 2;
/// … and a point that survives 3 keyframes leaves the recent list.
pub const RECENT_POINT_PROBATION: u64 = 3;
/// `KeyFrameCulling`: a keyframe is redundant when more than 90 % of its points …
pub const KEYFRAME_REDUNDANCY: f64 = 0.9;
/// … are seen by at least `thObs = 3` other keyframes …
pub const KEYFRAME_REDUNDANT_OBSERVERS: usize = 3;
/// … at the same or a finer scale. ORB-SLAM2's code accepts observers up to one pyramid level
/// coarser (`scaleLeveli <= scaleLevel + 1`), which the paper's text rounds to "same or finer".
pub const KEYFRAME_CULLING_SCALE_SLACK: u8 = 1;
/// `LocalBundleAdjustment`: `optimize(5)` with the Huber kernel, outliers excluded, then
/// `optimize(10)` without the kernel.
pub const LOCAL_BA_ROBUST_ITERATIONS: usize = 5;
pub const LOCAL_BA_REFINE_ITERATIONS: usize = 10;
/// `CreateNewMapPoints`: a neighbour whose baseline is below 1 % of its median scene depth is
/// skipped (too little parallax to triangulate anything).
pub const MIN_BASELINE_DEPTH_RATIO: f64 = 0.01;
/// `CreateNewMapPoints`: `ratioFactor = 1.5 * mfScaleFactor` bounds the ratio between the
/// distance ratio of the two views and their octave scale ratio.
pub const SCALE_CONSISTENCY_FACTOR: f64 = 1.5;
/// `SearchForTriangulation`: a candidate must lie farther than `sqrt(100 · scale^octave)` px
/// from the epipole (features near it have ill-conditioned depth).
pub const EPIPOLE_EXCLUSION_PX2: f64 = 100.0;
/// `Fuse(pKF, vpMapPoints, th = 3.0)`: search radius in pixels at the predicted octave.
pub const FUSION_RADIUS_PX: f64 = 3.0;
/// `Fuse`: a point is not fused into a keyframe that sees it more than 60° away from its mean
/// viewing direction (`PO·Pn < 0.5·|PO|`).
pub const FUSION_MIN_VIEW_COSINE: f64 = 0.5;

/// Everything local mapping can be told. `Default` gives ORB-SLAM2's monocular behaviour.
#[derive(Debug, Clone, PartialEq)]
pub struct LocalMappingSettings {
    /// Best covisible keyframes to triangulate new points against.
    pub triangulation_neighbours: usize,
    /// Largest Hamming distance of a triangulation match (ORB-SLAM's `TH_LOW`).
    pub triangulation_max_distance: u32,
    /// Keep only triangulation matches in the dominant rotation bins (ORB-SLAM's
    /// `mbCheckOrientation`).
    pub check_orientation: bool,
    /// Skip a neighbour whose baseline / median scene depth is below this.
    pub min_baseline_depth_ratio: f64,
    /// Largest cosine of the angle between the two viewing rays of a new point.
    pub max_parallax_cosine: f64,
    /// χ² (σ units, 1 dof) of a match's distance to its epipolar line.
    pub epipolar_chi2: f64,
    /// χ² (σ units, 2 dof) of a new point's reprojection error in each view.
    pub reprojection_chi2: f64,
    /// See [`SCALE_CONSISTENCY_FACTOR`].
    pub scale_consistency_factor: f64,
    /// See [`EPIPOLE_EXCLUSION_PX2`].
    pub epipole_exclusion_px2: f64,

    /// First-order neighbours to fuse duplicates with (0 disables fusion).
    pub fusion_neighbours: usize,
    /// Best covisible keyframes of each first-order neighbour added to the fusion set.
    pub fusion_second_order_neighbours: usize,
    /// Search radius of fusion at the predicted octave, pixels.
    pub fusion_radius_px: f64,
    /// Largest Hamming distance of a fusion match (`TH_LOW`).
    pub fusion_max_distance: u32,
    /// χ² (σ units, 2 dof) between a projected point and the feature it is fused with.
    pub fusion_chi2: f64,
    /// See [`FUSION_MIN_VIEW_COSINE`].
    pub fusion_min_view_cosine: f64,

    /// Recent points whose found/visible ratio falls below this are erased.
    pub recent_point_min_found_ratio: f64,
    /// Recent points observed by fewer keyframes than this once they are
    /// `recent_point_observation_age` keyframes old are erased.
    pub recent_point_min_observations: usize,
    pub recent_point_observation_age: u64,
    /// Keyframes after which a point stops being recent.
    pub recent_point_probation: u64,

    /// Local BA: Huber iterations, then iterations without the kernel after removing outliers
    /// (0 refine iterations: a single robust pass, as ORB-SLAM3).
    pub ba_robust_iterations: usize,
    pub ba_refine_iterations: usize,
    /// χ² (σ units) above which an observation is an outlier after local BA.
    pub ba_outlier_chi2: f64,
    /// Huber width in σ units.
    pub ba_huber_delta: f64,
    /// Worker threads of the BA solver (1: the calling thread).
    pub ba_threads: usize,

    /// Keyframe culling: fraction of a keyframe's points that must be redundant (> this), and
    /// by how many other keyframes each, at most `keyframe_culling_scale_slack` octaves coarser.
    /// A redundancy above 1 disables culling.
    pub keyframe_redundancy: f64,
    pub keyframe_redundant_observers: usize,
    pub keyframe_culling_scale_slack: u8,

    /// Triangulation pairs only features under the same vocabulary node (ORB-SLAM's
    /// `SearchForTriangulation`, on by default), with the embedded default vocabulary unless
    /// the mapper is given one ([`crate::LocalMapper::with_vocabulary`]). Off: every
    /// unmatched pair is tried.
    pub bow_triangulation: bool,

    /// When set, every local-BA window is written there (`ba::window` format,
    /// `window-<keyframe id>.txt`) before it is solved, for `cargo bench -p ba --bench
    /// local_window`.
    pub dump_windows: Option<PathBuf>,
}

impl Default for LocalMappingSettings {
    fn default() -> Self {
        Self {
            triangulation_neighbours: TRIANGULATION_NEIGHBOURS,
            triangulation_max_distance: features::matching::TH_LOW,
            check_orientation: true,
            min_baseline_depth_ratio: MIN_BASELINE_DEPTH_RATIO,
            max_parallax_cosine: multiview::triangulation::DEFAULT_MAX_PARALLAX_COSINE,
            epipolar_chi2: multiview::CHI2_1DOF_95,
            reprojection_chi2: multiview::CHI2_2DOF_95,
            scale_consistency_factor: SCALE_CONSISTENCY_FACTOR,
            epipole_exclusion_px2: EPIPOLE_EXCLUSION_PX2,
            fusion_neighbours: FUSION_NEIGHBOURS,
            fusion_second_order_neighbours: FUSION_SECOND_ORDER_NEIGHBOURS,
            fusion_radius_px: FUSION_RADIUS_PX,
            fusion_max_distance: features::matching::TH_LOW,
            fusion_chi2: multiview::CHI2_2DOF_95,
            fusion_min_view_cosine: FUSION_MIN_VIEW_COSINE,
            recent_point_min_found_ratio: RECENT_POINT_MIN_FOUND_RATIO,
            recent_point_min_observations: RECENT_POINT_MIN_OBSERVATIONS,
            recent_point_observation_age: RECENT_POINT_OBSERVATION_AGE,
            recent_point_probation: RECENT_POINT_PROBATION,
            ba_robust_iterations: LOCAL_BA_ROBUST_ITERATIONS,
            ba_refine_iterations: LOCAL_BA_REFINE_ITERATIONS,
            ba_outlier_chi2: ba::CHI2_2DOF_95,
            ba_huber_delta: ba::HUBER_DELTA_MONOCULAR,
            ba_threads: 1,
            keyframe_redundancy: KEYFRAME_REDUNDANCY,
            keyframe_redundant_observers: KEYFRAME_REDUNDANT_OBSERVERS,
            keyframe_culling_scale_slack: KEYFRAME_CULLING_SCALE_SLACK,
            bow_triangulation: true,
            dump_windows: None,
        }
    }
}

impl LocalMappingSettings {
    /// Checks the values that would make a stage meaningless.
    pub fn validate(&self) -> Result<(), crate::LocalMappingError> {
        let bad = |field: &'static str, reason: &str| {
            Err(crate::LocalMappingError::BadSetting {
                field,
                reason: reason.to_string(),
            })
        };
        let positive = [
            ("min_baseline_depth_ratio", self.min_baseline_depth_ratio),
            ("epipolar_chi2", self.epipolar_chi2),
            ("reprojection_chi2", self.reprojection_chi2),
            ("scale_consistency_factor", self.scale_consistency_factor),
            ("fusion_radius_px", self.fusion_radius_px),
            ("fusion_chi2", self.fusion_chi2),
            ("ba_outlier_chi2", self.ba_outlier_chi2),
            ("ba_huber_delta", self.ba_huber_delta),
        ];
        for (field, value) in positive {
            if !(value.is_finite() && value > 0.0) {
                return bad(field, &format!("{value} must be finite and > 0"));
            }
        }
        let fractions = [
            ("max_parallax_cosine", self.max_parallax_cosine),
            ("fusion_min_view_cosine", self.fusion_min_view_cosine),
            (
                "recent_point_min_found_ratio",
                self.recent_point_min_found_ratio,
            ),
        ];
        for (field, value) in fractions {
            if !(-1.0..=1.0).contains(&value) {
                return bad(field, &format!("{value} must be in [-1, 1]"));
            }
        }
        if !(self.epipole_exclusion_px2.is_finite() && self.epipole_exclusion_px2 >= 0.0) {
            return bad("epipole_exclusion_px2", "must be finite and >= 0");
        }
        if !(self.keyframe_redundancy.is_finite() && self.keyframe_redundancy >= 0.0) {
            return bad("keyframe_redundancy", "must be finite and >= 0");
        }
        if self.ba_threads == 0 {
            return bad("ba_threads", "must be at least 1");
        }
        Ok(())
    }
}
