//! Round trips on synthetic submaps and property tests on random ones.

use map_codec::testing::{
    SyntheticConfig, summarise, synthetic_submap, synthetic_submap_with_information,
    use_vector_lanes, with_correlated_bits,
};
use map_codec::{
    CodecConfig, CovisibilityEdge, DescriptorContexts, Feature, Keyframe, MapPoint, Precision,
    QuantisationSteps, Submap, TrimConfig, TrimMethod, decode, encode, encode_trimmed, hamming,
    stats, to_raw_bytes,
};
use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use proptest::prelude::*;

fn small_synthetic(seed: u64) -> Submap {
    synthetic_submap(&SyntheticConfig {
        seed,
        keyframes: 20,
        scene_points: 4000,
        ..SyntheticConfig::default()
    })
}

#[test]
fn synthetic_submaps_look_like_orb_maps() {
    let s = small_synthetic(3);
    let sum = summarise(&s.streamlined().unwrap());
    println!("{sum:?}");
    assert_eq!(sum.keyframes, 20);
    assert!(sum.mean_observations_per_point > 2.0, "{sum:?}");
    assert!(sum.mean_points_per_keyframe > 100.0, "{sum:?}");
    assert!(
        (5.0..=40.0).contains(&sum.mean_distance_to_point),
        "{sum:?}"
    );
    assert!(
        (5.0..=40.0).contains(&sum.mean_distance_between_observations),
        "{sum:?}"
    );
    // Unassociated features exist and are dropped by streamlining.
    assert!(
        s.keyframes
            .iter()
            .any(|k| k.features.iter().any(|f| f.point_id.is_none()))
    );
}

#[test]
fn descriptor_information_bounds_what_the_codec_spends() {
    let cfg = SyntheticConfig {
        seed: 2,
        keyframes: 20,
        scene_points: 4000,
        ..SyntheticConfig::default()
    };
    let (s, info) = synthetic_submap_with_information(&cfg);
    assert_eq!(s, small_synthetic(2), "same submap as synthetic_submap");
    let st = stats(&encode(&s, &CodecConfig::default()).unwrap()).unwrap();
    let spent: usize = st
        .sections
        .iter()
        .filter(|x| x.name == "root_descriptors" || x.name == "residuals")
        .map(|x| x.bytes)
        .sum();
    let observations = st.counts.observations as f64;
    println!("{info:?}, codec {spent} B for {observations} observations");
    // Knowing the unstable bits can only help; every observation carries at least the flips of
    // its ≥ 24 unstable bits (24 · H(0.3) ≈ 21 bits); the codec, which knows neither the
    // unstable bits nor the viewing angles, does not beat the estimate.
    assert!(
        info.given_unstable_bits < info.learning_unstable_bits,
        "{info:?}"
    );
    assert!(info.given_unstable_bits > 30.0 * observations, "{info:?}");
    assert!(info.learning_unstable_bits / 8.0 < spent as f64, "{info:?}");
}

#[test]
fn lossless_round_trip_is_exact_on_synthetic_submaps() {
    for seed in [1, 2] {
        let s = small_synthetic(seed);
        let bytes = encode(&s, &CodecConfig::default()).unwrap();
        let decoded = decode(&bytes).unwrap();
        assert_eq!(decoded, s.streamlined().unwrap());
        let raw = to_raw_bytes(&s).unwrap();
        assert!(
            bytes.len() * 2 < raw.len(),
            "{} vs raw {}",
            bytes.len(),
            raw.len()
        );
        let st = stats(&bytes).unwrap();
        assert_eq!(st.total_bytes, bytes.len());
        assert_eq!(
            st.header_bytes + st.sections.iter().map(|s| s.bytes).sum::<usize>(),
            bytes.len()
        );
        assert_eq!(st.counts.points as usize, decoded.points.len());
    }
}

#[test]
fn every_descriptor_mode_round_trips_and_contexts_pay_on_correlated_bits() {
    let s = with_correlated_bits(small_synthetic(3));
    let canonical = s.streamlined().unwrap();
    let mut sizes = Vec::new();
    for mode in [
        DescriptorContexts::None,
        DescriptorContexts::Roots,
        DescriptorContexts::RootsAndObservations,
    ] {
        let cfg = CodecConfig {
            descriptor_contexts: mode,
            ..CodecConfig::default()
        };
        let bytes = encode(&s, &cfg).unwrap();
        assert_eq!(decode(&bytes).unwrap(), canonical, "{mode:?}");
        sizes.push(bytes.len());
    }
    // Half the bits are copies: the roots in context cost about half.
    assert!(sizes[1] < sizes[0], "{sizes:?}");
    assert!(sizes[2] <= sizes[1], "{sizes:?}");
}

