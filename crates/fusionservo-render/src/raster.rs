//! The rasterizer: z-buffered triangles with perspective-correct texture coordinates and exact
//! metric depth.
//!
//! Each triangle, in camera coordinates `P0, P1, P2`, lies on the plane `nᵀX = d` with
//! `n = (P1 − P0) × (P2 − P0)`. The point it shows at pixel `p = (u, v, 1)` is `X = Z·K⁻¹p`, so
//! `1/Z = (K⁻ᵀn / d)ᵀ p` is affine in the pixel: the plane through the projected vertices'
//! `(u, v, 1/Z)` is the ray–plane intersection itself at every pixel, not an approximation, and so
//! are those through `(u, v, s/Z)` and `(u, v, t/Z)` for texture coordinates `(s, t)`: they are
//! perspective-correct by construction. Triangles are clipped at `Z = near` before projection
//! (Sutherland & Hodgman 1974; the planes of a clipped one come from its camera-frame vertices),
//! covered by the pixel-centre rule with a top-left tie break, and z-tested on 1/Z. Shading runs
//! once per pixel on the nearest triangle (a visibility buffer), so hidden surfaces cost no
//! texture reads. A view rendered alone is drawn as two bands of rows on two threads.

use fusionservo_core::se3::{check_rigid, inverse, rotation};
use fusionservo_core::{Mat4, Vec3};
use rayon::prelude::*;
use std::cell::RefCell;
use std::ops::Range;

use crate::camera::Camera;
use crate::error::RenderError;
use crate::mesh::MeshScene;
use crate::scalar::{first_at_or_above, max, min, to_bytes};

/// One rendered view: `height×width×3` RGB, depth in metres along the optical axis (NaN where
/// no surface is seen) and the id of the seen object (0 where none is).
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// Colour, row-major RGB.
    pub rgb: Vec<u8>,
    /// Depth `Z`, metres.
    pub depth: Vec<f32>,
    /// Instance id of the nearest object.
    pub mask: Vec<u16>,
}

/// What the shading pass needs of a visible triangle: lanes 0, 1 and 2 the planes of 1/Z, s/Z
/// and t/Z (texture coordinate `(s, t)`), each `value = a·u + b·v + c` at pixel `(u, v)`, side by
/// side so that a pixel evaluates the three in one SIMD register; `c[3]` the triangle's Lambert
/// factor (1 without a light). Planes in f64 for the depth.
#[derive(Clone)]
struct Setup {
    a: [f64; 4],
    b: [f64; 4],
    c: [f64; 4],
}

/// Renders the view of `scene` from camera pose `w_t_c` (OpenCV frame) into a new frame.
pub fn render(scene: &MeshScene, camera: &Camera, w_t_c: &Mat4) -> Result<Frame, RenderError> {
    let n = camera.width() * camera.height();
    let mut frame = Frame { rgb: vec![0; n * 3], depth: vec![0.0; n], mask: vec![0; n] };
    render_into(scene, camera, w_t_c, &mut frame.rgb, Some(&mut frame.depth), Some(&mut frame.mask))?;
    Ok(frame)
}

/// Renders one view per pose into `rgb` (`N×H×W×3`), `depth` and `mask` (`N×H×W`), views in
/// parallel; view `i` equals [`render`] with `poses[i]`. Every pose is checked first.
pub fn render_batch(
    scene: &MeshScene,
    camera: &Camera,
    poses: &[Mat4],
    rgb: &mut [u8],
    depth: &mut [f32],
    mask: &mut [u16],
) -> Result<(), RenderError> {
    let n = camera.width() * camera.height();
    if rgb.len() != poses.len() * n * 3 || depth.len() != poses.len() * n || mask.len() != poses.len() * n {
        return Err(RenderError::InvalidCamera(format!(
            "output buffers must hold {} views of {}×{}, got {} RGB bytes, {} depths, {} mask values",
            poses.len(),
            camera.width(),
            camera.height(),
            rgb.len(),
            depth.len(),
            mask.len()
        )));
    }
    for (i, pose) in poses.iter().enumerate() {
        check_pose(scene, pose).map_err(|e| RenderError::InvalidCamera(format!("pose {i}: {e}")))?;
    }
    rgb.par_chunks_mut(n * 3)
        .zip(depth.par_chunks_mut(n))
        .zip(mask.par_chunks_mut(n))
        .zip(poses.par_iter())
        // One view alone gets both cores by its bands; several get one each.
        .for_each(|(((rgb, depth), mask), pose)| {
            let out = Pixels { rgb, depth: Some(depth), mask: Some(mask) };
            draw_view(scene, camera, pose, out, if poses.len() == 1 { 2 } else { 1 })
        });
    Ok(())
}

/// The buffers of a view's pixels, or of a band of its rows: colour, and depth and mask where
/// asked for.
struct Pixels<'a> {
    rgb: &'a mut [u8],
    depth: Option<&'a mut [f32]>,
    mask: Option<&'a mut [u16]>,
}

impl<'a> Pixels<'a> {
    /// The first `n` pixels and the others.
    fn split_at(self, n: usize) -> (Pixels<'a>, Pixels<'a>) {
        let (rgb_first, rgb_rest) = self.rgb.split_at_mut(n * 3);
        let (depth_first, depth_rest) = self.depth.map(|d| d.split_at_mut(n)).unzip();
        let (mask_first, mask_rest) = self.mask.map(|m| m.split_at_mut(n)).unzip();
        (Pixels { rgb: rgb_first, depth: depth_first, mask: mask_first }, Pixels { rgb: rgb_rest, depth: depth_rest, mask: mask_rest })
    }
}

/// Draws a checked view on this thread's scratch buffers in `bands` bands of rows.
fn draw_view(scene: &MeshScene, camera: &Camera, w_t_c: &Mat4, out: Pixels<'_>, bands: usize) {
    SCRATCH.with_borrow_mut(|scratch| draw_for_cpu(scene, camera, w_t_c, out, bands, scratch));
}

