//! The rasterizer against independent references: the homography renderer, analytic ray–plane
//! depth, a box's analytic projection, z-order, determinism and bad input.

use std::sync::Arc;

use fusionservo_core::se3::{from_parts, inverse, pose_to_matrix};
use fusionservo_core::{Mat3, Mat4, Vec3, Vec6};
use fusionservo_render::mesh::Light;
use fusionservo_render::raster::{render_batch, render_into};
use fusionservo_render::{render, Camera, Frame, Mesh, MeshScene, RenderError, SceneObject, Texture};
use fusionservo_vision::planar_scene::PlanarScene;
use proptest::prelude::*;

const W: usize = 96;
const H: usize = 80;
const FILL: [u8; 3] = [7, 200, 31];

fn k() -> Mat3 {
    Mat3::new(110.0, 0.0, 47.5, 0.0, 112.0, 39.0, 0.0, 0.0, 1.0)
}

fn camera() -> Camera {
    Camera::new(k(), W, H).unwrap()
}

/// A smooth RGB pattern (band-limited, so sub-pixel rounding differences stay small).
fn pattern(w: usize, h: usize) -> Vec<u8> {
    let mut rgb = Vec::with_capacity(w * h * 3);
    for y in 0..h {
        for x in 0..w {
            let (fx, fy) = (x as f64, y as f64);
            rgb.push((127.5 + 120.0 * (fx * 0.21 + fy * 0.07).sin()) as u8);
            rgb.push((127.5 + 120.0 * (fy * 0.17 - fx * 0.05).cos()) as u8);
            rgb.push((127.5 + 120.0 * ((fx + fy) * 0.11).sin()) as u8);
        }
    }
    rgb
}

/// The reference camera 0.75 m above the plane z = 0, looking down (OpenCV frame: z towards −z_w).
fn reference_pose() -> Mat4 {
    let r = Mat3::new(1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0);
    from_parts(&r, &Vec3::new(0.02, -0.01, 0.75))
}

fn plane() -> (Vec3, f64) {
    (Vec3::new(0.0, 0.0, 1.0), 0.0)
}

/// World point the reference camera sees at pixel `(u, v)` on the plane.
fn back_project(u: f64, v: f64) -> Vec3 {
    let (n_w, d_w) = plane();
    let t = reference_pose();
    let (r, c) = (t.fixed_view::<3, 3>(0, 0).into_owned(), t.fixed_view::<3, 1>(0, 3).into_owned());
    let (n_c, d_c) = (r.transpose() * n_w, d_w - n_w.dot(&c));
    let ray = k().try_inverse().unwrap() * Vec3::new(u, v, 1.0);
    r * (ray * (d_c / n_c.dot(&ray))) + c
}

/// The reference image as a two-triangle mesh spanning its texel centres.
fn plane_mesh(rgb: Vec<u8>) -> Mesh {
    let corners = [(0.0, 0.0), ((W - 1) as f64, 0.0), ((W - 1) as f64, (H - 1) as f64), (0.0, (H - 1) as f64)];
    Mesh::new(
        corners.iter().map(|&(u, v)| back_project(u, v)).collect(),
        corners.iter().map(|&(u, v)| [u, v]).collect(),
        vec![[0, 1, 2], [0, 2, 3]],
        Texture::new(rgb, W, H).unwrap(),
    )
    .unwrap()
}

fn single(mesh: Mesh) -> MeshScene {
    MeshScene::new(vec![SceneObject { mesh: Arc::new(mesh), pose: Mat4::identity(), id: 1 }], FILL, 1e-3, None).unwrap()
}

/// Bit-identical frames (NaN depths compare equal).
fn same(a: &Frame, b: &Frame) -> bool {
    a.rgb == b.rgb && a.mask == b.mask && a.depth.iter().map(|d| d.to_bits()).eq(b.depth.iter().map(|d| d.to_bits()))
}

fn near_pose(p: [f64; 6]) -> Mat4 {
    reference_pose() * pose_to_matrix(&Vec6::from_row_slice(&p))
}

