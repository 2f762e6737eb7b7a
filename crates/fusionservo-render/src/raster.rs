//! The rasterizer: z-buffered triangles with perspective-correct texture coordinates and exact
//! metric depth.
//!
//! Each triangle, in camera coordinates `P0, P1, P2`, lies on the plane `nᵀX = d` with
//! `n = (P1 − P0) × (P2 − P0)`. The point it shows at pixel `p = (u, v, 1)` is `X = Z·K⁻¹p`, so
//! `1/Z = (K⁻ᵀn / d)ᵀ p` is affine in the pixel — the ray–plane intersection itself, evaluated
//! per pixel, not an interpolation — and its texture coordinate is `c + Z·G p` with `G` the
//! in-plane barycentric map composed with `K⁻¹`: perspective-correct by construction. Triangles
//! are clipped at `Z = near` before projection (Sutherland & Hodgman 1974), covered by the
//! pixel-centre rule with a top-left tie break, and z-tested in f64. Shading runs once per pixel
//! on the nearest triangle (a visibility buffer), so hidden surfaces cost no texture reads.

use fusionservo_core::se3::{check_rigid, inverse, rotation};
use fusionservo_core::{Mat4, Vec3};
use rayon::prelude::*;

use crate::camera::Camera;
use crate::error::RenderError;
use crate::mesh::MeshScene;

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

/// What the shading pass needs of a visible triangle.
struct Setup {
    /// `1/Z = q·(u, v, 1)`.
    q: [f64; 3],
    /// Texture coordinate `= c + Z·(g₀·p, g₁·p)`.
    g: [[f64; 3]; 2],
    c: [f64; 2],
    /// Lambert factor of the triangle (1 without a light).
    shade: f64,
    object: usize,
}

