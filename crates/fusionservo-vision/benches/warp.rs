//! One view of a planar scene by the homography renderer, called from outside rayon's pool as a
//! single environment's step calls it, at the Gymnasium
//! environment's 64×64 and the loop's 227×227: `cargo bench -p fusionservo-vision --bench warp`.

use criterion::{criterion_group, criterion_main, Criterion};
use fusionservo_core::Mat3;
use fusionservo_vision::warp::warp_homography;
use rand_pcg::rand_core::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use std::hint::black_box;

fn warp_views(c: &mut Criterion) {
    for size in [64usize, 227] {
        let mut rng = Pcg64Mcg::seed_from_u64(5);
        let reference: Vec<u8> = (0..size * size * 3).map(|_| rng.next_u64() as u8).collect();
        let s = size as f64;
        // A small rotation, scale and perspective: every pixel inside, as a servo view mostly is.
        let h = Mat3::new(1.02, 0.03, -0.01 * s, -0.02, 0.99, 0.02 * s, 0.02 / s, -0.01 / s, 1.0);
        let mut out = vec![0u8; size * size * 3];
        c.bench_function(&format!("warp_homography {size}×{size}"), |b| {
            b.iter(|| warp_homography(black_box(&reference), size, size, &h, &mut out, size, size, [0; 3]).unwrap())
        });
    }
}

criterion_group!(benches, warp_views);
criterion_main!(benches);
