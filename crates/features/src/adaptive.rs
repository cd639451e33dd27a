//! Adaptive ORB parameters per sequence, after the adaptive-ORB paper (§2): "detecting and
//! extracting features will repeat until finding suitable parameters that achieve the highest
//! number of the extracted features", during map initialisation, then matching with a strict
//! adaptive threshold.
//!
//! Here the repetition is bounded and off the per-frame path (issue 23 forbids unbounded,
//! data-dependent retries while tracking): [`choose_parameters`] runs a fixed list of at most
//! [`AdaptiveOrbSettings::max_trials`] candidate settings (scale factor × level count, then
//! larger feature counts) on a few frame pairs from the start of the sequence, and the winner
//! is held for the whole run. "Most features" is counted as what tracking can use: features
//! found again in the pair's other frame (mutual nearest neighbours passing the ratio test,
//! within `TH_LOW`, orientation-consistent), so a setting cannot win by adding features that
//! never match. The matching thresholds come from the same matches: a quantile of their
//! Hamming distances, never above ORB-SLAM's `TH_LOW` / `TH_HIGH` (strict: it only tightens).

use std::str::FromStr;

use geometry::PinholeCamera;

use crate::FeatureError;
use crate::image::GrayView;
use crate::matching::{self, MatchConfig, TH_HIGH, TH_LOW};
use crate::orb::{OrbConfig, OrbExtractor};

/// How the tracker gets its ORB parameters (`mobile run --features fixed|adaptive…`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum FeatureMode {
    /// The configured settings as they are (scale 1.2, 8 levels, the given count; ORB-SLAM's
    /// matching thresholds).
    #[default]
    Fixed,
    /// [`choose_parameters`]: ORB parameters and matching thresholds from the first frames.
    Adaptive,
    /// Only the ORB parameters adapted (thresholds fixed), for attributing the effect.
    AdaptiveOrb,
    /// Only the matching thresholds adapted (ORB parameters fixed).
    AdaptiveMatch,
}

impl FeatureMode {
    pub fn name(self) -> &'static str {
        match self {
            Self::Fixed => "fixed",
            Self::Adaptive => "adaptive",
            Self::AdaptiveOrb => "adaptive-orb",
            Self::AdaptiveMatch => "adaptive-match",
        }
    }
    /// Whether the ORB parameters come from the search.
    pub fn adapts_orb(self) -> bool {
        matches!(self, Self::Adaptive | Self::AdaptiveOrb)
    }
    /// Whether the matching thresholds come from the search.
    pub fn adapts_matching(self) -> bool {
        matches!(self, Self::Adaptive | Self::AdaptiveMatch)
    }
}

impl FromStr for FeatureMode {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        [
            Self::Fixed,
            Self::Adaptive,
            Self::AdaptiveOrb,
            Self::AdaptiveMatch,
        ]
        .into_iter()
        .find(|m| m.name() == s)
        .ok_or_else(|| {
            format!("unknown feature mode `{s}` (fixed, adaptive, adaptive-orb, adaptive-match)")
        })
    }
}

/// Hamming thresholds of the tracker's searches.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct MatchDistances {
    /// Searches without a geometric prior (ORB-SLAM's `TH_LOW`).
    pub low: u32,
    /// Projection-guided searches (ORB-SLAM's `TH_HIGH`).
    pub high: u32,
}

impl Default for MatchDistances {
    fn default() -> Self {
        Self {
            low: TH_LOW,
            high: TH_HIGH,
        }
    }
}

