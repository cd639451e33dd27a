//! Runs encode or decode in a loop for profiling: `profile_codec encode|decode [iterations]`.
use map_codec::testing::{SyntheticConfig, synthetic_submap};
use map_codec::{CodecConfig, decode, encode, to_raw_bytes};
fn main() {
    let mode = std::env::args().nth(1).unwrap_or_else(|| "decode".into());
    let iterations: usize = std::env::args()
        .nth(2)
        .and_then(|v| v.parse().ok())
        .unwrap_or(50);
    let s = synthetic_submap(&SyntheticConfig::default())
        .streamlined()
        .expect("valid");
    let raw = to_raw_bytes(&s).expect("raw").len();
    let bytes = encode(&s, &CodecConfig::default()).expect("encode");
    if mode == "sizes" {
        let st = map_codec::stats(&bytes).expect("stats");
        let zstd_like = raw;
        println!(
            "raw {zstd_like} ours {} ({:.2} B/obs)",
            bytes.len(),
            bytes.len() as f64 / st.counts.observations as f64
        );
        for sec in st.sections {
            println!("  {:<18} {:>8}", sec.name, sec.bytes);
        }
        return;
    }
    let start = std::time::Instant::now();
    for _ in 0..iterations {
        if mode == "encode" {
            std::hint::black_box(encode(&s, &CodecConfig::default()).expect("encode"));
        } else {
            std::hint::black_box(decode(&bytes).expect("decode"));
        }
    }
    let t = start.elapsed().as_secs_f64() / iterations as f64;
    println!(
        "{mode}: {:.2} ms, {:.0} MB/s of raw",
        t * 1e3,
        raw as f64 / 1e6 / t
    );
}
