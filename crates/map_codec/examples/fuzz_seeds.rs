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
        scene_points: 800,
        features_per_keyframe: 0,
        ..SyntheticConfig::default()
    }));
    let bytes = encode(&s, &CodecConfig::default())?;
    println!(
        "seed-correlated: {} bytes, {} points",
        bytes.len(),
        s.streamlined()?.points.len()
    );
    std::fs::write(format!("{dir}/seed-correlated"), bytes)?;
    // The same with some observations far from every other of their point (new random
    // descriptors), so that they are coded bit by bit and the fuzzer reaches those lanes.
    let mut s = synthetic_submap(&SyntheticConfig {
        seed: 8,
        keyframes: 2,
        margin_keyframes: 1,
        scene_points: 800,
        features_per_keyframe: 0,
        ..SyntheticConfig::default()
    });
    let mut x = 0x2545_F491_4F6C_DD1Du64;
    for (k, kf) in s.keyframes.iter_mut().enumerate() {
        for f in &mut kf.features {
            if k % 2 == 1 && f.point_id.is_some_and(|p| p % 2 == 0) {
                for b in f.descriptor.iter_mut() {
                    x ^= x << 13;
                    x ^= x >> 7;
                    x ^= x << 17;
                    *b = x as u8;
                }
            }
        }
    }
    let s = with_correlated_bits(s);
    let bytes = encode(&s, &CodecConfig::default())?;
    println!(
        "seed-fresh: {} bytes, {} points",
        bytes.len(),
        s.streamlined()?.points.len()
    );
    std::fs::write(format!("{dir}/seed-fresh"), bytes)?;
    Ok(())
}
