//! Image synthesis and image features for fusionservo (no Python): the plane-homography
//! renderer and its background colour, the integral image, the SURF Fast-Hessian detector and
//! the Gaussian point maps of seed 000 Alg. 1.

pub mod background;
pub mod integral;
pub mod planar_scene;
pub mod point_map;
pub mod surf;
pub mod warp;

#[cfg(test)]
mod test_images;
