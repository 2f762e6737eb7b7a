//! Textured triangle meshes and the scene of posed instances the rasterizer draws.

use std::collections::HashMap;
use std::sync::Arc;

use fusionservo_core::se3::{check_rigid, inverse};
use fusionservo_core::{Mat4, Vec3};
use glam::Vec4;

use crate::camera::MAX_SIDE;
use crate::error::RenderError;
use crate::scalar::{cell, max, min};

/// An RGB texture, `height × width × 3` bytes, sampled bilinearly with its edge texels repeated.
#[derive(Debug, Clone, PartialEq)]
pub struct Texture {
    rgb: Vec<u8>,
    width: usize,
    height: usize,
    /// The texels as RGB0 bytes in a `u32` (a quarter of f32 RGB0's cache footprint: a 741×500
    /// texture is 1.5 MB, not 6 MB) with one more column and row repeating the last ones, so
    /// that every bilinear sample reads a 2×2 block without edge branches.
    padded: Vec<u32>,
}

impl Texture {
    /// Checks that `rgb` holds `height·width·3` bytes of a non-empty image.
    pub fn new(rgb: Vec<u8>, width: usize, height: usize) -> Result<Texture, RenderError> {
        if width == 0 || height == 0 || width > MAX_SIDE || height > MAX_SIDE || rgb.len() != width * height * 3 {
            return Err(RenderError::InvalidMesh(format!(
                "texture must be H×W×3 RGB with 1 ≤ H, W ≤ {MAX_SIDE}: {} bytes for {width}×{height} (expected {})",
                rgb.len(),
                width * height * 3
            )));
        }
        let mut padded = Vec::with_capacity((width + 1) * (height + 1));
        let texel = |t: &[u8]| u32::from_le_bytes([t[0], t[1], t[2], 0]);
        for y in 0..=height {
            let row = &rgb[y.min(height - 1) * width * 3..][..width * 3];
            padded.extend(row.chunks_exact(3).map(texel));
            padded.push(texel(&row[(width - 1) * 3..]));
        }
        Ok(Texture { rgb, width, height, padded })
    }

    /// Texture width in texels.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Texture height in texels.
    pub fn height(&self) -> usize {
        self.height
    }

    /// The texels, row-major RGB.
    pub fn rgb(&self) -> &[u8] {
        &self.rgb
    }

    /// Bilinear sample at texel coordinates `(x, y)` (texel centres at integers), clamped to the
    /// texture's edge.
    #[inline(always)] // into the rasterizer's pixel loop, compiled for its instruction set
    pub fn sample(&self, x: f64, y: f64) -> Vec4 {
        let x = min(max(x, 0.0), (self.width - 1) as f64);
        let y = min(max(y, 0.0), (self.height - 1) as f64);
        let (x0, y0) = (cell(x), cell(y));
        let (fx, fy) = ((x - x0 as f64) as f32, (y - y0 as f64) as f32);
        let stride = self.width + 1;
        let i = y0 * stride + x0;
        let (top, bottom) = (&self.padded[i..i + 2], &self.padded[i + stride..i + stride + 2]);
        texel(top[0]).lerp(texel(top[1]), fx).lerp(texel(bottom[0]).lerp(texel(bottom[1]), fx), fy)
    }