/// Bounds of the parameter search.
#[derive(Clone, Debug, PartialEq)]
pub struct AdaptiveOrbSettings {
    /// Pyramid scale factors tried.
    pub scale_factors: Vec<f32>,
    /// Level counts tried with each scale factor.
    pub level_counts: Vec<usize>,
    /// Multiples of the configured feature count tried (in order, after the best scale and
    /// levels); a larger count is kept only when it adds `min_count_gain` of the matches.
    pub feature_factors: Vec<f32>,
    /// Fraction of extra matches a larger feature count must bring (it costs time per frame).
    pub min_count_gain: f32,
    /// Frame pairs used: (0, gap), (gap, 2 gap), … of the sequence's first frames.
    pub pairs: usize,
    /// Frames between the two frames of a pair.
    pub pair_gap: usize,
    /// Total candidate settings evaluated (the bound on the repetition).
    pub max_trials: usize,
    /// Lowe ratio of the counted matches.
    pub ratio: f32,
    /// Quantile of the counted matches' distances that sets the low threshold.
    pub distance_quantile: f32,
    /// Never tighten the low threshold below this (the high one stays twice the low one).
    pub min_low_distance: u32,
}

impl Default for AdaptiveOrbSettings {
    fn default() -> Self {
        Self {
            scale_factors: vec![1.2, 1.15, 1.3],
            level_counts: vec![8, 6, 10],
            feature_factors: vec![1.5],
            min_count_gain: 0.25,
            pairs: 2,
            pair_gap: 3,
            max_trials: 12,
            ratio: matching::DEFAULT_RATIO,
            distance_quantile: 0.95,
            min_low_distance: 35,
        }
    }
}

impl AdaptiveOrbSettings {
    /// Checks every field, naming the bad one.
    pub fn validate(&self) -> Result<(), FeatureError> {
        let bad =
            |field: &'static str, reason: String| Err(FeatureError::BadConfig { field, reason });
        if self.scale_factors.is_empty()
            || self.scale_factors.iter().any(|&s| !(s > 1.0 && s <= 4.0))
        {
            return bad(
                "scale_factors",
                format!(
                    "{:?}: need at least one, each in (1, 4]",
                    self.scale_factors
                ),
            );
        }
        if self.level_counts.is_empty() || self.level_counts.iter().any(|&n| n == 0 || n > 32) {
            return bad(
                "level_counts",
                format!("{:?}: need at least one, each in 1..=32", self.level_counts),
            );
        }
        if self.feature_factors.iter().any(|&f| !(f > 1.0 && f <= 4.0)) {
            return bad(
                "feature_factors",
                format!("{:?}: each in (1, 4]", self.feature_factors),
            );
        }
        if !(self.min_count_gain >= 0.0 && self.min_count_gain.is_finite()) {
            return bad("min_count_gain", format!("{} < 0", self.min_count_gain));
        }
        if self.pairs == 0 || self.pair_gap == 0 {
            return bad("pairs", "need at least one pair, gap at least 1".into());
        }
        if self.max_trials == 0 {
            return bad("max_trials", "must be at least 1".into());
        }
        if !(self.ratio > 0.0 && self.ratio <= 1.0) {
            return bad("ratio", format!("{} is not in (0, 1]", self.ratio));
        }
        if !(self.distance_quantile > 0.0 && self.distance_quantile <= 1.0) {
            return bad(
                "distance_quantile",
                format!("{} is not in (0, 1]", self.distance_quantile),
            );
        }
        if self.min_low_distance == 0 || self.min_low_distance > TH_LOW {
            return bad(
                "min_low_distance",
                format!("{} is not in 1..={TH_LOW}", self.min_low_distance),
            );
        }
        Ok(())
    }

    /// Frames the search reads: 0, gap, …, pairs × gap.
    pub fn frames_needed(&self) -> usize {
        self.pairs * self.pair_gap + 1
    }
}

/// One evaluated candidate.
#[derive(Clone, Debug, PartialEq)]
pub struct Trial {
    pub scale_factor: f32,
    pub n_levels: usize,
    pub n_features: usize,
    /// Features extracted, summed over the pairs' frames.
    pub features: usize,
    /// Counted matches, summed over the pairs.
    pub matches: usize,
}

/// What [`choose_parameters`] settled on.
#[derive(Clone, Debug, PartialEq)]
pub struct AdaptiveChoice {
    /// The base settings with the chosen scale factor, levels and feature count.
    pub orb: OrbConfig,
    pub distances: MatchDistances,
    /// Every candidate, in the order tried (the first is the base settings).
    pub trials: Vec<Trial>,
    /// Frames actually used (a sequence shorter than `frames_needed` uses fewer pairs).
    pub frames_used: usize,
}

