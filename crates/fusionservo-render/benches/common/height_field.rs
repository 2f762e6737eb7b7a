//! The textured height field of the rasterizer's speed case, shared by the criterion bench and the
//! `frames` example: an `n`×`n` grid of gentle waves, 2·(n−1)² triangles.

use fusionservo_core::Vec3;
use fusionservo_render::{Mesh, Texture};

pub fn height_field(n: usize) -> Mesh {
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