    /// [`Texture::sample`] in AVX2 intrinsics: both coordinates in one register, each row's two
    /// texels widened and weighed in one, the same IEEE operations as `sample` (glam's
    /// `a·(1 − s) + b·s`), so the same bits.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    #[inline]
    pub(crate) fn sample_v3(&self, x: f64, y: f64) -> Vec4 {
        use std::arch::x86_64::*;
        // `min(max(v, 0), last)` as in `sample`: MAXPD(0, v), then MINPD(last, ·).
        let last = _mm_setr_pd((self.width - 1) as f64, (self.height - 1) as f64);
        let v = _mm_min_pd(last, _mm_max_pd(_mm_setzero_pd(), _mm_setr_pd(x, y)));
        // `cell`: v − ½ rounded by the 1.5·2⁵² add; the integer's low bits, and itself as f64.
        let magic = _mm_set1_pd(6_755_399_441_055_744.0);
        let rounded = _mm_add_pd(_mm_sub_pd(v, _mm_set1_pd(0.5)), magic);
        let cells = _mm_castpd_si128(rounded);
        let low = |bits: i64| (bits as u64 & 0xffff_ffff) as usize;
        let (x0, y0) = (low(_mm_cvtsi128_si64(cells)), low(_mm_extract_epi64::<1>(cells)));
        let f = _mm_cvtpd_ps(_mm_sub_pd(v, _mm_sub_pd(rounded, magic))); // (fx, fy, 0, 0), f32
        let stride = self.width + 1;
        let i = y0 * stride + x0;
        let (top, bottom) = (&self.padded[i..i + 2], &self.padded[i + stride..i + stride + 2]);
        let pair = |t: &[u32]| {
            let bytes = _mm_set_epi64x(0, (u64::from(t[1]) << 32 | u64::from(t[0])) as i64);
            _mm256_cvtepi32_ps(_mm256_cvtepu8_epi32(bytes))
        };
        let (fx, fy) = (_mm_permute_ps::<0b00_00_00_00>(f), _mm_permute_ps::<0b01_01_01_01>(f));
        let one = _mm_set1_ps(1.0);
        // (1 − fx, fx) per lane half: texel 0 × (1 − fx) + texel 1 × fx.
        let wx = _mm256_set_m128(fx, _mm_sub_ps(one, fx));
        let row = |t: &[u32]| {
            let p = _mm256_mul_ps(pair(t), wx);
            _mm_add_ps(_mm256_castps256_ps128(p), _mm256_extractf128_ps::<1>(p))
        };
        let (t, b) = (row(top), row(bottom));
        Vec4::from(_mm_add_ps(_mm_mul_ps(t, _mm_sub_ps(one, fy)), _mm_mul_ps(b, fy)))
    }
}

/// An RGB0 texel's bytes as f32 (exact: the same values as texels stored as f32), in four SSE2
/// instructions where the compiler makes a conversion and an insertion of each channel.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
fn texel(t: u32) -> Vec4 {
    use std::arch::x86_64::{_mm_cvtepi32_ps, _mm_cvtsi32_si128, _mm_setzero_si128, _mm_unpacklo_epi16, _mm_unpacklo_epi8};
    // SAFETY: SSE2 is part of x86-64, so every x86-64 CPU has these instructions.
    unsafe {
        let zero = _mm_setzero_si128();
        let words = _mm_unpacklo_epi8(_mm_cvtsi32_si128(t as i32), zero);
        Vec4::from(_mm_cvtepi32_ps(_mm_unpacklo_epi16(words, zero)))
    }
}

/// An RGB0 texel's bytes as f32.
#[cfg(not(target_arch = "x86_64"))]
#[inline(always)]
fn texel(t: u32) -> Vec4 {
    let b = t.to_le_bytes();
    Vec4::new(f32::from(b[0]), f32::from(b[1]), f32::from(b[2]), 0.0)
}

/// A triangle mesh in its own frame: vertex positions (metres), per-vertex texture coordinates
/// (texel units, centre of the top-left texel at `(0, 0)`) and one texture.
#[derive(Debug, Clone, PartialEq)]
pub struct Mesh {
    positions: Vec<Vec3>,
    texcoords: Vec<[f64; 2]>,
    triangles: Vec<[u32; 3]>,
    texture: Texture,
    closed: bool,
}