/// PSNR over the pixels the mesh covers, a one-pixel band at its silhouette left out.
fn psnr_inside(a: &[u8], b: &[u8], mask: &[u16]) -> f64 {
    let inner = |i: usize| {
        let (x, y) = (i % W, i / W);
        x > 0 && y > 0 && x + 1 < W && y + 1 < H && [i - 1, i + 1, i - W, i + W, i].iter().all(|&j| mask[j] != 0)
    };
    let (mut se, mut n) = (0.0, 0usize);
    for i in (0..W * H).filter(|&i| inner(i)) {
        for c in 0..3 {
            se += (f64::from(a[i * 3 + c]) - f64::from(b[i * 3 + c])).powi(2);
        }
        n += 3;
    }
    assert!(n > 300 * 3, "too few pixels compared: {}", n / 3);
    if se == 0.0 { f64::INFINITY } else { 10.0 * (255.0f64.powi(2) / (se / n as f64)).log10() }
}

fn planar_vs_mesh(p: [f64; 6]) -> (f64, f64) {
    let rgb = pattern(W, H);
    let (n_w, d_w) = plane();
    let planar = PlanarScene::new(rgb.clone(), W, H, k(), reference_pose(), n_w, d_w, FILL).unwrap();
    let pose = near_pose(p);
    let mut warped = vec![0u8; W * H * 3];
    planar.render(&pose, &mut warped).unwrap();
    let frame = render(&single(plane_mesh(rgb)), &camera(), &pose).unwrap();
    // Depth against the ray–plane intersection in the camera frame.
    let c_t_w = inverse(&pose);
    let (r, t) = (c_t_w.fixed_view::<3, 3>(0, 0).into_owned(), c_t_w.fixed_view::<3, 1>(0, 3).into_owned());
    let (n_c, d_c) = (r * n_w, d_w + (r * n_w).dot(&t));
    let k_inv = k().try_inverse().unwrap();
    let mut worst = 0.0f64;
    for i in (0..W * H).filter(|&i| frame.mask[i] != 0) {
        let ray = k_inv * Vec3::new((i % W) as f64, (i / W) as f64, 1.0);
        let z = d_c / n_c.dot(&ray);
        worst = worst.max((f64::from(frame.depth[i]) - z).abs() / z);
    }
    (psnr_inside(&warped, &frame.rgb, &frame.mask), worst)
}

#[test]
fn a_plane_matches_the_homography_renderer_and_the_analytic_depth() {
    for p in [[0.0; 6], [0.01, -0.02, 0.05, 0.08, -0.06, 0.3], [-0.03, 0.01, -0.1, -0.15, 0.1, -0.6]] {
        let (psnr, depth) = planar_vs_mesh(p);
        assert!(psnr >= 45.0, "PSNR {psnr:.1} dB at {p:?}");
        assert!(depth <= 1e-6, "relative depth error {depth:e} at {p:?}");
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(16))]
    #[test]
    fn any_nearby_view_of_the_plane_matches(
        t in prop::array::uniform3(-0.03f64..0.03), r in prop::array::uniform3(-0.2f64..0.2),
    ) {
        let (psnr, depth) = planar_vs_mesh([t[0], t[1], t[2], r[0], r[1], r[2]]);
        prop_assert!(psnr >= 45.0, "PSNR {psnr:.1} dB");
        prop_assert!(depth <= 1e-6, "relative depth error {depth:e}");
    }
}

/// An axis-aligned box of half-sides `half`, eight vertices, twelve outward triangles, closed.
fn box_mesh(half: [f64; 3]) -> Mesh {
    let positions: Vec<Vec3> = (0..8)
        .map(|i| Vec3::new(
            if i & 1 == 0 { -half[0] } else { half[0] },
            if i & 2 == 0 { -half[1] } else { half[1] },
            if i & 4 == 0 { -half[2] } else { half[2] },
        ))
        .collect();
    let quads = [[0, 2, 3, 1], [4, 5, 7, 6], [0, 1, 5, 4], [2, 6, 7, 3], [0, 4, 6, 2], [1, 3, 7, 5]];
    let triangles = quads.iter().flat_map(|q| [[q[0], q[1], q[2]], [q[0], q[2], q[3]]]).collect();
    Mesh::new(positions, vec![[0.0, 0.0]; 8], triangles, Texture::new(vec![200; 3], 1, 1).unwrap()).unwrap()
}

fn looking_along_z(at: Vec3) -> Mat4 {
    from_parts(&Mat3::identity(), &at)
}

