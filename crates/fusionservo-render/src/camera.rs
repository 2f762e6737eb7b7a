//! Pinhole camera: intrinsics `K` (pixels) and an image size, the project's pixel convention.

use fusionservo_core::{Mat3, Vec3};

use crate::error::RenderError;

/// Largest accepted image side (the planar renderer's limit).
pub const MAX_SIDE: usize = 1 << 15;

/// A pinhole camera `K = [[fx, s, cx], [0, fy, cy], [0, 0, 1]]` with a `width × height` image;
/// pixel `(u, v)` has its centre at `u` columns and `v` rows from the top-left pixel's centre.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    k: Mat3,
    k_inv: Mat3,
    width: usize,
    height: usize,
}

impl Camera {
    /// Validates `k` (finite, upper triangular with last row `(0, 0, 1)`, `fx, fy > 0`) and the size.
    pub fn new(k: Mat3, width: usize, height: usize) -> Result<Camera, RenderError> {
        if width == 0 || height == 0 || width > MAX_SIDE || height > MAX_SIDE {
            return Err(RenderError::InvalidCamera(format!(
                "image size must be 1..={MAX_SIDE} px per side, got {width}×{height}"
            )));
        }
        let pinhole = k.iter().all(|v| v.is_finite())
            && k[(1, 0)] == 0.0
            && k[(2, 0)] == 0.0
            && k[(2, 1)] == 0.0
            && k[(2, 2)] == 1.0
            && k[(0, 0)] > 0.0
            && k[(1, 1)] > 0.0;
        let rows = || format!("{:?}", [0, 1, 2].map(|r| [k[(r, 0)], k[(r, 1)], k[(r, 2)]]));
        if !pinhole {
            return Err(RenderError::InvalidCamera(format!(
                "K must be a finite pinhole matrix [[fx, s, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0, got {}",
                rows()
            )));
        }
        let k_inv = k.try_inverse().ok_or_else(|| RenderError::InvalidCamera(format!("K is singular: {}", rows())))?;
        Ok(Camera { k, k_inv, width, height })
    }

    /// Intrinsics `K`.
    pub fn k(&self) -> &Mat3 {
        &self.k
    }

    /// `K⁻¹`, which maps a pixel `(u, v, 1)` to its ray `(x, y, 1)` at unit depth.
    pub fn k_inv(&self) -> &Mat3 {
        &self.k_inv
    }

    /// Image width in pixels.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Image height in pixels.
    pub fn height(&self) -> usize {
        self.height
    }

    /// Pixel `(u, v)` of a camera-frame point with `z > 0`.
    pub fn project(&self, p: &Vec3) -> [f64; 2] {
        let (x, y) = (p[0] / p[2], p[1] / p[2]);
        [self.k[(0, 0)] * x + self.k[(0, 1)] * y + self.k[(0, 2)], self.k[(1, 1)] * y + self.k[(1, 2)]]
    }
}