fn check_pose(scene: &MeshScene, w_t_c: &Mat4) -> Result<(), RenderError> {
    check_rigid(w_t_c).map_err(|e| RenderError::InvalidCamera(format!("camera pose wTc: {e}")))?;
    if let Some(id) = scene.object_containing(w_t_c) {
        let c = w_t_c.column(3);
        return Err(RenderError::InvalidCamera(format!(
            "the camera at ({:.4}, {:.4}, {:.4}) m is inside the closed mesh of object {id}",
            c[0], c[1], c[2]
        )));
    }
    Ok(())
}

/// [`render`] into caller-owned buffers of one view; depth and mask only where asked for (the
/// servo loop's colour-only steps skip them).
pub fn render_into(
    scene: &MeshScene,
    camera: &Camera,
    w_t_c: &Mat4,
    rgb: &mut [u8],
    depth: Option<&mut [f32]>,
    mask: Option<&mut [u16]>,
) -> Result<(), RenderError> {
    let n = camera.width() * camera.height();
    let (depth_len, mask_len) = (depth.as_ref().map_or(n, |d| d.len()), mask.as_ref().map_or(n, |m| m.len()));
    if rgb.len() != n * 3 || depth_len != n || mask_len != n {
        return Err(RenderError::InvalidCamera(format!(
            "a {}×{} view needs {} RGB bytes and {n} depths and mask values, got {}, {depth_len} and {mask_len}",
            camera.width(),
            camera.height(),
            n * 3,
            rgb.len()
        )));
    }
    check_pose(scene, w_t_c)?;
    draw_view(scene, camera, w_t_c, Pixels { rgb, depth, mask }, 2);
    Ok(())
}

/// A view of at least twice this many rows, rendered alone, is split into two bands of rows
/// rasterized on two threads (the servo loop renders one view per step); a batch's views keep one
/// thread each, as they already fill the cores.
const MIN_BAND_ROWS: usize = 32;

/// [`draw`] compiled for the CPU it runs on: the x86-64-v3 instruction set (AVX2, BMI) where the
/// CPU has it. The same pixels to the bit: the compiler never fuses a multiply and an add unasked.
fn draw_for_cpu(scene: &MeshScene, camera: &Camera, w_t_c: &Mat4, out: Pixels<'_>, bands: usize, scratch: &mut Scratch) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("bmi2") {
        // SAFETY: the features `draw_v3` is compiled for were detected on this CPU.
        return unsafe { draw_v3(scene, camera, w_t_c, out, bands, scratch) };
    }
    draw(scene, camera, w_t_c, out, bands, scratch)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,bmi1,bmi2,lzcnt,popcnt")]
fn draw_v3(scene: &MeshScene, camera: &Camera, w_t_c: &Mat4, out: Pixels<'_>, bands: usize, scratch: &mut Scratch) {
    draw(scene, camera, w_t_c, out, bands, scratch)
}

/// Per-thread buffers a frame needs besides its outputs, kept from frame to frame: no
/// allocation and no page faults per frame (a batch's views share each thread's).
#[derive(Default)]
struct Scratch {
    /// Every object's vertices in camera coordinates.
    points: Vec<Vec3>,
    /// Each vertex's pixel and 1/Z (NaN before the near plane).
    pixels: Vec<[f64; 3]>,
    /// Each object's first vertex and first (global) triangle, then one past the last.
    first_vertex: Vec<usize>,
    first_triangle: Vec<u32>,
    band: Band,
}

/// What rasterizing a band of a view's rows needs of its own.
#[derive(Default)]
struct Band {
    nearest: Vec<u64>,
    shown: Vec<bool>,
    setups: Vec<Setup>,
}

thread_local! {
    static SCRATCH: RefCell<Scratch> = RefCell::new(Scratch::default());
    /// The band a thread rasterizes of a view another thread set up.
    static BAND: RefCell<Band> = RefCell::new(Band::default());
}

/// A view's vertices, set up once and read by each of its bands.
struct Projected<'a> {
    points: &'a [Vec3],
    pixels: &'a [[f64; 3]],
    first_vertex: &'a [usize],
    first_triangle: &'a [u32],
    /// The light's direction in the camera frame and its ambient part.
    light: Option<(Vec3, f64)>,
}

#[inline(always)] // into `draw_v3`, compiled there for its instruction set
fn draw(scene: &MeshScene, camera: &Camera, w_t_c: &Mat4, out: Pixels<'_>, bands: usize, scratch: &mut Scratch) {
    let Scratch { points, pixels, first_vertex, first_triangle, band } = scratch;
    let (w, h) = (camera.width(), camera.height());
    let c_t_w = inverse(w_t_c);
    // Every object's vertices in camera coordinates, and their pixels (projected once per vertex).
    points.clear();
    pixels.clear();
    first_vertex.clear();
    first_vertex.push(0);
    first_triangle.clear();
    first_triangle.push(0);
    for object in scene.objects() {
        let c_t_o = c_t_w * object.pose;
        let (r, t) = (c_t_o.fixed_view::<3, 3>(0, 0), c_t_o.fixed_view::<3, 1>(0, 3));
        let start = points.len();
        points.extend(object.mesh.positions().iter().map(|p| r * p + t));
        pixels.extend(points[start..].iter().map(|p| {
            if p[2] >= scene.near() {
                let [u, v] = camera.project(p);
                [u, v, 1.0 / p[2]]
            } else {
                [f64::NAN; 3]
            }
        }));
        first_vertex.push(points.len());
        first_triangle.push(first_triangle[first_triangle.len() - 1] + object.mesh.triangles().len() as u32);
    }
    let light = scene.light().map(|l| (rotation(&c_t_w) * l.direction_world, l.ambient));
    let view = Projected { points, pixels, first_vertex, first_triangle, light };
    if bands < 2 || h < 2 * MIN_BAND_ROWS {
        return band_for_cpu(scene, camera, &view, 0..h, out, band);
    }
    let mid = h / 2;
    let (top, bottom) = out.split_at(mid * w);
    rayon::join(
        || band_for_cpu(scene, camera, &view, 0..mid, top, band),
        || BAND.with_borrow_mut(|b| band_for_cpu(scene, camera, &view, mid..h, bottom, b)),
    );
}

