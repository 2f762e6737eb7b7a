//! The homography renderer (seed 000 §3, Algorithm 2 step 5): a view of a planar scene from any
//! camera pose, by warping one reference image with the plane-induced homography (eqs. 3–5).
//!
//! Images are RGB `u8`, row-major `H×W×3`, with explicit width and height. Pixel coordinates
//! have their origin at the centre of the top-left pixel, x right, y down
//! (`shared/CONVENTIONS.md`). The dataset generator and the closed loop both render through
//! [`crate::planar_scene::PlanarScene`], which builds the homography and calls these kernels.
//!
//! The kernel maps each output pixel back into the reference with `H⁻¹` in `f32`, then blends
//! the four neighbours with 14-bit fixed-point weights. On x86_64 an SSE2 kernel renders four
//! pixels at a time (references up to 10922 pixels wide); a portable per-pixel kernel, which
//! gives the same bytes, runs elsewhere. The result is within one grey level of an exact `f64`
//! bilinear warp, and exactly the reference for an identity or integer-shift `H`. Rows of a
//! view, and the views of a batch, render in parallel on rayon's threads.

use std::fmt;

use fusionservo_core::{GeometryError, Mat3};
use rayon::prelude::*;

/// How far (pixels) outside `[0, W−1]×[0, H−1]` a source point may fall and still sample the
/// border, so that an identity `H` off by rounding keeps the border rows and columns.
pub const BORDER_EPSILON: f32 = 1e-3;

/// Largest accepted width or height: below 2^15 the kernel's `f32` coordinates resolve 1/256 pixel.
pub const MAX_SIDE: usize = 1 << 15;

/// Sum of the four fixed-point bilinear weights (14 bits, so each fits SSE2's signed 16-bit packing).
const WEIGHT_ONE: f32 = 16384.0;

/// Output pixels per parallel task of one image: large enough that rayon's overhead stays small.
const PIXELS_PER_TASK: usize = 4096;

/// Invalid input to the renderer or the background colour; every message says what was expected.
#[derive(Debug, Clone, PartialEq)]
pub enum WarpError {
    /// An image buffer whose size or length is wrong.
    InvalidImage(String),
    /// A homography that is not finite or not invertible.
    InvalidHomography(String),
    /// Any other argument outside its domain (clustering parameters, scene layout).
    InvalidArgument(String),
    /// Camera geometry rejected by the plane-induced homography (seed 000, eqs. 3–5).
    Geometry(GeometryError),
}

impl fmt::Display for WarpError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            WarpError::InvalidImage(m) | WarpError::InvalidHomography(m) | WarpError::InvalidArgument(m) => {
                f.write_str(m)
            }
            WarpError::Geometry(e) => e.fmt(f),
        }
    }
}

impl std::error::Error for WarpError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            WarpError::Geometry(e) => Some(e),
            _ => None,
        }
    }
}

impl WarpError {
    /// The same error with `what: ` before its message, e.g. which item of a batch was bad.
    pub(crate) fn context(self, what: &str) -> Self {
        let prefix = |m: String| format!("{what}: {m}");
        match self {
            WarpError::InvalidImage(m) => WarpError::InvalidImage(prefix(m)),
            WarpError::InvalidHomography(m) => WarpError::InvalidHomography(prefix(m)),
            WarpError::InvalidArgument(m) => WarpError::InvalidArgument(prefix(m)),
            WarpError::Geometry(GeometryError::NonFinite(m)) => WarpError::Geometry(GeometryError::NonFinite(prefix(m))),
            WarpError::Geometry(GeometryError::NotRigid(m)) => WarpError::Geometry(GeometryError::NotRigid(prefix(m))),
            WarpError::Geometry(GeometryError::InvalidArgument(m)) => {
                WarpError::Geometry(GeometryError::InvalidArgument(prefix(m)))
            }
        }
    }
}

impl From<GeometryError> for WarpError {
    fn from(e: GeometryError) -> Self {
        WarpError::Geometry(e)
    }
}

/// Checks that `len` bytes hold a `width×height` RGB image the kernel can address.
pub(crate) fn check_image(name: &str, len: usize, width: usize, height: usize) -> Result<(), WarpError> {
    if width == 0 || height == 0 {
        return Err(WarpError::InvalidImage(format!("{name} must have width and height > 0, got {width}×{height}")));
    }
    if width > MAX_SIDE || height > MAX_SIDE {
        return Err(WarpError::InvalidImage(format!(
            "{name} must have width and height ≤ {MAX_SIDE}, got {width}×{height}"
        )));
    }
    let expected = width * height * 3;
    // Byte offsets are i32 in the kernel.
    if expected > i32::MAX as usize {
        return Err(WarpError::InvalidImage(format!(
            "{name} must have fewer than 2^31 bytes, got {width}×{height}×3 = {expected}"
        )));
    }
    if len != expected {
        return Err(WarpError::InvalidImage(format!(
            "{name} must have width·height·3 = {expected} bytes ({width}×{height}×3), got {len}"
        )));
    }
    Ok(())
}

/// `H⁻¹` as `f32`, scaled by a power of two (exact, sign kept) so its entries are near 1.
fn inverse_map(h: &Mat3) -> Result<[f32; 9], WarpError> {
    if h.iter().any(|x| !x.is_finite()) {
        return Err(WarpError::InvalidHomography(format!("homography must be finite, got {:?}", h.as_slice())));
    }
    let norm = h.norm();
    // H is defined up to scale: judge singularity on H/‖H‖ so the test does not depend on it.
    let det = if norm > 0.0 { (h / norm).determinant() } else { 0.0 };
    let inv = h.try_inverse().filter(|_| det.abs() > 1e-12).ok_or_else(|| {
        WarpError::InvalidHomography(format!(
            "homography must be invertible, got |det(H/‖H‖)| = {:.3e} (needs > 1e-12)",
            det.abs()
        ))
    })?;
    let scale = (-inv.norm().log2().round()).exp2();
    let m = inv * scale;
    if m.iter().any(|x| !x.is_finite() || x.abs() > f32::MAX as f64) {
        return Err(WarpError::InvalidHomography("homography inverse is too large for f32 arithmetic".into()));
    }
    // Row-major: source (x, y, w) = m · (x₂, y₂, 1).
    Ok(std::array::from_fn(|i| m[(i / 3, i % 3)] as f32))
}

