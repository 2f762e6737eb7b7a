//! Dominant background colour (seed 000 §3, Algorithm 2 step 6): k-means on the reference's
//! pixel vectors; the centroid of the cluster with the most pixels fills the pixels that a warp
//! leaves without a source.
//!
//! k-means runs on the distinct colours weighted by their pixel counts. That is k-means on the
//! pixels, only faster: equal colours always fall in the same cluster, so Lloyd's steps and the
//! centroids (exact integer sums in `f64`) are the same, and k-means++ drawing a colour with
//! probability ∝ count·D² is drawing a pixel with probability ∝ D².

use rand_pcg::rand_core::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;

use crate::warp::WarpError;

/// Recommended number of clusters: background, foreground and one for edges and shading.
pub const DEFAULT_K: usize = 3;
/// Recommended seed of the k-means++ initialisation.
pub const DEFAULT_SEED: u64 = 0;
/// Recommended cap on Lloyd iterations; a 227×227 photograph converges well before it.
pub const DEFAULT_MAX_ITER: usize = 50;

/// The dominant colour of an RGB image (`rgb` is `N×3` bytes, any layout of the pixels).
///
/// k-means with `k` clusters (at most the number of distinct colours), k-means++
/// initialisation from a PCG generator seeded with `seed`, then Lloyd iterations until the
/// assignments stop changing or `max_iter` is reached. Ties go to the lowest cluster index; an
/// empty cluster keeps its centre. Returns the largest cluster's centroid rounded to `u8`;
/// the same input and seed always give the same colour.
pub fn dominant_color(rgb: &[u8], k: usize, seed: u64, max_iter: usize) -> Result<[u8; 3], WarpError> {
    if rgb.is_empty() || !rgb.len().is_multiple_of(3) {
        return Err(WarpError::InvalidImage(format!(
            "rgb must hold at least one pixel, 3 bytes each (length a non-zero multiple of 3), got {} bytes",
            rgb.len()
        )));
    }
    if k == 0 || max_iter == 0 {
        return Err(WarpError::InvalidArgument(format!(
            "k-means needs k ≥ 1 and max_iter ≥ 1, got k = {k}, max_iter = {max_iter}"
        )));
    }
    let colours = histogram(rgb);
    let mut centres = kmeans_plus_plus(&colours, k, seed);
    let labels = lloyd(&colours, &mut centres, max_iter);
    let mut sizes = vec![0.0; centres.len()];
    for (c, &l) in colours.iter().zip(&labels) {
        sizes[l] += c.count;
    }
    // First index among equal sizes, so ties resolve the same way every time.
    let largest = (0..sizes.len()).fold(0, |best, i| if sizes[i] > sizes[best] { i } else { best });
    Ok(centres[largest].map(|v| v.round().clamp(0.0, 255.0) as u8))
}

/// A distinct colour and how many pixels have it.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Colour {
    rgb: [f64; 3],
    count: f64,
}

/// The distinct colours of `rgb` in increasing `0xRRGGBB` order, with their pixel counts.
fn histogram(rgb: &[u8]) -> Vec<Colour> {
    let mut keys: Vec<u32> = rgb.chunks_exact(3).map(|p| u32::from_be_bytes([0, p[0], p[1], p[2]])).collect();
    keys.sort_unstable();
    keys.chunk_by(|a, b| a == b)
        .map(|run| {
            let [_, r, g, b] = run[0].to_be_bytes();
            Colour { rgb: [r, g, b].map(f64::from), count: run.len() as f64 }
        })
        .collect()
}

fn distance2(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    (0..3).map(|i| (a[i] - b[i]) * (a[i] - b[i])).sum()
}