#[test]
fn a_box_shows_its_analytic_silhouette_and_depth() {
    let mesh = box_mesh([0.1, 0.08, 0.05]);
    assert!(mesh.is_closed());
    let scene = single(mesh);
    // The camera 0.6 m in front of the box's −z face (at z = −0.05), looking along +z.
    let eye = Vec3::new(0.01, -0.02, -0.65);
    let frame = render(&scene, &camera(), &looking_along_z(eye)).unwrap();
    let front_z = 0.6;
    let (mut inside, mut checked) = (0, 0);
    for i in 0..W * H {
        let (u, v) = ((i % W) as f64, (i / W) as f64);
        // The front face projects to the rectangle K·[(±0.1 − eye_x, ±0.08 − eye_y, 0.6)].
        let x = ((u - 47.5) / 110.0) * front_z + eye[0];
        let y = ((v - 39.0) / 112.0) * front_z + eye[1];
        let margin = 1e-6;
        if x.abs() < 0.1 - margin && y.abs() < 0.08 - margin {
            assert_eq!(frame.mask[i], 1, "pixel ({u}, {v}) is inside the box's silhouette");
            assert!((f64::from(frame.depth[i]) - front_z).abs() <= 1e-6 * front_z, "depth {} at ({u}, {v})", frame.depth[i]);
            inside += 1;
        } else if x.abs() > 0.1 + margin || y.abs() > 0.08 + margin {
            assert_eq!(frame.mask[i], 0, "pixel ({u}, {v}) is outside the box's silhouette");
            assert!(frame.depth[i].is_nan());
            assert_eq!(&frame.rgb[i * 3..i * 3 + 3], &FILL);
        }
        checked += 1;
    }
    assert!(inside > 500 && checked == W * H, "{inside} pixels inside");
}

#[test]
fn the_nearer_object_wins_whatever_the_drawing_order() {
    let quad = |z: f64| {
        let p = [[-0.2, -0.2, z], [0.2, -0.2, z], [0.2, 0.2, z], [-0.2, 0.2, z]].map(|v| Vec3::new(v[0], v[1], v[2]));
        Arc::new(Mesh::new(p.to_vec(), vec![[0.0, 0.0]; 4], vec![[0, 1, 2], [0, 2, 3]], Texture::new(vec![9; 3], 1, 1).unwrap()).unwrap())
    };
    let far = SceneObject { mesh: quad(1.0), pose: looking_along_z(Vec3::new(0.1, 0.0, 0.0)), id: 3 };
    let near = SceneObject { mesh: quad(0.7), pose: Mat4::identity(), id: 5 };
    let at = Mat4::identity();
    let a = render(&MeshScene::new(vec![far.clone(), near.clone()], FILL, 1e-3, None).unwrap(), &camera(), &at).unwrap();
    let b = render(&MeshScene::new(vec![near, far], FILL, 1e-3, None).unwrap(), &camera(), &at).unwrap();
    assert!(same(&a, &b));
    let centre = 39 * W + 47;
    assert_eq!((a.mask[centre], a.depth[centre]), (5, 0.7));
    // Between the near quad's edge (u = 47.5 + 110·0.2/0.7 ≈ 78.9) and the far one's (47.5 + 110·0.3 = 80.5).
    let right = 39 * W + 80;
    assert_eq!((a.mask[right], a.depth[right]), (3, 1.0));
}

#[test]
fn frames_are_deterministic_and_a_batch_equals_single_views() {
    let scene = single(plane_mesh(pattern(W, H)));
    let poses: Vec<Mat4> = (0..5).map(|i| near_pose([0.004 * i as f64, 0.0, 0.01, 0.02, -0.01 * i as f64, 0.1])).collect();
    let n = W * H;
    let (mut rgb, mut depth, mut mask) = (vec![0u8; 5 * n * 3], vec![0f32; 5 * n], vec![0u16; 5 * n]);
    render_batch(&scene, &camera(), &poses, &mut rgb, &mut depth, &mut mask).unwrap();
    for (i, pose) in poses.iter().enumerate() {
        let f = render(&scene, &camera(), pose).unwrap();
        assert!(same(&f, &render(&scene, &camera(), pose).unwrap()), "view {i} differs between two runs");
        let batched = Frame { rgb: rgb[i * n * 3..(i + 1) * n * 3].to_vec(), depth: depth[i * n..(i + 1) * n].to_vec(),
                              mask: mask[i * n..(i + 1) * n].to_vec() };
        assert!(same(&f, &batched), "view {i} of the batch differs from the single view");
    }
}