/// [`draw_band`] compiled for the CPU it runs on, as [`draw_for_cpu`]: the bands' closures run
/// on rayon's threads, outside `draw_v3`, and do not inherit its instruction set.
fn band_for_cpu(scene: &MeshScene, camera: &Camera, view: &Projected<'_>, rows: Range<usize>, out: Pixels<'_>, band: &mut Band) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("bmi2") {
        // SAFETY: the features `band_v3` is compiled for were detected on this CPU.
        return unsafe { band_v3(scene, camera, view, rows, out, band) };
    }
    draw_band::<false>(scene, camera, view, rows, out, band)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,bmi1,bmi2,lzcnt,popcnt")]
fn band_v3(scene: &MeshScene, camera: &Camera, view: &Projected<'_>, rows: Range<usize>, out: Pixels<'_>, band: &mut Band) {
    draw_band::<true>(scene, camera, view, rows, out, band)
}

/// Rasterizes and shades the rows `rows` of a view into the buffers of those rows; `V3`: compiled
/// into [`band_v3`], which runs only where the CPU has AVX2.
#[inline(always)]
fn draw_band<const V3: bool>(
    scene: &MeshScene,
    camera: &Camera,
    view: &Projected<'_>,
    rows: Range<usize>,
    out: Pixels<'_>,
    band: &mut Band,
) {
    let Band { nearest, shown, setups } = band;
    let Pixels { rgb, mut depth, mut mask } = out;
    let Projected { points, pixels, first_vertex, first_triangle, light } = *view;
    let w = camera.width();
    // Per pixel, the nearest surface so far: its 1/Z as f32 bits (positive floats order as their
    // bits: the nearest has the largest) above the global index of its triangle (objects' triangles
    // in order), so one integer max is the z-test; 0 where nothing is drawn.
    nearest.clear();
    // A row and a pixel past the band's last, for `cover`'s 2×2 step.
    nearest.resize(w * (rows.len() + 1) + 1, 0);
    for (oi, object) in scene.objects().iter().enumerate() {
        let (pts, pix) = (&points[first_vertex[oi]..first_vertex[oi + 1]], &pixels[first_vertex[oi]..first_vertex[oi + 1]]);
        for (ti, tri) in object.mesh.triangles().iter().enumerate() {
            let index = first_triangle[oi] + ti as u32;
            // Indexed by hand: `[T; 3]::map` here compiled to an out-of-line call per triangle.
            let [a, b, c] = [tri[0] as usize, tri[1] as usize, tri[2] as usize];
            let (pa, pb, pc) = (pix[a], pix[b], pix[c]);
            let p = || [pts[a], pts[b], pts[c]];
            if !(pa[0].is_nan() || pb[0].is_nan() || pc[0].is_nan()) {
                let corners = [[pa[0], pa[1]], [pb[0], pb[1]], [pc[0], pc[1]]];
                let plane = move || screen_plane(&[pa, pb, pc]);
                #[cfg(target_arch = "x86_64")]
                // SAFETY: `V3` code runs only in `band_v3`, where AVX2 was detected.
                if V3 && unsafe { cover3_v3(w, &rows, &corners, plane, index, nearest) } {
                    continue;
                }
                cover::<3, V3>(w, &rows, &corners, plane, index, nearest);
                continue;
            }
            let mut clipped = [Vec3::zeros(); 4];
            match clip_near(p(), scene.near(), &mut clipped) {
                3 => {
                    let polygon = [0, 1, 2].map(|k| camera.project(&clipped[k]));
                    cover::<3, V3>(w, &rows, &polygon, || inverse_depth_plane(camera, &p()), index, nearest);
                }
                4 => {
                    let polygon = [0, 1, 2, 3].map(|k| camera.project(&clipped[k]));
                    cover::<4, V3>(w, &rows, &polygon, || inverse_depth_plane(camera, &p()), index, nearest);
                }
                _ => {}
            }
        }
    }
    // Shading: one setup per visible triangle (those some pixel shows, marked first), at the
    // triangle's global index, so that the pixel loop below reads its setup without a branch or
    // an indirection. Entries of triangles no pixel shows are left as they were: never read.
    let n_triangles = first_triangle[first_triangle.len() - 1] as usize;
    shown.clear();
    shown.resize(n_triangles, false);
    for &n in nearest.iter().filter(|&&n| n != 0) {
        shown[n as u32 as usize] = true;
    }
    if setups.len() < n_triangles {
        setups.resize(n_triangles, Setup { a: [0.0; 4], b: [0.0; 4], c: [0.0; 4] });
    }
    for (oi, object) in scene.objects().iter().enumerate() {
        let tris = first_triangle[oi] as usize..first_triangle[oi + 1] as usize;
        for ((tri, &seen), setup) in object.mesh.triangles().iter().zip(&shown[tris.clone()]).zip(&mut setups[tris]) {
            if seen {
                let [a, b, c] = [tri[0] as usize, tri[1] as usize, tri[2] as usize];
                let (v, t, pix) = (&points[first_vertex[oi]..], object.mesh.texcoords(), &pixels[first_vertex[oi]..]);
                *setup = shading_setup::<V3>(camera, || [v[a], v[b], v[c]], [t[a], t[b], t[c]], [pix[a], pix[b], pix[c]], light);
            }
        }
    }
    let fill = scene.fill();
    for y in rows.clone() {
        let fy = f64::from(y as i32); // sides < 2^15: i32 converts in one instruction
        for x in 0..w {
            let i = (y - rows.start) * w + x;
            if nearest[i] == 0 {
                rgb[i * 3..i * 3 + 3].copy_from_slice(&fill);
                if let Some(d) = depth.as_deref_mut() {
                    d[i] = f32::NAN;
                }
                if let Some(m) = mask.as_deref_mut() {
                    m[i] = 0;
                }
                continue;
            }
            let v = nearest[i] as u32; // the low half: the triangle
            let oi = if first_triangle.len() == 2 { 0 } else { first_triangle.partition_point(|&f| f <= v) - 1 };
            let object = &scene.objects()[oi];
            let setup = &setups[v as usize];
            let p = [f64::from(x as i32), fy, 1.0];
            let mut planes = [0.0; 4];
            for (l, plane) in planes.iter_mut().enumerate() {
                *plane = setup.a[l] * p[0] + setup.b[l] * p[1] + setup.c[l]; // lane 3 unused
            }
            let z = 1.0 / planes[0];
            let (texture, (s, t)) = (object.mesh.texture(), (z * planes[1], z * planes[2]));
            #[cfg(target_arch = "x86_64")]
            // SAFETY: `V3` code runs only in `band_v3`, where AVX2 was detected.
            let texel = if V3 { unsafe { texture.sample_v3(s, t) } } else { texture.sample(s, t) };
            #[cfg(not(target_arch = "x86_64"))]
            let texel = texture.sample(s, t);
            let colour = texel * (setup.c[3] as f32);
            rgb[i * 3..i * 3 + 3].copy_from_slice(&to_bytes(colour));
            if let Some(d) = depth.as_deref_mut() {
                d[i] = z as f32;
            }
            if let Some(m) = mask.as_deref_mut() {
                m[i] = object.id;
            }
        }
    }
}

