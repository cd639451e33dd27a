//! Orientation + rotated BRIEF for 1000 keypoints, and Harris responses.
use criterion::{Criterion, criterion_group, criterion_main};
use features::GrayImage;
use features::blur::gaussian_blur_7x7;
use features::describe::{describe_checked, harris_response, ic_angle};
mod common;

fn bench(c: &mut Criterion) {
    let img = common::test_frame(640, 480);
    let mut blurred = GrayImage::default();
    gaussian_blur_7x7(img.view(), &mut blurred);
    let points: Vec<(usize, usize)> = (0..1000)
        .map(|i| (20 + (i * 37) % 600, 20 + (i * 53) % 440))
        .collect();
    c.bench_function("ic_angle_plus_brief_1000", |b| {
        b.iter(|| {
            points
                .iter()
                .map(|&(x, y)| {
                    let a = ic_angle(img.view(), x, y).unwrap_or(0.0);
                    describe_checked(blurred.view(), x as i64, y as i64, a)
                        .map_or(0, |d| d[0] as u32)
                })
                .sum::<u32>()
        })
    });
    c.bench_function("harris_1000", |b| {
        b.iter(|| {
            points
                .iter()
                .map(|&(x, y)| harris_response(img.view(), x, y).unwrap_or(0.0))
                .sum::<f32>()
        })
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
