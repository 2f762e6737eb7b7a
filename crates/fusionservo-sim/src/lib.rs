//! Closed-loop eye-in-hand visual servoing (seed 000 §4.3): a UR5 (or a free-flying camera)
//! carries the camera, the scene (a planar photograph or a mesh) is rendered from the camera's pose, a controller picks
//! the camera twist every step, and each episode is measured and logged (MCAP, Foxglove schemas).
//! Plain Rust; the Python bindings live in `fusionservo-py`.

pub mod aggregate;
pub mod collision;
pub mod controller;
pub mod env;
pub mod episode;
pub mod loop_step;
pub mod mcap_log;
pub mod robot;
pub mod scene_view;
pub mod servo_loop;
pub mod tracking;
pub mod ur5;