/// `q` with `1/Z = q·(u, v, 1)` through three projected vertices `(u, v, 1/Z)`: 1/Z is affine
/// in the pixel on a plane (module docs), so the plane through the three is the triangle's; `None`
/// for a triangle seen edge-on (its pixels' sine of angle below 1e-9).
#[inline(always)]
fn screen_plane(p: &[[f64; 3]; 3]) -> Option<[f64; 3]> {
    let (e1, e2) = ([p[1][0] - p[0][0], p[1][1] - p[0][1], p[1][2] - p[0][2]], [p[2][0] - p[0][0], p[2][1] - p[0][1], p[2][2] - p[0][2]]);
    let det = e1[0] * e2[1] - e2[0] * e1[1];
    if det * det <= 1e-18 * (e1[0] * e1[0] + e1[1] * e1[1]) * (e2[0] * e2[0] + e2[1] * e2[1]) {
        return None;
    }
    let (a, b) = ((e1[2] * e2[1] - e2[2] * e1[1]) / det, (e1[0] * e2[2] - e2[0] * e1[2]) / det);
    Some([a, b, p[0][2] - a * p[0][0] - b * p[0][1]])
}

/// [`shading_setup`]'s planes of an unclipped triangle in AVX2 intrinsics: the same IEEE
/// operations lane for lane as its portable code, so the same bits.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[inline]
fn planes_v3(t: [[f64; 2]; 3], pix: [[f64; 3]; 3], shade: f64) -> Setup {
    use std::arch::x86_64::*;
    let lanes = |v: __m256d| -> [f64; 4] {
        // SAFETY: a __m256d is four f64.
        unsafe { std::mem::transmute(v) }
    };
    let (du, dv) = ([pix[1][0] - pix[0][0], pix[2][0] - pix[0][0]], [pix[1][1] - pix[0][1], pix[2][1] - pix[0][1]]);
    let det = _mm256_set1_pd(du[0] * dv[1] - du[1] * dv[0]);
    // (w, s·w, t·w, 0) of each vertex, w = 1/Z (1·w = w and 0·w = 0 exactly: w > 0).
    let f = |k: usize| _mm256_mul_pd(_mm256_setr_pd(1.0, t[k][0], t[k][1], 0.0), _mm256_set1_pd(pix[k][2]));
    let (f0, f1, f2) = (f(0), f(1), f(2));
    let (d1, d2) = (_mm256_sub_pd(f1, f0), _mm256_sub_pd(f2, f0));
    let a = _mm256_div_pd(_mm256_sub_pd(_mm256_mul_pd(d1, _mm256_set1_pd(dv[1])), _mm256_mul_pd(d2, _mm256_set1_pd(dv[0]))), det);
    let b = _mm256_div_pd(_mm256_sub_pd(_mm256_mul_pd(_mm256_set1_pd(du[0]), d2), _mm256_mul_pd(_mm256_set1_pd(du[1]), d1)), det);
    let c = _mm256_sub_pd(_mm256_sub_pd(f0, _mm256_mul_pd(a, _mm256_set1_pd(pix[0][0]))), _mm256_mul_pd(b, _mm256_set1_pd(pix[0][1])));
    let mut c = lanes(c);
    c[3] = f64::from(shade as f32);
    Setup { a: lanes(a), b: lanes(b), c }
}

/// `q` with `1/Z = q·(u, v, 1)` on the triangle's plane (module docs), from its camera-frame
/// vertices (a triangle clipped at the near plane), or `None` for a degenerate triangle or one
/// whose plane passes through the camera centre (seen edge-on).
#[inline(always)] // once per drawn triangle: an out-of-line call and its Option in memory cost ~10 %
fn inverse_depth_plane(camera: &Camera, p: &[Vec3; 3]) -> Option<[f64; 3]> {
    let (e1, e2) = (p[1] - p[0], p[2] - p[0]);
    let n = e1.cross(&e2);
    let d = n.dot(&p[0]);
    let n2 = n.norm_squared();
    // Vertices are finite (the mesh checks them), so neither side can be NaN.
    if n2 <= 1e-24 * e1.norm_squared() * e2.norm_squared() || d * d <= 1e-30 * n2 * p[0].norm_squared() {
        return None;
    }
    let q = camera.k_inv().transpose() * n / d;
    Some([q[0], q[1], q[2]])
}

