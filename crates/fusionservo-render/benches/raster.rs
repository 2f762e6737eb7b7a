//! One 227×227 frame of a 19,602-triangle textured height field that fills the view (issue 13's
//! speed case: ≥ 1,000 frames/s on 2 cores, i.e. ≤ 2 ms per frame and core).

use std::sync::Arc;

use criterion::{criterion_group, criterion_main, Criterion};
use fusionservo_core::se3::from_parts;
use fusionservo_core::{Mat3, Mat4, Vec3};
use fusionservo_render::{render, Camera, MeshScene, SceneObject};

#[path = "common/height_field.rs"]
mod height_field;
use height_field::height_field;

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
