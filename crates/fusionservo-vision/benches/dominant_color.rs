//! Background colour of a 227×227 photograph-like image (gradient plus noise), seed 000 §3:
//! `cargo bench -p fusionservo-vision --bench dominant_color`.

use criterion::{criterion_group, criterion_main, Criterion};
use fusionservo_vision::background::{dominant_color, DEFAULT_K, DEFAULT_MAX_ITER, DEFAULT_SEED};
use rand_pcg::rand_core::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use std::hint::black_box;

fn dominant_color_227(c: &mut Criterion) {
    let mut rng = Pcg64Mcg::seed_from_u64(4);
    let rgb: Vec<u8> =
        (0..227 * 227 * 3).map(|i| ((i / 3 % 227 + i / 681) / 2 % 256) as u8 ^ (rng.next_u64() % 16) as u8).collect();
    c.bench_function("dominant_color 227×227", |b| {
        b.iter(|| dominant_color(black_box(&rgb), DEFAULT_K, DEFAULT_SEED, DEFAULT_MAX_ITER).unwrap())
    });
}

criterion_group!(benches, dominant_color_227);
criterion_main!(benches);