impl Mesh {
    /// Validates and builds a mesh: at least one vertex and one triangle, finite positions and
    /// texture coordinates (one per vertex), triangle indices in range and distinct, and no edge
    /// shared by more than two triangles (a non-manifold edge has no inside or outside).
    pub fn new(
        positions: Vec<Vec3>,
        texcoords: Vec<[f64; 2]>,
        triangles: Vec<[u32; 3]>,
        texture: Texture,
    ) -> Result<Mesh, RenderError> {
        let bad = |m: String| Err(RenderError::InvalidMesh(m));
        if positions.is_empty() || triangles.is_empty() {
            return bad(format!(
                "mesh must have ≥ 1 vertex and ≥ 1 triangle, got {} vertices and {} triangles",
                positions.len(),
                triangles.len()
            ));
        }
        if texcoords.len() != positions.len() {
            return bad(format!(
                "mesh needs one texture coordinate per vertex: {} for {} vertices",
                texcoords.len(),
                positions.len()
            ));
        }
        if let Some(i) = positions.iter().position(|p| !p.iter().all(|v| v.is_finite())) {
            return bad(format!("mesh vertex {i} is not finite: {:?}", positions[i]));
        }
        if let Some(i) = texcoords.iter().position(|p| !p.iter().all(|v| v.is_finite())) {
            return bad(format!("mesh texture coordinate {i} is not finite: {:?}", texcoords[i]));
        }
        let n = positions.len();
        for (t, tri) in triangles.iter().enumerate() {
            if tri.iter().any(|&i| i as usize >= n) {
                return bad(format!("mesh triangle {t} {tri:?} indexes past the {n} vertices"));
            }
            if tri[0] == tri[1] || tri[1] == tri[2] || tri[0] == tri[2] {
                return bad(format!("mesh triangle {t} {tri:?} repeats a vertex"));
            }
        }
        let closed = edge_use(&triangles, &welded(&positions))?;
        Ok(Mesh { positions, texcoords, triangles, texture, closed })
    }

    /// Vertex positions in the mesh frame, metres.
    pub fn positions(&self) -> &[Vec3] {
        &self.positions
    }

    /// Texture coordinates, texel units.
    pub fn texcoords(&self) -> &[[f64; 2]] {
        &self.texcoords
    }

    /// Triangles as vertex indices.
    pub fn triangles(&self) -> &[[u32; 3]] {
        &self.triangles
    }

    /// The texture.
    pub fn texture(&self) -> &Texture {
        &self.texture
    }

    /// Whether every edge is shared by exactly two triangles, vertices at one position counted as
    /// one (the mesh bounds a volume).
    pub fn is_closed(&self) -> bool {
        self.closed
    }

    /// Whether point `p` (mesh frame) lies inside a closed mesh: the parity of a ray's crossings
    /// (Möller & Trumbore 1997); always `false` for an open mesh.
    pub fn contains(&self, p: &Vec3) -> bool {
        if !self.closed {
            return false;
        }
        // A direction no axis-aligned face or edge is parallel to, so grazing hits are unlikely.
        let dir = Vec3::new(0.577_215_664_901_532_9, 0.362_880_0, 0.731_058_578_630_004_9);
        let crossings = self.triangles.iter().filter(|t| {
            let [a, b, c] = t.map(|i| self.positions[i as usize]);
            ray_hits_triangle(p, &dir, &a, &b, &c)
        });
        crossings.count() % 2 == 1
    }
}

/// Each vertex's index among the distinct positions: vertices repeated only to carry other
/// texture coordinates (a seam between a box's faces) count as one for the topology.
fn welded(positions: &[Vec3]) -> Vec<u32> {
    let mut first: HashMap<[u64; 3], u32> = HashMap::with_capacity(positions.len());
    // `+ 0.0` maps −0.0 to 0.0, so both zeros weld.
    let key = |p: &Vec3| [(p[0] + 0.0).to_bits(), (p[1] + 0.0).to_bits(), (p[2] + 0.0).to_bits()];
    positions.iter().enumerate().map(|(i, p)| *first.entry(key(p)).or_insert(i as u32)).collect()
}

/// `true` when every edge (between welded vertices) has exactly two triangles; an error when one
/// has more.
fn edge_use(triangles: &[[u32; 3]], weld: &[u32]) -> Result<bool, RenderError> {
    let mut uses: HashMap<(u32, u32), u32> = HashMap::with_capacity(triangles.len() * 3 / 2);
    for (t, tri) in triangles.iter().enumerate() {
        let tri = tri.map(|i| weld[i as usize]);
        for (a, b) in [(tri[0], tri[1]), (tri[1], tri[2]), (tri[2], tri[0])] {
            let count = uses.entry((a.min(b), a.max(b))).or_insert(0);
            *count += 1;
            if *count > 2 {
                return Err(RenderError::InvalidMesh(format!(
                    "mesh is non-manifold: edge ({}, {}) of triangle {t} is shared by more than two triangles",
                    a.min(b),
                    a.max(b)
                )));
            }
        }
    }
    Ok(uses.values().all(|&c| c == 2))
}