/// `max` that returns `b` when `a` is NaN, like SSE2's `maxps(a, b)`.
#[inline(always)]
fn max_or(a: f32, b: f32) -> f32 {
    if a > b {
        a
    } else {
        b
    }
}

/// `min` that returns `b` unless `a < b`, like SSE2's `minps(a, b)`.
#[inline(always)]
fn min_of(a: f32, b: f32) -> f32 {
    if a < b {
        a
    } else {
        b
    }
}

/// A fixed-point weight, rounded half to even like SSE2's `cvtps2dq`.
#[inline(always)]
fn quantize(w: f32) -> u32 {
    w.round_ties_even() as u32
}

/// Where one output pixel samples the reference: the byte offset of its top-left neighbour and
/// the weights `w00 | w01 << 16` (top pair) and `w10 | w11 << 16` (bottom pair), summing to 2^14.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Tap {
    offset: usize,
    top: u32,
    bottom: u32,
}

/// Per-pixel blend of a tap: per channel `(Σ w·p + 2^13) >> 14`, the integer steps of the SSE2 kernel.
fn blend(reference: &[u8], dx: usize, dy: usize, t: Tap) -> [u8; 3] {
    let o = t.offset;
    let taps = [(o, t.top & 0xFFFF), (o + dx, t.top >> 16), (o + dy, t.bottom & 0xFFFF), (o + dx + dy, t.bottom >> 16)];
    std::array::from_fn(|c| {
        let s: u32 = taps.iter().map(|&(i, w)| u32::from(reference[i + c]) * w).sum();
        ((s + 8192) >> 14).min(255) as u8
    })
}

/// One validated warp: the reference, `H⁻¹` in `f32` and the fill colour.
struct Sampler<'a> {
    reference: &'a [u8],
    width: usize,
    height: usize,
    m: [f32; 9],
    fill: [u8; 3],
}

impl<'a> Sampler<'a> {
    fn new(reference: &'a [u8], width: usize, height: usize, h: &Mat3, fill: [u8; 3]) -> Result<Self, WarpError> {
        check_image("reference", reference.len(), width, height)?;
        Ok(Sampler { reference, width, height, m: inverse_map(h)?, fill })
    }

    /// Byte steps to the right and lower neighbours (0 along a side of one pixel).
    fn steps(&self) -> (usize, usize) {
        (if self.width > 1 { 3 } else { 0 }, if self.height > 1 { 3 * self.width } else { 0 })
    }

    /// The per-row terms `(m1·y + m2, m4·y + m5, m7·y + m8)` of `H⁻¹·(x, y, 1)`.
    fn row_terms(&self, y: usize) -> [f32; 3] {
        let (m, y) = (&self.m, y as f32);
        [m[1] * y + m[2], m[4] * y + m[5], m[7] * y + m[8]]
    }

    /// Where output pixel `x` of the row with terms `b` samples the reference; `None` for `fill`.
    /// The SSE2 kernel performs these very `f32` operations, four pixels at a time.
    #[inline(always)]
    fn locate(&self, x: f32, b: [f32; 3]) -> Option<Tap> {
        let m = &self.m;
        let (xmax, ymax) = ((self.width - 1) as f32, (self.height - 1) as f32);
        let w = m[6] * x + b[2];
        let r = 1.0 / w;
        let sx = (m[0] * x + b[0]) * r;
        let sy = (m[3] * x + b[1]) * r;
        // w ≤ 0: the plane point is behind a camera; NaN fails every comparison.
        let inside = w > 0.0
            && sx >= -BORDER_EPSILON
            && sx <= xmax + BORDER_EPSILON
            && sy >= -BORDER_EPSILON
            && sy <= ymax + BORDER_EPSILON;
        if !inside {
            return None;
        }
        let sx = min_of(max_or(sx, 0.0), xmax);
        let sy = min_of(max_or(sy, 0.0), ymax);
        // Top-left neighbour, at most W−2 so that its right neighbour exists.
        let x0 = min_of(sx as i32 as f32, self.width.saturating_sub(2) as f32);
        let y0 = min_of(sy as i32 as f32, self.height.saturating_sub(2) as f32);
        let (fx, fy) = (sx - x0, sy - y0);
        let (gx, gy) = (1.0 - fx, 1.0 - fy);
        let (gys, fys) = (gy * WEIGHT_ONE, fy * WEIGHT_ONE);
        Some(Tap {
            offset: (y0 as usize * self.width + x0 as usize) * 3,
            top: quantize(gx * gys) | quantize(fx * gys) << 16,
            bottom: quantize(gx * fys) | quantize(fx * fys) << 16,
        })
    }

    /// Renders output row `y` pixel by pixel into the first `3·n` bytes of `line`.
    fn render_row_portable(&self, y: usize, line: &mut [u8], n: usize) {
        let b = self.row_terms(y);
        let (dx, dy) = self.steps();
        for (x, px) in line[..3 * n].chunks_exact_mut(3).enumerate() {
            let rgb = self.locate(x as f32, b).map_or(self.fill, |t| blend(self.reference, dx, dy, t));
            px.copy_from_slice(&rgb);
        }
    }

    /// Renders output row `y` (`n` pixels) into `line`, which has `line_len(n)` bytes.
    fn render_row(&self, y: usize, line: &mut [u8], n: usize) {
        #[cfg(target_arch = "x86_64")]
        if sse2::supports(self.width, self.height) {
            if avx2::available() {
                return avx2::render_row(self, y, line, n);
            }
            return sse2::render_row(self, y, line, n);
        }
        self.render_row_portable(y, line, n)
    }

