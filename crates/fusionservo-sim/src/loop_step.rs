//! One step of the closed loop, as a state that advances by a commanded twist: check the command,
//! saturate it, move the robot, render, measure. [`crate::servo_loop::run_episode`] drives it with
//! a controller; [`crate::env`] drives it with actions from outside (reinforcement learning).

use crate::episode::{pixel_mse, StepRecord, StopReason};
use crate::robot::{Robot, RobotStop};
use crate::scene_view::SceneView;
use crate::servo_loop::LoopConfig;
use fusionservo_core::saturation::saturate;
use fusionservo_core::se3::{inverse, rotation, translation};
use fusionservo_core::{so3, Mat4, Vec6};

/// The desired pose and its view, rendered once per episode (or once for a batch of episodes).
#[derive(Debug, Clone, PartialEq)]
pub struct Goal {
    /// Desired camera pose `wTc*`.
    pub pose: Mat4,
    /// The view from it, `height×width×3` RGB.
    pub image: Vec<u8>,
}

impl Goal {
    /// Renders the view from `pose`.
    pub fn render(scene: &dyn SceneView, pose: &Mat4) -> Result<Goal, String> {
        let mut image = vec![0u8; scene.view_len()];
        scene.render(pose, &mut image).map_err(|e| format!("desired pose: {e}"))?;
        Ok(Goal { pose: *pose, image })
    }
}

/// What one [`LoopState::advance`] did.
#[derive(Debug, Clone, PartialEq)]
#[allow(clippy::large_enum_variant)] // moved once per step: boxing the record would allocate every step
pub enum StepOutcome {
    /// The command was applied; `stop` is set when the episode ends here (converged, diverged).
    Moved {
        /// The state after the step.
        record: StepRecord,
        /// Why the episode ends at this step, if it does.
        stop: Option<StopReason>,
    },
    /// The episode ends without a new state: an invalid command or a robot's refusal (nothing
    /// moved), or a view that can no longer be rendered (the camera moved out of the scene).
    Stopped {
        /// Why.
        reason: StopReason,
        /// What exactly.
        detail: String,
    },
}

/// The loop's check of a command: finite, every component within ±`config.max_command`; an
/// invalid command is never applied.
pub fn check_command(commanded: &Vec6, config: &LoopConfig) -> Result<(), String> {
    if commanded.iter().any(|x| !x.is_finite() || x.abs() > config.max_command) {
        return Err(format!("command {:?} is not finite or exceeds ±{}", commanded.as_slice(), config.max_command));
    }
    Ok(())
}

/// Translation (m) and rotation (rad) errors of `cTc*`.
fn pose_errors(w_t_c: &Mat4, desired: &Mat4) -> (f64, f64) {
    let d = inverse(w_t_c) * desired;
    (translation(&d).norm(), so3::angle(&rotation(&d)))
}

/// The loop between steps: the current view (and depth), the step count and the initial error.
#[derive(Debug, Clone)]
pub struct LoopState {
    image: Vec<u8>,
    depth: Vec<f32>,
    has_depth: bool,
    step: usize,
    initial_error: f64,
}

impl LoopState {
    /// Renders the view from where `robot` stands; returns the state and the record of step 0.
    pub fn start(scene: &dyn SceneView, robot: &dyn Robot, goal: &Goal, config: &LoopConfig) -> Result<(LoopState, StepRecord), String> {
        let mut image = vec![0u8; scene.view_len()];
        let mut depth = vec![0f32; scene.width() * scene.height()];
        let has_depth = scene.render_depth(&robot.camera_pose(), &mut image, &mut depth).map_err(|e| format!("start pose: {e}"))?;
        let first = record(0, robot, Vec6::zeros(), Vec6::zeros(), &image, None, goal, config);
        // Floored at 1 nm, so a start on the goal does not stop as diverged at once.
        let state = LoopState { image, depth, has_depth, step: 0, initial_error: first.translation_error.max(1e-9) };
        Ok((state, first))
    }

    /// The current view, `height×width×3` RGB.
    pub fn image(&self) -> &[u8] {
        &self.image
    }

    /// The current depth, when the scene has depth.
    pub fn depth(&self) -> Option<&[f32]> {
        self.has_depth.then_some(&self.depth[..])
    }

    /// Steps applied so far.
    pub fn step(&self) -> usize {
        self.step
    }

    /// The view, given up (the episode's final image).
    pub fn into_image(self) -> Vec<u8> {
        self.image
    }

    /// Applies `commanded` (camera frame): refused unless [`check_command`] passes, saturated
    /// (whole-twist scaling to `v_max`, `w_max`), sent to `robot` for `config.dt`, the new view
    /// rendered and measured. Converged when ‖applied‖ < `converge_twist` and the pixel MSE <
    /// `converge_pixel_mse`; diverged past `diverge_factor` times the initial translation error.
    pub fn advance(
        &mut self,
        scene: &dyn SceneView,
        robot: &mut dyn Robot,
        goal: &Goal,
        config: &LoopConfig,
        commanded: &Vec6,
    ) -> Result<StepOutcome, String> {
        if let Err(detail) = check_command(commanded, config) {
            return Ok(StepOutcome::Stopped { reason: StopReason::InvalidCommand, detail });
        }
        let applied = saturate(commanded, config.v_max, config.w_max).map_err(|e| e.to_string())?;
        let qd = match robot.step(&applied, config.dt) {
            Ok(qd) => qd,
            Err(e) => {
                let (reason, detail) = match e {
                    RobotStop::JointLimit(m) => (StopReason::JointLimit, m),
                    RobotStop::Collision(m) => (StopReason::Collision, m),
                    RobotStop::Singularity(m) => (StopReason::Singularity, m),
                };
                return Ok(StepOutcome::Stopped { reason, detail });
            }
        };
        if let Err(e) = scene.render_depth(&robot.camera_pose(), &mut self.image, &mut self.depth) {
            return Ok(StepOutcome::Stopped { reason: StopReason::LostView, detail: e.to_string() });
        }
        self.step += 1;
        let r = record(self.step, robot, *commanded, applied, &self.image, qd, goal, config);
        let converged = applied.norm() < config.converge_twist && r.pixel_mse < config.converge_pixel_mse;
        let diverged = config.diverge_factor.is_some_and(|f| r.translation_error > f * self.initial_error);
        let stop = if converged {
            Some(StopReason::Converged)
        } else if diverged {
            Some(StopReason::Diverged)
        } else {
            None
        };
        Ok(StepOutcome::Moved { record: r, stop })
    }
}

/// The record of step `step` with the robot where it now is.
#[allow(clippy::too_many_arguments)]
fn record(
    step: usize,
    robot: &dyn Robot,
    commanded: Vec6,
    applied: Vec6,
    image: &[u8],
    joint_velocities: Option<[f64; 6]>,
    goal: &Goal,
    config: &LoopConfig,
) -> StepRecord {
    let pose = robot.camera_pose();
    let (te, re) = pose_errors(&pose, &goal.pose);
    StepRecord {
        step,
        time: step as f64 * config.dt,
        camera_pose: pose,
        commanded_twist: commanded,
        applied_twist: applied,
        translation_error: te,
        rotation_error: re,
        pixel_mse: pixel_mse(&goal.image, image),
        joints: robot.joints(),
        joint_velocities,
    }
}
