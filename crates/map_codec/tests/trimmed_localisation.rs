//! Issue 6: "Trimming keeps every keyframe at ≥ 40 points and the tracking accuracy of a map
//! decoded from a trimmed submap is within 5 % ATE of the untrimmed one (relocalise and track
//! against it)". Protocol in `support/localisation.rs`. Run with `--nocapture` for the figures.

mod support;

use map_codec::TrimConfig;
use support::localisation::{
    Localisation, MAX_TRIMMED_ATE_RATIO, MIN_LOCALISED_RATIO, localise, localise_in_decoded,
    map_sequence,
};

fn trimmed_vs_untrimmed(spec: &str, features: Option<usize>, trim: TrimConfig) {
    let mapped = map_sequence(spec, features).unwrap();
    eprintln!(
        "{spec}: SLAM run {:.1} s, ATE {:.4} m, {} keyframes, {} points",
        mapped.slam_seconds,
        mapped.slam_ate_m,
        mapped.map.n_keyframes(),
        mapped.map.n_points()
    );
    let original = localise(&mapped, mapped.map.clone(), "original map");
    eprintln!("  {}", original.line());
    let untrimmed = localise_in_decoded(&mapped, None, "decoded untrimmed");
    eprintln!("  {}", untrimmed.line());
    let label = format!(
        "decoded trimmed (floor {}, keep {})",
        trim.min_points_per_keyframe, trim.keep_fraction
    );
    let trimmed = localise_in_decoded(&mapped, Some(&trim), &label);
    eprintln!("  {}", trimmed.line());
    check(spec, &trim, &untrimmed, &trimmed);
}

fn check(spec: &str, trim: &TrimConfig, untrimmed: &Localisation, trimmed: &Localisation) {
    assert!(
        trimmed.min_points_per_keyframe
            >= trim
                .min_points_per_keyframe
                .min(untrimmed.min_points_per_keyframe),
        "{spec}: a keyframe keeps {} points",
        trimmed.min_points_per_keyframe
    );
    assert!(
        trimmed.localised_fraction >= MIN_LOCALISED_RATIO * untrimmed.localised_fraction,
        "{spec}: trimmed map localises {:.1} % of frames, untrimmed {:.1} %",
        100.0 * trimmed.localised_fraction,
        100.0 * untrimmed.localised_fraction
    );
    let (Some(t), Some(u)) = (trimmed.ate_m, untrimmed.ate_m) else {
        panic!(
            "{spec}: no ATE: trimmed {:?}, untrimmed {:?}",
            trimmed.ate_m, untrimmed.ate_m
        );
    };
    assert!(
        t <= MAX_TRIMMED_ATE_RATIO * u,
        "{spec}: trimmed ATE {t:.4} m vs untrimmed {u:.4} m (ratio {:.3})",
        t / u
    );
}

/// The default trim (the paper's floor of 40 points per keyframe, 30 % of the points kept:
/// see `map_codec::trim::DEFAULT_KEEP_FRACTION` for the measured sweep).
#[test]
fn synthetic_loop_default_trim_localises_as_well() {
    trimmed_vs_untrimmed("synthetic:warehouse-loop", None, TrimConfig::default());
}

/// KITTI 07 (first 160 frames) with the feature count of slam/tests/accuracy.rs.
fn kitti_07(trim: TrimConfig) {
    let Some(root) = dataset::shared_dataset_for_test("kitti-07-first160") else {
        return;
    };
    let spec = format!("kitti:{}", root.join("sequences/07").display());
    trimmed_vs_untrimmed(&spec, Some(2000), trim);
}

#[test]
fn kitti_07_default_trim_localises_as_well() {
    kitti_07(TrimConfig::default());
}