/// The texture map, 1/Z plane and Lambert factor of a (non-degenerate) triangle. In front of the
/// near plane, from its pixels: `1/Z`, `s/Z` and `t/Z` are affine in the pixel (module docs), each
/// the plane through its values at the three projected vertices. A triangle cut by the near plane
/// has no pixels for every vertex: with `B = [P0 P1 P2]`, the barycentric coordinates of the point
/// seen at pixel `p` are `λ = Z·B⁻¹K⁻¹p`, so its texture coordinate is `Z·(T·B⁻¹K⁻¹)p` with `T`
/// the 2×3 matrix of the vertices' texture coordinates, and `Σλ = 1` gives `1/Z = (1ᵀB⁻¹K⁻¹)p`.
#[inline(always)]
fn shading_setup<const V3: bool>(
    camera: &Camera,
    points: impl Fn() -> [Vec3; 3],
    t: [[f64; 2]; 3],
    pix: [[f64; 3]; 3],
    light: Option<(Vec3, f64)>,
) -> Setup {
    // The camera-frame vertices, read only where needed (a light, a clipped triangle).
    let shade = light.map_or(1.0, |(l, ambient)| {
        let p = points();
        ambient + (1.0 - ambient) * (p[1] - p[0]).cross(&(p[2] - p[0])).normalize().dot(&l).abs()
    });
    if !(pix[0][0].is_nan() || pix[1][0].is_nan() || pix[2][0].is_nan()) {
        #[cfg(target_arch = "x86_64")]
        if V3 {
            // SAFETY: `V3` code runs only in `band_v3`, where AVX2 was detected.
            return unsafe { planes_v3(t, pix, shade) };
        }
        // The planes through (u, v, value) of the three vertices, sharing one determinant, for
        // 1/Z, s/Z and t/Z side by side (lanes of one SIMD register each: 2 divisions, not 6).
        let (du, dv) = ([pix[1][0] - pix[0][0], pix[2][0] - pix[0][0]], [pix[1][1] - pix[0][1], pix[2][1] - pix[0][1]]);
        let det = du[0] * dv[1] - du[1] * dv[0];
        let w = [pix[0][2], pix[1][2], pix[2][2]];
        let f = [
            [w[0], t[0][0] * w[0], t[0][1] * w[0], 0.0],
            [w[1], t[1][0] * w[1], t[1][1] * w[1], 0.0],
            [w[2], t[2][0] * w[2], t[2][1] * w[2], 0.0],
        ];
        let (mut a, mut b, mut c) = ([0.0; 4], [0.0; 4], [0.0; 4]);
        for k in 0..4 {
            let (d1, d2) = (f[1][k] - f[0][k], f[2][k] - f[0][k]);
            (a[k], b[k]) = ((d1 * dv[1] - d2 * dv[0]) / det, (du[0] * d2 - du[1] * d1) / det);
            c[k] = f[0][k] - a[k] * pix[0][0] - b[k] * pix[0][1];
        }
        c[3] = f64::from(shade as f32);
        return Setup { a, b, c };
    }
    // Rows of B⁻¹ = (P1×P2, P2×P0, P0×P1) / det B.
    let p = points();
    let rows = [p[1].cross(&p[2]), p[2].cross(&p[0]), p[0].cross(&p[1])];
    let det = p[0].dot(&rows[0]);
    let ki = camera.k_inv();
    // wᵀB⁻¹K⁻¹ for per-vertex weights w.
    let map = |w: [f64; 3]| {
        let row = ((w[0] * rows[0] + w[1] * rows[1] + w[2] * rows[2]) / det).transpose() * ki;
        [row[0], row[1], row[2]]
    };
    let [q, gs, gt] = [map([1.0; 3]), map([t[0][0], t[1][0], t[2][0]]), map([t[0][1], t[1][1], t[2][1]])];
    Setup { a: [q[0], gs[0], gt[0], 0.0], b: [q[1], gs[1], gt[1], 0.0], c: [q[2], gs[2], gt[2], f64::from(shade as f32)] }
}