/// The plane as a grid of triangles `side` px on a side, reaching past the image on every side,
/// its edges off the pixel centres (a centre on a shared edge may round to neither triangle).
fn fine_plane_mesh(rgb: Vec<u8>, side: f64) -> Mesh {
    let grid = |n: usize, start: f64| {
        (0..=((n as f64 + 4.0) / side).ceil() as usize).map(|i| start + side * i as f64).collect::<Vec<_>>()
    };
    let (us, vs) = (grid(W, -1.987), grid(H, -1.971));
    let (mut positions, mut texcoords, mut triangles) = (vec![], vec![], vec![]);
    for &v in &vs {
        for &u in &us {
            positions.push(back_project(u, v));
            texcoords.push([u, v]);
        }
    }
    let n = us.len() as u32;
    for j in 0..vs.len() as u32 - 1 {
        for i in 0..n - 1 {
            let a = j * n + i;
            triangles.extend([[a, a + 1, a + n], [a + 1, a + n + 1, a + n]]);
        }
    }
    Mesh::new(positions, texcoords, triangles, Texture::new(rgb, W, H).unwrap()).unwrap()
}

#[test]
fn small_triangles_tile_the_view_to_its_last_pixel_in_bands_and_in_a_batch() {
    // Triangles whose boxes hold at most 2×2 pixel centres take the rasterizer's one-step path,
    // up to 4×8 its four-lane rows, both reading and writing past the box: the last row and
    // column of each band included.
    for side in [1.5, 3.3] {
        small_triangles_tile_the_view(side);
    }
}

fn small_triangles_tile_the_view(side: f64) {
    let scene = single(fine_plane_mesh(pattern(W, H), side));
    let n = W * H;
    let (mut rgb, mut depth, mut mask) = (vec![0u8; 2 * n * 3], vec![0f32; 2 * n], vec![0u16; 2 * n]);
    let poses = [reference_pose(), reference_pose()];
    render_batch(&scene, &camera(), &poses, &mut rgb, &mut depth, &mut mask).unwrap();
    let f = render(&scene, &camera(), &reference_pose()).unwrap();
    assert!(f.mask.iter().all(|&m| m == 1), "{side} px: {} pixels uncovered", f.mask.iter().filter(|&&m| m != 1).count());
    let batched = Frame { rgb: rgb[..n * 3].to_vec(), depth: depth[..n].to_vec(), mask: mask[..n].to_vec() };
    assert!(same(&f, &batched), "{side} px: the banded view differs from the batched one");
    // The camera looks straight down from 0.75 m: every pixel's analytic depth is 0.75 m.
    for (i, d) in f.depth.iter().enumerate() {
        assert!(((d - 0.75) / 0.75).abs() <= 1e-6, "{side} px, pixel {i}: depth {d} against the analytic 0.75 m");
    }
}

#[test]
fn colour_alone_equals_the_full_frame_and_wrong_buffers_are_refused() {
    let scene = single(plane_mesh(pattern(W, H)));
    let pose = near_pose([0.003, -0.002, 0.01, 0.02, -0.01, 0.1]);
    let full = render(&scene, &camera(), &pose).unwrap();
    let mut rgb = vec![0u8; W * H * 3];
    render_into(&scene, &camera(), &pose, &mut rgb, None, None).unwrap();
    assert_eq!(rgb, full.rgb);
    let mut depth = vec![0f32; W * H];
    render_into(&scene, &camera(), &pose, &mut rgb, Some(&mut depth), None).unwrap();
    assert_eq!(depth.iter().map(|z| z.to_bits()).collect::<Vec<_>>(), full.depth.iter().map(|z| z.to_bits()).collect::<Vec<_>>());
    let mut short = vec![0f32; W * H - 1];
    let err = render_into(&scene, &camera(), &pose, &mut rgb, Some(&mut short), None).unwrap_err().to_string();
    assert!(err.contains(&format!("{} depths", W * H)), "{err}");
}

#[test]
fn a_surface_through_the_camera_plane_is_clipped_at_near() {
    // A floor that runs from behind the camera to far in front of it.
    let p = [[-1.0, 0.3, -1.0], [1.0, 0.3, -1.0], [1.0, 0.3, 5.0], [-1.0, 0.3, 5.0]].map(|v| Vec3::new(v[0], v[1], v[2]));
    let mesh = Mesh::new(p.to_vec(), vec![[0.0, 0.0]; 4], vec![[0, 1, 2], [0, 2, 3]], Texture::new(vec![90; 3], 1, 1).unwrap()).unwrap();
    let scene = MeshScene::new(vec![SceneObject { mesh: Arc::new(mesh), pose: Mat4::identity(), id: 1 }], FILL, 0.05, None).unwrap();
    let f = render(&scene, &camera(), &Mat4::identity()).unwrap();
    // Rows below the horizon (v > cy) see the floor, at Z = 0.3·fy/(v − cy) until the near or far end.
    for v in 40..H {
        let i = v * W + 47;
        let z = 0.3 * 112.0 / (v as f64 - 39.0);
        if z < 5.0 {
            assert_eq!(f.mask[i], 1, "row {v}");
            assert!((f64::from(f.depth[i]) - z).abs() <= 1e-6 * z && f.depth[i] >= 0.05);
        }
    }
    assert!((0..39 * W).all(|i| f.mask[i] == 0), "nothing above the horizon");
}

