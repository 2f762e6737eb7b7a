//! The scene of a dataset folder written by `fusionservo generate`: the geometry in
//! `dataset.json` and the texture in `reference.png`.

use crate::config::{pose_matrix, Pose};
use fusionservo_core::{Mat3, Vec3};
use fusionservo_vision::planar_scene::PlanarScene;
use serde::Deserialize;
use std::fs::File;
use std::io::BufReader;
use std::path::Path;

/// The dataset's metadata file.
pub const META: &str = "dataset.json";
/// The dataset's reference image.
pub const REFERENCE: &str = "reference.png";

/// The parts of `dataset.json` that make the scene (the file holds more: sampler, splits, …).
#[derive(Debug, Deserialize)]
struct Meta {
    /// `[H, W]`.
    image_size: [usize; 2],
    #[serde(rename = "K")]
    k: [[f64; 3]; 3],
    plane: Plane,
    reference_pose: Pose,
    background: Background,
}

#[derive(Debug, Deserialize)]
struct Plane {
    normal_world: [f64; 3],
    distance_world: f64,
}

#[derive(Debug, Deserialize)]
struct Background {
    fill_rgb: [u8; 3],
}

/// A loaded dataset: its scene and its reference pose vector.
pub struct Dataset {
    /// The textured plane, rendered from any camera pose.
    pub scene: PlanarScene,
    /// The reference camera's pose vector (the default desired pose).
    pub reference_pose: Pose,
}

/// Reads `dir/dataset.json` and `dir/reference.png` and builds the scene.
pub fn load(dir: &Path) -> Result<Dataset, String> {
    let meta_path = dir.join(META);
    let text = std::fs::read_to_string(&meta_path).map_err(|e| {
        format!("cannot read {}: {e}; expected a dataset folder written by `fusionservo generate`", meta_path.display())
    })?;
    let meta: Meta = serde_json::from_str(&text).map_err(|e| {
        format!(
            "{}: {e}; expected image_size [H, W], K 3×3, plane {{normal_world, distance_world}}, \
             reference_pose [x, y, z, φ, θ, ψ] and background {{fill_rgb}}",
            meta_path.display()
        )
    })?;
    let [height, width] = meta.image_size;
    let image = read_rgb8(&dir.join(REFERENCE), width, height)?;
    let k = Mat3::from_row_slice(&meta.k.concat());
    let normal = Vec3::from_row_slice(&meta.plane.normal_world);
    let scene = PlanarScene::new(
        image,
        width,
        height,
        k,
        pose_matrix(&meta.reference_pose),
        normal,
        meta.plane.distance_world,
        meta.background.fill_rgb,
    )
    .map_err(|e| format!("{}: the scene it describes is invalid: {e}", meta_path.display()))?;
    Ok(Dataset { scene, reference_pose: meta.reference_pose })
}

/// Decodes `path`, which must be an 8-bit RGB PNG of `width×height`, to `height×width×3` bytes.
fn read_rgb8(path: &Path, width: usize, height: usize) -> Result<Vec<u8>, String> {
    let what = |e: &dyn std::fmt::Display| format!("{}: {e}; expected an 8-bit RGB PNG of {width}×{height}", path.display());
    let file = File::open(path).map_err(|e| what(&e))?;
    let mut reader = png::Decoder::new(BufReader::new(file)).read_info().map_err(|e| what(&e))?;
    let info = reader.info();
    let (color, depth, w, h) = (info.color_type, info.bit_depth, info.width as usize, info.height as usize);
    if color != png::ColorType::Rgb || depth != png::BitDepth::Eight || (w, h) != (width, height) {
        return Err(what(&format!("found a {w}×{h} {}-bit {color:?} PNG", depth as u8)));
    }
    let mut image = vec![0u8; width * height * 3];
    reader.next_frame(&mut image).map_err(|e| what(&e))?;
    Ok(image)
}
