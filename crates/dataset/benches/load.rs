//! Open (text parsing, once) and per-frame decode costs on the real sequences, each decode next to
//! the baseline of the `image` crate alone (`image::open(path)?.to_luma8()`), so the loader's
//! overhead is a ratio measured in the same run. Skips when the shared datasets are absent.
//!
//! `cargo bench -p dataset --bench load`

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};

fn bench(c: &mut Criterion) {
    let kitti = dataset::shared_dataset("kitti-07-first160");
    let icl = dataset::shared_dataset("icl-nuim-livingroom-kt3-noisy-first200");
    let (Some(kitti), Some(icl)) = (kitti, icl) else {
        eprintln!("skipping: shared datasets (kitti-07-first160, icl-nuim-...) not found");
        return;
    };
    let kitti_seq = kitti.join("sequences/07");

    let mut open = c.benchmark_group("open");
    open.bench_function("kitti-07 (160 frames + poses)", |b| {
        b.iter(|| dataset::open_kitti(black_box(&kitti_seq), None).unwrap())
    });
    open.bench_function("icl-nuim tum (200 frames + gt)", |b| {
        b.iter(|| dataset::open_tum(black_box(&icl)).unwrap())
    });
    open.finish();

    let kitti_frames = dataset::open_kitti(&kitti_seq, None).unwrap();
    let icl_frames = dataset::open_tum(&icl).unwrap();
    let kitti_png = kitti_seq.join("image_0/000000.png");
    let icl_png = icl.join("rgb/0.png");

    let mut decode = c.benchmark_group("decode");
    decode.bench_function("kitti grey 1226x370: Sequence::frame", |b| {
        b.iter(|| kitti_frames.frame(black_box(0)).unwrap())
    });
    decode.bench_function(
        "kitti grey 1226x370: image::open + to_luma8 (baseline)",
        |b| b.iter(|| image::open(black_box(&kitti_png)).unwrap().to_luma8()),
    );
    decode.bench_function("icl rgb 640x480: Sequence::frame (BT.601)", |b| {
        b.iter(|| icl_frames.frame(black_box(0)).unwrap())
    });
    decode.bench_function(
        "icl rgb 640x480: image::open + to_luma8 (baseline, BT.709)",
        |b| b.iter(|| image::open(black_box(&icl_png)).unwrap().to_luma8()),
    );
    decode.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