/// Whether the ray `origin + s·dir`, `s > 0`, crosses triangle `abc` (Möller & Trumbore 1997).
fn ray_hits_triangle(origin: &Vec3, dir: &Vec3, a: &Vec3, b: &Vec3, c: &Vec3) -> bool {
    let (e1, e2) = (b - a, c - a);
    let h = dir.cross(&e2);
    let det = e1.dot(&h);
    if det.abs() < 1e-300 {
        return false;
    }
    let s = origin - a;
    let u = s.dot(&h) / det;
    if !(0.0..=1.0).contains(&u) {
        return false;
    }
    let q = s.cross(&e1);
    let v = dir.dot(&q) / det;
    v >= 0.0 && u + v <= 1.0 && e2.dot(&q) / det > 0.0
}

/// One instance of a mesh in the world: its pose `wTo` and its instance id (≥ 1) in the mask.
#[derive(Debug, Clone, PartialEq)]
pub struct SceneObject {
    /// The mesh, shared between instances.
    pub mesh: Arc<Mesh>,
    /// Pose `wTo` of the mesh frame in the world.
    pub pose: Mat4,
    /// Instance id written to the mask where this object is the nearest surface.
    pub id: u16,
}

/// Lambert shading by a directional light fixed in the world: each triangle's colour is scaled
/// by `ambient + (1 − ambient)·|n·l|` (two-sided, so a mesh's winding does not matter).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Light {
    /// Unit direction towards the light, world frame.
    pub direction_world: Vec3,
    /// Share of the light that reaches every surface, in `[0, 1]`.
    pub ambient: f64,
}

/// Posed meshes, the colour of pixels that see none of them, the near clipping distance and an
/// optional light.
#[derive(Debug, Clone, PartialEq)]
pub struct MeshScene {
    objects: Vec<SceneObject>,
    fill: [u8; 3],
    near: f64,
    light: Option<Light>,
}

impl MeshScene {
    /// Validates and builds a scene: ≥ 1 object, rigid poses, distinct ids ≥ 1, `near > 0`
    /// finite, and a light with a unit direction and `ambient ∈ [0, 1]`.
    pub fn new(objects: Vec<SceneObject>, fill: [u8; 3], near: f64, light: Option<Light>) -> Result<MeshScene, RenderError> {
        let bad = |m: String| Err(RenderError::InvalidMesh(m));
        if objects.is_empty() {
            return bad("a mesh scene needs at least one object, got none".into());
        }
        for (i, o) in objects.iter().enumerate() {
            if o.id == 0 {
                return bad(format!("object {i} has id 0; ids are ≥ 1 (0 marks the background in the mask)"));
            }
            if let Some(j) = objects[..i].iter().position(|p| p.id == o.id) {
                return bad(format!("objects {j} and {i} share the id {}; each instance needs its own", o.id));
            }
            check_rigid(&o.pose).map_err(|e| RenderError::InvalidMesh(format!("object {i}'s pose wTo: {e}")))?;
        }
        if !(near.is_finite() && near > 0.0) {
            return bad(format!("near must be a finite distance > 0 m, got {near}"));
        }
        if let Some(l) = light {
            let unit = (l.direction_world.norm() - 1.0).abs() < 1e-9;
            if !unit || !(0.0..=1.0).contains(&l.ambient) {
                return bad(format!(
                    "light needs a unit direction and ambient in [0, 1], got |direction| = {} and ambient = {}",
                    l.direction_world.norm(),
                    l.ambient
                ));
            }
        }
        Ok(MeshScene { objects, fill, near, light })
    }

    /// The posed meshes.
    pub fn objects(&self) -> &[SceneObject] {
        &self.objects
    }

    /// Colour of pixels that see no object.
    pub fn fill(&self) -> [u8; 3] {
        self.fill
    }

    /// Near clipping distance, metres: surfaces closer to the camera plane are cut away.
    pub fn near(&self) -> f64 {
        self.near
    }

    /// The light, if the scene is shaded.
    pub fn light(&self) -> Option<Light> {
        self.light
    }

    /// The id of a closed object whose volume contains the camera centre of `w_t_c`, if any.
    pub fn object_containing(&self, w_t_c: &Mat4) -> Option<u16> {
        self.objects.iter().find_map(|o| {
            let c = inverse(&o.pose) * w_t_c.column(3);
            o.mesh.contains(&c.xyz()).then_some(o.id)
        })
    }
}
