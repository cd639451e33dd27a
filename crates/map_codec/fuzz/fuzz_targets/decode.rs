//! Feeds arbitrary bytes to the decoder. Any panic, hang or oversized allocation is a bug.
//! Each input is decoded as is (almost always stopped by the checksum) and with its checksum
//! recomputed, so that mutations reach the section parsers. Whatever decodes must survive a
//! lossless re-encode: `decode(encode(d)) == d.streamlined()`. Every input is also decoded with
//! the scalar code only (lane decoders, and the residual decoder's select instead of BMI2;
//! plain safe Rust), which must give the same result as the AVX2/BMI2 one: without a sanitizer
//! this is what would show a vector decoder reading wrong data.
#![no_main]

use libfuzzer_sys::fuzz_target;
use map_codec::testing::use_vector_lanes;
use map_codec::{CodecConfig, decode, encode, stats};

/// Offset of the CRC-32 in the container header (see `map_codec::codec`).
const CRC_OFFSET: usize = 8;

fn check(data: &[u8]) {
    let _ = stats(data);
    use_vector_lanes(false);
    let scalar = decode(data);
    use_vector_lanes(true);
    let vector = decode(data);
    // Debug form: NaN keypoints compare unequal with `==`.
    assert_eq!(format!("{scalar:?}"), format!("{vector:?}"));
    if let Ok(submap) = vector
        && let Ok(s) = stats(data)
        && !s.quantised
    {
        let canonical = submap.streamlined().expect("decoded submaps are consistent");
        let again = encode(&submap, &CodecConfig::default()).expect("decoded submaps encode");
        use_vector_lanes(false);
        let again_scalar = encode(&submap, &CodecConfig::default());
        use_vector_lanes(true);
        assert_eq!(again_scalar.as_ref(), Ok(&again), "scalar and vector encoders differ");
        let redecoded = decode(&again).expect("re-encoded container must decode");
        assert_eq!(format!("{redecoded:?}"), format!("{canonical:?}"));
    }
}

fuzz_target!(|data: &[u8]| {
    check(data);
    if data.len() >= CRC_OFFSET + 4 {
        let mut fixed = data.to_vec();
        let mut h = crc32fast::Hasher::new();
        h.update(&fixed[..CRC_OFFSET]);
        h.update(&fixed[CRC_OFFSET + 4..]);
        let crc = h.finalize();
        fixed[CRC_OFFSET..CRC_OFFSET + 4].copy_from_slice(&crc.to_le_bytes());
        check(&fixed);
    }
});