/// Z-tests the pixels of rows `rows` (of a `w`-pixel-wide view; `nearest` holds those rows) whose
/// centres the convex `polygon` (a triangle, or one clipped at `Z = near` to 3 or 4 vertices)
/// covers, marking each it wins with `index`. `plane` (the 1/Z plane, `None` when degenerate) is
/// asked for only when some pixel centre is in the bounding box.
#[inline(always)]
fn cover<const N: usize, const V3: bool>(
    w: usize,
    rows: &Range<usize>,
    polygon: &[[f64; 2]; N],
    plane: impl FnOnce() -> Option<[f64; 3]>,
    index: u32,
    nearest: &mut [u64],
) {
    let (mut x_lo, mut x_hi, mut y_lo, mut y_hi) = (polygon[0][0], polygon[0][0], polygon[0][1], polygon[0][1]);
    for v in &polygon[1..] {
        (x_lo, x_hi, y_lo, y_hi) = (min(x_lo, v[0]), max(x_hi, v[0]), min(y_lo, v[1]), max(y_hi, v[1]));
    }
    // The pixel centres inside the bounding box, in this band's rows.
    let (top, bottom) = (rows.start as f64, (rows.end - 1) as f64);
    if !(x_hi >= 0.0 && y_hi >= top && x_lo <= (w - 1) as f64 && y_lo <= bottom) {
        return;
    }
    let (x0, x1) = (first_at_or_above(x_lo), min(x_hi, (w - 1) as f64) as i32 as usize);
    let (y0, y1) = (first_at_or_above(max(y_lo, top)), min(y_hi, bottom) as i32 as usize);
    if x0 > x1 || y0 > y1 {
        return;
    }
    let next = |i: usize| if i + 1 == N { 0 } else { i + 1 };
    let mut area = 0.0;
    for i in 0..N {
        let (a, b) = (polygon[i], polygon[next(i)]);
        area += a[0] * b[1] - a[1] * b[0];
    }
    if area == 0.0 {
        return;
    }
    // Edge i: E(x, y) = A·x + B·y + C > 0 inside (counter-clockwise in the area's sign); a pixel
    // centre on an edge counts for top-left edges only, so two triangles sharing it do not both:
    // the test is E ≥ 0 there and E ≥ the least positive f64 (E > 0) elsewhere, one comparison.
    // Filled by loops: `std::array::from_fn` compiled to an out-of-line call here.
    let sign = if area > 0.0 { 1.0 } else { -1.0 };
    let mut edges = [([0.0; 3], 0.0); N];
    for (i, edge) in edges.iter_mut().enumerate() {
        let (a, b) = (polygon[i], polygon[next(i)]);
        let (dx, dy) = (sign * (b[0] - a[0]), sign * (b[1] - a[1]));
        let top_left = (dy > 0.0) | ((dy == 0.0) & (dx < 0.0));
        *edge = ([-dy, dx, dy * a[0] - dx * a[1]], if top_left { 0.0 } else { f64::from_bits(1) });
    }
    if x1 - x0 <= 1 && y1 - y0 <= 1 {
        // A box of at most 2×2 pixel centres (most triangles of a fine mesh): one step of four
        // lanes, the same products as the loop below. Lanes past `x1` or `y1` are outside: their
        // max with 0 leaves `nearest` (padded past the band's last row) as it was.
        let (fx0, fy0) = (f64::from(x0 as i32), f64::from(y0 as i32));
        let (fx1, fy1) = (f64::from(x1 as i32), f64::from(y1 as i32));
        let i = (y0 - rows.start) * w + x0;
        #[cfg(target_arch = "x86_64")]
        if V3 {
            // SAFETY: `V3` code runs only in `band_v3`, where AVX2 was detected.
            return unsafe { quad_v3(&edges, [fx0, fy0, fx1, fy1], plane, index, &mut nearest[i..i + w + 2], w) };
        }
        let (fx, fy) = ([fx0, fx0 + 1.0, fx0, fx0 + 1.0], [fy0, fy0, fy0 + 1.0, fy0 + 1.0]);
        // All lanes' tests as comparisons of f64 lanes (bitwise `&`: no branches), one SIMD
        // register each.
        let mut inside = [false; 4];
        for l in 0..4 {
            inside[l] = (fx[l] <= fx1) & (fy[l] <= fy1);
        }
        for (e, bound) in &edges {
            for l in 0..4 {
                inside[l] &= e[0] * fx[l] + (e[1] * fy[l] + e[2]) >= *bound;
            }
        }
        if inside == [false; 4] {
            return; // no plane asked for
        }
        let Some(q) = plane() else { return };
        let mut old = [0; 4];
        (old[0], old[1], old[2], old[3]) = (nearest[i], nearest[i + 1], nearest[i + w], nearest[i + w + 1]);
        let mut new = [0; 4];
        for l in 0..4 {
            let inv_z = q[0] * fx[l] + (q[1] * fy[l] + q[2]);
            // The packed values have their top bit clear (positive f32 bits): signed max = unsigned.
            let packed = (u64::from((inv_z as f32).to_bits()) << 32 | u64::from(index)) as i64;
            new[l] = (old[l] as i64).max(if inside[l] & (inv_z > 0.0) { packed } else { 0 }) as u64;
        }
        (nearest[i], nearest[i + 1], nearest[i + w], nearest[i + w + 1]) = (new[0], new[1], new[2], new[3]);
        return;
    }
    let Some(q) = plane() else { return };
    for y in y0..=y1 {
        let fy = f64::from(y as i32);
        let row = (y - rows.start) * w;
        // Per row, each edge's B·y + C once (the same products as a direct evaluation: exact ties stay exact).
        let mut row_terms = [0.0; N];
        for (t, (e, _)) in row_terms.iter_mut().zip(&edges) {
            *t = e[1] * fy + e[2];
        }
        let q_row = q[1] * fy + q[2];
        for x in x0..=x1 {
            let fx = f64::from(x as i32);
            let mut inside = true;
            for k in 0..N {
                let v = edges[k].0[0] * fx + row_terms[k];
                inside &= v >= edges[k].1;
            }
            let inv_z = q[0] * fx + q_row;
            // Nearest wins (at equal f32 1/Z the later triangle): `nearest` packs (1/Z, index).
            // Branch-free: in a small triangle's box, inside or not is a coin toss to a predictor.
            let packed = u64::from((inv_z as f32).to_bits()) << 32 | u64::from(index);
            let i = row + x;
            nearest[i] = nearest[i].max(if inside && inv_z > 0.0 { packed } else { 0 });
        }
    }
}