/// Chooses ORB parameters and matching thresholds on `frames` (the first frames of a sequence,
/// at least 2). At most `settings.max_trials` candidates are extracted, the base settings first;
/// ties keep the earlier candidate, so a sequence where nothing helps keeps the base.
pub fn choose_parameters(
    frames: &[GrayView<'_>],
    camera: Option<&PinholeCamera>,
    base: &OrbConfig,
    settings: &AdaptiveOrbSettings,
) -> Result<AdaptiveChoice, FeatureError> {
    settings.validate()?;
    base.validate()?;
    let pairs: Vec<(usize, usize)> = (0..settings.pairs)
        .map(|p| (p * settings.pair_gap, (p + 1) * settings.pair_gap))
        .filter(|&(_, b)| b < frames.len())
        .collect();
    let (pairs, frames_used) = if pairs.is_empty() {
        if frames.len() < 2 {
            return Err(FeatureError::BadConfig {
                field: "frames",
                reason: format!("{} frames: the search needs a pair", frames.len()),
            });
        }
        (vec![(0, frames.len() - 1)], frames.len())
    } else {
        let used = pairs.last().map_or(0, |p| p.1 + 1);
        (pairs, used)
    };

    let mut candidates: Vec<(f32, usize)> = vec![(base.scale_factor, base.n_levels)];
    for &s in &settings.scale_factors {
        for &n in &settings.level_counts {
            if !candidates.contains(&(s, n)) {
                candidates.push((s, n));
            }
        }
    }
    let mut trials = Vec::new();
    let mut best: Option<(usize, Vec<u32>, OrbConfig)> = None;
    for (scale_factor, n_levels) in candidates {
        if trials.len() >= settings.max_trials {
            break;
        }
        let config = OrbConfig {
            scale_factor,
            n_levels,
            ..base.clone()
        };
        let (trial, distances) = evaluate(&config, frames, &pairs, camera, settings)?;
        let better = best.as_ref().is_none_or(|b| trial.matches > b.0);
        if better {
            best = Some((trial.matches, distances, config));
        }
        trials.push(trial);
    }
    // More features only where they pay: each step must add `min_count_gain` of the matches.
    let Some((mut best_matches, mut best_distances, mut best_config)) = best else {
        return Err(FeatureError::BadConfig {
            field: "max_trials",
            reason: "no candidate evaluated".into(),
        });
    };
    for &factor in &settings.feature_factors {
        if trials.len() >= settings.max_trials {
            break;
        }
        let config = OrbConfig {
            n_features: ((base.n_features as f32) * factor).round() as usize,
            ..best_config.clone()
        };
        let (trial, distances) = evaluate(&config, frames, &pairs, camera, settings)?;
        let needed = best_matches as f32 * (1.0 + settings.min_count_gain);
        let keep = trial.matches as f32 >= needed && trial.matches > best_matches;
        trials.push(trial);
        if !keep {
            break;
        }
        best_matches = trials.last().map_or(best_matches, |t| t.matches);
        best_distances = distances;
        best_config = config;
    }
    Ok(AdaptiveChoice {
        orb: best_config,
        distances: thresholds_from(&mut best_distances, settings),
        trials,
        frames_used,
    })
}

/// The low threshold at the quantile of the counted matches' distances, clamped to
/// [`min_low_distance`, `TH_LOW`]; the high one twice that, at most `TH_HIGH`.
pub fn thresholds_from(distances: &mut [u32], settings: &AdaptiveOrbSettings) -> MatchDistances {
    if distances.is_empty() {
        return MatchDistances::default();
    }
    distances.sort_unstable();
    let rank = ((settings.distance_quantile * distances.len() as f32).ceil() as usize)
        .clamp(1, distances.len());
    let low = distances[rank - 1].clamp(settings.min_low_distance, TH_LOW);
    MatchDistances {
        low,
        high: (2 * low).min(TH_HIGH),
    }
}

fn evaluate(
    config: &OrbConfig,
    frames: &[GrayView<'_>],
    pairs: &[(usize, usize)],
    camera: Option<&PinholeCamera>,
    settings: &AdaptiveOrbSettings,
) -> Result<(Trial, Vec<u32>), FeatureError> {
    let mut extractor = OrbExtractor::new(config.clone())?;
    let mut extracted = std::collections::BTreeMap::new();
    for &(a, b) in pairs {
        for i in [a, b] {
            if let std::collections::btree_map::Entry::Vacant(e) = extracted.entry(i) {
                e.insert(extractor.extract(frames[i], camera)?);
            }
        }
    }
    let match_config = MatchConfig {
        ratio: settings.ratio,
        cross_check: true,
        max_distance: TH_LOW,
    };
    let mut distances = Vec::new();
    for &(a, b) in pairs {
        let (fa, fb) = (&extracted[&a], &extracted[&b]);
        let found = matching::match_descriptors(&fa.descriptors, &fb.descriptors, &match_config);
        let consistent = matching::filter_by_orientation(&found, &fa.keypoints, &fb.keypoints);
        distances.extend(consistent.iter().map(|m| m.distance));
    }
    let trial = Trial {
        scale_factor: config.scale_factor,
        n_levels: config.n_levels,
        n_features: config.n_features,
        features: extracted.values().map(|f| f.len()).sum(),
        matches: distances.len(),
    };
    Ok((trial, distances))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn modes_round_trip_and_reject_unknown_names() {
        for m in [
            FeatureMode::Fixed,
            FeatureMode::Adaptive,
            FeatureMode::AdaptiveOrb,
            FeatureMode::AdaptiveMatch,
        ] {
            assert_eq!(m.name().parse::<FeatureMode>(), Ok(m));
        }
        assert!("adaptiv".parse::<FeatureMode>().is_err());
        assert!(FeatureMode::Adaptive.adapts_orb() && FeatureMode::Adaptive.adapts_matching());
        assert!(!FeatureMode::AdaptiveOrb.adapts_matching());
        assert!(!FeatureMode::AdaptiveMatch.adapts_orb());
    }

    #[test]
    fn thresholds_follow_the_quantile_within_the_bounds() {
        let s = AdaptiveOrbSettings::default();
        // 20 distances 21..=40: the 95 % quantile is the 19th, 39.
        let mut d: Vec<u32> = (21..=40).rev().collect();
        assert_eq!(
            thresholds_from(&mut d, &s),
            MatchDistances { low: 39, high: 78 }
        );
        // Very close matches: clamped up to the floor.
        let mut d = vec![3; 50];
        assert_eq!(thresholds_from(&mut d, &s).low, s.min_low_distance);
        // Never looser than ORB-SLAM's thresholds.
        let mut d = vec![50; 10];
        assert_eq!(thresholds_from(&mut d, &s), MatchDistances::default());
        assert_eq!(thresholds_from(&mut [], &s), MatchDistances::default());
    }

    #[test]
    fn settings_errors_name_the_field() {
        let cases: [(&str, AdaptiveOrbSettings); 4] = [
            (
                "scale_factors",
                AdaptiveOrbSettings {
                    scale_factors: vec![1.2, 1.0],
                    ..Default::default()
                },
            ),
            (
                "level_counts",
                AdaptiveOrbSettings {
                    level_counts: vec![],
                    ..Default::default()
                },
            ),
            (
                "max_trials",
                AdaptiveOrbSettings {
                    max_trials: 0,
                    ..Default::default()
                },
            ),
            (
                "min_low_distance",
                AdaptiveOrbSettings {
                    min_low_distance: 60,
                    ..Default::default()
                },
            ),
        ];
        for (want, s) in cases {
            match s.validate() {
                Err(FeatureError::BadConfig { field, .. }) => assert_eq!(field, want),
                other => panic!("{want}: {other:?}"),
            }
        }
        assert!(AdaptiveOrbSettings::default().validate().is_ok());
    }
}
