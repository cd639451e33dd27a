//! Writes seed inputs for the decoder fuzz target: `fuzz_seeds <directory>`.
use map_codec::testing::{SyntheticConfig, synthetic_submap, with_correlated_bits};
use map_codec::{CodecConfig, Precision, QuantisationSteps, TrimConfig, encode, encode_trimmed};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let dir = std::env::args()
        .nth(1)
        .ok_or("usage: fuzz_seeds <directory>")?;
    std::fs::create_dir_all(&dir)?;
    let quantised = CodecConfig {
        precision: Precision::Quantised(QuantisationSteps {
            position_m: 1e-3,
            translation_m: 1e-4,
            quaternion: 1e-5,
            keypoint_px: 0.125,
        }),
        ..CodecConfig::default()
    };
    let no_lattice = CodecConfig {
        keypoint_lattice: None,
        ..CodecConfig::default()
    };
    for seed in 0..6u64 {
        let cfg = SyntheticConfig {
            seed,
            keyframes: 2 + seed as usize % 3,
            margin_keyframes: 1,
            scene_points: 150 + 50 * seed as usize,
            features_per_keyframe: 0,
            ..SyntheticConfig::default()
        };
        let s = synthetic_submap(&cfg);
        let codec = [CodecConfig::default(), quantised, no_lattice][seed as usize % 3];
        std::fs::write(format!("{dir}/seed-{seed}"), encode(&s, &codec)?)?;
        if seed == 0 {
            let trim = TrimConfig {
                min_points_per_keyframe: 5,
                ..TrimConfig::default()
            };
            std::fs::write(
                format!("{dir}/seed-trimmed"),
                encode_trimmed(&s, &trim, &codec)?.0,
            )?;
        }
    }
    // Correlated descriptor bits (bit 2k + 1 copies bit 2k), so that the root model learns
    // contexts and the fuzzer reaches the structure and the context-coded root bits.
    let s = with_correlated_bits(synthetic_submap(&SyntheticConfig {
        seed: 7,
        keyframes: 2,
        margin_keyframes: 1,
        scene_points: 120,
        features_per_keyframe: 0,
        ..SyntheticConfig::default()
    }));
    let bytes = encode(&s, &CodecConfig::default())?;
    println!("seed-correlated: {} bytes", bytes.len());
    std::fs::write(format!("{dir}/seed-correlated"), bytes)?;
    Ok(())
}