/// [`cover`] of an unclipped triangle in AVX2 intrinsics, its box, area and edges computed for
/// the three vertices or edges side by side: the same IEEE operations in the same order as
/// `cover`'s scalar code, so the same bits. `false`, with nothing done, for a box of more than
/// 4×8 pixel centres (rare in a fine mesh; [`cover`] draws it).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[inline]
fn cover3_v3(
    w: usize,
    rows: &Range<usize>,
    p: &[[f64; 2]; 3],
    plane: impl FnOnce() -> Option<[f64; 3]>,
    index: u32,
    nearest: &mut [u64],
) -> bool {
    use std::arch::x86_64::*;
    let lanes = |v: __m256d| -> [f64; 4] {
        // SAFETY: a __m256d is four f64.
        unsafe { std::mem::transmute(v) }
    };
    // (x, y) of the vertices: the box as in `cover` (`min(a, b)` is MINPD(b, a)).
    let (a, b, c) = (_mm_setr_pd(p[0][0], p[0][1]), _mm_setr_pd(p[1][0], p[1][1]), _mm_setr_pd(p[2][0], p[2][1]));
    let (lo, hi) = (_mm_min_pd(c, _mm_min_pd(b, a)), _mm_max_pd(c, _mm_max_pd(b, a)));
    let (top, bottom, right) = (rows.start as f64, (rows.end - 1) as f64, (w - 1) as f64);
    let seen = _mm_and_pd(_mm_cmp_pd::<_CMP_GE_OQ>(hi, _mm_setr_pd(0.0, top)), _mm_cmp_pd::<_CMP_LE_OQ>(lo, _mm_setr_pd(right, bottom)));
    if _mm_movemask_pd(seen) != 3 {
        return true;
    }
    // The first and last pixel centres in the box and this band (`first_at_or_above` is the
    // ceiling of a value ≥ 0 here; the last, ≥ 0, truncates as `as i32` does).
    let first = _mm_ceil_pd(_mm_max_pd(lo, _mm_setr_pd(0.0, top)));
    let last = _mm_round_pd::<{ _MM_FROUND_TO_ZERO | _MM_FROUND_NO_EXC }>(_mm_min_pd(hi, _mm_setr_pd(right, bottom)));
    if _mm_movemask_pd(_mm_cmp_pd::<_CMP_GT_OQ>(first, last)) != 0 {
        return true;
    }
    let span = _mm_sub_pd(last, first);
    let quad = _mm_movemask_pd(_mm_cmp_pd::<_CMP_GT_OQ>(span, _mm_set1_pd(1.0))) == 0;
    if !quad && _mm_movemask_pd(_mm_cmp_pd::<_CMP_GT_OQ>(span, _mm_setr_pd(3.0, 7.0))) != 0 {
        return false;
    }
    // Edge k from vertex k to vertex k + 1 (lane 3 repeats edge 0).
    let xs = _mm256_setr_pd(p[0][0], p[1][0], p[2][0], p[0][0]);
    let ys = _mm256_setr_pd(p[0][1], p[1][1], p[2][1], p[0][1]);
    let (xn, yn) = (_mm256_permute4x64_pd::<0b01_00_10_01>(xs), _mm256_permute4x64_pd::<0b01_00_10_01>(ys));
    let t = lanes(_mm256_sub_pd(_mm256_mul_pd(xs, yn), _mm256_mul_pd(ys, xn)));
    let area = 0.0 + t[0] + t[1] + t[2];
    if area == 0.0 {
        return true;
    }
    let sign = _mm256_set1_pd(if area > 0.0 { 1.0 } else { -1.0 });
    let (dx, dy) = (_mm256_mul_pd(sign, _mm256_sub_pd(xn, xs)), _mm256_mul_pd(sign, _mm256_sub_pd(yn, ys)));
    let zero = _mm256_setzero_pd();
    let top_left = _mm256_or_pd(
        _mm256_cmp_pd::<_CMP_GT_OQ>(dy, zero),
        _mm256_and_pd(_mm256_cmp_pd::<_CMP_EQ_OQ>(dy, zero), _mm256_cmp_pd::<_CMP_LT_OQ>(dx, zero)),
    );
    let ea = lanes(_mm256_xor_pd(dy, _mm256_set1_pd(-0.0)));
    let (eb, ec) = (lanes(dx), lanes(_mm256_sub_pd(_mm256_mul_pd(dy, xs), _mm256_mul_pd(dx, ys))));
    let bound = lanes(_mm256_andnot_pd(top_left, _mm256_set1_pd(f64::from_bits(1))));
    let edges = [([ea[0], eb[0], ec[0]], bound[0]), ([ea[1], eb[1], ec[1]], bound[1]), ([ea[2], eb[2], ec[2]], bound[2])];
    let [fx0, fy0]: [f64; 2] = {
        // SAFETY: a __m128d is two f64.
        unsafe { std::mem::transmute(first) }
    };
    let [fx1, fy1]: [f64; 2] = {
        // SAFETY: as above.
        unsafe { std::mem::transmute(last) }
    };
    // The integers exactly, in one conversion (a saturating `as usize` per value costs several).
    let ints = _mm_cvttpd_epi32(first);
    let (x0, y0) = (_mm_cvtsi128_si32(ints) as usize, _mm_extract_epi32::<1>(ints) as usize);
    let i = (y0 - rows.start) * w + x0;
    if quad {
        quad_v3(&edges, [fx0, fy0, fx1, fy1], plane, index, &mut nearest[i..i + w + 2], w);
        return true;
    }
    // A box up to 4 centres wide and 8 high: a step of four lanes per row, as `cover`'s loop
    // (the same products), its 1/Z plane asked for at the first row with a covered centre.
    let fx = _mm256_add_pd(_mm256_set1_pd(fx0), _mm256_setr_pd(0.0, 1.0, 2.0, 3.0));
    let in_box = _mm256_cmp_pd::<_CMP_LE_OQ>(fx, _mm256_set1_pd(fx1));
    let (mut plane, mut q) = (Some(plane), [0.0; 3]);
    let y1 = fy1 as i32 as usize;
    for y in y0..=y1 {
        let fy = _mm256_set1_pd(f64::from(y as i32));
        let mut inside = in_box;
        for (e, bound) in &edges {
            let row = _mm256_add_pd(_mm256_mul_pd(_mm256_set1_pd(e[1]), fy), _mm256_set1_pd(e[2]));
            let v = _mm256_add_pd(_mm256_mul_pd(_mm256_set1_pd(e[0]), fx), row);
            inside = _mm256_and_pd(inside, _mm256_cmp_pd::<_CMP_GE_OQ>(v, _mm256_set1_pd(*bound)));
        }
        if _mm256_movemask_pd(inside) == 0 {
            continue;
        }
        if let Some(plane) = plane.take() {
            let Some(p) = plane() else { return true };
            q = p;
        }
        let row = _mm256_add_pd(_mm256_mul_pd(_mm256_set1_pd(q[1]), fy), _mm256_set1_pd(q[2]));
        let inv_z = _mm256_add_pd(_mm256_mul_pd(_mm256_set1_pd(q[0]), fx), row);
        let won = _mm256_castpd_si256(_mm256_and_pd(inside, _mm256_cmp_pd::<_CMP_GT_OQ>(inv_z, _mm256_setzero_pd())));
        let bits = _mm256_cvtepu32_epi64(_mm_castps_si128(_mm256_cvtpd_ps(inv_z)));
        let packed = _mm256_and_si256(_mm256_or_si256(_mm256_slli_epi64::<32>(bits), _mm256_set1_epi64x(i64::from(index))), won);
        let at = (y - rows.start) * w + x0;
        let block = &mut nearest[at..at + 4];
        let p = block.as_mut_ptr();
        // SAFETY: `block` holds the four pixels; unaligned load and store.
        unsafe {
            let old = _mm256_loadu_si256(p.cast());
            // Top bits clear (positive f32 bits): the signed comparison orders them as unsigned.
            _mm256_storeu_si256(p.cast(), _mm256_blendv_epi8(old, packed, _mm256_cmpgt_epi64(packed, old)));
        }
    }
    true
}

