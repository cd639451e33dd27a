//! The per-sequence parameter search on synthetic frames: it finds the setting that matches
//! across a scale change, keeps the base where nothing helps, and never exceeds its trial bound.

use features::adaptive::{AdaptiveOrbSettings, choose_parameters};
use features::pyramid::resize_bilinear;
use features::{GrayImage, OrbConfig};

#[path = "../benches/common.rs"]
mod common;

/// A frame and the same frame shrunk by `factor` (the camera moved away from the scene).
fn zoom_pair(factor: f32) -> (GrayImage, GrayImage) {
    let near = common::test_frame(640, 480);
    let mut far = GrayImage::new(
        (640.0 / factor).round() as usize,
        (480.0 / factor).round() as usize,
    );
    resize_bilinear(near.view(), &mut far);
    (near, far)
}

fn single_pair() -> AdaptiveOrbSettings {
    AdaptiveOrbSettings {
        pairs: 1,
        pair_gap: 1,
        ..AdaptiveOrbSettings::default()
    }
}

#[test]
fn a_scale_change_needs_a_pyramid_and_the_search_finds_it() {
    let (near, far) = zoom_pair(1.44);
    let frames = [near.view(), far.view()];
    // Base without a pyramid: features at one scale cannot match across a 1.44x zoom.
    let base = OrbConfig {
        n_levels: 1,
        ..OrbConfig::default()
    };
    let settings = AdaptiveOrbSettings {
        scale_factors: vec![1.2],
        level_counts: vec![1, 6],
        feature_factors: vec![],
        ..single_pair()
    };
    let choice = choose_parameters(&frames, None, &base, &settings).unwrap();
    assert_eq!(choice.trials.len(), 2);
    assert_eq!(choice.trials[0].n_levels, 1, "the base is tried first");
    assert!(
        choice.trials[1].matches > 2 * choice.trials[0].matches,
        "{:?}",
        choice.trials
    );
    assert_eq!(choice.orb.n_levels, 6);
    assert_eq!(choice.orb.scale_factor, 1.2);
    assert_eq!(choice.frames_used, 2);
    // Thresholds never looser than ORB-SLAM's.
    assert!(choice.distances.low <= 50 && choice.distances.high <= 100);
    assert!(choice.distances.low >= settings.min_low_distance);
}

#[test]
fn trials_are_bounded_and_the_winner_has_the_most_matches() {
    let img = common::test_frame(640, 480);
    // A larger feature count needs an impossible gain here.
    let frames = [img.view(), img.view(), img.view()];
    let base = OrbConfig {
        n_features: 300,
        ..OrbConfig::default()
    };
    let settings = AdaptiveOrbSettings {
        max_trials: 4,
        min_count_gain: 100.0,
        ..single_pair()
    };
    let choice = choose_parameters(&frames, None, &base, &settings).unwrap();
    assert_eq!(
        choice.trials.len(),
        4,
        "3 x 3 + 1 candidates cut at the bound"
    );
    assert_eq!(choice.orb.n_features, 300);
    let best = choice.trials.iter().map(|t| t.matches).max().unwrap();
    let chosen = choice
        .trials
        .iter()
        .find(|t| t.scale_factor == choice.orb.scale_factor && t.n_levels == choice.orb.n_levels)
        .unwrap();
    assert_eq!(chosen.matches, best, "the winner has the most matches");
    // Larger feature counts only with the gain: allowed here, a 1.5x count wins on a frame
    // with more corners than 300.
    let settings = AdaptiveOrbSettings {
        scale_factors: vec![1.2],
        level_counts: vec![8],
        feature_factors: vec![1.5],
        min_count_gain: 0.2,
        ..single_pair()
    };
    let choice = choose_parameters(&frames, None, &base, &settings).unwrap();
    assert_eq!(choice.trials.len(), 2);
    assert_eq!(choice.orb.n_features, 450, "{:?}", choice.trials);
}

#[test]
fn one_frame_is_not_enough() {
    let img = common::test_frame(320, 240);
    let err = choose_parameters(
        &[img.view()],
        None,
        &OrbConfig::default(),
        &AdaptiveOrbSettings::default(),
    );
    assert!(err.is_err());
}