    /// Renders whole output rows `first_row..` of an image `out_width` pixels wide into `rows`.
    fn render_rows(&self, rows: &mut [u8], out_width: usize, first_row: usize) {
        let mut line = vec![0; line_len(out_width)];
        for (r, row) in rows.chunks_exact_mut(out_width * 3).enumerate() {
            self.render_row(first_row + r, &mut line, out_width);
            row.copy_from_slice(&line[..3 * out_width]);
        }
    }

    /// Renders a whole `out_width`-wide image into `out`, rows split across rayon's threads.
    fn render(&self, out: &mut [u8], out_width: usize) {
        let band = (PIXELS_PER_TASK / out_width).max(1);
        if out.len() <= band * out_width * 3 {
            return self.render_rows(out, out_width, 0); // one task: no hand-over to rayon's threads
        }
        out.par_chunks_mut(band * out_width * 3)
            .enumerate()
            .for_each(|(b, rows)| self.render_rows(rows, out_width, b * band));
    }
}

/// Bytes of a row buffer for `n` pixels: whole blocks of eight, plus the 16-byte stores' overhang.
fn line_len(n: usize) -> usize {
    3 * n.next_multiple_of(8) + 16
}

#[cfg(target_arch = "x86_64")]
mod sse2 {
    //! `Sampler::render_row_portable` four pixels at a time on SSE2, which every x86_64 CPU has;
    //! the same `f32` and integer operations, so the same bytes.

    use super::{blend, Sampler, BORDER_EPSILON, WEIGHT_ONE};
    use std::arch::x86_64::*;

    /// Whether offsets fit SSE2's 16-bit multiply-add (`3·x0 + 3W·y0` with `3W`, `y0` < 2^15).
    pub(super) fn supports(width: usize, height: usize) -> bool {
        width >= 2 && 3 * width <= i16::MAX as usize && height <= i16::MAX as usize
    }

    /// Lane `j` of `v` in all four lanes.
    #[inline(always)]
    fn broadcast(v: __m128i, j: usize) -> __m128i {
        // SAFETY: SSE2 is part of the x86_64 baseline.
        unsafe {
            match j {
                0 => _mm_shuffle_epi32(v, 0x00),
                1 => _mm_shuffle_epi32(v, 0x55),
                2 => _mm_shuffle_epi32(v, 0xAA),
                _ => _mm_shuffle_epi32(v, 0xFF),
            }
        }
    }

