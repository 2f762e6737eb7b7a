//! What one servo episode produces: a record per step, a stop reason, and the metrics of seed
//! 000 §4.3 (pixel MSE, eq. 7) plus final pose errors, settling steps and velocity smoothness.

use fusionservo_core::{Mat4, Vec6};
use serde::{Deserialize, Serialize};

/// Why an episode ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StopReason {
    /// Twist norm and pixel error fell below their thresholds.
    Converged,
    /// The step budget ran out.
    MaxSteps,
    /// A joint would leave its range.
    JointLimit,
    /// The arm or camera would hit the table or itself.
    Collision,
    /// The arm's manipulability fell below its floor.
    Singularity,
    /// The controller returned a non-finite or out-of-range command (never applied).
    InvalidCommand,
    /// The camera no longer sees the scene plane.
    LostView,
    /// The translation error grew past `LoopConfig::diverge_factor` times its initial value.
    Diverged,
}

impl StopReason {
    /// The snake_case name used in JSON and logs.
    pub fn as_str(&self) -> &'static str {
        match self {
            StopReason::Converged => "converged",
            StopReason::MaxSteps => "max_steps",
            StopReason::JointLimit => "joint_limit",
            StopReason::Collision => "collision",
            StopReason::Singularity => "singularity",
            StopReason::InvalidCommand => "invalid_command",
            StopReason::LostView => "lost_view",
            StopReason::Diverged => "diverged",
        }
    }
}

/// The state after one step (step 0 is the initial state, with a zero twist).
#[derive(Debug, Clone, PartialEq)]
pub struct StepRecord {
    /// Step index.
    pub step: usize,
    /// Simulated time, s.
    pub time: f64,
    /// World-frame camera pose `wTc` at this step.
    pub camera_pose: Mat4,
    /// Twist the controller asked for before this state (camera frame).
    pub commanded_twist: Vec6,
    /// Twist applied after saturation.
    pub applied_twist: Vec6,
    /// ‖t‖ of `cTc*`, m.
    pub translation_error: f64,
    /// Angle of `cRc*`, rad.
    pub rotation_error: f64,
    /// Mean squared error between the desired and current images, 0–255 scale (seed 000 eq. 7).
    pub pixel_mse: f64,
    /// Joint positions (rad), for an arm.
    pub joints: Option<[f64; 6]>,
    /// Joint velocities (rad/s) that produced this state, for an arm.
    pub joint_velocities: Option<[f64; 6]>,
}

/// Receives every step as it happens (an MCAP writer, a progress display, …).
pub trait StepSink {
    /// Called once per step with the rendered current image (`height×width×3` RGB) and, when the
    /// scene has depth, its depth (`height×width` metres, NaN where nothing is seen).
    fn record(&mut self, step: &StepRecord, image: &[u8], depth: Option<&[f32]>, width: usize, height: usize) -> Result<(), String>;
}

/// Per-episode metrics.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeMetrics {
    /// Why the episode ended.
    pub stop_reason: StopReason,
    /// Steps taken.
    pub steps: usize,
    /// Final ‖t‖ of `cTc*`, m.
    pub final_translation_error_m: f64,
    /// Final rotation error, rad.
    pub final_rotation_error_rad: f64,
    /// Final pixel MSE (eq. 7).
    pub final_pixel_mse: f64,
    /// First step from which the errors stay below 1 cm and 1°, if any.
    pub steps_to_1cm_1deg: Option<usize>,
    /// First step from which the errors stay below 1 mm and 0.1°, if any.
    pub steps_to_1mm_01deg: Option<usize>,
    /// Sign changes of each twist channel over the episode (vx … ωz).
    pub sign_changes: [usize; 6],
    /// Total variation Σ|Δu| of each twist channel.
    pub total_variation: [f64; 6],
    /// Final errors below 1 cm and 1°.
    pub success: bool,
    /// Final errors below 1 mm and 0.1°.
    pub strict_success: bool,
}

const DEG: f64 = std::f64::consts::PI / 180.0;

/// First index from which `ok` holds to the end.
fn settled(records: &[StepRecord], ok: impl Fn(&StepRecord) -> bool) -> Option<usize> {
    let last_bad = records.iter().rposition(|r| !ok(r));
    match last_bad {
        None => Some(0),
        Some(i) if i + 1 < records.len() => Some(records[i + 1].step),
        Some(_) => None,
    }
}

/// Metrics of an episode from its records.
pub fn metrics(records: &[StepRecord], stop_reason: StopReason) -> EpisodeMetrics {
    let last = records.last();
    let te = last.map_or(f64::NAN, |r| r.translation_error);
    let re = last.map_or(f64::NAN, |r| r.rotation_error);
    let mut sign_changes = [0usize; 6];
    let mut total_variation = [0.0f64; 6];
    // Step 0 carries no command: smoothness is measured over the applied twists.
    let twists: Vec<&Vec6> = records.iter().skip(1).map(|r| &r.applied_twist).collect();
    for pair in twists.windows(2) {
        for c in 0..6 {
            let (a, b) = (pair[0][c], pair[1][c]);
            total_variation[c] += (b - a).abs();
            if a * b < 0.0 {
                sign_changes[c] += 1;
            }
        }
    }
    EpisodeMetrics {
        stop_reason,
        steps: records.last().map_or(0, |r| r.step),
        final_translation_error_m: te,
        final_rotation_error_rad: re,
        final_pixel_mse: last.map_or(f64::NAN, |r| r.pixel_mse),
        steps_to_1cm_1deg: settled(records, |r| r.translation_error < 0.01 && r.rotation_error < DEG),
        steps_to_1mm_01deg: settled(records, |r| r.translation_error < 0.001 && r.rotation_error < 0.1 * DEG),
        sign_changes,
        total_variation,
        success: te < 0.01 && re < DEG,
        strict_success: te < 0.001 && re < 0.1 * DEG,
    }
}

