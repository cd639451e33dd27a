//! loop_closing: the edge's loop closing as library calls on a [`map::Map`] (the paper's
//! §II-B/§III-B Event 1 and Event 3 on the edge side, after ORB-SLAM2/3's `LoopClosing`).
//!
//! * [`verify_loop_candidate`] / [`verify_loop`]: is a loop candidate from the mobile's
//!   `loop_detect` real? BoW matching with the candidate's covisibility window, Sim(3) RANSAC
//!   (`multiview`), guided projection matching, Sim(3) refinement, a second projection — with
//!   ORB-SLAM3's minimum counts at each stage ([`VerificationSettings`]). A [`VerifiedLoop`] or
//!   a typed [`Rejection`].
//! * [`correct_loop`]: Sim(3) correction propagated to the query's covisible keyframes and
//!   their points, duplicates fused, the essential graph optimised in Sim(3) (`ba::pose_graph`),
//!   then a global BA (`ba`) — on a copy: a new versioned [`CorrectedMap`] or a
//!   [`CorrectionError`], the input untouched.
//! * [`verify_merge_candidate`] + [`merge_maps`]: two maps of one place joined (Sim(3) between
//!   their worlds, the other map moved and added, seam fusion, welding BA).
//! * [`testing`]: synthetic drifting maps with ground truth (tests, benches, property tests).
//!
//! Nothing here panics on bad input: degenerate correspondences, non-finite numbers and
//! inconsistent maps come back as errors (property tests in `tests/never_panic.rs`).

mod bundle;
mod correct;
mod matching;
mod merge;
mod refine;
pub mod testing;
mod verify;

pub use bundle::{BundleReport, OUTLIER_CHI2, bundle_adjust};
pub use correct::{CorrectedMap, CorrectionReport, CorrectionSettings, correct_loop};
pub use matching::{
    DIRECT_INDEX_DEPTH, FeatureVectors, feature_vector, project_point, search_by_bow,
    search_by_projection,
};
pub use merge::{MergeReport, MergedMap, WELDING_ITERATIONS, WELDING_WINDOW, merge_maps};
pub use refine::{REFINE_CHI2, RefineMatch, Refinement, refine_sim3};
pub use verify::{
    MAX_SCALE_RATIO, Screening, StageCounts, VerificationSettings, VerifiedLoop, screen_loop,
    verify_loop, verify_loop_candidate, verify_merge_candidate,
};

use map::KeyframeId;

/// Why a loop (or merge) candidate was not accepted.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Rejection {
    /// A keyframe named is not in its map.
    #[error("keyframe {0} is not in the map")]
    UnknownKeyframe(KeyframeId),
    /// The candidate is the query itself.
    #[error("candidate {0} is the query keyframe")]
    CandidateIsQuery(KeyframeId),
    /// The candidate is one of the query's covisible keyframes: a neighbour, not a loop.
    #[error("candidate {0} is covisible with the query")]
    CandidateIsCovisible(KeyframeId),
    /// A pose or similarity with NaN or infinite entries.
    #[error("{0} is not finite")]
    NonFinite(&'static str),
    #[error("{found} BoW matches, {required} required")]
    TooFewBowMatches { found: usize, required: usize },
    /// Sim(3) RANSAC found no similarity with enough inliers (or its input was unusable).
    #[error("Sim3 RANSAC: {0}")]
    Sim3(#[from] multiview::Sim3Error),
    /// The similarity scales by more than [`MAX_SCALE_RATIO`] either way.
    #[error("the similarity scales by {0}, beyond any plausible scale drift")]
    ImplausibleScale(f64),
    #[error("{found} matches by projection, {required} required")]
    TooFewProjectionMatches { found: usize, required: usize },
    /// The refinement degenerated (every match behind a camera, a non-finite step).
    #[error("the Sim3 refinement failed")]
    RefinementFailed,
    #[error("{found} inliers after the Sim3 refinement, {required} required")]
    TooFewRefinedInliers { found: usize, required: usize },
    #[error("{found} matches by projection with the refined Sim3, {required} required")]
    TooFewReprojectedMatches { found: usize, required: usize },
}

/// Why a correction or merge was not produced. The input maps are never changed.
#[derive(Debug, thiserror::Error)]
pub enum CorrectionError {
    #[error("keyframe {0} is not in the map")]
    UnknownKeyframe(KeyframeId),
    /// The verified loop does not fit the map, or the result would not be a sound map.
    #[error("inconsistent loop: {0}")]
    Inconsistent(String),
    #[error("map: {0}")]
    Map(#[from] map::MapError),
    #[error("optimiser: {0}")]
    Ba(#[from] ba::BaError),
}
