//! `--features fixed|adaptive…`: the tracker's ORB parameters and matching thresholds, fixed or
//! chosen per sequence on its first frames ([`features::adaptive::choose_parameters`]) before
//! tracking starts, then held for the whole run (no per-frame retries, issue 23).

use std::time::Instant;

use features::adaptive::{AdaptiveOrbSettings, choose_parameters};
use features::{AdaptiveChoice, FeatureError, FeatureMode, GrayView};
use serde_json::{Value, json};
use tracker::TrackerSettings;

/// Why the parameters could not be chosen.
#[derive(Debug, thiserror::Error)]
pub enum FeatureModeError {
    #[error("reading calibration frame {index}: {source}")]
    Frame {
        index: usize,
        source: dataset::DatasetError,
    },
    #[error("choosing ORB parameters: {0}")]
    Features(#[from] FeatureError),
}

/// What [`apply`] did, for report.json.
#[derive(Clone, Debug)]
pub struct FeatureModeReport {
    pub mode: FeatureMode,
    pub choice: Option<AdaptiveChoice>,
    /// Time the search took (before the first frame is tracked).
    pub search_ms: f64,
}

/// Sets `settings.orb` / `settings.match_distances` as `mode` says; adaptive modes read the
/// first frames of `sequence` (a handful, `AdaptiveOrbSettings::frames_needed`).
pub fn apply(
    mode: FeatureMode,
    sequence: &dataset::Sequence,
    settings: &mut TrackerSettings,
    search: &AdaptiveOrbSettings,
) -> Result<FeatureModeReport, FeatureModeError> {
    if mode == FeatureMode::Fixed {
        return Ok(FeatureModeReport {
            mode,
            choice: None,
            search_ms: 0.0,
        });
    }
    let start = Instant::now();
    let n = search.frames_needed().min(sequence.len());
    let images = (0..n)
        .map(|index| {
            sequence
                .frame(index)
                .map(|f| f.image)
                .map_err(|source| FeatureModeError::Frame { index, source })
        })
        .collect::<Result<Vec<_>, _>>()?;
    let views = images
        .iter()
        .map(GrayView::from_image)
        .collect::<Result<Vec<_>, _>>()?;
    let choice = choose_parameters(&views, Some(&settings.camera), &settings.orb, search)?;
    if mode.adapts_orb() {
        settings.orb.scale_factor = choice.orb.scale_factor;
        settings.orb.n_levels = choice.orb.n_levels;
        settings.orb.n_features = choice.orb.n_features;
    }
    if mode.adapts_matching() {
        settings.match_distances = choice.distances;
    }
    Ok(FeatureModeReport {
        mode,
        choice: Some(choice),
        search_ms: start.elapsed().as_secs_f64() * 1e3,
    })
}

impl FeatureModeReport {
    /// `report.json`'s `features` entry: the mode, the settings the tracker ran with and, for
    /// adaptive modes, every trial.
    pub fn to_json(&self, settings: &TrackerSettings) -> Value {
        let trials: Vec<Value> = self
            .choice
            .iter()
            .flat_map(|c| &c.trials)
            .map(|t| {
                json!({
                    "scale_factor": t.scale_factor,
                    "n_levels": t.n_levels,
                    "n_features": t.n_features,
                    "features": t.features,
                    "matches": t.matches,
                })
            })
            .collect();
        json!({
            "mode": self.mode.name(),
            "scale_factor": settings.orb.scale_factor,
            "n_levels": settings.orb.n_levels,
            "n_features": settings.orb.n_features,
            "match_distance_low": settings.match_distances.low,
            "match_distance_high": settings.match_distances.high,
            "search_ms": self.search_ms,
            "search_frames": self.choice.as_ref().map(|c| c.frames_used),
            "trials": trials,
        })
    }

    /// One line for the run's summary.
    pub fn summary(&self, settings: &TrackerSettings) -> String {
        format!(
            "features {}: scale {} x {} levels, {} features, Hamming {}/{}{}",
            self.mode.name(),
            settings.orb.scale_factor,
            settings.orb.n_levels,
            settings.orb.n_features,
            settings.match_distances.low,
            settings.match_distances.high,
            match &self.choice {
                Some(c) => format!(
                    " ({} trials on {} frames, {:.0} ms)",
                    c.trials.len(),
                    c.frames_used,
                    self.search_ms
                ),
                None => String::new(),
            }
        )
    }
}
