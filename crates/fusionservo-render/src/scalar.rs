//! Scalar steps of the rasterizer's inner loops, each a few instructions where the standard
//! library's general versions (NaN-aware `min`, saturating casts, libm `ceil`) take many.

use glam::Vec4;

/// The smaller of `a` and `b` (one `minsd`; the inputs here are never NaN).
pub(crate) fn min(a: f64, b: f64) -> f64 {
    if b < a {
        b
    } else {
        a
    }
}

/// The larger of `a` and `b` (one `maxsd`; the inputs here are never NaN).
pub(crate) fn max(a: f64, b: f64) -> f64 {
    if b > a {
        b
    } else {
        a
    }
}

/// The smallest integer ≥ `v`, and 0 for `v < 0` (no libm call: this runs per triangle).
pub(crate) fn first_at_or_above(v: f64) -> usize {
    if v <= 0.0 {
        return 0;
    }
    let t = v as i32; // v < 2^15 here (an image side): i32 converts in one instruction
    (if f64::from(t) < v { t + 1 } else { t }) as usize
}

/// The left texel of the 2×2 block that samples `v ∈ [0, side − 1]`: `v − ½` rounded by adding
/// 1.5·2⁵², which leaves the integer in the low mantissa bits (no saturating conversion). An
/// integer `v` may give `v − 1` (ties to even), whose block weighs `v` by 1: the same sample.
pub(crate) fn cell(v: f64) -> usize {
    ((v - 0.5 + 6_755_399_441_055_744.0).to_bits() & 0xffff_ffff) as usize
}

/// RGB in `[0, 255]` rounded to bytes: adding 1.5·2²³ leaves the nearest integer (ties to even)
/// in the low mantissa bits, one add and no saturating conversion per channel.
pub(crate) fn to_bytes(c: Vec4) -> [u8; 3] {
    let bits = (c + Vec4::splat(12_582_912.0)).to_array().map(f32::to_bits);
    [bits[0] as u8, bits[1] as u8, bits[2] as u8]
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #[test]
        fn min_max_and_ceil_match_the_standard_library(a in -1e4f64..1e4, b in -1e4f64..1e4) {
            prop_assert_eq!(min(a, b), a.min(b));
            prop_assert_eq!(max(a, b), a.max(b));
            prop_assert_eq!(first_at_or_above(a.abs()), a.abs().ceil() as usize);
            prop_assert_eq!(first_at_or_above(-a.abs()), 0);
        }

        #[test]
        fn a_cell_brackets_its_coordinate(v in 0.0f64..4000.0) {
            let c = cell(v) as f64;
            prop_assert!(c <= v && v <= c + 1.0, "{} not in [{}, {} + 1]", v, c, c);
        }

        #[test]
        fn bytes_are_the_nearest_integers(r in 0.0f32..=255.0, g in 0.0f32..=255.0, b in 0.0f32..=255.0) {
            let got = to_bytes(Vec4::new(r, g, b, 0.0));
            for (byte, v) in got.iter().zip([r, g, b]) {
                prop_assert!((f32::from(*byte) - v).abs() <= 0.5, "{} for {}", byte, v);
            }
        }
    }

    #[test]
    fn integer_coordinates_and_ties() {
        assert_eq!([0.0, 1.0, 2.0, 3.0].map(cell), [0, 0, 2, 2]);
        assert_eq!(to_bytes(Vec4::new(0.5, 1.5, 255.0, 0.0)), [0, 2, 255]);
        assert_eq!(first_at_or_above(3.0), 3);
    }
}
