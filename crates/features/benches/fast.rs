//! FAST-9 detection with non-maximum suppression on a 640x480 frame.
use criterion::{Criterion, criterion_group, criterion_main};
use features::fast::{Rect, detect};
mod common;

fn bench(c: &mut Criterion) {
    let img = common::test_frame(640, 480);
    let rect = Rect {
        x0: 19,
        y0: 19,
        x1: 640 - 19,
        y1: 480 - 19,
    };
    for t in [20u8, 7] {
        c.bench_function(&format!("fast9_nms_640x480_t{t}"), |b| {
            let mut out = Vec::with_capacity(20_000);
            b.iter(|| {
                out.clear();
                detect(img.view(), rect, t, &mut out);
                out.len()
            })
        });
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
