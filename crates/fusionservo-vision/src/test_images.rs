//! Images shared by the crate's unit tests.

use rand_pcg::rand_core::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;

/// A fill colour no noise test image is likely to contain as a whole region.
pub const FILL: [u8; 3] = [7, 200, 31];

/// `width × height` RGB bytes of seeded uniform noise.
pub fn noise(width: usize, height: usize, seed: u64) -> Vec<u8> {
    let mut bytes = vec![0u8; width * height * 3];
    Pcg64Mcg::seed_from_u64(seed).fill_bytes(&mut bytes);
    bytes
}
