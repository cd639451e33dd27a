//! Bag-of-words transform of 1000 descriptors and a database query over 500 images.
use criterion::{Criterion, criterion_group, criterion_main};
use features::bow::{BowDatabase, Vocabulary, VocabularyConfig};
mod common;

fn bench(c: &mut Criterion) {
    let training: Vec<Vec<[u8; 32]>> = (0..20)
        .map(|i| common::random_descriptors(1000, 100 + i))
        .collect();
    let voc = Vocabulary::train(
        &training,
        &VocabularyConfig {
            branching: 10,
            depth: 4,
            seed: 1,
        },
    )
    .expect("valid config");
    let frame = common::random_descriptors(1000, 7);
    c.bench_function("bow_transform_1000_k10_l4", |b| {
        b.iter(|| voc.transform(&frame, 2).0.0.len())
    });
    let mut db = BowDatabase::new(&voc);
    for i in 0..500 {
        let (bv, fv) = voc.transform(&common::random_descriptors(1000, 1000 + i), 2);
        db.add(bv, fv);
    }
    let (q, _) = voc.transform(&frame, 2);
    c.bench_function("bow_query_500_images", |b| {
        b.iter(|| db.query(&q, 10, |_| true).len())
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
