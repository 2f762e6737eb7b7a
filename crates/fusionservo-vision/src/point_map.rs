//! Gaussian feature-point maps (seed 000 Alg. 1 steps 3–5; seed 001 Alg. 2).
//!
//! Every point stamps a `f_s × f_s` Gaussian of std `f_sd` centred on its nearest pixel; stamps
//! are combined by pixel-wise **max** (`A(x, y) = maxᵢ I_gᵢ(x, y)`). The kernel peak is 255, so
//! the map spans 0–255 and a lone point reads exactly 255 at its pixel — the same as scaling the
//! max-combined map of normalized kernels to 0–255, as both seeds do.

use std::fmt;

/// Why a point map could not be built.
#[derive(Debug, Clone, PartialEq)]
pub enum PointMapError {
    /// The kernel side or std is invalid.
    InvalidKernel(String),
    /// The map size is zero or overflows.
    InvalidSize(String),
    /// A point has a NaN or infinite coordinate.
    NonFinitePoint(String),
}

impl fmt::Display for PointMapError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            PointMapError::InvalidKernel(m) | PointMapError::InvalidSize(m) | PointMapError::NonFinitePoint(m) => {
                f.write_str(m)
            }
        }
    }
}

impl std::error::Error for PointMapError {}

/// Kernel side scaled to the image: the odd integer nearest to `0.1 · min(width, height)`
/// (ties go up), at least 3.
///
/// Seed 000 used `f_s = 73`, "approximately 10% of the smallest dimension of the original
/// images"; this keeps that ratio at any resolution (e.g. 23 for the 227×227 network input).
pub fn default_kernel_side(width: usize, height: usize) -> usize {
    let tenth = 0.1 * width.min(height) as f64;
    let odd = 2.0 * ((tenth - 1.0) / 2.0).round() + 1.0;
    odd.max(3.0) as usize
}

/// A precomputed `side × side` stamp, `round(255 · exp(−r²/(2·std²)))`, reusable across maps.
#[derive(Debug, Clone, PartialEq)]
pub struct GaussianKernel {
    side: usize,
    std: f64,
    values: Vec<u8>,
}

impl GaussianKernel {
    /// Builds the stamp; `side` must be odd (so the point has a centre pixel) and `std` finite > 0.
    pub fn new(side: usize, std: f64) -> Result<Self, PointMapError> {
        let odd = side % 2 == 1;
        if !odd {
            return Err(PointMapError::InvalidKernel(format!(
                "f_s must be odd so the kernel has a centre pixel, got {side}"
            )));
        }
        if !(std.is_finite() && std > 0.0) {
            return Err(PointMapError::InvalidKernel(format!("f_sd must be finite and > 0, got {std}")));
        }
        let half = (side / 2) as f64;
        let values = (0..side * side)
            .map(|k| {
                let (dx, dy) = ((k % side) as f64 - half, (k / side) as f64 - half);
                (255.0 * (-(dx * dx + dy * dy) / (2.0 * std * std)).exp()).round() as u8
            })
            .collect();
        Ok(GaussianKernel { side, std, values })
    }

    /// Side `f_s` in pixels.
    pub fn side(&self) -> usize {
        self.side
    }

    /// Standard deviation `f_sd` in pixels.
    pub fn std(&self) -> f64 {
        self.std
    }

    /// Stamp values, row-major `side × side`; the centre is 255.
    pub fn values(&self) -> &[u8] {
        &self.values
    }

