//! RGB-D scene engine (issue 13): textured triangle meshes rasterized to an RGB image, metric
//! depth (`f32` metres along the optical axis, NaN where nothing is hit) and a per-object
//! instance mask (`u16`, 0 = background), from any pinhole camera pose.
//!
//! Conventions (`shared/CONVENTIONS.md`): OpenCV camera frame, pixel and texel origin at the
//! centre of the top-left pixel, poses `wTc` and `wTo` as 4×4 rigid transforms in metres.
//! A frame is rendered by one thread in a fixed order, so it is bit-identical across runs and
//! thread counts; the frames of a batch render in parallel.

pub mod camera;
pub mod error;
pub mod mesh;
pub mod raster;
mod scalar;

pub use camera::Camera;
pub use error::RenderError;
pub use mesh::{Mesh, MeshScene, SceneObject, Texture};
pub use raster::{render, render_batch, Frame};
