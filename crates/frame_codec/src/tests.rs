use super::*;
use proptest::prelude::*;

/// A textured frame: gradients, a checker, and hashed noise, so every frequency is used.
fn frame(w: u32, h: u32) -> GrayImage {
    GrayImage::from_fn(w, h, |x, y| {
        let ramp = (x * 200 / w.max(1)) as i32;
        let checker = if (x / 5 + y / 7) % 2 == 0 { 30 } else { -30 };
        let noise = ((x.wrapping_mul(2654435761) ^ y.wrapping_mul(40503)) >> 7) % 21;
        image::Luma([(ramp + checker + noise as i32 + 20).clamp(0, 255) as u8])
    })
}

#[test]
fn q1_is_near_lossless() {
    let image = frame(64, 48);
    let encoded = encode_dct(&image, 1).expect("encodes");
    let decoded = decode_dct(&encoded.bytes).expect("decodes");
    // Rounding each coefficient (uniform ±0.5, orthonormal) and each pixel: MSE ~ 1/6, 56 dB.
    let psnr = metrics::psnr(&image, &decoded).expect("same size");
    assert!(psnr > 50.0, "{psnr} dB");
}

#[test]
fn a_larger_q_costs_quality_and_saves_bytes() {
    let image = frame(96, 64);
    let mut last: Option<(f64, usize)> = None;
    for q in [2u16, 8, 32, 100] {
        let encoded = encode_dct(&image, q).expect("encodes");
        let decoded = decode_dct(&encoded.bytes).expect("decodes");
        let psnr = metrics::psnr(&image, &decoded).expect("same size");
        if let Some((last_psnr, last_bytes)) = last {
            assert!(psnr < last_psnr, "Q {q}: {psnr} dB not below {last_psnr}");
            assert!(encoded.bytes.len() < last_bytes, "Q {q}");
        }
        last = Some((psnr, encoded.bytes.len()));
    }
}

#[test]
fn sizes_that_are_not_multiples_of_8_come_back_whole() {
    for (w, h) in [(1, 1), (7, 9), (13, 8), (17, 23)] {
        let image = frame(w, h);
        let decoded = decode_dct(&encode_dct(&image, 1).expect("encodes").bytes).expect("decodes");
        assert_eq!(decoded.dimensions(), (w, h));
        let worst = image
            .as_raw()
            .iter()
            .zip(decoded.as_raw())
            .map(|(&a, &b)| (i32::from(a) - i32::from(b)).abs())
            .max();
        assert!(worst <= Some(2), "{w}x{h}: off by {worst:?}");
    }
}

#[test]
fn header_carries_size_q_and_version() {
    let encoded = encode_dct(&frame(40, 24), 25).expect("encodes");
    let (header, _) = format::read(&encoded.bytes).expect("parses");
    assert_eq!((header.width, header.height, header.q), (40, 24, 25));
    assert_eq!(encoded.bytes[4], format::FORMAT_VERSION);
    assert_eq!(encoded.encoded_values, header.encoded_count());
    assert_eq!(encoded.limited_values, header.limited.len());
}

#[test]
fn the_keys_come_from_the_seed_and_any_seed_decodes() {
    let image = frame(32, 32);
    let a = encode_dct_with_seed(&image, 10, 1).expect("encodes");
    let b = encode_dct_with_seed(&image, 10, 2).expect("encodes");
    assert_ne!(a.bytes, b.bytes);
    assert_eq!(
        decode_dct(&a.bytes).expect("decodes"),
        decode_dct(&b.bytes).expect("decodes")
    );
}

#[test]
fn encoder_refuses_zero_q() {
    assert_eq!(encode_dct(&frame(8, 8), 0).err(), Some(EncodeError::ZeroQ));
}

#[test]
fn every_truncation_is_a_typed_error() {
    let bytes = encode_dct(&frame(24, 16), 4).expect("encodes").bytes;
    for len in 0..bytes.len() {
        assert!(
            decode_dct(&bytes[..len]).is_err(),
            "a {len}-byte prefix of {} decoded",
            bytes.len()
        );
    }
    let mut longer = bytes.clone();
    longer.push(0);
    assert_eq!(decode_dct(&longer), Err(DecodeError::TrailingBytes(1)));
}

