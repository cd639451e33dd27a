//! Whole extraction, 1000 features, 8 levels, single thread and levels in parallel.
use criterion::{Criterion, criterion_group, criterion_main};
use features::{DescribeOrder, OrbConfig, OrbExtractor};
mod common;

fn bench(c: &mut Criterion) {
    let img = common::test_frame(640, 480);
    for (name, parallel, order) in [
        (
            "extract_640x480_1000_paper_order",
            false,
            DescribeOrder::BeforeFilter,
        ),
        (
            "extract_640x480_1000_filter_first",
            false,
            DescribeOrder::AfterFilter,
        ),
        (
            "extract_640x480_1000_parallel_levels",
            true,
            DescribeOrder::BeforeFilter,
        ),
    ] {
        let mut ex = OrbExtractor::new(OrbConfig {
            parallel_levels: parallel,
            describe_order: order,
            ..OrbConfig::default()
        })
        .expect("default config is valid");
        c.bench_function(name, |b| {
            b.iter(|| ex.extract(img.view(), None).map(|f| f.len()).unwrap_or(0))
        });
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