/// Correlated bits, with every other observation of some points replaced by a new random
/// descriptor: far from its point, so coded bit by bit (in waves when its parent is too).
fn with_far_observations(seed: u64) -> Submap {
    let mut s = small_synthetic(seed);
    let mut x = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    for (k, kf) in s.keyframes.iter_mut().enumerate() {
        for f in &mut kf.features {
            if k % 2 == 1 && f.point_id.is_some_and(|p| p % 3 == 0) {
                for b in f.descriptor.iter_mut() {
                    x ^= x << 13;
                    x ^= x >> 7;
                    x ^= x << 17;
                    *b = x as u8;
                }
            }
        }
    }
    with_correlated_bits(s)
}

#[test]
fn scalar_and_vector_lanes_agree_and_far_observations_go_bit_by_bit() {
    let s = with_far_observations(5);
    let canonical = s.streamlined().unwrap();
    let default = encode(&s, &CodecConfig::default()).unwrap();
    let residuals_only = encode(
        &s,
        &CodecConfig {
            descriptor_contexts: DescriptorContexts::Roots,
            ..CodecConfig::default()
        },
    )
    .unwrap();
    // Far observations of correlated bits: cheaper bit by bit than as residuals.
    assert!(
        (default.len() as f64) < 0.97 * residuals_only.len() as f64,
        "{} vs {}",
        default.len(),
        residuals_only.len()
    );
    use_vector_lanes(false);
    let scalar = encode(&s, &CodecConfig::default()).unwrap();
    let scalar_decoded = decode(&default).unwrap();
    use_vector_lanes(true);
    assert_eq!(scalar, default, "the scalar encoder writes the same bytes");
    assert_eq!(scalar_decoded, canonical);
    assert_eq!(decode(&default).unwrap(), canonical);
}

#[test]
fn quantised_round_trip_respects_the_stated_bounds() {
    let s = small_synthetic(4).streamlined().unwrap();
    let steps = QuantisationSteps {
        position_m: 1e-3,
        translation_m: 1e-4,
        quaternion: 1e-5,
        keypoint_px: 0.125,
    };
    let cfg = CodecConfig {
        precision: Precision::Quantised(steps),
        ..CodecConfig::default()
    };
    let bytes = encode(&s, &cfg).unwrap();
    let lossless = encode(&s, &CodecConfig::default()).unwrap();
    assert!(bytes.len() < lossless.len());
    let d = decode(&bytes).unwrap();
    assert_eq!(d.points.len(), s.points.len());
    for (a, b) in s.points.iter().zip(&d.points) {
        assert_eq!(a.id, b.id);
        assert_eq!(a.descriptor, b.descriptor);
        for i in 0..3 {
            let tol = steps.position_m / 2.0 + f32::EPSILON as f64 * a.position[i].abs() as f64;
            assert!(((a.position[i] - b.position[i]) as f64).abs() <= tol);
        }
    }
    for (a, b) in s.keyframes.iter().zip(&d.keyframes) {
        assert_eq!(a.id, b.id);
        let dt = a.camera_from_world.translation.vector - b.camera_from_world.translation.vector;
        assert!(dt.amax() <= steps.translation_m / 2.0 + 1e-12);
        let angle = a
            .camera_from_world
            .rotation
            .angle_to(&b.camera_from_world.rotation);
        assert!(angle <= steps.max_rotation_error_rad(), "{angle}");
        assert_eq!(a.features.len(), b.features.len());
        for (fa, fb) in a.features.iter().zip(&b.features) {
            assert_eq!(fa.descriptor, fb.descriptor);
            assert_eq!(fa.point_id, fb.point_id);
            for i in 0..2 {
                let tol = steps.keypoint_px / 2.0 + 1e-4;
                assert!(((fa.keypoint[i] - fb.keypoint[i]) as f64).abs() <= tol);
            }
        }
    }
}