#[test]
fn shading_scales_by_the_cosine_to_the_light() {
    let light = |d: Vec3| Some(Light { direction_world: d.normalize(), ambient: 0.25 });
    let at = looking_along_z(Vec3::new(0.0, 0.0, -0.65));
    let lit = |l| {
        let scene = MeshScene::new(vec![SceneObject { mesh: Arc::new(box_mesh([0.1, 0.08, 0.05])), pose: Mat4::identity(), id: 1 }], FILL, 1e-3, l).unwrap();
        render(&scene, &camera(), &at).unwrap().rgb[(39 * W + 47) * 3]
    };
    assert_eq!(lit(None), 200);
    assert_eq!(lit(light(Vec3::new(0.0, 0.0, -1.0))), 200); // facing the light
    // At 60° the front face gets 0.25 + 0.75·cos 60° = 0.625 of its colour.
    assert_eq!(lit(light(Vec3::new(3f64.sqrt(), 0.0, -1.0))), 125);
}

#[test]
fn bad_input_is_refused_with_what_was_expected() {
    let tex = || Texture::new(vec![0; 3], 1, 1).unwrap();
    let v = |a: [f64; 3]| Vec3::new(a[0], a[1], a[2]);
    let tri = vec![v([0.0, 0.0, 1.0]), v([1.0, 0.0, 1.0]), v([0.0, 1.0, 1.0])];
    let msg = |e: RenderError| e.to_string();
    assert!(msg(Mesh::new(vec![], vec![], vec![], tex()).unwrap_err()).contains("≥ 1 vertex"));
    assert!(msg(Texture::new(vec![0; 5], 2, 1).unwrap_err()).contains("H×W×3"));
    let mut nan = tri.clone();
    nan[1][2] = f64::NAN;
    assert!(msg(Mesh::new(nan, vec![[0.0; 2]; 3], vec![[0, 1, 2]], tex()).unwrap_err()).contains("vertex 1 is not finite"));
    assert!(msg(Mesh::new(tri.clone(), vec![[0.0; 2]; 3], vec![[0, 1, 3]], tex()).unwrap_err()).contains("indexes past"));
    assert!(msg(Mesh::new(tri.clone(), vec![[0.0; 2]; 2], vec![[0, 1, 2]], tex()).unwrap_err()).contains("one texture coordinate per vertex"));
    let mut four = tri.clone();
    four.extend([v([1.0, 1.0, 1.0]), v([0.5, 0.5, 2.0])]);
    let fan = vec![[0, 1, 2], [0, 1, 3], [0, 1, 4]];
    assert!(msg(Mesh::new(four, vec![[0.0; 2]; 5], fan, tex()).unwrap_err()).contains("non-manifold"));
    assert!(msg(Camera::new(Mat3::new(1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 1.0, 1.0), 4, 4).unwrap_err()).contains("pinhole"));
    assert!(msg(Camera::new(k(), 0, 4).unwrap_err()).contains("image size"));
    let scene = single(box_mesh([0.1, 0.1, 0.1]));
    let err = render(&scene, &camera(), &looking_along_z(Vec3::new(0.01, 0.02, 0.03))).unwrap_err();
    assert!(msg(err).contains("inside the closed mesh of object 1"));
    let obj = |id| SceneObject { mesh: Arc::new(box_mesh([0.1; 3])), pose: Mat4::identity(), id };
    assert!(msg(MeshScene::new(vec![obj(0)], FILL, 1e-3, None).unwrap_err()).contains("id 0"));
    assert!(msg(MeshScene::new(vec![obj(2), obj(2)], FILL, 1e-3, None).unwrap_err()).contains("share the id 2"));
    assert!(msg(MeshScene::new(vec![obj(1)], FILL, 0.0, None).unwrap_err()).contains("near"));
}