#[test]
fn specific_malformations_get_their_errors() {
    let bytes = encode_dct(&frame(16, 16), 4).expect("encodes").bytes;
    let mut bad = bytes.clone();
    bad[0] = b'X';
    assert!(matches!(
        decode_dct(&bad),
        Err(DecodeError::BadMagic { .. })
    ));
    let mut bad = bytes.clone();
    bad[4] = 9;
    assert_eq!(decode_dct(&bad), Err(DecodeError::UnsupportedVersion(9)));
    let mut bad = bytes.clone();
    bad[9..11].copy_from_slice(&0u16.to_le_bytes());
    assert_eq!(decode_dct(&bad), Err(DecodeError::ZeroQ));
    let mut bad = bytes.clone();
    bad[5..7].copy_from_slice(&0u16.to_le_bytes());
    assert!(matches!(decode_dct(&bad), Err(DecodeError::BadSize { .. })));
    // K2 = 1 cannot separate the first two coefficients.
    let mut bad = bytes.clone();
    bad[15..19].copy_from_slice(&1u32.to_le_bytes());
    assert!(matches!(decode_dct(&bad), Err(DecodeError::BadKeys { .. })));
    let mut bad = bytes.clone();
    let last = bad.len() - 1;
    bad[last] ^= 0x40;
    assert!(matches!(
        decode_dct(&bad),
        Err(DecodeError::Checksum { .. })
    ));
    // A header claiming a larger frame than the payload holds.
    let mut bad = bytes.clone();
    bad[5..7].copy_from_slice(&64u16.to_le_bytes());
    assert!(matches!(
        decode_dct(&bad),
        Err(DecodeError::CountMismatch { .. })
    ));
}

#[test]
fn codec_specs_parse_and_print() {
    assert_eq!("dct:100".parse(), Ok(Codec::Dct { q: 100 }));
    assert_eq!("jpeg:25".parse(), Ok(Codec::Jpeg { quality: 25 }));
    for bad in ["dct:0", "jpeg:0", "jpeg:101", "png:5", "dct", "dct:x"] {
        assert!(bad.parse::<Codec>().is_err(), "{bad}");
    }
    assert_eq!(Codec::Jpeg { quality: 7 }.to_string(), "jpeg:7");
}

#[test]
fn jpeg_round_trips_and_worse_quality_is_smaller() {
    let image = frame(64, 48);
    let high = Codec::Jpeg { quality: 90 }
        .round_trip(&image)
        .expect("jpeg");
    let low = Codec::Jpeg { quality: 10 }
        .round_trip(&image)
        .expect("jpeg");
    assert_eq!(high.decoded.dimensions(), (64, 48));
    assert!(low.bytes < high.bytes);
    let p_high = metrics::psnr(&image, &high.decoded).expect("size");
    let p_low = metrics::psnr(&image, &low.decoded).expect("size");
    assert!(p_high > p_low + 3.0, "{p_high} vs {p_low}");
    assert!(decode_jpeg(&[0xff, 0xd8, 0xff]).is_err());
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    #[test]
    fn random_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..400)) {
        let _ = decode_dct(&bytes);
    }

    /// Random bytes after a valid magic and version reach the deeper checks.
    #[test]
    fn random_headers_never_panic(tail in proptest::collection::vec(any::<u8>(), 0..400)) {
        let mut bytes = format::MAGIC.to_vec();
        bytes.push(format::FORMAT_VERSION);
        bytes.extend(tail);
        let _ = decode_dct(&bytes);
    }

    /// A valid frame with some bytes overwritten decodes or is refused; it never panics.
    #[test]
    fn corrupted_frames_never_panic(
        edits in proptest::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 1..6),
    ) {
        let mut bytes = encode_dct(&frame(24, 16), 6).expect("encodes").bytes;
        for (at, value) in edits {
            let i = at.index(bytes.len());
            bytes[i] = value;
        }
        let _ = decode_dct(&bytes);
    }

    /// The payload re-checksummed after corruption, so the varint and triple searches see it.
    #[test]
    fn corrupted_payloads_with_fixed_checksums_never_panic(
        edits in proptest::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 1..6),
    ) {
        let encoded = encode_dct(&frame(24, 16), 6).expect("encodes");
        let (header, payload) = format::read(&encoded.bytes).expect("parses");
        let mut varints = zstd::bulk::decompress(payload, 1 << 20).expect("zstd");
        for (at, value) in edits {
            let i = at.index(varints.len());
            varints[i] = value;
        }
        let payload = zstd::bulk::compress(&varints, 1).expect("zstd");
        let mut bytes = Vec::new();
        format::write(&header, &payload, &mut bytes);
        let _ = decode_dct(&bytes);
    }
}