#[test]
fn trimming_keeps_the_floor_and_shrinks_the_map() {
    let s = small_synthetic(5);
    let full = encode(&s, &CodecConfig::default()).unwrap();
    for method in [TrimMethod::Greedy, TrimMethod::Lp, TrimMethod::Best] {
        let cfg = TrimConfig {
            method,
            ..TrimConfig::default()
        };
        let (bytes, report) = encode_trimmed(&s, &cfg, &CodecConfig::default()).unwrap();
        println!(
            "{method:?}: {} -> {} bytes, {report:?}",
            full.len(),
            bytes.len()
        );
        assert!(bytes.len() < full.len());
        let d = decode(&bytes).unwrap();
        assert!(stats(&bytes).unwrap().trimmed);
        for kf in &d.keyframes {
            let before = s.keyframes.iter().find(|k| k.id == kf.id).unwrap();
            let had = before
                .features
                .iter()
                .filter(|f| f.point_id.is_some())
                .count();
            assert!(
                kf.features.len() >= had.min(40),
                "keyframe {} keeps {}",
                kf.id,
                kf.features.len()
            );
        }
        if let (Some(g), Some(l)) = (&report.greedy, &report.lp) {
            assert_eq!(bytes.len(), g.encoded_bytes.min(l.encoded_bytes));
        }
    }
}

#[test]
fn encoder_rejects_inconsistent_submaps() {
    let mut s = small_synthetic(6);
    let pid = s.points[0].id;
    s.points.push(s.points[0].clone());
    assert!(encode(&s, &CodecConfig::default()).is_err());
    let mut s = small_synthetic(6);
    s.points.retain(|p| p.id != pid);
    assert!(encode(&s, &CodecConfig::default()).is_err());
    let mut s = small_synthetic(6);
    let f = s.keyframes[0]
        .features
        .iter()
        .find(|f| f.point_id.is_some())
        .unwrap()
        .clone();
    s.keyframes[0].features.push(f);
    assert!(encode(&s, &CodecConfig::default()).is_err());
    // The same checks when the submap is already in canonical order (the encoder then does
    // not copy it): an unknown point, two observations of one point in a keyframe.
    let canonical = small_synthetic(6).streamlined().unwrap();
    let mut s = canonical.clone();
    let pid = s.keyframes[0].features[0].point_id.unwrap();
    s.points.retain(|p| p.id != pid);
    assert!(matches!(
        encode(&s, &CodecConfig::default()),
        Err(map_codec::EncodeError::Model(map_codec::ModelError::UnknownPoint { point_id, .. })) if point_id == pid
    ));
    let mut s = canonical;
    let f = s.keyframes[0].features[0].clone();
    s.keyframes[0].features.insert(0, f);
    assert!(encode(&s, &CodecConfig::default()).is_err());
}

#[test]
fn corrupted_bytes_are_rejected_without_panicking() {
    let s = small_synthetic(7);
    let bytes = encode(&s, &CodecConfig::default()).unwrap();
    // Checksum catches every single-byte change.
    for i in (0..bytes.len()).step_by(bytes.len() / 97 + 1) {
        let mut b = bytes.clone();
        b[i] ^= 0x5A;
        assert!(decode(&b).is_err(), "flip at {i} accepted");
    }
    // Truncations.
    for len in [0, 3, 15, 16, 40, bytes.len() / 2, bytes.len() - 1] {
        assert!(decode(&bytes[..len]).is_err());
    }
    // Wrong magic / version name the header.
    let mut b = bytes.clone();
    b[0] = b'X';
    assert_eq!(decode(&b).unwrap_err().section, "header");
}

// ---- property tests on random submaps ----

fn arb_descriptor() -> impl Strategy<Value = [u8; 32]> {
    prop::array::uniform32(any::<u8>())
}

fn arb_f32() -> impl Strategy<Value = f32> {
    prop_oneof![
        any::<u32>().prop_map(f32::from_bits),
        (0.0f32..2000.0),
        (0u32..2000).prop_map(|v| v as f32),
    ]
}