/// [`cover`]'s step over a box of at most 2×2 pixel centres in AVX2 intrinsics: the same IEEE
/// operations lane for lane as its portable code (products and sums in the same order, no fused
/// multiply-add, f64 to f32 rounded to nearest), so the same bits, in about a third of the
/// instructions the compiler makes of that code. `box_` is `(x0, y0, x1, y1)` of the centres;
/// `block` starts at pixel `(x0, y0)` and holds the next row's two pixels.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[inline]
fn quad_v3<const N: usize>(
    edges: &[([f64; 3], f64); N],
    box_: [f64; 4],
    plane: impl FnOnce() -> Option<[f64; 3]>,
    index: u32,
    block: &mut [u64],
    w: usize,
) {
    use std::arch::x86_64::*;
    let [fx0, fy0, fx1, fy1] = box_;
    let fx = _mm256_add_pd(_mm256_set1_pd(fx0), _mm256_setr_pd(0.0, 1.0, 0.0, 1.0));
    let fy = _mm256_add_pd(_mm256_set1_pd(fy0), _mm256_setr_pd(0.0, 0.0, 1.0, 1.0));
    let mut inside =
        _mm256_and_pd(_mm256_cmp_pd::<_CMP_LE_OQ>(fx, _mm256_set1_pd(fx1)), _mm256_cmp_pd::<_CMP_LE_OQ>(fy, _mm256_set1_pd(fy1)));
    for (e, bound) in edges {
        let row = _mm256_add_pd(_mm256_mul_pd(_mm256_set1_pd(e[1]), fy), _mm256_set1_pd(e[2]));
        let v = _mm256_add_pd(_mm256_mul_pd(_mm256_set1_pd(e[0]), fx), row);
        inside = _mm256_and_pd(inside, _mm256_cmp_pd::<_CMP_GE_OQ>(v, _mm256_set1_pd(*bound)));
    }
    if _mm256_movemask_pd(inside) == 0 {
        return; // no plane asked for
    }
    let Some(q) = plane() else { return };
    let row = _mm256_add_pd(_mm256_mul_pd(_mm256_set1_pd(q[1]), fy), _mm256_set1_pd(q[2]));
    let inv_z = _mm256_add_pd(_mm256_mul_pd(_mm256_set1_pd(q[0]), fx), row);
    let won = _mm256_castpd_si256(_mm256_and_pd(inside, _mm256_cmp_pd::<_CMP_GT_OQ>(inv_z, _mm256_setzero_pd())));
    let bits = _mm256_cvtepu32_epi64(_mm_castps_si128(_mm256_cvtpd_ps(inv_z)));
    let packed = _mm256_and_si256(_mm256_or_si256(_mm256_slli_epi64::<32>(bits), _mm256_set1_epi64x(i64::from(index))), won);
    assert!(block.len() >= w + 2);
    let p = block.as_mut_ptr();
    // SAFETY: `block` holds pixels 0, 1, w and w + 1 (asserted); unaligned loads and stores.
    unsafe {
        let old = _mm256_set_m128i(_mm_loadu_si128(p.add(w).cast()), _mm_loadu_si128(p.cast()));
        // Top bits clear (positive f32 bits): the signed comparison orders them as unsigned.
        let new = _mm256_blendv_epi8(old, packed, _mm256_cmpgt_epi64(packed, old));
        _mm_storeu_si128(p.cast(), _mm256_castsi256_si128(new));
        _mm_storeu_si128(p.add(w).cast(), _mm256_extracti128_si256::<1>(new));
    }
}

/// The part of triangle `p` with `Z ≥ near` (Sutherland–Hodgman against one plane): 0, 3 or 4
/// vertices written to `out`, their count returned.
#[inline(always)]
fn clip_near(p: [Vec3; 3], near: f64, out: &mut [Vec3; 4]) -> usize {
    let mut count = 0;
    for i in 0..3 {
        let (a, b) = (p[i], p[(i + 1) % 3]);
        let (a_in, b_in) = (a[2] >= near, b[2] >= near);
        if a_in {
            out[count] = a;
            count += 1;
        }
        if a_in != b_in {
            let s = (near - a[2]) / (b[2] - a[2]);
            out[count] = Vec3::new(a[0] + s * (b[0] - a[0]), a[1] + s * (b[1] - a[1]), near);
            count += 1;
        }
    }
    count
}
