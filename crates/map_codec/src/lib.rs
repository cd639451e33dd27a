//! # map_codec
//!
//! Turns a submap (keyframes, map points, observations) into bytes and back, following
//! edgeSLAM2 §III-C "observation consistency based map streamlining":
//!
//! 1. Features that observe no map point are dropped ([`Submap::streamlined`]).
//! 2. Per map point, a minimum spanning tree over its observation descriptors (Hamming
//!    distances, Prim), rooted at the point's representative descriptor; each observation
//!    descriptor is coded as the XOR residual to its tree parent, in breadth-first order. The
//!    residual is split by the point's flip history (bits that already flipped on this point's
//!    tree flip again far more often): set-bit counts inside and outside the history with an
//!    adaptive binary range coder, positions as ranks among the history bits and among the
//!    other bits, Golomb-coded run lengths with one parameter per residual. A point's own
//!    descriptor (the tree's root) is coded bit by bit, each bit in the context of the lower
//!    bits most correlated with it over this submap's roots (ORB tests whose point pairs
//!    point the same way agree on smooth patches); the encoder learns which bits those are and
//!    sends them with the section. An observation far from its parent is coded the same way
//!    instead of as a residual when that saves ≥ 32 bits, each bit's probability then also
//!    depending on its parent's bit and the flip history ([`DescriptorContexts`] trades this
//!    size for speed). Both are decoded in 16 interleaved rANS lanes with static
//!    probabilities (eight per AVX2 register), the observations after every residual.
//! 3. Keypoints, positions and poses are lossless by default (f32 / f32 / f64). Keypoints that
//!    lie on the ORB pyramid lattice (integer position × level scale) are coded as level and
//!    integer, predicted by projecting their point with pinhole intrinsics the encoder fits to
//!    the submap (else along the point's track); [`Precision::Quantised`] trades a stated error
//!    bound for size.
//! 4. Map point trimming ([`trim()`]): weight `W_p = (N_max − N_p)·L_p`, keep low weights,
//!    restore until every keyframe keeps ≥ 40 points; the paper's greedy and an LP relaxation
//!    (clarabel) are both run and the smaller encoding is kept.
//!
//! The container ([`codec`] module docs) is versioned and self-describing: header, section table
//! with lengths, CRC-32 checked before any section is parsed. [`decode`] treats its input as
//! untrusted: it never panics, every loop is bounded by validated counts, entropy-coded
//! sections must be consumed exactly, errors name the section and byte offset, and allocations
//! are bounded by the input length ([`MAX_DECODED_BYTES_PER_INPUT_BYTE`]). A `cargo fuzz`
//! target lives in `fuzz/`.
//!
//! Round trip: `decode(&encode(&s, &cfg)?)? == s.streamlined()?` in lossless mode (keyframes,
//! points and covisibility edges sorted by id, each keyframe's features sorted by point id).
//!
//! With the `map` feature (default), [`Submap::from_map`] cuts a submap out of a SLAM map and
//! [`Submap::to_map`] rebuilds a trackable map from a (decoded) submap; `tests/
//! trimmed_localisation.rs` localises in maps decoded from trimmed and untrimmed submaps.
//!
//! Size and speed are measured against [`to_raw_bytes`] (a documented fixed-width
//! serialisation) and zstd level 19 of the same bytes, on submaps of real ORB features from
//! rendered `synth` frames and on `testing` submaps: `cargo bench -p map_codec --bench codec`.

mod bytes;
pub mod codec;
mod coords;
mod descriptor_bits;
mod descriptors;
mod entropy;
pub mod error;
mod fresh_lanes;
#[cfg(feature = "map")]
mod from_map;
pub mod keypoints;
mod lanes;
pub mod model;
mod projection;
pub mod raw;
mod root_lanes;
/// Synthetic submaps and switches for tests, benches and the fuzzer; not part of the library's
/// API (feature `testing`).
#[cfg(any(test, feature = "testing"))]
pub mod testing;
pub mod trim;

pub use codec::{
    CodecConfig, Counts, DECODE_SLACK_BYTES, DescriptorContexts, FORMAT_VERSION,
    MAX_DECODED_BYTES_PER_INPUT_BYTE, Precision, QuantisationSteps, SectionKind, SectionSize,
    Stats, decode, encode, stats,
};
pub use error::{DecodeError, DecodeErrorKind, EncodeError, ModelError};
#[cfg(feature = "map")]
pub use from_map::{RebuiltMap, ToMapError};
pub use keypoints::{KeypointLattice, ORB_SLAM_LATTICE};
pub use model::{
    CovisibilityEdge, Descriptor, Feature, Keyframe, MapPoint, ObservationIndex, ObservationRef,
    Submap, hamming,
};
pub use raw::{raw_len, to_raw_bytes};
pub use trim::{
    TrimConfig, TrimMethod, TrimReport, encode_trimmed, encode_trimmed_with_submap, trim,
};
