//! The JSON messages of an episode file, one struct per schema in `schemas/`: Foxglove's
//! `RawImage`, `PoseInFrame` and `FrameTransform`, and this crate's twist, errors, joint states and
//! summary.

use fusionservo_core::se3::{rotation, translation};
use fusionservo_core::{Mat4, Vec6};
use nalgebra::{Rotation3, UnitQuaternion};
use serde::Serialize;

use crate::episode::EpisodeMetrics;

/// Joint names of the UR5, as in Universal Robots' ROS description.
pub(super) const UR5_JOINT_NAMES: [&str; 6] =
    ["shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint", "wrist_2_joint", "wrist_3_joint"];

/// Foxglove `time`.
#[derive(Debug, Clone, Copy, Serialize)]
pub(super) struct Time {
    pub(super) sec: u64,
    pub(super) nsec: u32,
}

impl Time {
    pub(super) fn from_ns(ns: u64) -> Self {
        Time { sec: ns / 1_000_000_000, nsec: (ns % 1_000_000_000) as u32 }
    }
}

/// Foxglove `Vector3`.
#[derive(Debug, Clone, Copy, Serialize)]
pub(super) struct Vector3 {
    pub(super) x: f64,
    pub(super) y: f64,
    pub(super) z: f64,
}

/// Foxglove `Quaternion`.
#[derive(Debug, Clone, Copy, Serialize)]
pub(super) struct Quaternion {
    pub(super) x: f64,
    pub(super) y: f64,
    pub(super) z: f64,
    pub(super) w: f64,
}

/// Foxglove `Pose`.
#[derive(Debug, Clone, Copy, Serialize)]
pub(super) struct Pose {
    pub(super) position: Vector3,
    pub(super) orientation: Quaternion,
}

impl Pose {
    pub(super) fn from_matrix(t: &Mat4) -> Self {
        let p = translation(t);
        // Shepperd's method is exact on a rotation; renormalising absorbs the drift integration leaves.
        let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(rotation(t)));
        let q = UnitQuaternion::new_normalize(q.into_inner());
        Pose {
            position: Vector3 { x: p.x, y: p.y, z: p.z },
            orientation: Quaternion { x: q.i, y: q.j, z: q.k, w: q.w },
        }
    }
}

#[derive(Serialize)]
pub(super) struct RawImage<'a> {
    pub(super) timestamp: Time,
    pub(super) frame_id: &'a str,
    pub(super) width: usize,
    pub(super) height: usize,
    pub(super) encoding: &'static str,
    pub(super) step: usize,
    pub(super) data: &'a str,
}

#[derive(Serialize)]
pub(super) struct PoseInFrame<'a> {
    pub(super) timestamp: Time,
    pub(super) frame_id: &'a str,
    pub(super) pose: Pose,
}

#[derive(Serialize)]
pub(super) struct FrameTransform<'a> {
    pub(super) timestamp: Time,
    pub(super) parent_frame_id: &'a str,
    pub(super) child_frame_id: &'a str,
    pub(super) translation: Vector3,
    pub(super) rotation: Quaternion,
}

impl<'a> FrameTransform<'a> {
    pub(super) fn new(timestamp: Time, parent_frame_id: &'a str, child_frame_id: &'a str, pose: &Mat4) -> Self {
        let Pose { position, orientation } = Pose::from_matrix(pose);
        FrameTransform { timestamp, parent_frame_id, child_frame_id, translation: position, rotation: orientation }
    }
}

/// A twist with named channels, so that Foxglove plots read `/servo/twist.applied.vz`.
#[derive(Serialize)]
pub(super) struct Twist {
    pub(super) vx: f64,
    pub(super) vy: f64,
    pub(super) vz: f64,
    pub(super) wx: f64,
    pub(super) wy: f64,
    pub(super) wz: f64,
}

impl From<&Vec6> for Twist {
    fn from(v: &Vec6) -> Self {
        Twist { vx: v[0], vy: v[1], vz: v[2], wx: v[3], wy: v[4], wz: v[5] }
    }
}

#[derive(Serialize)]
pub(super) struct ServoTwist<'a> {
    pub(super) timestamp: Time,
    pub(super) step: usize,
    pub(super) frame_id: &'a str,
    pub(super) commanded: Twist,
    pub(super) applied: Twist,
}

#[derive(Serialize)]
pub(super) struct ServoErrors {
    pub(super) timestamp: Time,
    pub(super) step: usize,
    pub(super) translation_error_m: f64,
    pub(super) rotation_error_rad: f64,
    pub(super) pixel_mse: f64,
}

#[derive(Serialize)]
pub(super) struct JointStates<'a> {
    pub(super) timestamp: Time,
    pub(super) step: usize,
    pub(super) names: [&'static str; 6],
    pub(super) positions: &'a [f64; 6],
    pub(super) velocities: &'a [f64],
}

#[derive(Serialize)]
pub(super) struct EpisodeSummary<'a> {
    pub(super) timestamp: Time,
    pub(super) controller: &'a str,
    pub(super) scenario: &'a str,
    pub(super) dt: f64,
    pub(super) image_every: usize,
    pub(super) steps_logged: usize,
    #[serde(flatten)]
    pub(super) metrics: &'a EpisodeMetrics,
}
