//! `prof_file encode|decode FILE [iterations]`: loops encode or decode of a dumped submap
//! (decode: of the submap as this build encodes it; `PROF_CONTEXTS=none|roots` for another
//! descriptor mode). `prof_file same FILE`: whether this build encodes the file's submap to
//! the file's bytes (for encoder changes meant to keep the output).
fn main() {
    let mode = std::env::args().nth(1).unwrap();
    let path = std::env::args().nth(2).unwrap();
    let n: usize = std::env::args()
        .nth(3)
        .and_then(|v| v.parse().ok())
        .unwrap_or(100);
    let bytes = std::fs::read(&path).unwrap();
    let s = map_codec::decode(&bytes).unwrap();
    // Decode what this build encodes (the file may come from another version of the model).
    let config = map_codec::CodecConfig {
        descriptor_contexts: match std::env::var("PROF_CONTEXTS").as_deref() {
            Ok("none") => map_codec::DescriptorContexts::None,
            Ok("roots") => map_codec::DescriptorContexts::Roots,
            _ => map_codec::DescriptorContexts::RootsAndObservations,
        },
        ..map_codec::CodecConfig::default()
    };
    let encoded = map_codec::encode(&s, &config).unwrap();
    if mode == "same" {
        println!(
            "{path}: {}",
            if encoded == bytes {
                "same bytes"
            } else {
                "DIFFERENT"
            }
        );
        return;
    }
    let bytes = encoded;
    let raw = map_codec::to_raw_bytes(&s).unwrap().len();
    let cpu = || -> f64 {
        std::fs::read_to_string("/proc/thread-self/schedstat")
            .ok()
            .and_then(|s| {
                s.split_whitespace()
                    .next()
                    .and_then(|v| v.parse::<f64>().ok())
            })
            .unwrap_or(0.0)
            * 1e-9
    };
    let c0 = cpu();
    let t = std::time::Instant::now();
    for _ in 0..n {
        if mode == "encode" {
            std::hint::black_box(map_codec::encode(&s, &config).unwrap());
        } else {
            std::hint::black_box(map_codec::decode(&bytes).unwrap());
        }
    }
    let dt = t.elapsed().as_secs_f64() / n as f64;
    let dc = (cpu() - c0) / n as f64;
    println!(
        "{mode}: wall {:.2} ms, {:.0} MB/s; cpu {:.2} ms, {:.0} MB/s",
        dt * 1e3,
        raw as f64 / 1e6 / dt,
        dc * 1e3,
        raw as f64 / 1e6 / dc
    );
}