    /// Renders output row `y` (`n` pixels) into `line` (see `line_len`); `supports` must hold.
    pub(super) fn render_row(s: &Sampler, y: usize, line: &mut [u8], n: usize) {
        let src = s.reference;
        let (dx, dy) = s.steps();
        // Largest offset whose four 4-byte loads (up to byte offset + dy + 6) stay inside.
        let limit = src.len() as i32 - (dy as i32 + 7);
        let (m, b) = (&s.m, s.row_terms(y));
        let (xmax, ymax) = ((s.width - 1) as f32, (s.height - 1) as f32);
        // SAFETY: SSE2 is part of the x86_64 baseline. The only memory reads are the 4-byte
        // loads at `offset`, `+3`, `+dy`, `+dy+3` of a lane whose offset is ≥ 0 (clamped
        // coordinates) and ≤ `limit`, so inside `src`; other lanes take the checked `blend`.
        unsafe {
            let ps = _mm_set1_ps;
            let zero = _mm_setzero_si128();
            let (m0, m3, m6) = (ps(m[0]), ps(m[3]), ps(m[6]));
            let (bx, by, bw) = (ps(b[0]), ps(b[1]), ps(b[2]));
            let (lo, hix, hiy) = (ps(-BORDER_EPSILON), ps(xmax + BORDER_EPSILON), ps(ymax + BORDER_EPSILON));
            let (x0max, y0max) = (ps((s.width - 2) as f32), ps(s.height.saturating_sub(2) as f32));
            let (one, scale) = (ps(1.0), ps(WEIGHT_ONE));
            let stride = _mm_set1_epi32(3 | (3 * s.width as i32) << 16);
            let half = _mm_set1_epi32(8192);
            let fill = _mm_set1_epi32(i32::from_le_bytes([s.fill[0], s.fill[1], s.fill[2], 0]));
            let limit_v = _mm_set1_epi32(limit);
            let mut xv = _mm_setr_ps(0.0, 1.0, 2.0, 3.0);
            for i in (0..n).step_by(4) {
                let w = _mm_add_ps(_mm_mul_ps(m6, xv), bw);
                let r = _mm_div_ps(one, w);
                let sx = _mm_mul_ps(_mm_add_ps(_mm_mul_ps(m0, xv), bx), r);
                let sy = _mm_mul_ps(_mm_add_ps(_mm_mul_ps(m3, xv), by), r);
                let inside = _mm_and_ps(
                    _mm_and_ps(_mm_cmpgt_ps(w, _mm_setzero_ps()), _mm_and_ps(_mm_cmpge_ps(sx, lo), _mm_cmple_ps(sx, hix))),
                    _mm_and_ps(_mm_cmpge_ps(sy, lo), _mm_cmple_ps(sy, hiy)),
                );
                let sx = _mm_min_ps(_mm_max_ps(sx, _mm_setzero_ps()), ps(xmax));
                let sy = _mm_min_ps(_mm_max_ps(sy, _mm_setzero_ps()), ps(ymax));
                let x0 = _mm_min_ps(_mm_cvtepi32_ps(_mm_cvttps_epi32(sx)), x0max);
                let y0 = _mm_min_ps(_mm_cvtepi32_ps(_mm_cvttps_epi32(sy)), y0max);
                let (fx, fy) = (_mm_sub_ps(sx, x0), _mm_sub_ps(sy, y0));
                let (gx, gy) = (_mm_sub_ps(one, fx), _mm_sub_ps(one, fy));
                let (gys, fys) = (_mm_mul_ps(gy, scale), _mm_mul_ps(fy, scale));
                // Lane j of `top` is w00 | w01 << 16 of pixel j, ready for pmaddwd.
                let pair = |lo: __m128, hi: __m128| {
                    let p = _mm_packs_epi32(_mm_cvtps_epi32(lo), _mm_cvtps_epi32(hi));
                    _mm_unpacklo_epi16(p, _mm_srli_si128(p, 8))
                };
                let top = pair(_mm_mul_ps(gx, gys), _mm_mul_ps(fx, gys));
                let bottom = pair(_mm_mul_ps(gx, fys), _mm_mul_ps(fx, fys));
                let xy = pair(x0, y0);
                let offsets = _mm_madd_epi16(xy, stride);
                if _mm_movemask_epi8(_mm_cmpgt_epi32(offsets, limit_v)) != 0 {
                    // A load would pass the end of the reference: these pixels take the checked path.
                    for x in i..(i + 4).min(n) {
                        let rgb = s.locate(x as f32, b).map_or(s.fill, |t| blend(src, dx, dy, t));
                        line[3 * x..3 * x + 3].copy_from_slice(&rgb);
                    }
                    xv = _mm_add_ps(xv, ps(4.0));
                    continue;
                }
                let offsets: [i32; 4] = std::mem::transmute(offsets);
                let pixel = |j: usize| {
                    let p = src.as_ptr().add(offsets[j] as usize);
                    let load = |k: usize| _mm_cvtsi32_si128((p.add(k) as *const i32).read_unaligned());
                    // [r0 r1 g0 g1 b0 b1 · ·] in 16-bit lanes, to pair with [w0 w1] in pmaddwd.
                    let t = _mm_unpacklo_epi8(_mm_unpacklo_epi8(load(0), load(3)), zero);
                    let u = _mm_unpacklo_epi8(_mm_unpacklo_epi8(load(dy), load(dy + 3)), zero);
                    let sum = _mm_add_epi32(_mm_madd_epi16(t, broadcast(top, j)), _mm_madd_epi16(u, broadcast(bottom, j)));
                    _mm_srli_epi32(_mm_add_epi32(sum, half), 14)
                };
                let rgbx = _mm_packus_epi16(_mm_packs_epi32(pixel(0), pixel(1)), _mm_packs_epi32(pixel(2), pixel(3)));
                let inside = _mm_castps_si128(inside);
                let rgbx = _mm_or_si128(_mm_and_si128(inside, rgbx), _mm_andnot_si128(inside, fill));
                // Two pixels [r g b 0 r g b 0] → six bytes, stored as 8 (the overhang is overwritten next).
                let [a, c]: [u64; 2] = std::mem::transmute(rgbx);
                let six = |v: u64| ((v & 0xFF_FFFF) | (v >> 8 & 0xFFFF_FF00_0000)).to_le_bytes();
                line[3 * i..3 * i + 8].copy_from_slice(&six(a));
                line[3 * i + 6..3 * i + 14].copy_from_slice(&six(c));
                xv = _mm_add_ps(xv, ps(4.0));
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod avx2 {
    //! `Sampler::render_row_portable` eight pixels at a time on AVX2, where the CPU has it
    //! (detected at run time): the SSE2 kernel's `f32` operations lane for lane (no FMA), each
    //! pixel's two neighbours of a row fetched as one 8-byte gather lane, blended with the same
    //! integer steps, so the same bytes.

    use super::{blend, Sampler, BORDER_EPSILON, WEIGHT_ONE};
    use std::arch::x86_64::*;

    /// Whether this CPU runs AVX2 (cached by the standard library after the first call).
    #[inline]
    pub(super) fn available() -> bool {
        is_x86_feature_detected!("avx2")
    }

    /// Renders output row `y` (`n` pixels) into `line` (see `line_len`); `sse2::supports` and
    /// [`available`] must hold.
    pub(super) fn render_row(s: &Sampler, y: usize, line: &mut [u8], n: usize) {
        assert!(available() && line.len() >= super::line_len(n));
        // SAFETY: AVX2 was just detected.
        unsafe { render_row_avx2(s, y, line, n) }
    }

    #[target_feature(enable = "avx2")]
    unsafe fn render_row_avx2(s: &Sampler, y: usize, line: &mut [u8], n: usize) {
        let src = s.reference;
        let (dx, dy) = s.steps();
        // Largest offset whose two 8-byte loads (up to byte offset + dy + 7) stay inside.
        let limit = src.len() as i32 - (dy as i32 + 8);
        let (m, b) = (&s.m, s.row_terms(y));
        let (xmax, ymax) = ((s.width - 1) as f32, (s.height - 1) as f32);
        // SAFETY: the caller checked AVX2 and the line's length. The gathers read 8 bytes at
        // `offset` and `offset + dy` of lanes whose offsets are ≥ 0 (clamped coordinates) and
        // ≤ `limit`, so inside `src`; a block with a larger offset takes the checked `blend`. The
        // two 16-byte stores of block `i` end at byte 3·i + 28 ≤ `line_len(n)`.
        unsafe {
            let ps = _mm256_set1_ps;
            let (m0, m3, m6) = (ps(m[0]), ps(m[3]), ps(m[6]));
            let (bx, by, bw) = (ps(b[0]), ps(b[1]), ps(b[2]));
            let (lo, hix, hiy) = (ps(-BORDER_EPSILON), ps(xmax + BORDER_EPSILON), ps(ymax + BORDER_EPSILON));
            let (x0max, y0max) = (ps((s.width - 2) as f32), ps(s.height.saturating_sub(2) as f32));
            let (one, scale, zero) = (ps(1.0), ps(WEIGHT_ONE), _mm256_setzero_ps());
            let (three, row) = (_mm256_set1_epi32(3), _mm256_set1_epi32(3 * s.width as i32));
            let d10 = _mm_set1_epi32(dy as i32);
            let (half, max) = (_mm256_set1_epi32(8192), _mm256_set1_epi32(255));
            let limit_v = _mm256_set1_epi32(limit);
            let base = src.as_ptr() as *const i64;
            let (idx_lo, idx_hi) = (_mm256_setr_epi32(0, 1, 0, 1, 2, 3, 2, 3), _mm256_setr_epi32(4, 5, 4, 5, 6, 7, 6, 7));
            let order = _mm256_setr_epi32(0, 1, 4, 5, 2, 3, 6, 7);
            let rg_of = _mm256_setr_epi8(
                0, -1, 3, -1, 8, -1, 11, -1, 1, -1, 4, -1, 9, -1, 12, -1, 0, -1, 3, -1, 8, -1, 11, -1, 1, -1, 4, -1, 9, -1, 12, -1,
            );
            let b_of = _mm256_setr_epi8(
                2, -1, 5, -1, 10, -1, 13, -1, -1, -1, -1, -1, -1, -1, -1, -1, 2, -1, 5, -1, 10, -1, 13, -1, -1, -1, -1, -1, -1, -1, -1, -1,
            );
            // 16 bytes [R0 R1 G0 G1 B0 B1 0 0 R2 R3 G2 G3 B2 B3 0 0] → 12 bytes R0 G0 B0 R1 … B3.
            let interleave = _mm256_setr_epi8(
                0, 2, 4, 1, 3, 5, 8, 10, 12, 9, 11, 13, -1, -1, -1, -1, 0, 2, 4, 1, 3, 5, 8, 10, 12, 9, 11, 13, -1, -1, -1, -1,
            );
            let [fr, fg, fb] = s.fill.map(i32::from);
            let (fill_rg, fill_b) = (_mm256_setr_epi32(fr, fr, fg, fg, fr, fr, fg, fg), _mm256_setr_epi32(fb, fb, 0, 0, fb, fb, 0, 0));
            // Where eight pixels from `xv` sample: their inside mask, weight pairs and offsets.
            // (Macros rather than closures, so that everything is compiled with AVX2.)
            macro_rules! locate {
                ($xv:expr) => {{
                    let xv = $xv;
                    let w = _mm256_add_ps(_mm256_mul_ps(m6, xv), bw);
                    let r = _mm256_div_ps(one, w);
                    let sx = _mm256_mul_ps(_mm256_add_ps(_mm256_mul_ps(m0, xv), bx), r);
                    let sy = _mm256_mul_ps(_mm256_add_ps(_mm256_mul_ps(m3, xv), by), r);
                    let inside = _mm256_and_ps(
                        _mm256_and_ps(
                            _mm256_cmp_ps::<_CMP_GT_OQ>(w, zero),
                            _mm256_and_ps(_mm256_cmp_ps::<_CMP_GE_OQ>(sx, lo), _mm256_cmp_ps::<_CMP_LE_OQ>(sx, hix)),
                        ),
                        _mm256_and_ps(_mm256_cmp_ps::<_CMP_GE_OQ>(sy, lo), _mm256_cmp_ps::<_CMP_LE_OQ>(sy, hiy)),
                    );
                    let sx = _mm256_min_ps(_mm256_max_ps(sx, zero), ps(xmax));
                    let sy = _mm256_min_ps(_mm256_max_ps(sy, zero), ps(ymax));
                    let x0 = _mm256_min_ps(_mm256_cvtepi32_ps(_mm256_cvttps_epi32(sx)), x0max);
                    let y0 = _mm256_min_ps(_mm256_cvtepi32_ps(_mm256_cvttps_epi32(sy)), y0max);
                    let (fx, fy) = (_mm256_sub_ps(sx, x0), _mm256_sub_ps(sy, y0));
                    let (gx, gy) = (_mm256_sub_ps(one, fx), _mm256_sub_ps(one, fy));
                    let (gys, fys) = (_mm256_mul_ps(gy, scale), _mm256_mul_ps(fy, scale));
                    // Lane j: w_left | w_right << 16 of pixel j (each in 0..=2^14), ready for pmaddwd.
                    let top = _mm256_or_si256(
                        _mm256_cvtps_epi32(_mm256_mul_ps(gx, gys)),
                        _mm256_slli_epi32::<16>(_mm256_cvtps_epi32(_mm256_mul_ps(fx, gys))),
                    );
                    let bottom = _mm256_or_si256(
                        _mm256_cvtps_epi32(_mm256_mul_ps(gx, fys)),
                        _mm256_slli_epi32::<16>(_mm256_cvtps_epi32(_mm256_mul_ps(fx, fys))),
                    );
                    let offsets = _mm256_add_epi32(
                        _mm256_mullo_epi32(_mm256_cvtps_epi32(x0), three),
                        _mm256_mullo_epi32(_mm256_cvtps_epi32(y0), row),
                    );
                    (_mm256_castps_si256(inside), top, bottom, offsets)
                }};
            }
            // Each pixel's left and right neighbours in one 8-byte load per row, four per gather:
            // [r g b r' g' b' · ·], pixels 0–3 (`lo`) and 4–7 (`hi`), two per 128-bit lane.
            macro_rules! fetch {
                ($offsets:expr) => {{
                    let offsets = $offsets;
                    let (at_lo, at_hi) = (_mm256_castsi256_si128(offsets), _mm256_extracti128_si256::<1>(offsets));
                    (
                        _mm256_i32gather_epi64::<1>(base, at_lo),
                        _mm256_i32gather_epi64::<1>(base, at_hi),
                        _mm256_i32gather_epi64::<1>(base, _mm_add_epi32(at_lo, d10)),
                        _mm256_i32gather_epi64::<1>(base, _mm_add_epi32(at_hi, d10)),
                    )
                }};
            }
            // Lane of pixels A, B: [rA, rB, gA, gB] and [bA, bB, 0, 0] as (left, right) 16-bit
            // pairs, each pixel's weights (and inside flag) beside them: the SSE2 kernel's sums.
            macro_rules! sums {
                ($t:expr, $b:expr, $w:expr, $v:expr, $mask:expr) => {{
                    let rg = _mm256_add_epi32(
                        _mm256_madd_epi16(_mm256_shuffle_epi8($t, rg_of), $w),
                        _mm256_madd_epi16(_mm256_shuffle_epi8($b, rg_of), $v),
                    );
                    let bb = _mm256_add_epi32(
                        _mm256_madd_epi16(_mm256_shuffle_epi8($t, b_of), $w),
                        _mm256_madd_epi16(_mm256_shuffle_epi8($b, b_of), $v),
                    );
                    let rg = _mm256_min_epi32(_mm256_srli_epi32::<14>(_mm256_add_epi32(rg, half)), max);
                    let bb = _mm256_min_epi32(_mm256_srli_epi32::<14>(_mm256_add_epi32(bb, half)), max);
                    // [R R G G B B 0 0] in 16-bit lanes, fill where outside.
                    _mm256_packus_epi32(_mm256_blendv_epi8(fill_rg, rg, $mask), _mm256_blendv_epi8(fill_b, bb, $mask))
                }};
            }
            // The eight pixels from `i`, blended and stored.
            macro_rules! store {
                ($i:expr, ($inside:expr, $top:expr, $bottom:expr), $taps:expr) => {{
                    let (inside, top, bottom) = ($inside, $top, $bottom);
                    let (t_lo, t_hi, b_lo, b_hi) = $taps;
                    let (w_lo, w_hi) = (_mm256_permutevar8x32_epi32(top, idx_lo), _mm256_permutevar8x32_epi32(top, idx_hi));
                    let (v_lo, v_hi) = (_mm256_permutevar8x32_epi32(bottom, idx_lo), _mm256_permutevar8x32_epi32(bottom, idx_hi));
                    let p_lo = sums!(t_lo, b_lo, w_lo, v_lo, _mm256_permutevar8x32_epi32(inside, idx_lo));
                    let p_hi = sums!(t_hi, b_hi, w_hi, v_hi, _mm256_permutevar8x32_epi32(inside, idx_hi));
                    // Bytes: lane 0 holds pixels 0, 1 | 4, 5, lane 1 pixels 2, 3 | 6, 7; reorder, then interleave.
                    let bytes = _mm256_permutevar8x32_epi32(_mm256_packus_epi16(p_lo, p_hi), order);
                    let packed = _mm256_shuffle_epi8(bytes, interleave);
                    let out = line.as_mut_ptr().add(3 * $i);
                    _mm_storeu_si128(out as *mut __m128i, _mm256_castsi256_si128(packed));
                    _mm_storeu_si128(out.add(12) as *mut __m128i, _mm256_extracti128_si256::<1>(packed));
                }};
            }
            // A block with an offset past `limit` would load past the end: the checked path.
            macro_rules! checked {
                ($i:expr) => {
                    for x in $i..($i + 8).min(n) {
                        let rgb = s.locate(x as f32, b).map_or(s.fill, |t| blend(src, dx, dy, t));
                        line[3 * x..3 * x + 3].copy_from_slice(&rgb);
                    }
                };
            }
            macro_rules! beyond {
                ($offsets:expr) => {
                    _mm256_movemask_epi8(_mm256_cmpgt_epi32($offsets, limit_v)) != 0
                };
            }
            // Two blocks of eight at a time, their steps interleaved: one block's chain of
            // dependent steps (a division, conversions, gathers) leaves the core mostly idle.
            let mut xv = _mm256_setr_ps(0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0);
            let mut i = 0;
            while i < n {
                let (inside_a, top_a, bottom_a, at_a) = locate!(xv);
                if i + 8 >= n {
                    if beyond!(at_a) {
                        checked!(i);
                    } else {
                        let taps = fetch!(at_a);
                        store!(i, (inside_a, top_a, bottom_a), taps);
                    }
                    break;
                }
                let (inside_b, top_b, bottom_b, at_b) = locate!(_mm256_add_ps(xv, ps(8.0)));
                if beyond!(at_a) || beyond!(at_b) {
                    checked!(i);
                    checked!(i + 8);
                } else {
                    let (taps_a, taps_b) = (fetch!(at_a), fetch!(at_b));
                    store!(i, (inside_a, top_a, bottom_a), taps_a);
                    store!(i + 8, (inside_b, top_b, bottom_b), taps_b);
                }
                xv = _mm256_add_ps(xv, ps(16.0));
                i += 16;
            }
        }
    }
}

/// Renders the second view of a homography: output pixel `x₂` takes the reference's bilinear
/// sample at `H⁻¹x₂` (seed 000 Algorithm 2 step 5; `cv2.warpPerspective(ref, H, (out_width,
/// out_height))` with its default flags does the same).
///
/// A pixel whose source point lies outside `[0, W−1]×[0, H−1]` (by more than
/// [`BORDER_EPSILON`]) or has homogeneous `w ≤ 0` gets `fill`. `H` is used with its sign: for an
/// `H` from [`homography_between_poses`], `w ≤ 0` means the plane point lies behind one of
/// the cameras (OpenCV ignores the sign). Values are rounded to nearest, so an identity or
/// integer-translation `H` reproduces the reference exactly. Rows render in parallel; the result
/// does not depend on the number of threads.
///
/// Errors: slice lengths that do not match their sizes, a zero size, a non-finite or singular `H`.
#[allow(clippy::too_many_arguments)] // mirrors cv2.warpPerspective's arguments, sizes spelled out
pub fn warp_homography(
    reference: &[u8],
    width: usize,
    height: usize,
    h: &Mat3,
    out: &mut [u8],
    out_width: usize,
    out_height: usize,
    fill: [u8; 3],
) -> Result<(), WarpError> {
    let sampler = Sampler::new(reference, width, height, h, fill)?;
    check_image("output", out.len(), out_width, out_height)?;
    sampler.render(out, out_width);
    Ok(())
}

/// Renders one view per homography, each the reference's size, into `out` (`N×H×W×3`), images
/// in parallel; view `i` equals [`warp_homography`] with `homographies[i]`.
///
/// Every homography is checked before anything is rendered; an error names the first bad one.
pub fn warp_batch(
    reference: &[u8],
    width: usize,
    height: usize,
    homographies: &[Mat3],
    out: &mut [u8],
    fill: [u8; 3],
) -> Result<(), WarpError> {
    check_image("reference", reference.len(), width, height)?;
    let samplers = homographies
        .iter()
        .enumerate()
        .map(|(i, h)| Sampler::new(reference, width, height, h, fill).map_err(|e| e.context(&format!("homography {i}"))))
        .collect::<Result<Vec<_>, _>>()?;
    let frame = width * height * 3;
    if out.len() != homographies.len() * frame {
        return Err(WarpError::InvalidImage(format!(
            "output must have N·H·W·3 = {}·{height}·{width}·3 = {} bytes, got {}",
            homographies.len(),
            homographies.len() * frame,
            out.len()
        )));
    }
    out.par_chunks_mut(frame).zip(samplers.par_iter()).for_each(|(view, s)| s.render(view, width));
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use fusionservo_core::Vec3;
    use proptest::prelude::*;
    use crate::test_images::{noise, FILL};
    use rand_pcg::rand_core::{Rng, SeedableRng};
    use rand_pcg::Pcg64Mcg;


    fn warp(reference: &[u8], w: usize, h: usize, hm: &Mat3, ow: usize, oh: usize) -> Vec<u8> {
        let mut out = vec![0; ow * oh * 3];
        warp_homography(reference, w, h, hm, &mut out, ow, oh, FILL).unwrap();
        out
    }

    /// Independent f64 warp: nalgebra inverse, projection, exact bilinear, rounding. `None` where
    /// the source point lies within 1e-4 px of the validity boundary, which `f32` may place on
    /// either side.
    fn naive(reference: &[u8], w: usize, h: usize, hm: &Mat3, ow: usize, oh: usize) -> Vec<Option<[u8; 3]>> {
        let inv = hm.try_inverse().unwrap();
        let eps = f64::from(BORDER_EPSILON);
        let (xmax, ymax) = ((w - 1) as f64, (h - 1) as f64);
        let near = |v: f64, max: f64| (v + eps).abs() < 1e-4 || (v - max - eps).abs() < 1e-4;
        let px = |x: usize, y: usize, c: usize| f64::from(reference[(y * w + x) * 3 + c]);
        let mut out = Vec::with_capacity(ow * oh);
        for y in 0..oh {
            for x in 0..ow {
                let p = inv * Vec3::new(x as f64, y as f64, 1.0);
                let (sx, sy) = (p.x / p.z, p.y / p.z);
                if p.z.abs() < 1e-9 || near(sx, xmax) || near(sy, ymax) {
                    out.push(None);
                    continue;
                }
                if p.z < 0.0 || !(-eps..=xmax + eps).contains(&sx) || !(-eps..=ymax + eps).contains(&sy) {
                    out.push(Some(FILL));
                    continue;
                }
                let (sx, sy) = (sx.clamp(0.0, xmax), sy.clamp(0.0, ymax));
                let (x0, y0) = (sx.floor() as usize, sy.floor() as usize);
                let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
                let (fx, fy) = (sx - x0 as f64, sy - y0 as f64);
                out.push(Some(std::array::from_fn(|c| {
                    let top = px(x0, y0, c) * (1.0 - fx) + px(x1, y0, c) * fx;
                    let bottom = px(x0, y1, c) * (1.0 - fx) + px(x1, y1, c) * fx;
                    (top * (1.0 - fy) + bottom * fy).round() as u8
                })));
            }
        }
        out
    }

    fn assert_close_to_naive(reference: &[u8], w: usize, h: usize, hm: &Mat3, ow: usize, oh: usize) {
        let got = warp(reference, w, h, hm, ow, oh);
        for (i, want) in naive(reference, w, h, hm, ow, oh).into_iter().enumerate() {
            let Some(want) = want else { continue };
            let px = &got[3 * i..3 * i + 3];
            let ok = px.iter().zip(want).all(|(&g, e)| g.abs_diff(e) <= 1);
            assert!(ok, "pixel ({}, {}): got {px:?}, naive {want:?}, H = {hm:?}", i % ow, i / ow);
        }
    }

    /// A mild homography: near-identity affine part, shift up to 20 % of the size, slight perspective.
    fn mild(size: f64, p: [f64; 8]) -> Mat3 {
        Mat3::new(
            1.0 + 0.1 * p[0],
            0.1 * p[1],
            0.2 * size * p[2],
            0.1 * p[3],
            1.0 + 0.1 * p[4],
            0.2 * size * p[5],
            0.2 * p[6] / size,
            0.2 * p[7] / size,
            1.0,
        )
    }

    #[test]
    fn identity_reproduces_the_reference_exactly() {
        let mut rng = Pcg64Mcg::seed_from_u64(1);
        for (w, h) in [(1, 1), (1, 5), (6, 1), (17, 9), (227, 227)] {
            let reference = noise(w, h, (w * h) as u64);
            let jitter = Mat3::from_fn(|_, _| 1e-9 * (2.0 * (rng.next_u64() as f64 / u64::MAX as f64) - 1.0));
            for hm in [Mat3::identity(), Mat3::identity() * 3.7, Mat3::identity() + jitter] {
                assert_eq!(warp(&reference, w, h, &hm, w, h), reference, "{w}×{h}, H = {hm:?}");
            }
        }
    }

    #[test]
    fn integer_translation_shifts_exactly_and_exposes_fill() {
        let (w, h, tx, ty) = (40usize, 30usize, 5i64, -3i64);
        let reference = noise(w, h, 2);
        let hm = Mat3::new(1.0, 0.0, tx as f64, 0.0, 1.0, ty as f64, 0.0, 0.0, 1.0);
        let got = warp(&reference, w, h, &hm, w, h);
        for y in 0..h {
            for x in 0..w {
                let (sx, sy) = (x as i64 - tx, y as i64 - ty);
                let want = if (0..w as i64).contains(&sx) && (0..h as i64).contains(&sy) {
                    let o = (sy as usize * w + sx as usize) * 3;
                    [reference[o], reference[o + 1], reference[o + 2]]
                } else {
                    FILL
                };
                assert_eq!(got[(y * w + x) * 3..(y * w + x) * 3 + 3], want, "pixel ({x}, {y})");
            }
        }
    }

    #[test]
    fn points_behind_the_camera_get_fill() {
        let (w, h) = (12, 10);
        let reference = noise(w, h, 3);
        // −H maps every pixel onto itself with w = −1: a plane point behind the camera.
        assert_eq!(warp(&reference, w, h, &(-Mat3::identity()), w, h), FILL.repeat(w * h));
    }

    #[test]
    fn matches_naive_bilinear_across_parallel_bands() {
        // 300 output columns: 13 rows per task, so several tasks per image.
        let reference = noise(257, 83, 4);
        let hm = mild(120.0, [0.3, -0.5, 0.2, 0.4, -0.2, -0.3, 0.5, -0.4]);
        assert_close_to_naive(&reference, 257, 83, &hm, 300, 97);
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(128))]

        #[test]
        fn matches_naive_bilinear(
            w in 1usize..40, h in 1usize..40, ow in 1usize..40, oh in 1usize..40,
            p in proptest::array::uniform8(-1.0f64..1.0), seed in any::<u64>(),
        ) {
            let reference = noise(w, h, seed);
            assert_close_to_naive(&reference, w, h, &mild(w.max(h) as f64, p), ow, oh);
        }

        #[cfg(target_arch = "x86_64")]
        #[test]
        fn simd_rows_equal_portable_rows(
            w in 2usize..40, h in 1usize..40, ow in 1usize..40,
            p in proptest::array::uniform8(-1.0f64..1.0), wild in 0.1f64..30.0, seed in any::<u64>(),
        ) {
            // `wild` up to 30 gives strong perspective: fill, w ≤ 0 and far-outside lanes.
            let reference = noise(w, h, seed);
            let s = Sampler::new(&reference, w, h, &mild(w.max(h) as f64, p.map(|v| v * wild)), FILL).unwrap();
            let (mut fast, mut portable) = (vec![0; line_len(ow)], vec![0; line_len(ow)]);
            for y in 0..h + 3 {
                sse2::render_row(&s, y, &mut fast, ow);
                s.render_row_portable(y, &mut portable, ow);
                prop_assert_eq!(&fast[..3 * ow], &portable[..3 * ow], "row {}", y);
                if avx2::available() {
                    avx2::render_row(&s, y, &mut fast, ow);
                    prop_assert_eq!(&fast[..3 * ow], &portable[..3 * ow], "AVX2, row {}", y);
                }
            }
        }
    }

    #[test]
    fn batch_equals_one_by_one() {
        let (w, h) = (31, 23);
        let reference = noise(w, h, 5);
        let hs: Vec<Mat3> =
            (0..5).map(|i| mild(31.0, std::array::from_fn(|j| ((i * 8 + j) as f64 * 0.37).sin()))).collect();
        let mut batch = vec![0; hs.len() * w * h * 3];
        warp_batch(&reference, w, h, &hs, &mut batch, FILL).unwrap();
        for (hm, view) in hs.iter().zip(batch.chunks_exact(w * h * 3)) {
            assert_eq!(view, warp(&reference, w, h, hm, w, h));
        }
        warp_batch(&reference, w, h, &[], &mut [], FILL).unwrap();
    }

    fn warp_error(reference: &[u8], w: usize, h: usize, hm: &Mat3, out_len: usize, ow: usize, oh: usize) -> String {
        let mut out = vec![0; out_len];
        warp_homography(reference, w, h, hm, &mut out, ow, oh, FILL).unwrap_err().to_string()
    }

    #[test]
    fn rejects_bad_input_with_clear_messages() {
        let i = Mat3::identity();
        let ok = noise(227, 227, 6);
        let e = warp_error(&ok[..1000], 227, 227, &i, 10, 2, 5);
        assert_eq!(e, "reference must have width·height·3 = 154587 bytes (227×227×3), got 1000");
        assert!(warp_error(&ok, 227, 227, &i, 10, 2, 2).contains("output must have width·height·3 = 12 bytes"));
        assert!(warp_error(&[], 0, 4, &i, 3, 1, 1).contains("width and height > 0, got 0×4"));
        assert!(warp_error(&ok, 227, 227, &i, 0, 0, 0).contains("output must have width and height > 0"));
        let mut nan = i;
        nan[(1, 2)] = f64::NAN;
        assert!(warp_error(&ok, 227, 227, &nan, 3, 1, 1).contains("homography must be finite"));
        let singular = Mat3::new(1.0, 2.0, 3.0, 2.0, 4.0, 6.0, 0.0, 0.0, 1.0);
        assert!(warp_error(&ok, 227, 227, &singular, 3, 1, 1).contains("homography must be invertible"));
        assert!(warp_error(&ok, 227, 227, &Mat3::zeros(), 3, 1, 1).contains("homography must be invertible"));

        let mut out = vec![0; 2 * 227 * 227 * 3];
        let e = warp_batch(&ok, 227, 227, &[i, singular], &mut out, FILL).unwrap_err().to_string();
        assert!(e.starts_with("homography 1: homography must be invertible"), "{e}");
        let e = warp_batch(&ok, 227, 227, &[i], &mut out, FILL).unwrap_err().to_string();
        assert!(e.contains("N·H·W·3 = 1·227·227·3 = 154587 bytes, got 309174"), "{e}");
    }
}
