//! A harness for measuring the rasterizer (cachegrind counts, timings): renders `frames` views of
//! the criterion bench's 19,602-triangle height field at 227×227, or of a mesh dumped to a raw
//! file (`--file PATH`: counts, near, pose, positions, texcoords, triangles, texture, K, poses,
//! as `bench/bench_mesh_render.py --dump PATH` writes the benchmark's), one view per call
//! (`single`) or all in one batched call (`batch`), and with `--check` prints a checksum of every
//! output byte (equal checksums, equal frames).
//!
//!     cargo run --release -p fusionservo-render --example frames -- [single|batch] [frames] [--file PATH] [--check]

use std::sync::Arc;
use std::time::Instant;

use fusionservo_core::se3::from_parts;
use fusionservo_core::{Mat3, Mat4, Vec3};
use fusionservo_render::raster::render_batch;
use fusionservo_render::{Camera, Mesh, MeshScene, SceneObject, Texture};

#[path = "../benches/common/height_field.rs"]
mod height_field;
use height_field::height_field;

/// The scene, camera and poses of a raw dump (little-endian).
fn load(path: &str) -> (MeshScene, Camera, Vec<Mat4>) {
    let bytes = std::fs::read(path).unwrap();
    let mut at = 0;
    let mut take = |n: usize| {
        at += n;
        &bytes[at - n..at]
    };
    let counts: Vec<usize> = take(48).chunks_exact(8).map(|c| u64::from_le_bytes(c.try_into().unwrap()) as usize).collect();
    let [nv, nt, tw, th, np, size] = [counts[0], counts[1], counts[2], counts[3], counts[4], counts[5]];
    let f64s = |b: &[u8]| b.chunks_exact(8).map(|c| f64::from_le_bytes(c.try_into().unwrap())).collect::<Vec<_>>();
    let near = f64s(take(8))[0];
    let pose = Mat4::from_row_slice(&f64s(take(128)));
    let positions = f64s(take(nv * 24)).chunks_exact(3).map(Vec3::from_row_slice).collect();
    let texcoords = f64s(take(nv * 16)).chunks_exact(2).map(|c| [c[0], c[1]]).collect();
    let triangles =
        take(nt * 12).chunks_exact(12).map(|c| [0, 4, 8].map(|k| u32::from_le_bytes(c[k..k + 4].try_into().unwrap()))).collect();
    let texture = Texture::new(take(tw * th * 3).to_vec(), tw, th).unwrap();
    let k = Mat3::from_row_slice(&f64s(take(72)));
    let poses = f64s(take(np * 128)).chunks_exact(16).map(Mat4::from_row_slice).collect();
    let mesh = Mesh::new(positions, texcoords, triangles, texture).unwrap();
    let scene = MeshScene::new(vec![SceneObject { mesh: Arc::new(mesh), pose, id: 1 }], [0; 3], near, None).unwrap();
    (scene, Camera::new(k, size, size).unwrap(), poses)
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let batch = args.first().is_some_and(|a| a == "batch");
    let frames: usize = args.get(1).and_then(|a| a.parse().ok()).unwrap_or(20);
    let file = args.iter().position(|a| a == "--file").map(|i| args[i + 1].clone());
    let (scene, camera, poses) = match file {
        Some(path) => load(&path),
        None => {
            let scene =
                MeshScene::new(vec![SceneObject { mesh: Arc::new(height_field(100)), pose: Mat4::identity(), id: 1 }], [0; 3], 0.01, None)
                    .unwrap();
            let camera = Camera::new(Mat3::new(200.0, 0.0, 113.0, 0.0, 200.0, 113.0, 0.0, 0.0, 1.0), 227, 227).unwrap();
            let pose = from_parts(&Mat3::new(1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0), &Vec3::new(0.0, 0.0, 0.6));
            (scene, camera, vec![pose])
        }
    };
    let poses: Vec<Mat4> = (0..frames).map(|i| poses[i % poses.len()]).collect();
    let n = camera.width() * camera.height();
    let (mut rgb, mut depth, mut mask) = (vec![0u8; frames * n * 3], vec![0f32; frames * n], vec![0u16; frames * n]);
    let start = Instant::now();
    if batch {
        render_batch(&scene, &camera, &poses, &mut rgb, &mut depth, &mut mask).unwrap();
    } else {
        for (i, pose) in poses.iter().enumerate() {
            let (r, d, m) = (&mut rgb[i * n * 3..(i + 1) * n * 3], &mut depth[i * n..(i + 1) * n], &mut mask[i * n..(i + 1) * n]);
            render_batch(&scene, &camera, std::slice::from_ref(pose), r, d, m).unwrap();
        }
    }
    let t = start.elapsed().as_secs_f64() / frames as f64;
    if !args.iter().any(|a| a == "--check") {
        return println!("{} frames, {:.3} ms per frame ({:.0} frames/s)", frames, t * 1e3, 1.0 / t);
    }
    // FNV-1a over every output byte: equal sums, equal frames.
    let mut h = 0xcbf2_9ce4_8422_2325u64;
    let bytes =
        rgb.iter().copied().chain(depth.iter().flat_map(|d| d.to_bits().to_le_bytes())).chain(mask.iter().flat_map(|m| m.to_le_bytes()));
    for b in bytes {
        h = (h ^ u64::from(b)).wrapping_mul(0x100_0000_01b3);
    }
    println!("{} frames, {:.3} ms per frame ({:.0} frames/s), checksum {h:016x}", frames, t * 1e3, 1.0 / t);
}
