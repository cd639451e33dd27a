//! Brute-force k=2 Hamming matching, 1000x1000 and 2000x2000.
use criterion::{Criterion, criterion_group, criterion_main};
use features::matching::{knn2, knn2_parallel};
mod common;

fn bench(c: &mut Criterion) {
    for n in [1000usize, 2000] {
        let a = common::random_descriptors(n, 1);
        let b = common::random_descriptors(n, 2);
        c.bench_function(&format!("knn2_{n}x{n}"), |bch| {
            bch.iter(|| knn2(&a, &b).len())
        });
        c.bench_function(&format!("knn2_parallel_{n}x{n}"), |bch| {
            bch.iter(|| knn2_parallel(&a, &b).len())
        });
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