    /// Renders the row-major `width × height` map of `points` `(x, y)` in pixels (origin at the
    /// top-left pixel centre).
    ///
    /// Each point is rounded to its nearest pixel (halves away from zero); a point whose pixel
    /// lies outside the image is ignored, and stamps are clipped at the image border.
    pub fn render(&self, points: &[(f32, f32)], width: usize, height: usize) -> Result<Vec<u8>, PointMapError> {
        let len = width.checked_mul(height).filter(|&n| n > 0).ok_or_else(|| {
            PointMapError::InvalidSize(format!("map must be at least 1×1 and fit in memory, got {width}×{height}"))
        })?;
        if let Some(i) = points.iter().position(|&(x, y)| !(x.is_finite() && y.is_finite())) {
            return Err(PointMapError::NonFinitePoint(format!(
                "points[{i}] = {:?} must have finite coordinates",
                points[i]
            )));
        }
        let mut map = vec![0u8; len];
        let half = self.side / 2;
        for &(x, y) in points {
            let (px, py) = (x.round(), y.round());
            // Compare in f32 first: the cast would saturate far-away points onto the border.
            if px < 0.0 || py < 0.0 || px >= width as f32 || py >= height as f32 {
                continue;
            }
            let (px, py) = (px as usize, py as usize);
            // Visible part of the stamp: columns [x0, x1) and rows [y0, y1) of the image.
            let (x0, x1) = (px.saturating_sub(half), (px + half + 1).min(width));
            let (y0, y1) = (py.saturating_sub(half), (py + half + 1).min(height));
            let kx = x0 + half - px;
            for row in y0..y1 {
                let k_row = &self.values[(row + half - py) * self.side + kx..][..x1 - x0];
                let m_row = &mut map[row * width + x0..row * width + x1];
                for (m, &k) in m_row.iter_mut().zip(k_row) {
                    *m = (*m).max(k);
                }
            }
        }
        Ok(map)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// The map of `points` with a fresh `f_s`/`f_sd` kernel (seed 000 Alg. 1 steps 3–5).
    fn point_map(points: &[(f32, f32)], width: usize, height: usize, f_s: usize, f_sd: f64) -> Result<Vec<u8>, PointMapError> {
        GaussianKernel::new(f_s, f_sd)?.render(points, width, height)
    }

    fn expected(dx: i64, dy: i64, std: f64) -> u8 {
        (255.0 * (-((dx * dx + dy * dy) as f64) / (2.0 * std * std)).exp()).round() as u8
    }

    #[test]
    fn lone_point_stamps_the_kernel() {
        let (w, h, side, std) = (40usize, 30usize, 11usize, 2.5);
        let map = point_map(&[(20.4, 9.6)], w, h, side, std).unwrap();
        for y in 0..h as i64 {
            for x in 0..w as i64 {
                let (dx, dy) = (x - 20, y - 10);
                let want = if dx.abs() <= 5 && dy.abs() <= 5 { expected(dx, dy, std) } else { 0 };
                assert_eq!(map[y as usize * w + x as usize], want, "({x},{y})");
            }
        }
        assert_eq!(map[10 * w + 20], 255);
    }

    #[test]
    fn overlapping_points_combine_by_max() {
        let (w, h) = (30usize, 20usize);
        let pts = [(10.0, 10.0), (14.0, 11.0)];
        let both = point_map(&pts, w, h, 9, 2.0).unwrap();
        let a = point_map(&pts[..1], w, h, 9, 2.0).unwrap();
        let b = point_map(&pts[1..], w, h, 9, 2.0).unwrap();
        assert!(both.iter().zip(a.iter().zip(&b)).all(|(&m, (&p, &q))| m == p.max(q)));
        assert_eq!((both[10 * w + 10], both[11 * w + 14]), (255, 255));
        // Between the points both stamps are non-zero and the map keeps the larger.
        assert_eq!(both[10 * w + 12], expected(2, 0, 2.0).max(expected(2, 1, 2.0)));
    }

    #[test]
    fn empty_and_outside_points_give_zeros_and_border_clips() {
        assert!(point_map(&[], 8, 6, 5, 1.0).unwrap().iter().all(|&v| v == 0));
        let outside = [(-0.6, 3.0), (8.0, 2.0), (3.0, 5.5), (1e30, 1.0)];
        assert!(point_map(&outside, 8, 6, 5, 1.0).unwrap().iter().all(|&v| v == 0));
        // A corner point keeps only the in-image quarter of its stamp.
        let corner = point_map(&[(-0.4, 0.4)], 8, 6, 5, 1.0).unwrap();
        assert_eq!(&corner[..4], &[255, expected(1, 0, 1.0), expected(2, 0, 1.0), 0]);
        assert_eq!(corner[8], expected(0, 1, 1.0));
    }

    #[test]
    fn kernel_side_follows_the_ten_percent_rule() {
        assert_eq!(default_kernel_side(1280, 730), 73);
        assert_eq!(default_kernel_side(227, 227), 23);
        assert_eq!(default_kernel_side(220, 300), 23);
        assert_eq!(default_kernel_side(190, 300), 19);
        assert_eq!(default_kernel_side(10, 10), 3);
        assert_eq!(default_kernel_side(0, 0), 3);
        let k = GaussianKernel::new(73, 5.0).unwrap();
        assert_eq!((k.side(), k.std(), k.values()[36 * 73 + 36]), (73, 5.0, 255));
    }

    #[test]
    fn bad_input_is_rejected_with_clear_messages() {
        let msg = |r: Result<Vec<u8>, PointMapError>| r.unwrap_err().to_string();
        assert_eq!(msg(point_map(&[], 10, 10, 72, 5.0)), "f_s must be odd so the kernel has a centre pixel, got 72");
        assert_eq!(msg(point_map(&[], 10, 10, 5, 0.0)), "f_sd must be finite and > 0, got 0");
        assert_eq!(msg(point_map(&[], 10, 10, 5, f64::NAN)), "f_sd must be finite and > 0, got NaN");
        assert_eq!(msg(point_map(&[], 0, 10, 5, 1.0)), "map must be at least 1×1 and fit in memory, got 0×10");
        assert!(matches!(point_map(&[], usize::MAX, 2, 5, 1.0), Err(PointMapError::InvalidSize(_))));
        assert_eq!(
            msg(point_map(&[(1.0, 1.0), (f32::NAN, 2.0)], 10, 10, 5, 1.0)),
            "points[1] = (NaN, 2.0) must have finite coordinates"
        );
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(200))]

        #[test]
        fn map_is_the_max_of_single_stamps(
            pts in proptest::collection::vec((-5.0f32..45.0, -5.0f32..35.0), 0..8),
            half in 0usize..6,
            std in 0.5f64..6.0,
        ) {
            let (w, h, side) = (40, 30, 2 * half + 1);
            let map = point_map(&pts, w, h, side, std).unwrap();
            let mut want = vec![0u8; w * h];
            for &(x, y) in &pts {
                let (px, py) = (x.round() as i64, y.round() as i64);
                if px < 0 || py < 0 || px >= w as i64 || py >= h as i64 {
                    continue;
                }
                for (k, v) in want.iter_mut().enumerate() {
                    let (dx, dy) = ((k % w) as i64 - px, (k / w) as i64 - py);
                    if dx.abs() <= half as i64 && dy.abs() <= half as i64 {
                        *v = (*v).max(expected(dx, dy, std));
                    }
                }
            }
            prop_assert_eq!(map, want);
        }
    }
}
