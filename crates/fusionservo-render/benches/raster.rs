//! One 227×227 frame of a 19,602-triangle textured height field that fills the view (issue 13's
//! speed case: ≥ 1,000 frames/s on 2 cores, i.e. ≤ 2 ms per frame and core).

use std::sync::Arc;

use criterion::{criterion_group, criterion_main, Criterion};
use fusionservo_core::se3::from_parts;
use fusionservo_core::{Mat3, Mat4, Vec3};
use fusionservo_render::{render, Camera, Mesh, MeshScene, SceneObject, Texture};

fn height_field(n: usize) -> Mesh {
    let mut positions = Vec::with_capacity(n * n);
    let mut texcoords = Vec::with_capacity(n * n);
    for j in 0..n {
        for i in 0..n {
            let (x, y) = (i as f64 / (n - 1) as f64 - 0.5, j as f64 / (n - 1) as f64 - 0.5);
            positions.push(Vec3::new(0.8 * x, 0.8 * y, 0.03 * (9.0 * x).sin() * (7.0 * y).cos()));
            texcoords.push([(x + 0.5) * 255.0, (y + 0.5) * 255.0]);
        }
    }
    let mut triangles = Vec::with_capacity(2 * (n - 1) * (n - 1));
    for j in 0..n - 1 {
        for i in 0..n - 1 {
            let a = (j * n + i) as u32;
            let (b, c, d) = (a + 1, a + n as u32, a + n as u32 + 1);
            triangles.extend([[a, b, c], [b, d, c]]);
        }
    }
    let texture: Vec<u8> = (0..256 * 256 * 3).map(|k| ((k * 7919) % 251) as u8).collect();
    Mesh::new(positions, texcoords, triangles, Texture::new(texture, 256, 256).unwrap()).unwrap()
}

fn bench(c: &mut Criterion) {
    let scene = MeshScene::new(vec![SceneObject { mesh: Arc::new(height_field(100)), pose: Mat4::identity(), id: 1 }], [0; 3], 0.01, None).unwrap();
    let k = Mat3::new(200.0, 0.0, 113.0, 0.0, 200.0, 113.0, 0.0, 0.0, 1.0);
    let camera = Camera::new(k, 227, 227).unwrap();
    // 0.6 m above the field, looking down at it (OpenCV frame: z towards −z_w).
    let pose = from_parts(&Mat3::new(1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0), &Vec3::new(0.0, 0.0, 0.6));
    c.bench_function("render 19602 triangles at 227x227", |b| b.iter(|| render(&scene, &camera, &pose).unwrap()));
}

criterion_group!(benches, bench);
criterion_main!(benches);