prop_compose! {
    fn arb_submap()(
        n_points in 0usize..40,
        n_kf in 1usize..8,
        seed_descs in prop::collection::vec(arb_descriptor(), 40),
        flips in prop::collection::vec(prop::collection::vec(0u32..256, 0..50), 8 * 40),
        kps in prop::collection::vec((arb_f32(), arb_f32()), 8 * 40),
        observe in prop::collection::vec(any::<bool>(), 8 * 40),
        ids in prop::collection::btree_set(any::<u64>(), 48),
        positions in prop::collection::vec((arb_f32(), arb_f32(), arb_f32()), 40),
        poses in prop::collection::vec((prop::array::uniform3(-100.0f64..100.0), prop::array::uniform3(-3.2f64..3.2)), 8),
        edges in prop::collection::vec((any::<u64>(), any::<u32>()), 0..10),
        meta in (any::<u32>(), any::<u32>(), any::<u64>()),
    ) -> Submap {
        let ids: Vec<u64> = ids.into_iter().collect();
        let points: Vec<MapPoint> = (0..n_points).map(|p| MapPoint {
            id: ids[p],
            position: [positions[p].0, positions[p].1, positions[p].2],
            descriptor: seed_descs[p],
        }).collect();
        let keyframes = (0..n_kf).map(|k| {
            let mut features = Vec::new();
            for p in 0..n_points {
                let i = k * 40 + p;
                if observe[i] {
                    let mut d = seed_descs[p];
                    for &b in &flips[i] { d[(b / 8) as usize] ^= 1 << (b % 8); }
                    features.push(Feature { keypoint: [kps[i].0, kps[i].1], descriptor: d, point_id: Some(ids[p]) });
                } else if i % 3 == 0 {
                    features.push(Feature { keypoint: [kps[i].0, kps[i].1], descriptor: seed_descs[(p + 1) % 40], point_id: None });
                }
            }
            let (t, r) = poses[k];
            let mut covisibility: Vec<CovisibilityEdge> = edges.iter().skip(k).take(3)
                .map(|&(id, w)| CovisibilityEdge { keyframe_id: id, weight: w }).collect();
            covisibility.reverse();
            Keyframe {
                id: ids[40 + k],
                camera_from_world: Isometry3::from_parts(
                    Translation3::new(t[0], t[1], t[2]),
                    UnitQuaternion::from_euler_angles(r[0], r[1], r[2])),
                features,
                covisibility,
            }
        }).collect();
        Submap { agent_id: meta.0, map_id: meta.1, epoch: meta.2, keyframes, points }
    }
}

/// Bit-level equality (f32 NaNs compare unequal with `==`).
fn same(a: &Submap, b: &Submap) -> bool {
    format!("{a:?}") == format!("{b:?}")
        && a.points
            .iter()
            .zip(&b.points)
            .all(|(x, y)| x.position.map(f32::to_bits) == y.position.map(f32::to_bits))
        && a.keyframes.iter().zip(&b.keyframes).all(|(x, y)| {
            x.features
                .iter()
                .zip(&y.features)
                .all(|(f, g)| f.keypoint.map(f32::to_bits) == g.keypoint.map(f32::to_bits))
        })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(200))]

    #[test]
    fn random_submaps_round_trip_exactly(s in arb_submap()) {
        let bytes = encode(&s, &CodecConfig::default()).unwrap();
        let d = decode(&bytes).unwrap();
        let expected = s.streamlined().unwrap();
        prop_assert!(same(&d, &expected));
        // Already canonical: the same bytes.
        prop_assert_eq!(&encode(&expected, &CodecConfig::default()).unwrap(), &bytes);
        // Descriptors of every observation are bit-exact and at the expected distance.
        for (ka, kb) in expected.keyframes.iter().zip(&d.keyframes) {
            for (fa, fb) in ka.features.iter().zip(&kb.features) {
                prop_assert_eq!(hamming(&fa.descriptor, &fb.descriptor), 0);
            }
        }
    }

    #[test]
    fn decoding_arbitrary_bytes_never_panics(data in prop::collection::vec(any::<u8>(), 0..512)) {
        let _ = decode(&data);
        let _ = stats(&data);
    }

    #[test]
    fn decoding_mutated_containers_never_panics(s in arb_submap(), pos in any::<prop::sample::Index>(), byte in any::<u8>()) {
        let mut bytes = encode(&s, &CodecConfig::default()).unwrap();
        let i = pos.index(bytes.len());
        bytes[i] = byte;
        // Recompute the checksum so the mutation reaches the section parsers.
        let mut h = crc32fast::Hasher::new();
        h.update(&bytes[..8]);
        h.update(&bytes[12..]);
        let crc = h.finalize();
        bytes[8..12].copy_from_slice(&crc.to_le_bytes());
        let _ = decode(&bytes);
    }
}