/// Renders the view of `scene` from camera pose `w_t_c` (OpenCV frame) into a new frame.
pub fn render(scene: &MeshScene, camera: &Camera, w_t_c: &Mat4) -> Result<Frame, RenderError> {
    let n = camera.width() * camera.height();
    let mut frame = Frame { rgb: vec![0; n * 3], depth: vec![0.0; n], mask: vec![0; n] };
    render_into(scene, camera, w_t_c, &mut frame.rgb, &mut frame.depth, &mut frame.mask)?;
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
        .try_for_each(|(((rgb, depth), mask), pose)| render_into(scene, camera, pose, rgb, depth, mask))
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

/// [`render`] into caller-owned buffers of one view.
pub fn render_into(
    scene: &MeshScene,
    camera: &Camera,
    w_t_c: &Mat4,
    rgb: &mut [u8],
    depth: &mut [f32],
    mask: &mut [u16],
) -> Result<(), RenderError> {
    check_pose(scene, w_t_c)?;
    let (w, h) = (camera.width(), camera.height());
    let mut zbuf = vec![f64::INFINITY; w * h];
    let mut visible = vec![u32::MAX; w * h];
    let mut setups: Vec<Setup> = Vec::new();
    let c_t_w = inverse(w_t_c);
    let mut camera_points: Vec<Vec3> = Vec::new();
    for (oi, object) in scene.objects().iter().enumerate() {
        let c_t_o = c_t_w * object.pose;
        let (r, t) = (c_t_o.fixed_view::<3, 3>(0, 0), c_t_o.fixed_view::<3, 1>(0, 3));
        camera_points.clear();
        camera_points.extend(object.mesh.positions().iter().map(|p| r * p + t));
        // The light's direction in camera coordinates, for the triangle normals computed there.
        let light = scene.light().map(|l| (rotation(&c_t_w) * l.direction_world, l.ambient));
        for tri in object.mesh.triangles() {
            let [p0, p1, p2] = tri.map(|i| camera_points[i as usize]);
            let [t0, t1, t2] = tri.map(|i| object.mesh.texcoords()[i as usize]);
            let Some(mut setup) = triangle_setup(camera, [p0, p1, p2], [t0, t1, t2], oi) else { continue };
            if let Some((l, ambient)) = light {
                let cos = (p1 - p0).cross(&(p2 - p0)).normalize().dot(&l).abs();
                setup.shade = ambient + (1.0 - ambient) * cos;
            }
            let index = setups.len() as u32;
            if cover(camera, scene.near(), [p0, p1, p2], &setup.q, index, &mut zbuf, &mut visible) {
                setups.push(setup);
            }
        }
    }
    let fill = scene.fill();
    for (i, &s) in visible.iter().enumerate() {
        if s == u32::MAX {
            rgb[i * 3..i * 3 + 3].copy_from_slice(&fill);
            depth[i] = f32::NAN;
            mask[i] = 0;
            continue;
        }
        let setup = &setups[s as usize];
        let object = &scene.objects()[setup.object];
        let p = [(i % w) as f64, (i / w) as f64, 1.0];
        let z = zbuf[i];
        let tx = setup.c[0] + z * dot(setup.g[0], p);
        let ty = setup.c[1] + z * dot(setup.g[1], p);
        let colour = object.mesh.texture().sample(tx, ty);
        for c in 0..3 {
            rgb[i * 3 + c] = (colour[c] * setup.shade).round().clamp(0.0, 255.0) as u8;
        }
        depth[i] = z as f32;
        mask[i] = object.id;
    }
    Ok(())
}

/// The per-pixel affine maps of a triangle (module docs), or `None` for a degenerate triangle
/// or one whose plane passes through the camera centre (seen edge-on).
fn triangle_setup(camera: &Camera, p: [Vec3; 3], t: [[f64; 2]; 3], object: usize) -> Option<Setup> {
    let (e1, e2) = (p[1] - p[0], p[2] - p[0]);
    let n = e1.cross(&e2);
    let d = n.dot(&p[0]);
    if !(n.norm() > 1e-12 * e1.norm() * e2.norm()) || d.abs() <= 1e-15 * n.norm() * p[0].norm() {
        return None;
    }
    let ki_t = camera.k_inv().transpose();
    let q = ki_t * n / d;
    // Dual basis of (e1, e2) in the triangle's plane: barycentric λ_i = m_i·(X − P0).
    let (a, b, c) = (e1.dot(&e1), e1.dot(&e2), e2.dot(&e2));
    let det = a * c - b * b;
    let (m1, m2) = ((c * e1 - b * e2) / det, (a * e2 - b * e1) / det);
    let mut g = [[0.0; 3]; 2];
    let mut cst = [0.0; 2];
    for k in 0..2 {
        // Row k of M = Δ1·m1ᵀ + Δ2·m2ᵀ, then G = M·K⁻¹ and c = t0 − M·P0.
        let m = (t[1][k] - t[0][k]) * m1 + (t[2][k] - t[0][k]) * m2;
        let gk = ki_t * m;
        g[k] = [gk[0], gk[1], gk[2]];
        cst[k] = t[0][k] - m.dot(&p[0]);
    }
    Some(Setup { q: [q[0], q[1], q[2]], g, c: cst, shade: 1.0, object })
}

/// Z-tests the pixels whose centres the triangle (clipped at `Z = near`) covers, marking each it
/// wins with `index`; returns whether it won any.
fn cover(
    camera: &Camera,
    near: f64,
    p: [Vec3; 3],
    q: &[f64; 3],
    index: u32,
    zbuf: &mut [f64],
    visible: &mut [u32],
) -> bool {
    let mut clipped = [Vec3::zeros(); 4];
    let count = clip_near(p, near, &mut clipped);
    if count < 3 {
        return false;
    }
    let mut poly = [[0.0; 2]; 4];
    for i in 0..count {
        poly[i] = camera.project(&clipped[i]);
    }
    let poly = &mut poly[..count];
    let area: f64 = (0..count).map(|i| {
        let (a, b) = (poly[i], poly[(i + 1) % count]);
        a[0] * b[1] - a[1] * b[0]
    }).sum();
    if !(area.abs() > 0.0) {
        return false;
    }
    if area < 0.0 {
        poly.reverse();
    }
    // Edge i: E(x, y) = A·x + B·y + C ≥ 0 inside; ties count on top-left edges only.
    let mut edges = [([0.0; 3], false); 4];
    for i in 0..count {
        let (a, b) = (poly[i], poly[(i + 1) % count]);
        let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
        edges[i] = ([-dy, dx, dy * a[0] - dx * a[1]], dy > 0.0 || (dy == 0.0 && dx < 0.0));
    }
    let edges = &edges[..count];
    let (w, h) = (camera.width(), camera.height());
    let lo = |k: usize| poly.iter().map(|v| v[k]).fold(f64::INFINITY, f64::min).ceil().max(0.0);
    let hi = |k: usize, side: usize| poly.iter().map(|v| v[k]).fold(f64::NEG_INFINITY, f64::max).floor().min((side - 1) as f64);
    let (x0, x1, y0, y1) = (lo(0), hi(0, w), lo(1), hi(1, h));
    if x0 > x1 || y0 > y1 {
        return false;
    }
    let mut won = false;
    for y in y0 as usize..=y1 as usize {
        let fy = y as f64;
        for x in x0 as usize..=x1 as usize {
            let fx = x as f64;
            let inside = edges.iter().all(|(e, top_left)| {
                let v = e[0] * fx + e[1] * fy + e[2];
                v > 0.0 || (v == 0.0 && *top_left)
            });
            if !inside {
                continue;
            }
            let inv_z = q[0] * fx + q[1] * fy + q[2];
            let z = 1.0 / inv_z;
            let i = y * w + x;
            if inv_z > 0.0 && z < zbuf[i] {
                zbuf[i] = z;
                visible[i] = index;
                won = true;
            }
        }
    }
    won
}

/// The part of triangle `p` with `Z ≥ near` (Sutherland–Hodgman against one plane): 0, 3 or 4
/// vertices written to `out`, their count returned.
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

fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