/// Uniform in [0, 1) from the top 53 bits of the generator.
fn uniform(rng: &mut Pcg64Mcg) -> f64 {
    (rng.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

/// Index drawn with probability ∝ `weights[i]` (their sum must be > 0).
fn draw(weights: &[f64], rng: &mut Pcg64Mcg) -> usize {
    let total: f64 = weights.iter().sum();
    let target = uniform(rng) * total;
    let mut cumulative = 0.0;
    for (i, &w) in weights.iter().enumerate() {
        cumulative += w;
        if w > 0.0 && cumulative > target {
            return i;
        }
    }
    // Rounding left the target at the very top: the last index with weight.
    weights.iter().rposition(|&w| w > 0.0).unwrap_or(0)
}

/// k-means++ centres (Arthur & Vassilvitskii): the first ∝ count, each next ∝ count·D²; stops
/// early when every colour is already a centre.
fn kmeans_plus_plus(colours: &[Colour], k: usize, seed: u64) -> Vec<[f64; 3]> {
    let mut rng = Pcg64Mcg::seed_from_u64(seed);
    let counts: Vec<f64> = colours.iter().map(|c| c.count).collect();
    let mut centres = vec![colours[draw(&counts, &mut rng)].rgb];
    let mut d2: Vec<f64> = colours.iter().map(|c| distance2(&c.rgb, &centres[0])).collect();
    while centres.len() < k {
        let weights: Vec<f64> = colours.iter().zip(&d2).map(|(c, d)| c.count * d).collect();
        if !weights.iter().any(|&w| w > 0.0) {
            break;
        }
        let next = colours[draw(&weights, &mut rng)].rgb;
        for (d, c) in d2.iter_mut().zip(colours) {
            *d = d.min(distance2(&c.rgb, &next));
        }
        centres.push(next);
    }
    centres
}

/// Index of the nearest centre, the lowest on ties.
fn nearest(rgb: &[f64; 3], centres: &[[f64; 3]]) -> usize {
    let mut best = 0;
    let mut best_d = distance2(rgb, &centres[0]);
    for (j, c) in centres.iter().enumerate().skip(1) {
        let d = distance2(rgb, c);
        if d < best_d {
            best = j;
            best_d = d;
        }
    }
    best
}

/// Lloyd iterations on the weighted colours; returns each colour's cluster, `centres` being
/// the centroids of those clusters (an empty cluster keeps its centre).
fn lloyd(colours: &[Colour], centres: &mut [[f64; 3]], max_iter: usize) -> Vec<usize> {
    let mut labels = vec![usize::MAX; colours.len()];
    for _ in 0..max_iter {
        let mut changed = false;
        for (l, c) in labels.iter_mut().zip(colours) {
            let j = nearest(&c.rgb, centres);
            changed |= *l != j;
            *l = j;
        }
        if !changed {
            break;
        }
        let mut sums = vec![[0.0; 3]; centres.len()];
        let mut counts = vec![0.0; centres.len()];
        for (&l, c) in labels.iter().zip(colours) {
            for (s, v) in sums[l].iter_mut().zip(c.rgb) {
                *s += c.count * v;
            }
            counts[l] += c.count;
        }
        for ((centre, sum), &n) in centres.iter_mut().zip(&sums).zip(&counts) {
            if n > 0.0 {
                *centre = sum.map(|s| s / n);
            }
        }
    }
    labels
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// Pixels of the given colours and counts in a seeded random order.
    fn image(colours: &[([u8; 3], usize)], seed: u64) -> Vec<u8> {
        let mut pixels: Vec<[u8; 3]> = colours.iter().flat_map(|&(c, n)| std::iter::repeat_n(c, n)).collect();
        let mut rng = Pcg64Mcg::seed_from_u64(seed);
        for i in (1..pixels.len()).rev() {
            pixels.swap(i, (rng.next_u64() % (i as u64 + 1)) as usize);
        }
        pixels.concat()
    }

    fn noise(len: usize, levels: u64, seed: u64) -> Vec<u8> {
        let mut rng = Pcg64Mcg::seed_from_u64(seed);
        (0..len).map(|_| (rng.next_u64() % levels * (255 / (levels - 1))) as u8).collect()
    }

    #[test]
    fn seventy_thirty_gives_the_majority_colour_exactly() {
        let rgb = image(&[([200, 30, 40], 700), ([20, 100, 220], 300)], 1);
        for k in 2..=5 {
            for seed in 0..8 {
                assert_eq!(dominant_color(&rgb, k, seed, DEFAULT_MAX_ITER).unwrap(), [200, 30, 40], "k = {k}, seed {seed}");
            }
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(32))]

        #[test]
        fn two_noisy_clusters_give_the_larger_ones_mean(seed in any::<u64>(), share in 0.55f64..0.9) {
            let mut rng = Pcg64Mcg::seed_from_u64(seed);
            let mut jitter = |c: [u8; 3]| c.map(|v| v + (rng.next_u64() % 13) as u8);
            let n_big = (2000.0 * share) as usize;
            let big: Vec<[u8; 3]> = (0..n_big).map(|_| jitter([190, 20, 30])).collect();
            let small: Vec<[u8; 3]> = (0..2000 - n_big).map(|_| jitter([10, 90, 200])).collect();
            let mean = (0..3).map(|c| (big.iter().map(|p| f64::from(p[c])).sum::<f64>() / n_big as f64).round() as u8);
            let rgb = [big.concat(), small.concat()].concat();
            prop_assert_eq!(dominant_color(&rgb, 2, seed, DEFAULT_MAX_ITER).unwrap().to_vec(), mean.collect::<Vec<_>>());
        }
    }

    /// Lloyd on every pixel, summing in image order: what the weighted version must equal.
    fn pixel_lloyd(rgb: &[u8], mut centres: Vec<[f64; 3]>, max_iter: usize) -> Vec<[f64; 3]> {
        let pixels: Vec<[f64; 3]> = rgb.chunks_exact(3).map(|p| [p[0], p[1], p[2]].map(f64::from)).collect();
        let mut labels = vec![usize::MAX; pixels.len()];
        for _ in 0..max_iter {
            let next: Vec<usize> = pixels.iter().map(|p| nearest(p, &centres)).collect();
            if next == labels {
                break;
            }
            labels = next;
            for (j, centre) in centres.iter_mut().enumerate() {
                let members: Vec<&[f64; 3]> = pixels.iter().zip(&labels).filter(|(_, &l)| l == j).map(|(p, _)| p).collect();
                if !members.is_empty() {
                    *centre = [0, 1, 2].map(|c| members.iter().map(|p| p[c]).sum::<f64>() / members.len() as f64);
                }
            }
        }
        centres
    }

    #[test]
    fn weighted_lloyd_equals_lloyd_on_the_pixels() {
        for seed in 0..6 {
            // Five levels per channel: 125 colours, each shared by many pixels.
            let rgb = noise(3 * 3000, 5, seed);
            let colours = histogram(&rgb);
            assert_eq!(colours.iter().map(|c| c.count).sum::<f64>(), 3000.0);
            for k in [2, 3, 6] {
                let init = kmeans_plus_plus(&colours, k, seed);
                let mut weighted = init.clone();
                lloyd(&colours, &mut weighted, DEFAULT_MAX_ITER);
                assert_eq!(weighted, pixel_lloyd(&rgb, init, DEFAULT_MAX_ITER), "seed {seed}, k = {k}");
            }
        }
    }

    #[test]
    fn same_seed_same_colour_and_k_capped_by_distinct_colours() {
        let rgb = noise(3 * 4096, 256, 3);
        let first = dominant_color(&rgb, DEFAULT_K, DEFAULT_SEED, DEFAULT_MAX_ITER).unwrap();
        assert_eq!(dominant_color(&rgb, DEFAULT_K, DEFAULT_SEED, DEFAULT_MAX_ITER).unwrap(), first);
        assert_eq!(dominant_color(&[9, 8, 7].repeat(50), 4, 0, 1).unwrap(), [9, 8, 7]);
        assert_eq!(kmeans_plus_plus(&histogram(&image(&[([1, 2, 3], 5), ([4, 5, 6], 1)], 0)), 10, 0).len(), 2);
    }

    #[test]
    fn rejects_bad_input_with_clear_messages() {
        let err = |rgb: &[u8], k, it| dominant_color(rgb, k, 0, it).unwrap_err().to_string();
        assert!(err(&[], 3, 50).contains("at least one pixel"));
        assert!(err(&[1, 2, 3, 4], 3, 50).ends_with("got 4 bytes"));
        assert_eq!(err(&[1, 2, 3], 0, 50), "k-means needs k ≥ 1 and max_iter ≥ 1, got k = 0, max_iter = 50");
        assert!(err(&[1, 2, 3], 3, 0).contains("max_iter = 0"));
    }
}
