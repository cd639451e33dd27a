//! Encode and decode time of the DCT codec at several Q, with JPEG (the `image` crate) at
//! several qualities beside it as the baseline, in the same run, on one 640×480 frame of the
//! synthetic warehouse loop (always there) and, when the shared datasets are present, frame 0
//! of ICL-NUIM kt3 (640×480) and KITTI 07 (1226×370). Before the timings, each setting's
//! size and PSNR are printed so that times can be compared at similar bytes.
//!
//! `cargo bench --workspace --bench codec_vs_jpeg`

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use frame_codec::{Codec, metrics};
use image::GrayImage;

/// The DCT quantisation steps (the offload sweep's working range: 5 … 100, README "Frame codec").
const DCT_Q: [u16; 4] = [5, 25, 50, 100];
/// JPEG qualities spanning the same sizes on the real clips (framecodec-report.md's table).
const JPEG_QUALITY: [u8; 4] = [90, 75, 50, 10];

fn frames() -> Vec<(String, GrayImage)> {
    let mut frames = Vec::new();
    match "warehouse-loop"
        .parse::<synth::SyntheticSpec>()
        .map_err(|e| e.to_string())
        .and_then(|spec| synth::SyntheticSequence::new(&spec).map_err(|e| e.to_string()))
    {
        Ok(sequence) => frames.push(("synthetic 640x480".to_string(), sequence.render(0))),
        Err(e) => eprintln!("no synthetic frame: {e}"),
    }
    let icl = dataset::shared_dataset("icl-nuim-livingroom-kt3-noisy-first200")
        .map(|path| dataset::open_tum(&path));
    let kitti = dataset::shared_dataset("kitti-07-first160")
        .map(|path| dataset::open_kitti(path.join("sequences/07"), None));
    for (name, opened) in [("icl 640x480", icl), ("kitti 1226x370", kitti)] {
        match opened.map(|sequence| sequence.and_then(|s| s.frame(0))) {
            Some(Ok(frame)) => frames.push((name.to_string(), frame.image)),
            Some(Err(e)) => eprintln!("skipping {name}: {e}"),
            None => eprintln!("skipping {name}: shared dataset not found"),
        }
    }
    frames
}

fn bench(c: &mut Criterion) {
    let codecs: Vec<Codec> = DCT_Q
        .iter()
        .map(|&q| Codec::Dct { q })
        .chain(JPEG_QUALITY.iter().map(|&quality| Codec::Jpeg { quality }))
        .collect();
    for (name, frame) in frames() {
        for codec in &codecs {
            let Ok(bytes) = codec.encode(&frame) else {
                eprintln!("{name} {codec}: encoding failed");
                continue;
            };
            let psnr = codec
                .decode(&bytes)
                .ok()
                .and_then(|d| metrics::psnr(&frame, &d).ok())
                .unwrap_or(f64::NAN);
            eprintln!("{name} {codec}: {} bytes, PSNR {psnr:.2} dB", bytes.len());
        }
        let mut encode = c.benchmark_group(format!("encode {name}"));
        for codec in &codecs {
            encode.bench_function(codec.to_string(), |b| {
                b.iter(|| codec.encode(black_box(&frame)))
            });
        }
        encode.finish();
        let mut decode = c.benchmark_group(format!("decode {name}"));
        for codec in &codecs {
            let Ok(bytes) = codec.encode(&frame) else {
                continue;
            };
            decode.bench_function(codec.to_string(), |b| {
                b.iter(|| codec.decode(black_box(&bytes)))
            });
        }
        decode.finish();
    }
}

/// 8 settings × 2 directions × up to 3 frames: short runs keep the whole bench near 3 minutes.
fn config() -> Criterion {
    Criterion::default()
        .sample_size(20)
        .warm_up_time(std::time::Duration::from_millis(500))
        .measurement_time(std::time::Duration::from_secs(2))
}

criterion_group! {
    name = benches;
    config = config();
    targets = bench
}
criterion_main!(benches);
