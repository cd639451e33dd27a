//! Pyramid construction (8 levels, factor 1.2) and ORB's 7x7 Gaussian on a 640x480 frame.
use criterion::{Criterion, criterion_group, criterion_main};
use features::GrayImage;
use features::blur::gaussian_blur_7x7;
use features::pyramid::build_pyramid;
mod common;

fn bench(c: &mut Criterion) {
    let img = common::test_frame(640, 480);
    let mut levels = vec![GrayImage::default(); 8];
    c.bench_function("pyramid_640x480_8_levels", |b| {
        b.iter(|| build_pyramid(img.view(), 1.2, &mut levels))
    });
    let mut out = GrayImage::default();
    c.bench_function("gaussian_7x7_640x480", |b| {
        b.iter(|| gaussian_blur_7x7(img.view(), &mut out))
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