/// Pixel mean squared error between two images of equal size, 0–255 scale (seed 000 eq. 7).
pub fn pixel_mse(desired: &[u8], current: &[u8]) -> f64 {
    // Exact integer sums, in i32 lanes the compiler vectorizes: a chunk of 2^14 bytes sums to at
    // most 2^14 · 255² < 2^31.
    const CHUNK: usize = 1 << 14;
    let square = |(&a, &b): (&u8, &u8)| (i32::from(a) - i32::from(b)).pow(2);
    let common = desired.len().min(current.len());
    let sum: u64 = desired[..common]
        .chunks(CHUNK)
        .zip(current[..common].chunks(CHUNK))
        .map(|(a, b)| {
            let (a16, b16) = (a.chunks_exact(16), b.chunks_exact(16));
            let tail: i32 = a16.remainder().iter().zip(b16.remainder()).map(square).sum();
            let mut lanes = [0i32; 16];
            for (x, y) in a16.zip(b16) {
                for k in 0..16 {
                    lanes[k] += (i32::from(x[k]) - i32::from(y[k])).pow(2);
                }
            }
            (lanes.iter().sum::<i32>() + tail) as u64
        })
        .sum();
    sum as f64 / desired.len().max(1) as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record(step: usize, te: f64, re: f64, vx: f64) -> StepRecord {
        StepRecord {
            step,
            time: step as f64 * 0.04,
            camera_pose: Mat4::identity(),
            commanded_twist: Vec6::new(vx, 0.0, 0.0, 0.0, 0.0, 0.0),
            applied_twist: Vec6::new(vx, 0.0, 0.0, 0.0, 0.0, 0.0),
            translation_error: te,
            rotation_error: re,
            pixel_mse: te * 100.0,
            joints: None,
            joint_velocities: None,
        }
    }

    #[test]
    fn settling_steps_and_smoothness() {
        let errs = [0.1, 0.02, 0.005, 0.02, 0.004, 0.0005, 0.0004];
        let vx = [0.0, 1.0, -1.0, 0.5, 0.5, -0.25, 0.1];
        let rec: Vec<_> = errs.iter().zip(vx).enumerate().map(|(i, (&e, v))| record(i, e, e * 0.01, v)).collect();
        let m = metrics(&rec, StopReason::MaxSteps);
        assert_eq!(m.steps, 6);
        assert_eq!(m.steps_to_1cm_1deg, Some(4));
        assert_eq!(m.steps_to_1mm_01deg, Some(5));
        assert_eq!(m.sign_changes[0], 4);
        assert!((m.total_variation[0] - (2.0 + 1.5 + 0.0 + 0.75 + 0.35)).abs() < 1e-12);
        assert!(m.success && m.strict_success);
    }

    #[test]
    fn never_settling() {
        let rec: Vec<_> = (0..4).map(|i| record(i, 0.5, 0.1, 0.0)).collect();
        let m = metrics(&rec, StopReason::Collision);
        assert_eq!(m.steps_to_1cm_1deg, None);
        assert!(!m.success);
    }

    #[test]
    fn pixel_mse_is_eq_7() {
        assert_eq!(pixel_mse(&[0, 10, 20, 30], &[0, 10, 20, 30]), 0.0);
        assert_eq!(pixel_mse(&[0, 0, 0, 0], &[2, 2, 0, 0]), 2.0);
        // Whole 16-byte blocks, a tail, several chunks and the largest differences, against the
        // plain sum; unequal lengths compare the common prefix.
        for len in [15, 16, 33, 12288, (1 << 14) + 17, 3 << 15] {
            let a: Vec<u8> = (0..len).map(|i| if i % 7 == 0 { 255 } else { (i * 37 % 251) as u8 }).collect();
            let b: Vec<u8> = (0..len).map(|i| if i % 7 == 0 { 0 } else { (i * 91 % 241) as u8 }).collect();
            let plain: u64 = a.iter().zip(&b).map(|(&x, &y)| u64::from(x.abs_diff(y)).pow(2)).sum();
            assert_eq!(pixel_mse(&a, &b), plain as f64 / len as f64, "{len} bytes");
            let cut: u64 = a[len - 3..].iter().zip(&b[len - 3..]).map(|(&x, &y)| u64::from(x.abs_diff(y)).pow(2)).sum();
            assert_eq!(pixel_mse(&a, &b[..len - 3]), (plain - cut) as f64 / len as f64);
            assert_eq!(pixel_mse(&vec![255; len], &vec![0; len]), 65025.0);
        }
    }
}
